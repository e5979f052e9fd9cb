import json
import subprocess
import sys

import pytest

from kstereo.data.io import read_pfm
from kstereo.data.render import RenderConfig, config_digest, write_split

TINY = RenderConfig(height=24, width=32, focal=29.0, min_disparity=2, max_disparity=8, supersample=1)


def test_write_split_layout_manifest_and_resume(tmp_path):
    names = write_split(tmp_path, 2, "test", config=TINY, progress=False)
    assert names == ["scene2000000_0", "scene2000001_0"]
    root = tmp_path / "test"
    files = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert len(files) == 1 + 2 * 8 and not [f for f in files if ".tmp" in f]  # no temporary left over
    assert json.loads((root / "render.json").read_text())["digest"] == config_digest(TINY)
    assert read_pfm(root / "pfmDisp" / "scene2000000_0_left.pfm").shape == (24, 32)
    before = (root / "pfmDisp" / "scene2000000_0_right.pfm").stat().st_mtime_ns
    assert write_split(tmp_path, 3, "test", config=TINY, progress=False)[-1] == "scene2000002_0"
    assert (root / "pfmDisp" / "scene2000000_0_right.pfm").stat().st_mtime_ns == before  # complete scenes kept


def test_write_split_refuses_other_settings(tmp_path):
    write_split(tmp_path, 1, "validation", config=TINY, progress=False)
    with pytest.raises(ValueError, match="digest"):
        write_split(tmp_path, 1, "validation", config=RenderConfig(**{**TINY.__dict__, "bits": 16}), progress=False)
    (tmp_path / "validation" / "render.json").unlink()
    with pytest.raises(ValueError, match="unknown renderer version"):
        write_split(tmp_path, 1, "validation", config=TINY, progress=False)


def test_command_line(tmp_path):
    cmd = [sys.executable, "-m", "kstereo.data.render", "--output", str(tmp_path), "--count", "1"]
    out = subprocess.run([*cmd, "--height", "24", "--width", "32", "--split", "validation"], capture_output=True)
    assert out.returncode == 0, out.stderr.decode()
    assert (tmp_path / "validation" / "pfmDisp" / "scene1000000_0_right.pfm").is_file()
    bad = subprocess.run([*cmd[:-1], "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--count must be at least 1" in bad.stderr
