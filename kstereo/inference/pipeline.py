"""Matcher + refiner for users: ``StereoPipeline.from_pretrained()(left, right)``."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn

from kstereo.core.checks import check_finite_number, check_probability
from kstereo.inference.tiling import refine_tiled, tile_halo
from kstereo.inference.weights import load_refiner, shipped_weights
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.cues import cue_map
from kstereo.matching.discontinuities import FULL_SEARCH_REACH, MIN_PEAK_MARGIN, check_screens, screen_p_out
from kstereo.matching.discontinuities import discontinuity_margin as discontinuity_margin_for
from kstereo.matching.propagation import propagate_match
from kstereo.matching.verification import MIN_FULL_SEARCH_MARGIN, _full_search_margin, verification_range
from kstereo.models import BayesianRefiner, FusedRefiner

__all__ = ["PipelineResult", "StereoPipeline", "pipeline_from_args", "pretrained"]


class PipelineResult(NamedTuple):
    """Refined ``disparity``, ``p_out``, the matcher's ``raw_disparity`` and the ``validated`` mask
    (``p_out <= threshold``, away from the raw map's discontinuities, not ambiguous and, with
    the full-search check, the range's best match)."""

    disparity: torch.Tensor
    p_out: torch.Tensor
    raw_disparity: torch.Tensor
    validated: torch.Tensor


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
        backend: the matcher's back end (``"auto"``: the numba kernel for CPU tensors, the
            PyTorch path on any other device; ``"torch"`` runs the device-agnostic path on a CPU).
        discontinuity_margin: pixels within this many px of a step of the raw disparity (window
            fattening) or of the frame's edge (a window over the border) are not validated,
            whatever their ``p_out`` (:mod:`kstereo.matching.discontinuities`); ``None``:
            ``window // 2``, how far a window reaches; 0: ``p_out`` alone decides.
        min_peak_margin: pixels whose coarsest-level peak margin (the ``peak_margin`` cue) is
            below this are not validated, whatever their ``p_out``: ambiguous matches, e.g. a
            repetitive texture matched at a wrong period
            (:data:`~kstereo.matching.discontinuities.MIN_PEAK_MARGIN`); 0: no such screen.
        min_full_search_margin: pixels whose raw disparity (+- 1 px) matches worse than this
            margin against the best other disparity of the whole range, and a quarter past it
            (:func:`~kstereo.matching.verification.verification_range`: surfaces nearer than
            the range), at full resolution are not validated
            (:mod:`kstereo.matching.verification`: where the coarse-to-fine search missed the
            best match). The default, 0
            (:data:`~kstereo.matching.verification.MIN_FULL_SEARCH_MARGIN`), asks for the best
            match; ``None`` skips the check. It costs a full search at full resolution:
            24.5-25 ms a 640x480 frame with 160 disparities (searched to 200) on this project's
            2-core CPU (the pipeline: 205-206 to 229-234 ms).
        full_search_reach: pixels within this many px of one the full-search check refuses are
            not validated either: window fattening beside a wrong raw surface
            (:func:`~kstereo.matching.discontinuities.screen_p_out`). The default 0 refuses the
            checked pixels alone; ``window // 2`` (3) trades density on the renders (``active``
            54% instead of 65% on validation scenes) for fewer gross errors on real scenes.
        propagation: rounds of hypothesis propagation after matching
            (:mod:`kstereo.matching.propagation`: neighbours' disparities re-tested at full
            resolution, against the coarsest level's window fattening); 0: none. On a CPU it
            costs 376 ms a 640x480 frame on 2 cores (473 ms on one); the shipped refiner was
            trained without it.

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
        backend: str = "auto",
        discontinuity_margin: int | None = None,
        propagation: int = 0,
        min_peak_margin: float = MIN_PEAK_MARGIN,
        min_full_search_margin: float | None = MIN_FULL_SEARCH_MARGIN,
        full_search_reach: int = FULL_SEARCH_REACH,
    ) -> None:
        super().__init__()
        check_screens(min_peak_margin, min_full_search_margin, full_search_reach)
        self.min_full_search_margin = min_full_search_margin
        self.full_search_reach = full_search_reach
        check_finite_number(propagation, "propagation", minimum=0, integer=True)
        self.propagation = propagation
        self.min_peak_margin = float(min_peak_margin)
        check_probability(threshold, "threshold")
        self.discontinuity_margin = discontinuity_margin_for(discontinuity_margin, window)
        self.refiner = refiner.eval()
        self.matcher = HierarchicalZNCCMatcher(max_disparity, window, levels, refiner.radius, backend=backend)
        self.threshold = float(threshold)
        if tile is not None:
            tile_halo(refiner, tile)  # reject a bad tile now, not at the first frame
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
        refiner, config = load_refiner(path)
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
        return cls.from_checkpoint(shipped_weights(outlier_branch), max_disparity, threshold, device, **options)

    @torch.no_grad()
    def forward(self, left: torch.Tensor, right: torch.Tensor) -> PipelineResult:
        return self._refine(self._match(left, right))

    @torch.no_grad()
    def _match(self, left: torch.Tensor, right: torch.Tensor) -> tuple:
        """The matcher's part: the refiner's inputs (in its dtype), the cues, ``d_raw`` and the
        screens' maps ``(peak margin, full-search margin)``, each ``None`` where not needed."""
        # the matcher checks the pair (shape, dtype, finite) itself
        if self.refiner.cue_channels or self.min_peak_margin:  # the screen reads the peak_margin cue
            match, cues = self.matcher.match_with_cues(left, right)
        else:
            match, cues = self.matcher(left, right), None
        if self.propagation:
            match, cues = propagate_match(self.matcher, left, right, match, cues, iterations=self.propagation)
        full = None
        if self.min_full_search_margin is not None:  # verifies the final raw map (the matcher checked the pair)
            d_max = verification_range(self.matcher.max_disparity, left.shape[-1])  # past the range: nearer surfaces
            full = _full_search_margin(left, right, match.disparity, d_max, self.matcher.window)
        dtype = self.refiner.stem[0].weight.dtype  # images of another float type still work
        inputs = tuple(t.to(dtype) for t in (match.disparity, match.cost_volume, match.support))
        peak = None if cues is None else cue_map(cues, "peak_margin")
        cues = cues.to(dtype) if cues is not None and self.refiner.cue_channels else None
        return inputs, cues, match.disparity, (peak, full)

    @torch.no_grad()
    def _refine(self, matched: tuple) -> PipelineResult:
        """The refiner's part, from :meth:`_match`'s output."""
        inputs, cues, raw, (peak, full) = matched
        fused = inputs[0].device.type == "cpu" if self.fused is None else self.fused
        if self.tile is not None:
            disparity, p_out = refine_tiled(self.refiner, *inputs, self.tile, fused=fused, cues=cues)
        else:
            out = FusedRefiner(self.refiner)(*inputs, cues) if fused else self.refiner(*inputs, cues)
            disparity, p_out = out.disparity, out.p_out
        screened = screen_p_out(
            p_out,
            raw,
            self.discontinuity_margin,
            peak,
            self.min_peak_margin,
            full,
            self.min_full_search_margin,
            self.full_search_reach,
        )
        validated = screened <= self.threshold
        return PipelineResult(disparity, p_out, raw, validated)

    def stream(
        self, pairs: Iterable[tuple[torch.Tensor, torch.Tensor] | BaseException], return_exceptions: bool = False
    ) -> Iterator[PipelineResult | BaseException]:
        """Results of a sequence of pairs, in order, matching frame ``k + 1`` in a worker thread
        while frame ``k`` is refined (numba kernels and torch operations release the GIL).

        Each result equals ``self(left, right)``. At most two frames are in flight, so memory
        stays that of two frames whatever the length of ``pairs`` (any iterable: a generator
        that reads files or a camera is consumed one pair ahead). Call
        :func:`~kstereo.core.memory.reuse_freed_memory` once beforehand so that a frame's freed
        buffers serve the next one instead of being faulted in afresh (it changes the whole
        process, so the pipeline does not do it for you).

        Args:
            pairs: ``(left, right)`` tensors as for :meth:`forward`.
            return_exceptions: yield a frame's error (``ValueError``, ``TypeError``, ``OSError``)
                in place of its result and go on; an exception given in ``pairs`` (a pair that
                could not be read) is passed through the same way. Otherwise the first error is raised.

        Example:
            >>> pipe = StereoPipeline(BayesianRefiner(radius=2), max_disparity=16, levels=2)
            >>> pairs = [(f, torch.roll(f, -4, dims=-1)) for f in torch.rand(3, 1, 1, 32, 48)]
            >>> results = list(pipe.stream(pairs))
            >>> len(results), torch.equal(results[2].disparity, pipe(*pairs[2]).disparity)
            (3, True)
        """
        errors = (ValueError, TypeError, OSError) if return_exceptions else ()

        def match(item) -> tuple:
            if isinstance(item, BaseException):
                return item
            try:
                return self._match(*item)
            except errors as err:
                return err

        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="kstereo-match") as worker:
            pending: Future | None = None
            for item in pairs:
                nxt = worker.submit(match, item)
                if pending is not None:
                    yield self._finish(pending.result(), errors)
                pending = nxt
            if pending is not None:
                yield self._finish(pending.result(), errors)

    def _finish(self, matched, errors: tuple) -> PipelineResult | BaseException:
        if isinstance(matched, BaseException):
            if isinstance(matched, errors):
                return matched
            raise matched
        try:
            return self._refine(matched)
        except errors as err:
            return err


