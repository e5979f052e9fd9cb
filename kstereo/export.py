"""``python -m kstereo.export``: export the refiner to ONNX, or package trained weights.

    python -m kstereo.export --format onnx --output refiner.onnx
    python -m kstereo.export --format weights --checkpoint runs/apstereo/checkpoints/last.ckpt \\
        --output kstereo/weights/refiner.pt
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m kstereo.export", description="Export the refiner to ONNX, or package its weights."
    )
    parser.add_argument("--format", choices=("onnx", "weights"), default="onnx")
    parser.add_argument("--checkpoint", default=None, help="weights or Lightning checkpoint (onnx default: shipped)")
    parser.add_argument("--output", required=True)
    args = parser.parse_args(argv)
    if args.format == "weights" and not args.checkpoint:
        parser.error("--format weights needs --checkpoint")
    from kstereo.inference.onnx import export_onnx
    from kstereo.inference.weights import load_refiner, save_weights, shipped_weights

    try:
        if args.format == "weights":
            path = save_weights(args.checkpoint, args.output)
        else:
            path = export_onnx(load_refiner(args.checkpoint or shipped_weights())[0], args.output)
    except (ValueError, OSError) as err:
        print(f"kstereo.export: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
