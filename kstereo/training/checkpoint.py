"""Safe checkpoints: atomic writes, ``weights_only`` loading, architecture checks."""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from kstereo.core.files import atomic_write

__all__ = [
    "AtomicCheckpointIO",
    "CheckpointError",
    "architecture_mismatch",
    "check_checkpoint",
    "load_state_dict_strict",
]


class CheckpointError(ValueError):
    """A checkpoint cannot be used: unreadable, unsafe, or from another architecture."""


class AtomicCheckpointIO(TorchCheckpointIO):
    """Writes to a temporary file and renames it: a kill while saving keeps the old checkpoint."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options=None) -> None:
        with atomic_write(path) as tmp:
            torch.save(checkpoint, tmp)

    def load_checkpoint(self, path, map_location=None, weights_only=None):
        return safe_load(path, map_location)


def safe_load(path: str | Path, map_location: Any = "cpu") -> dict[str, Any]:
    """``torch.load(weights_only=True)`` with errors that name the file and what is wrong with it.

    Raises:
        CheckpointError: the file is missing, is not a PyTorch file at all (random bytes, an
            image, a truncated download), or carries pickled objects beyond tensors and plain
            data, which could run code.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    with open(path, "rb") as handle:
        magic = handle.read(2)
    # torch.save writes a zip archive; the legacy format starts with a pickle protocol byte
    if not (zipfile.is_zipfile(path) or magic[:1] == b"\x80"):
        raise CheckpointError(f"{path}: not a checkpoint (neither PyTorch's zip format nor a legacy torch file)")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "weights only" not in str(err).lower():
            raise CheckpointError(f"{path}: not a readable checkpoint ({str(err).splitlines()[0]})") from err
        raise CheckpointError(
            f"{path}: refused to load: it carries pickled objects beyond tensors and plain data "
            "(weights_only=True), which could run code"
        ) from err
    except Exception as err:  # noqa: BLE001 - a corrupt file fails deep in the unpickler in many ways
        first = str(err).splitlines()[0] if str(err) else ""
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__}: {first})") from err


def architecture_mismatch(own: dict[str, torch.Tensor], state: dict[str, torch.Tensor]) -> str | None:
    """Describe every missing, unexpected or mis-shaped tensor of ``state`` against ``own``; None if it fits.

    Example:
        >>> own = {"w": torch.zeros(2, 3), "b": torch.zeros(2)}
        >>> architecture_mismatch(own, {"w": torch.zeros(2, 4), "x": torch.zeros(1)})
        "missing ['b']; unexpected ['x']; shape mismatch ['w: (2, 4) vs (2, 3)']"
        >>> architecture_mismatch(own, own) is None
        True
    """
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = sorted(
        f"{k}: {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in set(own) & set(state)
        if state[k].shape != own[k].shape
    )
    parts = []
    if missing:
        parts.append(f"missing {missing[:6]}{' ...' if len(missing) > 6 else ''}")
    if unexpected:
        parts.append(f"unexpected {unexpected[:6]}{' ...' if len(unexpected) > 6 else ''}")
    if shapes:
        parts.append(f"shape mismatch {shapes[:6]}")
    return "; ".join(parts) or None


def load_state_dict_strict(module: torch.nn.Module, state: dict[str, torch.Tensor], source: str) -> None:
    """Load ``state`` into ``module``, naming every missing, unexpected or mis-shaped tensor."""
    problem = architecture_mismatch(module.state_dict(), state)
    if problem:
        raise CheckpointError(f"{source}: checkpoint is from another architecture: {problem}")
    module.load_state_dict(state)


def check_checkpoint(path: str | Path, module: torch.nn.Module) -> None:
    """Fail before training if ``path`` does not fit ``module`` (a LightningModule)."""
    checkpoint = safe_load(path)
    if "state_dict" not in checkpoint:
        raise CheckpointError(f"{path}: not a Lightning checkpoint (no 'state_dict')")
    problem = architecture_mismatch(module.state_dict(), checkpoint["state_dict"])
    if problem:
        raise CheckpointError(f"{path}: checkpoint is from another architecture: {problem}")
