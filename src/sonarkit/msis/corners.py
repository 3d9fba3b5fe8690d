"""Sliding-window corner detection over the ordered points of a scan.

Document A (Matsebe et al. 2015), section "Sliding window technique" and its Figure 2: a window of
``W`` consecutive points (W = 13: mid-point 7, ends 1 and 13) slides over the points in beam
order. With ``i``, ``k``, ``j`` the first, middle and last point:

1. if ``dis(i, j)`` (eq. 1) is greater than a threshold, shift the window;
2. else compute ``dis(k, i)``, ``dis(k, j)`` (eqs. 2, 3) and the angle at ``k``,
   ``theta = arccos(v_i . v_j / (|v_i| |v_j|))`` with ``v_i = p_i - p_k``, ``v_j = p_j - p_k``
   (eqs. 4-6);
3. if ``theta_min <= theta <= theta_max`` (70 and 120 degrees: "corners are defined by
   intersecting planar surfaces making angles between 70 and 120 degrees inclusive"), validate
   inward: every pair ``(k - m, k + m)``, ``m = h - 1 .. 1``, must pass the same distance and angle
   tests; only then a corner is initialised at ``k``.

The document names a distance test on ``dis(k, i)`` and ``dis(k, j)`` but no value for it;
sonarkit makes it a minimum arm length ``min_arm_m`` (0 = off, the document's reading) and the
threshold on ``dis(i, j)`` the parameter ``max_span_m``. Neighbouring windows often accept the
same corner: detections closer than ``merge_m`` are merged into the one farthest from its chord
``i-j`` (the apex).

:func:`corner_candidates_oracle` is a plain-Python transcription of the loop, kept as the test
oracle; :func:`corner_candidates` is the same test compiled with numba.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from ..core.jit import njit


@dataclass(frozen=True)
class CornerParams:
    """Document A, "Sliding window technique". ``window`` (W, odd) = 13 as in the document's
    example; ``angle_min_deg`` / ``angle_max_deg`` = 70 / 120 degrees; ``max_span_m`` is the
    document's unnamed threshold on dis(i, j) (sonarkit's default, chosen on simulated scans);
    ``closed`` lets the window wrap round a full 360 degree scan. ``min_pair`` is the innermost
    pair the inward validation checks: 1 is the document ("all the way to the last two points
    closest to the mid-point"); a larger value skips the pairs nearest ``k``, whose angle is
    dominated by range noise (points 8 cm apart on a wall 5 m away at 0.9 degree steps).
    ``sigma_floor_m`` is added to the covariance for errors the line fits cannot see (beam width,
    sound speed, pose)."""

    window: int = 13
    max_span_m: float = 2.5
    min_arm_m: float = 0.0
    min_pair: int = 1
    angle_min_deg: float = 70.0
    angle_max_deg: float = 120.0
    merge_m: float = 0.5
    closed: bool = False
    refine: bool = True
    sigma_floor_m: float = 0.02


def _angle_deg(p, k, i, j):
    vix, viy = p[i][0] - p[k][0], p[i][1] - p[k][1]
    vjx, vjy = p[j][0] - p[k][0], p[j][1] - p[k][1]
    ni = math.hypot(vix, viy)
    nj = math.hypot(vjx, vjy)
    if ni == 0.0 or nj == 0.0:
        return None
    c = (vix * vjx + viy * vjy) / (ni * nj)
    c = max(-1.0, min(1.0, c))
    return math.degrees(math.acos(c))


def corner_candidates_oracle(points, window=13, max_span_m=2.5, angle_min_deg=70.0, angle_max_deg=120.0,
                             min_arm_m=0.0, closed=False, min_pair=1):
    """Plain-Python transcription of document A's loop; returns the indices ``k`` of corners.

    Kept deliberately literal (and slow) as the oracle the fast version is tested against.
    """
    p = [(float(a), float(b)) for a, b in points]
    n = len(p)
    h = window // 2
    found = []
    if n < window:
        return found
    ks = range(n) if closed else range(h, n - h)
    for k in ks:
        ok = True
        for m in range(h, min(min_pair, h) - 1, -1):   # m = h is the window (i, j); then inward
            i = (k - m) % n
            j = (k + m) % n
            dij = math.sqrt((p[i][0] - p[j][0]) ** 2 + (p[i][1] - p[j][1]) ** 2)
            if dij > max_span_m:
                ok = False
                break
            dki = math.sqrt((p[k][0] - p[i][0]) ** 2 + (p[k][1] - p[i][1]) ** 2)
            dkj = math.sqrt((p[k][0] - p[j][0]) ** 2 + (p[k][1] - p[j][1]) ** 2)
            if m == h and (dki < min_arm_m or dkj < min_arm_m):
                ok = False
                break
            theta = _angle_deg(p, k, i, j)
            if theta is None or not (angle_min_deg <= theta <= angle_max_deg):
                ok = False
                break
        if ok:
            found.append(k)
    return found


@njit(cache=True)
def _candidates(x, y, h, max_span, min_arm, cmin, cmax, closed, min_pair):
    # cos is decreasing on [0, pi]: angle_min <= theta <= angle_max  <=>  cos(amax) <= c <= cos(amin)
    n = len(x)
    out = np.empty(n, np.int64)
    c_out = 0
    if n < 2 * h + 1:
        return out[:0]
    k0 = 0 if closed else h
    k1 = n if closed else n - h
    span2 = max_span * max_span
    arm2 = min_arm * min_arm
    lo = min(min_pair, h)
    for k in range(k0, k1):
        ok = True
        for m in range(h, lo - 1, -1):
            i = k - m
            j = k + m
            if closed:
                i %= n
                j %= n
            dx = x[i] - x[j]
            dy = y[i] - y[j]
            if dx * dx + dy * dy > span2:
                ok = False
                break
            vix = x[i] - x[k]
            viy = y[i] - y[k]
            vjx = x[j] - x[k]
            vjy = y[j] - y[k]
            ni2 = vix * vix + viy * viy
            nj2 = vjx * vjx + vjy * vjy
            if m == h and (ni2 < arm2 or nj2 < arm2):
                ok = False
                break
            if ni2 == 0.0 or nj2 == 0.0:
                ok = False
                break
            c = (vix * vjx + viy * vjy) / math.sqrt(ni2 * nj2)
            if c < cmin or c > cmax:
                ok = False
                break
        if ok:
            out[c_out] = k
            c_out += 1
    return out[:c_out]


def corner_candidates(x, y, params: CornerParams = CornerParams()) -> np.ndarray:
    """Indices ``k`` that pass document A's window test (numba; same result as the oracle)."""
    if params.window < 3 or params.window % 2 == 0:
        raise ValueError("CornerParams.window must be an odd number >= 3")
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    cmin = math.cos(math.radians(params.angle_max_deg))
    cmax = math.cos(math.radians(params.angle_min_deg))
    # guard the band edges against rounding so that the oracle's inclusive test agrees
    return _candidates(x, y, params.window // 2, float(params.max_span_m), float(params.min_arm_m),
                       cmin - 1e-12, cmax + 1e-12, bool(params.closed), int(max(1, params.min_pair)))


@dataclass
class Corner:
    """A corner feature in the frame of the points it was found in (metres, radians)."""

    index: int
    x: float
    y: float
    angle: float                       # radians, angle between the two walls at the corner
    wall_dirs: tuple                   # two unit vectors (dx, dy) from the corner along each wall
    cov: np.ndarray = field(default_factory=lambda: np.eye(2) * 0.01)
    method: str = "window"
    support: int = 0                   # points behind it (the walls method merges by it)
    rule: str = ""                     # walls method: "joined", "extended_echo" or "extended_length"
    extension_m: float = 0.0           # walls method: how far a wall was extended to reach it

    @property
    def range(self) -> float:
        return math.hypot(self.x, self.y)

    @property
    def bearing(self) -> float:
        return math.atan2(self.y, self.x)


def _fit_line(px, py):
    """Total least squares line through points: (centre, unit direction, residual variance,
    variance of the points' positions along the line). The 2 x 2 scatter matrix's eigen-pairs in
    closed form (numpy's ``eigh`` costs ~30 us on so small a matrix)."""
    cx, cy, (dx, dy), resid, t_var = _tls(np.asarray(px, dtype=float), np.asarray(py, dtype=float))
    return np.array([cx, cy]), np.array([dx, dy]), resid, t_var


def _tls(px, py):
    """:func:`_fit_line` as floats: ``(cx, cy, (dx, dy), resid, t_var)``."""
    n = len(px)
    cx, cy = float(px.mean()), float(py.mean())
    ux, uy = px - cx, py - cy
    a, b, c = float(ux @ ux), float(ux @ uy), float(uy @ uy)
    half = 0.5 * (a - c)
    root = math.hypot(half, b)
    w1 = 0.5 * (a + c) + root                      # the larger eigenvalue
    w0 = (a * c - b * b) / w1 if w1 > 0 else 0.0   # the smaller, without the cancellation
    w0 = max(w0, 0.0)
    th = 0.5 * math.atan2(2.0 * b, a - c)          # the larger one's eigenvector
    return cx, cy, (math.cos(th), math.sin(th)), w0 / max(n - 2, 1), w1 / max(n, 1)


def line_offset_var(resid_var: float, n: int, t_var: float, t_at: float) -> float:
    """Variance of a fitted line's offset at a point ``t_at`` metres along it from the points'
    centroid: ``s^2/n`` from the offset plus ``s^2 t^2 / (n var_t)`` from the direction, the
    standard result for a least-squares line (``s^2`` residual variance, ``var_t`` the spread of
    the points along the line)."""
    n = max(int(n), 1)
    return resid_var / n + resid_var * t_at * t_at / (n * max(t_var, 1e-12))


def intersection_cov(normals, offset_vars, sigma_floor: float = 0.02) -> np.ndarray:
    """Covariance of the intersection of two lines ``n_i . p = c_i`` whose offsets have the given
    variances (``N^-1 diag(v) N^-T``), with an isotropic floor of ``sigma_floor`` metres."""
    (a, b), (c, d) = (tuple(map(float, row)) for row in normals)
    det = a * d - b * c
    if det == 0.0 or not math.isfinite(det):
        raise np.linalg.LinAlgError("intersection_cov: parallel lines")
    # the 2 x 2 inverse by hand (numpy's inv costs ~15 us on so small a matrix)
    i00, i01, i10, i11 = d / det, -b / det, -c / det, a / det
    v0, v1 = (float(v) for v in offset_vars)
    f = sigma_floor ** 2
    c00 = i00 * i00 * v0 + i01 * i01 * v1 + f
    c01 = i00 * i10 * v0 + i01 * i11 * v1
    c11 = i10 * i10 * v0 + i11 * i11 * v1 + f
    return np.array([[c00, c01], [c01, c11]])


def _idx(k, m, n, closed):
    j = k + m
    if closed:
        return j % n
    return j if 0 <= j < n else -1


def describe_corner(x, y, k, h, closed=False, method="window", sigma_floor=0.02, refine=True) -> Corner:
    """Corner at point ``k``: wall directions fitted to the ``h`` points on each side.

    The apex is the point of the window farthest from the chord ``i-j``; the two walls are
    total-least-squares lines through the ``h`` points before and after it (the apex itself
    excluded); the corner angle is the angle between them. With ``refine`` (beyond document A,
    which places the corner on the point ``k``) the position is the two lines' intersection when it
    lies within one window half-span of ``k``: point spacing (9 cm at 6 m and 0.9 degree steps) no
    longer limits the accuracy. The covariance is that of the two lines' intersection
    (:func:`intersection_cov`), each line's offset variance taken at the corner, so that its
    direction error counts too (:func:`line_offset_var`), plus a floor of ``sigma_floor`` metres.
    """
    n = len(x)
    # apex: the point of the window farthest from the chord
    i, j = _idx(k, -h, n, closed), _idx(k, h, n, closed)
    apex = k
    if i >= 0 and j >= 0:
        ax, ay = x[j] - x[i], y[j] - y[i]
        L = math.hypot(ax, ay) or 1.0
        best = -1.0
        for m in range(-h + 1, h):
            q = _idx(k, m, n, closed)
            if q < 0:
                continue
            d = abs((x[q] - x[i]) * ay - (y[q] - y[i]) * ax) / L
            if d > best:
                best, apex = d, q
    side_a = [q for q in (_idx(apex, -m, n, closed) for m in range(h, 0, -1)) if q >= 0]
    side_b = [q for q in (_idx(apex, m, n, closed) for m in range(1, h + 1)) if q >= 0]
    kx, ky = float(x[apex]), float(y[apex])
    fits = []
    for idx, far in ((side_a, side_a[0]), (side_b, side_b[-1])):
        cx, cy, (dx, dy), var, t_var = _tls(x[idx], y[idx])
        if (x[far] - kx) * dx + (y[far] - ky) * dy < 0:
            dx, dy = -dx, -dy
        fits.append((cx, cy, dx, dy, var, t_var, len(idx)))
    (c1x, c1y, d1x, d1y, *_), (c2x, c2y, d2x, d2y, *_) = fits
    n1x, n1y, n2x, n2y = -d1y, d1x, -d2y, d2x          # the normals
    ang = math.acos(max(-1.0, min(1.0, d1x * d2x + d1y * d2y)))
    px, py = kx, ky
    det = n1x * n2y - n1y * n2x
    if det != 0.0 and math.isfinite(det):
        o1, o2 = n1x * c1x + n1y * c1y, n2x * c2x + n2y * c2y
        ix, iy = (n2y * o1 - n1y * o2) / det, (n1x * o2 - n2x * o1) / det
        if refine:
            span = math.hypot(x[side_a[0]] - x[side_b[-1]], y[side_a[0]] - y[side_b[-1]])
            if math.hypot(ix - kx, iy - ky) <= 0.5 * span:
                px, py = ix, iy
        offs = [line_offset_var(v, n_, tv, (px - cx) * dx + (py - cy) * dy) for cx, cy, dx, dy, v, tv, n_ in fits]
        cov = intersection_cov(((n1x, n1y), (n2x, n2y)), offs, sigma_floor)
    else:
        cov = np.eye(2) * 1e3
    return Corner(index=int(apex), x=float(px), y=float(py), angle=ang,
                  wall_dirs=((d1x, d1y), (d2x, d2y)), cov=cov, method=method)


def suppress_duplicates(x, y, ks, h, merge_m=0.5, closed=False) -> list[int]:
    """Merge detections closer than ``merge_m`` into the one farthest from its chord (the apex)."""
    ks = list(ks)
    if not ks:
        return []
    n = len(x)

    def apex(k):
        i = (k - h) % n if closed else k - h
        j = (k + h) % n if closed else k + h
        ax, ay = x[j] - x[i], y[j] - y[i]
        L = math.hypot(ax, ay)
        if L == 0:
            return 0.0
        return abs((x[k] - x[i]) * ay - (y[k] - y[i]) * ax) / L

    order = sorted(ks, key=apex, reverse=True)
    kept: list[int] = []
    for k in order:
        if all(math.hypot(x[k] - x[q], y[k] - y[q]) > merge_m for q in kept):
            kept.append(k)
    return sorted(kept)


def detect_corners(x, y, params: CornerParams = CornerParams()) -> list[Corner]:
    """Document A's sliding-window corners on ordered points, duplicates merged, each described."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    ks = corner_candidates(x, y, params)
    h = params.window // 2
    ks = suppress_duplicates(x, y, ks, h, params.merge_m, params.closed)
    return [describe_corner(x, y, k, h, closed=params.closed, refine=params.refine,
                            sigma_floor=params.sigma_floor_m) for k in ks]
