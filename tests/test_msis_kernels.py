"""The MSIS chain's numba kernels against plain numpy oracles (the code they replaced)."""

import math

import numpy as np
import pytest

from sonarkit.msis.corners import intersection_cov
from sonarkit.msis.segment import _ring_like_groups, is_full_scan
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
