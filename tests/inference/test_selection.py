import re

import pytest
import torch

from kstereo.inference.selection import Selection, check_screens, screen_p_out
from kstereo.matching.discontinuities import near_discontinuity


def step(height=6, width=20, at=10, low=5.0, high=9.0):
    d = torch.full((1, 1, height, width), low)
    d[..., at:] = high
    return d


def test_screen_p_out_sets_inf_near_steps_and_the_frame_edge_only():
    d, p = step(), torch.rand(1, 1, 6, 20)
    screened = screen_p_out(p, d, 2)
    edge = torch.ones(6, 20, dtype=torch.bool)
    edge[2:4, 2:18] = False  # within 2 px of the frame's edge the window hangs over the border
    near = near_discontinuity(d, 2) | edge
    assert torch.isinf(screened[near]).all() and torch.equal(screened[~near], p[~near])
    assert not torch.isinf(screened[..., 2:4, 2:5]).any()  # the interior away from the step stays
    assert screen_p_out(p, d, 0) is p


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


def test_selection_equals_screen_p_out_with_its_settings():
    d, p = step(), torch.rand(1, 1, 6, 20, generator=torch.Generator().manual_seed(0)) * 0.1
    peak = torch.full_like(d, 0.5)
    peak[..., 0, :] = 0.1
    full = torch.full_like(d, 0.3)
    full[..., -1, 4] = -0.5
    selection = Selection(threshold=0.06, discontinuity_margin=None, min_peak_margin=0.2, full_search_reach=1)
    maps = {"peak_margin": peak, "full_search_margin": full}
    expected = screen_p_out(p, d, 2, peak, 0.2, full, 0.0, 1)  # window 5: margin 2
    assert torch.equal(selection.screen(p, d, 5, **maps), expected)
    assert torch.equal(selection.validated(p, d, 5, **maps), expected <= 0.06)
    assert selection.settings(5) == {
        "threshold": 0.06,
        "discontinuity_margin": 2,
        "min_peak_margin": 0.2,
        "min_full_search_margin": 0.0,
        "full_search_reach": 1,
    }
    assert "within 1 px" in selection.describe(5) and "more than 2 px" in selection.describe(5)


@pytest.mark.parametrize(
    "settings, error, match",
    [
        ({"threshold": -0.1}, ValueError, "threshold"),
        ({"discontinuity_margin": 1.5}, TypeError, "discontinuity_margin must be an integer"),
        ({"discontinuity_margin": -1}, ValueError, "discontinuity_margin"),
        ({"min_peak_margin": float("nan")}, ValueError, "min_peak_margin"),
        ({"min_full_search_margin": None, "full_search_reach": 2}, ValueError, "needs the full-search check"),
    ],
)
def test_a_bad_selection_setting_is_named(settings, error, match):
    with pytest.raises(error, match=match):
        Selection(**settings)


def test_a_selection_is_frozen_and_compares_by_value():
    import dataclasses

    assert Selection() == Selection(0.05) and Selection() != Selection(0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        Selection().threshold = 0.2
