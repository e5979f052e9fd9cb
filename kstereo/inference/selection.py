"""The selection stage: which refined pixels form the semi-dense map.

The pipeline reads as match -> refine -> select. The refiner gives every pixel a ``p_out``;
:class:`Selection` turns it into the validated map with the screens that ``p_out`` does not
see by itself, each named by one setting:

- ``discontinuity_margin``: pixels near a step of the raw disparity or the frame's edge
  (window fattening, windows over the border; :mod:`kstereo.matching.discontinuities`);
- ``min_peak_margin``: ambiguous matches, whose coarsest-level full search found a rival peak
  almost as high as the best (the ``peak_margin`` cue). Such a wrong period of a repetitive
  texture is consistent over a whole surface, with a strong peak at the finest level, and the
  refiner validates it. Chosen on renders alone, 0.2 kept the renders' gross share within the
  5% that ``p_out <= 0.05`` promises, but on real scenes it refused most good pixels (real
  validation: 16% density at 1.7% gross). Re-decided on renders + real validation scenes by a
  rule fixed beforehand (``docs/results/real_scenes.md``), the default is now off
  (:data:`MIN_PEAK_MARGIN` = 0), with the full-search reach below taking its place;
- ``min_full_search_margin`` and ``full_search_reach``: pixels whose raw disparity is not the
  best match of the whole range at full resolution, and their neighbours
  (:mod:`kstereo.matching.verification`).

One object holds these settings for the pipeline, the command lines, the evaluation and the
training's validation, so the map a user gets and the figures we report are selected alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from kstereo.core.checks import check_finite_number, check_probability, check_shape
from kstereo.matching.discontinuities import dilate_mask, discontinuity_margin, near_discontinuity, near_frame_edge
from kstereo.matching.verification import MIN_FULL_SEARCH_MARGIN

__all__ = ["FULL_SEARCH_REACH", "MIN_PEAK_MARGIN", "Selection", "check_screens", "screen_p_out"]

#: Pixels whose coarsest-level peak margin is below this are never validated: 0, no such screen
#: (re-decided on real validation scenes, see above; 0.2 was the renders' choice).
MIN_PEAK_MARGIN = 0.0

#: The default reach of the full-search check's refusals (:func:`screen_p_out`): ``None``, half
#: the matcher's window (3 px for the shipped weights), the fattening reach of the refused pixels
#: (0 where the check is off). Re-decided on renders + real validation scenes
#: (``docs/results/real_scenes.md``): 0 (the refused pixels alone) let 1.0% of the real
#: validated pixels be off by more than 1 px, 3 px 0.76%.
FULL_SEARCH_REACH = None


def check_screens(
    min_peak_margin: float, min_full_search_margin: float | None, full_search_reach: int | None
) -> None:
    """Check the settings of :func:`screen_p_out`'s screens: a peak margin of at least 0, a
    full-search margin in [-2, 2] (ZNCC differences) or ``None`` (no check), and a whole reach
    of at least 0 px that needs the check (``None``: :class:`Selection`'s default).

    Example:
        >>> check_screens(0.2, 0.0, 3)
        >>> check_screens(0.2, None, 3)
        Traceback (most recent call last):
        ...
        ValueError: full_search_reach > 0 needs the full-search check: min_full_search_margin is None
    """
    check_finite_number(min_peak_margin, "min_peak_margin", minimum=0.0)
    if min_full_search_margin is not None:
        check_finite_number(min_full_search_margin, "min_full_search_margin", minimum=-2.0, maximum=2.0)
    if full_search_reach is None:
        return
    check_finite_number(full_search_reach, "full_search_reach", minimum=0, integer=True)
    if full_search_reach and min_full_search_margin is None:
        raise ValueError("full_search_reach > 0 needs the full-search check: min_full_search_margin is None")


def _check_map(x: torch.Tensor, name: str, like: torch.Tensor) -> None:
    check_shape(x, name, ["B", "1", "H", "W"])
    if x.shape != like.shape:
        raise ValueError(f"{name} {tuple(x.shape)} must have p_out's shape {tuple(like.shape)}")


def screen_p_out(
    p_out: torch.Tensor,
    disparity: torch.Tensor,
    margin: int,
    peak_margin: torch.Tensor | None = None,
    min_peak_margin: float = 0.0,
    full_search_margin: torch.Tensor | None = None,
    min_full_search_margin: float | None = None,
    full_search_reach: int = 0,
) -> torch.Tensor:
    """``p_out`` where a pixel may be validated, ``inf`` within ``margin`` of a raw-disparity step
    or of the frame's edge (where the window hangs over the border), with ``peak_margin`` where
    it is below ``min_peak_margin`` (an ambiguous match) and, with ``full_search_margin``
    (:func:`~kstereo.matching.verification.full_search_margin`), where it is below
    ``min_full_search_margin`` (another disparity of the range matches better) or, with
    ``full_search_reach``, within that many px of such a pixel.

    The reach screens window fattening beside a wrong raw surface: where the coarse-to-fine
    search carried a foreground's disparity over the background, the full-resolution check
    refuses the background pixels whose windows see the background alone, but the ones within
    half a window of the true edge still match the foreground best and pass it. They lie within
    ``window // 2`` of a refused pixel, with no step of the raw map nearby.

    ``screen_p_out(...) <= threshold`` is the semi-dense map; ``margin=0``,
    ``min_peak_margin=0`` and ``min_full_search_margin=None`` return ``p_out``.

    Shape:
        - p_out, disparity, peak_margin, full_search_margin: :math:`(B, 1, H, W)`
        - Output: :math:`(B, 1, H, W)`

    Example:
        >>> d = torch.tensor([5.0, 5, 5, 5, 5, 9, 9, 9, 9, 9]).repeat(1, 1, 3, 1)  # 3 rows
        >>> screen_p_out(torch.zeros_like(d), d, 1)[0, 0, 1].tolist()  # the middle row
        [inf, 0.0, 0.0, inf, inf, inf, inf, 0.0, 0.0, inf]
        >>> margins = torch.full_like(d, 0.5)
        >>> margins[..., 1] = 0.1
        >>> screen_p_out(torch.zeros_like(d), d, 1, margins, 0.2)[0, 0, 1].tolist()
        [inf, inf, 0.0, inf, inf, inf, inf, 0.0, 0.0, inf]
        >>> d = torch.tensor([[[[5.0, 5, 5, 5, 9, 9, 9, 9]]]])
        >>> full = torch.tensor([[[[-0.1, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.0]]]])
        >>> p = torch.zeros_like(d)
        >>> screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.0)[0, 0, 0].tolist()
        [inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        >>> reach = {"full_search_margin": full, "min_full_search_margin": 0.0, "full_search_reach": 2}
        >>> screen_p_out(p, d, 0, **reach)[0, 0, 0].tolist()
        [inf, inf, inf, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    check_screens(min_peak_margin, min_full_search_margin, full_search_reach)
    if full_search_reach is None:
        raise ValueError("screen_p_out needs a whole full_search_reach (Selection.reach resolves its default)")
    refused = near_discontinuity(disparity, margin) | near_frame_edge(disparity, margin) if margin else None
    if min_peak_margin > 0:
        if peak_margin is None:
            raise ValueError("min_peak_margin > 0 needs the peak_margin map (the matcher's peak_margin cue)")
        _check_map(peak_margin, "peak_margin", p_out)
        ambiguous = peak_margin < min_peak_margin
        refused = ambiguous if refused is None else refused | ambiguous
    if min_full_search_margin is not None:
        if full_search_margin is None:
            raise ValueError("min_full_search_margin needs the full_search_margin map (kstereo.matching.verification)")
        _check_map(full_search_margin, "full_search_margin", p_out)
        beaten = full_search_margin < min_full_search_margin
        if full_search_reach:
            beaten = dilate_mask(beaten, full_search_reach)
        refused = beaten if refused is None else refused | beaten
    if refused is None:
        return p_out
    return torch.where(refused, torch.full_like(p_out, float("inf")), p_out)


@dataclass(frozen=True)
class Selection:
    """The semi-dense map's settings: ``p_out <= threshold`` and the screens beside it.

    Args:
        threshold: pixels with ``p_out <= threshold`` (and past every screen) are validated.
        discontinuity_margin: pixels within this many px of a step of the raw disparity or of
            the frame's edge are not validated; ``None``: the matcher's ``window // 2``, how far
            a window reaches; 0: no such screen.
        min_peak_margin: pixels whose coarsest-level peak margin is below this are not
            validated (:data:`MIN_PEAK_MARGIN`); 0: no such screen.
        min_full_search_margin: pixels whose raw disparity (+- 1 px) matches worse than this
            margin against the best other disparity of the whole range (and a quarter past it)
            at full resolution are not validated; the default 0 asks for the best match;
            ``None`` skips the check (and its full search).
        full_search_reach: pixels within this many px of one the full-search check refuses are
            not validated either; ``None`` (:data:`FULL_SEARCH_REACH`): the matcher's
            ``window // 2`` with the check, 0 without.

    Example:
        >>> selection = Selection(min_full_search_margin=None)
        >>> p = torch.tensor([[[[0.01, 0.2, 0.04, 0.0]]]])
        >>> selection.validated(p, torch.full_like(p, 5.0), window=1).tolist()
        [[[[True, False, True, True]]]]
        >>> Selection(threshold=1.5)
        Traceback (most recent call last):
        ...
        ValueError: threshold must be in [0, 1], got 1.5
    """

    threshold: float = 0.05
    discontinuity_margin: int | None = None
    min_peak_margin: float = MIN_PEAK_MARGIN
    min_full_search_margin: float | None = MIN_FULL_SEARCH_MARGIN
    full_search_reach: int | None = FULL_SEARCH_REACH

    def __post_init__(self) -> None:
        check_probability(self.threshold, "threshold")
        if self.discontinuity_margin is not None:
            check_finite_number(self.discontinuity_margin, "discontinuity_margin", minimum=0, integer=True)
        check_screens(self.min_peak_margin, self.min_full_search_margin, self.full_search_reach)
        object.__setattr__(self, "threshold", float(self.threshold))
        object.__setattr__(self, "min_peak_margin", float(self.min_peak_margin))

    @property
    def needs_peak_margin(self) -> bool:
        """Whether :meth:`screen` reads the ``peak_margin`` cue."""
        return self.min_peak_margin > 0

    @property
    def needs_full_search(self) -> bool:
        """Whether :meth:`screen` reads the full-search margin (a full search per frame)."""
        return self.min_full_search_margin is not None

    def margin(self, window: int) -> int:
        """The discontinuity margin for a matcher of this ``window``."""
        return discontinuity_margin(self.discontinuity_margin, window)

    def reach(self, window: int) -> int:
        """The full-search reach for a matcher of this ``window`` (0 without the check)."""
        if self.full_search_reach is not None:
            return self.full_search_reach
        return window // 2 if self.needs_full_search else 0

    def screen(
        self,
        p_out: torch.Tensor,
        raw_disparity: torch.Tensor,
        window: int,
        peak_margin: torch.Tensor | None = None,
        full_search_margin: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``p_out`` with ``inf`` where a screen refuses the pixel (:func:`screen_p_out`)."""
        return screen_p_out(
            p_out,
            raw_disparity,
            self.margin(window),
            peak_margin,
            self.min_peak_margin,
            full_search_margin,
            self.min_full_search_margin,
            self.reach(window),
        )

    def validated(self, p_out: torch.Tensor, raw_disparity: torch.Tensor, window: int, **maps) -> torch.Tensor:
        """The semi-dense map's mask: :meth:`screen` ``<= threshold``."""
        return self.screen(p_out, raw_disparity, window, **maps) <= self.threshold

    def settings(self, window: int) -> dict:
        """JSON-ready settings, the discontinuity margin resolved for ``window``."""
        return {**asdict(self), "discontinuity_margin": self.margin(window), "full_search_reach": self.reach(window)}

    def describe(self, window: int) -> str:
        """The rule in words, for reports.

        Example:
            >>> Selection(min_peak_margin=0.2, min_full_search_margin=None).describe(7)
            'p_out <= 0.05, more than 3 px from a step of the raw disparity or the frame edge, peak margin >= 0.2'
        """
        margin = self.margin(window)
        parts = [f"p_out <= {self.threshold}"]
        if margin:
            parts.append(f"more than {margin} px from a step of the raw disparity or the frame edge")
        if self.min_peak_margin:
            parts.append(f"peak margin >= {self.min_peak_margin}")
        if self.min_full_search_margin is not None:
            reach = f" within {self.reach(window)} px" if self.reach(window) else ""
            parts.append(f"full-search margin >= {self.min_full_search_margin}{reach}")
        return ", ".join(parts)
