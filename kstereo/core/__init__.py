"""Small shared utilities: input checks, atomic writes, the closing lines of the command lines
(what they wrote), temporary module modes and the reuse of freed memory between frames."""

from kstereo.core.checks import (
    check_finite_number,
    check_float_tensor,
    check_odd,
    check_probability,
    check_same_shape,
    check_shape,
)
from kstereo.core.files import atomic_write
from kstereo.core.memory import freed_memory_reused, reuse_freed_memory
from kstereo.core.modes import eval_mode
from kstereo.core.report_lines import print_written, shell_command, written_lines

__all__ = [
    "atomic_write",
    "check_finite_number",
    "check_float_tensor",
    "check_odd",
    "check_probability",
    "check_same_shape",
    "check_shape",
    "eval_mode",
    "freed_memory_reused",
    "print_written",
    "reuse_freed_memory",
    "shell_command",
    "written_lines",
]
