"""Batch refining through Lightning's predict (kstereo.inference.batch, ``refine --devices``).

The fast tests run one process in this one; the ``slow`` ones start ``python -m kstereo.refine``
with two gloo processes (DDP on the CPU), as a user does.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from kstereo.data.io import read_image, write_image
from kstereo.data.render import RenderConfig, render_scene
from kstereo.inference import PipelineResult, StereoPipeline
from kstereo.inference.batch import (
    FAILURES,
    RECORDS,
    SUMMARY,
    BatchRefiner,
    ShardSampler,
    batch_trainer,
    core_share,
    refine_dataset,
    set_threads,
)
from kstereo.inference.outputs import write_result

CFG = RenderConfig(height=60, width=96, focal=87.0, min_disparity=4, max_disparity=20, supersample=1)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """Five small rendered pairs as files, and a list naming them p0..p4."""
    folder = tmp_path_factory.mktemp("scenes")
    lines = []
    for i in range(5):
        scene = render_scene(20 + i, CFG)
        write_image(folder / f"l{i}.png", scene["left"][0].numpy(), 16)
        write_image(folder / f"r{i}.png", scene["right"][0].numpy(), 16)
        lines.append(f"l{i}.png r{i}.png p{i}")
    return folder, lines


def _list(folder: Path, lines: list[str], name: str = "pairs.txt") -> Path:
    path = folder / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _pipeline(weights) -> StereoPipeline:
    return StereoPipeline.from_checkpoint(weights, 24)


def _triples(folder: Path, lines: list[str]):
    return [(folder / a, folder / b, n) for a, b, n in (line.split() for line in lines)]


def _files(root: Path) -> dict[str, bytes]:
    """Every result file under ``root`` (the summary aside: it holds timings and ranks)."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file() and p.name != SUMMARY
    }


def _summary(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / SUMMARY).read_text().splitlines()]


def refine_cli(*args, cwd, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "kstereo.refine", *map(str, args)], capture_output=True, text=True, cwd=cwd,
        timeout=timeout,
    )  # fmt: skip


def refine_main(*args):
    from kstereo.refine import main

    return main([str(a) for a in args])


# -- the parts --------------------------------------------------------------------------------
@pytest.mark.parametrize("world", [1, 2, 3, 4])
@pytest.mark.parametrize("count", [0, 1, 2, 5, 7])
def test_shards_hold_each_pair_once(world, count):
    shards = [list(ShardSampler(range(count), num_replicas=world, rank=rank)) for rank in range(world)]
    assert sorted(i for shard in shards for i in shard) == list(range(count))  # no padding, no repeat
    assert [len(ShardSampler(range(count), num_replicas=world, rank=r)) for r in range(world)] == list(map(len, shards))


def test_each_process_takes_its_share_of_the_cores():
    import numba

    assert (core_share(2, cores=2), core_share(1, cores=2), core_share(3, cores=8), core_share(4, cores=2)) == (
        1, 2, 2, 1,
    )  # fmt: skip
    before = numba.get_num_threads(), torch.get_num_threads()
    try:
        numba.set_num_threads(2)
        set_threads(1)
        assert (numba.get_num_threads(), torch.get_num_threads()) == (1, 1)
    finally:
        numba.set_num_threads(before[0])
        torch.set_num_threads(before[1])


