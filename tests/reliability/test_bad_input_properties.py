"""Property-based bad-input suite: every public layer either gives a finite, documented
result or raises one clear error (ValueError/TypeError); no NaN leaks from forward or backward."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from kstereo.layers import (
    CostVolumeTruncate,
    FastContextAggregation,
    LeakyHardswish,
    MCDropout,
    SeparableOutlierHead,
    VariationalConv1x1,
)
from kstereo.losses import MixtureSigmaNLL
from kstereo.matching import HierarchicalZNCCMatcher, ZNCCCostVolume, zncc_cost_volume
from kstereo.models import BayesianRefiner

SIZES = st.integers(1, 12)
FLOATS = st.sampled_from([torch.float32, torch.float64])
LAYOUT = st.sampled_from(["contiguous", "channels_last", "transposed"])


def layout(x: torch.Tensor, kind: str) -> torch.Tensor:
    if kind == "channels_last" and x.dim() == 4:
        return x.contiguous(memory_format=torch.channels_last)
    if kind == "transposed" and x.dim() == 4:
        return x.transpose(-1, -2).contiguous().transpose(-1, -2)  # non-contiguous view, same shape
    return x


def finite_forward_backward(fn, *inputs):
    inputs = [t.detach().requires_grad_(True) if torch.is_floating_point(t) else t for t in inputs]
    out = fn(*inputs)
    outs = out if isinstance(out, tuple) else (out,)
    for o in outs:
        assert torch.isfinite(o).all()
    total = sum(o.float().sum() for o in outs if o.requires_grad)
    if isinstance(total, torch.Tensor):
        total.backward()
        for t in inputs:
            if t.grad is not None:
                assert torch.isfinite(t.grad).all()


@settings(max_examples=25, deadline=None)
@given(h=SIZES, w=st.integers(2, 14), c=st.integers(1, 3), dtype=FLOATS, kind=LAYOUT, constant=st.booleans())
def test_zncc_cost_volume(h, w, c, dtype, kind, constant):
    left = torch.full((1, c, h, w), 0.3, dtype=dtype) if constant else torch.rand(1, c, h, w, dtype=dtype)
    right = torch.rand(1, c, h, w, dtype=dtype)
    layer = ZNCCCostVolume(max_disparity=w - 1, window=3)
    finite_forward_backward(layer, layout(left, kind), layout(right, kind))


@settings(max_examples=20, deadline=None)
@given(h=SIZES, w=st.integers(2, 14), radius=st.integers(0, 3), dtype=FLOATS)
def test_truncate(h, w, radius, dtype):
    volume = torch.rand(1, 5, h, w, dtype=dtype)
    d_raw = torch.randint(-3, 9, (1, 1, h, w)).to(dtype)  # also outside [0, d_max]
    finite_forward_backward(lambda v: CostVolumeTruncate(radius)(v, d_raw), volume)


@pytest.mark.slow  # hypothesis: many examples
@settings(max_examples=20, deadline=None)
@given(h=SIZES, w=SIZES, dtype=FLOATS, kind=LAYOUT)
def test_context_variational_head_activation(h, w, dtype, kind):
    x = layout(torch.randn(2, 25, h, w, dtype=dtype), kind)
    for layer in (
        FastContextAggregation(25, 2, (2, 4, 8)),
        VariationalConv1x1(25, 3),
        SeparableOutlierHead(25),
        LeakyHardswish(),
        MCDropout(0.3),
    ):
        finite_forward_backward(layer.to(dtype), x)


@pytest.mark.slow  # hypothesis: many examples through the model
@settings(max_examples=15, deadline=None)
@given(h=SIZES, w=SIZES, kind=LAYOUT)
def test_refiner(h, w, kind):
    model = BayesianRefiner()
    d = torch.randint(0, 50, (1, 1, h, w)).float()
    v, s = torch.rand(1, 7, h, w) * 2 - 1, (torch.rand(1, 7, h, w) > 0.3).float()
    finite_forward_backward(lambda a, b: model(d, a, b), layout(v, kind), layout(s, kind))


@settings(max_examples=15, deadline=None)
@given(h=st.integers(4, 24), w=st.integers(8, 40), levels=st.integers(1, 3), constant=st.booleans())
def test_matcher(h, w, levels, constant):
    if min(h, w) // 2 ** (levels - 1) < 1:
        return
    left = torch.full((1, 1, h, w), 0.5) if constant else torch.rand(1, 1, h, w)
    right = torch.rand(1, 1, h, w)
    result = HierarchicalZNCCMatcher(w - 1, window=3, levels=levels, radius=1)(left, right)
    assert all(torch.isfinite(t).all() for t in result)
    assert result.disparity.min() >= 0 and result.disparity.max() <= w - 1


@settings(max_examples=20, deadline=None)
@given(p=st.floats(0, 1), sigma_in=st.floats(0.01, 5), sigma_out=st.floats(0.01, 50), err=st.floats(-1e4, 1e4))
def test_nll_is_finite(p, sigma_in, sigma_out, err):
    pred = torch.zeros(1, 1, 2, 2)
    loss = MixtureSigmaNLL(sigma_in, sigma_out)
    finite_forward_backward(lambda a, b: loss(a, b, torch.full_like(pred, err)), pred, torch.full_like(pred, p))


@pytest.mark.parametrize("dtype", [torch.uint8, torch.int64, torch.bool])
def test_integer_tensors_rejected_clearly(dtype):
    x = torch.zeros(1, 25, 4, 4, dtype=dtype)
    for layer in (FastContextAggregation(25, 2), VariationalConv1x1(25, 2), SeparableOutlierHead(25)):
        with pytest.raises(TypeError, match="floating-point"):
            layer(x)
    with pytest.raises(TypeError, match="floating-point"):
        ZNCCCostVolume(2)(x[:, :1], x[:, :1])


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision(dtype):
    x = torch.rand(1, 25, 6, 7).to(dtype)
    for layer in (FastContextAggregation(25, 2, (2, 4)), SeparableOutlierHead(25), LeakyHardswish()):
        out = layer.to(dtype)(x)
        assert out.dtype == dtype and torch.isfinite(out).all()


def test_non_finite_pixels_rejected():
    left = torch.rand(1, 1, 8, 12)
    left[0, 0, 3, 3] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        HierarchicalZNCCMatcher(8, window=3, levels=1, radius=1)(left, torch.rand(1, 1, 8, 12))


def test_max_disparity_at_and_beyond_width():
    # a range reaching past the width is fine for the layer (e.g. 192 px at 1/8 of 128 px):
    # candidates whose window leaves the other image are 0 and flagged invalid
    pair = torch.rand(1, 1, 8, 12), torch.rand(1, 1, 8, 12)
    assert ZNCCCostVolume(11, 3)(*pair).shape[1] == 12
    for d in (12, 40):
        volume, valid = zncc_cost_volume(*pair, d, 3, return_valid=True)
        assert volume.shape[1] == d + 1 and torch.isfinite(volume).all()
        assert (volume[:, 13:] == 0).all() and not valid[:, 13:].any()
    with pytest.raises(ValueError, match="smaller than the image width"):  # the matcher still needs a match
        HierarchicalZNCCMatcher(12, levels=1)(*pair)


def test_refiner_names_a_dtype_mismatch_and_runs_in_bfloat16():
    from kstereo.models import BayesianRefiner, FusedRefiner

    model = BayesianRefiner().eval()
    d, v, s = torch.full((1, 1, 20, 30), 5.0), torch.rand(1, 7, 20, 30), torch.ones(1, 7, 20, 30)
    for run in (model, FusedRefiner(model)):
        with pytest.raises(TypeError, match="d_raw is torch.float16 on cpu, the model is torch.float32"):
            run(d.half(), v.half(), s.half())
    model = model.to(torch.bfloat16)
    for run in (model, FusedRefiner(model)):
        out = run(d.bfloat16(), v.bfloat16(), s.bfloat16())
        assert out.disparity.dtype == torch.bfloat16 and torch.isfinite(out.disparity.float()).all()
    mask = torch.rand(1, 1, 20, 30) > 0.5  # the candidates alone: the compiled kernels take no bfloat16
    out = FusedRefiner(model)(d.bfloat16(), v.bfloat16(), s.bfloat16(), mask=mask)
    assert out.disparity.dtype == torch.bfloat16 and (out.p_out[~mask] == 1).all()


def test_pipeline_takes_half_precision_images():
    from kstereo.inference import StereoPipeline
    from kstereo.models import BayesianRefiner

    pipe = StereoPipeline(BayesianRefiner(), max_disparity=16, levels=2)
    left = torch.rand(1, 1, 32, 48)
    out = pipe(left.half(), torch.roll(left, -4, dims=-1).half())
    assert out.disparity.dtype == torch.float32 and torch.isfinite(out.disparity).all()
