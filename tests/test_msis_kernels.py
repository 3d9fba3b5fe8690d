"""The compiled kernels of the MSIS segmentation against the numpy expressions they replace
(seeded random inputs, ties, NaN, odd and even row counts)."""
import math

import numpy as np

from sonarkit.msis import segment as S


def _numpy_col_medians(img, step, lo, hi, floor):
    return np.median(img[::step, lo:hi].astype(np.float32) - floor.astype(np.float32)[::step, None], axis=0)


def test_strided_column_medians_equal_numpy():
    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(1, 300))
        step = max(1, n // 32) if trial % 2 else int(rng.integers(1, 9))
        m = int(rng.integers(2, 80))
        lo = int(rng.integers(0, m - 1))
        img = rng.integers(0, 256, (n, m)).astype(np.uint8)
        if trial % 3 == 0:                         # heavy ties
            img //= 60
        floor = rng.normal(5, 3, n)
        got = S._col_medians_over_floor(img, step, lo, m, floor)
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, _numpy_col_medians(img, step, lo, m, floor))
    # float data with NaN: the column holding it gives NaN, the others their median
    img = rng.normal(0, 1, (40, 6))
    img[4, 2] = np.nan
    got = S._col_medians_over_floor(img, 2, 0, 6, np.zeros(40))
    ref = _numpy_col_medians(img, 2, 0, 6, np.zeros(40))
    assert math.isnan(got[2]) and math.isnan(ref[2])
    np.testing.assert_array_equal(np.delete(got, 2), np.delete(ref, 2))
    # no floor: the halves of counts of 8-bit data, as numpy's median of the counts
    img = rng.integers(0, 256, (64, 30)).astype(np.uint8)
    np.testing.assert_array_equal(S._col_medians_over_floor(img, 2, 3, 30, None).astype(np.float64),
                                  np.median(img[::2, 3:30], axis=0))


def test_fused_row_and_segment_quantiles_equal_the_separate_kernels():
    rng = np.random.default_rng(11)
    for trial in range(150):
        n = int(rng.integers(1, 60))
        m = int(rng.integers(40, 700))
        img = rng.integers(0, 256, (n, m)).astype(np.uint8)
        if trial % 2:
            img //= int(rng.integers(1, 40))
        fb = int(rng.integers(0, 30))
        k = int(rng.integers(0, 9))
        lo, hi, spreads = S._row_and_segment_quantiles_u8(img, fb, k, 0.5, 0.9)
        lo2, hi2 = S._row_quantiles_u8(img, fb, 0.5, 0.9)
        np.testing.assert_array_equal(lo, lo2)
        np.testing.assert_array_equal(hi, hi2)
        if k >= 1:
            np.testing.assert_array_equal(spreads, S._segment_spreads(img, fb, 1.0, k, 0.5, 0.9))
        else:
            assert spreads.shape == (n, 0)
    # a hand case: one row 0..99, two segments of 50: medians 24 / 74, 90th 44 / 94
    img = np.arange(100, dtype=np.uint8)[None, :]
    lo, hi, spreads = S._row_and_segment_quantiles_u8(img, 0, 2, 0.5, 0.9)
    assert (lo[0], hi[0]) == (49, 89)
    np.testing.assert_array_equal(spreads, [[20.0, 20.0]])


def test_unwrapped_cover_equals_numpy_unwrap():
    def ref(b):
        u = np.unwrap(b)
        return float(np.ptp(u)) + (float(np.median(np.abs(np.diff(u)))) if len(b) > 1 else 0.0)

    rng = np.random.default_rng(3)
    for trial in range(400):
        n = int(rng.integers(1, 500))
        kind = trial % 3
        if kind == 0:
            b = rng.uniform(-4, 4, n)
        elif kind == 1:                           # a turn that wraps at +-pi
            b = (np.cumsum(np.full(n, 0.0157)) + math.pi) % (2 * math.pi) - math.pi
        else:                                     # back and forth
            b = np.r_[np.linspace(-1, 1, n // 2), np.linspace(1, -1, n - n // 2)]
        assert S._unwrapped_cover(np.ascontiguousarray(b)) == ref(b)
    # a full turn of 400 beams covers 2 pi (399 steps plus one)
    b = (np.arange(400) * 2 * math.pi / 400 + 3.0) % (2 * math.pi) - math.pi
    assert abs(S._unwrapped_cover(b) - 2 * math.pi) < 1e-9
