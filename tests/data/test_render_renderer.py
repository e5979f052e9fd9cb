import pytest
import torch

from kstereo.data.render import RenderConfig, render_scene
from kstereo.matching import HierarchicalZNCCMatcher
from kstereo.matching.subpixel import image_interpolation

SMALL = RenderConfig(height=120, width=160, focal=145.0, min_disparity=8, max_disparity=40, supersample=2)


@pytest.mark.slow  # renders the default frame twice
def test_outputs_and_determinism():
    a, b = render_scene(3, SMALL), render_scene(3, SMALL)
    for key in ("left", "right", "left_rgb", "disparity", "disparity_right", "occlusion", "shadow"):
        assert torch.equal(a[key], b[key]), key
    assert a["left"].shape == (1, 120, 160) and a["left_rgb"].shape == (3, 120, 160)
    assert a["left"].min() >= 0 and a["left"].max() <= 1
    assert torch.isfinite(a["disparity"]).all()
    assert 5 < float(a["disparity"].min()) and float(a["disparity"].max()) < 60
    assert a["occlusion"].any()
    # the projector sits apart from both cameras: its shadows occur in typical scenes
    assert sum(bool(render_scene(s, SMALL)["shadow"].any()) for s in range(4)) >= 2
    assert not torch.equal(render_scene(4, SMALL)["left"], a["left"])


def test_default_frames_are_pinned():
    """The original renderer's frames for this seed; if this fails, the default render changed:
    bump ``RENDERER_VERSION`` (cache keys) and say so, the shipped weights were trained on it."""
    out = render_scene(3, SMALL)
    assert abs(float((out["left"].double() * 255).round().sum()) - 1751196.0) <= 20
    assert abs(float(out["right"].double().sum()) - 6403.584466151893) <= 0.1
    assert abs(float(out["left_rgb"].double().sum()) - 31009.346134275198) <= 0.3
    assert abs(float(out["disparity"].double().sum()) - 426182.13326120377) <= 1e-2
    assert abs(int(out["occlusion"].sum()) - 5113) <= 2 and abs(int(out["shadow"].sum()) - 2052) <= 2
    assert torch.equal(render_scene(3, SMALL, profile="active")["left"], out["left"])


def _bilinear_row(values: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    lo = x.floor().long().clamp(0, values.shape[-1] - 2)
    frac = (x - lo).clamp(0, 1)
    return values.gather(-1, lo) * (1 - frac) + values.gather(-1, lo + 1) * frac


def test_left_right_ground_truth_agree():
    out = render_scene(5, SMALL)
    d_l, d_r = out["disparity"][0], out["disparity_right"][0]
    xs = torch.arange(160).float().expand(120, -1)
    x_r = xs - d_l
    ok = ~out["occlusion"][0] & (x_r >= 0)
    back = _bilinear_row(d_r, x_r.clamp(0, 159))
    # away from depth edges the two maps agree to far below 0.05 px
    smooth = ok & ((back - d_l).abs() < 1.0)
    assert smooth.sum() > 0.9 * ok.sum()
    assert float((back - d_l)[smooth].abs().median()) < 0.01


@pytest.mark.slow
def test_ground_truth_consistent_with_images():
    """Sub-pixel estimate on well-textured, visible, lit pixels: near-zero mean signed error."""
    errors = []
    for seed in range(3):
        out = render_scene(100 + seed, SMALL)
        match = HierarchicalZNCCMatcher(48, window=7, levels=2, radius=2)(out["left"][None], out["right"][None])
        refined = image_interpolation(out["left"][None], out["right"][None], match.disparity, window=7)
        err = (refined - out["disparity"][None])[0, 0]
        good = ~out["occlusion"][0] & ~out["shadow"][0] & (err.abs() < 0.5) & (match.cost_volume[0, 2] > 0.9)
        good[:8], good[-8:], good[:, :56], good[:, -8:] = False, False, False, False
        errors.append(err[good])
    err = torch.cat(errors)
    assert err.numel() > 5000
    assert abs(float(err.mean())) < 0.03, float(err.mean())
