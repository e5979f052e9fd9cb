"""``python -m kstereo.evaluate``: every method on rendered test scenes, Motorcycle, or a dataset.

Examples::

    python -m kstereo.evaluate --dataset rendered --count 20 --output eval/rendered
    python -m kstereo.evaluate --dataset motorcycle --max-disparity 80 --output eval/motorcycle
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--dataset", choices=("rendered", "motorcycle", "middlebury"), default="rendered")
    parser.add_argument("--root", default=None, help="Middlebury 2014 (MiddEval3) folder for --dataset middlebury")
    parser.add_argument("--resolution", default="Q", choices=("F", "H", "Q"))
    parser.add_argument("--count", type=int, default=10, help="rendered test scenes")
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--max-disparity", type=int, default=160)
    parser.add_argument("--threshold", type=float, default=0.05)
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="NAME=PATH",
        help="refiner to evaluate (repeatable); default: the shipped weights",
    )
    parser.add_argument("--output", default="eval")
    args = parser.parse_args(argv)
    if not 0.0 <= args.threshold <= 1.0:
        parser.error(f"--threshold must be in [0, 1], got {args.threshold}")
    if args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")

    from kstereo.evaluation import evaluate_pairs, middlebury_pairs, motorcycle_pairs, rendered_pairs, write_report
    from kstereo.inference.weights import load_refiner, shipped_weights

    refiners = {}
    try:
        if args.checkpoint:
            for spec in args.checkpoint:
                name, _, path = spec.rpartition("=")
                refiners[name or path] = load_refiner(path)[0]
        else:
            refiners["refiner w/o outlier branch"] = load_refiner(shipped_weights(outlier_branch=False))[0]
            refiners["refiner"] = load_refiner(shipped_weights())[0]
    except (OSError, ValueError) as err:
        print(f"kstereo.evaluate: {err}", file=sys.stderr)
        return 2
    if args.dataset == "rendered":
        pairs = rendered_pairs(args.count, args.height, args.width)
        title = f"Rendered test split ({args.count} scenes, {args.width}x{args.height})"
    elif args.dataset == "middlebury":
        if not args.root:
            parser.error("--dataset middlebury needs --root")
        pairs = list(middlebury_pairs(args.root, args.resolution))
        title = f"Middlebury 2014 {args.resolution} (non-occluded pixels; errors at full resolution)"
    else:
        pairs = motorcycle_pairs()
        title = "Middlebury 2014 Motorcycle (scikit-image, quarter resolution; errors at full resolution)"
    evaluation = evaluate_pairs(pairs, refiners, args.max_disparity, args.threshold)
    path = write_report(evaluation, args.output, title)
    print(path.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
