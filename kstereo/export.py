"""``python -m kstereo.export``: package trained weights (small, ``weights_only``-loadable).

    python -m kstereo.export --checkpoint runs/apstereo/checkpoints/last.ckpt \
        --output kstereo/weights/refiner.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def export_weights(checkpoint: str | Path, output: str | Path, meta: dict | None = None) -> Path:
    """Write a small ``weights_only``-loadable file: model kwargs, state dict (float32), meta."""
    import torch

    from kstereo.pipeline import _load_weights

    config, state = _load_weights(Path(checkpoint))
    payload = {
        "model": config["model"],
        "state_dict": {k: v.float().cpu() for k, v in state.items()},
        "meta": meta or {},
    }
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_suffix(".tmp")
    torch.save(payload, tmp)
    tmp.replace(output)
    return output


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Package the refiner's weights.")
    parser.add_argument("--format", choices=("weights",), default="weights")
    parser.add_argument("--checkpoint", required=True, help="a Lightning checkpoint or weights file")
    parser.add_argument("--output", required=True)
    args = parser.parse_args(argv)
    try:
        path = export_weights(args.checkpoint, args.output)
    except (ValueError, FileNotFoundError) as err:
        print(f"kstereo.export: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
