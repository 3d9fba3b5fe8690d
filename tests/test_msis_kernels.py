"""The MSIS chain's numba kernels against plain numpy oracles (the code they replaced)."""

import math

import numpy as np
import pytest

from sonarkit.msis.corners import intersection_cov
from sonarkit.msis.segment import _ring_like_groups, is_full_scan
from sonarkit.msis import segment as S
from sonarkit.msis.walls import Wall, WallParams, drop_rings, ring_like


def _ring_like_oracle(beam, r, bear, gap, min_r2):
    order = np.argsort(beam, kind="stable")
    keep = np.zeros(len(beam), bool)
    start = 0
    for q in range(1, len(order) + 1):
        if q < len(order) and beam[order[q]] - beam[order[q - 1]] <= gap:
            continue
        run = order[start:q]
        start = q
        if len(run) < 8:
            keep[run] = True
            continue
        ph = np.unwrap(bear[run])
        ph = ph - ph.mean()
        rr = r[run]
        X = np.c_[np.ones_like(ph), ph, ph * ph]
        coef = np.linalg.lstsq(X, rr, rcond=None)[0]
        res = rr - X @ coef
        var = float(np.var(rr))
        r2 = 1.0 - float(np.mean(res * res)) / var if var > 0 else 0.0
        keep[run] = not (r2 >= min_r2 and coef[2] > 0)
    return keep


