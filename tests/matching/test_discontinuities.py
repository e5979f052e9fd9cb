import re

import pytest
import torch

from kstereo.matching.discontinuities import (
    NearDiscontinuity,
    check_screens,
    discontinuity_margin,
    near_discontinuity,
    screen_p_out,
)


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

    def test_exceptions(self):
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
        assert "margin=2" in repr(NearDiscontinuity(2, jump=2.0))

    def test_dynamo(self):
        d = torch.randint(0, 6, (1, 1, 12, 13)).float()
        compiled = torch.compile(NearDiscontinuity(2), backend="eager")
        assert torch.equal(compiled(d), near_discontinuity(d, 2))


def test_screen_p_out_sets_inf_near_steps_and_the_frame_edge_only():
    d, p = step(), torch.rand(1, 1, 6, 20)
    screened = screen_p_out(p, d, 2)
    edge = torch.ones(6, 20, dtype=torch.bool)
    edge[2:4, 2:18] = False  # within 2 px of the frame's edge the window hangs over the border
    near = near_discontinuity(d, 2) | edge
    assert torch.isinf(screened[near]).all() and torch.equal(screened[~near], p[~near])
    assert not torch.isinf(screened[..., 2:4, 2:5]).any()  # the interior away from the step stays
    assert screen_p_out(p, d, 0) is p


def test_discontinuity_margin_defaults_to_half_the_window():
    assert discontinuity_margin(None, 7) == 3 and discontinuity_margin(None, 9) == 4 and discontinuity_margin(1, 7) == 1
    with pytest.raises(ValueError, match="discontinuity_margin"):
        discontinuity_margin(-1, 7)
    with pytest.raises(TypeError, match="discontinuity_margin must be an integer"):
        discontinuity_margin(2.5, 7)


def test_screen_p_out_refuses_ambiguous_pixels():
    d = torch.zeros(1, 1, 4, 6)
    p = torch.full_like(d, 0.01)
    peak = torch.full_like(d, 0.5)
    peak[..., 1, 2] = 0.05
    screened = screen_p_out(p, d, 0, peak, 0.2)
    assert torch.isinf(screened[..., 1, 2]) and (screened.isinf().sum() == 1)
    assert torch.equal(screen_p_out(p, d, 0, peak, 0.0), p)  # off: p_out itself
    with pytest.raises(ValueError, match="needs the peak_margin map"):
        screen_p_out(p, d, 0, None, 0.2)
    with pytest.raises(ValueError, match="min_peak_margin"):
        screen_p_out(p, d, 0, peak, -1.0)
    with pytest.raises(ValueError, match="must have p_out's shape"):
        screen_p_out(p, d, 0, peak[..., :1, :], 0.2)  # would broadcast silently


def test_screen_p_out_refuses_pixels_the_full_search_beats():
    d = torch.zeros(1, 1, 4, 6)
    p = torch.full_like(d, 0.01)
    full = torch.full_like(d, 0.3)
    full[..., 2, 1] = -0.01  # another disparity of the range matches better
    full[..., 0, 0] = 0.0  # a tie with the best rival still counts as the best match
    screened = screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.0)
    assert torch.isinf(screened[..., 2, 1]) and (screened.isinf().sum() == 1)
    assert torch.equal(screen_p_out(p, d, 0, full_search_margin=full), p)  # None: no check
    stricter = screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.5)
    assert stricter.isinf().all()
    with pytest.raises(ValueError, match="needs the full_search_margin map"):
        screen_p_out(p, d, 0, min_full_search_margin=0.0)
    with pytest.raises(ValueError, match="min_full_search_margin"):
        screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=float("nan"))
    with pytest.raises(ValueError, match=r"min_full_search_margin must be <= 2.0, got 2.5"):
        screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=2.5)
    with pytest.raises(ValueError, match="must have p_out's shape"):
        screen_p_out(p, d, 0, full_search_margin=full[..., :1, :], min_full_search_margin=0.0)


@pytest.mark.parametrize("reach", [1, 3])
def test_full_search_reach_refuses_the_square_around_each_beaten_pixel(reach):
    """Every pixel within ``reach`` (Chebyshev) of a refused one, and no other."""
    torch.manual_seed(reach)
    d = torch.zeros(2, 1, 17, 23)
    p = torch.full_like(d, 0.01)
    full = torch.rand_like(d) * 2 - 0.05  # about 2.5% beaten, scattered
    beaten = full < 0
    screened = screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.0, full_search_reach=reach)
    want = torch.nn.functional.max_pool2d(beaten.float(), 2 * reach + 1, stride=1, padding=reach) > 0
    assert beaten.any() and torch.equal(screened.isinf(), want)
    assert torch.equal(screened[~want], p[~want])  # p_out itself untouched elsewhere
    plain = screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.0, full_search_reach=0)
    assert torch.equal(plain.isinf(), beaten)


def test_check_screens_names_each_bad_setting():
    check_screens(0.0, None, 0)
    check_screens(0.2, -2.0, 3)
    for args, error, message in (
        ((-0.1, 0.0, 0), ValueError, "min_peak_margin must be >= 0.0"),
        ((0.2, 2.5, 0), ValueError, "min_full_search_margin must be <= 2.0, got 2.5"),
        ((0.2, float("nan"), 0), ValueError, "min_full_search_margin must be a finite number"),
        ((0.2, 0.0, -1), ValueError, "full_search_reach must be >= 0"),
        ((0.2, 0.0, 1.5), TypeError, "full_search_reach must be an integer"),
        ((0.2, None, 3), ValueError, "full_search_reach > 0 needs the full-search check"),
    ):
        with pytest.raises(error, match=re.escape(message)):
            check_screens(*args)


def test_full_search_reach_needs_the_check_and_a_whole_reach():
    d = torch.zeros(1, 1, 4, 6)
    p, full = torch.full_like(d, 0.01), torch.zeros_like(d)
    with pytest.raises(ValueError, match="full_search_reach > 0 needs the full-search check"):
        screen_p_out(p, d, 0, full_search_margin=full, full_search_reach=2)
    for bad, error in ((-1, ValueError), (1.5, TypeError)):
        with pytest.raises(error, match="full_search_reach"):
            screen_p_out(p, d, 0, full_search_margin=full, min_full_search_margin=0.0, full_search_reach=bad)


@pytest.mark.parametrize("margin", [1, 3, 5])
def test_near_discontinuity_equals_a_square_max_pooling(margin):
    torch.manual_seed(margin)
    d = torch.randint(0, 3, (2, 1, 23, 31)).float() * 2  # steps of 2 px everywhere at random
    steps = near_discontinuity(d, 0)
    want = torch.nn.functional.max_pool2d(steps.float(), 2 * margin + 1, stride=1, padding=margin) > 0
    assert torch.equal(near_discontinuity(d, margin), want)
