import json
import subprocess
import sys

import pytest

from kstereo.data.io import read_image, read_pfm
from kstereo.data.render import RenderConfig, config_digest, main, render_scene, split_digest, write_split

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


def test_command_line(tmp_path, capsys):
    cmd = [sys.executable, "-m", "kstereo.data.render", "--output", str(tmp_path), "--count", "1"]
    size = ["--height", "24", "--width", "32"]
    out = subprocess.run([*cmd, *size, "--split", "validation", "--profile", "sparse"], capture_output=True)
    assert out.returncode == 0, out.stderr.decode()
    assert (tmp_path / "validation" / "pfmDisp" / "scene1100000_0_right.pfm").is_file()
    for bad, message in ((["--profile", "sunny"], "invalid choice: 'sunny'"), (["--bits", "10"], "invalid choice")):
        with pytest.raises(SystemExit) as exit_:
            main([*cmd[3:], *size, *bad])
        assert exit_.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*cmd[3:-1], "0"])
    assert "--count must be at least 1, got 0" in capsys.readouterr().err


def test_profiles_get_their_seeds_digest_and_bit_depth(tmp_path):
    twelve = RenderConfig(**{**TINY.__dict__, "bits": 12})
    names = write_split(tmp_path / "a", 1, "test", config=twelve, progress=False, profile="passive")
    assert names == ["scene2300000_0"]
    manifest = json.loads((tmp_path / "a" / "test" / "render.json").read_text())
    assert manifest["digest"] == split_digest(twelve, "passive") != config_digest(twelve)
    assert manifest["profile"]["name"] == "passive"
    stored = read_image(tmp_path / "a" / "test" / "nirColormanaged" / "scene2300000_0_left.png")  # 16-bit PNG
    rendered = render_scene(2_300_000, twelve, profile="passive")["left"][0].numpy()
    assert abs(stored - rendered).max() < 1e-5 and abs(stored * 4095 - (stored * 4095).round()).max() < 0.05
    with pytest.raises(ValueError, match="digest"):
        write_split(tmp_path / "a", 1, "test", config=twelve, progress=False, profile="lowlight")
    assert write_split(tmp_path / "b", 1, "training", config=TINY, progress=False, profile="randomised") == [
        "scene0500000_0"
    ]