def test_ring_like_groups_matches_a_least_squares_oracle_on_smiles_and_rings():
    rng = np.random.default_rng(5)
    walls = rings = 0
    for _ in range(600):
        n = int(rng.integers(1, 120))
        smile = rng.random() < 0.5
        if smile:                       # consecutive beams, some with a few missing
            beam = int(rng.integers(0, 400 - n)) + np.arange(n)
            beam = beam[rng.random(n) > rng.uniform(0, 0.2)]
            n = len(beam)
        else:
            beam = np.sort(rng.choice(400, n, replace=False)) if rng.random() < 0.5 else rng.integers(0, 400, n)
        bear = (beam * math.radians(0.9) - math.pi + 3.0) % (2 * math.pi) - math.pi   # runs across +-pi too
        if smile:                       # a wall seen near normal incidence: d / cos(phi - foot)
            foot = float(bear[n // 2]) if n else 0.0
            r = 4.0 / np.maximum(np.cos(bear - foot), 0.3) + rng.normal(0, rng.uniform(0.001, 0.05), n)
        else:                           # a ring: one range and speckle
            r = 6.0 + rng.normal(0, 0.05, n)
        gap = int(rng.choice([1, 3]))
        want = _ring_like_oracle(beam, r, bear, gap, 0.9)
        got = _ring_like_groups(beam, r, bear, gap, 0.9)
        np.testing.assert_array_equal(got, want)
        walls += int((~want).any())
        rings += int(want.any())
    assert walls > 50 and rings > 50          # both outcomes were exercised


def test_drop_rings_agrees_with_ring_like_on_each_wall():
    rng = np.random.default_rng(2)
    p = WallParams()
    # an arc of constant range (a ring) and a straight wall, plus scattered points
    phi = np.linspace(-0.6, 0.6, 80)
    ax, ay = 5.0 * np.cos(phi), 5.0 * np.sin(phi)
    t = np.linspace(-3, 3, 80)
    wx, wy = np.full_like(t, -4.0) + rng.normal(0, 0.01, 80), t
    x = np.r_[ax, wx, rng.uniform(-8, 8, 40)]
    y = np.r_[ay, wy, rng.uniform(-8, 8, 40)]
    arc = Wall(x0=float(ax[0]), y0=float(ay[0]), x1=float(ax[-1]), y1=float(ay[-1]), normal=(1.0, 0.0),
               offset=float(ax[0]), n_points=80, rms_m=0.1)
    line = Wall(x0=-4.0, y0=-3.0, x1=-4.0, y1=3.0, normal=(-1.0, 0.0), offset=4.0, n_points=80, rms_m=0.01)
    kept = drop_rings([arc, line], x, y, p)
    for W in (arc, line):
        L = max(W.length, 1e-9)
        ux, uy = (W.x1 - W.x0) / L, (W.y1 - W.y0) / L
        tt = (x - W.x0) * ux + (y - W.y0) * uy
        dn = np.abs((x - W.x0) * -uy + (y - W.y0) * ux)
        sel = (dn <= p.inlier_m) & (tt >= 0) & (tt <= L)
        assert (W in kept) == (not ring_like(W, x[sel], y[sel], p))
    assert line in kept


def test_intersection_cov_is_the_matrix_formula():
    rng = np.random.default_rng(0)
    for _ in range(200):
        N = rng.normal(size=(2, 2))
        v = rng.uniform(0, 1, 2)
        f = float(rng.uniform(0, 0.1))
        Ni = np.linalg.inv(N)
        want = Ni @ np.diag(v) @ Ni.T + np.eye(2) * f ** 2
        np.testing.assert_allclose(intersection_cov(N, v, f), want, rtol=1e-9, atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        intersection_cov(((1.0, 0.0), (2.0, 0.0)), (0.1, 0.1))


@pytest.mark.parametrize("step_deg,n,full", [(0.9, 400, True), (0.9, 401, True), (0.9, 399, False),
                                             (1.8, 100, False), (45.0, 8, True)])
def test_is_full_scan_counts_the_wrapped_steps(step_deg, n, full):
    b = (np.arange(n) * math.radians(step_deg) + 2.0 + math.pi) % (2 * math.pi) - math.pi
    assert is_full_scan(b) is full


def test_max_per_beam_is_the_first_maximum_and_ignores_nan_as_a_scan_would():
    from sonarkit.msis.segment import _max_per_beam

    def oracle(img, fb, thr):
        n, m = img.shape
        out = np.full(n, -1, np.int64)
        for i in range(n):
            row = img[i]
            arg, best = fb, (row[fb] if fb < m else row[0])
            for j in range(fb + 1, m):
                if row[j] > best:
                    best, arg = row[j], j
            if fb < m and best >= thr[i]:
                out[i] = arg
        return out

    rng = np.random.default_rng(0)
    nan_rows = 0
    for _ in range(300):
        n, m = int(rng.integers(1, 30)), int(rng.integers(1, 50))
        img = rng.integers(0, 20, (n, m)).astype(rng.choice([np.uint8, np.float64, np.float32]))
        if img.dtype.kind == "f" and rng.random() < 0.5:
            img[rng.random(img.shape) < 0.1] = np.nan
            nan_rows += int(np.isnan(img).any(axis=1).sum())
        fb = int(rng.integers(0, m + 2))
        thr = rng.uniform(0, 20, n)
        np.testing.assert_array_equal(_max_per_beam(img, fb, thr), oracle(img, fb, thr))
    assert nan_rows > 100


# --- the segmentation kernels (column medians, fused quantiles, unwrapped cover) against the
# numpy expressions they replaced: seeded random inputs, ties, NaN, odd and even row counts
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


def test_column_medians_fall_back_to_numpy_where_the_kernel_does_not_apply():
    rng = np.random.default_rng(5)
    base = rng.normal(0, 20, (96, 40))
    floor = rng.normal(0, 2, 96)
    for dt in (np.float16, ">f8", ">f4", ">i2", np.int16, np.uint16, np.float64):
        img = base.astype(dt)
        np.testing.assert_array_equal(S._col_medians_over_floor(img, 3, 2, 40, floor),
                                      _numpy_col_medians(img, 3, 2, 40, floor))
    img = base.astype(np.float32)
    with pytest.raises(ValueError):                       # a floor of the wrong length: numpy's error
        S._col_medians_over_floor(img, 3, 0, 40, floor[:50])
    one = S._col_medians_over_floor(img, 3, 0, 40, floor[:1])      # one value: broadcast, as numpy does
    np.testing.assert_array_equal(one, np.median(img[::3] - floor[:1].astype(np.float32), axis=0))


def test_scan_levels_on_dtypes_the_kernels_are_not_compiled_for():
    from sonarkit.sim import msis as sim
    from sonarkit.core.model import PolarImage
    env, params, start = sim.random_scenario(4, drift=False, n_bins=300, step_deg=1.8, drop_prob=0.0)
    rec = sim.simulate_scans(env, params, 1, np.random.default_rng(4), start_pose=start)
    scan = PolarImage.from_beams(rec.beams[:200])
    from dataclasses import replace
    db = scan.intensities * 0.3 - 10.0
    ref = S.scan_levels(replace(scan, intensities=db.astype(np.float32)))
    for dt in (np.float16, ">f8"):
        got = S.scan_levels(replace(scan, intensities=db.astype(dt)))
        assert np.isfinite(got[1]) and 0 < got[1] <= float(scan.ranges[-1])
        if dt == ">f8":                                  # the same values as native float64
            ref64 = S.scan_levels(replace(scan, intensities=db.astype(np.float64)))
            assert got[1] == ref64[1]
            np.testing.assert_array_equal(got[0], ref64[0])
    assert ref[1] > 0


def test_fused_kernel_empty_segments_and_empty_scans():
    img = np.zeros((1, 3), np.uint8)
    _, _, spreads = S._row_and_segment_quantiles_u8(img, 0, 5, 0.5, 0.9)
    np.testing.assert_array_equal(spreads, S._segment_spreads(img, 0, 1.0, 5, 0.5, 0.9))
    from sonarkit.core.model import PolarImage
    empty = PolarImage(np.zeros((0, 10), np.uint8), np.zeros(0), np.linspace(0.1, 1.0, 10), np.zeros(0))
    p = S.SegmentParams(dering_min_beams=0, ring_min_coverage_deg=0.0)
    assert S.floor_rule_applies(empty, p) is False         # no beams: no floor rule (numpy raised here)
