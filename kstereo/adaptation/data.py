"""Unlabelled pairs for adaptation: where they come from, and what the shipped pipeline makes of them.

Nothing here reads ground truth: a scene folder gives ``left.png``, ``right.png`` and its search
range (``meta.json``'s or ``calib.txt``'s ``ndisp``); any other file in it (a ``gt.pfm``) is never
opened.
"""

from __future__ import annotations

import json
import random
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset, IterableDataset

from kstereo.data.io import DataError
from kstereo.inference.pipeline import StereoPipeline
from kstereo.losses.self_supervised import left_right_difference

__all__ = [
    "AdaptationData",
    "PairSpec",
    "prepare_record",
    "read_ndisp",
    "recording_pairs",
    "scene_pairs",
]


@dataclass(frozen=True)
class PairSpec:
    """One unlabelled pair: its ``name``, the ``left`` / ``right`` images (paths or ``(1, C, H, W)``
    tensors) and its search range ``max_disparity`` (``None``: the command's default)."""

    name: str
    left: Path | torch.Tensor
    right: Path | torch.Tensor
    max_disparity: int | None = None

    def load(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The pair as ``(1, C, H, W)`` tensors in [0, 1]."""
        if isinstance(self.left, torch.Tensor):
            return self.left, self.right
        from kstereo.inference.pairs import load_pair

        return load_pair(self.left, self.right)


def read_ndisp(folder: str | Path) -> int | None:
    """A scene folder's search range: ``meta.json``'s ``ndisp``, else ``calib.txt``'s; ``None`` if neither.

    Example:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / "calib.txt").write_text("width=64\\nndisp=30\\n")
        >>> read_ndisp(folder)
        30
    """
    folder = Path(folder)
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            value = json.loads(meta.read_text()).get("ndisp")
        except (OSError, ValueError) as err:
            raise DataError(f"{meta}: cannot read it ({err})") from None
        if isinstance(value, int) and value > 0:
            return value
    calib = folder / "calib.txt"
    if calib.is_file():
        for line in calib.read_text().splitlines():
            key, _, value = line.partition("=")
            if key.strip() == "ndisp":
                try:
                    return int(float(value))
                except ValueError:
                    raise DataError(f"{calib}: ndisp={value.strip()!r} is not a number") from None
    return None


def scene_pairs(root: str | Path, max_disparity: int | None = None) -> list[PairSpec]:
    """The scene folders of ``root`` (each with ``left.png`` and ``right.png``), in name order.

    Each is searched to its own ``ndisp`` (:func:`read_ndisp`), or to ``max_disparity`` where
    it is given (it overrides the folders').

    Raises:
        DataError: ``root`` is not a folder or holds no scene folder, or a scene has no range
            and ``max_disparity`` is ``None``.

    Example:
        >>> import tempfile, numpy as np
        >>> from kstereo.data.io import write_image
        >>> root = Path(tempfile.mkdtemp())
        >>> (root / "a").mkdir()
        >>> for side in ("left", "right"):
        ...     write_image(root / "a" / f"{side}.png", np.zeros((4, 6), np.float32))
        >>> [(p.name, p.max_disparity) for p in scene_pairs(root, max_disparity=3)]
        [('a', 3)]
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: not a folder of scene folders")
    folders = sorted(p for p in root.iterdir() if (p / "left.png").is_file() and (p / "right.png").is_file())
    if not folders:
        raise DataError(f"{root}: no scene folders (each with left.png and right.png)")
    specs = []
    for folder in folders:
        d_max = max_disparity or read_ndisp(folder)
        if d_max is None:
            raise DataError(f"{folder}: no ndisp in meta.json or calib.txt: give the range (--max-disparity)")
        specs.append(PairSpec(folder.name, folder / "left.png", folder / "right.png", int(d_max)))
    return specs


def recording_pairs(path: str | Path, max_disparity: int, every: int = 1, limit: int | None = None) -> list[PairSpec]:
    """Frames of a RealSense recording (:class:`~kstereo.sources.RealSenseRecording`), every
    ``every``-th one, at most ``limit``."""
    from kstereo.sources import RealSenseRecording

    specs = []
    with RealSenseRecording(path) as recording:
        for index, (name, pair) in enumerate(recording.named()):
            if index % every:
                continue
            specs.append(PairSpec(str(name), pair.left.clone(), pair.right.clone(), max_disparity))
            if limit is not None and len(specs) >= limit:
                break
    if not specs:
        raise DataError(f"{path}: the recording holds no frames")
    return specs


def _flip(t: torch.Tensor) -> torch.Tensor:
    return torch.flip(t, [-1])


@torch.no_grad()
def prepare_record(pipeline: StereoPipeline, left: torch.Tensor, right: torch.Tensor, name: str = "") -> dict:
    """What adaptation needs of one pair, computed once with the pipeline's frozen parts.

    The match (``stage``, with every map the selection may read), the refiner's ``shared``
    features (the input of its regression branch, the part adaptation trains), its ``delta``
    and ``p_out`` before adapting, the validated map, the raw maps' left-right difference
    (``lr_difference``, ``inf`` where the left pixel points outside the right frame; the right
    view's map is the mirrored pair's match) and ``lr_ok``: that difference is at most 1 px.
    """
    refiner = pipeline.refiner
    stage = pipeline.match(left, right, all_maps=True)
    match = stage.match
    dtype = refiner.stem[0].weight.dtype
    inputs = [t.to(dtype) for t in match]
    cues = stage.cues.to(dtype) if refiner.cue_channels else None
    was_training = refiner.training
    refiner.eval()  # the single pass, layer by layer (the pipeline's fused pass computes the same)
    context = refiner.context(refiner.stem(refiner.features(*inputs, cues)))
    shared = refiner.shared(context)
    delta = refiner.regression(shared)
    if refiner.outlier is not None:
        logit = refiner.head.logits(refiner.outlier(torch.cat([context, shared], 1)))
        p_out = refiner.p_out_from_logit(logit, delta, cues)
    else:
        p_out = torch.zeros_like(delta)
    refiner.train(was_training)
    result = pipeline.select(stage, match.disparity + delta, p_out)
    if pipeline.grey and left.shape[1] == 3:  # as pipeline.match matches them
        from kornia.color import rgb_to_grayscale

        left, right = rgb_to_grayscale(left), rgb_to_grayscale(right)
    mirrored = pipeline.matcher(_flip(right), _flip(left))  # the right view's raw map, mirrored
    d_right = _flip(mirrored.disparity)
    difference, inside = left_right_difference(match.disparity, d_right)
    difference = torch.where(inside, difference, torch.full_like(difference, float("inf")))
    return {
        "name": name,
        "max_disparity": pipeline.max_disparity,
        "left": left[0],
        "right": right[0],
        "d_raw": match.disparity[0],
        "shared": shared[0],
        "delta": delta[0],
        "p_out": p_out[0],
        "validated": result.validated[0],
        "lr_difference": difference[0],
        "lr_ok": (difference <= 1.0)[0],
        "stage": stage,
    }


class _Bands(IterableDataset):
    """Random bands of full rows: ``bands`` of ``rows`` rows from one record per item, for ``steps`` items."""

    def __init__(self, records: Sequence[dict], rows: int, bands: int, steps: int, seed: int) -> None:
        self.records, self.rows, self.bands, self.steps, self.seed = records, rows, bands, steps, seed
        self.epoch = 0

    def __iter__(self) -> Iterator[dict]:
        rng = random.Random(self.seed * 100_003 + self.epoch)
        order: list[int] = []
        keys = ("left", "right", "d_raw", "shared", "p_out", "lr_ok", "validated")
        for _ in range(self.steps):
            if not order:
                order = list(range(len(self.records)))
                rng.shuffle(order)
            record = self.records[order.pop()]
            height = record["d_raw"].shape[-2]
            rows = min(self.rows, height)
            starts = [rng.randrange(0, height - rows + 1) for _ in range(self.bands)]
            yield {key: torch.stack([record[key][:, s : s + rows] for s in starts]) for key in keys}


class _Frames(Dataset):
    def __init__(self, records: Sequence[dict]) -> None:
        self.records = records

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> dict:
        keys = ("left", "right", "d_raw", "shared", "p_out", "lr_ok", "validated", "delta")
        return {key: self.records[index][key][None] for key in keys}


class AdaptationData(L.LightningDataModule):
    """The prepared records of unlabelled pairs: random row bands to train on, whole frames to watch.

    Args:
        pairs: the :class:`PairSpec` of each pair.
        pipeline: the pipeline whose frozen parts prepare them (:func:`prepare_record`); each
            pair is matched to its own range (:meth:`~kstereo.inference.pipeline.StereoPipeline.with_range`).
        rows: rows of a training band (full width: the right view's match lies on the same rows).
        bands: bands per step (from one pair).
        steps: steps per epoch.
        seed: the bands' random seed (each epoch draws anew, reproducibly).
        progress: a callable ``(index, count, name)`` told of each prepared pair.
    """

    def __init__(
        self,
        pairs: Sequence[PairSpec],
        pipeline: StereoPipeline,
        rows: int = 48,
        bands: int = 2,
        steps: int = 30,
        seed: int = 0,
        progress=None,
    ) -> None:
        super().__init__()
        if not pairs:
            raise DataError("no pairs to adapt on")
        self.pairs, self.pipeline = list(pairs), pipeline
        self.rows, self.bands, self.steps, self.seed = rows, bands, steps, seed
        self.progress = progress
        self.records: list[dict] = []

    def prepare(self) -> list[dict]:
        """Prepare every pair once (later calls return the same records)."""
        if not self.records:
            for index, spec in enumerate(self.pairs):
                left, right = spec.load()
                pipe = self.pipeline.with_range(spec.max_disparity or self.pipeline.max_disparity)
                if left.shape[-1] <= pipe.max_disparity:
                    width = left.shape[-1]
                    raise DataError(f"{spec.name}: {width} px wide, not wider than its range {pipe.max_disparity}")
                self.records.append(prepare_record(pipe, left, right, spec.name))
                if self.progress is not None:
                    self.progress(index, len(self.pairs), spec.name)
        return self.records

    def setup(self, stage: str | None = None) -> None:
        self.prepare()

    def train_dataloader(self) -> DataLoader:
        bands = _Bands(self.records, self.rows, self.bands, self.steps, self.seed)
        trainer = getattr(self, "trainer", None)
        bands.epoch = int(trainer.current_epoch) if trainer is not None else 0  # a resumed run draws on
        return DataLoader(bands, batch_size=None)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(_Frames(self.records), batch_size=None)
