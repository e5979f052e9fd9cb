import pytest
import torch
import torch.nn.functional as F

from kstereo.core.box import box_mean, box_sum


class TestBoxSum:
    @pytest.mark.parametrize(("shape", "window"), [((1, 1, 5, 7), 3), ((2, 3, 9, 4), 4), ((6, 6), 1), ((3, 8, 8), 8)])
    def test_cardinality(self, shape, window, device, dtype):
        out = box_sum(torch.rand(shape, device=device, dtype=dtype), window)
        assert out.shape == (*shape[:-2], shape[-2] - window + 1, shape[-1] - window + 1) and out.dtype == dtype

    @pytest.mark.parametrize("window", [1, 2, 3, 5, 7])
    def test_equals_average_pooling(self, window, device, dtype):
        x = torch.rand(2, 3, 17, 23, device=device, dtype=dtype)
        torch.testing.assert_close(box_mean(x, window), F.avg_pool2d(x, window, stride=1))
        torch.testing.assert_close(box_sum(x, window), F.avg_pool2d(x, window, stride=1) * window**2)

    def test_does_not_modify_its_input(self):
        x = torch.rand(1, 1, 6, 6)
        before = x.clone()
        box_sum(x, 3)
        assert torch.equal(x, before)

    def test_exception(self):
        with pytest.raises(
            ValueError, match=r"5x5 window sum needs an image of at least 5x5, got shape \(1, 1, 4, 9\)"
        ):
            box_sum(torch.rand(1, 1, 4, 9), 5)
        with pytest.raises(ValueError, match="window must be >= 1, got 0"):
            box_sum(torch.rand(1, 1, 4, 4), 0)
        with pytest.raises(TypeError, match="x must be a floating-point tensor"):
            box_sum(torch.zeros(4, 4, dtype=torch.int64), 2)

    def test_gradcheck(self, device):
        x = torch.rand(1, 2, 6, 7, device=device, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda t: box_mean(t, 3), (x,))

    def test_dynamo(self, device, dtype, torch_optimizer):
        x = torch.rand(1, 2, 9, 9, device=device, dtype=dtype)
        compiled = torch_optimizer(lambda t: box_sum(t, 3))
        torch.testing.assert_close(compiled(x), box_sum(x, 3))
