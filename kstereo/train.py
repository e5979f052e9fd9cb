"""``python -m kstereo.train +experiment=apstereo``: train the refiner (Hydra + Lightning)."""

from __future__ import annotations

import logging
import sys

from kstereo.training.run import main

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sys.exit(main())
