"""``torch.compile(fullgraph=True)`` with Inductor, the backend a network author trains with:
inference and a training step (backward) through each layer a peer network takes from kstereo.

Slow (each graph is a C++ build on the CPU); the eager-backend Dynamo cases live beside each
layer's own tests."""

import pytest
import torch

from kstereo.layers import CostVolumeTruncate, FastContextAggregation, SeparableOutlierHead
from kstereo.losses import MixtureSigmaNLL
from kstereo.matching import ZNCCCostVolume

pytestmark = pytest.mark.slow


@pytest.fixture
def inductor():
    torch._dynamo.reset()
    yield lambda fn: torch.compile(fn, backend="inductor", fullgraph=True)
    torch._dynamo.reset()


def both(fn, compiled, make_inputs):
    """Eager and compiled: inference outputs, then the gradients of a training step."""
    with torch.no_grad():
        for got, want in zip(_tuple(compiled(*make_inputs())), _tuple(fn(*make_inputs())), strict=True):
            torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)
    grads = []
    for run in (compiled, fn):
        inputs = make_inputs()
        leaves = [t.requires_grad_(True) for t in inputs if torch.is_floating_point(t) and t.shape[1] != 1]
        params = list(fn.parameters()) if isinstance(fn, torch.nn.Module) else []
        loss = sum(o.square().sum() for o in _tuple(run(*inputs)) if o.requires_grad)
        grads.append(torch.autograd.grad(loss, leaves + params))
    for got, want in zip(*grads, strict=True):
        assert torch.isfinite(got).all()
        torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-3)


def _tuple(x):
    return x if isinstance(x, tuple) else (x,)


def test_zncc_cost_volume(inductor):
    # a short range: Inductor unrolls one shift per disparity (D = 21 took 4 minutes to build)
    layer = ZNCCCostVolume(3, 3, min_disparity=-1, groups=2)

    def inputs():
        g = torch.Generator().manual_seed(0)
        return torch.rand(1, 4, 6, 8, generator=g), torch.rand(1, 4, 6, 8, generator=g)

    both(layer, inductor(layer), inputs)


def test_cost_volume_truncate(inductor):
    layer = CostVolumeTruncate(2)

    def inputs():
        g = torch.Generator().manual_seed(0)
        return torch.rand(1, 8, 6, 7, generator=g), torch.randint(-2, 10, (1, 1, 6, 7), generator=g).float()

    both(layer, inductor(layer), inputs)


@pytest.mark.parametrize(("windows", "kernel_size"), [((4,), 3), ((2, 4), 1)])
def test_fast_context_aggregation(windows, kernel_size, inductor):
    # kernel_size 3 pads the pooled grid: nn.Conv2d(padding_mode="replicate") crashed here in
    # replication_pad2d_backward; the cat-based edge padding compiles
    layer = FastContextAggregation(3, 2, windows=windows, kernel_size=kernel_size)
    both(layer, inductor(layer), lambda: (torch.rand(2, 3, 9, 11, generator=torch.Generator().manual_seed(0)),))


def context_gradients(compiled, layer):
    x = torch.rand(2, 3, 9, 11, generator=torch.Generator().manual_seed(0), requires_grad=True)
    got = torch.autograd.grad(compiled(x).square().sum(), [x, *layer.parameters()])
    want = torch.autograd.grad(layer(x).square().sum(), [x, *layer.parameters()])
    return got, want


def test_fast_context_aggregation_padded_levels_train_compiled():
    # two levels with 3x3 convolutions: the step compiles and runs with Inductor; the
    # gradients are right with aot_eager and with Inductor's fusion off (see the next test)
    layer = FastContextAggregation(3, 2, windows=(2, 4), kernel_size=3)
    for options in ({"backend": "aot_eager"}, {"backend": "inductor", "options": {"max_fusion_size": 1}}):
        torch._dynamo.reset()
        got, want = context_gradients(torch.compile(layer, fullgraph=True, **options), layer)
        for g, w in zip(got, want, strict=True):
            torch.testing.assert_close(g, w, atol=1e-4, rtol=1e-3)


@pytest.mark.xfail(strict=True, reason="Inductor (torch 2.13, CPU) fuses this backward wrongly: gradients off by ~100")
def test_fast_context_aggregation_padded_levels_inductor_fused(inductor):
    layer = FastContextAggregation(3, 2, windows=(2, 4), kernel_size=3)
    got, want = context_gradients(inductor(layer), layer)
    assert all(torch.isfinite(g).all() for g in got)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, atol=1e-4, rtol=1e-3)


def test_separable_outlier_head(inductor):
    layer = SeparableOutlierHead(25, return_logits=True)
    both(layer, inductor(layer), lambda: (torch.rand(1, 25, 7, 9, generator=torch.Generator().manual_seed(0)),))


def test_mixture_sigma_nll(inductor):
    loss = MixtureSigmaNLL(0.5, 6.0, max_residual=3.0, from_logits=True, residual_tail="linear")

    def inputs():
        g = torch.Generator().manual_seed(0)
        prediction = torch.rand(2, 2, 5, 6, generator=g)[:, :1] * 4  # channel 1 of a 2: a leaf below
        return prediction.contiguous(), torch.randn(2, 1, 5, 6, generator=g), torch.rand(2, 1, 5, 6, generator=g) * 4

    compiled = inductor(loss)
    for run in (compiled, loss):
        p, z, t = inputs()
        p.requires_grad_(True)
        z.requires_grad_(True)
        run(p, z, t).backward()
        assert torch.isfinite(p.grad).all() and torch.isfinite(z.grad).all()
    torch.testing.assert_close(compiled(*inputs()), loss(*inputs()))


def test_a_network_built_from_the_layers(inductor):
    """One compiled training step through volume, truncation, context, head and loss together."""

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.features = torch.nn.Conv2d(1, 8, 3, padding=1)
            self.volume = ZNCCCostVolume(4, 3, groups=2)
            self.reduce = torch.nn.Conv3d(2, 1, 3, padding=1)
            self.truncate = CostVolumeTruncate(2)
            self.context = FastContextAggregation(10, 2, windows=(2, 4), kernel_size=1)
            self.delta = torch.nn.Conv2d(self.context.out_channels, 1, 1)
            self.to25 = torch.nn.Conv2d(self.context.out_channels, 25, 1)
            self.head = SeparableOutlierHead(25, return_logits=True)

        def forward(self, left, right):
            cost = self.reduce(self.volume(self.features(left), self.features(right)))[:, 0]
            d_raw = cost.argmax(1, keepdim=True).float()
            v_t, chi = self.truncate(cost, d_raw)
            ctx = self.context(torch.cat([v_t, chi], 1))
            return d_raw + self.delta(ctx), self.head(torch.relu(self.to25(ctx)))

    net, loss = Net(), MixtureSigmaNLL(0.5, 6.0, max_residual=3.0, from_logits=True, residual_tail="linear")

    def step(left, right, target):
        disparity, logits = net(left, right)
        return loss(disparity, logits, target)

    g = torch.Generator().manual_seed(0)
    left, right = torch.rand(1, 1, 8, 12, generator=g), torch.rand(1, 1, 8, 12, generator=g)
    target = torch.rand(1, 1, 8, 12, generator=g) * 4
    inductor(step)(left, right, target).backward()
    got = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    step(left, right, target).backward()
    for g_, w in zip(got, (p.grad for p in net.parameters()), strict=True):
        torch.testing.assert_close(g_, w, atol=1e-4, rtol=1e-3)
