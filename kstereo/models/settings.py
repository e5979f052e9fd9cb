"""Checks of :class:`~kstereo.models.BayesianRefiner`'s settings, with messages that name them."""

from __future__ import annotations

from collections.abc import Sequence

from kstereo.core.checks import check_finite_number


def evidence_weights(calibration: Sequence[float], cue_channels: int) -> list[float]:
    """The evidence weights after ``(scale, shift)`` in ``p_out_calibration``; checks the length."""
    calibration = [float(v) for v in calibration]
    if len(calibration) not in (2, cue_channels + 3):
        raise ValueError(
            f"p_out_calibration must be (scale, shift) or (scale, shift) and {cue_channels + 1} evidence weights "
            f"(the {cue_channels} cues, then |delta|), got {len(calibration)} values"
        )
    for value in calibration[2:]:
        check_finite_number(value, "p_out_calibration evidence weight")
    return calibration[2:]


def check_widths(
    regression: tuple,
    hardswish: tuple,
    outlier: tuple,
    variational_regression: int,
    variational_outlier: int,
    branch: bool,
) -> None:
    """Check the layer widths of :class:`~kstereo.models.BayesianRefiner`.

    Args:
        regression, hardswish, outlier: the ``*_channels`` settings.
        variational_regression, variational_outlier: how many of those layers are variational.
        branch: whether the refiner has an outlier branch.

    Raises:
        ValueError: if a width or count does not fit the architecture.
    """
    if len(regression) != 2:
        raise ValueError(f"regression_channels must name the 2 shared layers, got {regression}")
    if not 0 <= variational_regression <= len(hardswish):
        raise ValueError(f"variational_regression must be in [0, {len(hardswish)}], got {variational_regression}")
    if branch and (not outlier or outlier[-1] != 25):
        raise ValueError(f"outlier_channels must end with the head's 25 inputs, got {outlier}")
    if branch and not 0 <= variational_outlier <= len(outlier):
        raise ValueError(f"variational_outlier must be in [0, {len(outlier)}], got {variational_outlier}")
