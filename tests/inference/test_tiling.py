import pytest
import torch

from kstereo.models import BayesianRefiner


@pytest.mark.parametrize("tile", [16, 48])
def test_tiled_equals_full_frame(tile):
    from kstereo.inference import refine_tiled

    model = BayesianRefiner(radius=3).eval()
    d = (torch.rand(1, 1, 70, 101) * 40).round()
    v, s = torch.rand(1, 7, 70, 101), torch.ones(1, 7, 70, 101)
    full = model(d, v, s)
    disp, p_out = refine_tiled(model, d, v, s, tile)
    torch.testing.assert_close(disp, full.disparity, atol=1e-5, rtol=0)
    torch.testing.assert_close(p_out, full.p_out, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="multiple of 16"):
        refine_tiled(model, d, v, s, 20)


@pytest.mark.parametrize(("windows", "halo"), [((2, 4, 8, 16), 48), ((2, 4), 16), ((2,), 12)])
def test_tile_halo_covers_the_receptive_field(windows, halo):
    from kstereo.inference import tile_halo

    model = BayesianRefiner(radius=3, context_windows=list(windows))
    assert tile_halo(model, 4 * max(windows)) == halo
    with pytest.raises(ValueError, match="tile"):
        tile_halo(model, max(windows) + 1)
