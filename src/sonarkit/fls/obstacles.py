"""Obstacles: the pixels no model explains, clustered by proximity (document E, Sec. II: "Remaining
pixels that were not well described were grouped by proximity to see if they were large enough to
pose a collision hazard").

The clustering runs in the polar frame (rows = beams, columns = range bins), where a dilation by
``link_px`` joins cells closer than that, and each cluster's size is measured in square metres from
the cells' true areas (``r * d_bearing * d_range``), so no Cartesian image is needed.

Beyond the document, each obstacle gets:

* ``range_m``: its nearest range (the leading edge a vehicle must avoid) and ``bearing_deg`` its
  mean bearing; ``area_m2`` its echo's area, ``size_m`` the larger of its extents across and along
  the range;
* ``height_m``: the height above the fitted ground from the shadow it casts (flat bed, straight
  rays): a sonar at altitude ``h`` sees the bed behind an object of height ``H`` whose far edge is at
  range ``r`` again only from ``r + L`` on, with ``H = h L / (r + L)``. The altitude comes from the
  fitted ground's onset range and the sonar's tilt (``h = r_onset sin(tilt + beam / 2)``). Without
  a visible shadow (the bed behind is not ensonified, or the object stands in mid-water) the height
  is unknown (NaN), as the document explains in Sec. I.D.
"""

from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..core.jit import njit

__all__ = ["ObstacleParams", "LocalParams", "LocalLevel", "find_obstacles", "shadow_rescue", "local_level", "coarse_level",
           "peak_threshold", "altitude_from_onset", "fan_area_m2", "min_area_m2"]


@dataclass(frozen=True)
class ObstacleParams:
    """Ours except where noted (document E is silent on the clustering's parameters).

    link_px: polar cells closer than this (along the range and across beams) join one obstacle
        (the proximity grouping; in cells, so that it holds for a 90 m BlueView and a 5 m ARIS alike).
    min_area_m2: smaller clusters are no hazard (0: the cell count and the fan's share decide).
    evidence: the unit of a cluster's evidence (ours, issue 9): ``"range"`` (the default since
        the eleventh session of 2026-12-24) the summed excess of its cells over their
        surroundings' level times the cells' areas, over the frame's dynamic range (its 99.9th
        percentile less its median, :class:`LocalLevel` ``dynamic_range``), in m2: the area
        the echo would cover at the frame's full range of echo levels. A gain or an offset on the
        frame leaves it as it is. ``"sigma"`` (the rule before): the area times the mean contrast
        in local sigmas (``min_evidence_m2``). Measured in sigmas, a faint speck where the
        surroundings are quiet (their spread small) weighs as much as a bright object in a
        textured part of the frame; on the ARIS water-tank frames the clusters outside every
        annotated box were as many sigmas over their surroundings as those in a box (median 5.2
        against 5.2) but dimmer (median level 129 against 155 on the frames' 8-bit scale), and
        the range evidence ranks in-box clusters over the others better (area under the ROC
        curve 0.77 against 0.71 for the sigma evidence, over the 7,304 clusters of the 1,868
        frames that pass the peak rule with a sigma evidence of 0.05 or more; 0.76 against 0.71
        over all 38,782 clusters of ``min_cells`` or more). Without a dynamic range (a ``level``
        not from :func:`local_level`, or a frame flat to its 99.9th percentile) the sigma rule
        applies.
    min_range_evidence_m2: (``evidence`` "range"; 0: off) clusters of less range evidence are
        dropped. 0.01, chosen on half the ARIS frames (the blocks of 100 frames 0-99, 200-299,
        ...: 968 frames): with ``strong_evidence_fraction``, every floor from 0.009 to 0.0105
        finds at least 80 % of the boxes there at under one obstacle outside the boxes a frame,
        and 0.01 leaves the larger margin to the outside count (it varies more between halves):
        81.9 % of 2,021 boxes at 0.85 outside a box a frame there, 81.7 % of 1,861 at 0.92 on the
        other 900 frames (the sigma floor: 78.7 / 77.8 % at 0.92 / 0.99). On the simulated
        90 m BlueView frames (seeds 62 / 63) it keeps every cluster the fan's share keeps: the
        figures are those of the sigma floor, detection for detection; on the second simulator's
        100 frames 1,278 detections instead of 1,495 at the same recall.
    sigma_evidence_fraction: (``evidence`` "range"; 0: off) a cluster under
        ``min_range_evidence_m2`` stays when its sigma evidence (``min_evidence_m2``'s measure)
        reaches this share of the fan's area (:func:`fan_area_m2`; e.g. 5 sigmas over 1 % of
        the fan): a large echo far over quiet surroundings but faint against the frame's
        brightest, as the ropes and poles in dark water beside a bright tank wall of the shipped
        Gemini frame (0.35-1.16 sigma m2 against 0.21 on its 120 degree, 2 m fan; range evidence
        0.002-0.009). 0.05: 0.22-0.31 sigma m2 on the ARIS frames, where any fixed floor from
        0.15 to 0.4 gives 81.8-81.9 % of the boxes at 0.88-0.89 outside a frame; on the 40-90 m
        fans of the simulators (1,300-6,700 m2) no cluster reaches it, where a fixed 0.3 sigma m2 kept
        back most of the false echoes the range floor drops on the second simulator (100
        frames, seeds 1 / 2: 1,455 / 1,508 detections against 1,278 / 1,337).
    strong_evidence_fraction: (``evidence`` "range"; 0: off) a cluster of at least
        ``min_cells`` whose range evidence reaches this share of the fan's area is an obstacle
        whatever its peak (the floors above still apply): an extended echo (a wall along the
        range, a tyre seen close, a chain) that the local window follows stands only a few
        sigmas over it, but its summed echo is large. 0.002: 0.009-0.012 m2 on the ARIS frames'
        24-30 degree fans to 5 m (4.5-6.2 m2; so on the narrower fans the 0.01 m2 floor binds
        first), about 13 m2 on a 95 degree, 90 m BlueView one, where it changes no detection of
        the simulated seeds 62 / 63. On the ARIS frames' chosen half, with the floor at 0.009,
        from 81.6 to 84.5 % of the boxes at 0.93 -> 0.95 outside a frame (other half 81.0 ->
        83.6 % at 1.01 -> 1.04): walls most.
    min_evidence_m2: (``evidence`` "sigma", and "range" on a frame without a dynamic range; ours,
        issue 9; 0: off) clusters whose area times their mean contrast (local sigmas) is under
        this are dropped, in sigma m2: the echo's evidence summed over its
        extent, so that a bright small object and a faint large one stay, and a faint speck goes.
        It needs a measured contrast (``find_obstacles`` given ``smoothed`` and a ``level``, as
        the chain gives them; with a ``background`` only, the contrast is in that model's
        per-bearing sigmas); without one only the fan's share and ``min_pixels`` apply. The
        shadow rescue's faint clusters are judged by their shadow and not by it.
        0.09 (e.g. 0.02 m2 at 4.5 sigmas), chosen on the ARIS water-tank frames (issue 9: every
        20th of the data set's 1,868 annotated frames, 94 frames; held out: the 93 frames 10 on,
        and the whole set), where the objects sought are bottles, cans and tyres 0.1-0.5 m across
        and the tank's own fittings and specks of its floor are not annotated. Against an area
        floor alone, 3-8 points more boxes found at 0.07-0.08 more obstacles outside a box a
        frame (a tyre's lit rim at near range is small, 0.017 m2, but bright, up to 7.6 sigmas):
        0.09 found 84.8 / 78.8 % (chosen / held out) at 0.90 / 1.00 obstacles outside a box a
        frame, an area floor of 0.02 m2 81.8 / 70.7 % at 0.83 / 0.92. On a 90 m BlueView the
        fan's share (below, 0.23 m2, at 2.5 sigmas or more) keeps every cluster over it, so the
        simulated figures do not move. The ARIS frames' areas rest on their sidecar's assumed 5 m
        range.
    min_area_fraction: (ours) nor are clusters smaller than this share of the fan's area (3.5e-5:
        0.23 m2 of a 95 degree, 90 m fan, 2.3 cm2 of a 30 degree, 5 m one): a sonar's range is set
        to the scale of what is sought. On the second simulator (:mod:`sonarkit.sim.seabed`, 40
        frames) it raised the precision from 4.9 % to 17.4 % at the same recall of boxes of 1 m or
        more (72.8 %); on our own seeds 40 / 41, 9.8 -> 11.7 % and 10.3 -> 11.2 % at 0.6 / 0.9 points
        less recall (kelp fragments); the ARIS frames keep theirs (6/6 boxes, 2.00 outside a frame), the
        Oculus and Gemini frames 73 of their 81.
    min_pixels: clusters of fewer polar cells than this are noise (the smoothed background's
        3-sigma tail leaves specks of a few to a dozen cells).
    min_contrast_sigma: with a background model given, a cluster whose cells are on average fewer
        than this many background sigmas above their bearing's mean is dropped (0: keep all).
    open_px: a morphological opening of the unexplained mask first (speckle removal), in pixels.
    tilt_deg: the sonar's down tilt plus the vehicle's usual pitch (document E, Sec. II.C: 5 + 1).
    vertical_beam_deg: the vertical beam width (document E, Table II: 15).
    shadow_fraction: a shadow cell is darker than this share of the ground's level on its bearing.
    max_shadow_bins: the longest shadow measured, in range bins (a longer one runs out of the
        measurement and gives no height).
    rescue_k: the shadow cue (issue 9; 0: off): a faint cluster, of cells only ``rescue_k`` local
        sigmas above their surroundings (and at least ``rescue_min_pixels`` of them, unopened), is an
        obstacle when the ground right behind it is dark: the median over its bearings of the mean
        of the ``probe_bins`` range bins behind its far edge, over the surroundings' level there, is
        below the ``probe_quantile`` quantile of the same ratio over the fitted ground's cells (the
        ground's own texture sets the cut, frame by frame; without a fitted ground the cue is off).
        Off by default: at ``rescue_k`` 2 it raised the recall of obstacles >= 1 m on the simulated
        seeds 2/3/4 from 36.0/41.6/66.4 % to 39.4/42.9/67.4 % at an equal or better precision, but
        costs ~4 ms a frame, over the 25 ms budget (issue 9).
    detector: ``"old"``: cells ``LocalParams.k_sigma`` local sigmas over their
        surroundings, opened, clustered, at least ``min_pixels`` cells. ``"evidence"`` (the default,
        :func:`significant_clusters`): candidates at ``k_low`` sigmas with no opening (thin walls
        survive), and a cluster of at least ``min_cells`` is an obstacle when its peak reaches
        the frame's peak threshold (``k_peak`` or lower, see ``peak_false``), or ``k_peak_shadow``
        with a shadow behind it (of the cells from ``shadow_gap`` bins past its far edge over
        ``shadow_probe`` of the range, inside the fitted
        ground, at least ``shadow_share`` darker than the level less ``shadow_dark_k`` sigmas, and
        at least ``shadow_min_probe`` such cells), or, with the range evidence, whatever its peak
        when its summed echo is large (``strong_evidence_fraction``); then the evidence floors
        (``evidence``). The ``"old"`` detector keeps the sigma evidence and the bearing's spread
        floor its figures were measured with. On the simulated seeds it doubles the precision
        and cuts the ARIS frames' obstacles outside the boxes from 6.0 to 2.0 a frame, at about the
        same recall, at about 2 ms a frame more than ``"old"``; the default since the chain was
        made faster (issue 9: the same results, within the 25 ms budget with it).
    k_peak_min, peak_false, peak_tail_from, peak_tail_min: the frame's own peak threshold (ours,
        issue 9; :func:`peak_threshold`; ``peak_false`` 0: the fixed ``k_peak``): the peaks of the frame's
        noise clusters over ``peak_tail_from`` sigmas, fitted as an exponential tail, set the
        threshold where ``peak_false`` noise clusters a frame are expected over it, between
        ``k_peak_min`` and ``k_peak`` (lowered where the speckle is well behaved, never raised; with
        fewer than ``peak_tail_min`` (5) such clusters, no tail to fit, the fixed ``k_peak``). On
        held-out simulated seeds 62 / 63 it alone raised the recall of obstacles of 1 m or more from
        61.1 / 46.4 % to 62.8 / 48.4 % at 10.4 -> 10.7 % and 19.8 -> 20.3 % precision (with the
        profiled floor of :class:`LocalParams`: 64.9 / 52.3 % at 10.6 / 19.7 %).
    ring_share, ring_max_m, ring_min_fov_deg: the evidence detector's ring rule (ours, issue 9;
        :func:`ring_columns`; ``ring_share`` 0: off): range bins where ``ring_share`` of the
        bearings stand out, in a run thinner than ``ring_max_m``, at one range, on a sonar of at
        least ``ring_min_fov_deg`` with a fitted ground, hold no obstacle candidate.
    grow_coarse: whole objects (ours, issue 9; 0: off, else the coarse scale, e.g. 3): the
        evidence detector's obstacles grown over the linked cells that stand out at a coarser
        scale (:func:`coarse_level`; ``sonarkit fls classify --whole-objects``). An object wider
        than the local window (a chain, a wall) is its own surroundings there and only its rim is
        found; grown, its extent is the object's. On the three ARIS frames the union of the
        obstacles touching each annotated box matched it with a mean IoU of 0.65 instead of 0.52
        (the wall of frame 1001 0.27 -> 0.92), with the same boxes hit and the same obstacles
        outside them; on the simulated seeds 24 / 26 recall and precision were unchanged (one
        frame in 18 grows). Off by default: it costs about 4 ms a 1024 x 461 frame (the budget
        is 25 ms), 3 ms an ARIS frame. Since the two-scale detection (``detect_coarse``, the
        default) finds wide objects whole, growing at a scale no coarser than it adds nothing
        and is skipped (``sonarkit fls classify --whole-objects`` now only says so); a coarser
        ``grow_coarse`` still grows.
    detect_coarse: the evidence detector's cells measured against two scales (ours, issue 9; 0
        or 1: the fine scale alone): the lower of the fine and the ``detect_coarse`` times coarser
        surroundings (:func:`coarse_level`), the fitted ground keeping the fine one (its far
        texture is not the nearer water's). A wide object (a tank wall, a chain, a tyre seen
        close) is its own surroundings in the fine window, which then finds only its rim or
        nothing; the coarse window sees past it. On the ARIS frames (every 20th of the set, the
        background estimated from each frame) it raised the boxes found from 80.3 to 94.4 % (walls
        38 -> 56 of 56), and with the evidence floor (``min_evidence_m2``) from 51.5 to 84.8 % at
        0.65 -> 0.90 obstacles outside a box a frame. On the simulated seeds 60-63 the recall
        moves by -0.9 to 0 points (the ground keeps the fine level), on the 256-beam, 60 degree,
        40 m set (the model's background does not apply there) +11 points.
    """

    link_px: int = 3
    min_area_m2: float = 0.0
    min_evidence_m2: float = 0.09
    evidence: str = "range"
    min_range_evidence_m2: float = 0.01
    sigma_evidence_fraction: float = 0.05
    strong_evidence_fraction: float = 0.002
    min_area_fraction: float = 3.5e-5
    min_pixels: int = 30
    min_contrast_sigma: float = 0.0
    open_px: int = 1
    tilt_deg: float = 6.0
    vertical_beam_deg: float = 15.0
    shadow_fraction: float = 0.5
    max_shadow_bins: int = 160
    rescue_k: float = 0.0
    rescue_min_pixels: int = 10
    probe_bins: int = 10
    probe_quantile: float = 0.1
    detector: str = "evidence"
    min_cells: int = 15
    k_low: float = 2.5
    k_peak: float = 6.0
    k_peak_min: float = 4.5
    peak_false: float = 0.5
    peak_tail_from: float = 3.5
    peak_tail_min: int = 5
    k_peak_shadow: float = 4.0
    shadow_probe: float = 0.05
    shadow_gap: int = 2
    shadow_dark_k: float = 1.5
    shadow_share: float = 0.1
    shadow_min_probe: int = 6
    ring_share: float = 0.3
    ring_max_m: float = 3.0
    ring_min_fov_deg: float = 60.0
    grow_coarse: int = 0
    detect_coarse: int = 3

    def __post_init__(self):
        if self.link_px < 0 or self.min_area_m2 < 0 or self.min_pixels < 1 or self.open_px < 0 \
                or not self.min_evidence_m2 >= 0:
            raise ValueError("ObstacleParams: link_px, min_area_m2, min_evidence_m2, open_px >= 0 and min_pixels >= 1")
        if not self.peak_false >= 0:
            raise ValueError("ObstacleParams: peak_false must be >= 0 (0: the fixed k_peak)")
        if self.evidence not in ("range", "sigma"):
            raise ValueError(f"ObstacleParams.evidence must be 'range' or 'sigma', not {self.evidence!r}")
        if not (self.min_range_evidence_m2 >= 0 and self.sigma_evidence_fraction >= 0
                and self.strong_evidence_fraction >= 0):
            raise ValueError("ObstacleParams: min_range_evidence_m2, sigma_evidence_fraction and "
                             "strong_evidence_fraction must be >= 0")
        if self.detect_coarse < 0 or self.grow_coarse < 0:
            raise ValueError("ObstacleParams: detect_coarse and grow_coarse must be >= 0 (0 or 1: off)")


