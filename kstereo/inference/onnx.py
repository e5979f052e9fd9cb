"""ONNX export of the single-pass refiner, for runtimes outside PyTorch."""

from __future__ import annotations

from pathlib import Path

import torch

from kstereo.core.modes import eval_mode

__all__ = ["export_onnx"]


class _SinglePass(torch.nn.Module):
    """The refiner in single-pass mode with plain tensor outputs (for ONNX)."""

    def __init__(self, refiner: torch.nn.Module) -> None:
        super().__init__()
        self.refiner = refiner

    def forward(self, d_raw: torch.Tensor, cost_volume: torch.Tensor, support: torch.Tensor, *cues: torch.Tensor):
        out = self.refiner(d_raw, cost_volume, support, *cues)
        return out.disparity, out.p_out


def export_onnx(refiner: torch.nn.Module, output: str | Path, opset: int = 17) -> Path:
    """Export the single-pass refiner (dropout flattened, variational means) with dynamic B, H, W.

    Inputs ``d_raw``, ``cost_volume``, ``support`` (and ``cues`` for a refiner that takes
    them); outputs ``disparity``, ``p_out``. The refiner's train/eval mode is left as it was.

    Example:
        >>> import tempfile
        >>> from kstereo.models import BayesianRefiner
        >>> export_onnx(BayesianRefiner(), Path(tempfile.mkdtemp()) / "refiner.onnx").suffix
        '.onnx'
    """
    taps = refiner.taps
    example = (torch.full((1, 1, 64, 96), 20.0), torch.rand(1, taps, 64, 96), torch.ones(1, taps, 64, 96))
    inputs = ["d_raw", "cost_volume", "support"]
    if refiner.cue_channels:
        example, inputs = (*example, torch.rand(1, refiner.cue_channels, 64, 96)), [*inputs, "cues"]
    axes = {0: "batch", 2: "height", 3: "width"}
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    # the wrapper must be in eval mode too: the exporter restores the wrapper's own mode
    # afterwards, which would otherwise switch the refiner back to training
    with eval_mode(refiner):
        torch.onnx.export(
            _SinglePass(refiner).eval(),
            example,
            str(output),
            input_names=inputs,
            output_names=["disparity", "p_out"],
            opset_version=opset,
            dynamo=False,
            dynamic_axes={name: axes for name in (*inputs, "disparity", "p_out")},
        )
    return output
