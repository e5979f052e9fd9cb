import pytest
import torch

from kstereo.models import BayesianRefiner, FusedRefiner


def inputs(b=2, h=13, w=29, taps=7, dtype=torch.float32):
    d = (torch.rand(b, 1, h, w) * 8 + 40).to(dtype)
    return d, (torch.rand(b, taps, h, w) * 2 - 1).to(dtype), (torch.rand(b, taps, h, w) > 0.2).to(dtype)


def scrambled(**kwargs) -> BayesianRefiner:
    """A refiner with every weight random (the untrained one has near-zero output layers and
    identity head filters, which would hide mistakes in them)."""
    model = BayesianRefiner(**kwargs).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.3)
    return model


def assert_same(model, fused, args, tol=5e-6):
    """Equal to float rounding: within ``tol`` of the output's own scale (the summation order differs)."""
    assert_outputs_equal(model.predict(*args), fused(*args), tol)


def assert_outputs_equal(want, got, tol, where=None):
    """Each output of ``got`` within ``tol`` of ``want``'s own scale, at the pixels ``where``."""
    for name, a, b in zip(("disparity", "p_out", "delta"), want, got, strict=True):
        a, b = (a, b) if where is None else (a[where], b[where])
        scale = max(1.0, float(a.abs().max()))
        torch.testing.assert_close(b, a, atol=tol * scale, rtol=0, msg=lambda m, n=name: f"{n}: {m}")


@pytest.mark.parametrize(("h", "w"), [(1, 1), (13, 29), (64, 64), (97, 50), (130, 17)])
def test_equals_layer_by_layer_prediction(h, w):
    model = scrambled()
    assert_same(model, FusedRefiner(model, band_rows=32, chunk_pixels=300), inputs(h=h, w=w))


def test_equals_in_float64_and_without_outlier_branch():
    model = scrambled(outlier_branch=False).double()
    fused = FusedRefiner(model, band_rows=16)
    args = inputs(h=40, w=33, dtype=torch.float64)
    assert_same(model, fused, args, tol=1e-12)
    assert (fused(*args).p_out == 0).all()


def test_non_nested_pool_windows_pool_directly():
    # float64: with these windows the scrambled head sees inputs of ~100, whose float32
    # rounding alone moves p_out by ~1e-5; the pooling itself must agree exactly.
    model = scrambled(context_windows=(3, 4, 6)).double()
    assert_same(model, FusedRefiner(model, band_rows=12), inputs(h=41, w=37, dtype=torch.float64), tol=1e-12)


@pytest.mark.slow  # renders a scene and runs the matcher
def test_shipped_weights_on_a_matched_pair():
    from kstereo.data.render import RenderConfig, render_scene
    from kstereo.inference import pretrained
    from kstereo.matching import HierarchicalZNCCMatcher

    scene = render_scene(7, RenderConfig(height=96, width=128, max_disparity=40))
    match, cues = HierarchicalZNCCMatcher(40, levels=2).match_with_cues(scene["left"][None], scene["right"][None])
    model = pretrained()
    args = (*match, cues) if model.cue_channels else tuple(match)
    assert_same(model, FusedRefiner(model), args)
    # the candidates alone, as the pipeline refines them: equal to 1e-6 there
    mask = torch.rand(match.disparity.shape, generator=torch.Generator().manual_seed(0)) > 0.5
    full, part = FusedRefiner(model)(*args), FusedRefiner(model)(*args, mask=mask)
    torch.testing.assert_close(part.p_out[mask], full.p_out[mask], atol=1e-6, rtol=0)
    torch.testing.assert_close(part.delta[mask], full.delta[mask], atol=1e-6, rtol=0)


def test_single_pass_whatever_the_mode_and_follows_weight_changes():
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16)
    args = inputs()
    model.train()  # sampling and dropout would be on in a plain forward
    assert_same(model, fused, args)
    assert model.training
    with torch.no_grad():
        model.regression[-1].bias_mu.add_(1.5)
    assert_same(model, fused, args)


