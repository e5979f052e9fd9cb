"""Refiner weights: the shipped files, Lightning checkpoints, and one loader for both."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from kstereo.core.files import atomic_write
from kstereo.models import BayesianRefiner

__all__ = ["WEIGHTS_DIR", "load_refiner", "load_weights", "model_card", "save_weights", "shipped_weights"]

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


def load_weights(path: str | Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """``(config, state_dict)`` of shipped weights or a Lightning checkpoint (``weights_only``).

    ``config["model"]`` holds the :class:`~kstereo.models.BayesianRefiner` keyword arguments;
    shipped weights add their ``meta`` (matcher ``window``, ``levels``, ...).

    Raises:
        CheckpointError: the file is missing, unreadable, unsafe or neither format.
    """
    from kstereo.training.checkpoint import CheckpointError, safe_load  # Lightning only when loading

    payload = safe_load(path)
    if not isinstance(payload, dict):
        raise CheckpointError(f"{path}: neither a kstereo weights file nor a Lightning checkpoint")
    if "state_dict" in payload and "hyper_parameters" in payload:  # a Lightning checkpoint
        model_kwargs = dict(payload["hyper_parameters"].get("model") or {})
        state = {k[len("model.") :]: v for k, v in payload["state_dict"].items() if k.startswith("model.")}
        return {"model": model_kwargs}, state
    if "model" in payload and "state_dict" in payload:  # shipped weights
        return {"model": payload["model"], **payload.get("meta", {})}, payload["state_dict"]
    raise CheckpointError(f"{path}: neither a kstereo weights file nor a Lightning checkpoint")


def load_refiner(path: str | Path) -> tuple[BayesianRefiner, dict[str, Any]]:
    """The refiner of a weights file or checkpoint (eval mode) and its config.

    Raises:
        CheckpointError: as :func:`load_weights`, or the weights are from another architecture.

    Example:
        >>> refiner, config = load_refiner(shipped_weights())
        >>> refiner.training, refiner.cue_channels, config["levels"]
        (False, 6, 3)
    """
    from kstereo.training.checkpoint import CheckpointError, load_state_dict_strict

    config, state = load_weights(path)
    try:
        refiner = BayesianRefiner(**config["model"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{path}: its model settings do not build a refiner ({err})") from err
    load_state_dict_strict(refiner, state, str(path))
    return refiner.eval(), config


def save_weights(
    checkpoint: str | Path,
    output: str | Path,
    meta: dict | None = None,
    model_changes: dict | None = None,
    state_changes: dict | None = None,
) -> Path:
    """Write a small ``weights_only``-loadable file: model kwargs, state dict (float32), meta.

    ``model_changes`` update the model's keyword arguments (e.g. a fitted ``p_out_calibration``),
    ``state_changes`` replace tensors of the state dict (e.g. the regression's bias after
    :func:`~kstereo.training.calibration.shift_delta`); an unknown key or a tensor of another
    shape is refused.

    Example:
        >>> import tempfile
        >>> path = save_weights(shipped_weights(), Path(tempfile.mkdtemp()) / "copy.pt")
        >>> load_weights(path)[0]["model"] == load_weights(shipped_weights())[0]["model"]
        True
    """
    config, state = load_weights(checkpoint)
    for key, value in (state_changes or {}).items():
        if key not in state or tuple(state[key].shape) != tuple(value.shape):
            known = tuple(state[key].shape) if key in state else "no such entry"
            raise ValueError(f"state change {key!r}: shape {tuple(value.shape)} does not fit the checkpoint ({known})")
        state = {**state, key: value}
    payload = {
        "model": {**config["model"], **(model_changes or {})},
        "state_dict": {k: v.float().cpu() for k, v in state.items()},
        "meta": meta or {},
    }
    output = Path(output)
    with atomic_write(output) as tmp:
        torch.save(payload, tmp)
    return output


def shipped_weights(outlier_branch: bool = True) -> Path:
    """Path of the weights shipped in the package.

    Raises:
        FileNotFoundError: the installation lacks them.

    Example:
        >>> shipped_weights().name, shipped_weights(outlier_branch=False).name
        ('refiner.pt', 'refiner_no_outlier.pt')
    """
    path = WEIGHTS_DIR / ("refiner.pt" if outlier_branch else "refiner_no_outlier.pt")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: shipped weights missing from this installation")
    return path


def model_card() -> dict[str, Any]:
    """Metadata stored beside the shipped weights (data, command, seed, metrics)."""
    path = WEIGHTS_DIR / "model_card.json"
    return json.loads(path.read_text()) if path.is_file() else {}
