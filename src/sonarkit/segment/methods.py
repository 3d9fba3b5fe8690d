"""Corner detectors compared on document B's masks and metrics, beyond the thesis's grid.

Every detector takes a polar scan (:class:`~sonarkit.core.model.PolarImage`) and returns
:class:`~sonarkit.segment.cluster.Clusters` (fractional line and column of each detection, and an
area used as its weight), so the thesis's classification scores them all alike.

* :func:`combination_detect` -- one of document B's AND combinations, then its 8-connected
  components and clusters (sections 3.3-3.4);
* :func:`doc_a_detect` -- the corner chain of document A (``msis corners``: segmentation, walls,
  corners from wall intersections) with each corner put back into the polar image;
* :func:`cfar_detect` -- cell-averaging CFAR along each beam (document A's ``--segment cfar``
  detector), its detections clustered as the thesis's binary images are;
* :func:`ridge_detect` -- ours: corners as the local maxima in bearing of the first strong
  return's range (see :class:`RidgeParams`);
* :func:`walls_snap_detect` -- ours: document A's wall corners snapped to the brightest pixel of
  the first return near them in the polar image (see :class:`SnapParams`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.geometry import wrap_pi
from ..core.model import PolarImage
from ..msis.segment import SegmentParams, cfar_mask, first_bin, scan_levels
from .cluster import ClusterParams, Clusters, clusters, merge_clusters
from .combinations import Combination, apply_combination
from .operators import OperatorParams, operator_masks
from .truth import is_full_turn

__all__ = ["combination_detect", "doc_a_detect", "cfar_detect", "ridge_detect", "walls_snap_detect",
           "RidgeParams", "SnapParams", "first_returns", "is_full_turn", "polar_pixels"]


def polar_pixels(ranges_m, bearings_rad, scan: PolarImage) -> tuple[np.ndarray, np.ndarray]:
    """Fractional line and column of points given as sensor range (m) and bearing (rad)."""
    bear = np.asarray(scan.bearings, dtype=float)
    r = np.atleast_1d(np.asarray(ranges_m, dtype=float))
    b = np.atleast_1d(np.asarray(bearings_rad, dtype=float))
    d = wrap_pi(b[:, None] - bear[None, :])
    i = np.argmin(np.abs(d), axis=1)
    step = float(np.median(np.abs(wrap_pi(np.diff(bear))))) if len(bear) > 1 else 1.0
    # the sweep's direction at row i (from the next row, or the previous one at the last)
    n = len(bear)
    j = np.where(i + 1 < n, i + 1, i - 1)
    j = np.clip(j, 0, n - 1)
    sgn = np.sign(wrap_pi(bear[j] - bear[i]) * np.where(j > i, 1.0, -1.0))
    sgn = np.where(sgn == 0, 1.0, sgn)
    row = i + sgn * d[np.arange(len(i)), i] / step
    r0 = float(scan.ranges[0]) - scan.bin_length / 2
    col = (r - r0) / scan.bin_length - 0.5
    return row, col


def combination_detect(scan: PolarImage, combo: Combination, op_params: OperatorParams = OperatorParams(),
                       cl_params: ClusterParams = ClusterParams(), masks: Optional[dict] = None) -> Clusters:
    """Document B: the combination's binary matrix, its components and clusters.
    ``masks``: the single operators' matrices if already computed (:func:`operator_masks`)."""
    if masks is None:
        masks = operator_masks(scan.intensities, op_params)
    return clusters(apply_combination(masks, combo), cl_params, full_turn=is_full_turn(scan.bearings))


def doc_a_detect(scan: PolarImage, params=None, walls: Optional[list] = None) -> Clusters:
    """Document A's corners (``msis corners`` defaults unless ``params``: an
    :class:`~sonarkit.msis.pipeline.MsisParams`), as points of the polar image. ``walls``: a list
    that receives the chain's walls (sensor frame of the scan's reference beam)."""
    from ..msis.pipeline import MsisParams, process_scan

    feats = process_scan(scan, params or MsisParams())
    if walls is not None:
        walls.extend(feats.walls)
    if not feats.corners:
        return Clusters(np.zeros(0), np.zeros(0), np.zeros(0))
    r = np.array([c.range for c in feats.corners])
    b = np.array([c.bearing for c in feats.corners])
    row, col = polar_pixels(r, b, scan)
    return Clusters(np.ones(len(r)), row, col)


