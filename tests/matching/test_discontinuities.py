import pytest
import torch

from kstereo.matching.discontinuities import NearDiscontinuity, discontinuity_margin, near_discontinuity


def step(height=6, width=20, at=10, low=5.0, high=9.0):
    d = torch.full((1, 1, height, width), low)
    d[..., at:] = high
    return d


class TestNearDiscontinuity:
    def test_smoke_and_shape(self, device, dtype):
        out = near_discontinuity(torch.rand(2, 1, 9, 11, device=device, dtype=dtype) * 20, 2)
        assert out.shape == (2, 1, 9, 11) and out.dtype == torch.bool and out.device.type == device.type

    @pytest.mark.parametrize("margin", [0, 1, 3])
    def test_a_step_flags_a_band_of_two_plus_twice_the_margin(self, margin):
        out = near_discontinuity(step(), margin)[0, 0]
        columns = out.any(0).nonzero().flatten().tolist()
        assert columns == list(range(9 - margin, 11 + margin))
        assert out[:, columns].all()

    def test_small_steps_slopes_and_flat_maps_are_left_alone(self):
        assert not near_discontinuity(step(high=6.0), 3).any()  # 1 px is not larger than jump=1
        slope = torch.arange(20.0).view(1, 1, 1, 20).expand(1, 1, 5, 20).contiguous()
        assert not near_discontinuity(slope, 3).any()
        assert near_discontinuity(slope * 2, 0).all()  # 2 px per px: every pixel is on a step

    def test_vertical_steps_count(self):
        d = step().transpose(-1, -2).contiguous()
        assert near_discontinuity(d, 1)[0, 0, 8:12].all() and not near_discontinuity(d, 1)[0, 0, :8].any()

    @pytest.mark.parametrize("low", [0, 1, 2])
    def test_the_low_side_keeps_its_own_margin(self, low):
        out = near_discontinuity(step(), 3, low_side_margin=low)[0, 0]  # 5 left of column 10, 9 from it
        columns = out.any(0).nonzero().flatten().tolist()
        assert columns == list(range(9 - low, 14))  # the high side keeps 3 px past its step pixel
        assert out[:, columns].all()
        mirrored = near_discontinuity(step().flip(-1), 3, low_side_margin=low)[0, 0]
        assert torch.equal(mirrored, out.flip(-1))  # the side is the disparity's, not the direction's
        assert torch.equal(near_discontinuity(step(), 3, low_side_margin=3), near_discontinuity(step(), 3))

    def test_a_raised_band_keeps_its_middle_and_its_surroundings(self):
        d = torch.full((1, 1, 5, 30), 5.0)
        d[..., 10:20] = 9.0  # a raised band: its surroundings are the low sides, its inside the high one
        out = near_discontinuity(d, 2, low_side_margin=0)[0, 0, 2]
        assert out.nonzero().flatten().tolist() == [9, 10, 11, 12, 17, 18, 19, 20]

    def test_exceptions(self):
        with pytest.raises(ValueError, match="low_side_margin \\(3\\) must be at most margin \\(2\\)"):
            near_discontinuity(step(), 2, low_side_margin=3)
        with pytest.raises(ValueError, match="low_side_margin"):
            NearDiscontinuity(2, low_side_margin=-1)
        with pytest.raises(ValueError, match="disparity must have shape"):
            near_discontinuity(torch.zeros(1, 2, 4, 4), 1)
        with pytest.raises(TypeError, match="disparity"):
            near_discontinuity(torch.zeros(1, 1, 4, 4, dtype=torch.long), 1)
        with pytest.raises(ValueError, match="margin"):
            near_discontinuity(torch.zeros(1, 1, 4, 4), -1)
        with pytest.raises(TypeError, match="margin must be an integer"):
            NearDiscontinuity(1.5)

    def test_module_equals_function(self):
        d = torch.randint(0, 6, (2, 1, 12, 13)).float()
        assert torch.equal(NearDiscontinuity(2, jump=2.0)(d), near_discontinuity(d, 2, 2.0))
        assert torch.equal(NearDiscontinuity(2, low_side_margin=1)(d), near_discontinuity(d, 2, low_side_margin=1))
        assert "margin=2" in repr(NearDiscontinuity(2, jump=2.0))

    def test_dynamo(self):
        d = torch.randint(0, 6, (1, 1, 12, 13)).float()
        compiled = torch.compile(NearDiscontinuity(2, low_side_margin=0), backend="eager")
        assert torch.equal(compiled(d), near_discontinuity(d, 2, low_side_margin=0))


def test_discontinuity_margin_defaults_to_half_the_window():
    assert discontinuity_margin(None, 7) == 3 and discontinuity_margin(None, 9) == 4 and discontinuity_margin(1, 7) == 1
    with pytest.raises(ValueError, match="discontinuity_margin"):
        discontinuity_margin(-1, 7)
    with pytest.raises(TypeError, match="discontinuity_margin must be an integer"):
        discontinuity_margin(2.5, 7)


@pytest.mark.parametrize("margin", [1, 3, 5])
def test_near_discontinuity_equals_a_square_max_pooling(margin):
    torch.manual_seed(margin)
    d = torch.randint(0, 3, (2, 1, 23, 31)).float() * 2  # steps of 2 px everywhere at random
    steps = near_discontinuity(d, 0)
    want = torch.nn.functional.max_pool2d(steps.float(), 2 * margin + 1, stride=1, padding=margin) > 0
    assert torch.equal(near_discontinuity(d, margin), want)


@pytest.mark.parametrize("margin", [1, 3])
def test_the_low_side_test_reads_a_square_max_pooling(margin):
    from kstereo.matching.discontinuities import _local_max

    torch.manual_seed(margin)
    d = torch.randint(0, 40, (2, 1, 23, 31)).float()
    k = 2 * margin + 1
    want = torch.nn.functional.max_pool2d(d, k, stride=1, padding=margin)  # -inf beyond the frame
    assert torch.equal(_local_max(d, margin), want)
    tiny = torch.tensor([[[[1.0, 5.0]]]])
    assert _local_max(tiny, 3).tolist() == [[[[5.0, 5.0]]]]  # a frame narrower than the window