@pytest.mark.parametrize(("processes", "cores", "overlap"), [(1, 2, True), (2, 2, False), (3, 8, True), (1, 1, False)])
def test_a_second_thread_only_where_the_share_holds_it(monkeypatch, weights, processes, cores, overlap):
    """One thread matches the next pair while another refines, where the process's share of
    the cores holds both: never more busy threads than cores."""
    from types import SimpleNamespace

    import kstereo.inference.batch as batch

    monkeypatch.setattr(batch, "core_share", lambda n, cores_=None: max(1, cores // n))
    monkeypatch.setattr(batch, "set_threads", lambda threads: None)
    model = BatchRefiner(_pipeline(weights))
    model.trainer = SimpleNamespace(num_devices=processes)  # a node's processes, whatever the node count
    model.setup("predict")
    assert model._overlapping(torch.device("cpu")) is overlap
    assert model._overlapping(torch.device("meta")) is False  # off a CPU: one thread
    with pytest.raises(ValueError, match="threads must be"):
        BatchRefiner(_pipeline(weights), threads=0)


def test_the_record_is_written_before_the_folder_appears(tmp_path):
    d = torch.full((1, 1, 4, 6), 2.0)
    result = PipelineResult(d, torch.zeros_like(d), d, torch.ones_like(d, dtype=torch.bool))
    seen = []

    def on_staged(info):
        staged = [p for p in tmp_path.iterdir() if p.name.startswith(".pair.")]
        seen.append((info["density"], (tmp_path / "pair").exists(), len(list(staged[0].iterdir()))))

    write_result(result, torch.rand(1, 1, 4, 6), tmp_path / "pair", on_staged=on_staged)
    assert seen == [(1.0, False, 7)] and (tmp_path / "pair").is_dir()


def test_lightning_refusals_are_one_line():
    with pytest.raises(ValueError, match=r"^strategy='nonsense': You selected an invalid strategy name"):
        batch_trainer("cpu", 2, strategy="nonsense")
    with pytest.raises(ValueError, match=r"^devices=0: ") as caught:
        batch_trainer("cpu", 0)
    assert "\n" not in str(caught.value)


# -- one process, in this one -----------------------------------------------------------------
def test_rerun_skips_complete_pairs_and_a_bad_pair_is_reported(scenes, weights, tmp_path, capsys):
    folder, lines = scenes
    pairs = _triples(folder, lines[:3]) + [(folder / "l0.png", tmp_path / "late.png", "late")]
    pipe, out = _pipeline(weights), tmp_path / "out"
    report = refine_dataset(pairs, out, pipe, progress=False, threads=None)
    captured = capsys.readouterr()
    assert (report.written, report.skipped, [name for name, _ in report.failed]) == (3, 0, ["late"])
    assert "wrote 3 of 4 pairs" in captured.out and "late.png: image file not found" in captured.err
    assert (out / FAILURES).read_text() == f"late: {tmp_path / 'late.png'}: image file not found\n"
    assert [r["name"] for r in _summary(out)] == ["p0", "p1", "p2"] and {r["rank"] for r in _summary(out)} == {0}
    assert not (out / RECORDS).exists()
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.pfm")}
    first = _summary(out)

    report = refine_dataset(pairs, out, pipe, progress=False, threads=None)  # nothing new: nothing rewritten
    assert "skipping 3 of 4 pairs: complete in" in capsys.readouterr().out
    assert (report.written, report.skipped, len(report.failed)) == (0, 3, 1)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.pfm")} == stamps and _summary(out) == first

    write_image(tmp_path / "late.png", read_image(folder / "r0.png"), 16)  # the bad pair repaired
    report = refine_dataset(pairs, out, pipe, progress=False, verbose=False, threads=None)
    assert (report.written, report.skipped, report.failed) == (1, 3, [])
    assert [r["name"] for r in _summary(out)] == ["p0", "p1", "p2", "late"] and not (out / FAILURES).exists()
    assert _summary(out)[:3] == first  # the earlier lines are kept as they were


def test_a_rerun_after_a_kill_repairs_what_it_left(scenes, weights, tmp_path):
    """What SIGKILL can leave: a half-written staging folder, a record whose folder was never
    renamed into place, a record line cut short, and no merged summary."""
    folder, lines = scenes
    pairs = _triples(folder, lines[:3])
    pipe, out = _pipeline(weights), tmp_path / "out"
    refine_dataset(pairs[:1], out, pipe, progress=False, verbose=False, threads=None)
    (out / SUMMARY).unlink()
    staging = out / f".p1.{999999}.tmp"
    staging.mkdir()
    (staging / "disparity.pfm").write_bytes(b"Pf\n")  # half written
    (out / RECORDS).mkdir()
    (out / RECORDS / "rank1.jsonl").write_text(
        json.dumps({"name": "p1", "status": "ok", "density": 0.5, "run": "old", "rank": 1, "time": 1.0}) + "\n"
        + '{"name": "p2", "stat'  # cut short
    )  # fmt: skip
    report = refine_dataset(pairs, out, pipe, progress=False, verbose=False, threads=None)
    assert (report.written, report.skipped) == (2, 1)
    assert sorted(p.name for p in out.iterdir()) == ["p0", "p1", "p2", SUMMARY]
    summary = _summary(out)
    assert [r["name"] for r in summary] == ["p0", "p1", "p2"]
    assert summary[0]["seconds"] is None and summary[0]["density"] > 0  # p0's line was lost: read from its folder
    assert summary[1]["density"] != 0.5 and summary[1]["rank"] == 0  # p1 redone: the latest record wins

    one = tmp_path / "one"
    refine_dataset(pairs, one, pipe, progress=False, verbose=False, threads=None)
    assert _files(one) == _files(out)
    assert [r["density"] for r in _summary(one)] == [r["density"] for r in summary]


def test_overlap_gives_the_same_files(scenes, weights, tmp_path):
    folder, lines = scenes
    pairs = _triples(folder, lines[:3])
    for overlap in (False, True):
        refine_dataset(pairs, tmp_path / str(overlap), _pipeline(weights), progress=False, verbose=False,
                       threads=None, overlap=overlap)  # fmt: skip
    assert _files(tmp_path / "False") == _files(tmp_path / "True") != {}


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--devices", "two"], "--devices must be a whole number >= 1, 'auto' or GPU indices"),
        (["--devices", "0"], "--devices must be a whole number >= 1"),
        (["--num-nodes", "0"], "--num-nodes must be at least 1"),
        (["--threads", "0"], "--threads must be at least 1"),
        (["--devices", "2", "--strategy", "nonsense"], "strategy='nonsense': You selected an invalid strategy name"),
    ],
)
def test_refine_batch_bad_distributed_options(scenes, weights, tmp_path, capsys, extra, match):
    folder, lines = scenes
    listing = _list(tmp_path, [f"{folder / 'l0.png'} {folder / 'r0.png'} p0"])
    code = refine_main("--pairs", listing, "--max-disparity", 24, "--output", tmp_path / "o", "--checkpoint", weights,
                       *extra)  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and match in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_distributed_options_only_in_batch_mode(scenes, weights, tmp_path, capsys):
    folder, _ = scenes
    code = refine_main(folder / "l0.png", folder / "r0.png", "--max-disparity", 24, "--output", tmp_path / "o",
                       "--checkpoint", weights, "--devices", 2)  # fmt: skip
    assert code == 2 and "--devices: only in batch mode" in capsys.readouterr().err
    code = refine_main("--recording", tmp_path / "x.db3", "--max-disparity", 24, "--output", tmp_path / "o",
                       "--strategy", "ddp")  # fmt: skip
    assert code == 2 and "--strategy: for folders and --pairs lists" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_gpu_path_matches_the_cpu(scenes, weights, tmp_path):
    folder, lines = scenes
    pairs = _triples(folder, lines[:2])
    refine_dataset(pairs, tmp_path / "cpu", _pipeline(weights), progress=False, verbose=False, threads=None)
    report = refine_dataset(pairs, tmp_path / "gpu", _pipeline(weights), accelerator="gpu", devices=1,
                            progress=False, verbose=False, threads=None)  # fmt: skip
    assert report.written == 2
    from kstereo.data.io import read_pfm

    for name in ("p0", "p1"):
        cpu, gpu = (read_pfm(tmp_path / d / name / "disparity.pfm") for d in ("cpu", "gpu"))
        np.testing.assert_allclose(gpu, cpu, atol=1e-3)


