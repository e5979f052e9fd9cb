"""Matcher + refiner for users: ``StereoPipeline.from_pretrained()(left, right)``."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import fields
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn

from kstereo.core.checks import check_finite_number
from kstereo.inference.selection import Selection
from kstereo.inference.tiling import refine_tiled, tile_halo
from kstereo.inference.weights import load_refiner, shipped_weights
from kstereo.matching import HierarchicalZNCCMatcher, MatchResult
from kstereo.matching.cues import cue_map
from kstereo.matching.propagation import propagate_match
from kstereo.matching.verification import full_search_margin, verification_range
from kstereo.models import BayesianRefiner, FusedRefiner

__all__ = ["MatchStage", "PipelineResult", "StereoPipeline", "pipeline_from_args", "pretrained", "selection_from_args"]


class MatchStage(NamedTuple):
    """What the matching stage gives the refiner and the selection, at the matcher's precision.

    ``match`` is the matcher's :class:`~kstereo.matching.MatchResult` (after propagation);
    ``cues`` the :data:`~kstereo.matching.cues.CUE_NAMES` stack, ``peak_margin`` its
    ``peak_margin`` channel and ``full_search_margin`` the full-resolution check
    (:func:`~kstereo.matching.verification.full_search_margin`), each ``None`` where neither
    the refiner nor the selection reads it.
    """

    match: MatchResult
    cues: torch.Tensor | None
    peak_margin: torch.Tensor | None
    full_search_margin: torch.Tensor | None


class PipelineResult(NamedTuple):
    """Refined ``disparity``, ``p_out``, the matcher's ``raw_disparity`` and the ``validated``
    mask (the semi-dense map, :class:`~kstereo.inference.selection.Selection`); ``screened`` is
    what the map thresholds (``validated`` is ``screened <= threshold``) and ``stage`` the
    :class:`MatchStage` it was refined from.

    With a calibrated selection (weights that store a screen calibration) ``p_out`` is the probability
    that the refined disparity is off by more than a pixel, the screens' evidence included, and
    ``screened`` is ``p_out``: the map is ``p_out <= threshold``. With hard screens ``p_out``
    is the refiner's and ``screened`` holds ``inf`` where a screen refused the pixel."""

    disparity: torch.Tensor
    p_out: torch.Tensor
    raw_disparity: torch.Tensor
    validated: torch.Tensor
    screened: torch.Tensor | None = None
    stage: MatchStage | None = None