def cfar_detect(scan: PolarImage, seg: SegmentParams = SegmentParams(),
                cl_params: ClusterParams = ClusterParams()) -> Clusters:
    """CFAR detections along each beam (:func:`sonarkit.msis.segment.cfar_mask`), clustered."""
    mask = cfar_mask(scan, seg)
    return clusters(mask, cl_params, full_turn=is_full_turn(scan.bearings))


# ---------------------------------------------------------------------------------- ours


@dataclass(frozen=True)
class RidgeParams:
    """Corners as the far points of the first-return ridge (ours, beyond document B).

    Seen from inside a tank, the range of the first wall along the bearing is smallest where a
    wall faces the sonar and *largest at a corner* (a concave corner is the far end of both of
    its walls), and the corner's dihedral echo sits at that range. So, per beam:

    1. the object level of document A's default segmentation (each beam's noise floor plus
       ``segment.noise_k`` noise spreads), after the blanking where the ringing ends;
    2. the first strong return: the first bin whose ``smooth_bins`` moving average is above the
       level, then the brightest bin of that return (until the average falls below the level);
       multipath ghosts lie behind it and never count;
    3. a corner: a beam whose first return is the farthest within ``+-window_deg`` (beams without
       a return ignored). Up to ``blob_beams`` neighbours on each side whose return lies at the
       same range (within ``same_range_m``, at least ``same_range_bins``) are the corner's own
       echo, seen across the beam width. Where a side has at least ``min_support`` returns
       beyond them, their ranges must fall away from the candidate's by ``prominence`` (a
       fraction of its range, at least ``min_prominence_bins``); a side with fewer (a smooth
       wall dark at grazing incidence) is accepted only when the corner's echo is *bright*: its
       brightest beam at least ``bright_k`` times the level's margin above the noise floor (the
       dihedral echo, not the fading end of a wall's arc; never more than the image's maximum,
       so a saturated echo qualifies), spanning at least ``min_beams``
       beams. A farther return vetoes a candidate only when a neighbouring beam confirms it and
       it is at least ``veto_ratio`` as strong (above the floor) as the candidate's echo: a
       smooth wall at grazing incidence is a mirror, and the ghost of the next wall it shows
       runs on from the corner at growing range, weaker than the corner's own echo.

    The detection's position is the echo-weighted centroid of the return within ``locate_bins``
    of its peak over the beam and its neighbours at the same range (:func:`_locate`): a speckled
    or saturated echo's peak bin wanders by a few bins, more than the thesis's 4-column region
    allows at 5 m (1.25 cm bins). The defaults were chosen over the
    campaign's three echo models and four gains together, not on one.
    """

    segment: SegmentParams = SegmentParams()
    smooth_bins: int = 3
    window_deg: float = 9.0
    prominence: float = 0.015
    min_prominence_bins: float = 2.0
    min_support: int = 2
    bright_k: float = 1.5
    veto_ratio: float = 0.7
    max_dark_sides: int = 2
    veto_gap_beams: int = 1
    echo_behind: bool = False
    dark_contrast: float = 0.0
    min_beams: int = 2
    same_range_bins: float = 3.0
    same_range_m: float = 0.06
    blob_beams: int = 2
    locate_bins: int = 4
    search_m: float = 0.10