# -- two gloo processes, started as a user starts them ----------------------------------------
@pytest.mark.slow
def test_two_processes_write_what_one_writes_and_a_rerun_skips(scenes, weights, tmp_path):
    folder, lines = scenes
    listing = _list(folder, [*lines, "l0.png missing.png bad"], "with_bad.txt")
    common = ["--pairs", listing, "--max-disparity", 24, "--checkpoint", weights]
    one = refine_cli(*common, "--output", tmp_path / "one", cwd=tmp_path)
    two = refine_cli(*common, "--output", tmp_path / "two", "--devices", 2, cwd=tmp_path)
    for run in (one, two):
        assert run.returncode == 2 and "bad: " in run.stderr and "1 of 6 pairs failed" in run.stderr, run.stderr[-3000:]
        assert "wrote 5 of 6 pairs" in run.stdout and "Traceback" not in run.stderr
    assert _files(tmp_path / "one") == _files(tmp_path / "two")  # byte for byte, failures.txt included
    assert (tmp_path / "two" / FAILURES).read_text().startswith("bad: ")
    summaries = {name: _summary(tmp_path / name) for name in ("one", "two")}
    densities = {name: [(r["name"], r["density"]) for r in summary] for name, summary in summaries.items()}
    assert densities["one"] == densities["two"]
    assert {r["rank"] for r in summaries["two"]} == {0, 1} and {r["rank"] for r in summaries["one"]} == {0}
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == sorted([FAILURES, SUMMARY,
                                                                           *(f"p{i}" for i in range(5))])  # fmt: skip
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "two").rglob("*.pfm")}

    again = refine_cli(*common, "--output", tmp_path / "two", "--devices", 2, cwd=tmp_path)
    assert again.returncode == 2 and "skipping 5 of 6 pairs: complete in" in again.stdout, again.stderr[-3000:]
    assert "wrote 0 of 6 pairs" in again.stdout and "5 skipped" in again.stdout
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "two").rglob("*.pfm")} == stamps
    assert _summary(tmp_path / "two") == summaries["two"]


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_part_way_then_a_rerun_completes_the_set(scenes, weights, tmp_path):
    """SIGKILL the run (its rank 0, the process the user started) while both processes are in a
    larger pair; the other process dies with it, and a re-run completes the set with the files
    one uninterrupted process writes."""
    folder, lines = scenes
    for i in (2, 3):  # the second pair of each process is large: it is being refined when the kill comes
        for side in "lr":
            write_image(folder / f"big{side}{i}.png", np.tile(read_image(folder / f"{side}{i}.png"), (8, 7)), 16)
    big = ["bigl2.png bigr2.png p2", "bigl3.png bigr3.png p3"]
    listing = _list(folder, [*lines[:2], *big, lines[4], "l0.png r0.png p5"], "kill.txt")
    common = ["--pairs", listing, "--max-disparity", 24, "--checkpoint", weights, "--output", tmp_path / "two"]
    run = subprocess.Popen([sys.executable, "-m", "kstereo.refine", *map(str, common), "--devices", "2"],
                           cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    children = []
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not all((tmp_path / "two" / n).is_dir() for n in ("p0", "p1")):
            children = _children(run.pid) or children
            assert run.poll() is None, run.stderr.read()[-3000:]
            time.sleep(0.02)
        children = _children(run.pid) or children
        os.kill(run.pid, signal.SIGKILL)
        run.wait()
        done = sorted(p.name for p in (tmp_path / "two").iterdir() if not p.name.startswith("."))
        assert done[:2] == ["p0", "p1"] and len(done) < 5 and SUMMARY not in done  # part-way
        assert children, "no second process was seen"
        deadline = time.time() + 30
        while time.time() < deadline and any(map(_alive, children)):
            time.sleep(0.1)
        assert not any(map(_alive, children))  # nothing goes on writing behind the kill
    finally:
        for pid in [run.pid, *children]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        run.stderr.close()

    again = refine_cli(*common, "--devices", 2, cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"skipping {len(done)} of 6 pairs" in again.stdout and f"wrote {6 - len(done)} of 6" in again.stdout
    summary = _summary(tmp_path / "two")
    assert [r["name"] for r in summary] == [f"p{i}" for i in range(6)]  # each once, in order
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == [*(f"p{i}" for i in range(6)), SUMMARY]
    assert refine_main(*common[:-1], tmp_path / "one") == 0  # one process, uninterrupted
    assert _files(tmp_path / "one") == _files(tmp_path / "two")
