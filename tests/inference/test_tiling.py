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


def test_tiled_with_a_mask_fused_and_layer_by_layer_alike():
    from kstereo.inference import refine_tiled

    model = BayesianRefiner(radius=3).eval()
    with torch.no_grad():  # outputs that vary, so a swapped mask shows
        for p in model.parameters():
            p.normal_(0.0, 0.3)
    d = (torch.rand(1, 1, 70, 101) * 40).round()
    v, s = torch.rand(1, 7, 70, 101), torch.ones(1, 7, 70, 101)
    mask = torch.rand(1, 1, 70, 101, generator=torch.Generator().manual_seed(2)) > 0.5
    full = model.predict(d, v, s)
    for fused in (True, False):
        disp, p_out = refine_tiled(model, d, v, s, 32, fused=fused, mask=mask)
        torch.testing.assert_close(disp[mask], full.disparity[mask], atol=1e-4, rtol=1e-5)  # float32 at ~70 px
        torch.testing.assert_close(p_out[mask], full.p_out[mask], atol=1e-5, rtol=0)
        assert torch.equal(disp[~mask], d[~mask]) and (p_out[~mask] == 1).all()
    with pytest.raises(ValueError, match="must have d_raw's shape"):
        refine_tiled(model, d, v, s, 32, mask=mask[..., :50])
    with pytest.raises(TypeError, match="mask must be a bool tensor"):
        refine_tiled(model, d, v, s, 32, fused=False, mask=mask.float())
