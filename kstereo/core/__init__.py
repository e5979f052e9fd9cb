"""Small shared utilities: input validation used by every layer."""

from kstereo.core.checks import check_finite_number, check_float_tensor, check_same_shape, check_shape

__all__ = ["check_finite_number", "check_float_tensor", "check_same_shape", "check_shape"]
