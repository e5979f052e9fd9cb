from dataclasses import replace

from kstereo.data.render import RENDERER_VERSION, RenderConfig, config_digest


def test_digest_changes_with_every_setting():
    base = config_digest(RenderConfig())
    assert base == config_digest(RenderConfig()) and len(base) == 12
    for change in ({"bits": 16}, {"dot_density": 0.31}, {"blur_sigma": 0.0}, {"objects": (4, 8)}):
        assert config_digest(replace(RenderConfig(), **change)) != base, change
    assert config_digest(RenderConfig(), "sparse") != base
    assert isinstance(RENDERER_VERSION, int)
