"""Wall (line) extraction from the segmented points of a scan, and corners from wall intersections.

Beyond document A. Ribas (2008) and Ribas et al. (2009), cited by document A, extract line
features from MSIS data (a Hough transform with a voting scheme over the beam's uncertainty);
sonarkit uses sequential RANSAC on the same points the sliding window sees, which copes with the
outliers (multipath, speckle maxima) the window test is sensitive to:

1. repeat: draw pairs of points, take the line with the most inliers within ``inlier_m``; refine
   it by total least squares on its inliers; split the inliers into contiguous runs along the
   line (a gap over ``gap_m`` splits); keep runs of at least ``min_points`` points and
   ``min_length_m`` metres as walls; remove them; stop when no line keeps a wall.
2. every pair of walls whose lines meet at an angle in ``[angle_min_deg, angle_max_deg]`` at a
   point within ``join_m`` of an end of both segments is a corner; its covariance follows from
   the two lines' offset variances. The band test allows ``angle_margin_deg`` (2 degrees, about
   twice the angle's standard error on simulated scans) so that a 120 degree corner is not lost to
   the noise of its estimate; a meeting point beyond ``max_range_m`` (the sonar's range, set by
   the pipeline) is an extrapolation, not a corner.

Defaults were chosen on simulated scans (``sonarkit eval msis``): ``join_m`` 1.2 m (walls seldom
echo right into the corner at oblique incidence), ``min_points`` 8 and ``min_length_m`` 0.6 m.
With ``adaptive`` (the pipeline's default) the point count and the gap follow the scan's point
spacing (``msis.pipeline.adapt_walls``), so long ranges and coarse steps work too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.geometry import wrap_pi
from ..core.jit import njit
from .corners import Corner, intersection_cov, line_offset_var


@njit(cache=True)
def _ransac_best(px, py, a, b, tol):
    """Index of the hypothesis (line through points a[h], b[h]) with the most inliers."""
    best = -1
    best_n = -1
    n = len(px)
    for h in range(len(a)):
        dx = px[b[h]] - px[a[h]]
        dy = py[b[h]] - py[a[h]]
        L = np.sqrt(dx * dx + dy * dy)
        if L < 1e-6:
            continue
        nx = -dy / L
        ny = dx / L
        off = nx * px[a[h]] + ny * py[a[h]]
        c = 0
        for q in range(n):
            if abs(nx * px[q] + ny * py[q] - off) <= tol:
                c += 1
        if c > best_n:
            best_n = c
            best = h
    return best, best_n


@dataclass(frozen=True)
class WallParams:
    """RANSAC walls and the corners where they meet (beyond document A; see the module docstring
    and :func:`wall_corners`).

    Extraction: ``inlier_m`` (12 cm band), ``gap_m`` (a gap splits a wall), ``min_points``,
    ``min_length_m``, ``max_walls``, ``iterations``; ``adaptive`` scales the point count and gap
    with the scan's point spacing.
    Joining (rough walls): ``join_m + join_per_m r`` from a segment end.
    Extension (smooth walls fading before their corner): ``extend`` on; the corner's own echo is
    ``echo_min_points`` returns within ``echo_radius_m + echo_radius_per_m r +
    echo_radius_per_ext e`` (``e`` the extension) and off every third wall; or both walls at least
    ``extend_min_length_m`` long and extended by at most ``extend_ratio`` of their length; never
    more than ``max_extension_m``. The corner sits where the two lines meet. ``echo_min_length_m``
    (ours, the seventh session of 2026-12-24; 0: off): the echo carries only walls of at least
    0.8 m that need extending (a wall whose end reaches the meeting point within the joining
    distance, or a near wall seen square on, may be shorter): a shorter segment's direction is too
    loose to be carried metres, and such segments (a pillar's face, a fragment) lay behind most
    false echo corners of our simulator once returns were linked from beam to beam (README, *The
    seventh session*; chosen on seed 1, checked on seeds 2 and 11 and the second simulator). ``echo_fuse`` also
    fuses that point with the echo's arc (the returns within ``echo_blob_m`` of the brightest
    one's range, ``echo_sigma_m`` floor; information-weighted), off by default: the arc's
    centroid lies farther from the corner than the lines' meeting point (on 65 extended corners of
    smooth 10-40 m tanks at 30 m range, median 8.1 cm against 2.9 cm, 90th percentile 51 against
    17 cm), and fusing it cost detection in every setting but navigation noise (``sonarkit eval
    msis``, a hit within 0.2 m, with -> without: 30 m setting 85.0 -> 96.6 % detected and 14.8 ->
    5.4 % false, 20 m 91.9 -> 96.6 % and 6.8 -> 1.5 %, the 18 default cells 96.5 -> 96.9 % and
    2.6 -> 2.0 %, all 23 cells on seed 2 92.6 -> 93.5 % and 5.5 -> 4.7 %, the navigation-noise
    cells 79.9 -> 79.2 % and 18.2 -> 18.7 %);
    ``echo_off_walls`` (with ``echo_fuse`` only) places the fused corner by the echo returns that
    are not the two walls' own (off by default: on development scans, seed 11, it gained 1-3 points in five smooth and
    mixed cells, where a wall's fading last returns pull the corner along the wall, and lost 2-5
    in the navigation-noise cells, where those returns are the local evidence the drifted lines
    lack); ``extension_sigma`` metres of offset error per metre of extension; ``wedge_check`` (the sonar
    must lie inside the corner); ``sight_extend_ratio`` (walls extended by this fraction of their
    length at both ends block sight lines, and hide walls behind them: multipath ghosts; 0.5 since
    the eighth session of 2026-12-24, 1.0 before: a third wall of 1.1-1.7 m, extended by its whole
    length, hid corners that its two walls alone gave; chosen on development seed 11, +3 hits of
    2,533 and one false fewer; on seeds 1 / 2 +9 / +10 hits at +1 / +3 false); ``sight_min_length_m``
    (ours, issue 5: a segment shorter than this blocks sight only along its own length, unextended
    -- a pillar's face, a bright target smeared across the beam, a ring's fragment is no wall that
    goes on; extended, a 0.9 m face 3 m from the sonar hid a 50 degree sector and the tank walls in
    it; near walls seen square on are still extended; 0: every wall extended. On ``sonarkit eval msis --scans 100``, all 23 cells, seed 1 / 2:
    94.8 / 95.0 -> 95.5 / 95.5 % detected at 3.9 / 4.4 -> 3.9 / 4.4 % false with 1.0 m (seed 1:
    95.6 % / 3.9 % with 1.5 m, 95.6 % / 4.0 % with 2 m); the tank scenes of :mod:`sonarkit.sim.tank`
    unchanged, 86.2 / 87.2 % of 1440 corners; with ``overshoot_perp_deg`` and near walls seen square
    on still extended, the final code: 96.4 / 96.5 % at 4.0 / 4.5 %). ``cross_fraction``, ``overshoot_fraction``,
    ``overshoot_perp_deg``: walls that cross are no corner, except a wall's overshoot past it
    behind the other wall (see :func:`wall_corners`); ``overshoot_perp_deg`` (ours, issue 5: 4
    degrees; 0: off) lets the overshoot run to half the wall when the walls are perpendicular: a
    smooth wall's mirror image in a wall seen only near normal incidence ran 31-48 % of its length
    past their corner and the corner was rejected as a crossing; with it, all 23 cells, seeds 1 /
    2: 95.5 / 95.5 -> 96.5 / 96.6 % detected at 3.9 / 4.4 -> 4.0 / 4.5 % false (without the angle
    condition, 96.5 % at 4.6 % on seed 1: an object's face whose line meets a wall mid-way); the
    tank scenes unchanged.
    Rings: a "wall" whose points keep a constant range better than a line fits them
    (``ring_ratio``, ``ring_min_rms_m``) is the surface or bottom ring and is dropped.
    Band: ``angle_min_deg``..``angle_max_deg`` (document A's 70-120 degrees) with
    ``angle_margin_deg``; ``min_range_m``..``max_range_m`` (the pipeline sets the blanking and the
    sonar's range); ``merge_m`` merges duplicates; ``sigma_floor_m`` floors the covariance.

    The extension and echo defaults were chosen on simulated rough and smooth-walled tanks with and
    without a corner echo at several gains (``sonarkit eval msis``). ``extend_ratio`` is 3 (2
    before 2026-12-24): smooth walls extended 3-4 m beside 2-4 m of wall met within 1-6 cm of the
    true corner in development scans (seed 11), and ratios of 1.5, 2 and 3 gave the same false rate
    there; 2 had been kept against walls that are not quite straight. The second simulator's tanks
    (:mod:`sonarkit.sim.tank`) draw walls bowed by up to 0.4 % of their length, with a floor echo
    and multipath ghosts: there 3 found 86.2 / 87.2 % of all corners against 2's 85.7 / 85.9 %
    (seeds 1 / 2, 1440 corners each) at 0.56 / 0.63 % false against 0.56 / 0.48 %.
    """

    inlier_m: float = 0.12
    gap_m: float = 0.8
    min_points: int = 8
    min_length_m: float = 0.6
    max_walls: int = 12
    iterations: int = 200
    join_m: float = 1.2
    join_per_m: float = 0.1
    extend: bool = True
    echo_radius_m: float = 0.3
    echo_radius_per_m: float = 0.02
    echo_min_points: int = 4
    extend_ratio: float = 3.0
    extend_min_length_m: float = 1.0
    max_extension_m: float = float("inf")
    extension_sigma: float = 0.02
    wedge_check: bool = True
    min_range_m: float = 0.0
    sight_extend_ratio: float = 0.5
    sight_min_length_m: float = 1.0
    echo_sigma_m: float = 0.15
    echo_fuse: bool = False
    echo_off_walls: bool = False
    echo_radius_per_ext: float = 0.04
    echo_min_length_m: float = 0.8
    echo_blob_m: float = 0.1
    ring_ratio: float = 1.5
    ring_min_rms_m: float = 0.015
    cross_fraction: float = 0.25
    overshoot_fraction: float = 0.3
    overshoot_perp_deg: float = 4.0
    adjacent: bool = False
    adjacent_max_gap_deg: float = 90.0
    adjacent_max_range_fraction: float = 0.85
    adjacent_max_ratio: float = 2.0
    angle_min_deg: float = 70.0
    angle_max_deg: float = 120.0
    angle_margin_deg: float = 2.0
    max_range_m: float = float("inf")
    merge_m: float = 0.5
    sigma_floor_m: float = 0.02
    adaptive: bool = True
    seed: int = 0
    square_on: bool = True
    square_on_margin_m: float = 0.0
    square_on_min_deg: float = 12.0
    square_on_tol_m: float = 0.03
    square_on_max_ext_m: float = 6.0


@dataclass
class Wall:
    """A wall segment: end points (x0, y0) -> (x1, y1), unit normal, offset, point count, residual."""

    x0: float
    y0: float
    x1: float
    y1: float
    normal: tuple
    offset: float
    n_points: int
    rms_m: float
    cx: float = math.nan          # centroid of the wall's points
    cy: float = math.nan
    t_var: float = math.nan       # variance of the points' positions along the wall
    square_on: bool = False       # a near wall seen square on (:func:`square_on_walls`)

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    def to_dict(self) -> dict:
        return {"x0_m": self.x0, "y0_m": self.y0, "x1_m": self.x1, "y1_m": self.y1,
                "length_m": self.length, "n_points": self.n_points, "rms_m": self.rms_m}


@njit(cache=True)
def _tls_nb(px, py):
    n = len(px)
    cx = px.mean()
    cy = py.mean()
    sxx = 0.0
    syy = 0.0
    sxy = 0.0
    for q in range(n):
        dx = px[q] - cx
        dy = py[q] - cy
        sxx += dx * dx
        syy += dy * dy
        sxy += dx * dy
    # principal direction of the 2x2 scatter matrix, and its smaller eigenvalue
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    ux = math.cos(theta)
    uy = math.sin(theta)
    tr = sxx + syy
    det = sxx * syy - sxy * sxy
    disc = math.sqrt(max(tr * tr / 4.0 - det, 0.0))
    lmin = max(tr / 2.0 - disc, 0.0)
    return cx, cy, ux, uy, math.sqrt(lmin / max(n, 1))


@njit(cache=True)
def _walls_nb(x, y, u, inlier, gap, min_points, min_length, max_walls):
    """Sequential RANSAC (see the module docstring) compiled: ``u`` holds the uniform draws,
    shape (rounds, iterations, 2). Returns one row a wall:
    x0, y0, x1, y1, nx, ny, offset, n, rms, cx, cy, var_t."""
    n_all = len(x)
    alive = np.ones(n_all, np.bool_)
    out = np.empty((max_walls, 12))
    n_w = 0
    failures = 0
    for rnd in range(u.shape[0]):
        if n_w >= max_walls or failures >= 3:
            break
        idx = np.nonzero(alive)[0]
        n = len(idx)
        if n < min_points:
            break
        px = x[idx]
        py = y[idx]
        a = (u[rnd, :, 0] * n).astype(np.int64)
        b = (u[rnd, :, 1] * n).astype(np.int64)
        best, best_n = _ransac_best(px, py, a, b, inlier)
        if best < 0:
            break
        dx = px[b[best]] - px[a[best]]
        dy = py[b[best]] - py[a[best]]
        L = math.sqrt(dx * dx + dy * dy)
        nx = -dy / L
        ny = dx / L
        off = nx * px[a[best]] + ny * py[a[best]]
        inl = np.nonzero(np.abs(nx * px + ny * py - off) <= inlier)[0]
        if len(inl) < min_points:
            break
        for _ in range(2):                       # refine twice by total least squares
            cx, cy, ux, uy, _r = _tls_nb(px[inl], py[inl])
            new = np.nonzero(np.abs((px - cx) * (-uy) + (py - cy) * ux) <= inlier)[0]
            if len(new) < min_points:
                break
            inl = new
        cx, cy, ux, uy, _r = _tls_nb(px[inl], py[inl])
        t = (px[inl] - cx) * ux + (py[inl] - cy) * uy
        order = np.argsort(t)
        used_any = False
        start = 0
        m = len(order)
        for q in range(1, m + 1):
            if q < m and t[order[q]] - t[order[q - 1]] <= gap:
                continue
            run = order[start:q]
            start = q
            if len(run) < min_points or t[run[-1]] - t[run[0]] < min_length:
                continue
            sel = idx[inl[run]]
            c2x, c2y, d2x, d2y, rms2 = _tls_nb(x[sel], y[sel])
            t2 = (x[sel] - c2x) * d2x + (y[sel] - c2y) * d2y
            out[n_w, 0] = c2x + d2x * t2.min()
            out[n_w, 1] = c2y + d2y * t2.min()
            out[n_w, 2] = c2x + d2x * t2.max()
            out[n_w, 3] = c2y + d2y * t2.max()
            out[n_w, 4] = -d2y
            out[n_w, 5] = d2x
            out[n_w, 6] = -d2y * c2x + d2x * c2y
            out[n_w, 7] = len(sel)
            out[n_w, 8] = rms2
            out[n_w, 9] = c2x
            out[n_w, 10] = c2y
            out[n_w, 11] = np.mean(t2 * t2) - np.mean(t2) ** 2
            n_w += 1
            alive[sel] = False
            used_any = True
            if n_w >= max_walls:
                break
        if used_any:
            failures = 0
        else:
            failures += 1
            alive[idx[inl]] = False              # do not find this line again
    return out[:n_w]


def extract_walls(x, y, params: WallParams = WallParams()) -> list[Wall]:
    """Sequential RANSAC walls from points (any order); compiled with numba."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    if len(x) < max(params.min_points, 2):
        return []
    rng = np.random.default_rng(params.seed)
    rounds = params.max_walls + 3 + params.max_walls   # each round finds a wall or counts a failure
    u = rng.random((rounds, params.iterations, 2))
    rows = _walls_nb(x, y, u, float(params.inlier_m), float(params.gap_m), int(params.min_points),
                     float(params.min_length_m), int(params.max_walls))
    return [Wall(float(r[0]), float(r[1]), float(r[2]), float(r[3]), (float(r[4]), float(r[5])), float(r[6]),
                 int(r[7]), float(r[8]), float(r[9]), float(r[10]), float(r[11])) for r in rows]


def square_on_walls(x, y, intensity, walls: list[Wall], max_range_m: float,
                    params: WallParams = WallParams()) -> list[Wall]:
    """Near walls seen square on, inside the transducer's ringing (beyond the document).

    A smooth wall a metre from the sonar echoes only where it faces it, and inside the ringing
    only over 10-20 degrees of bearing: an arc of 0.2-0.3 m, too short for a RANSAC wall and of
    nearly constant range (the ring test would drop it). Such a wall is the tangent to the arc at
    its middle: its normal points along the arc's intensity-weighted mean bearing (a specular lobe
    is symmetric about normal incidence) and its distance is the median of ``r cos(phi - phi0)``.
    Runs of returns closer than ``max_range_m`` in consecutive bearings (gaps of at most three
    steps), of at least ``params.min_points`` returns over ``square_on_min_deg`` degrees, whose
    ``r cos(phi - phi0)`` agree within ``square_on_tol_m`` (RMS) and whose points no wall of
    ``walls`` already holds, become walls with ``square_on`` set; :func:`wall_corners` extends them
    up to ``square_on_max_ext_m``, since their direction comes from the bearing, not the chord.
    The pipeline looks for them only inside the ringing it looked into (``Returns.ringing_m`` plus
    ``square_on_margin_m``), where the rings, the same range in every beam, are subtracted: beyond
    it a ring's remnant is an arc of constant range too. 12 degrees and no margin were chosen on
    development scans (seed 11): with 8 degrees or a 0.3 m margin, ring remnants made walls that
    blocked true corners' sight lines.

    >>> extra = square_on_walls(x, y, intensity, walls, returns.ringing_m)   # doctest: +SKIP
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    r = np.hypot(x, y)
    sel = np.nonzero((r <= max_range_m) & (r > 0))[0]
    if len(sel) < params.min_points:
        return []
    phi = np.arctan2(y[sel], x[sel])
    order = np.argsort(phi)
    sel, phi = sel[order], phi[order]
    steps = np.diff(phi)
    step = float(np.median(steps[steps > 1e-9])) if np.any(steps > 1e-9) else 0.0
    if not step > 0:
        return []
    # runs of consecutive bearings; one across the -pi/pi seam joins its two ends
    cut = np.nonzero(steps > 3.5 * step)[0]
    starts = np.concatenate([[0], cut + 1])
    ends = np.concatenate([cut + 1, [len(sel)]])
    runs = [np.arange(a, b) for a, b in zip(starts, ends)]
    if len(runs) > 1 and phi[0] + 2 * math.pi - phi[-1] <= 3.5 * step:
        runs = [np.concatenate([runs[-1], runs[0]])] + runs[1:-1]
    out = []
    w_int = np.asarray(intensity, dtype=float)
    for run in runs:
        idx = sel[run]
        if len(idx) < params.min_points:
            continue
        ph = np.unwrap(np.arctan2(y[idx], x[idx]))
        if ph.max() - ph.min() < math.radians(params.square_on_min_deg):
            continue
        w = np.maximum(w_int[idx] - w_int[idx].min(), 0.0) + 1e-9
        phi0 = float(np.sum(w * ph) / np.sum(w))
        dist = r[idx] * np.cos(ph - phi0)
        d = float(np.median(dist))
        rms = float(np.sqrt(np.mean((dist - d) ** 2)))
        if rms > params.square_on_tol_m or not (ph.min() < phi0 < ph.max()):
            continue
        if any(np.mean(np.abs(x[idx] * W.normal[0] + y[idx] * W.normal[1] - W.offset) <= params.inlier_m) > 0.5
               for W in walls):
            continue                     # already a wall
        nx, ny = math.cos(phi0), math.sin(phi0)
        ux, uy = -ny, nx
        t = x[idx] * ux + y[idx] * uy
        cx, cy = nx * d + ux * float(t.mean()), ny * d + uy * float(t.mean())
        out.append(Wall(nx * d + ux * float(t.min()), ny * d + uy * float(t.min()),
                        nx * d + ux * float(t.max()), ny * d + uy * float(t.max()), (nx, ny), d, len(idx), rms,
                        cx, cy, float(np.var(t)), square_on=True))
    return out


def _wall_frame(W: Wall):
    """Unit direction, length and far end of a wall segment."""
    L = max(W.length, 1e-9)
    return (W.x1 - W.x0) / L, (W.y1 - W.y0) / L, L


def _segments_cross(ax, ay, bx, by, cx, cy, dx, dy) -> bool:
    """Do the open segments a-b and c-d cross? (The four orientations written out: this runs
    for every sight line and wall.)"""
    o1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    o2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
    if not o1 * o2 < 0:
        return False
    o3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
    o4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
    return o3 * o4 < 0


def _extended(W: Wall, by: float) -> tuple:
    ux, uy, _L = _wall_frame(W)
    return W.x0 - ux * by, W.y0 - uy * by, W.x1 + ux * by, W.y1 + uy * by


def sight_segments(walls: list[Wall], params: WallParams = WallParams()) -> list[tuple]:
    """The segments that block sight lines: each wall extended by ``sight_extend_ratio`` of its
    length at both ends (a smooth wall is seen only where it faces the sonar, but it goes on),
    except walls shorter than ``sight_min_length_m``, which block only along their own length
    (a near wall seen square on, :func:`square_on_walls`, is a wall that goes on: extended)."""
    return [_extended(W, params.sight_extend_ratio * W.length
                      if (W.length >= params.sight_min_length_m or W.square_on) else 0.0) for W in walls]


def first_surface_walls(walls: list[Wall], params: WallParams = WallParams()) -> list[bool]:
    """Which walls are seen directly, not behind another wall (multipath ghosts, echoes through a
    gap): a wall is hidden when the sight lines from the sonar to its two ends and its middle all
    cross another wall, each wall extended by ``sight_extend_ratio`` of its length at both ends
    (a smooth wall is detected only where it faces the sonar, but it goes on); walls shorter than
    ``sight_min_length_m`` are not extended (:func:`sight_segments`)."""
    ext = sight_segments(walls, params)
    out = []
    for a, W in enumerate(walls):
        targets = ((W.x0, W.y0), (W.x1, W.y1), (0.5 * (W.x0 + W.x1), 0.5 * (W.y0 + W.y1)))
        hidden = True
        for tx, ty in targets:
            sh = max(0.0, 1.0 - 0.1 / max(math.hypot(tx, ty), 1e-6))
            if not any(_segments_cross(0.0, 0.0, tx * sh, ty * sh, *ext[q]) for q in range(len(walls)) if q != a):
                hidden = False
                break
        out.append(not hidden)
    return out


def ring_like(W: Wall, px: np.ndarray, py: np.ndarray, params: WallParams = WallParams()) -> bool:
    """Is a "wall" an arc of constant range about the sonar (the surface or bottom ring, a
    range-gated artefact) rather than a line? True when the ranges of its points vary less than
    ``ring_ratio`` times its line-fit residual and that residual exceeds ``ring_min_rms_m`` (a line
    and a centred arc of the same chord differ by the sagitta ``L^2 / 8 r``, so the test may only
    speak when the line fits worse than range noise: a short wall seen near normal incidence is
    also nearly of constant range)."""
    if len(px) < 3 or params.ring_ratio <= 0:
        return False
    ux, uy, L = _wall_frame(W)
    nx, ny = -uy, ux
    resid = (px - W.x0) * nx + (py - W.y0) * ny
    r = np.hypot(px, py)
    line_rms = float(np.sqrt(np.mean((resid - resid.mean()) ** 2)))
    arc_rms = float(np.std(r))
    return _ring_rule(len(px), line_rms, arc_rms, params)


def _ring_rule(n: int, line_rms: float, arc_rms: float, params: WallParams) -> bool:
    """:func:`ring_like`'s decision from the points' count and two spreads."""
    return n >= 3 and line_rms > params.ring_min_rms_m and arc_rms < params.ring_ratio * line_rms


def drop_rings(walls: list[Wall], x, y, params: WallParams = WallParams()) -> list[Wall]:
    """The walls that are not :func:`ring_like` (each judged on the points within ``inlier_m``
    of its segment; the same test as :func:`ring_like`, in one pass over the points a wall)."""
    if params.ring_ratio <= 0 or not walls:
        return walls
    x = np.ascontiguousarray(x, dtype=np.float64)
    y = np.ascontiguousarray(y, dtype=np.float64)
    keep = []
    for W in walls:
        ux, uy, L = _wall_frame(W)
        n, line_rms, arc_rms = _segment_rms(x, y, W.x0, W.y0, ux, uy, L, float(params.inlier_m))
        if not _ring_rule(n, line_rms, arc_rms, params):
            keep.append(W)
    return keep


@njit(cache=True)
def _segment_rms(x, y, x0, y0, ux, uy, L, inlier):
    """Of the points within ``inlier`` of the segment from ``(x0, y0)`` along ``(ux, uy)`` for
    ``L``: their count, the RMS of their offsets from the line about its mean, and the standard
    deviation of their ranges (:func:`ring_like`'s two spreads; two-pass means)."""
    off = np.empty(len(x))
    rng = np.empty(len(x))
    n = 0
    for i in range(len(x)):
        dx = x[i] - x0
        dy = y[i] - y0
        t = dx * ux + dy * uy
        d = dx * -uy + dy * ux
        # (the segment's ends are its extreme points' projections, which a rounding put on either
        # side of them: 1 nm of slack keeps those points, part of the wall, on it whatever the rounding)
        if abs(d) <= inlier and t >= -1e-9 and t <= L + 1e-9:
            off[n] = d
            rng[n] = math.hypot(x[i], y[i])
            n += 1
    if n == 0:
        return 0, 0.0, 0.0
    m_off = off[:n].mean()
    m_r = rng[:n].mean()
    v_off = 0.0
    v_r = 0.0
    for k in range(n):
        v_off += (off[k] - m_off) ** 2
        v_r += (rng[k] - m_r) ** 2
    return n, math.sqrt(v_off / n), math.sqrt(v_r / n)


def _bearing_span(W: Wall) -> tuple[float, float]:
    """The bearings (radians) of a wall's two ends seen from the sonar, in clockwise order."""
    b0 = math.atan2(W.y0, W.x0)
    b1 = math.atan2(W.y1, W.x1)
    if float(wrap_pi(b1 - b0)) < 0:
        b0, b1 = b1, b0
    return b0, b1


def _adjacent(a: int, b: int, px: float, py: float, walls: list[Wall], params: WallParams) -> bool:
    """Are walls ``a`` and ``b`` neighbours round the sonar with their meeting point in the gap
    between them? (A closed tank's consecutive walls meet at its corners.) True when both walls
    are at least ``extend_min_length_m`` long, the meeting point's bearing lies in the angular gap
    between the two walls (at most ``adjacent_max_gap_deg`` wide) and no other wall shows in that
    gap."""
    A, B = walls[a], walls[b]
    if min(A.length, B.length) < params.extend_min_length_m:
        return False
    two_pi = 2 * math.pi
    bp = math.atan2(py, px)
    sa, sb = _bearing_span(A), _bearing_span(B)
    # the gap runs clockwise from the end of one wall to the start of the other, through bp
    for (e0, _), (s1, _e1), first, second in ((sa[::-1], sb, sa, sb), (sb[::-1], sa, sb, sa)):
        g0 = first[1]
        g1 = second[0]
        width = (g1 - g0) % two_pi
        if width > math.radians(params.adjacent_max_gap_deg):
            continue
        if (bp - g0) % two_pi > width:
            continue
        for q, W in enumerate(walls):
            if q in (a, b):
                continue
            w0, w1 = _bearing_span(W)
            for bw in (w0, w1, 0.5 * (w0 + w1) if abs(w1 - w0) < math.pi else w0):
                if 0.0 < (bw - g0) % two_pi < width:
                    return False
        return True
    return False


def wall_corners(walls: list[Wall], params: WallParams = WallParams(), points=None,
                 stats: dict | None = None) -> list[Corner]:
    """Corners where two walls meet at an angle in the band.

    ``points``: the scan's returns ``(x, y[, intensity[, range]])`` (the ranges as measured, from
    each beam's own position), where a corner's own echo is looked for.

    Two rules accept a meeting point (beyond the document; ``sonarkit eval msis`` shows each
    rule's effect):

    * **joined**: the point lies within ``join_m + join_per_m r`` of an end of both segments
      (rough walls that echo almost into their corner);
    * **extended** (``extend``): smooth walls echo only near normal incidence and fade metres
      before their corner, so the two lines are extended to their intersection, which is kept
      when it is in range (``min_range_m``..``max_range_m``), in line of sight (the sight line
      from the sonar crosses no other wall), inside the corner's wedge as seen from the sonar
      (``wedge_check``: the sonar lies between the two walls, as it does inside a tank), and
      evidence supports it: either the corner's own (dihedral) echo -- at least
      ``echo_min_points`` of ``points`` within ``echo_radius_m + echo_radius_per_m r`` of the
      intersection -- or both walls at least ``extend_min_length_m`` long and each extended by at
      most ``extend_ratio`` of its own length (and ``max_extension_m``).

    Optionally (``adjacent``, off by default: a closed-tank assumption that an open harbour
    breaks) **extended_adjacent**: two walls that are neighbours round the sonar (no other wall
    shows in the angular gap between them, at most ``adjacent_max_gap_deg``) meet at the
    intersection when it lies in that gap, within ``adjacent_max_range_fraction`` of the range,
    each extended by at most ``adjacent_max_ratio`` of its length.

    Neither rule accepts an intersection in the middle of a segment (walls that cross): beyond
    ``min(join, cross_fraction L)`` from both ends of a wall of length ``L``, except where one
    wall overshoots the corner by at most ``overshoot_fraction`` of its length and that part lies
    behind the other wall as seen from the sonar (a wall's multipath image in its perpendicular
    neighbour continues it past their corner), or by more (up to half its length: the shorter
    part is the overshoot) when the two walls are perpendicular within ``overshoot_perp_deg``
    (only then does the mirror image lie on the wall's own line). The
    covariance follows from the two lines' offset variances at the meeting point (it grows with
    the distance from each wall's points) plus ``extension_sigma`` per metre of extension in
    each wall's offset (walls are not perfectly straight). ``stats`` (a dict) counts the
    candidates each rule accepted or rejected.
    """
    if points is not None:
        pxs = np.asarray(points[0], dtype=float)
        pys = np.asarray(points[1], dtype=float)
        pis = np.asarray(points[2], dtype=float) if len(points) > 2 else np.ones(len(pxs))
        prs = np.asarray(points[3], dtype=float) if len(points) > 3 else np.hypot(pxs, pys)
    else:
        pxs = pys = pis = prs = np.zeros(0)
    st = stats if stats is not None else {}
    for key in ("pairs", "joined", "extended_echo", "extended_length", "extended_adjacent", "rejected_evidence",
                "rejected_sight",
                "rejected_wedge", "rejected_range", "rejected_band", "rejected_crossing"):
        st.setdefault(key, 0)
    frames = [_wall_frame(W) for W in walls]
    usable = first_surface_walls(walls, params) if params.extend else [True] * len(walls)
    ext_segs = sight_segments(walls, params)
    perp_cos = math.sin(math.radians(params.overshoot_perp_deg))     # |cos| of the walls' angle
    # which points lie on which wall: a corner's own echo may lie on the ends of its two walls
    # (RANSAC takes it in), never on a third wall
    on = np.zeros((len(walls), len(pxs)), bool)
    for q, (W, (ux, uy, L)) in enumerate(zip(walls, frames)):
        t = (pxs - W.x0) * ux + (pys - W.y0) * uy
        dn = np.abs((pxs - W.x0) * -uy + (pys - W.y0) * ux)
        on[q] = (dn <= params.inlier_m) & (t >= -params.inlier_m) & (t <= L + params.inlier_m)
    corners: list[Corner] = []
    for a in range(len(walls)):
        for b in range(a + 1, len(walls)):
            A, B = walls[a], walls[b]
            (n1x, n1y), (n2x, n2y) = A.normal, B.normal
            det = n1x * n2y - n1y * n2x              # 2x2 by hand: numpy is slow on tiny arrays
            if abs(det) < 1e-6:
                continue
            st["pairs"] += 1
            px = (A.offset * n2y - n1y * B.offset) / det
            py = (n1x * B.offset - A.offset * n2x) / det
            r = math.hypot(px, py)
            join = params.join_m + params.join_per_m * r
            ends = []
            exts = []
            overshoots = 0
            for W, (ux, uy, L), V in ((A, frames[a], B), (B, frames[b], A)):
                tp = (px - W.x0) * ux + (py - W.y0) * uy
                inner = min(join, params.cross_fraction * L)
                if inner < tp < L - inner:
                    # the meeting point inside this segment: walls that cross, unless the short
                    # part lies behind the other wall, as seen from the sonar -- the mirror image
                    # of a wall in its perpendicular neighbour continues it past their corner
                    short = min(tp, L - tp)
                    qx, qy = (W.x0, W.y0) if tp < 0.5 * L else (W.x1, W.y1)
                    (vnx, vny), voff = V.normal, V.offset
                    behind = (vnx * qx + vny * qy - voff) * (-voff) < 0
                    if overshoots or not behind:
                        break                      # the walls cross: not a corner
                    if short > params.overshoot_fraction * L and not (
                            params.overshoot_perp_deg > 0 and abs(n1x * n2x + n1y * n2y) <= perp_cos):
                        break                      # longer: only on the wall's own line (a right angle)
                    overshoots += 1
                ext = max(0.0, -tp, tp - L)
                fx, fy = (W.x1, W.y1) if tp < 0.5 * L else (W.x0, W.y0)
                nd = math.hypot(fx - px, fy - py)
                if nd < 1e-6:
                    break
                ends.append(((fx - px) / nd, (fy - py) / nd))
                exts.append(ext)
            if len(ends) != 2:
                st["rejected_crossing"] += 1
                continue
            (e1x, e1y), (e2x, e2y) = ends
            ang = math.degrees(math.acos(max(-1.0, min(1.0, e1x * e2x + e1y * e2y))))
            if not (params.angle_min_deg - params.angle_margin_deg <= ang <= params.angle_max_deg + params.angle_margin_deg):
                st["rejected_band"] += 1
                continue
            if r > params.max_range_m or r < params.min_range_m:
                st["rejected_range"] += 1
                continue                  # the walls would meet beyond (or inside) what the sonar sees
            joined = exts[0] <= join and exts[1] <= join
            rule = "joined"
            if not joined:
                if not (usable[a] and usable[b]):
                    st["rejected_sight"] += 1
                    continue
                if not params.extend or max(exts) > params.max_extension_m:
                    st["rejected_evidence"] += 1
                    continue
                if params.wedge_check:
                    # the sonar (origin) as a combination of the two wall directions from the corner
                    sx, sy = -px, -py
                    dd = e1x * e2y - e1y * e2x
                    ca = (sx * e2y - sy * e2x) / dd
                    cb = (e1x * sy - e1y * sx) / dd
                    if not (ca > 0 and cb > 0):
                        st["rejected_wedge"] += 1
                        continue
                blocked = False
                for q, W in enumerate(walls):
                    if q in (a, b):
                        continue
                    sh = max(0.0, 1.0 - 0.15 / max(r, 1e-6))      # stop short of the corner itself
                    if _segments_cross(0.0, 0.0, px * sh, py * sh, *ext_segs[q]):
                        blocked = True
                        break
                if blocked:
                    st["rejected_sight"] += 1
                    continue
                rad = params.echo_radius_m + params.echo_radius_per_m * r + params.echo_radius_per_ext * max(exts)
                others = np.ones(len(walls), bool)
                others[[a, b]] = False
                for q, W in enumerate(walls):
                    # a short "wall" at the meeting point is the corner's own echo arc (RANSAC
                    # lays a line through it): its points are the evidence, not a third wall
                    if others[q] and W.length < params.extend_min_length_m and \
                            math.hypot(0.5 * (W.x0 + W.x1) - px, 0.5 * (W.y0 + W.y1) - py) <= rad:
                        others[q] = False
                near = ((pxs - px) ** 2 + (pys - py) ** 2 <= rad * rad) & ~on[others].any(axis=0)
                n_echo = int(np.count_nonzero(near))
                # each wall long enough for its extension, or a near wall seen square on (its
                # direction comes from the bearing, so it may be extended far)
                long_enough = all((frames[q][2] >= params.extend_min_length_m and e <= params.extend_ratio * frames[q][2])
                                  or (W.square_on and e <= params.square_on_max_ext_m)
                                  for q, e, W in zip((a, b), exts, (A, B)))
                # the corner's echo may carry a wall of at least echo_min_length_m that far (a
                # shorter segment's direction is too loose to be carried metres)
                echo_ok = all(e <= join or W.square_on or W.length >= params.echo_min_length_m
                              for e, W in zip(exts, (A, B)))
                if n_echo >= params.echo_min_points and echo_ok:
                    rule = "extended_echo"
                elif long_enough:
                    rule = "extended_length"
                elif (params.adjacent and r <= params.adjacent_max_range_fraction * params.max_range_m
                      and all(e <= params.adjacent_max_ratio * frames[q][2] for q, e in zip((a, b), exts))
                      and _adjacent(a, b, px, py, walls, params)):
                    rule = "extended_adjacent"
                else:
                    st["rejected_evidence"] += 1
                    continue
            st[rule] += 1
            offs = []
            for W, e in ((A, exts[0]), (B, exts[1])):
                d = np.array([W.x1 - W.x0, W.y1 - W.y0]) / max(W.length, 1e-9)
                t_at = float((px - W.cx) * d[0] + (py - W.cy) * d[1]) if math.isfinite(W.cx) else 0.0
                resid = W.rms_m ** 2 * W.n_points / max(W.n_points - 2, 1)
                offs.append(line_offset_var(resid, W.n_points, W.t_var if math.isfinite(W.t_var) else 1.0, t_at)
                            + (params.extension_sigma * e) ** 2)
            cov = intersection_cov(((n1x, n1y), (n2x, n2y)), offs, params.sigma_floor_m)
            if rule == "extended_echo" and params.echo_fuse:
                # (echo_fuse) fuse the lines' meeting point with the corner's own echo (information-weighted)
                # the echo: a point target smeared across the beam width into an arc at its range; take
                # the arc of the brightest point near the meeting point (its centroid is on the
                # corner's bearing), not the brightest point itself (speckle moves it along the arc)
                idx = np.nonzero(near)[0]
                if params.echo_off_walls:
                    # placed by the returns that are not the two walls' own (a wall's last returns
                    # near the meeting point would pull it along that wall)
                    off = idx[~(on[a, idx] | on[b, idx])]
                    idx = off if len(off) >= 2 else idx[:0]
            if rule == "extended_echo" and params.echo_fuse and len(idx):
                top = idx[np.argmax(pis[idx])]
                blob = idx[np.abs(prs[idx] - prs[top]) <= params.echo_blob_m]
                qx, qy = pxs[blob], pys[blob]
                ce = (np.cov(np.vstack([qx, qy])) / len(qx) if len(qx) > 1 else 0.0) + np.eye(2) * params.echo_sigma_m ** 2
                Ia, Ib = np.linalg.inv(cov), np.linalg.inv(ce)
                cov = np.linalg.inv(Ia + Ib)
                px, py = cov @ (Ia @ np.array([px, py]) + Ib @ np.array([qx.mean(), qy.mean()]))
            corners.append(Corner(index=-1, x=float(px), y=float(py), angle=math.radians(ang),
                                  wall_dirs=(ends[0], ends[1]), cov=cov, method="walls",
                                  support=A.n_points + B.n_points, rule=rule, extension_m=float(max(exts))))
    # merge duplicates: keep the one whose walls have most points
    kept: list[Corner] = []
    for c in sorted(corners, key=lambda c: -c.support):
        if all(math.hypot(c.x - k.x, c.y - k.y) > params.merge_m for k in kept):
            kept.append(c)
    return kept