def first_returns(scan: PolarImage, seg: SegmentParams = SegmentParams(), smooth_bins: int = 3
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per beam: column of the first strong return's peak (-1 where none), its intensity, the
    object level and the noise floor used (stored units)."""
    from ..msis.segment import noise_levels

    img = np.asarray(scan.intensities, dtype=np.float32)
    levels, blank = scan_levels(scan, seg)
    floor = noise_levels(scan, seg)[0] if seg.level == "noise" else np.zeros(len(levels))
    fb = first_bin(scan.ranges, blank)
    k = max(int(smooth_bins), 1)
    if k > 1:
        import cv2

        ker = np.ones((1, k), np.float32) / k
        sm = cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REPLICATE)
    else:
        sm = img
    above = sm > np.asarray(levels, dtype=np.float32)[:, None]
    above[:, :fb] = False
    H, W = img.shape
    has = above.any(axis=1)
    start = np.where(has, above.argmax(axis=1), -1)
    col = np.full(H, -1, dtype=np.int64)
    val = np.zeros(H, dtype=np.float32)
    for i in np.nonzero(has)[0]:
        s = start[i]
        e = s
        while e + 1 < W and above[i, e + 1]:
            e += 1
        j = s + int(np.argmax(img[i, s:e + 1]))
        col[i] = j
        val[i] = img[i, j]
    return col, val, np.asarray(levels, dtype=float), np.asarray(floor, dtype=float)


def ridge_detect(scan: PolarImage, params: RidgeParams = RidgeParams(), returns: Optional[tuple] = None) -> Clusters:
    """Corners as the local maxima of the first return's range over bearing (:class:`RidgeParams`).
    ``returns``: :func:`first_returns` of the scan with ``params``' segmentation, if computed."""
    H = scan.n_beams
    if H < 3:
        return Clusters(np.zeros(0), np.zeros(0), np.zeros(0))
    if returns is None:
        returns = first_returns(scan, params.segment, params.smooth_bins)
    col, val, lev, floor = returns
    img = np.asarray(scan.intensities, dtype=np.float32)
    step = float(np.median(np.abs(wrap_pi(np.diff(scan.bearings)))))
    w = max(1, int(round(math.radians(params.window_deg) / max(step, 1e-9))))
    full = is_full_turn(scan.bearings)
    bright = floor + params.bright_k * (lev - floor)
    # a saturated echo is as bright as the head can say: never ask for more than full scale
    full_scale = float(img.max()) if img.size else 0.0
    bright = np.minimum(bright, full_scale)
    same = max(params.same_range_bins, params.same_range_m / scan.bin_length)
    rows, cols, areas = [], [], []
    for i in np.nonzero(col >= 0)[0]:
        c = col[i]
        sides = []
        for sgn in (-1, 1):
            idx = [i + sgn * d for d in range(1, w + 1)]
            idx = [j % H for j in idx] if full else [j for j in idx if 0 <= j < H]
            sides.append(idx)
        # a farther return vetoes the candidate only if a neighbouring beam confirms it (one
        # beam's speckle spike above the level is not a wall)
        top = max([float(val[i])] + [float(val[j]) for side in sides for j in side[:1]
                                     if col[j] >= 0 and c - col[j] <= same]) - floor[i]
        vetoed = False
        for side in sides:
            gap = 0
            for j in side:
                if col[j] < 0:
                    gap += 1
                    if params.veto_gap_beams and gap >= params.veto_gap_beams:
                        break          # a dark gap: what lies beyond is not this wall
                    continue
                gap = 0
                if col[j] > c and _confirmed(col, j, H, full, same) and val[j] - floor[i] >= params.veto_ratio * top:
                    vetoed = True
                    break
            if vetoed:
                break
        if vetoed:
            continue
        if sides[0] and col[sides[0][0]] == c:         # ties: the first beam of equal maxima
            continue
        need = max(params.prominence * (c + 0.5), params.min_prominence_bins)
        ok = True
        dark = 0
        span = 1
        nbs = []
        support_vals: list = []
        for side in sides:
            # the corner's own echo: up to blob_beams neighbours at the same range
            k = 0
            while k < min(params.blob_beams, len(side)) and col[side[k]] >= 0 and c - col[side[k]] <= same:
                nbs.append(side[k])
                k += 1
            span += k
            # ... or seen behind a nearer first return (a wide footprint meets the walls first)
            if params.echo_behind:
                si = int(math.ceil(same))
                for j in side[k:params.blob_beams]:
                    if col[j] >= 0 and img[j, max(c - si, 0):c + si + 1].max() > lev[j]:
                        nbs.append(j)
                        span += 1
                    else:
                        break
            beyond = []
            bvals: list = []
            gap = 0
            for j in side[k:]:
                if j in nbs:
                    continue
                if col[j] < 0:
                    gap += 1
                    if params.veto_gap_beams and gap >= params.veto_gap_beams:
                        break
                    continue
                gap = 0
                beyond.append(col[j])
                bvals.append(float(val[j]))
            support = np.array(beyond, dtype=np.int64)
            if len(support) >= params.min_support:
                support_vals += bvals
            if len(support) >= params.min_support:
                if c - support.min() < need:
                    ok = False
            else:
                dark += 1
        if not ok:
            continue
        if dark > params.max_dark_sides or (dark and (max(val[j] for j in [i] + nbs) < bright[i] or span < params.min_beams)):
            continue            # a dark side: only the bright, beam-wide dihedral echo counts
        if dark and params.dark_contrast > 0 and support_vals:
            # ... and it outshines the wall leading up to it: the end of a smooth wall's arc
            # fades, a corner's dihedral echo stands out of its grazing walls
            top = max(float(val[j]) for j in [i] + nbs) - floor[i]
            if top < params.dark_contrast * (float(np.median(support_vals)) - floor[i]):
                continue
        r_loc, c_loc = _locate(img, col, i, lev, params, nbs, scan.bin_length)
        rows.append(r_loc)
        cols.append(c_loc)
        areas.append(float(val[i]))
    if not rows:
        return Clusters(np.zeros(0), np.zeros(0), np.zeros(0))
    # two candidates a beam or two apart can share one echo: one detection per 4 x 2 window
    return merge_clusters(Clusters(np.array(areas), np.array(rows), np.array(cols)), ClusterParams(),
                          n_rows=H, full_turn=full)


def _confirmed(col: np.ndarray, j: int, H: int, full: bool, same: float) -> bool:
    """Whether beam ``j``'s return has a neighbouring beam's return within ``same`` bins."""
    for n in (j - 1, j + 1):
        if full:
            n %= H
        elif not 0 <= n < H:
            continue
        if col[n] >= 0 and abs(int(col[n]) - int(col[j])) <= same:
            return True
    return False


def _locate(img: np.ndarray, col: np.ndarray, i: int, lev: np.ndarray, params: "RidgeParams", nbs: list,
            bin_m: float = 0.0) -> tuple[float, float]:
    """Sub-bin position of a corner. Over the candidate beam and its neighbours at the same range
    (``nbs``), the corner's own echo is the brightest part of the summed returns from
    ``locate_bins`` before the first return's peak to ``search_m`` beyond it (a 3 degree beam
    meets both walls a little before the vertex, so the first return's peak may be the walls'
    and the dihedral echo lie a few centimetres behind); the position is the echo-weighted
    centroid (above the level) within ``locate_bins`` of that brightest bin. A saturated,
    flat-topped echo is weighted evenly, so its centre counts."""
    H, W = img.shape
    c = int(col[i])
    beams = [i] + list(nbs)
    ahead = int(round(params.search_m / bin_m)) if bin_m > 0 else 0
    lo, hi = max(c - params.locate_bins, 0), min(c + max(ahead, params.locate_bins) + 1, W)
    prof = np.zeros(hi - lo)
    for j in beams:
        prof += np.maximum(img[j, lo:hi].astype(np.float64) - float(lev[j]), 0.0)
    if prof.size >= 3:
        prof = np.convolve(prof, np.ones(3) / 3.0, mode="same")
    if not prof.any():
        return float(i), float(c)
    peak = lo + int(np.argmax(prof))
    lo, hi = max(peak - params.locate_bins, 0), min(peak + params.locate_bins + 1, W)
    num_r = num_c = den = 0.0
    for j in beams:
        seg = np.maximum(img[j, lo:hi].astype(np.float64) - float(lev[j]), 0.0)
        sw = float(seg.sum())
        if sw <= 0:
            continue
        d = (j - i) % H
        rel = d if d <= H // 2 else d - H
        num_c += float(np.sum(seg * np.arange(lo, hi)))
        num_r += sw * (i + rel)
        den += sw
    if den <= 0:
        return float(i), float(peak)
    return num_r / den, num_c / den


@dataclass(frozen=True)
class SnapParams:
    """Document A's wall corners snapped onto the polar image (ours, beyond document B).

    A wall corner is an intersection of fitted lines: within a few centimetres, but document B's
    positive region is only 4 columns wide (5 cm at 5 m). So each corner is moved to the
    brightest pixel of the first strong return within ``+-rows`` lines and ``+-cols`` columns of
    its predicted pixel (the corner's dihedral echo, where it has one); without such a return it
    stays where the walls put it.
    """

    rows: int = 2
    cols: int = 4
    msis: Optional[object] = None   # an MsisParams; None: msis corners' defaults


def walls_snap_detect(scan: PolarImage, params: SnapParams = SnapParams()) -> Clusters:
    """Document A's corners, each snapped to the first return's brightest pixel near it."""
    det = doc_a_detect(scan, params.msis)
    if not len(det):
        return det
    img = np.asarray(scan.intensities, dtype=np.float32)
    H, W = img.shape
    levels, _ = scan_levels(scan, SegmentParams())
    rows, cols = det.row.copy(), det.col.copy()
    full = is_full_turn(scan.bearings)
    for k in range(len(det)):
        r0 = int(round(det.row[k]))
        c0 = int(round(det.col[k]))
        rr = np.arange(r0 - params.rows, r0 + params.rows + 1)
        rr = rr % H if full else rr[(rr >= 0) & (rr < H)]
        if not len(rr):
            continue
        cc = np.arange(max(c0 - params.cols, 0), min(c0 + params.cols + 1, W))
        if not len(cc):
            continue
        patch = img[np.ix_(rr, cc)]
        ok = patch > np.asarray(levels)[rr][:, None]
        if not ok.any():
            continue
        patch = np.where(ok, patch, -1)
        a, b = np.unravel_index(int(np.argmax(patch)), patch.shape)
        rows[k] = float(rr[a])
        cols[k] = float(cc[b])
    return Clusters(det.area, rows, cols)


@dataclass(frozen=True)
class FusedParams:
    """Document A's wall corners and the first-return ridge's corners together (ours).

    The two see different evidence: the walls method needs two straight walls and finds corners
    whose own echo is weak or hidden (it extends walls that fade before the corner); the ridge
    needs the corner's echo at the far point of the first return and finds corners whose walls
    are too short or too dark for a line fit. A wall corner with a ridge corner within
    ``match_rows`` lines and ``match_cols`` columns is one corner; ``prefer`` says whose position
    it takes: ``"echo"`` (default) the one on the brighter 3 x 3 pixels (the dihedral echo sits
    at the true vertex; a line intersection can be off where walls are curved by speckle, the
    ridge's where the first return is the walls'), ``"walls"`` or ``"ridge"``. The wall corners
    are kept as the walls method gives them; a ridge corner that no wall corner confirms must not
    have its wall go on beyond it (``beyond_ratio`` > 0, default 0.9: :func:`_wall_goes_on`):
    a concave corner is the far end of its walls, so a farther, confirmed first return on the
    same fitted wall's line, at least 0.9 as strong as the candidate's echo and more than
    ``beyond_margin_m`` (0.3 m) farther along the line, makes it a window recess, a fitting or
    the fading end of a smooth wall's arc -- the "uncertain" detections on the walls. On the
    campaign (seed 0) it raised the precision over all detections from 65.3 / 47.9 / 51.9 % to
    72.4 / 69.9 / 64.1 % (rough / smooth / mixed) for 96.1 / 95.6 / 92.8 -> 96.1 / 95.6 / 92.2 %
    detected; a ratio of 0.8 dropped mixed-wall corners whose mirrored ghost continues their
    wall's line (90.6 % detected), 1.0 let more windows through (61.5 % on mixed). Chosen on the
    campaign and variants 1-3 together; 0 turns it off.

    With ``inside_wall_m`` > 0 (off by default, and about 10 ms a scan), a ridge corner that sits
    inside one straight wall is dropped too (on exactly one fitted wall's line, within
    ``line_tol_m + line_tol_per_m r``, with at least two first returns on that line on each side
    within ``inside_wall_m`` along it). Alone on the campaign it raised the precision less (0.6 m:
    rough 65.3 -> 70.3 %, smooth 47.2 -> 56.8 %, mixed 51.9 -> 58.2 %) and dropped corners on
    mixed walls (92.8 -> 91.1 %), where the ghost a smooth wall mirrors continues the rough wall's
    line past the corner on both sides' test.
    """

    ridge: RidgeParams = RidgeParams()
    match_rows: float = 4.0
    match_cols: float = 8.0
    prefer: str = "echo"
    inside_wall_m: float = 0.0
    line_tol_m: float = 0.06
    line_tol_per_m: float = 0.01
    beyond_ratio: float = 0.9
    beyond_margin_m: float = 0.3
    msis: Optional[object] = None


def _echo_at(scan: PolarImage, row: float, col: float, half: int = 1) -> float:
    """Mean intensity of the ``(2 half + 1)^2`` pixels around a fractional (line, column)."""
    img = scan.intensities
    H, W = img.shape
    c = int(np.clip(round(col), 0, W - 1))
    if is_full_turn(scan.bearings):
        r = int(round(row)) % H
        rr = np.arange(r - half, r + half + 1) % H
    else:
        r = int(np.clip(round(row), 0, H - 1))
        rr = np.arange(max(r - half, 0), min(r + half + 1, H))
    cc = np.arange(max(c - half, 0), min(c + half + 1, W))
    return float(np.mean(img[np.ix_(rr, cc)], dtype=np.float64))


def fused_detect(scan: PolarImage, params: FusedParams = FusedParams()) -> Clusters:
    """Union of :func:`doc_a_detect` and :func:`ridge_detect`, wall corners moved onto a matching
    ridge corner (:class:`FusedParams`)."""
    walls: list = []
    wa = doc_a_detect(scan, params.msis, walls=walls)
    fr = first_returns(scan, params.ridge.segment, params.ridge.smooth_bins) if scan.n_beams >= 3 else None
    rd = ridge_detect(scan, params.ridge, returns=fr)
    H = max(scan.n_beams, 1)
    used = np.zeros(len(rd), bool)
    rows, cols, areas = [], [], []
    for k in range(len(wa)):
        if len(rd):
            dr = np.abs((rd.row - wa.row[k] + H / 2) % H - H / 2)
            dc = np.abs(rd.col - wa.col[k])
            ok = (dr <= params.match_rows) & (dc <= params.match_cols) & ~used
            if ok.any():
                j = int(np.argmin(np.where(ok, dr / params.match_rows + dc / params.match_cols, np.inf)))
                used[j] = True
                if params.prefer == "ridge" or (params.prefer == "echo" and _echo_at(scan, rd.row[j], rd.col[j])
                                                >= _echo_at(scan, wa.row[k], wa.col[k])):
                    rows.append(rd.row[j])
                    cols.append(rd.col[j])
                    areas.append(1.0)
                    continue
        rows.append(wa.row[k])
        cols.append(wa.col[k])
        areas.append(1.0)
    pts = None
    for j in np.nonzero(~used)[0]:
        if (params.inside_wall_m > 0 or params.beyond_ratio > 0) and walls:
            if fr is None:
                fr = first_returns(scan, params.ridge.segment, params.ridge.smooth_bins)
            if params.inside_wall_m > 0 and _inside_a_wall(scan, rd.row[j], rd.col[j], walls, params, fr[0]):
                continue
            if params.beyond_ratio > 0:
                if pts is None:
                    pts = _first_return_points(scan, fr)
                if _wall_goes_on(scan, rd.row[j], rd.col[j], walls, params, fr, pts):
                    continue
        rows.append(rd.row[j])
        cols.append(rd.col[j])
        areas.append(1.0)
    return Clusters(np.array(areas, float), np.array(rows, float), np.array(cols, float))


def _lines_through(walls, px: float, py: float, tol: float) -> list[tuple]:
    """``(x0, y0, ux, uy)`` of each fitted wall whose line passes within ``tol`` of ``(px, py)``."""
    out = []
    for w in walls:
        dx, dy = w.x1 - w.x0, w.y1 - w.y0
        L = math.hypot(dx, dy)
        if L <= 0:
            continue
        ux, uy = dx / L, dy / L
        if abs(-(px - w.x0) * uy + (py - w.y0) * ux) <= tol:
            out.append((w.x0, w.y0, ux, uy))
    return out


def _line_col_xy(scan: PolarImage, row: float, col: float) -> tuple:
    """A (fractional) line and column of the polar image as ``(x, y, range)`` in the sensor frame."""
    from .classify import row_to_bearing

    r = float(scan.ranges[0]) - scan.bin_length / 2 + (col + 0.5) * scan.bin_length
    b = float(row_to_bearing(row, scan.bearings))
    return r * math.cos(b), r * math.sin(b), r


def _inside_a_wall(scan: PolarImage, row: float, col: float, walls: list, params: "FusedParams",
                   first_cols: np.ndarray) -> bool:
    """Whether a ridge corner sits inside one straight wall: on exactly one fitted wall's line,
    and the first returns of the beams on *both* sides of it (within ``+-inside_wall_m`` along the
    wall, at least two a side) lie on that same line. A corner ends a wall; a window recess or a
    fitting is a bump inside one."""
    px, py, r = _line_col_xy(scan, row, col)
    tol = params.line_tol_m + params.line_tol_per_m * r
    lines = _lines_through(walls, px, py, tol)
    if len(lines) != 1:
        return False
    x0, y0, ux, uy = lines[0]
    t0 = (px - x0) * ux + (py - y0) * uy
    H = scan.n_beams
    full = is_full_turn(scan.bearings)
    sides = {-1: 0, 1: 0}
    i0 = int(round(row))
    for k in range(2, max(H // 4, 3)):
        for sgn in (-1, 1):
            i = i0 + sgn * k
            i = i % H if full else i
            if not 0 <= i < H or first_cols[i] < 0:
                continue
            qx, qy, _ = _line_col_xy(scan, float(i), float(first_cols[i]))
            t = (qx - x0) * ux + (qy - y0) * uy
            if abs(t - t0) > params.inside_wall_m:
                continue
            if abs(-(qx - x0) * uy + (qy - y0) * ux) <= tol and t != t0:
                sides[1 if t > t0 else -1] += 1
    return sides[-1] >= 2 and sides[1] >= 2


def _first_return_points(scan: PolarImage, fr: tuple) -> tuple:
    """Per beam of a scan's first returns (:func:`first_returns`): whether it has one, its point
    (x, y, sensor frame) and range, and its strength above the noise floor."""
    from .classify import row_to_bearing

    col, val, _lev, floor = fr
    r0 = float(scan.ranges[0]) - scan.bin_length / 2
    rng = r0 + (np.asarray(col, float) + 0.5) * scan.bin_length
    b = row_to_bearing(np.arange(scan.n_beams, dtype=float), scan.bearings)
    return col >= 0, rng * np.cos(b), rng * np.sin(b), rng, np.asarray(val, float) - np.asarray(floor, float)


def _wall_goes_on(scan: PolarImage, row: float, col: float, walls: list, params: "FusedParams",
                  fr: tuple, pts: tuple) -> bool:
    """Whether the wall a ridge corner lies on goes on beyond it (``beyond_ratio`` > 0).

    On the line of any fitted wall through the candidate (within ``line_tol_m + line_tol_per_m
    r``), with positions along the line measured from the foot of the sensor's perpendicular on
    it: a first return farther out than the candidate by more than ``beyond_margin_m``, on the
    line within the same tolerance at its own range, confirmed by a neighbouring beam's first
    return also there, and at least ``beyond_ratio`` as strong above the noise floor as the
    candidate's own echo (its strongest first return within a beam and 6 bins).

    Why: seen from inside a tank, a concave corner is the *far end* of both its walls. A window
    recess, a fitting or the fading end of a smooth wall's echo arc has more of the same wall
    beyond it (the next window, the tank's corner at its end), and those echoes are as strong
    (windows are weaker dihedrals than the tank's corners). Beyond a real corner, the only
    returns on its wall's line are the ghosts a smooth neighbouring wall mirrors (the image of a
    wall in a perpendicular wall is its own continuation), weaker than the corner's echo. The
    margin keeps the corner's own echo, smeared along the line by the beam width, from vetoing
    it."""
    col_fr = fr[0]
    ok, X, Y, rng, strength = pts
    H = scan.n_beams
    full = is_full_turn(scan.bearings)
    i0 = int(round(row))
    near = [(i0 + d) % H if full else i0 + d for d in (-1, 0, 1)]
    near = [i for i in near if 0 <= i < H and ok[i] and abs(col_fr[i] - col) <= 6]
    own = max((float(strength[i]) for i in near), default=0.0)
    if own <= 0:
        return False
    px, py, r = _line_col_xy(scan, row, col)
    tol = params.line_tol_m + params.line_tol_per_m * r
    cand = ok & (strength >= params.beyond_ratio * own)
    if not cand.any():
        return False
    tolj = params.line_tol_m + params.line_tol_per_m * rng
    for x0, y0, ux, uy in _lines_through(walls, px, py, tol):
        tf = -x0 * ux - y0 * uy                          # the sensor's foot on the line
        tc = (px - x0) * ux + (py - y0) * uy - tf
        sgn = 1.0 if tc >= 0 else -1.0
        t = ((X - x0) * ux + (Y - y0) * uy - tf) * sgn
        on = ok & (np.abs(-(X - x0) * uy + (Y - y0) * ux) <= tolj) & (t > abs(tc) + params.beyond_margin_m)
        if not (on & cand).any():
            continue
        if full:
            nb = np.roll(on, 1) | np.roll(on, -1)
        else:
            nb = np.zeros(H, bool)
            nb[1:] |= on[:-1]
            nb[:-1] |= on[1:]
        if (on & nb & cand).any():
            return True
    return False


#: the competitors by name (as ``segment evaluate`` reports them and ``segment run --method`` takes them)
COMPETITORS = {
    "docA-walls": lambda scan: doc_a_detect(scan),
    "CFAR": lambda scan: cfar_detect(scan),
    "ridge (ours)": lambda scan: ridge_detect(scan),
    "walls-snap (ours)": lambda scan: walls_snap_detect(scan),
    "fused (ours)": lambda scan: fused_detect(scan),
}
_ALIASES = {"doca": "docA-walls", "doc-a": "docA-walls", "doca-walls": "docA-walls", "walls": "docA-walls",
            "cfar": "CFAR", "ridge": "ridge (ours)", "walls-snap": "walls-snap (ours)", "snap": "walls-snap (ours)",
            "fused": "fused (ours)"}


def competitor_name(name: str) -> Optional[str]:
    """The competitor a user's name means (``ridge``, ``fused``, ``docA-walls``, ...), or None."""
    n = name.strip()
    if n in COMPETITORS:
        return n
    return _ALIASES.get(n.lower().replace(" (ours)", ""))


def method_runner(name: str, op_params: OperatorParams = OperatorParams(),
                  cl_params: ClusterParams = ClusterParams()):
    """``(run, combination)`` for a method name: a competitor's detector, or a combination's
    (``combination`` None for competitors). ``run(scan)`` gives ``(clusters, binary_matrix)``
    (the matrix None for competitors). Raises ``ValueError`` for an unknown name."""
    from .combinations import parse_combination
    from .operators import needed_masks

    comp = competitor_name(name)
    if comp is not None:
        fn = COMPETITORS[comp]
        return (lambda scan: (fn(scan), None)), None
    combo = parse_combination(name)

    def run(scan: PolarImage):
        masks = needed_masks(scan.intensities, combo.operators, op_params)
        mask = apply_combination(masks, combo)
        return clusters(mask, cl_params, full_turn=is_full_turn(scan.bearings)), mask
    return run, combo