def pretrained(outlier_branch: bool = True) -> BayesianRefiner:
    """The shipped refiner alone (eval mode)."""
    return StereoPipeline.from_pretrained(outlier_branch=outlier_branch).refiner


def pipeline_from_args(args: Any, max_disparity: int | None) -> StereoPipeline:
    """The pipeline the command lines ask for: ``--checkpoint`` (default: the shipped weights),
    ``--threshold``, ``--device``, ``--tile``, ``--propagation``, ``--min-peak-margin`` and
    ``--min-full-search-margin`` and ``--full-search-reach`` (``args`` is their
    :class:`argparse.Namespace`; the last two may be absent).

    Example:
        >>> from argparse import Namespace
        >>> args = Namespace(checkpoint=None, threshold=0.05, device="cpu", tile=None, propagation=0,
        ...                  min_peak_margin=0.2, min_full_search_margin=0.0)
        >>> pipe = pipeline_from_args(args, 64)
        >>> pipe.matcher.max_disparity, pipe.min_peak_margin, pipe.min_full_search_margin
        (64, 0.2, 0.0)
    """
    options = {
        "tile": args.tile,
        "propagation": args.propagation,
        "min_peak_margin": args.min_peak_margin,
        "min_full_search_margin": getattr(args, "min_full_search_margin", MIN_FULL_SEARCH_MARGIN),
        "full_search_reach": getattr(args, "full_search_reach", FULL_SEARCH_REACH),
    }
    if args.checkpoint:
        return StereoPipeline.from_checkpoint(args.checkpoint, max_disparity, args.threshold, args.device, **options)
    return StereoPipeline.from_pretrained(max_disparity, args.threshold, args.device, **options)