@pytest.mark.slow  # Inductor: C++ builds, seconds on a CPU
def test_compiles():
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16, chunk_pixels=512)
    args = inputs(b=1, h=16, w=24)
    compiled = torch.compile(fused, dynamic=False)
    torch.testing.assert_close(compiled(*args).disparity, fused(*args).disparity, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(("h", "w"), [(1, 1), (40, 33)])
def test_equals_prediction_on_every_device_and_dtype(h, w, device, dtype):
    model = scrambled().to(device, dtype)
    fused = FusedRefiner(model, band_rows=16, chunk_pixels=256)
    args = tuple(t.to(device) for t in inputs(h=h, w=w, dtype=dtype))
    out = fused(*args)
    assert all(t.device.type == device.type and t.dtype == dtype for t in out)
    assert_same(model, fused, args, tol=5e-6 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("radius", [1, 3])
def test_cardinality(batch, radius):
    model = scrambled(radius=radius)
    out = FusedRefiner(model, band_rows=16)(*inputs(b=batch, h=21, w=18, taps=2 * radius + 1))
    assert out.disparity.shape == out.p_out.shape == out.delta.shape == (batch, 1, 21, 18)


def test_return_logits_head():
    model = scrambled()
    model.head.return_logits = True
    assert_same(model, FusedRefiner(model, band_rows=16), inputs(h=20, w=17))


def test_has_no_gradient():
    model = scrambled()
    d, v, s = inputs(h=8, w=9)
    out = FusedRefiner(model, band_rows=16)(d, v.requires_grad_(True), s)
    assert not any(t.requires_grad for t in out)


@pytest.mark.slow  # Dynamo unrolls the band and chunk loops
def test_dynamo_eager(torch_optimizer):
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16, chunk_pixels=512)
    args = inputs(b=1, h=20, w=24)
    torch.testing.assert_close(torch_optimizer(fused)(*args).disparity, fused(*args).disparity)


def test_errors_name_the_problem():
    with pytest.raises(TypeError, match="BayesianRefiner"):
        FusedRefiner(torch.nn.Conv2d(1, 1, 1))
    with pytest.raises(ValueError, match="multiple of 16"):
        FusedRefiner(BayesianRefiner(), band_rows=24)
    with pytest.raises(ValueError, match="chunk_pixels"):
        FusedRefiner(BayesianRefiner(), chunk_pixels=0)
    fused = FusedRefiner(BayesianRefiner())
    d, v, s = inputs()
    with pytest.raises(ValueError, match="cost_volume must have shape"):
        fused(d, v[:, :5], s)
    with pytest.raises(TypeError, match="floating-point"):
        fused(d.long(), v, s)


def test_exception():
    with pytest.raises(ValueError, match="band_rows must be >= 1, got 0"):
        FusedRefiner(BayesianRefiner(), band_rows=0)
    with pytest.raises(TypeError, match="band_rows must be an integer, got 16.0"):
        FusedRefiner(BayesianRefiner(), band_rows=16.0)
    with pytest.raises(ValueError, match="band_rows must be a positive multiple of 8"):
        FusedRefiner(BayesianRefiner(context_windows=(2, 8)), band_rows=12)
    unfusable = BayesianRefiner()
    unfusable.stem[0].padding_mode = "zeros"
    with pytest.raises(ValueError, match="odd square stem convolution with 'same' replicate padding"):
        FusedRefiner(unfusable)
    unfusable = BayesianRefiner(context_channels=8)
    unfusable.context.level_convs[0] = torch.nn.Conv2d(72, 8, 3, padding=1)
    with pytest.raises(ValueError, match=r"1x1 context convolutions, got kernel \(3, 3\)"):
        FusedRefiner(unfusable)
    fused = FusedRefiner(BayesianRefiner())
    d, v, s = inputs()
    with pytest.raises(TypeError, match="the model is torch.float32"):
        fused(d.double(), v.double(), s.double())
    with pytest.raises(ValueError, match="share B, H and W"):
        fused(d[..., :5], v, s)


def test_products_are_padded_to_whole_lanes_with_the_same_result():
    from kstereo.models._fused_steps import _padded, run

    w1, b1, w2, b2 = torch.randn(25, 10), torch.randn(25), torch.randn(1, 25), torch.randn(1)
    steps = [("linear", (w1, b1)), ("leaky_relu", 0.1), ("linear", (w2, b2))]
    padded = _padded(steps)
    assert padded[0][1][0].shape == (32, 10) and padded[0][1][1].shape == (32,)
    assert padded[2][1][0].shape == (1, 32)  # the last product keeps its one output
    x = torch.randn(50, 10)
    torch.testing.assert_close(run(padded, x), run(steps, x))


def blobs(b, h, w, seed=0) -> torch.Tensor:
    """A bool mask of scattered pixels and runs, as the selection's candidates look."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 1, h, w, generator=g) > 0.6


@pytest.mark.parametrize(("h", "w"), [(13, 29), (70, 41)])
def test_a_mask_computes_its_pixels_alone_with_the_same_result(h, w):
    model = scrambled()
    fused = FusedRefiner(model, band_rows=32, chunk_pixels=300)
    args = inputs(h=h, w=w)
    mask = blobs(2, h, w)
    full, part = fused(*args), fused(*args, None, mask)
    assert_outputs_equal(full, part, 5e-6, mask)  # the context is gathered: another rounding
    assert (part.p_out[~mask] == 1).all() and (part.delta[~mask] == 0).all()
    assert torch.equal(part.disparity[~mask], args[0][~mask])  # the raw disparity


def test_a_mask_of_every_pixel_or_none():
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16)
    args = inputs(h=20, w=24)
    full = fused(*args)
    every = fused(*args, None, torch.ones(2, 1, 20, 24, dtype=torch.bool))
    none = fused(*args, None, torch.zeros(2, 1, 20, 24, dtype=torch.bool))
    assert_outputs_equal(full, every, 5e-6)
    assert (none.p_out == 1).all() and torch.equal(none.disparity, args[0])


def test_a_mask_with_cues():
    model = scrambled(cue_channels=4)
    d, v, s = inputs(h=24, w=31)
    cues = torch.rand(2, 4, 24, 31)
    mask = blobs(2, 24, 31, seed=3)
    fused = FusedRefiner(model, band_rows=16, chunk_pixels=100)
    assert_outputs_equal(fused(d, v, s, cues), fused(d, v, s, cues, mask), 5e-6, mask)


def test_a_mask_in_float64_and_with_windows_the_kernel_does_not_take():
    for model in (scrambled().double(), scrambled(context_windows=(3, 4, 6)).double()):  # (3, 4, 6): no bit masks
        fused = FusedRefiner(model, band_rows=48, chunk_pixels=200)
        args = inputs(h=70, w=41, dtype=torch.float64)  # two bands
        mask = blobs(2, 70, 41, seed=5)
        assert_outputs_equal(fused(*args), fused(*args, None, mask), 1e-12, mask)


def test_a_bad_mask_names_the_problem():
    fused = FusedRefiner(BayesianRefiner())
    d, v, s = inputs()
    with pytest.raises(TypeError, match="mask must be a bool tensor, got torch.float32"):
        fused(d, v, s, None, torch.ones_like(d))
    with pytest.raises(ValueError, match=r"mask \(2, 1, 13, 28\) must have d_raw's shape \(2, 1, 13, 29\)"):
        fused(d, v, s, None, torch.ones(2, 1, 13, 28, dtype=torch.bool))
    with pytest.raises(ValueError, match="mask is on meta, d_raw on cpu"):
        fused(d, v, s, None, torch.ones(2, 1, 13, 29, dtype=torch.bool, device="meta"))


def test_the_workspace_keeps_one_buffer_per_key():
    from kstereo.models._fused_steps import Workspace

    space, like = Workspace(), torch.zeros(1)
    a = space.rows("a", 10, 4, like)
    assert a.shape == (10, 4) and space.rows("a", 6, 4, like).data_ptr() == a.data_ptr()
    assert space.rows("a", 20, 4, like).shape == (20, 4)  # grows when asked for more
    assert space.rows("b", 3, 4, like).data_ptr() != space.rows("a", 3, 4, like).data_ptr()


def test_the_compiled_first_pooling_equals_the_tensor_one():
    from kstereo.models.fused import _block_stats, _first_block_stats, _first_stats_compiled

    stem = torch.randn(2, 5, 12, 18).contiguous(memory_format=torch.channels_last)
    assert _first_stats_compiled(stem) and not _first_stats_compiled(stem[..., :11, :])  # odd: the tensor path
    assert not _first_stats_compiled(torch.randn(2, 5, 12, 18))  # channels-first
    high, low, total, count = _block_stats(stem, stem, stem, torch.ones_like(stem[:, :1]), 2)
    stats = _first_block_stats(stem)
    assert torch.equal(stats, torch.cat([high, total / count, low], 1))
    assert torch.equal(stats[:, 5:10] * 4, total)  # the sums, exactly


def test_a_nearly_full_mask_computes_the_frame_and_still_refuses_the_rest():
    model = scrambled()
    fused = FusedRefiner(model, band_rows=16)
    args = inputs(h=20, w=24)
    mask = torch.rand(2, 1, 20, 24, generator=torch.Generator().manual_seed(4)) > 0.02  # ~98%: the dense path
    full, part = fused(*args), fused(*args, None, mask)
    assert_outputs_equal(full, part, 0.0, mask)  # the whole frame's computation: bit-identical
    assert (~mask).any() and (part.p_out[~mask] == 1).all() and torch.equal(part.disparity[~mask], args[0][~mask])
