"""Whole datasets on many processes, GPUs and nodes: Lightning's distributed predict.

:func:`refine_dataset` refines a list of pairs (:func:`~kstereo.inference.pairs.folder_pairs`,
:func:`~kstereo.inference.pairs.list_pairs`) into ``output / name`` folders through
:meth:`lightning.pytorch.Trainer.predict`; ``python -m kstereo.refine`` runs it in its folder and
list modes. Its two parts go into any ``Trainer`` of your own:

- :class:`PairsDataModule` owns the set: it skips the pairs whose result folder is complete,
  shards the others over the processes with :class:`ShardSampler` (each pair once: no padding,
  no repeats), shows one progress bar over the whole set on rank 0 and, at the end, merges the
  processes' records into ``summary.jsonl`` and ``failures.txt``;
- :class:`BatchRefiner` is the :class:`~lightning.pytorch.LightningModule` whose
  ``predict_step`` refines a pair with a :class:`~kstereo.inference.pipeline.StereoPipeline`,
  writes its folder (:func:`~kstereo.inference.outputs.write_result`) and logs a record.

Nothing is lost and nothing is redone. A result folder appears whole or not at all (it is
written to a temporary folder and renamed), so a folder that exists is complete, and a re-run
skips it. Each process appends one line per pair to its own record file,
``output/.kstereo-batch/rank{R}.jsonl`` (one ``write`` and an ``fsync`` a line, the success
line just before the folder's rename, so a complete folder always has its line), and no
process writes another's file. Rank 0 merges them at the end of a run, and at the end of every
later run, into ``summary.jsonl`` (one line per complete pair, in the order of the set: its
``density``, ``seconds`` and ``rank``) and ``failures.txt`` (``NAME: reason`` per pair that
failed), both written atomically; the latest record of a pair wins, so a run killed at any
point and run again gives the same files as one run. A pair that fails (an unreadable file,
sizes that differ, a range too wide for the image) is recorded with its reason and the others
go on.

Threads: the processes of a node share its cores instead of each taking all of them. Every
process runs the same fixed number of threads (one by default) in the numba matcher and in
torch, because the numbers depend on them: the full-resolution check splits the frame into one
block of rows per numba thread, and torch's CPU reductions and convolutions round differently
at another thread count. With the count fixed, the files do not depend on the number of
processes. A process whose share of the cores (:func:`core_share`) holds two such threads also
matches the next pair while it refines this one, so one process still keeps two cores busy.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from kstereo.core.files import atomic_write
from kstereo.inference.outputs import write_result
from kstereo.inference.pairs import load_pair

__all__ = [
    "FAILURES",
    "RECORDS",
    "SUMMARY",
    "BatchRefiner",
    "BatchReport",
    "PairDataset",
    "PairsDataModule",
    "ShardSampler",
    "batch_trainer",
    "complete_pairs",
    "core_share",
    "merge_records",
    "refine_dataset",
    "set_threads",
]

#: The merged per-pair records: one JSON line per complete pair.
SUMMARY = "summary.jsonl"
#: The pairs that failed, ``NAME: reason`` per line (absent when none failed).
FAILURES = "failures.txt"
#: The hidden folder of the processes' record files (merged, then removed, at the end of a run).
RECORDS = ".kstereo-batch"

#: What a pair's failure may raise; the others go on.
PAIR_ERRORS = (ValueError, TypeError, OSError, RuntimeError, MemoryError)

# atomic_write's temporaries: ".{stem}.{pid}.tmp{suffix}", left behind by a killed process
_STAGING = re.compile(r"^\.(?P<stem>.+)\.\d+\.tmp(?P<suffix>.*)$")


def core_share(processes: int, cores: int | None = None) -> int:
    """The cores each of ``processes`` processes of a machine may use: ``max(1, cores // processes)``.

    Args:
        processes: the processes that share this machine (a node's devices).
        cores: the cores to share; ``None``: those this process may run on.

    Example:
        >>> core_share(2, cores=2), core_share(3, cores=8), core_share(4, cores=2)
        (1, 2, 1)
    """
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, cores // max(1, processes))


def set_threads(threads: int) -> None:
    """Run ``threads`` threads in the numba matcher and in torch, from the calling thread on
    (both settings are per thread; numba's first, since starting its OpenMP pool resets the
    thread's OpenMP count that torch reads).

    Example:
        >>> import numba
        >>> before = numba.get_num_threads(), torch.get_num_threads()
        >>> set_threads(1)
        >>> numba.get_num_threads(), torch.get_num_threads()
        (1, 1)
        >>> _thread_settings(*before)
    """
    _thread_settings(threads, threads)


def _numba_threads(threads: int) -> None:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))  # per thread


def _numba_threads_now() -> int:
    try:
        import numba
    except ImportError:  # pragma: no cover
        return 1
    return numba.get_num_threads()


def _thread_settings(numba_threads: int, torch_threads: int) -> None:
    """A worker thread's settings (both are per thread: numba's mask, OpenMP's count)."""
    _numba_threads(numba_threads)
    torch.set_num_threads(torch_threads)


def complete_pairs(pairs: Sequence[tuple[Path, Path, str]], output: str | Path) -> set[str]:
    """Names of the pairs whose result folder exists in ``output``: complete, since a result
    folder appears only whole (:func:`~kstereo.inference.outputs.write_result`).

    Example:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> (out / "a").mkdir()
        >>> sorted(complete_pairs([(Path("l"), Path("r"), "a"), (Path("l"), Path("r"), "b")], out))
        ['a']
    """
    output = Path(output)
    return {name for _, _, name in pairs if (output / name).is_dir()}


def _append(path: Path, record: dict) -> None:
    """Append ``record`` as one JSON line: one ``write``, then ``fsync`` (it survives a kill)."""
    line = (json.dumps(record, sort_keys=True) + "\n").encode()
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(descriptor, line)
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _read_lines(path: Path) -> list[dict]:
    """The JSON lines of a file; a line cut short by a kill is left out."""
    records = []
    try:
        text = path.read_text()
    except FileNotFoundError:
        return records
    for line in text.splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and "name" in record:
            records.append(record)
    return records


class ShardSampler(DistributedSampler):
    """Each process's share of a dataset: indices ``rank, rank + replicas, ...``, in order.

    Lightning's :class:`~lightning.pytorch.overrides.distributed.UnrepeatedDistributedSampler`
    without its demand that every process gets at least one item: there is nothing to pad or
    repeat, and a process may get nothing when fewer pairs than processes are left (prediction
    runs no collective per batch, so its empty share cannot stall the others). Being a
    :class:`~torch.utils.data.DistributedSampler`, Lightning keeps it as it is.

    Example:
        >>> [list(ShardSampler(range(5), num_replicas=2, rank=r)) for r in (0, 1)]
        [[0, 2, 4], [1, 3]]
        >>> len(ShardSampler(range(1), num_replicas=2, rank=1))
        0
    """

    def __init__(self, dataset, num_replicas: int, rank: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=False, drop_last=False)
        self.total_size = len(dataset)
        self.num_samples = len(range(rank, self.total_size, num_replicas))

    def __iter__(self):
        return iter(range(self.rank, self.total_size, self.num_replicas))


class PairDataset(Dataset):
    """Pairs of image files as the items :class:`BatchRefiner` refines.

    An item is a dictionary: ``name``, ``folder`` (where its results go), ``records`` (the
    record folder), ``run`` and either ``left`` / ``right`` (:math:`(1, C, H, W)`,
    :func:`~kstereo.inference.pairs.load_pair`) or ``error``, the reason the pair could not be read.

    Args:
        pairs: ``(left, right, name)`` triples.
        output: the parent folder of the results.
        run: the run's identifier, carried into the records.

    Example:
        >>> import tempfile, numpy as np
        >>> from kstereo.data.io import write_image
        >>> root = Path(tempfile.mkdtemp())
        >>> write_image(root / "l.png", np.zeros((4, 6), np.float32))
        >>> data = PairDataset([(root / "l.png", root / "l.png", "a"), (root / "l.png", root / "no.png", "b")], root)
        >>> tuple(data[0]["left"].shape), data[1]["error"].endswith("no.png: image file not found")
        ((1, 1, 4, 6), True)
    """

    def __init__(self, pairs: Sequence[tuple[Path, Path, str]], output: str | Path, run: str = "") -> None:
        self.pairs, self.output, self.run = list(pairs), Path(output), run

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> dict:
        left_path, right_path, name = self.pairs[index]
        item = {"name": name, "folder": str(self.output / name), "records": str(self.output / RECORDS), "run": self.run}
        try:
            item["left"], item["right"] = load_pair(left_path, right_path)
        except PAIR_ERRORS as err:
            item["error"] = _reason(err)
        return item


def _reason(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _single(items: list[dict]) -> dict:
    """Collate a batch of one: the item itself (pairs differ in size)."""
    return items[0]


@dataclass
class BatchReport:
    """What a run did: ``written`` this run, ``skipped`` (complete already) and ``failed``
    (``(name, reason)``) of ``total`` pairs, in ``seconds``; ``densities`` of every complete pair."""

    output: str
    total: int
    written: int = 0
    skipped: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    densities: list[float] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def missing(self) -> int:
        """Pairs neither complete nor failed (a run stopped early, e.g. ``limit_predict_batches``)."""
        return self.total - self.written - self.skipped - len(self.failed)

    def __str__(self) -> str:
        rate = f", {self.written / self.seconds:.3f} pairs/s" if self.written and self.seconds > 0 else ""
        mean = ""
        if self.densities:
            mean = f"; mean validated density {100 * sum(self.densities) / len(self.densities):.1f}%"
            mean += f" over {len(self.densities)} complete pairs"
        missing = f", {self.missing} not done" if self.missing else ""
        return (
            f"wrote {self.written} of {self.total} pairs into {self.output} in {self.seconds:.1f} s{rate} "
            f"({self.skipped} skipped: complete already; {len(self.failed)} failed{missing}){mean}"
        )


def merge_records(pairs: Sequence[tuple[Path, Path, str]], output: str | Path, run: str = "") -> BatchReport:
    """Rebuild ``summary.jsonl`` and ``failures.txt`` of ``output`` from the previous summary and
    the record files, then remove those (rank 0, once every process is done).

    The latest record of a pair wins. A complete folder with no record (written by another
    tool, or its line lost) gets its density from its ``disparity_semidense.pfm``, with
    ``seconds`` and ``rank`` ``null``. ``written`` counts the complete pairs recorded in ``run``.
    """
    output = Path(output)
    folder = output / RECORDS
    latest: dict[str, dict] = {}
    sources = [output / SUMMARY, *sorted(folder.glob("rank*.jsonl"))] if folder.is_dir() else [output / SUMMARY]
    for path in sources:
        for record in _read_lines(path):
            record.setdefault("status", "ok")
            record.setdefault("time", 0.0)  # the previous summary is older than any record
            if record["name"] not in latest or record["time"] >= latest[record["name"]]["time"]:
                latest[record["name"]] = record
    report = BatchReport(str(output), len(pairs))
    lines, failures = [], []
    for _, _, name in pairs:
        record = latest.get(name)
        if (output / name).is_dir():
            if record is None or record["status"] != "ok":
                record = {"name": name, "density": _folder_density(output / name), "seconds": None, "rank": None}
            elif record.get("run") == run and run:
                report.written += 1
            entry = {key: record.get(key) for key in ("name", "density", "seconds", "rank")}
            entry.update({k: v for k, v in record.items() if k not in (*entry, "status", "time", "run", "error")})
            lines.append(json.dumps(entry))
            if entry.get("density") is not None:
                report.densities.append(float(entry["density"]))
        elif record is not None and record["status"] == "failed":
            failures.append((name, record.get("error", "failed")))
    report.failed = failures
    with atomic_write(output / SUMMARY) as tmp:
        tmp.write_text("".join(line + "\n" for line in lines))
    if failures:
        with atomic_write(output / FAILURES) as tmp:
            tmp.write_text("".join(f"{name}: {reason}\n" for name, reason in failures))
    else:
        (output / FAILURES).unlink(missing_ok=True)
    shutil.rmtree(folder, ignore_errors=True)
    return report


def _folder_density(folder: Path) -> float | None:
    import numpy as np

    from kstereo.data.io import read_pfm

    try:
        return float(np.isfinite(read_pfm(folder / "disparity_semidense.pfm")).mean())
    except (OSError, ValueError):
        return None


def _survey(pairs: Sequence[tuple[Path, Path, str]], output: Path) -> dict:
    """Rank 0 before a run: remove the temporaries a killed run left, list what is left to do."""
    try:
        output.mkdir(parents=True, exist_ok=True)
        (output / RECORDS).mkdir(exist_ok=True)
        names = {name for _, _, name in pairs} | {SUMMARY, FAILURES}
        for path in output.iterdir():
            match = _STAGING.match(path.name)
            if match and match["stem"] + match["suffix"] in names:
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
        done = complete_pairs(pairs, output)
    except OSError as err:
        return {"error": f"{output}: {_reason(err)}"}
    return {
        "pending": [name for _, _, name in pairs if name not in done],
        "skipped": len(done),
        "run": uuid.uuid4().hex,
        "start": time.time(),
    }


class _Progress:
    """Rank 0's view of every process's records: one bar over the set, and each failure as it comes."""

    def __init__(self, folder: Path, run: str, total: int, done: int, bar: bool, prefix: str) -> None:
        from tqdm import tqdm

        self.folder, self.run, self.prefix = folder, run, prefix
        self.offsets: dict[Path, int] = {}
        self.bar = tqdm(total=total, initial=done, desc="refining", unit="pair", disable=not bar, file=sys.stderr)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="kstereo-progress", daemon=True)
        self.thread.start()

    def _loop(self) -> None:
        while not self.stop.wait(0.5):
            self.poll()

    def poll(self) -> None:
        for path in sorted(self.folder.glob("rank*.jsonl")):
            try:
                with open(path, "rb") as handle:
                    handle.seek(self.offsets.get(path, 0))
                    chunk = handle.read()
            except OSError:
                continue
            complete = chunk[: chunk.rfind(b"\n") + 1]
            self.offsets[path] = self.offsets.get(path, 0) + len(complete)
            for line in complete.decode(errors="replace").splitlines():
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if record.get("run") != self.run:
                    continue
                if record.get("status") == "failed":
                    self.bar.write(f"{self.prefix}{record['name']}: {record.get('error')}", file=sys.stderr)
                self.bar.update(1)

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.poll()
        self.bar.close()


class PairsDataModule(L.LightningDataModule):
    """The prediction data of a batch run: the pairs whose results are not complete in
    ``output``, sharded over the processes (:class:`ShardSampler`), and the run's bookkeeping.

    ``setup`` (every process) takes the list of pairs left to do from rank 0, which first
    removes the temporaries that a killed run left; ``teardown`` waits for every process, then
    rank 0 merges the records (:func:`merge_records`) into :attr:`report` and prints its closing
    line. The data is one pair a batch (pairs may differ in size).

    Args:
        pairs: ``(left, right, name)`` triples (names unique: each is a folder of ``output``).
        output: the parent folder of the results (on a file system every node sees).
        num_workers: the data loader's workers (reading images); 0: in the process itself.
        progress: show the progress bar on rank 0 (with the ETA).
        verbose: print the skipped count, each failure and the closing line on rank 0.
        prefix: put before each line printed to ``stderr`` (``"kstereo.refine: "`` in the command line).
    """

    def __init__(
        self,
        pairs: Sequence[tuple[Path, Path, str]],
        output: str | Path,
        num_workers: int = 0,
        progress: bool = True,
        verbose: bool = True,
        prefix: str = "",
    ) -> None:
        super().__init__()
        names = [name for _, _, name in pairs]
        if len(set(names)) != len(names):
            raise ValueError("pair names must be unique: each names a result folder")
        self.pairs, self.output = list(pairs), Path(output)
        self.num_workers, self.progress, self.verbose, self.prefix = num_workers, progress, verbose, prefix
        self.pending: list[tuple[Path, Path, str]] = []
        self.skipped, self.run, self.start = 0, "", 0.0
        self.report: BatchReport | None = None
        self._progress: _Progress | None = None
        # fewer pairs left than processes: some have none, which prediction allows (no collective a batch)
        self.allow_zero_length_dataloader_with_multiple_devices = True

    def _rank_world(self) -> tuple[int, int]:
        trainer = self.trainer
        return (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)

    def setup(self, stage: str) -> None:
        rank, _ = self._rank_world()
        state = _survey(self.pairs, self.output) if rank == 0 else None
        if self.trainer is not None:
            state = self.trainer.strategy.broadcast(state, src=0)
        if "error" in state:
            raise OSError(state["error"])
        left = set(state["pending"])
        self.pending = [pair for pair in self.pairs if pair[2] in left]
        self.skipped, self.run, self.start = state["skipped"], state["run"], state["start"]
        if rank == 0:
            if self.verbose and self.skipped:
                print(f"skipping {self.skipped} of {len(self.pairs)} pairs: complete in {self.output}")
            if self.pending and (self.verbose or self.progress):
                self._progress = _Progress(
                    self.output / RECORDS, self.run, len(self.pairs), self.skipped, self.progress,
                    self.prefix if self.verbose else "",
                )  # fmt: skip

    def predict_dataloader(self) -> DataLoader:
        rank, world = self._rank_world()
        dataset = PairDataset(self.pending, self.output, self.run)
        sampler = ShardSampler(dataset, world, rank) if world > 1 else None
        return DataLoader(dataset, batch_size=1, sampler=sampler, collate_fn=_single, num_workers=self.num_workers)

    def teardown(self, stage: str) -> None:
        if self.trainer is not None:
            self.trainer.strategy.barrier("kstereo-batch-merge")
        rank, _ = self._rank_world()
        if rank != 0:
            return
        if self._progress is not None:
            self._progress.close()
            self._progress = None
        report = merge_records(self.pairs, self.output, self.run)
        report.skipped, report.seconds = self.skipped, time.time() - self.start
        self.report = report
        if self.verbose:
            print(report)
            if report.failed:
                print(
                    f"{self.prefix}{len(report.failed)} of {report.total} pairs failed (see {self.output / FAILURES})",
                    file=sys.stderr,
                )


class BatchRefiner(L.LightningModule):
    """``predict_step``: refine a :class:`PairDataset` item and write its result folder.

    The pipeline is a submodule, so the ``Trainer`` moves it to the process's device (its
    matcher takes the numba kernel on a CPU and the PyTorch path on a GPU; the same numbers).
    Each pair's folder is written atomically (:func:`~kstereo.inference.outputs.write_result`),
    its record appended to this process's record file just before; a pair that fails is recorded
    with its reason and the step returns. Nothing is returned: run it with
    ``trainer.predict(..., return_predictions=False)`` and memory stays that of one pair or two.

    Args:
        pipeline: the :class:`~kstereo.inference.pipeline.StereoPipeline` (built in each process).
        calibration: a :class:`~kstereo.inference.geometry.StereoCalibration`: also ``points.ply``.
        threads: the threads of the numba matcher and of torch in every process (:func:`set_threads`;
            the same count gives the same files whatever the number of processes); ``None``:
            leave them as they are. The settings last for the run (``setup`` to ``teardown``).
        overlap: match the next pair in a second thread while this one is refined and written,
            as :meth:`~kstereo.inference.pipeline.StereoPipeline.stream` does (the same files);
            ``None``: on a CPU where the process's share of the cores (:func:`core_share` of the
            node's processes) holds both threads' counts.

    Example:
        >>> import tempfile, numpy as np
        >>> from kstereo.data.io import write_image
        >>> from kstereo.inference import StereoPipeline
        >>> from kstereo.models import BayesianRefiner
        >>> root = Path(tempfile.mkdtemp())
        >>> write_image(root / "l.png", np.random.default_rng(0).random((32, 48), np.float32))
        >>> pairs = [(root / "l.png", root / "l.png", "a"), (root / "l.png", root / "no.png", "b")]
        >>> data = PairsDataModule(pairs, root / "out", progress=False, verbose=False)
        >>> model = BatchRefiner(StereoPipeline(BayesianRefiner(radius=2), max_disparity=16, levels=2), threads=None)
        >>> trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False)
        >>> trainer.predict(model, datamodule=data, return_predictions=False)
        >>> data.report.written, data.report.failed[0][0], (root / "out" / "summary.jsonl").read_text().count("\\n")
        (1, 'b', 1)
    """

    def __init__(self, pipeline, calibration=None, threads: int | None = 1, overlap: bool | None = None):
        super().__init__()
        if threads is not None and not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
            raise ValueError(f"threads must be a whole number >= 1 or None, got {threads!r}")
        self.pipeline, self.calibration = pipeline, calibration
        self.threads, self.overlap = threads, overlap
        self._worker: ThreadPoolExecutor | None = None
        self._in_flight: tuple | None = None
        self._restore: tuple[int, int] | None = None
        self._share = 1

    def setup(self, stage: str) -> None:
        self._share = core_share(self.trainer.num_devices if self._trainer is not None else 1)
        if self.threads is not None:
            self._restore = (_numba_threads_now(), torch.get_num_threads())
            set_threads(self.threads)

    def _overlapping(self, device: torch.device) -> bool:
        if self.overlap is not None:
            return self.overlap
        busy = (self.threads or max(_numba_threads_now(), torch.get_num_threads())) * 2
        return device.type == "cpu" and self._share >= busy

    def _rank(self) -> int:
        return self.global_rank if self._trainer is not None else 0

    def _record(self, batch: dict, **fields: Any) -> None:
        record = {"name": batch["name"], "run": batch["run"], "rank": self._rank(), "time": time.time(), **fields}
        _append(Path(batch["records"]) / f"rank{self._rank()}.jsonl", record)

    def _fail(self, batch: dict, reason: str) -> None:
        self._record(batch, status="failed", error=reason)

    def _match(self, batch: dict):
        with torch.inference_mode():
            return self.pipeline.match(batch["left"], batch["right"])

    def _write(self, batch: dict, stage, start: float) -> None:
        """Refine a matched pair and write its folder; record the result or the failure."""
        try:
            result = self.pipeline.refine(stage)

            def log(info: dict) -> None:
                fields = {key: info[key] for key in ("density", "points") if key in info}
                self._record(batch, status="ok", seconds=round(time.perf_counter() - start, 4), **fields)

            write_result(result, batch["left"], batch["folder"], self.calibration, on_staged=log)
        except PAIR_ERRORS as err:
            self._fail(batch, _reason(err))

    def _finish(self) -> None:
        if self._in_flight is None:
            return
        batch, future, start = self._in_flight
        self._in_flight = None
        try:
            stage = future.result()
        except PAIR_ERRORS as err:
            self._fail(batch, _reason(err))
            return
        self._write(batch, stage, start)

    def predict_step(self, batch: dict, batch_idx: int = 0) -> None:
        start = time.perf_counter()
        if "error" in batch:
            self._fail(batch, batch["error"])
            return None
        if not self._overlapping(batch["left"].device):
            try:
                stage = self._match(batch)
            except PAIR_ERRORS as err:
                self._fail(batch, _reason(err))
                return None
            self._write(batch, stage, start)
            return None
        if self._worker is None:  # it matches with this thread's settings
            settings = (_numba_threads_now(), torch.get_num_threads())
            self._worker = ThreadPoolExecutor(1, "kstereo-match", initializer=_thread_settings, initargs=settings)
        future = self._worker.submit(self._match, batch)  # this pair is matched while the last is refined
        self._finish()
        self._in_flight = (batch, future, start)
        return None

    def on_predict_end(self) -> None:
        self._finish()
        if self._worker is not None:
            self._worker.shutdown()
            self._worker = None

    def teardown(self, stage: str) -> None:
        if self._restore is not None:  # the process's thread settings as they were before the run
            _thread_settings(*self._restore)
            self._restore = None


def batch_trainer(
    accelerator: str = "cpu",
    devices: int | str | list[int] = 1,
    num_nodes: int = 1,
    strategy: str | None = None,
    **options: Any,
) -> L.Trainer:
    """A ``Trainer`` for batch refining: no logger, checkpoints or Lightning bar of its own.

    Args:
        accelerator: ``"cpu"``, ``"gpu"`` or ``"auto"``.
        devices: processes per node (CPU), GPUs per node, GPU indices or ``"auto"``.
        num_nodes: machines.
        strategy: ``None``: ``"ddp"`` when ``devices x num_nodes > 1`` (on a CPU, gloo processes),
            else ``"auto"``; any name Lightning accepts.
        options: more ``Trainer`` arguments.

    Raises:
        ValueError: Lightning refuses the settings (the message is one line that names them).

    Example:
        >>> batch_trainer("cpu", 1).num_devices
        1
        >>> batch_trainer("cpu", 2, strategy="nonsense")
        Traceback (most recent call last):
        ...
        ValueError: strategy='nonsense': You selected an invalid strategy name: `strategy='nonsense'`.
    """
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    if strategy is None:
        count = len(devices) if isinstance(devices, list) else devices
        strategy = "ddp" if isinstance(count, int) and count * num_nodes > 1 else "auto"
    settings = {
        "logger": False,
        "enable_checkpointing": False,
        "enable_progress_bar": False,
        "enable_model_summary": False,
        **options,
    }
    try:
        return L.Trainer(accelerator=accelerator, devices=devices, num_nodes=num_nodes, strategy=strategy, **settings)
    except (MisconfigurationException, ValueError, TypeError, ImportError, RuntimeError) as err:
        first = re.split(r"(?<=\.)\s", str(err).strip().split("\n")[0], maxsplit=1)[0]  # its first sentence
        lower = first.lower()
        name = "strategy" if "strateg" in lower else "devices" if "devices" in lower else "accelerator"
        value = {"strategy": strategy, "accelerator": accelerator, "devices": devices}[name]
        raise ValueError(f"{name}={value!r}: {first}") from None


def _die_with_parent() -> None:
    """A process a launcher started dies with it (Linux), so that a ``kill -9`` of the run leaves
    no process writing behind it."""
    if "LOCAL_RANK" not in os.environ or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        pass


def _launched_alone() -> bool:
    """Whether no launcher (Lightning's children, torchrun, SLURM) started this process."""
    return not any(key in os.environ for key in ("LOCAL_RANK", "RANK", "WORLD_SIZE", "SLURM_PROCID"))


def refine_dataset(
    pairs: Sequence[tuple[Path, Path, str]],
    output: str | Path,
    pipeline: Any,
    calibration=None,
    *,
    accelerator: str = "cpu",
    devices: int | str | list[int] = 1,
    num_nodes: int = 1,
    strategy: str | None = None,
    num_workers: int = 0,
    progress: bool = True,
    verbose: bool = True,
    prefix: str = "",
    threads: int | None = 1,
    overlap: bool | None = None,
    trainer: L.Trainer | Callable[[], L.Trainer] | None = None,
) -> BatchReport | None:
    """Refine ``pairs`` into ``output / name`` on ``devices x num_nodes`` processes.

    Complete results are skipped, each other pair is refined once by one process, and
    ``summary.jsonl`` / ``failures.txt`` are rebuilt at the end (see the module's notes). With
    ``strategy="ddp"`` (the default for several processes) Lightning starts the other processes
    of a node by running this program again, so call this from a script or ``python -m``, not an
    interactive session; under ``torchrun`` or SLURM every process runs the script (see
    ``docs/deployment.rst``).

    Args:
        pairs: ``(left, right, name)`` triples.
        output: the parent folder of the results.
        pipeline: a :class:`~kstereo.inference.pipeline.StereoPipeline`, built in each process.
        calibration: as for :func:`~kstereo.inference.outputs.write_result`.
        accelerator, devices, num_nodes, strategy: as for :func:`batch_trainer`.
        num_workers, progress, verbose, prefix: as for :class:`PairsDataModule`.
        threads, overlap: as for :class:`BatchRefiner`.
        trainer: a ``Trainer`` of your own (then ``accelerator`` to ``strategy`` are not used).

    Returns:
        The :class:`BatchReport` in the process of global rank 0; ``None`` in the others (and in
        the launching process of ``ddp_spawn``, whose work runs in its children).

    Example:
        >>> import tempfile, numpy as np
        >>> from kstereo.data.io import write_image
        >>> from kstereo.inference import StereoPipeline
        >>> from kstereo.models import BayesianRefiner
        >>> root = Path(tempfile.mkdtemp())
        >>> write_image(root / "l.png", np.random.default_rng(0).random((32, 48), np.float32))
        >>> pairs = [(root / "l.png", root / "l.png", n) for n in ("a", "b")]
        >>> pipe = StereoPipeline(BayesianRefiner(radius=2), max_disparity=16, levels=2)
        >>> report = refine_dataset(pairs, root / "out", pipe, progress=False, verbose=False, threads=None)
        >>> report.written, report.skipped
        (2, 0)
        >>> refine_dataset(pairs, root / "out", pipe, progress=False, verbose=False).skipped
        2
    """
    import logging
    import warnings

    from kstereo.training.quiet import quiet_lightning

    _die_with_parent()
    output = Path(output)
    data = PairsDataModule(pairs, output, num_workers, progress, verbose, prefix)
    model = BatchRefiner(pipeline, calibration, threads, overlap)
    if _launched_alone() and trainer is None and len(complete_pairs(pairs, output)) == len(pairs):
        data.setup("predict")  # nothing to refine: no processes to start; the records are still merged
        data.teardown("predict")
        return data.report
    lightning_logs = [logging.getLogger(name) for name in ("lightning.pytorch", "lightning.fabric")]
    levels = [log.level for log in lightning_logs]
    with quiet_lightning(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=r"predict returned None.*")  # on purpose: results go to disk
        for log in lightning_logs:  # no "GPU available" or "Initializing distributed" lines: the run says its own
            log.setLevel(logging.WARNING)
        try:
            if trainer is None:
                trainer = batch_trainer(accelerator, devices, num_nodes, strategy)
            elif callable(trainer) and not isinstance(trainer, L.Trainer):
                trainer = trainer()
            trainer.predict(model, datamodule=data, return_predictions=False)
        finally:
            for log, level in zip(lightning_logs, levels, strict=True):
                log.setLevel(level)
    return data.report if trainer.is_global_zero else None
