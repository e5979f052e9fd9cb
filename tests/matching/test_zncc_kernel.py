import numpy as np
import pytest

pytest.importorskip("numba")

from kstereo.matching._zncc_kernel import row_window_sums, window_stats  # noqa: E402


class TestRowWindowSums:
    @pytest.mark.parametrize("half", [0, 1, 2, 3, 4])  # 3: the 7 px window's own loop
    @pytest.mark.parametrize("dtype", [np.float32, np.float64])
    def test_equals_the_window_sums_in_the_same_order(self, half, dtype):
        col = np.random.default_rng(half).standard_normal(50).astype(dtype)
        lead, shift, start, stop = half, 2, max(half, 2), 50 - half
        out = np.full(50, np.nan, dtype)
        row_window_sums(col, half, start, stop, lead, shift, out)
        expected = np.full(50, np.nan, dtype)
        for x in range(start, stop):
            total = dtype(0.0)
            for j in range(2 * half + 1):  # added from the left, as both paths add
                total = dtype(total + col[x - lead + j])
            expected[x - shift] = total
        np.testing.assert_array_equal(out, expected)  # bit for bit; untouched entries stay NaN

    def test_window_stats_use_them(self):
        image = np.random.default_rng(0).random((1, 12, 20), dtype=np.float32)
        mean, var = window_stats(image, 3)
        window = image[0, 2:9, 5:12].astype(np.float64)
        assert mean[5, 8] == pytest.approx(window.mean(), abs=1e-12)
        assert var[5, 8] == pytest.approx(window.var(), abs=1e-9)
