import pytest
import torch

from kstereo.data.render import RenderConfig
from kstereo.data.render.config import PATTERN_KINDS
from kstereo.data.render.pattern import projector_pattern


@pytest.mark.parametrize("kind", PATTERN_KINDS)
@pytest.mark.parametrize("density", [0.05, 0.3])
def test_density_sets_the_dot_count(kind, density):
    cfg = RenderConfig(height=120, width=160, pattern_kind=kind, dot_density=density, dot_size=0.0)
    pattern = projector_pattern(cfg, torch.Generator().manual_seed(0))
    assert pattern.shape == (1, 1, 78, 104) and float(pattern.max()) == 1.0 and pattern.min() >= 0
    share = float((pattern > 0).float().mean())
    assert 0.6 * density < share < 1.2 * density, share


def test_kinds_are_deterministic_and_differ():
    cfg = RenderConfig(height=60, width=80, dot_density=0.1)
    patterns = {}
    for kind in PATTERN_KINDS:
        a = projector_pattern(RenderConfig(**{**cfg.__dict__, "pattern_kind": kind}), torch.Generator().manual_seed(1))
        b = projector_pattern(RenderConfig(**{**cfg.__dict__, "pattern_kind": kind}), torch.Generator().manual_seed(1))
        assert torch.equal(a, b)
        patterns[kind] = a
    assert not torch.equal(patterns["random"], patterns["jittered"])
    assert not torch.equal(patterns["jittered"], patterns["grid"])


def test_grid_is_regular():
    """A regular lattice: its power spectrum has sharp peaks; random speckle's is flat."""
    peak = {}
    for kind in ("grid", "jittered", "random"):
        cfg = RenderConfig(height=200, width=200, pattern_kind=kind, dot_density=0.1, dot_size=0.0)
        dots = projector_pattern(cfg, torch.Generator().manual_seed(2))[0, 0]
        power = torch.fft.fft2(dots - dots.mean()).abs() ** 2
        peak[kind] = float(power.max() / power.mean())
    assert peak["grid"] > 10 * peak["random"] and peak["grid"] > 3 * peak["jittered"], peak
