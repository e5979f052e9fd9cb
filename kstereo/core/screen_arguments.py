"""The semi-dense map's screens as command-line options, shared by ``refine`` and ``evaluate``.

Plain argparse and literals only: the command lines parse their arguments before importing
torch. The defaults equal the library's (``MIN_PEAK_MARGIN`` in
:mod:`kstereo.matching.discontinuities`, ``MIN_FULL_SEARCH_MARGIN`` in
:mod:`kstereo.matching.verification`; the tests check that they agree).
"""

from __future__ import annotations

import argparse

__all__ = ["add_screen_arguments", "full_search_margin_setting"]


def full_search_margin_setting(text: str) -> float | None:
    """``--min-full-search-margin``'s value: a margin in [-2, 2], or ``off`` (``None``: no check).

    Example:
        >>> full_search_margin_setting("0"), full_search_margin_setting("off")
        (0.0, None)
    """
    if text.strip().lower() in ("off", "none"):
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a margin in [-2, 2] or 'off', got {text!r}") from None
    if not -2.0 <= value <= 2.0:
        raise argparse.ArgumentTypeError(f"the margin must be in [-2, 2] (ZNCC differences), got {value}")
    return value


def add_screen_arguments(parser: argparse.ArgumentParser) -> None:
    """``--min-peak-margin`` and ``--min-full-search-margin``, with the library's defaults.

    Example:
        >>> parser = argparse.ArgumentParser()
        >>> add_screen_arguments(parser)
        >>> args = parser.parse_args(["--min-full-search-margin", "off"])
        >>> args.min_peak_margin, args.min_full_search_margin
        (0.2, None)
    """
    parser.add_argument(
        "--min-peak-margin",
        type=float,
        default=0.2,
        help="never validate pixels whose coarsest-level peak margin is below this (ambiguous matches; "
        "default 0.2); 0: no such screen",
    )
    parser.add_argument(
        "--min-full-search-margin",
        type=full_search_margin_setting,
        default=0.0,
        help="never validate pixels that another disparity of the whole range matches better than this "
        "margin at full resolution (kstereo.matching.verification; default 0: the raw disparity must be "
        "the range's best); 'off': no such check (35 ms faster a 640x480 frame)",
    )
