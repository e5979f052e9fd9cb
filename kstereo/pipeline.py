"""Matcher + refiner for users: ``StereoPipeline.from_pretrained()(left, right)``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn

from kstereo.core.checks import check_probability
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.models import BayesianRefiner, FusedRefiner

__all__ = ["PipelineResult", "StereoPipeline", "pretrained", "refine_tiled", "WEIGHTS_DIR"]

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


class PipelineResult(NamedTuple):
    """Refined ``disparity``, ``p_out``, the matcher's ``raw_disparity`` and the ``validated`` mask."""

    disparity: torch.Tensor
    p_out: torch.Tensor
    raw_disparity: torch.Tensor
    validated: torch.Tensor


def _load_weights(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    from kstereo.training.checkpoint import safe_load  # noqa: PLC0415 - Lightning only when loading

    payload = safe_load(path)
    if "state_dict" in payload and "hyper_parameters" in payload:  # a Lightning checkpoint
        hp = payload["hyper_parameters"]
        model_kwargs = dict(hp.get("model") or {})
        state = {k[len("model.") :]: v for k, v in payload["state_dict"].items() if k.startswith("model.")}
        return {"model": model_kwargs}, state
    if "model" in payload and "state_dict" in payload:  # shipped weights
        return {"model": payload["model"], **payload.get("meta", {})}, payload["state_dict"]
    raise ValueError(f"{path}: neither a kstereo weights file nor a Lightning checkpoint")


def _tile_grid(refiner: BayesianRefiner, tile: int) -> tuple[int, int]:
    """(alignment, halo) for ``tile``, checked: tiles start on multiples of the largest pool
    window, and the halo covers the receptive field (stem 1 + bilinear reach of one pooled
    block on each side + the local means 2 + the 5x5 outlier head 2)."""
    refiner.context.check_aligned(tile, "tile")
    align = refiner.context.alignment
    return align, align * ((2 * align + 8 + align - 1) // align)


@torch.no_grad()
def refine_tiled(
    refiner: BayesianRefiner,
    d_raw: torch.Tensor,
    cost_volume: torch.Tensor,
    support: torch.Tensor,
    tile: int,
    fused: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Single-pass refinement in overlapping tiles; equal to the full-frame result.

    Each tile of ``tile x tile`` output pixels is computed from a window grown by a halo
    that covers the receptive field, with window origins on the context's pooling grid, so
    every pooled block a kept pixel sees is the one the full frame has. Peak memory grows
    with the tile, not the frame. Each tile runs through :class:`~kstereo.models.FusedRefiner`
    when ``fused`` (the default), else through the layer-by-layer forward.

    Returns:
        ``(disparity, p_out)``, each :math:`(B, 1, H, W)`.

    Example:
        >>> refiner = BayesianRefiner().eval()
        >>> d, v, s = torch.full((1, 1, 70, 90), 30.0), torch.rand(1, 7, 70, 90), torch.ones(1, 7, 70, 90)
        >>> disparity, p_out = refine_tiled(refiner, d, v, s, tile=32)
        >>> torch.allclose(p_out, refiner.predict(d, v, s).p_out, atol=1e-5)
        True
    """
    _, halo = _tile_grid(refiner, tile)
    height, width = d_raw.shape[-2:]
    disparity = torch.empty_like(d_raw)
    p_out = torch.empty_like(d_raw)
    was_training = refiner.training
    refiner.eval()
    run = FusedRefiner(refiner) if fused else refiner
    try:
        for y0 in range(0, height, tile):
            for x0 in range(0, width, tile):
                ys, xs = max(0, y0 - halo), max(0, x0 - halo)
                ye, xe = min(height, y0 + tile + halo), min(width, x0 + tile + halo)
                out = run(d_raw[..., ys:ye, xs:xe], cost_volume[..., ys:ye, xs:xe], support[..., ys:ye, xs:xe])
                yk, xk = min(tile, height - y0), min(tile, width - x0)
                kept = (..., slice(y0 - ys, y0 - ys + yk), slice(x0 - xs, x0 - xs + xk))  # in the window
                place = (..., slice(y0, y0 + yk), slice(x0, x0 + xk))  # in the frame
                disparity[place], p_out[place] = out.disparity[kept], out.p_out[kept]
    finally:
        refiner.train(was_training)
    return disparity, p_out


class StereoPipeline(nn.Module):
    """The semi-dense pipeline: coarse-to-fine ZNCC matching, then Bayesian refinement.

    Args:
        refiner: a trained :class:`~kstereo.models.BayesianRefiner`.
        max_disparity: matcher range (inclusive); below the image width.
        threshold: pixels with ``p_out <= threshold`` are validated.
        window, levels: matcher settings (the refiner's radius sets the matcher's).
        tile: refine in tiles of this size (bounded memory, same result); ``None``: whole frame.
        fused: run the refiner through :class:`~kstereo.models.FusedRefiner` (same result,
            ~5x faster and ~10x less memory on a CPU); ``None``: fused on CPU tensors only,
            the layer-by-layer forward elsewhere (a GPU has the memory and runs whole-frame
            convolutions fast).

    Shape:
        - Input: left, right :math:`(B, C, H, W)` float in [0, 1], grey or colour (colour is
          matched as one window vector over the channels)
        - Output: :class:`PipelineResult`, four :math:`(B, 1, H, W)` tensors

    Example:
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), max_disparity=16, levels=2)
        >>> left = torch.rand(1, 1, 32, 48)
        >>> out = pipe(left, torch.roll(left, -4, dims=-1))
        >>> out.disparity.shape, out.validated.dtype
        (torch.Size([1, 1, 32, 48]), torch.bool)
    """

    def __init__(
        self,
        refiner: BayesianRefiner,
        max_disparity: int = 160,
        threshold: float = 0.05,
        window: int = 7,
        levels: int = 3,
        tile: int | None = None,
        fused: bool | None = None,
    ) -> None:
        super().__init__()
        check_probability(threshold, "threshold")
        self.refiner = refiner.eval()
        self.matcher = HierarchicalZNCCMatcher(max_disparity, window, levels, refiner.radius)
        self.threshold = float(threshold)
        if tile is not None:
            _tile_grid(refiner, tile)  # reject a bad tile now, not at the first frame
        self.tile = tile
        self.fused = fused

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        max_disparity: int = 160,
        threshold: float = 0.05,
        device: str | torch.device | None = None,
        **options: Any,
    ) -> StereoPipeline:
        """Build from shipped weights or a Lightning checkpoint (loaded with ``weights_only=True``).

        ``options`` go to the constructor; the matcher's ``window`` and ``levels`` default to
        the ones the weights were trained with.
        """
        from kstereo.training.checkpoint import load_state_dict_strict

        config, state = _load_weights(Path(path))
        refiner = BayesianRefiner(**config["model"])
        load_state_dict_strict(refiner, state, str(path))
        for key in ("window", "levels"):
            if key in config and key not in options:
                options[key] = config[key]
        pipe = cls(refiner, max_disparity, threshold, **options)
        return pipe.to(device) if device is not None else pipe

    @classmethod
    def from_pretrained(
        cls,
        max_disparity: int = 160,
        threshold: float = 0.05,
        device: str | torch.device | None = None,
        outlier_branch: bool = True,
        **options: Any,
    ) -> StereoPipeline:
        """The weights shipped in the package (trained on the built-in rendered data).

        ``options`` go to the constructor (``tile``, ``fused``, matcher ``window`` / ``levels``).
        """
        name = "refiner.pt" if outlier_branch else "refiner_no_outlier.pt"
        path = WEIGHTS_DIR / name
        if not path.is_file():
            raise FileNotFoundError(f"{path}: shipped weights missing from this installation")
        return cls.from_checkpoint(path, max_disparity, threshold, device, **options)

    @torch.no_grad()
    def forward(self, left: torch.Tensor, right: torch.Tensor) -> PipelineResult:
        match = self.matcher(left, right)  # checks the pair (shape, dtype, finite) itself
        fused = left.device.type == "cpu" if self.fused is None else self.fused
        dtype = self.refiner.stem[0].weight.dtype  # images of another float type still work
        inputs = tuple(t.to(dtype) for t in (match.disparity, match.cost_volume, match.support))
        if self.tile is not None:
            disparity, p_out = refine_tiled(self.refiner, *inputs, self.tile, fused=fused)
        else:
            out = FusedRefiner(self.refiner)(*inputs) if fused else self.refiner(*inputs)
            disparity, p_out = out.disparity, out.p_out
        return PipelineResult(disparity, p_out, match.disparity, p_out <= self.threshold)


def pretrained(outlier_branch: bool = True) -> BayesianRefiner:
    """The shipped refiner alone (eval mode)."""
    return StereoPipeline.from_pretrained(outlier_branch=outlier_branch).refiner


def model_card() -> dict[str, Any]:
    """Metadata stored beside the shipped weights (data, command, seed, metrics)."""
    path = WEIGHTS_DIR / "model_card.json"
    return json.loads(path.read_text()) if path.is_file() else {}
