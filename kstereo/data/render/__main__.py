"""``python -m kstereo.data.render --output ROOT --count N``: render a split to disk."""

from kstereo.data.render.split import main

if __name__ == "__main__":
    main()
