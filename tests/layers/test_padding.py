import pytest
import torch
import torch.nn.functional as F

from kstereo.layers import ReplicatePad2d, replicate_pad2d


class TestReplicatePad2d:
    def test_smoke(self, device, dtype):
        x = torch.rand(2, 3, 4, 5, device=device, dtype=dtype)
        out = ReplicatePad2d(1)(x)
        assert out.shape == (2, 3, 6, 7) and out.dtype == dtype and out.device.type == device.type
        assert repr(ReplicatePad2d((1, 2, 3, 4))) == "ReplicatePad2d(padding=(1, 2, 3, 4))"

    @pytest.mark.parametrize("shape", [(1, 1, 1, 1), (2, 3, 4, 5), (1, 2, 7, 3)])
    @pytest.mark.parametrize("padding", [0, 1, 3, (2, 0, 0, 3), (0, 5, 4, 0), (9, 9, 9, 9)])
    def test_bit_identical_to_f_pad(self, shape, padding, device, dtype):
        x = torch.rand(shape, device=device, dtype=dtype)
        want = F.pad(x, (padding,) * 4 if isinstance(padding, int) else padding, mode="replicate")
        got = replicate_pad2d(x, padding)
        assert torch.equal(got, want) and got.is_contiguous()

    def test_non_contiguous_input(self):
        x = torch.rand(2, 3, 5, 4).transpose(-1, -2)
        assert torch.equal(replicate_pad2d(x, 2), F.pad(x, (2, 2, 2, 2), mode="replicate"))

    def test_gradient_equals_replication_pad(self, device):
        x = torch.rand(2, 3, 4, 5, device=device, dtype=torch.float64, requires_grad=True)
        weight = torch.randn(2, 3, 9, 8, device=device, dtype=torch.float64)
        got = torch.autograd.grad((replicate_pad2d(x, (1, 2, 3, 2)) * weight).sum(), x)[0]
        want = torch.autograd.grad((F.pad(x, (1, 2, 3, 2), mode="replicate") * weight).sum(), x)[0]
        torch.testing.assert_close(got, want)

    def test_gradcheck(self, device):
        x = torch.rand(1, 2, 3, 4, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: replicate_pad2d(t, (2, 1, 0, 3)), (x,))

    def test_module_equals_function(self, device, dtype):
        x = torch.rand(1, 2, 5, 6, device=device, dtype=dtype)
        assert torch.equal(ReplicatePad2d((1, 0, 2, 1))(x), replicate_pad2d(x, (1, 0, 2, 1)))

    def test_exception(self):
        x = torch.rand(1, 1, 4, 4)
        with pytest.raises(ValueError, match=r"x must have shape \(B, C, H, W\), got \(4, 4\)"):
            replicate_pad2d(torch.rand(4, 4), 1)
        with pytest.raises(ValueError, match=r"padding must be an int or \(left, right, top, bottom\), got \(1, 2\)"):
            replicate_pad2d(x, (1, 2))
        with pytest.raises(ValueError, match="each padding size must be >= 0, got -1"):
            ReplicatePad2d((1, -1, 0, 0))
        with pytest.raises(TypeError, match="each padding size must be an integer, got 1.5"):
            replicate_pad2d(x, (1.5, 0, 0, 0))
        with pytest.raises(ValueError, match="padding must be an int"):
            replicate_pad2d(x, True)
        with pytest.raises(ValueError, match=r"cannot replicate the edge of an empty image, got shape \(1, 1, 4, 0\)"):
            replicate_pad2d(torch.rand(1, 1, 4, 0), 1)

    def test_dynamo(self, device, dtype, torch_optimizer):
        layer = ReplicatePad2d((2, 1, 1, 2))
        compiled = torch_optimizer(layer, fullgraph=True)
        x = torch.rand(2, 3, 4, 5, device=device, dtype=dtype, requires_grad=True)
        assert torch.equal(compiled(x), layer(x))
        compiled(x).sum().backward()
        assert torch.equal(x.grad, torch.autograd.grad(layer(x).sum(), x)[0])