@dataclass(frozen=True)
class LocalParams:
    """The local surroundings an object must stand out from (ours, beyond document E).

    block: (beams, bins): the surroundings are measured on every ``block``-th cell (a cheap,
        harmless decimation: the smoothed frame is correlated over 5 x 5 cells already, and
        single cells keep the frame's own spread, which block means would shrink).
    window: the median window in decimated cells (square, odd; default 11: 22 beams by 88 range
        bins, about a fifth of the range), larger than a compact object so that its median is the
        surroundings' level (the ground's at that bearing and range, or the background's) and
        not the object's. Measured on the frame itself, it holds whatever the gain of the frame
        and whether the ground fit is good or poor.
    k_sigma: a cell stands out when it exceeds its surroundings' level by this many of their
        robust sigmas (the median absolute deviation in the same window x 1.4826, floored at the
        background's sigma on the bearing).
    range_profile: the level is at least the ``profile_q`` quantile over the frame's bearings (every
        ``block[0]``-th, inside the fan) at the cell's range bin (full range resolution): what most
        bearings show at one range is the sonar's, not an object's (a near-field ring-down, the side
        lobes' nadir ring at the altitude's range, a time-varied gain's error), while an object holds
        a minority of the bearings at its range; a window sees such an arc, thin along the range, as
        brighter than its surroundings. ``profile_q`` 0.1: an arc on nine tenths of the bearings. Off by default: on the
        simulated sets it removed the nadir ring on seed 2 but not on seeds 3 and 4 (see issue 9).
    floor: the background's spread that floors ``S`` (ours, issue 9): ``"profiled"`` (the
        default) the smaller of the bearing's sigma and, where the model carries a range profile
        for the frame's bins, its spread at the cell's range (``sigma_p p(r)``); ``"bearing"`` the
        bearing's sigma (the rule before): that is the spread over every range of the bearing,
        which the background's change along the range widens (on a simulated Shell Island frame 8.0
        against 3.6 at the object's range, so an echo 10 local sigmas over its surroundings scored
        5.7 and was dropped). On held-out simulated seeds 62 / 63 it alone raised the recall of
        obstacles of 1 m or more from 61.1 / 46.4 % to 64.2 / 50.7 % at 10.4 -> 10.5 % and
        19.8 -> 19.2 % precision. A frame's own background (:func:`fit_background_robust`) carries
        a water profile whose spread on the bed is larger than the bearing's, so on the bed the
        bearing's sigma stays the floor, and only the near range, where that profile is under
        one, gets the lower floor (the profile alone, without the smaller of the two, cost the
        second simulator 9 of its 188 obstacles). The evidence detector's: the ``"old"`` detector
        and its shadow rescue keep the bearing's sigma, as their figures were measured.
    """

    block: tuple = (2, 8)
    window: int = 11
    k_sigma: float = 3.0
    range_profile: bool = False
    profile_q: float = 0.1
    floor: str = "profiled"

    def __post_init__(self):
        if self.floor not in ("profiled", "bearing"):
            raise ValueError(f"LocalParams.floor must be 'profiled' or 'bearing', not {self.floor!r}")


