"""Kornia-style input checks that raise one clear error naming the problem.

They raise ``TypeError`` for a wrong type or dtype and ``ValueError`` for a wrong shape or
value, so user code can catch them with the standard exceptions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

__all__ = [
    "check_finite_number",
    "check_float_tensor",
    "check_odd",
    "check_probability",
    "check_same_shape",
    "check_shape",
]


def check_shape(x: object, name: str, pattern: Sequence[str]) -> None:
    """Check that ``x`` is a tensor whose shape matches ``pattern``.

    Args:
        x: the object to check.
        name: how the error message names it.
        pattern: one entry per dimension; a digit string fixes that size, any other string
            (``"B"``, ``"H"``) matches any size.

    Example:
        >>> check_shape(torch.zeros(2, 1, 4, 5), "disparity", ["B", "1", "H", "W"])
        >>> check_shape(torch.zeros(2, 3, 4, 5), "disparity", ["B", "1", "H", "W"])
        Traceback (most recent call last):
        ...
        ValueError: disparity must have shape (B, 1, H, W), got (2, 3, 4, 5)
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    wanted = "(" + ", ".join(pattern) + ")"
    if x.dim() != len(pattern):
        raise ValueError(f"{name} must have shape {wanted}, got {tuple(x.shape)}")
    for size, want in zip(x.shape, pattern, strict=True):
        if want.isdigit() and size != int(want):
            raise ValueError(f"{name} must have shape {wanted}, got {tuple(x.shape)}")


def check_float_tensor(x: torch.Tensor, name: str) -> None:
    """Check that ``x`` holds floating-point values (integer images must be scaled first).

    Example:
        >>> check_float_tensor(torch.zeros(1, dtype=torch.uint8), "left")
        Traceback (most recent call last):
        ...
        TypeError: left must be a floating-point tensor (scale 8/16-bit images to [0, 1] first), got torch.uint8
    """
    if not torch.is_floating_point(x):
        raise TypeError(
            f"{name} must be a floating-point tensor (scale 8/16-bit images to [0, 1] first), got {x.dtype}"
        )


def check_same_shape(a: torch.Tensor, b: torch.Tensor, name_a: str, name_b: str) -> None:
    """Check that two tensors have the same shape.

    Example:
        >>> check_same_shape(torch.zeros(1, 2), torch.zeros(1, 3), "left", "right")
        Traceback (most recent call last):
        ...
        ValueError: left and right must have the same shape, got (1, 2) and (1, 3)
    """
    if a.shape != b.shape:
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got {tuple(a.shape)} and {tuple(b.shape)}")


def _check_number(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number, got {type(value).__name__}")


def check_finite_number(
    value: object,
    name: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
    integer: bool = False,
    maximum: float | None = None,
) -> None:
    """Check that a setting is a finite number, optionally bounded.

    Args:
        value: the setting.
        name: how the error names it.
        minimum: lower bound, or ``None``.
        strict: the lower bound is exclusive.
        integer: the value must be an ``int``.
        maximum: inclusive upper bound, or ``None``.

    Example:
        >>> check_finite_number(0.5, "sigma_in", minimum=0.0, strict=True)
        >>> check_finite_number(float("nan"), "sigma_in")
        Traceback (most recent call last):
        ...
        ValueError: sigma_in must be a finite number, got nan
        >>> check_finite_number(3.0, "min_full_search_margin", minimum=-2.0, maximum=2.0)
        Traceback (most recent call last):
        ...
        ValueError: min_full_search_margin must be <= 2.0, got 3.0
    """
    _check_number(value, name)
    if integer and not isinstance(value, int):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value}")
    if minimum is not None and (value <= minimum if strict else value < minimum):
        relation = ">" if strict else ">="
        raise ValueError(f"{name} must be {relation} {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be <= {maximum}, got {value}")


def check_odd(value: object, name: str) -> None:
    """Check that a window or kernel size is a positive odd integer (it needs a centre pixel).

    Example:
        >>> check_odd(7, "window")
        >>> check_odd(4, "window")
        Traceback (most recent call last):
        ...
        ValueError: window must be odd, got 4
    """
    check_finite_number(value, name, minimum=1, integer=True)
    if value % 2 == 0:
        raise ValueError(f"{name} must be odd, got {value}")


def check_probability(value: object, name: str) -> None:
    """Check that a setting is a number in [0, 1] (a p_out threshold, a share of pixels).

    Example:
        >>> check_probability(0.05, "threshold")
        >>> check_probability(5, "threshold")
        Traceback (most recent call last):
        ...
        ValueError: threshold must be in [0, 1], got 5
    """
    _check_number(value, name)
    if not 0.0 <= value <= 1.0:  # False for NaN too
        raise ValueError(f"{name} must be in [0, 1], got {value}")
