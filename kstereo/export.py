"""``python -m kstereo.export``: export the refiner to ONNX, or package trained weights.

    python -m kstereo.export --format onnx --output refiner.onnx
    python -m kstereo.export --format weights --checkpoint runs/apstereo/checkpoints/last.ckpt \\
        --output kstereo/weights/refiner.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch


def export_weights(checkpoint: str | Path, output: str | Path, meta: dict | None = None) -> Path:
    """Write a small ``weights_only``-loadable file: model kwargs, state dict (float32), meta."""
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


class _SinglePass(torch.nn.Module):
    """The refiner in single-pass mode with plain tensor outputs (for ONNX)."""

    def __init__(self, refiner: torch.nn.Module) -> None:
        super().__init__()
        self.refiner = refiner

    def forward(self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor):
        out = self.refiner(d_raw, cost_volume, support)
        return out.disparity, out.p_out


def export_onnx(refiner: torch.nn.Module, output: str | Path, opset: int = 17) -> Path:
    """Export the single-pass refiner (dropout flattened, variational means) with dynamic B, H, W.

    The refiner's train/eval mode is left as it was.
    """
    taps = refiner.taps
    example = (torch.full((1, 1, 64, 96), 20.0), torch.rand(1, taps, 64, 96), torch.ones(1, taps, 64, 96))
    axes = {0: "batch", 2: "height", 3: "width"}
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    was_training = refiner.training
    # the wrapper must be in eval mode too: the exporter restores the wrapper's own mode
    # afterwards, which would otherwise switch the refiner back to training
    wrapper = _SinglePass(refiner).eval()
    try:
        torch.onnx.export(
            wrapper,
            example,
            str(output),
            input_names=["d_raw", "cost_volume", "support"],
            output_names=["disparity", "p_out"],
            opset_version=opset,
            dynamo=False,
            dynamic_axes={name: axes for name in ("d_raw", "cost_volume", "support", "disparity", "p_out")},
        )
    finally:
        refiner.train(was_training)
    return output


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Export the refiner to ONNX, or package its weights.")
    parser.add_argument("--format", choices=("onnx", "weights"), default="onnx")
    parser.add_argument("--checkpoint", default=None, help="weights or Lightning checkpoint (onnx default: shipped)")
    parser.add_argument("--output", required=True)
    args = parser.parse_args(argv)
    try:
        if args.format == "weights":
            if not args.checkpoint:
                parser.error("--format weights needs --checkpoint")
            path = export_weights(args.checkpoint, args.output)
        else:
            from kstereo.pipeline import StereoPipeline

            pipe = (
                StereoPipeline.from_checkpoint(args.checkpoint) if args.checkpoint else StereoPipeline.from_pretrained()
            )
            path = export_onnx(pipe.refiner, args.output)
    except (ValueError, FileNotFoundError) as err:
        print(f"kstereo.export: {err}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1024:.1f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