def local_level(smoothed: np.ndarray, background=None, params: LocalParams = LocalParams()):
    """The level ``L`` and robust spread ``S`` of every cell's surroundings (a
    :class:`LocalLevel`): the cells decimated by ``block``, quantised to 8 bits between their 0.5 and
    99.5 percentiles, a ``window`` median and the median absolute deviation from it, upsampled by
    repetition. ``background`` floors ``S``: its per-bearing ``sigma``, or with ``params.floor``
    ``"profiled"`` and a range profile for the frame's bins the smaller of that and the profiled
    spread at the cell's range (:class:`LocalParams`)."""
    nb, nr = smoothed.shape
    bb = max(1, min(int(params.block[0]), nb))
    br = max(1, min(int(params.block[1]), nr))
    d = np.ascontiguousarray(smoothed[bb // 2::bb, br // 2::br], dtype=np.float32)
    n1, n2 = d.shape
    flat = d.ravel()
    n = flat.size
    ks = [int(0.005 * (n - 1)), int(0.995 * (n - 1))]
    lo, hi = _order_stats(flat, ks)
    # the dynamic range over the cells with data (0 is "no data": outside a fan's picture)
    seen = flat[flat > 0]
    med, top = _order_stats(seen, [int(0.5 * (len(seen) - 1)), int(0.999 * (len(seen) - 1))]) \
        if len(seen) >= 2 else (math.nan, math.nan)
    hi = max(hi, lo + 1e-6)
    scale = 255.0 / (hi - float(lo))
    q = np.clip((d - np.float32(lo)) * np.float32(scale) + 0.5, 0, 255).astype(np.uint8)
    k = int(params.window) | 1
    k = min(k, (min(n1, n2) - 1) | 1)
    if k >= 3:
        lq, sq = _median_mad(q, k)
    else:
        lq, sq = q, np.zeros_like(q)
    lv, sv = _level_spread(lq, sq, float(lo), scale, background, bb, br, nr, params.floor)
    prof = None
    if params.range_profile and nb >= 3:
        prof = _column_quantile(np.ascontiguousarray(smoothed, dtype=np.float32), bb, float(params.profile_q))
    dyn = top - med if np.isfinite(top - med) and top > med else math.nan
    return LocalLevel(lv, sv, bb, br, (nb, nr), prof, _quant=(q, lq, sq, float(lo), float(scale), k),
                      floor=params.floor, dynamic_range=dyn)


def _order_stats(flat: np.ndarray, ks: list) -> tuple:
    """The ``ks``-th smallest values of ``flat`` (float32), as floats: one histogram pass when
    they are all finite (the same values as ``np.partition``'s), else ``np.partition``."""
    if len(flat) >= 2 and np.isfinite(flat).all():
        from .background import order_stats
        return tuple(float(x) for x in order_stats(flat, np.array(ks, np.int64)))
    part = np.partition(flat, ks)
    return tuple(float(part[k]) for k in ks)


def _median_mad(q: np.ndarray, k: int):
    """The ``k`` x ``k`` median of the uint8 grid ``q`` and the same window's median absolute
    deviation from it (both uint8)."""
    import cv2

    lq = _median_blur(q, k)
    return lq, _median_blur(cv2.absdiff(q, lq), k)


def _level_spread(lq, sq, lo: float, scale: float, background, bb: int, br: int = 1, nr: int = 0,
                  floor: str = "profiled"):
    """The quantised median and MAD grids back in the frame's units: the level, and the robust
    spread (MAD x 1.4826, at least half a quantisation step) floored at the background's sigma on
    each decimated cell (every ``bb``-th bearing, every ``br``-th of the frame's ``nr`` range bins).
    ``floor`` ``"profiled"``: where the model carries a range profile for ``nr`` bins, the smaller
    of the bearing's sigma and the profiled spread at the cell's bearing and range (``sigma_p
    p(r)``), else the bearing's sigma; ``"bearing"``: the bearing's sigma always (its spread over
    every range, which a range profile widens)."""
    lv = lq.astype(np.float32) / np.float32(scale) + np.float32(lo)
    sv = np.maximum(sq.astype(np.float32), 0.5) * np.float32(1.4826 / scale)
    if background is not None:
        prof = sig_p = None
        if floor == "profiled" and nr > 0 and hasattr(background, "test_arrays"):
            prof, _, sig_p = background.test_arrays(nr)
        fl = np.asarray(background.sigma, np.float32)[bb // 2::bb][:lv.shape[0], None]
        if prof is not None:
            fp = np.asarray(sig_p, np.float32)[bb // 2::bb][:lv.shape[0], None] * prof[br // 2::br][None, :lv.shape[1]]
            fl = np.fmin(fl, fp)                # (a NaN in the profile leaves the bearing's sigma)
        np.maximum(sv, fl, out=sv)
    return lv, sv


def coarse_level(level: "LocalLevel", background=None, coarse: int = 3, keep=None) -> "LocalLevel":
    """The surroundings at a second, coarser scale (ours, issue 9): the same median window on
    every ``coarse``-th cell of :func:`local_level`'s decimated grid (``coarse`` times wider and
    longer), and per cell the lower of the two levels (where the coarse one is lower, with the
    smaller of the two spreads). An object wider
    than the fine window (a chain, a wall, a large hull) is its own surroundings at the fine scale,
    whose level then follows it and leaves only its rim standing out; the coarse window still sees
    past it. ``keep`` (a boolean polar mask, e.g. the fitted ground) keeps the fine level on its
    cells: the bed's far texture is not the nearer water's. Returns a new :class:`LocalLevel`
    (``level`` itself when the grid is too small for the coarse window)."""
    if level._quant is None:
        raise ValueError("coarse_level needs local_level's own answer (a LocalLevel with its quantised grid)")
    q, lq, sq, lo, scale, k = level._quant
    n1, n2 = q.shape
    c = int(coarse)
    if c <= 1 or min(n1, n2) < 3 * c:
        return level
    qc = np.ascontiguousarray(q[c // 2::c, c // 2::c])
    kc = min(k, (min(qc.shape) - 1) | 1)
    if kc < 3:
        return level
    lc, sc = _median_mad(qc, kc)

    def up(a):
        # each coarse cell repeated c x c times, the last row and column carried to the grid's edge
        ri = np.minimum(np.arange(n1) // c, a.shape[0] - 1)
        ci = np.minimum(np.arange(n2) // c, a.shape[1] - 1)
        return a[ri][:, ci]

    lc, sc = up(lc), up(sc)
    lower = lc < lq
    if keep is not None:
        lower &= ~np.asarray(keep, bool)[level.bb // 2::level.bb, level.br // 2::level.br][:n1, :n2]
    lv, sv = _level_spread(np.where(lower, lc, lq), np.where(lower, np.minimum(sc, sq), sq), lo, scale,
                           background, level.bb, level.br, level.shape[1], level.floor)
    return LocalLevel(lv, sv, level.bb, level.br, level.shape, level.profile, floor=level.floor,
                      dynamic_range=level.dynamic_range)


@dataclass
class LocalLevel:
    """:func:`local_level`'s answer on the decimated grid: ``level`` and ``spread`` of cell
    ``(b, r)`` are those of ``(b // block[0], r // block[1])`` (clipped to the grid).
    ``dynamic_range``: the frame's 99.9th percentile less its median (on the same decimated cells
    that hold data, over 0; NaN when unknown), the unit of the range evidence
    (:class:`ObstacleParams` ``evidence``)."""

    level: np.ndarray
    spread: np.ndarray
    bb: int
    br: int
    shape: tuple
    profile: Optional[np.ndarray] = None
    _quant: Optional[tuple] = field(default=None, repr=False, compare=False)
    floor: str = "profiled"
    dynamic_range: float = math.nan

    def _prof(self):
        return _EMPTY1F if self.profile is None else self.profile

    def at(self, rows, cols):
        """``(level, spread)`` at the polar cells ``rows``, ``cols``."""
        i = np.minimum(np.asarray(rows) // self.bb, self.level.shape[0] - 1)
        j = np.minimum(np.asarray(cols) // self.br, self.level.shape[1] - 1)
        lv = self.level[i, j]
        if self.profile is not None:
            lv = np.maximum(lv, self.profile[np.asarray(cols)])
        return lv, self.spread[i, j]

    def exceeds(self, image: np.ndarray, k: float, where: Optional[np.ndarray] = None) -> np.ndarray:
        """``image > self.threshold(k)`` (and ``where``, a boolean mask of the same shape), in one
        pass without the full-size threshold image."""
        img = np.ascontiguousarray(image, dtype=np.float32)
        if img.shape != tuple(self.shape):
            raise ValueError("LocalLevel.exceeds: the image must have the frame's shape")
        w = np.ones((1, 1), np.bool_) if where is None else np.ascontiguousarray(where, dtype=np.bool_)
        t = (self.level + np.float32(k) * self.spread).astype(np.float32)
        return _exceeds(img, t, self.spread, np.float32(k), self._prof(), int(self.bb), int(self.br), w,
                        where is not None)

    def threshold(self, k: float) -> np.ndarray:
        """``level + k spread`` on the full polar grid (one nearest-neighbour upsampling)."""
        import cv2

        nb, nr = self.shape
        t = (self.level + np.float32(k) * self.spread).astype(np.float32)
        n1, n2 = t.shape
        full = cv2.resize(t, (n2 * self.br, n1 * self.bb), interpolation=cv2.INTER_NEAREST)
        if full.shape != (nb, nr):
            full = np.pad(full, ((0, max(nb - full.shape[0], 0)), (0, max(nr - full.shape[1], 0))), mode="edge")[:nb, :nr]
        if self.profile is not None:
            lv = cv2.resize(self.level.astype(np.float32), (n2 * self.br, n1 * self.bb), interpolation=cv2.INTER_NEAREST)
            sp = cv2.resize(self.spread.astype(np.float32), (n2 * self.br, n1 * self.bb), interpolation=cv2.INTER_NEAREST)
            if lv.shape != (nb, nr):
                pad = ((0, max(nb - lv.shape[0], 0)), (0, max(nr - lv.shape[1], 0)))
                lv = np.pad(lv, pad, mode="edge")[:nb, :nr]
                sp = np.pad(sp, pad, mode="edge")[:nb, :nr]
            full = (np.maximum(lv, self.profile[None, :]) + np.float32(k) * sp).astype(np.float32)
        return full



@njit(cache=True)
def _column_quantile(s, step, qf):
    """Per range bin (column) of ``s``, the ``qf`` quantile of its non-zero cells on every
    ``step``-th row, to 1/1024 of the column's span (0 where none)."""
    nb, nr = s.shape
    out = np.zeros(nr, np.float32)
    nh = 1024
    h = np.zeros(nh, np.int64)
    for j in range(nr):
        lo = np.inf
        hi = -np.inf
        c = 0
        for i in range(step // 2, nb, step):
            v = s[i, j]
            if v > 0:
                c += 1
                lo = min(lo, v)
                hi = max(hi, v)
        if c == 0:
            continue
        sc = (nh - 1) / max(hi - lo, 1e-9)
        h[:] = 0
        for i in range(step // 2, nb, step):
            v = s[i, j]
            if v > 0:
                h[int((v - lo) * sc)] += 1
        t = max(int(qf * c + 0.5), 1)
        a = 0
        for k in range(nh):
            a += h[k]
            if a >= t:
                out[j] = lo + k / sc
                break
    return out


_EMPTY1 = np.zeros(0, np.float64)
_EMPTY1F = np.zeros(0, np.float32)
_EMPTY2 = np.zeros((0, 0), np.float32)


@njit(cache=True)
def _component_sums(m, lab, n, cell_area, mode, sm, lv, sv, bb, br, mu, sg):
    """Per component of ``lab`` (over the cells where ``m``): the cell count, the summed
    ``cell_area`` of the cells' columns, the summed contrast ``z`` (mode 1: against the local
    level ``lv``, ``sv`` on the grid decimated by ``bb`` x ``br``; mode 2: against the bearing's
    ``mu``, ``sg``; 0: none) and, in mode 1, the summed excess over ``lv`` times ``cell_area``
    (the range evidence before its division by the frame's dynamic range), in row-major order."""
    nb, nr = m.shape
    count = np.zeros(n, np.int64)
    area = np.zeros(n, np.float64)
    zsum = np.zeros(n, np.float64)
    xsum = np.zeros(n, np.float64)
    if mode == 1:
        li, lj = lv.shape
    else:
        li, lj = 1, 1
    for i in range(nb):
        ii = min(i // bb, li - 1)
        for j in range(nr):
            if m[i, j]:
                k = lab[i, j]
                count[k] += 1
                area[k] += cell_area[j]
                if mode == 1:
                    jj = min(j // br, lj - 1)
                    d = sm[i, j] - lv[ii, jj]
                    zsum[k] += d / sv[ii, jj]
                    xsum[k] += d * cell_area[j]
                elif mode == 2:
                    zsum[k] += (sm[i, j] - mu[i]) / sg[i]
    return count, area, zsum, xsum


@njit(cache=True)
def _gather_kept(m, lab, keep, count):
    """The cells (rows, cols) of the kept components grouped by component (row-major within
    one): component ``k``'s are ``[starts[k], starts[k + 1])``; and the int32 label image, ``q + 1``
    on the cells of the ``q``-th kept component."""
    nb, nr = m.shape
    n = len(keep)
    starts = np.zeros(n + 1, np.int64)
    idx = np.zeros(n, np.int32)
    q = 0
    for k in range(n):
        starts[k + 1] = starts[k] + (count[k] if keep[k] else 0)
        if keep[k]:
            q += 1
            idx[k] = q
    tot = starts[n]
    rs = np.empty(tot, np.int64)
    cs = np.empty(tot, np.int64)
    pos = starts[:n].copy()
    final = np.zeros((nb, nr), np.int32)
    for i in range(nb):
        for j in range(nr):
            if m[i, j]:
                k = lab[i, j]
                if keep[k]:
                    p = pos[k]
                    rs[p] = i
                    cs[p] = j
                    pos[k] = p + 1
                    final[i, j] = idx[k]
    return rs, cs, starts, final


@njit(cache=True)
def _shadow_medians(smoothed, ground_mask, rs, cs, starts, kept, lvl_all, frac, K):
    """For each kept component ``kept[q]`` (its cells ``rs``, ``cs`` in ``[starts[k], starts[k + 1])``),
    the median of :func:`_shadow_ends` (NaN: no bearing measures a shadow)."""
    out = np.full(len(kept), np.nan)
    for q in range(len(kept)):
        k = kept[q]
        e = _shadow_ends(smoothed, ground_mask, rs[starts[k]:starts[k + 1]], cs[starts[k]:starts[k + 1]],
                         lvl_all, frac, K)
        if len(e):
            out[q] = np.median(e)
    return out


@njit(cache=True)
def _shadow_ends(smoothed, ground_mask, rr, cc, lvl_all, frac, K):
    """:func:`_shadow_height`'s per-bearing shadow lengths (bins) of the obstacle's cells ``rr``,
    ``cc`` (rows non-decreasing), those that measure one (``ok``)."""
    nb, nr = smoothed.shape
    n = len(rr)
    out = np.empty(n, np.int64)
    m = 0
    a = 0
    while a < n:
        b = rr[a]
        far = cc[a]
        e = a + 1
        while e < n and rr[e] == b:
            if cc[e] > far:
                far = cc[e]
            e += 1
        a = e
        lvl = lvl_all[b]
        if not np.isfinite(lvl):
            continue
        thr = frac * lvl
        on3 = False
        dark3 = False
        end = -1
        for t in range(K):
            c = far + 1 + t
            inside = c < nr
            cl = c if inside else nr - 1
            dark = inside and smoothed[b, cl] < thr
            if t < 3:
                if inside and ground_mask[b, cl]:
                    on3 = True
                if dark:
                    dark3 = True
            if not dark and end < 0:
                end = t
            if end >= 0 and t >= 2:
                break
        if on3 and dark3 and end >= 0 and far + 1 + end < nr:
            out[m] = end
            m += 1
    return out[:m]



@njit(cache=True)
def _exceeds(img, tt, sv, k, prof, bb, br, where, use_where):
    """``img > max(tt, profile + k spread)``, ``tt`` = level + k spread (the profile per column,
    empty: none)."""
    nb, nr = img.shape
    n1, n2 = tt.shape
    has_p = len(prof) == nr
    out = np.empty((nb, nr), np.bool_)
    trow = np.empty(nr, np.float32)
    last = -1
    for i in range(nb):
        ii = min(i // bb, n1 - 1)
        if ii != last:
            for j in range(nr):
                jj = min(j // br, n2 - 1)
                v = tt[ii, jj]
                if has_p:
                    w = np.float32(prof[j] + k * sv[ii, jj])
                    if w > v:
                        v = w
                trow[j] = v
            last = ii
        if use_where:
            for j in range(nr):
                out[i, j] = (img[i, j] > trow[j]) & where[i, j]
        else:
            for j in range(nr):
                out[i, j] = img[i, j] > trow[j]
    return out


def _median_blur(q: np.ndarray, k: int) -> np.ndarray:
    """``cv2.medianBlur(q, k)`` (uint8, odd ``k``, replicated border; the same values), faster on
    the small decimated grids: a running histogram sliding along the longer axis."""
    import cv2

    t = q.shape[0] > q.shape[1]
    a = np.ascontiguousarray(q.T) if t else np.ascontiguousarray(q)
    r = k // 2
    p = cv2.copyMakeBorder(a, r, r, r, r, cv2.BORDER_REPLICATE)
    out = _median_u8(p, k, a.shape[0], a.shape[1])
    return np.ascontiguousarray(out.T) if t else out


@njit(cache=True)
def _median_u8(p, k, n1, n2):
    """The ``k`` x ``k`` median of the (n1, n2) image whose border-padded copy is ``p`` (``k // 2``
    cells a side): Huang's running histogram along each row, the median tracked incrementally."""
    half = (k * k) // 2                      # the median is the (half + 1)-th smallest
    out = np.empty((n1, n2), np.uint8)
    h = np.zeros(256, np.int64)
    for i in range(n1):
        h[:] = 0
        for a in range(k):
            for b in range(k):
                h[p[i + a, b]] += 1
        # m: the median; lt: the count of values below it
        m = 0
        lt = 0
        while lt + h[m] <= half:
            lt += h[m]
            m += 1
        out[i, 0] = m
        for j in range(1, n2):
            jo = j - 1
            jn = j + k - 1
            for a in range(k):
                v = p[i + a, jo]
                h[v] -= 1
                lt -= v < m
                w = p[i + a, jn]
                h[w] += 1
                lt += w < m
            while lt > half:
                m -= 1
                lt -= h[m]
            while lt + h[m] <= half:
                lt += h[m]
                m += 1
            out[i, j] = m
    return out


@njit(cache=True)
def _behind_ratio(s, b, far, K, lv, bb, br):
    """The mean of ``s`` over the ``K`` bins behind ``(b, far)`` over the local level there (NaN
    when the probe leaves the frame)."""
    nr = s.shape[1]
    if far + 1 + K > nr:
        return np.nan
    a = 0.0
    for c in range(far + 1, far + 1 + K):
        a += s[b, c]
    li, lj = lv.shape
    L = lv[min(b // bb, li - 1), min(far // br, lj - 1)]
    return a / K / max(L, 1e-6)


@njit(cache=True)
def _ground_ratio_quantile(s, gmask, K, lv, bb, br, q):
    """The ``q`` quantile of :func:`_behind_ratio` over the fitted ground's cells (every
    ``4 bb``-th bearing, every ``br``-th bin; NaN with fewer than 100)."""
    nb, nr = s.shape
    si = 4 * bb
    sj = max(br, 1)
    vals = np.empty(((nb + si - 1) // si) * ((nr + sj - 1) // sj), np.float64)
    n = 0
    for i in range(bb // 2, nb, si):
        for j in range(0, nr, sj):
            if gmask[i, j]:
                v = _behind_ratio(s, i, j, K, lv, bb, br)
                if np.isfinite(v):
                    vals[n] = v
                    n += 1
    if n < 100:
        return np.nan
    return np.quantile(vals[:n], q)


@njit(cache=True)
def _cluster_behind_ratio(s, lab, fm, n, K, lv, bb, br):
    """Per label ``1..n`` of ``lab`` (on the cells where ``fm``, or all when ``fm`` is 1 x 1), the median over its bearings of :func:`_behind_ratio` at the
    bearing's far edge (NaN: none measured)."""
    nb, nr = lab.shape
    far = np.full(n + 1, -1, np.int64)
    stamp = np.full(n + 1, -1, np.int64)
    seen = np.empty(n + 1, np.int64)
    allc = fm.shape[0] == 1 and fm.shape[1] == 1 and (nb > 1 or nr > 1)
    tot = 0
    for i in range(nb):
        for j in range(nr):
            if lab[i, j] > 0 and (allc or fm[i, j]):
                tot += 1
    ks = np.empty(tot, np.int64)                # at most one value per labelled cell
    vs = np.empty(tot, np.float64)
    m = 0
    for i in range(nb):
        ns = 0
        for j in range(nr):
            k = lab[i, j]
            if k > 0 and (allc or fm[i, j]):
                if stamp[k] != i:
                    stamp[k] = i
                    seen[ns] = k
                    ns += 1
                far[k] = j
        for t in range(ns):
            k = seen[t]
            v = _behind_ratio(s, i, far[k], K, lv, bb, br)
            if np.isfinite(v):
                ks[m] = k
                vs[m] = v
                m += 1
    out = np.full(n, np.nan)
    if m == 0:
        return out
    order = np.argsort(ks[:m], kind="mergesort")
    kk = ks[:m][order]
    vv = vs[:m][order]
    a = 0
    while a < m:
        e = a + 1
        while e < m and kk[e] == kk[a]:
            e += 1
        out[kk[a] - 1] = np.median(vv[a:e])
        a = e
    return out


_ONES2 = np.ones((1, 1), np.uint8)


@njit(cache=True)
def _faint_stats(lab, fm, olab, n):
    """Per label of ``lab``, its count of ``fm`` cells and whether one of them is on ``olab``."""
    nb, nr = lab.shape
    count = np.zeros(n, np.int64)
    touch = np.zeros(n, np.bool_)
    for i in range(nb):
        for j in range(nr):
            if fm[i, j]:
                k = lab[i, j]
                count[k] += 1
                if olab[i, j] > 0:
                    touch[k] = True
    return count, touch


@njit(cache=True)
def _select(lab, fm, good):
    """The ``fm`` cells whose label is ``good``."""
    nb, nr = lab.shape
    out = np.zeros((nb, nr), np.uint8)
    for i in range(nb):
        for j in range(nr):
            if fm[i, j] and good[lab[i, j]]:
                out[i, j] = 1
    return out


def shadow_rescue(obstacles, olab, faint, frame, smoothed, ground_mask, ground_onset_m, params, ground_level,
                  background, level):
    """Issue 9's shadow cue (see :class:`ObstacleParams` ``rescue_k``): the clusters of the
    ``faint`` mask touching no obstacle of ``olab`` whose ground behind is darker than the ground's
    ``probe_quantile``, appended to ``obstacles`` and ``olab`` (returned anew)."""

    if level is None or smoothed is None or ground_mask is None or not ground_mask.any():
        return obstacles, olab
    s = np.ascontiguousarray(smoothed, dtype=np.float32)
    lv = np.ascontiguousarray(level.level, dtype=np.float32)
    K = int(params.probe_bins)
    cut = _ground_ratio_quantile(s, np.ascontiguousarray(ground_mask, dtype=np.bool_), K, lv, int(level.bb),
                                 int(level.br), float(params.probe_quantile))
    if not np.isfinite(cut):
        return obstacles, olab
    # the faint cells linked as find_obstacles links them; per cluster its size and behind-ratio
    fm = np.ascontiguousarray(faint, dtype=np.uint8)
    n, lab = _linked_components(fm, params.link_px)
    if n <= 1:
        return obstacles, olab
    count, touch = _faint_stats(lab, fm, np.ascontiguousarray(olab, dtype=np.int32), n)
    ratio = _cluster_behind_ratio(s, lab, fm, n - 1, K, lv, int(level.bb), int(level.br))
    good = np.r_[False, (count[1:] >= params.rescue_min_pixels) & (ratio < cut) & ~touch[1:]]
    if not good.any():
        return obstacles, olab
    sel = _select(lab, fm, good)
    p2 = dataclasses.replace(params, min_pixels=int(params.rescue_min_pixels), open_px=0, min_contrast_sigma=0.0,
                             evidence="sigma", min_evidence_m2=0.0)
    ob2, lab2 = find_obstacles(sel, frame, smoothed, ground_mask, ground_onset_m, p2, ground_level, background,
                               level=level)
    if not ob2:
        return obstacles, olab
    r2 = _cluster_behind_ratio(s, lab2, _ONES2, len(ob2), K, lv, int(level.bb), int(level.br))
    out = np.where(lab2 > 0, lab2 + np.int32(len(obstacles)), olab).astype(np.int32)
    obs = list(obstacles)
    for g, o in enumerate(ob2):
        o = dict(o)
        o["shadow_ratio"] = float(r2[g])
        obs.append(o)
    return obs, out


def altitude_from_onset(onset_range_m: float, params: ObstacleParams = ObstacleParams()) -> float:
    """The sonar's altitude from the range where the ground's echo starts: the lower edge of the
    vertical beam meets a flat bed at ``h / sin(tilt + beam / 2)``."""
    if not np.isfinite(onset_range_m) or onset_range_m <= 0:
        return math.nan
    return float(onset_range_m * math.sin(math.radians(params.tilt_deg + params.vertical_beam_deg / 2)))


def _dynamic_range(level) -> float:
    """``level``'s dynamic range when it knows one (a positive finite number), else NaN."""
    d = float(getattr(level, "dynamic_range", math.nan)) if level is not None else math.nan
    return d if 0 < d < math.inf else math.nan


def fan_area_m2(frame) -> float:
    """The area (m2) of ``frame``'s fan, ``fov (r_max^2 - r_min^2) / 2`` (0 in pixel units)."""
    if frame.units == "m" and len(frame.ranges) and frame.n_beams > 1:
        r0, r1 = float(np.min(np.abs(frame.ranges))), float(np.max(np.abs(frame.ranges)))
        return 0.5 * float(frame.fov) * max(r1 * r1 - r0 * r0, 0.0)
    return 0.0


def min_area_m2(frame, params: "ObstacleParams" = None) -> float:
    """The smallest obstacle area (m2) on ``frame``: ``params.min_area_m2``, or
    ``params.min_area_fraction`` of the fan's area (:func:`fan_area_m2`) when larger."""
    params = params or ObstacleParams()
    return max(float(params.min_area_m2), float(params.min_area_fraction) * fan_area_m2(frame))


def find_obstacles(unexplained: np.ndarray, frame, smoothed: Optional[np.ndarray] = None,
                   ground_mask: Optional[np.ndarray] = None, ground_onset_m: float = math.nan,
                   params: ObstacleParams = ObstacleParams(), ground_level: Optional[np.ndarray] = None,
                   background=None, level=None, components=None, _sums=None):
    """Cluster the ``unexplained`` polar mask (n_beams, n_bins) of ``frame`` into obstacles.

    ``smoothed`` (the smoothed polar frame) and ``ground_mask`` (the fitted ground, polar) let the
    height be measured from shadows; ``ground_onset_m`` the fitted ground's nearest range;
    ``ground_level`` (n_beams,) the ground's intensity per bearing (default: its median);
    ``background`` (a model with per-bearing ``mu`` and ``sigma``) gives each obstacle its
    ``contrast_sigma``: the mean over its cells of ``(I - mu) / sigma`` (with ``smoothed``), and
    clusters below ``params.min_contrast_sigma`` are dropped; ``level`` (a :class:`LocalLevel`)
    measures that contrast against the cells' local surroundings instead; ``components`` ``(n,
    labels)``: the linked clusters of the mask already computed (as :func:`significant_clusters`
    gives them; no opening then).

    Returns ``(obstacles, label_image)``: a list of dicts (``range_m``, ``bearing_deg``, ``area_m2``,
    ``size_m``, ``height_m``, ``n_pixels``, ``contrast_sigma``, ``evidence_m2`` (the range
    evidence of :class:`ObstacleParams` ``evidence``; NaN without a ``level`` that knows the frame's
    dynamic range; in cells on a frame in pixel units), ``box`` (polar: beam0, beam1, bin0, bin1
    inclusive), ``px``: the input picture's bounding box ``{"col", "row", "w", "h"}``) and an
    int32 image, 0 off
    every obstacle and ``k + 1`` on obstacle ``k``.
    """
    import cv2

    m = np.ascontiguousarray(unexplained, dtype=np.uint8)
    nb, nr = m.shape
    if components is not None:
        n, lab = components
    elif params.open_px > 0:
        k = 2 * params.open_px + 1
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    dr = frame.bin_length
    db = float(np.median(np.diff(frame.bearings))) if nb > 1 else 1.0
    if components is None:
        n, lab = _linked_components(m, params.link_px)
    if n <= 1:
        return [], np.zeros((nb, nr), np.int32)
    cell_area = _cell_area(frame, nr)
    # one pass over the cells of m: each component's count, area and contrast sum (the cells in
    # row-major order, as np.nonzero gives them, so the sums are those of np.bincount)
    if level is not None and smoothed is not None:
        mode, lv_a, sv_a = 1, level.level, level.spread
        bbi, bri = int(level.bb), int(level.br)
    else:
        mode, lv_a, sv_a, bbi, bri = 0, _EMPTY2, _EMPTY2, 1, 1
    if mode == 0 and background is not None and smoothed is not None:
        mode = 2
    mu = np.asarray(background.mu, dtype=np.float64) if mode == 2 else _EMPTY1
    sg = np.asarray(background.sigma, dtype=np.float64) if mode == 2 else _EMPTY1
    sm = np.ascontiguousarray(smoothed, dtype=np.float32) if mode else _EMPTY2
    if _sums is not None and mode == 1:
        # (internal: the evidence detector's sums over the same cells, in the same order)
        count, area, zsum, xsum = _sums
    else:
        count, area, zsum, xsum = _component_sums(m, lab, n, np.ascontiguousarray(cell_area, dtype=np.float64),
                                                  mode, sm, np.ascontiguousarray(lv_a, dtype=np.float32),
                                                  np.ascontiguousarray(sv_a, dtype=np.float32), bbi, bri, mu, sg)
    keep = (count >= params.min_pixels) & ((area >= min_area_m2(frame, params)) if frame.units == "m" else True)
    keep[0] = False
    contrast = np.full(n, math.nan)
    dyn = _dynamic_range(level) if mode == 1 else math.nan
    evidence = xsum / dyn if dyn > 0 else np.full(n, math.nan)
    if mode:
        contrast = zsum / np.maximum(count, 1)
        keep &= contrast >= params.min_contrast_sigma
        if params.evidence == "range" and dyn > 0:
            if params.min_range_evidence_m2 > 0 and frame.units == "m":
                over = evidence >= params.min_range_evidence_m2
                if params.sigma_evidence_fraction > 0:
                    over |= area * contrast >= params.sigma_evidence_fraction * fan_area_m2(frame)
                keep &= over
        elif params.min_evidence_m2 > 0 and frame.units == "m":
            keep &= area * contrast >= params.min_evidence_m2
    out = []
    # the kept components' cells grouped by component (row-major within one) and the label image
    rs, cs, starts, final = _gather_kept(m, lab, keep, count)
    ends = starts[1:]
    altitude = altitude_from_onset(ground_onset_m, params) if frame.units == "m" else math.nan
    kept = np.nonzero(keep)[0]
    K = int(min(params.max_shadow_bins, nr))
    shadow_bins = None                  # per kept component the shadow's median length (bins)
    if (smoothed is not None and ground_mask is not None and np.isfinite(altitude) and frame.units == "m"
            and ground_level is not None and K >= 1 and len(kept)):
        shadow_bins = _shadow_medians(np.ascontiguousarray(smoothed, dtype=np.float32),
                                      np.ascontiguousarray(ground_mask, dtype=np.bool_), rs, cs, starts,
                                      kept.astype(np.int64), np.ascontiguousarray(ground_level, dtype=np.float64),
                                      float(params.shadow_fraction), K)
    if len(kept):
        # per kept component (its cells contiguous in rs, cs): box, mean bearing, input-picture box
        ks = starts[kept]
        b0s = rs[ks]                                       # rows ascending within a component
        b1s = np.maximum.reduceat(rs, ks)
        c0s = np.minimum.reduceat(cs, ks)
        c1s = np.maximum.reduceat(cs, ks)
        bear = np.add.reduceat(np.asarray(frame.bearings, dtype=float)[rs], ks) / count[kept]
        col, row = frame.to_input_px(rs, cs)
        col = np.broadcast_to(np.asarray(col, dtype=float), rs.shape)
        row = np.broadcast_to(np.asarray(row, dtype=float), rs.shape)
        x0s, x1s = np.minimum.reduceat(col, ks), np.maximum.reduceat(col, ks)
        y0s, y1s = np.minimum.reduceat(row, ks), np.maximum.reduceat(row, ks)
    for q, k in enumerate(kept):
        b0, b1, c0, c1 = int(b0s[q]), int(b1s[q]), int(c0s[q]), int(c1s[q])
        r_near = float(frame.ranges[c0])
        r_far = float(frame.ranges[c1])
        bearing = float(bear[q])
        across = float(r_near * (frame.bearings[b1] - frame.bearings[b0] + db))
        along = float(r_far - r_near + dr)
        peak = float(contrast[k])
        if shadow_bins is not None:
            L = float(shadow_bins[q]) * frame.bin_length
            height = math.nan if not np.isfinite(L) else (float(altitude * L / (r_far + L)) if L > 0 else 0.0)
        else:
            rr = rs[starts[k]:ends[k]]
            cc = cs[starts[k]:ends[k]]
            height = _shadow_height(frame, smoothed, ground_mask, rr, cc, altitude, params, ground_level)
        # pixel k spans [k, k + 1): the box of the cells' centres, widened to whole pixels
        x0, x1 = int(math.floor(x0s[q])), int(math.ceil(x1s[q]))
        y0, y1 = int(math.floor(y0s[q])), int(math.ceil(y1s[q]))
        out.append({"range_m": r_near, "bearing_deg": math.degrees(bearing), "area_m2": float(area[k]),
                    "size_m": max(across, along), "height_m": height, "n_pixels": int(count[k]), "contrast_sigma": peak,
                    "evidence_m2": float(evidence[k]),
                    "box": [b0, b1, c0, c1], "px": {"col": x0, "row": y0, "w": max(x1 - x0, 1),
                                                    "h": max(y1 - y0, 1)}})
    return out, final


def _shadow_height(frame, smoothed, ground_mask, rr, cc, altitude, params, ground_level=None) -> float:
    """The height from the shadow behind the obstacle (see the module's docstring), vectorised
    over the obstacle's bearings: per bearing the run of cells darker than ``shadow_fraction`` of
    the ground's level right behind the obstacle's far edge, inside the fitted ground."""
    if smoothed is None or ground_mask is None or not np.isfinite(altitude) or frame.units != "m":
        return math.nan
    nb, nr = smoothed.shape
    K = int(min(params.max_shadow_bins, nr))
    if ground_level is not None and K >= 1 and len(rr) and np.all(np.diff(rr) >= 0):
        ends = _shadow_ends(np.ascontiguousarray(smoothed, dtype=np.float32),
                            np.ascontiguousarray(ground_mask, dtype=np.bool_), np.asarray(rr, np.int64),
                            np.asarray(cc, np.int64), np.ascontiguousarray(ground_level, dtype=np.float64),
                            float(params.shadow_fraction), K)
        if not len(ends):
            return math.nan
        L = float(np.median(ends)) * frame.bin_length
        r = float(frame.ranges[int(cc.max())])
        return float(altitude * L / (r + L)) if L > 0 else 0.0
    order = np.argsort(rr, kind="stable")
    r_s, c_s = rr[order], cc[order]
    starts = np.r_[0, np.nonzero(np.diff(r_s))[0] + 1]
    bs = r_s[starts]
    far = np.maximum.reduceat(c_s, starts)
    K = int(min(params.max_shadow_bins, nr))
    cols = far[:, None] + 1 + np.arange(K)[None, :]
    inside = cols < nr
    cols = np.minimum(cols, nr - 1)
    if ground_level is None:
        g = np.where(ground_mask[bs], smoothed[bs], np.nan)
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lvl = np.nanmedian(g, axis=1)
    else:
        lvl = np.asarray(ground_level, dtype=float)[bs]
    vals = smoothed[bs[:, None], cols]
    on_ground = ground_mask[bs[:, None], cols] & inside
    dark = (vals < (params.shadow_fraction * lvl)[:, None]) & inside
    has = np.isfinite(lvl) & on_ground[:, :3].any(axis=1) & dark[:, :3].any(axis=1)
    # the shadow ends at the first bright cell; a shadow reaching the window's end is no measure
    ends = np.where((~dark).any(axis=1), np.argmax(~dark, axis=1), -1)
    ok = has & (ends >= 0) & (far + 1 + np.maximum(ends, 0) < nr)
    if not ok.any():
        return math.nan
    L = float(np.median(ends[ok])) * frame.bin_length
    r = float(frame.ranges[int(cc.max())])
    return float(altitude * L / (r + L)) if L > 0 else 0.0


@njit(cache=True)
def _cluster_evidence(s, m, lab, n, lv, sv, prof, bb, br, gmask, probe, gap, dark_k, cell_area):
    """Per label ``1..n`` of ``lab`` (on the cells where ``m``): its cell count, its peak contrast ``max (s - L) / S``
    against the local level ``lv`` and spread ``sv`` (grid decimated by ``bb`` x ``br``), and its
    shadow support: the share of the probe cells behind it (on each of its bearings, the
    ``probe[j]`` range bins from ``gap`` bins past its far edge ``j`` there, inside the fitted ground
    ``gmask``) darker than ``L - dark_k S``, and the number of such probe cells. ``prof`` (per
    range bin, empty: none) floors ``L`` (:class:`LocalParams` ``range_profile``). Also, as
    :func:`_component_sums` (mode 1) sums them over the same cells in the same order, the summed
    ``cell_area`` of the cells' columns, their summed contrast against ``lv`` alone and their summed
    excess over ``lv`` times ``cell_area``."""
    nb, nr = lab.shape
    has_p = len(prof) == nr
    li, lj = lv.shape
    count = np.zeros(n + 1, np.int64)
    area = np.zeros(n + 1, np.float64)
    zsum = np.zeros(n + 1, np.float64)
    xsum = np.zeros(n + 1, np.float64)
    zmax = np.full(n + 1, -np.inf)
    dark = np.zeros(n + 1, np.int64)
    tot = np.zeros(n + 1, np.int64)
    far = np.full(n + 1, -1, np.int64)
    stamp = np.full(n + 1, -1, np.int64)
    seen = np.empty(n + 1, np.int64)
    for i in range(nb):
        ii = min(i // bb, li - 1)
        ns = 0
        for j in range(nr):
            k = lab[i, j] if m[i, j] else 0
            if k > 0:
                jj = min(j // br, lj - 1)
                base = lv[ii, jj]
                if has_p and prof[j] > base:
                    base = prof[j]
                z = (s[i, j] - base) / sv[ii, jj]
                count[k] += 1
                area[k] += cell_area[j]
                d = s[i, j] - lv[ii, jj]
                zsum[k] += d / sv[ii, jj]
                xsum[k] += d * cell_area[j]
                if z > zmax[k]:
                    zmax[k] = z
                if stamp[k] != i:
                    stamp[k] = i
                    seen[ns] = k
                    ns += 1
                far[k] = j
        for t in range(ns):
            k = seen[t]
            f = far[k]
            c0 = f + 1 + gap
            c1 = min(c0 + probe[f], nr)
            for c in range(c0, c1):
                if m[i, c] or not gmask[i, c]:
                    continue
                jj = min(c // br, lj - 1)
                tot[k] += 1
                if s[i, c] < lv[ii, jj] - dark_k * sv[ii, jj]:
                    dark[k] += 1
    return count, zmax, dark, tot, area, zsum, xsum


def _linked_components(mask: np.ndarray, link_px: int):
    """``(n, labels)``: 8-connected components of a uint8 mask whose cells within ``link_px`` of
    each other are joined (both dilated by half the link)."""
    import cv2

    h = link_px // 2
    linked = cv2.dilate(mask, np.ones((2 * h + 1, 2 * h + 1), np.uint8)) if h else mask
    return cv2.connectedComponents(linked, connectivity=8)


def _cell_area(frame, nr: int) -> np.ndarray:
    """Each range bin's cell area (``r * d_bearing * d_range``; ones in pixel units), float64."""
    if frame.units != "m":
        return np.ones(nr)
    nb = len(frame.bearings)
    db = float(np.median(np.diff(frame.bearings))) if nb > 1 else 1.0
    return np.ascontiguousarray(np.abs(frame.ranges) * db * frame.bin_length, dtype=np.float64)


def _evidence(candidates, frame, smoothed, level, ground_mask, params):
    """:func:`significant_clusters`' clusters and their evidence: ``None`` (no cluster) or ``(m,
    n, lab, good, count, zmax, share, area, zsum, xsum)`` (``m`` the candidates as uint8, ``n``
    and ``lab`` the linked components, per label whether it passes the peak, shadow or strong rule,
    its cell count, peak, shadow share, summed cell area, contrast and excess times cell area;
    label 0 the rest)."""
    m = np.ascontiguousarray(candidates, dtype=np.uint8)
    nb, nr = m.shape
    n, lab = _linked_components(m, params.link_px)
    if n <= 1:
        return None
    # the shadow probe: a share of the range (a shadow's length grows with the range, L = H r / (h - H)),
    # in bins, at least 3
    rng = np.abs(np.asarray(frame.ranges, dtype=float)) if frame.units == "m" else np.arange(nr, dtype=float)
    step = frame.bin_length if frame.units == "m" else 1.0
    probe = np.clip(np.rint(params.shadow_probe * rng / max(step, 1e-9)), 3, params.max_shadow_bins).astype(np.int64)
    gm = np.zeros((1, 1), np.bool_) if ground_mask is None else np.ascontiguousarray(ground_mask, dtype=np.bool_)
    if gm.shape != (nb, nr):
        gm = np.zeros((nb, nr), np.bool_)
    count, zmax, dark, tot, area, zsum, xsum = _cluster_evidence(
        np.ascontiguousarray(smoothed, dtype=np.float32), m, lab, n - 1,
        np.ascontiguousarray(level.level, dtype=np.float32), np.ascontiguousarray(level.spread, dtype=np.float32),
        level._prof(), int(level.bb), int(level.br), gm, probe, int(params.shadow_gap), float(params.shadow_dark_k),
        _cell_area(frame, nr))
    share = dark / np.maximum(tot, 1)
    shadow = (tot >= params.shadow_min_probe) & (share >= params.shadow_share)
    k = peak_threshold(zmax[1:], count[1:], params)
    ok = (zmax >= k) | (shadow & (zmax >= params.k_peak_shadow))
    dyn = _dynamic_range(level)
    if params.evidence == "range" and params.strong_evidence_fraction > 0 and dyn > 0 and frame.units == "m":
        ok |= xsum >= params.strong_evidence_fraction * fan_area_m2(frame) * dyn
    good = (count >= params.min_cells) & ok
    good[0] = False
    return m, n, lab, good, count, zmax, share, area, zsum, xsum


def peak_threshold(zmax: np.ndarray, count: np.ndarray, params: "ObstacleParams" = None) -> float:
    """The frame's peak threshold for the evidence detector (ours, issue 9; a CFAR on clusters):
    ``k_peak`` lowered where the frame's own noise clusters show a light tail.

    ``zmax`` and ``count`` are the peaks (in local sigmas) and cell counts of the frame's candidate
    clusters. Of those with at least ``min_cells`` cells, nearly all are the speckle's (thousands a
    frame against a handful of objects), so their peaks over ``peak_tail_from`` sigmas are the
    noise's tail: fitted as an exponential (its scale from the median excess, which the few
    objects hardly move), the threshold is where ``peak_false`` noise clusters a frame are expected
    above it, clipped to ``k_peak_min .. k_peak``. With fewer than ``peak_tail_min`` such clusters
    there is no tail to fit (a lone cluster would set the threshold at its own peak) and the
    threshold is the fixed ``k_peak``. It never rises over ``k_peak``: a heavy-tailed
    (K-distributed) frame keeps the fixed threshold. ``peak_false`` 0 gives ``k_peak`` always."""
    params = params or ObstacleParams()
    if params.peak_false <= 0:
        return float(params.k_peak)
    z = np.asarray(zmax, float)[np.asarray(count) >= params.min_cells]
    e = z[np.isfinite(z) & (z > params.peak_tail_from)] - params.peak_tail_from
    lo, hi = float(min(params.k_peak_min, params.k_peak)), float(params.k_peak)
    if len(e) < max(int(params.peak_tail_min), 1):
        return hi
    scale = float(np.median(e)) / math.log(2.0)
    k = params.peak_tail_from + scale * math.log(len(e) / params.peak_false)
    return float(min(max(k, lo), hi))


def significant_clusters(candidates: np.ndarray, frame, smoothed: np.ndarray, level: "LocalLevel",
                         ground_mask: Optional[np.ndarray] = None, params: "ObstacleParams" = None):
    """The cells of the ``candidates`` mask (cells ``k_low`` local sigmas above their surroundings)
    whose cluster (cells within ``link_px`` of each other) is an obstacle by the evidence of the whole
    cluster rather than of single cells (see :class:`ObstacleParams`): at least ``min_cells`` cells
    and a peak of the frame's threshold (:func:`peak_threshold`: ``k_peak`` sigmas or, where the
    frame's speckle is well behaved, down to ``k_peak_min``) above the surroundings, or
    ``k_peak_shadow`` with a shadow behind it on the fitted ground, or (``evidence`` "range") a
    summed echo of ``strong_evidence_fraction`` of the fan whatever its peak; the evidence floors
    are :func:`find_obstacles`'. Returns ``(mask uint8, info)``,
    ``info`` per kept cluster its peak and shadow share (for tests and diagnostics)."""
    params = params or ObstacleParams()
    ev = _evidence(candidates, frame, smoothed, level, ground_mask, params)
    if ev is None:
        return np.zeros(np.shape(candidates), np.uint8), {"peak": np.zeros(0), "shadow": np.zeros(0),
                                                          "count": np.zeros(0, np.int64), "components": None}
    m, n, lab, good, count, zmax, share = ev[:7]
    keep = _select(lab, m, good)
    return keep, {"peak": zmax[good], "shadow": share[good], "count": count[good], "components": (n, lab)}


def ring_columns(cand: np.ndarray, frame, params: "ObstacleParams" = None) -> np.ndarray:
    """The range bins of a *ring* among the candidate cells (ours, issue 9): a run of bins, thinner
    than ``ring_max_m``, where at least ``ring_share`` of the fan's bearings stand out at the same
    range. A wide sonar tilted at the bed sees the seabed's nadir echo through its side lobes at the
    range of its altitude on every bearing (and the surface's in shallow water): an arc at one range
    across the swath, brighter than its surroundings, which is the bed's geometry and no obstacle (on
    the simulated sets it was kept as an "obstacle" in most frames). A straight wall square-on is
    nearly an arc of one range too near its normal: a run is a ring only when its cells lie at one
    range across their bearings better than on a straight line (:func:`_one_range`). A narrow
    sonar (field of view under ``ring_min_fov_deg``) cannot tell the two apart, and keeps both.
    Returns a boolean per range bin (all False: no ring, or the rule does not apply)."""
    params = params or ObstacleParams()
    c = np.asarray(cand, bool)
    nb, nr = c.shape
    out = np.zeros(nr, bool)
    if params.ring_share <= 0 or frame.units != "m" or math.degrees(frame.fov) < params.ring_min_fov_deg:
        return out
    from .ground import _col_counts_nb

    # per range bin the candidate and the valid (picture) cells, in one compiled pass
    nc, nv = _col_counts_nb(np.ascontiguousarray(c), np.ascontiguousarray(np.asarray(frame.polar) > 0))
    frac = np.where(nv > 0, nc / np.maximum(nv, 1), 0.0)
    on = frac >= params.ring_share
    dr = abs(float(frame.bin_length)) if frame.bin_length else 1.0
    max_bins = max(1, int(round(params.ring_max_m / max(dr, 1e-9))))
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))     # run starts, ends
    for j, k in zip(edges[::2], edges[1::2]):
        if k - j <= max_bins:
            # the ring's flanks too: the bins on either side where the share is still half of it
            a, b = j, k
            while a > 0 and frac[a - 1] >= 0.5 * params.ring_share and (b - a) < 2 * max_bins:
                a -= 1
            while b < nr and frac[b] >= 0.5 * params.ring_share and (b - a) < 2 * max_bins:
                b += 1
            if _one_range(c, frame, a, b, dr):
                out[a:b] = True
    return out


def _one_range(c: np.ndarray, frame, a: int, b: int, dr: float) -> bool:
    """Whether the candidate cells in range bins ``a:b`` lie at one range across their bearings (a
    ring) rather than on a straight line in the plane (a wall square-on, whose range is
    ``p / cos(bearing - b0)``): per bearing their mean range, fitted by a constant and by the line
    ``1 / r = A cos b + B sin b`` (least squares, once refitted without the points over 2.5 robust
    sigmas); a ring when the constant's median absolute residual is at least half a bin under the
    line's."""
    sub = c[:, a:b]
    n = sub.sum(axis=1)
    rows = np.flatnonzero(n > 0)
    if len(rows) < 8:
        return False
    rg = np.asarray(frame.ranges, dtype=float)[a:b]
    r = (sub[rows] * rg[None, :]).sum(axis=1) / n[rows]
    br = np.asarray(frame.bearings, dtype=float)[rows]
    res_c = float(np.median(np.abs(r - np.median(r))))
    X = np.column_stack([np.cos(br), np.sin(br)])
    y = 1.0 / np.maximum(r, 1e-6)
    keep = np.ones(len(r), bool)
    res_l = np.inf
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(X[keep], y[keep], rcond=None)
        den = X @ coef
        if not np.all(den > 0):
            return True                                  # no line in front of the sonar fits
        e = np.abs(r - 1.0 / den)
        res_l = float(np.median(e[keep]))
        mad = 1.4826 * np.median(e) + 1e-9
        keep = e <= 2.5 * mad
        if keep.sum() < 8:
            break
    return res_c + 0.5 * dr <= res_l


def _grow(obstacles, olab, frame, s, bg, observed, gmask, g_level, onset, level, params, ring_cols=None):
    """The evidence detector's obstacles grown over the cells that stand out at the coarse scale
    (:func:`coarse_level`, ``k_low`` sigmas, off the fitted ground, the ring's range bins
    ``ring_cols`` excepted) and are linked to them (``link_px``); a cluster of such cells that
    touches no obstacle adds none. The obstacles are then measured anew on the grown cells (their
    contrast against the coarse level)."""

    if params.detect_coarse > 1 and params.grow_coarse <= params.detect_coarse:
        return obstacles, olab                  # detected at that scale already: nothing to grow
    lc = coarse_level(level, bg, params.grow_coarse, keep=gmask if gmask.any() else None)
    if lc is level:
        return obstacles, olab
    cand = lc.exceeds(s, params.k_low, observed)
    if ring_cols is not None and ring_cols.any():
        cand[:, ring_cols] = False
    seed = olab > 0
    m = (cand | seed).view(np.uint8)
    n, lab = _linked_components(np.ascontiguousarray(m), params.link_px)
    touch = np.zeros(n, bool)
    touch[np.unique(lab[seed])] = True
    touch[0] = False
    grown = _select(lab, np.ascontiguousarray(m), touch)
    if int(grown.sum()) == int(seed.sum()):
        return obstacles, olab
    p2 = dataclasses.replace(params, open_px=0, min_pixels=1)
    # measured against the coarse surroundings: against the fine ones a grown interior is its own
    # level, and a contrast floor (min_contrast_sigma) would drop the object it grew
    return find_obstacles(grown, frame, s, gmask, onset, p2, g_level, bg, level=lc)


def obstacle_stage(frame, s, bg, observed, gmask, g_level, params: ObstacleParams = ObstacleParams(),
                   local: LocalParams = LocalParams()):
    """The chain's obstacle stage (:func:`~sonarkit.fls.pipeline.classify_frame`): ``(obstacles,
    label_image, bright)``, ``bright`` the cells that stand out from their surroundings (no ground)."""

    if params.detector != "evidence":
        # the old detector and its shadow rescue keep the floor and the evidence their figures were
        # measured with
        local = dataclasses.replace(local, floor="bearing")
        params = dataclasses.replace(params, evidence="sigma")
    level = fine = local_level(s, bg, local)
    if params.detector == "evidence" and params.detect_coarse > 1:
        level = coarse_level(fine, bg, params.detect_coarse, keep=gmask if gmask.any() else None)
    onset = float(np.nanmedian(np.where(gmask.any(axis=1), frame.ranges[np.argmax(gmask, axis=1)], np.nan))) \
        if gmask.any() else math.nan
    if params.detector == "evidence":
        cand = level.exceeds(s, params.k_low, observed)
        ring_cols = None
        if params.ring_share > 0 and gmask.any():
            ring_cols = ring_columns(cand, frame, params)
            if ring_cols.any():
                cand[:, ring_cols] = False
        ev = _evidence(cand, frame, s, level, gmask, params)
        if ev is None:
            return [], np.zeros(s.shape, np.int32), cand
        # find_obstacles on significant_clusters' mask: the candidate cells of the good clusters,
        # whose count, area and contrast sums the evidence pass has already made (the other
        # clusters' zeroed: find_obstacles' own sums over that mask would be zero there)
        m, n, lab, good, count, _, _, area, zsum, xsum = ev
        p2 = dataclasses.replace(params, open_px=0, min_pixels=1)
        sums = tuple(np.where(good, a, 0) for a in (count, area, zsum, xsum))
        obstacles, olab = find_obstacles(m, frame, s, gmask, onset, p2, g_level, bg, level=level,
                                         components=(n, lab), _sums=sums)
        if params.grow_coarse > 1 and obstacles:
            obstacles, olab = _grow(obstacles, olab, frame, s, bg, observed, gmask, g_level, onset, fine, params,
                                    ring_cols)
        return obstacles, olab, cand
    bright = level.exceeds(s, local.k_sigma, observed)
    obstacles, olab = find_obstacles(bright, frame, s, gmask, onset, params, g_level, bg, level=level)
    if params.rescue_k > 0 and gmask.any() and g_level is not None:
        # the shadow cue (issue 9): faint clusters with a dark ground behind them
        faint = level.exceeds(s, params.rescue_k, observed & gmask)
        obstacles, olab = shadow_rescue(obstacles, olab, faint, frame, s, gmask, onset, params, g_level, bg, level)
    return obstacles, olab, bright