class StereoPipeline(nn.Module):
    """The semi-dense pipeline: match -> refine -> select.

    1. **Match**: coarse-to-fine ZNCC (:class:`~kstereo.matching.HierarchicalZNCCMatcher`),
       optionally hypothesis propagation, the confidence cues and the full-search check the
       selection reads (:meth:`match`).
    2. **Refine**: the :class:`~kstereo.models.BayesianRefiner`'s single-pass prediction,
       whatever the module's mode (:meth:`refine`).
    3. **Select**: ``p_out <= threshold`` and the screens of the
       :class:`~kstereo.inference.selection.Selection`.

    Evaluation, the command lines and the benchmarks all run this object, so the figures we
    report are those of the map users get.

    Args:
        refiner: a trained :class:`~kstereo.models.BayesianRefiner`.
        max_disparity: matcher range (inclusive); below the image width.
        selection: the semi-dense map's settings; ``None``: the defaults of
            :class:`~kstereo.inference.selection.Selection` (built here from a bare refiner,
            they are hard screens: a folded calibration comes with weights files that store
            one, :meth:`from_checkpoint`).
        window, levels: matcher settings (the refiner's radius sets the matcher's).
        tile: refine in tiles of this size (bounded memory, same result); ``None``: whole frame.
        fused: run the refiner through :class:`~kstereo.models.FusedRefiner` (same result,
            faster and with far less memory on a CPU); ``None``: fused on CPU tensors only, the
            layer-by-layer prediction elsewhere (a GPU runs whole-frame convolutions fast).
        backend: the matcher's back end (``"auto"``: the numba kernel for CPU tensors, the
            PyTorch path on any other device; ``"torch"`` runs the device-agnostic path on a CPU).
        propagation: rounds of hypothesis propagation after matching
            (:mod:`kstereo.matching.propagation`: neighbours' disparities re-tested at full
            resolution, against the coarsest level's window fattening); 0: none. The shipped
            refiner was trained without it.
        grey: match colour pairs as grey images (Kornia's luma) instead of one window vector
            over the channels; grey pairs are unchanged.
        candidates_only: refine only the pixels the map can validate, those no hard screen
            refuses whatever the refiner predicts (:meth:`~kstereo.inference.selection.Selection.candidates`);
            every other pixel gets the raw disparity and ``p_out = 1``, and the map is the same.
            The fused refiner then runs its per-pixel layers on those pixels alone (faster); a
            calibrated selection refines every pixel, as any may count. ``False``: refine
            every pixel (the network's ``p_out`` everywhere, e.g. to study or calibrate it).

    Shape:
        - Input: left, right :math:`(B, C, H, W)` float in [0, 1], grey or colour (colour is
          matched as one window vector over the channels)
        - Output: :class:`PipelineResult` of :math:`(B, 1, H, W)` tensors

    Example:
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), max_disparity=16, levels=2)
        >>> left = torch.rand(1, 1, 32, 48)
        >>> out = pipe(left, torch.roll(left, -4, dims=-1))
        >>> out.disparity.shape, out.validated.dtype
        (torch.Size([1, 1, 32, 48]), torch.bool)
        >>> torch.equal(out.validated, out.screened <= pipe.selection.threshold)
        True
    """

    def __init__(
        self,
        refiner: BayesianRefiner,
        max_disparity: int = 160,
        selection: Selection | None = None,
        window: int = 7,
        levels: int = 3,
        tile: int | None = None,
        fused: bool | None = None,
        backend: str = "auto",
        propagation: int = 0,
        grey: bool = False,
        candidates_only: bool = True,
    ) -> None:
        super().__init__()
        if selection is None:
            selection = Selection()
        if not isinstance(selection, Selection):
            raise TypeError(f"selection must be a kstereo.inference.Selection, got {type(selection).__name__}")
        check_finite_number(propagation, "propagation", minimum=0, integer=True)
        selection = selection.with_stored_calibration(None)  # a bare refiner has no stored calibration
        selection.check(window)  # a bad margin, or screens the calibration was not fitted with, are refused now
        self.selection = selection
        self.refiner = refiner.eval()
        self.matcher = HierarchicalZNCCMatcher(max_disparity, window, levels, refiner.radius, backend=backend)
        if tile is not None:
            tile_halo(refiner, tile)  # reject a bad tile now, not at the first frame
        self.tile, self.fused, self.propagation = tile, fused, propagation
        for name, flag in (("grey", grey), ("candidates_only", candidates_only)):
            if not isinstance(flag, bool):
                raise TypeError(f"{name} must be True or False, got {flag!r}")
        self.grey, self.candidates_only = grey, candidates_only
        self._options = {
            "window": window,
            "levels": levels,
            "tile": tile,
            "fused": fused,
            "backend": backend,
            "grey": grey,
            "candidates_only": candidates_only,
        }

    @property
    def threshold(self) -> float:
        """The selection's ``p_out`` threshold."""
        return self.selection.threshold

    @property
    def max_disparity(self) -> int:
        return self.matcher.max_disparity

    def with_range(self, max_disparity: int) -> StereoPipeline:
        """The same pipeline (the same refiner object, settings and selection) searching
        ``0..max_disparity``: one per range of a dataset whose scenes give their own.

        Example:
            >>> pipe = StereoPipeline(BayesianRefiner(), 64, window=5)
            >>> other = pipe.with_range(32)
            >>> other.max_disparity, other.matcher.window, other.refiner is pipe.refiner
            (32, 5, True)
        """
        if max_disparity == self.max_disparity:
            return self
        options = {**self._options, "propagation": self.propagation}
        other = StereoPipeline(self.refiner, max_disparity, self.selection, **options)
        return other.to(next(self.refiner.parameters()).device)

    def settings(self) -> dict:
        """JSON-ready settings of the matcher, the propagation and the selection (resolved).

        Example:
            >>> StereoPipeline(BayesianRefiner(), 64).settings()["discontinuity_margin"]
            2
        """
        matcher = self.matcher
        return {
            "max_disparity": matcher.max_disparity,
            "window": matcher.window,
            "levels": matcher.levels,
            "propagation": self.propagation,
            "grey": self.grey,
            **self.selection.settings(matcher.window),
        }

    @property
    def matching_key(self) -> tuple:
        """What ``match(..., all_maps=True)`` depends on: pipelines with equal keys can share it."""
        matcher = self.matcher
        settings = (matcher.max_disparity, matcher.window, matcher.levels, matcher.radius)
        return (*settings, self._options["backend"], self.propagation, self.grey)

    @property
    def refining_key(self) -> tuple:
        """What ``predict(stage, everywhere=True)`` depends on beside the stage: pipelines with
        equal keys (and an equal :attr:`matching_key`) refine alike and differ in their selection
        alone (which also decides the candidates of a plain :meth:`predict`)."""
        return (id(self.refiner), self.tile, self.fused)

    @property
    def _needs_cues(self) -> bool:
        return bool(self.refiner.cue_channels) or self.selection.needs_peak_margin

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        max_disparity: int = 160,
        selection: Selection | None = None,
        device: str | torch.device | None = None,
        **options: Any,
    ) -> StereoPipeline:
        """Build from shipped weights or a Lightning checkpoint (loaded with ``weights_only=True``).

        ``options`` go to the constructor; the matcher's ``window`` and ``levels`` default to
        the ones the weights were trained with. A selection that asks for the weights'
        calibration (``Selection(screen_calibration="weights")``, the default) gets the one stored with
        them (``screen_calibration`` in their meta), hard screens where they have none.

        Example:
            >>> pipe = StereoPipeline.from_pretrained(64)  # the shipped weights store none: hard screens
            >>> pipe.selection.calibrated, pipe.selection.screen_calibration
            (False, None)
        """
        refiner, config = load_refiner(path)
        for key in ("window", "levels"):
            if key in config and key not in options:
                options[key] = config[key]
        selection = (selection or Selection()).with_stored_calibration(config.get("screen_calibration"))
        pipe = cls(refiner, max_disparity, selection, **options)
        return pipe.to(device) if device is not None else pipe

    @classmethod
    def from_pretrained(
        cls,
        max_disparity: int = 160,
        selection: Selection | None = None,
        device: str | torch.device | None = None,
        outlier_branch: bool = True,
        **options: Any,
    ) -> StereoPipeline:
        """The weights shipped in the package (trained on the built-in rendered data).

        ``options`` go to the constructor (``tile``, ``fused``, matcher ``window`` / ``levels``).
        """
        return cls.from_checkpoint(shipped_weights(outlier_branch), max_disparity, selection, device, **options)

    @torch.no_grad()
    def forward(self, left: torch.Tensor, right: torch.Tensor) -> PipelineResult:
        return self.refine(self.match(left, right))

    @torch.no_grad()
    def match(self, left: torch.Tensor, right: torch.Tensor, all_maps: bool = False) -> MatchStage:
        """The matching stage of a pair: the refiner's inputs and the selection's maps (with
        ``all_maps``, the cues and both screens' maps whether or not this pipeline reads them:
        a stage that any pipeline of the same :attr:`matching_key` can refine and select from)."""
        # the matcher checks the pair (shape, dtype, finite) itself
        if self.grey:
            left, right = _grey(left), _grey(right)
        if self._needs_cues or all_maps:
            match, cues = self.matcher.match_with_cues(left, right)
        else:
            match, cues = self.matcher(left, right), None
        if self.propagation:
            match, cues = propagate_match(self.matcher, left, right, match, cues, iterations=self.propagation)
        full = None
        if self.selection.needs_full_search or all_maps:  # verifies the final raw map
            d_max = verification_range(self.matcher.max_disparity, left.shape[-1])  # past the range: nearer surfaces
            full = full_search_margin(left, right, match.disparity, d_max, self.matcher.window)
        peak = cue_map(cues, "peak_margin") if self.selection.needs_peak_margin or all_maps else None
        return MatchStage(match, cues, peak, full)

    @torch.no_grad()
    def refine(self, stage: MatchStage) -> PipelineResult:
        """The refining and selection stages, from :meth:`match`'s output."""
        candidates = self.candidates(stage) if self.candidates_only else None  # the screens, once
        return self.select(stage, *self._refined(stage, candidates), candidates=candidates)

    @torch.no_grad()
    def predict(self, stage: MatchStage, everywhere: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """The refiner's single-pass ``(disparity, p_out)`` of a stage, whatever the module's mode:
        of the selection's candidates alone with :attr:`candidates_only` (the raw disparity and
        ``p_out = 1`` elsewhere), unless ``everywhere``."""
        mask = None if everywhere or not self.candidates_only else self.candidates(stage)
        return self._refined(stage, mask)

    def candidates(self, stage: MatchStage) -> torch.Tensor | None:
        """The pixels of a stage that the map can validate (bool :math:`(B, 1, H, W)`), ``None``
        where any may (:meth:`~kstereo.inference.selection.Selection.candidates`).

        Example:
            >>> from kstereo.models import BayesianRefiner
            >>> pipe = StereoPipeline(BayesianRefiner(), 16, levels=2)
            >>> left = torch.rand(1, 1, 32, 48, generator=torch.Generator().manual_seed(0))
            >>> stage = pipe.match(left, torch.roll(left, -4, dims=-1))
            >>> pipe.candidates(stage).shape, bool(pipe.candidates(stage)[..., :2, :].any())  # the edge
            (torch.Size([1, 1, 32, 48]), False)
        """
        return self.selection.candidates(
            stage.match.disparity, self.matcher.window, stage.peak_margin, stage.full_search_margin
        )

    def _refined(self, stage: MatchStage, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        match = stage.match
        dtype = self.refiner.stem[0].weight.dtype  # images of another float type still work
        inputs = tuple(t.to(dtype) for t in match)
        cues = stage.cues.to(dtype) if stage.cues is not None and self.refiner.cue_channels else None
        if self.refiner.cue_channels and cues is None:
            raise ValueError("the stage holds no cues, which this pipeline's refiner reads: match with this pipeline")
        fused = inputs[0].device.type == "cpu" if self.fused is None else self.fused
        if self.tile is not None:
            return refine_tiled(self.refiner, *inputs, self.tile, fused=fused, cues=cues, mask=mask)
        if fused:
            out = FusedRefiner(self.refiner)(*inputs, cues, mask)
            return out.disparity, out.p_out
        out = self.refiner.predict(*inputs, cues)
        if mask is None:
            return out.disparity, out.p_out
        return torch.where(mask, out.disparity, inputs[0]), out.p_out.masked_fill(~mask, 1.0)

    def select(
        self, stage: MatchStage, disparity: torch.Tensor, p_out: torch.Tensor, candidates: torch.Tensor | None = None
    ) -> PipelineResult:
        """The selection stage: the validated map of refined ``disparity`` and ``p_out``.
        ``candidates``: the stage's :meth:`candidates` where already computed, so that the
        screens are not evaluated twice (``p_out`` then keeps where they pass, ``inf`` elsewhere)."""
        raw = stage.match.disparity
        if candidates is not None and not self.selection.calibrated:
            screened = torch.where(candidates, p_out, torch.full_like(p_out, float("inf")))
        else:
            screened = self.selection.screen(
                p_out, raw, self.matcher.window, stage.peak_margin, stage.full_search_margin
            )
        if self.selection.calibrated:  # one probability: the screens are in it
            p_out = screened
        return PipelineResult(disparity, p_out, raw, screened <= self.selection.threshold, screened, stage)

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
                return self.match(*item)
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
            return self.refine(matched)
        except errors as err:
            return err


def _grey(image: torch.Tensor) -> torch.Tensor:
    """A colour batch :math:`(B, 3, H, W)` as grey :math:`(B, 1, H, W)`; other channel counts as they are."""
    if image.dim() != 4 or image.shape[1] != 3:
        return image  # the matcher names a bad shape itself
    from kornia.color import rgb_to_grayscale

    return rgb_to_grayscale(image)


def pretrained(outlier_branch: bool = True) -> BayesianRefiner:
    """The shipped refiner alone (eval mode)."""
    return StereoPipeline.from_pretrained(outlier_branch=outlier_branch).refiner


def selection_from_args(args: Any) -> Selection:
    """The :class:`~kstereo.inference.selection.Selection` of the command lines' ``--threshold``,
    ``--discontinuity-margin``, ``--min-peak-margin``, ``--min-full-search-margin``,
    ``--full-search-reach`` and ``--hard-screens`` (``args`` is their
    :class:`argparse.Namespace`; an absent one takes the library's default: the weights'
    calibration, hard screens with ``--hard-screens``).

    Example:
        >>> from argparse import Namespace
        >>> selection = selection_from_args(Namespace(threshold=0.1, min_peak_margin=0.2))
        >>> selection.threshold, selection.min_peak_margin, selection == Selection(0.1, min_peak_margin=0.2)
        (0.1, 0.2, True)
    """
    defaults = Selection()
    chosen = {f.name: getattr(args, f.name, getattr(defaults, f.name)) for f in fields(Selection)}
    if getattr(args, "hard_screens", False):
        chosen["screen_calibration"] = None
    return Selection(**chosen)


def pipeline_from_args(args: Any, max_disparity: int | None, checkpoint: str | None = None) -> StereoPipeline:
    """The pipeline the command lines ask for: ``--checkpoint`` (default: the shipped weights;
    ``checkpoint`` overrides it), ``--device``, ``--tile``, ``--propagation``, ``--grey``,
    ``--refine-everywhere`` and the selection's options (:func:`selection_from_args`).

    Example:
        >>> from argparse import Namespace
        >>> args = Namespace(checkpoint=None, threshold=0.05, device="cpu", tile=None, propagation=0,
        ...                  min_peak_margin=0.2, min_full_search_margin=0.0, hard_screens=True)
        >>> pipe = pipeline_from_args(args, 64)
        >>> pipe.matcher.max_disparity, pipe.selection.min_peak_margin, pipe.selection.min_full_search_margin
        (64, 0.2, 0.0)
    """
    options = {
        "tile": getattr(args, "tile", None),
        "propagation": getattr(args, "propagation", 0),
        "grey": bool(getattr(args, "grey", False)),
        "candidates_only": not getattr(args, "refine_everywhere", False),
    }
    selection = selection_from_args(args)
    device = getattr(args, "device", None)
    path = checkpoint or getattr(args, "checkpoint", None)
    if path:
        return StereoPipeline.from_checkpoint(path, max_disparity, selection, device, **options)
    return StereoPipeline.from_pretrained(max_disparity, selection, device, **options)
