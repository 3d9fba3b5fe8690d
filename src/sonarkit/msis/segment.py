"""Beam-by-beam segmentation of an MSIS scan.

Document A (Matsebe et al. 2015), section "Data segmentation": returns closer than a blanking
range are ignored (2 m, "to eliminate the transducer reverberation noise"); bins below a 13 dB noise
threshold carry background noise; a 22 dB threshold leaves the objects; of the bins above it the
"highest intensity return" of each scan-line (beam) is kept. "Computationally segmentation step is
done only once by applying a threshold value of 22 decibels."

The document's thresholds are in decibels on 0..255 data. How the stored values map to dB is a
property of the instrument: ``db_per_count`` and ``db_offset``
(``dB = value * db_per_count + db_offset``) come from the
reader's :class:`~sonarkit.core.SensorSettings` (SeaNet shows 0..255 as 0..80 dB, so 22 dB is
70 counts) unless given here.

Beyond the document:

* ``level="noise"`` (the default): the object threshold is set from each scan's own statistics
  instead of a fixed 22 dB, so that the same defaults serve SeaNet dB, uncalibrated Ping360 counts
  and any head gain: per beam, the median of the bins beyond the blanking (the noise floor of that
  beam) plus ``noise_k`` times the scan's noise spread (the median over beams of the distance
  from a beam's median to its 90th percentile), with a floor of ``min_spread`` (fraction of the
  full scale) for noise-free or clipped data. Any increasing affine change of the stored values
  (a gain in dB, another dB-per-count scale, an offset) moves the levels with the data, so the
  same bins are kept. ``level="fixed"`` is the document's 13 / 22 dB.
* ``first_peak_share`` (an option, :data:`FIRST_PEAK_SHARE`): a beam's return is the first peak
  of its strongest echo, not that echo's highest bin: an echo trailing far behind a wall's face (a
  long pulse, a rough face) has its highest speckle anywhere along the trail.
* ``method="local_maxima"`` keeps up to ``max_returns`` local maxima per beam (Ribas 2008 keeps
  the local maxima of each beam), separated by at least ``min_separation_m``;
* :func:`cfar_mask` -- cell-averaging CFAR along each beam, an adaptive threshold that follows
  the local background instead of a fixed 22 dB, combined with the same per-beam maximum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np
from ..core.jit import njit

from ..core.model import PolarImage
from ..core.geometry import wrap_pi
from .scans import coverage


#: the share ``SegmentParams.first_peak_share`` takes for an echo's first peak (``--peak first``)
FIRST_PEAK_SHARE = 0.85


@dataclass(frozen=True)
class SegmentParams:
    """Document A, "Data segmentation" (defaults are the document's values).

    blanking_m: ignore bins closer than this (2 m in the document, at 13.5 m range).
    max_blanking_fraction: the blanking never exceeds this fraction of the scan's range, so that
        a short range setting (a Ping360 at 2 m) is not blanked whole; the document's 2 m at
        13.5 m is 15 %, so at 10 m and more the document's value stands.
    auto_blanking: (beyond the document, the default) blank only as far as the transducer's
        ringing reaches in this scan (:func:`ringing_end`), at least ``min_blanking_m`` and at
        most the document's blanking above: a wall nearer than 2 m is then still seen where it
        faces the sonar, which is the only place a smooth wall echoes.
    ring_filter, ring_min_coverage_deg, ring_halfwidth_m, ring_pad_m: (beyond the document) the
        surface and bottom rings -- the vertical beam meeting the surface or the floor -- echo at
        one range in every beam in front of the first wall; a range where returns of beams
        covering at least ``ring_min_coverage_deg`` of bearing agree within
        ``ring_halfwidth_m`` is a ring (:func:`ring_ranges`), and the pipeline picks the returns
        again with that band (widened by ``ring_pad_m``) masked (:func:`mask_rings`). A wall
        seen near normal incidence agrees in range too, over some degrees, but its ranges trace
        a smile (``d / cos``, a parabola about its foot: a quadratic fit explains at least
        ``ring_smile_r2`` of their variance), which a ring's speckled ranges do not.
    level: ``"noise"`` (default, beyond the document): the object threshold of each beam is its
        own noise floor (median beyond the blanking) plus ``noise_k`` times the scan's noise
        spread (median over beams of the 90th percentile less the median, capped by the range
        segments' spread: ``spread_segment_factor``), at least
        ``min_spread`` of the full scale a spread; see the module docstring. ``"fixed"``: the
        document's ``object_db`` (22 dB) through the scan's dB-per-count calibration.
    noise_k: the margin of ``level="noise"`` in noise spreads (4; chosen with ``sonarkit eval
        msis`` across echo models and gains: for Rayleigh speckle on the 0..80 dB scale one spread
        is about 5 dB, so 4 spreads is about 20 dB above the floor's median, close to the document's
        22 dB against its 13 dB noise threshold at the nominal gain).
    min_spread: the smallest spread, as a fraction of the data's full scale (0.6 %: 1.5 counts
        of 255), so that noise-free or zero-clipped data still need a real echo. It had been 1.5 %
        (4 counts): a head storing one count a dB (an uncalibrated Ping360 at a low gain setting)
        shows a noise spread of 2 counts after the 5-bin average, so the floor, not the noise, set
        its level, 15 dB over the noise instead of 8, and the second simulator's tanks at one count
        a dB gave 77.1 % of their corners instead of 98.3 % (ours, issue 5; README, *A second
        simulator*).
    spread_segments, spread_segment_factor: (ours, issue 5's cross-check) the spread is at most
        ``spread_segment_factor`` (1.5) times the median over beams and ``spread_segments`` (8)
        range segments of each segment's own 90th percentile less its median (1 segment: no cap).
        Echoes fill a beam's 90th percentile once they cover a tenth of its bins: in a 5 m tank
        with thick wall echoes the whole-beam spread was four times the noise's and the level
        rose above every wall (the second simulator, :mod:`sonarkit.sim.tank`: 0 of 4 corners in
        such scenes, 4 of 4 with the cap). On noise the two estimates agree within 1.5 (the whole
        beam also holds the floor's slow change along range; a floor clipped at zero shortens a
        short segment's spread more), so the cap leaves every other scan's level as it was (our
        own simulator's evaluation and the SeaNet samples' returns unchanged).
    noise_db: the low noise threshold (13 dB); the CFAR floor with ``level="fixed"``.
    object_db: the object threshold (22 dB) of ``level="fixed"``; a return must reach it.
    db_per_count: dB per stored count; ``None`` takes the scan's settings.
    method: ``"max"`` (the document: the highest return of each beam), ``"local_maxima"`` or
        ``"cfar"`` (CA-CFAR detections above the noise threshold, in place of the fixed object
        threshold, then the highest of them per beam); with ``first_peak_share`` above 0, "max"
        and "cfar" then move each beam's return to its echo's first peak.
    max_returns, min_separation_m: for ``"local_maxima"``.
    subbin: refine each return's range by a parabola through its bin and the two neighbours
        (beyond the document: the 1.7 cm bins of a 10 m / 600-bin scan otherwise quantise the
        range, which the window test's angles feel at the innermost pairs).
    first_peak_share, echo_share, echo_gap_bins, first_peak_min_m: (ours, issue 5; ``method``
        "max" and "cfar"; ``first_peak_share`` 0, the default: the document's highest bin; an
        option, ``msis corners --peak first``, for heads whose echoes trail far behind the wall) a
        beam's return is the first local maximum, from the sonar, of the echo holding its highest
        bin that reaches ``first_peak_share`` (:data:`FIRST_PEAK_SHARE`, 0.85) of that bin's excess
        over the beam's noise floor (over the document's 13 dB noise threshold with
        ``level="fixed"``), when it lies at least ``first_peak_min_m`` (5 cm) before that bin (a
        thin echo keeps its highest bin). The echo is the run of bins towards the sonar from the
        highest one at ``echo_share`` (0.5) of that excess or more, across at most
        ``echo_gap_bins`` (2) bins under it at a time. The document keeps the highest bin; where
        the echo trails far behind the wall's face (a long pulse, a rough face: an exponential trail of 0.4 m on the second
        simulator) the speckle puts that bin anywhere along the trail, the returns scatter over
        half a metre and the walls are lost. On the second simulator's tanks with trails of 0.25 /
        0.4 / 0.6 m (120 tanks each, no floor echo) 96.9 / 90.2 / 79.0 % of the corners were
        found instead of 94.0 / 87.7 / 71.0 %; on its ordinary tanks (trails of 2-15 cm) 2 and 11
        more of 1,440 corners (seeds 1 / 2), on our own simulator 21 and 14 fewer of 7,335 / 7,276.
        It is not the default: our own simulator's echoes spread over the beam's footprint on an
        oblique wall, whose nearer edge the first peak takes at long range (30 m, rough walls: 92.3 %
        of 183 corners at 13.9 % false against 99.5 % at 5.6 % with the highest bin; README,
        *Accuracy* and *A second simulator*).
    dering, dering_k, dering_min_beams: (beyond the document, the default with ``level="noise"``
        and ``auto_blanking``) look inside the ringing as well (:func:`dering`): the ringing is the
        same in every beam at a range, a wall is not, so inside the blanking each bin is compared
        with the median over beams of its range, in units of that range's spread across beams,
        and kept at ``dering_k`` of them (3, chosen with ``sonarkit eval msis`` on seed 11 between
        2, 2.5, 3 and 3.5); only on scans of at least ``dering_min_beams`` beams (a narrow sector
        gives no median).
    dering_rings: (ours, issue 5's cross-check; with ``dering``) the same beyond the blanking, on
        every run of range bins where the median over beams stands a noise spread over its level
        along range (:func:`_profile_zones`): the tank's floor met by the vertical beam echoes from
        one range on on every bearing, often over metres, and in a small tank over half of each
        beam, so the beams' noise floors and spread are measured without those bins
        (:func:`noise_levels`) and the bins are re-expressed against their range's median over
        beams (:func:`dering`). On the second simulator's scenes with such a floor it raised the
        corners found from 76.5 % (9.1 % false) to 88.8 % (0 % false). Only on scans of at least
        ``dering_min_beams`` beams covering ``ring_min_coverage_deg`` of bearing, and only on runs
        of at least ``floor_min_m`` (0.3 m, at most 5 % of the range): a wall is a thin band even
        where it lies at one range on every beam (a round tank, a narrow sector square on to a
        wall), a floor echo lasts.
    floor_k: (ours, the eighteenth session) ``dering_k`` for those floor runs (None: ``dering_k``):
        a bin there is kept at 2.5 of its range's spreads across beams, not 3. A floor echo is
        speckle as bright as the walls behind it, so a wall standing 7-8 dB over the floor's mean
        (visible on the scan) sat under 3 of its spreads. On the second simulator's tanks
        (development seeds 3 / 4, 1,440 corners each) 3 / 2.75 / 2.5 / 2.25 / 2 / 1.5 found 91.1 /
        92.0 / 93.8 / 94.0 / 94.0 / 90.8 % and 92.5 / 93.6 / 94.6 / 95.5 / 95.1 / 92.4 % at 0.7 /
        1.0 / 0.8 / 0.9 / 1.3 / 4.2 % and 0.7 / 0.5 / 0.7 / 0.7 / 1.7 / 4.3 % false; 2.5 keeps a
        half step from where the false detections start to rise. Our own simulator's scans, which
        seldom hold such a floor, are unchanged to a corner (seed 11, 40 scans a cell: 2,799 ->
        2,798 of 2,907 at 143 -> 144 false).
    link_k, link_window_m: (ours, issue 5's cross-check; ``method="max"`` with ``level="noise"``;
        ``link_k`` 0: off) a beam with no return over its object level takes one at ``link_k``
        noise spreads over its floor (2.5, against ``noise_k`` 4) where it continues a
        neighbouring beam's return: the highest bin within ``link_window_m`` (at least two bins) of
        the range that return and the one before it predict, a peak inside that window, followed
        beam by beam both ways (:func:`link_returns`; hysteresis, as in Canny's edges), across a
        full turn's seam but not across dropped beams (a step over 1.5 times the median). A smooth
        wall's echo fades away from normal incidence and dips under the object level in every
        other beam before it ends, too few points for a wall. Chosen on the second simulator's
        tanks (development seeds 3 / 4) and our own seed 11 against 2 and 3 spreads, 5 and 20 cm; it
        costs our simulator's long ranges (20 and 30 m) some corners (README, *The seventh session*).
    cfar_train, cfar_guard, cfar_pfa: CA-CFAR training and guard cells (each side) and the false
        alarm probability (exponential power model: alpha = N (Pfa^(-1/N) - 1)). 48 / 12 cells
        (0.8 / 0.2 m at 600 bins over 10 m) were chosen on simulated scans: an oblique wall
        spreads its echo over several bins, and a narrower guard lets it mask itself.
    """

    blanking_m: float = 2.0
    max_blanking_fraction: float = 0.2
    auto_blanking: bool = True
    min_blanking_m: float = 0.2
    ring_filter: bool = True
    ring_min_coverage_deg: float = 60.0
    ring_halfwidth_m: float = 0.1
    ring_pad_m: float = 0.05
    ring_smile_r2: float = 0.5
    level: str = "noise"
    noise_k: float = 4.0
    min_spread: float = 0.006
    spread_segments: int = 8
    spread_segment_factor: float = 1.5
    noise_db: float = 13.0
    object_db: float = 22.0
    db_per_count: Optional[float] = None
    method: str = "max"
    max_returns: int = 3
    min_separation_m: float = 0.3
    subbin: bool = True
    first_peak_share: float = 0.0
    echo_share: float = 0.5
    echo_gap_bins: int = 2
    first_peak_min_m: float = 0.05
    cfar_train: int = 48
    cfar_guard: int = 12
    cfar_pfa: float = 1e-3
    dering: bool = True
    dering_k: float = 3.0
    dering_min_beams: int = 32
    dering_rings: bool = True
    floor_k: Optional[float] = 2.5
    floor_min_m: float = 0.3
    link_k: float = 2.5
    link_window_m: float = 0.1


@dataclass
class Returns:
    """Segmented returns of a scan, in beam order (several per beam with ``local_maxima``)."""

    beam: np.ndarray       # row index in the scan
    bin: np.ndarray        # column index
    range: np.ndarray      # metres
    bearing: np.ndarray    # radians (sensor frame)
    intensity: np.ndarray  # stored value
    time: np.ndarray       # seconds
    blanking_m: float = 0.0  # the blanking range that was in force
    ringing_m: float = 0.0   # how far the ringing reached, where the returns were looked for inside it
    levels: Optional[np.ndarray] = None   # each beam's object level (stored units), when known

    def __len__(self) -> int:
        return int(len(self.beam))

    def select(self, mask) -> "Returns":
        return Returns(*(getattr(self, f)[mask] for f in ("beam", "bin", "range", "bearing", "intensity", "time")),
                       blanking_m=self.blanking_m, levels=self.levels)


def counts_threshold(db: float, db_per_count: float, db_offset: float = 0.0) -> float:
    """A threshold in dB as a stored value (``(db - db_offset) / db_per_count``)."""
    return (db - db_offset) / db_per_count


@njit(cache=True)
def _max_per_beam(img, first_bin, thr_rows):
    """Per row, the first bin of its maximum from ``first_bin`` on, or -1 when that maximum is
    under the row's threshold (two passes: the maximum, which vectorises, then its first bin)."""
    n, m = img.shape
    out = np.full(n, -1, np.int64)
    if first_bin >= m:
        return out
    for i in range(n):
        row = img[i, first_bin:]
        best = row.max()
        if best != best:              # NaN in the row: the largest of the others, as a scan
            best = row[0]
            for j in range(1, len(row)):
                if row[j] > best:
                    best = row[j]
        if best >= thr_rows[i]:
            for j in range(len(row)):
                if row[j] == best:
                    out[i] = first_bin + j
                    break
    return out


@njit(cache=True)
def _angle_apart(a, b):
    """The angle between two bearings (radians, 0..pi)."""
    d = abs(a - b) % (2.0 * np.pi)
    return min(d, 2.0 * np.pi - d)


@njit(cache=True)
def _link_beams(img, first_bin, cols, low_rows, window, bearings, max_step, closed):
    """Beams without a return (``cols`` -1) take one where a neighbouring beam's return continues:
    the highest bin within ``window`` bins of the range the neighbour's return (and the one before
    it, for the slope) predicts, when it reaches the beam's ``low_rows`` level. Forward, then
    backward over the beams, so that a chain of linked returns follows a fading echo. Beams more
    than ``max_step`` radians apart are no neighbours (dropped beams); ``closed`` (a full turn):
    the last beam and the first are, and a chain runs on across that seam."""
    n, m = img.shape
    out = cols.copy()
    if n < 2:
        return out
    steps = 2 * n - 1 if closed else n - 1
    for direction in (1, -1):
        i = 0 if direction == 1 else n - 1
        for _ in range(steps):
            j = (i + direction) % n
            if out[i] >= 0 and out[j] < 0 and _angle_apart(bearings[i], bearings[j]) <= max_step:
                c = out[i]
                p = (i - direction) % n
                if (closed or 0 <= i - direction < n) and out[p] >= 0 \
                        and _angle_apart(bearings[p], bearings[i]) <= max_step:
                    d = c - out[p]
                    if d > window:
                        d = window
                    elif d < -window:
                        d = -window
                    c = c + d
                a = max(first_bin, c - window)
                b = min(m, c + window + 1)
                if a < b:
                    best = a
                    for k in range(a + 1, b):
                        if img[j, k] > img[j, best]:
                            best = k
                    # inside the window, so a peak along the range and not the flank of something
                    # brighter beyond it
                    if a < best < b - 1 and img[j, best] >= low_rows[j]:
                        out[j] = best
            i = j
    return out


def links_apply(params: "SegmentParams") -> bool:
    """Whether :func:`segment_beams` links returns from beam to beam with ``params`` (``link_k`` > 0,
    the highest return per beam, the noise levels)."""
    return params.link_k > 0 and params.method == "max" and params.level == "noise"


def _linked_cols(scan: PolarImage, params: "SegmentParams", cols, fb: int, thr, floor):
    """:func:`_link_beams` on a scan's per-beam columns (``-1``: no return), its low level
    ``link_k`` noise spreads over ``floor`` (each beam's noise floor; computed when None)."""
    img = scan.intensities
    if img.shape[0] < 2 or fb >= img.shape[1] - 2:
        return cols
    if floor is None:
        floor = noise_levels(scan, params)[0]
    thr_a = np.asarray(thr, dtype=np.float64)
    low = floor + (thr_a - floor) * (params.link_k / max(params.noise_k, 1e-9))
    w = max(2, int(round(params.link_window_m / max(float(scan.bin_length), 1e-9))))
    bear = np.ascontiguousarray(scan.bearings, dtype=np.float64)
    step = coverage(bear)[1]                         # the nominal step (repeated bearings are no step)
    return _link_beams(np.ascontiguousarray(img), fb, cols, np.ascontiguousarray(low, dtype=np.float64), w, bear,
                       1.5 * step, bool(is_full_scan(bear)))


@njit(cache=True)
def _local_maxima(img, first_bin, thr_rows, max_returns, min_sep_bins):
    n, m = img.shape
    rows = np.empty(n * max_returns, np.int64)
    cols = np.empty(n * max_returns, np.int64)
    k = 0
    cand_v = np.empty(m, np.float64)
    cand_j = np.empty(m, np.int64)
    for i in range(n):
        c = 0
        thr = thr_rows[i]
        for j in range(max(first_bin, 1), m - 1):
            v = img[i, j]
            if v >= thr and v >= img[i, j - 1] and v > img[i, j + 1]:
                cand_v[c] = v
                cand_j[c] = j
                c += 1
        if c == 0:
            continue
        order = np.argsort(-cand_v[:c], kind="mergesort")
        taken = np.empty(max_returns, np.int64)
        t = 0
        for o in order:
            j = cand_j[o]
            ok = True
            for q in range(t):
                if abs(taken[q] - j) < min_sep_bins:
                    ok = False
                    break
            if ok:
                taken[t] = j
                t += 1
                if t == max_returns:
                    break
        taken_s = np.sort(taken[:t])
        for q in range(t):
            rows[k] = i
            cols[k] = taken_s[q]
            k += 1
    return rows[:k], cols[:k]


@njit(cache=True)
def _cfar_rows(power, first_bin, train, guard, alpha, floor):
    n, m = power.shape
    mask = np.zeros((n, m), np.bool_)
    for i in range(n):
        cs = np.zeros(m + 1)
        for j in range(m):
            cs[j + 1] = cs[j] + power[i, j]
        for j in range(first_bin, m):
            if power[i, j] < floor:
                continue
            lo1 = max(0, j - guard - train)
            hi1 = max(0, j - guard)
            lo2 = min(m, j + guard + 1)
            hi2 = min(m, j + guard + 1 + train)
            cnt = (hi1 - lo1) + (hi2 - lo2)
            if cnt == 0:
                continue
            mean = ((cs[hi1] - cs[lo1]) + (cs[hi2] - cs[lo2])) / cnt
            if power[i, j] > alpha * mean:
                mask[i, j] = True
    return mask


def _db_per_count(scan: PolarImage, p: SegmentParams) -> float:
    return float(p.db_per_count if p.db_per_count is not None else scan.settings.db_per_count)


def _db_offset(scan: PolarImage, p: SegmentParams) -> float:
    """The scan's dB offset (0 unless its reader sets one); a user's db_per_count replaces both."""
    return 0.0 if p.db_per_count is not None else float(getattr(scan.settings, "db_offset", 0.0) or 0.0)


def blanking(ranges: np.ndarray, params: "SegmentParams") -> float:
    """The blanking range in force for a scan with these bin ranges (see :class:`SegmentParams`)."""
    r_max = float(ranges[-1]) if len(ranges) else 0.0
    return min(float(params.blanking_m), float(params.max_blanking_fraction) * r_max)


def first_bin(ranges: np.ndarray, blanking_m: float) -> int:
    """Index of the first bin at or beyond the blanking range."""
    return int(np.searchsorted(ranges, blanking_m, side="left"))


@njit(cache=True)
def _hist_quantiles(hist, k_lo, k_hi):
    """The bins where a histogram's cumulative count first exceeds ``k_lo`` and ``k_hi``."""
    c = 0
    lo = -1
    for k in range(len(hist)):
        c += hist[k]
        if lo < 0 and c > k_lo:
            lo = k
        if c > k_hi:
            return lo, k
    return max(lo, 0), len(hist) - 1


@njit(cache=True)
def _row_quantiles_u8(img, first_bin, q_lo, q_hi):
    """:func:`_row_quantiles` for 8-bit data (the counts themselves index the histogram)."""
    n, m = img.shape
    lo = np.zeros(n)
    hi = np.zeros(n)
    hist = np.zeros(256, np.int64)
    cnt = m - first_bin
    if cnt <= 0:
        return lo, hi
    k_lo = int(q_lo * (cnt - 1))
    k_hi = int(q_hi * (cnt - 1))
    for i in range(n):
        hist[:] = 0
        for j in range(first_bin, m):
            hist[img[i, j]] += 1
        lo[i], hi[i] = _hist_quantiles(hist, k_lo, k_hi)
    return lo, hi


@njit(cache=True)
def _fill_hist(hist, img, i, a, b, scale):
    """``hist`` (258 bins) cleared and filled with ``img[i, a:b] * scale`` (0..257, clipped)."""
    hist[:] = 0
    for j in range(a, b):
        v = img[i, j] * scale
        k = int(v) if v > 0 else 0
        if k > 257:
            k = 257
        hist[k] += 1


@njit(cache=True)
def _segment_spreads(img, first_bin, scale, n_seg, q_lo, q_hi):
    """Per row and per one of ``n_seg`` equal range segments of ``img[i, first_bin:] * scale``
    (0..256; the last segment takes the remainder), the ``q_hi`` quantile less the ``q_lo`` one,
    from a 258-bin histogram: ``(n_rows, n_seg)`` float64."""
    n, m = img.shape
    out = np.zeros((n, n_seg))
    cnt = m - first_bin
    if cnt <= 0 or n_seg < 1:
        return out
    seg = cnt // n_seg
    hist = np.zeros(258, np.int64)
    for i in range(n):
        for g in range(n_seg):
            a = first_bin + g * seg
            b = m if g == n_seg - 1 else a + seg
            _fill_hist(hist, img, i, a, b, scale)
            c = b - a
            lo, hi = _hist_quantiles(hist, int(q_lo * (c - 1)), int(q_hi * (c - 1)))
            out[i, g] = hi - lo
    return out


@njit(cache=True)
def _row_and_segment_quantiles_u8(img, first_bin, n_seg, q_lo, q_hi):
    """:func:`_row_quantiles_u8` and :func:`_segment_spreads` (``scale`` 1) of 8-bit data in one
    pass: each segment's 256-bin histogram is filled, read, then emptied into the row's (so the
    row's quantiles come from the same counts). ``(lo, hi, spreads)``; ``spreads`` is
    ``(n, 0)`` when ``n_seg < 1``."""
    n, m = img.shape
    cnt = m - first_bin
    if n_seg < 1 or cnt <= 0:
        lo, hi = _row_quantiles_u8(img, first_bin, q_lo, q_hi)
        return lo, hi, np.zeros((n, 0))
    lo = np.zeros(n)
    hi = np.zeros(n)
    out = np.zeros((n, n_seg))
    k_lo = int(q_lo * (cnt - 1))
    k_hi = int(q_hi * (cnt - 1))
    seg = cnt // n_seg
    hist = np.zeros(258, np.int64)       # as _segment_spreads' (an empty segment: 257)
    row = np.zeros(256, np.int64)
    for i in range(n):
        for g in range(n_seg):
            a = first_bin + g * seg
            b = m if g == n_seg - 1 else a + seg
            for j in range(a, b):
                hist[img[i, j]] += 1
            c = b - a
            s_lo, s_hi = _hist_quantiles(hist, int(q_lo * (c - 1)), int(q_hi * (c - 1)))
            out[i, g] = s_hi - s_lo
            for j in range(a, b):
                v = img[i, j]
                row[v] += hist[v]
                hist[v] = 0
        lo[i], hi[i] = _hist_quantiles(row, k_lo, k_hi)
        row[:] = 0
    return lo, hi, out


@njit(cache=True)
def _strided_col_medians(img, step, lo, hi, floor):
    """``np.median(img[::step, lo:hi].astype(float32) - floor[::step, None], axis=0)`` (float32,
    ``floor`` float32 per row; a column holding NaN gives NaN, as numpy's does). The rows are
    sorted column by column in parallel by odd-even transposition (``rows`` rounds of min / max
    across the whole row, which vectorises): fast for the few dozen rows of an ``n // 32`` step."""
    n = img.shape[0]
    rows = (n + step - 1) // step
    w = max(hi - lo, 0)
    T = np.empty((rows, w), np.float32)
    bad = np.zeros(w, np.bool_)
    for t in range(rows):
        f = floor[t * step]
        for j in range(w):
            v = np.float32(img[t * step, lo + j]) - f
            T[t, j] = v
            if v != v:
                bad[j] = True
    for r in range(rows):
        for t in range(r % 2, rows - 1, 2):
            a = T[t]
            b = T[t + 1]
            for j in range(w):
                x = a[j]
                y = b[j]
                a[j] = min(x, y)
                b[j] = max(x, y)
    out = np.empty(w, np.float32)
    k = rows // 2
    for j in range(w):
        if bad[j] or rows == 0:
            out[j] = np.nan
        elif rows % 2:
            out[j] = T[k, j]
        else:
            out[j] = (T[k - 1, j] + T[k, j]) / np.float32(2.0)
    return out


def _col_medians_over_floor(img: np.ndarray, step: int, lo: int, hi: int, floor) -> np.ndarray:
    """The median over every ``step``-th beam of each range bin ``lo:hi`` of value less the
    beam's ``floor`` (None: 0), in float32 as numpy computes it. numpy itself beyond 128 rows
    (where the compiled sort's rows-squared work stops paying), for values the kernel is not
    compiled for (float16, byte-swapped, complex, ...), for a floor that is not one value per
    beam (numpy broadcasts it or says why not) and for bins outside ``0..width``."""
    n, m = img.shape
    fl = None if floor is None else np.asarray(floor)
    native = img.dtype.isnative and (img.dtype.kind in "biu" or img.dtype in (np.float32, np.float64))
    if (n + step - 1) // max(step, 1) > 128 or not native or not 0 <= lo <= hi <= m \
            or (fl is not None and (fl.shape != (n,) or fl.dtype.kind not in "biuf")):
        f = 0.0 if fl is None else fl.astype(np.float32)[::step, None]
        return np.median(img[::step, lo:hi].astype(np.float32) - f, axis=0)
    f = np.zeros(n, np.float32) if fl is None else np.ascontiguousarray(fl, dtype=np.float32)
    return _strided_col_medians(img, int(step), int(lo), int(hi), f)


@njit(cache=True)
def _row_quantiles(img, first_bin, scale, q_lo, q_hi):
    """Per row, the ``q_lo`` and ``q_hi`` quantiles of ``img[i, first_bin:] * scale`` (0..256),
    from a 257-bin histogram (one pass a row; resolution one count of 256)."""
    n, m = img.shape
    lo = np.zeros(n)
    hi = np.zeros(n)
    hist = np.zeros(258, np.int64)
    cnt = m - first_bin
    if cnt <= 0:
        return lo, hi
    k_lo = int(q_lo * (cnt - 1))
    k_hi = int(q_hi * (cnt - 1))
    for i in range(n):
        _fill_hist(hist, img, i, first_bin, m, scale)
        lo[i], hi[i] = _hist_quantiles(hist, k_lo, k_hi)
    return lo, hi


def ringing_end(scan: PolarImage, params: SegmentParams = SegmentParams(), noise=None) -> float:
    """How far the transducer's ringing reaches in a scan (metres, the blanking of
    ``auto_blanking``): ringing is in every beam at the same ranges, so the blanking ends at the
    first bin beyond ``min_blanking_m`` where the median over beams of (value - the beam's noise
    floor) falls to one noise spread (:func:`noise_levels`), plus three bins; never beyond the
    document's blanking (``blanking_m``, capped at ``max_blanking_fraction`` of the range).
    ``noise``: the scan's :func:`noise_levels` when already computed."""
    cap = blanking(scan.ranges, params)
    if not params.auto_blanking:
        return cap
    lo = first_bin(scan.ranges, min(params.min_blanking_m, cap))
    hi = first_bin(scan.ranges, cap)
    if hi <= lo or scan.n_beams == 0:
        return cap
    img = scan.intensities
    step = max(1, img.shape[0] // 32)
    floor, thr = noise if noise is not None else noise_levels(scan, params)
    spread = float(np.median(thr - floor)) / max(params.noise_k, 1e-9)
    excess = _col_medians_over_floor(img, step, lo, hi, floor)
    below = np.nonzero(excess <= spread)[0]
    if len(below) == 0:
        return cap
    j = min(lo + int(below[0]) + 3, hi)
    return float(min(scan.ranges[j] if j < len(scan.ranges) else cap, cap))


@njit(cache=True)
def _dering_u8(img, lo, hi, floor, k1, k2, spread, kfac):
    """:func:`dering` on uint8 data in place: per column of ``img[:, lo:hi]`` its ``k1``-th and
    ``k2``-th smallest values (median, upper quartile) by counting, then every bin re-expressed as
    the beam's floor plus its excess over the median in the column's spread (rounded, clipped)."""
    n = img.shape[0]
    hist = np.zeros(256, np.int64)
    for j in range(lo, hi):
        hist[:] = 0
        for i in range(n):
            hist[img[i, j]] += 1
        c = 0
        a = 0.0
        b = 0.0
        got1 = False
        for v in range(256):
            c += hist[v]
            if not got1 and c > k1:
                a = float(v)
                got1 = True
            if c > k2:
                b = float(v)
                break
        s_r = max(1.9 * (b - a), spread)
        g = (spread / s_r) * kfac
        for i in range(n):
            val = np.float32(floor[i]) + (np.float32(img[i, j]) - np.float32(a)) * np.float32(g)
            r = np.rint(val)
            img[i, j] = 0 if r < 0 else (255 if r > 255 else np.uint8(r))


def _dering_zone(img: np.ndarray, lo: int, hi: int, floor: np.ndarray, spread: float, params: SegmentParams,
                 k: Optional[float] = None) -> None:
    """:func:`dering`'s re-expression of the bins ``lo:hi`` of every beam of ``img``, in place, a bin
    kept at ``k`` (default ``params.dering_k``) of its range's spreads across beams."""
    if hi - lo < 1:
        return
    # the spread across beams from the quartile (x 1.9: the 90th percentile's distance for a
    # normal spread), so that a near wall filling up to a quarter of the beams does not widen it
    n = img.shape[0]
    k50, k75 = (n - 1) // 2, (3 * (n - 1)) // 4
    kfac = params.noise_k / max(params.dering_k if k is None else k, 1e-9)
    if img.dtype == np.uint8:                      # by counting, in one compiled pass
        fl = np.broadcast_to(np.asarray(floor, dtype=np.float32), (n,))     # one floor a beam, or says why not
        _dering_u8(img, lo, hi, np.ascontiguousarray(fl), k50, k75, float(spread), float(kfac))
        return
    zone = img[:, lo:hi]
    part = np.partition(zone, (k50, k75), axis=0)   # one partial sort for both order statistics
    q50, q75 = part[k50], part[k75]
    s_r = np.maximum(1.9 * (q75.astype(np.float32) - q50), spread).astype(np.float32)
    gain = (spread / s_r) * kfac
    new = floor[:, None].astype(np.float32) + (zone.astype(np.float32) - q50[None, :].astype(np.float32)) * gain[None, :]
    if np.issubdtype(img.dtype, np.integer):  # stored values stay stored values
        info = np.iinfo(img.dtype)
        new = np.clip(np.rint(new), info.min, info.max)
    img[:, lo:hi] = new


def _ring_zones(img: np.ndarray, start: int, floor: np.ndarray, spread: float, min_bins: int, pad: int = 2) -> list:
    """Runs of at least ``min_bins`` range bins from ``start`` on where the median over beams
    (every ``n // 32``-th) of value less the beam's floor exceeds one noise ``spread``: an echo
    from one range on every bearing that lasts (the floor met by the vertical beam), widened by
    ``pad`` bins (see :func:`_profile_zones`)."""
    n, m = img.shape
    if m - start < 2 or n < 8:
        return []
    step = max(1, n // 32)
    on = _col_medians_over_floor(img, step, start, m, floor) > spread
    return _runs(on, start, m, pad, min_bins) if on.any() else []


def floor_rule_applies(scan: PolarImage, params: SegmentParams) -> bool:
    """Whether :class:`SegmentParams` ``dering_rings`` acts on ``scan``: with ``dering`` (noise
    levels, ringing blanking), at least ``dering_min_beams`` beams over at least
    ``ring_min_coverage_deg`` of bearing."""
    if not (params.dering_rings and params.dering and params.level == "noise" and params.auto_blanking):
        return False
    if scan.n_beams < params.dering_min_beams:
        return False
    if len(scan.bearings) == 0:
        return False
    return math.degrees(_unwrapped_cover(np.ascontiguousarray(scan.bearings, dtype=np.float64))) \
        >= params.ring_min_coverage_deg


@njit(cache=True)
def _unwrap_correction(d):
    """What ``np.unwrap`` adds to the angles after a step ``d`` between consecutive ones: the
    whole turns beyond pi taken out (0 for a step under pi; a step of exactly pi keeps its sign)."""
    if not abs(d) >= math.pi:             # (a NaN step corrects nothing, as in numpy)
        return 0.0
    dd = (d + math.pi) % (2 * math.pi) - math.pi
    if dd == -math.pi and d > 0:
        dd = math.pi
    return dd - d


@njit(cache=True)
def _unwrapped_cover(bearings):
    """The span of ``np.unwrap(bearings)`` plus the median of its absolute steps (radians), with
    numpy's unwrap rule and its sequential sum of corrections."""
    n = len(bearings)
    if n == 0:
        return 0.0
    u = np.empty(n)
    u[0] = bearings[0]
    corr = 0.0
    for t in range(1, n):
        corr += _unwrap_correction(bearings[t] - bearings[t - 1])
        u[t] = bearings[t] + corr
    span = u.max() - u.min()
    if n < 2:
        return span
    return span + np.median(np.abs(u[1:] - u[:-1]))


def floor_min_bins(scan: PolarImage, params: SegmentParams) -> int:
    """The fewest range bins of a floor echo's zone: ``floor_min_m`` (at most 5 % of the range)."""
    r = np.asarray(scan.ranges, dtype=float)
    if len(r) < 2:
        return 1
    dr = float(r[1] - r[0]) or 1.0
    length = min(params.floor_min_m, 0.05 * float(r[-1] + dr / 2))
    return max(2, int(math.ceil(length / abs(dr))))


def dering(scan: PolarImage, levels, params: SegmentParams = SegmentParams(), noise=None) -> tuple[PolarImage, tuple]:
    """See through the transducer's ringing (beyond the document; ``SegmentParams.dering``).

    A wall nearer than the ringing's end (a sonar a metre from a tank wall) echoes only there when
    the wall is smooth, and :func:`ringing_end`'s blanking hides it. The ringing is the same in
    every beam at a given range (the transducer rings whatever it points at), a wall's echo is
    confined to the bearings that face it. So between ``min_blanking_m`` and the ringing's end
    each bin is re-expressed as the beam's noise floor plus ``(v - m) s / max(s_r, s)``, where
    ``m`` is the median over beams of that range, ``s_r`` its spread across beams (1.9 times
    the upper quartile less the median) and ``s`` the scan's noise spread, scaled by ``noise_k /
    dering_k``: the ordinary object level (floor plus ``noise_k`` spreads) then asks a bin to stand
    ``dering_k`` of its own range's spreads above the ringing, and the rings (the same range in
    every beam) vanish with it. Returns the scan
    with those bins replaced (rounded and clipped to the stored type's range for integer data)
    and the levels with the blanking moved to ``min_blanking_m``. ``noise``: the scan's
    :func:`noise_levels` when already computed. Scans with fewer than ``dering_min_beams`` beams,
    fixed levels or no ringing are returned unchanged.

    >>> scan2, levels2 = dering(scan, scan_levels(scan))        # doctest: +SKIP
    """
    thr, blank = levels
    if not (params.dering and params.level == "noise" and params.auto_blanking) \
            or scan.n_beams < params.dering_min_beams:
        return scan, levels
    lo_m = min(params.min_blanking_m, blank)
    lo, hi = first_bin(scan.ranges, lo_m), first_bin(scan.ranges, blank)
    ringing = hi - lo >= 2
    floors = floor_rule_applies(scan, params)
    if not (ringing or floors):
        return scan, levels
    floor, thr_n = noise if noise is not None else noise_levels(scan, params)
    spread = float(np.median(thr_n - floor)) / max(params.noise_k, 1e-9)
    if not spread > 0:
        return scan, levels
    zones = [(lo, hi, params.dering_k)] if ringing else []
    if floors:
        fk = params.dering_k if params.floor_k is None else params.floor_k
        zones += [(a, b, fk) for a, b in _ring_zones(scan.intensities, max(lo, hi), floor, spread,
                                                     floor_min_bins(scan, params))]
    if not zones:
        return scan, levels
    img = np.array(scan.intensities, copy=True)
    for a, b, k in zones:
        _dering_zone(img, a, b, floor, spread, params, k)
    return replace(scan, intensities=img), (thr, float(lo_m) if ringing else blank)


def scan_blanking(scan: PolarImage, params: SegmentParams = SegmentParams()) -> float:
    """The blanking range in force for a scan: :func:`ringing_end` with ``auto_blanking``, else
    the document's (capped) blanking."""
    return ringing_end(scan, params) if params.auto_blanking else blanking(scan.ranges, params)


def _ring_like_groups(beam: np.ndarray, r: np.ndarray, bear: np.ndarray, gap: int, min_r2: float) -> np.ndarray:
    """Which returns of a candidate ring band belong to runs of consecutive beams whose ranges do
    NOT follow a wall's "smile" (a wall seen near normal incidence: range ``d / cos(phi)``, a
    parabola in bearing about its foot; a ring: one range with speckle around it)."""
    beam = np.asarray(beam, dtype=np.int64)
    order = np.argsort(beam, kind="stable")
    return _ring_like_runs(beam, np.asarray(r, dtype=np.float64), np.asarray(bear, dtype=np.float64), order,
                           int(gap), float(min_r2))


@njit(cache=True)
def _ring_like_runs(beam, r, bear, order, gap, min_r2):
    """:func:`_ring_like_groups` on the returns in beam ``order``: per run of beams at most ``gap``
    apart (runs under 8 returns are ring-like), the least-squares parabola ``r = c0 + c1 ph + c2
    ph^2`` in the unwrapped, centred bearing ``ph`` (its 3 x 3 normal equations); a run whose fit
    explains at least ``min_r2`` of the ranges' variance with a minimum (``c2 > 0``) is a wall."""
    n = len(order)
    keep = np.zeros(n, np.bool_)
    ph = np.empty(n)
    start = 0
    for q in range(1, n + 1):
        if q < n and beam[order[q]] - beam[order[q - 1]] <= gap:
            continue
        m = q - start
        if m < 8:
            for t in range(start, q):
                keep[order[t]] = True
            start = q
            continue
        # unwrap the bearings of the run (as numpy's unwrap: steps beyond pi lose whole turns)
        ph[0] = bear[order[start]]
        corr = 0.0
        for t in range(1, m):
            corr += _unwrap_correction(bear[order[start + t]] - bear[order[start + t - 1]])
            ph[t] = bear[order[start + t]] + corr
        mean = 0.0
        for t in range(m):
            mean += ph[t]
        mean /= m
        s0 = float(m)
        s2 = s3 = s4 = 0.0
        r0 = r1 = r2s = 0.0
        rm = 0.0
        for t in range(m):
            x = ph[t] - mean
            ph[t] = x
            x2 = x * x
            s2 += x2
            s3 += x2 * x
            s4 += x2 * x2
            rr = r[order[start + t]]
            r0 += rr
            r1 += rr * x
            r2s += rr * x2
            rm += rr
        rm /= m
        # the 3 x 3 system [[s0, 0, s2], [0, s2, s3], [s2, s3, s4]] c = [r0, r1, r2s] by Cramer's rule
        det = s0 * (s2 * s4 - s3 * s3) - s2 * (s2 * s2)
        wall = False
        if det != 0.0 and math.isfinite(det):
            c0 = (r0 * (s2 * s4 - s3 * s3) + s2 * (r1 * s3 - s2 * r2s)) / det
            c1 = (s0 * (r1 * s4 - s3 * r2s) + s2 * (r0 * s3 - s2 * r1)) / det
            c2 = (s0 * (s2 * r2s - s3 * r1) - r0 * s2 * s2) / det
            ss = 0.0
            var = 0.0
            for t in range(m):
                x = ph[t]
                rr = r[order[start + t]]
                e = rr - (c0 + c1 * x + c2 * x * x)
                ss += e * e
                var += (rr - rm) * (rr - rm)
            var /= m
            r2 = 1.0 - (ss / m) / var if var > 0 else 0.0
            wall = r2 >= min_r2 and c2 > 0
        for t in range(start, q):
            keep[order[t]] = not wall
        start = q
    return keep


def ring_ranges(ret: "Returns", bin_length: float, params: SegmentParams = SegmentParams(),
                max_rings: int = 3, range_max_m: Optional[float] = None) -> list[tuple[float, float]]:
    """Range bands ``(lo, hi)`` of the surface and bottom rings among a scan's returns (see
    :class:`SegmentParams`): up to ``max_rings`` ranges at which the returns of beams spread over
    at least ``ring_min_coverage_deg`` of bearing agree within ``ring_halfwidth_m``, not counting
    runs of beams whose ranges trace a wall's smile (:func:`_ring_like_groups`)."""
    if not params.ring_filter or len(ret) < 10:
        return []
    r = np.asarray(ret.range, dtype=float)
    b = np.asarray(ret.beam)
    bear = np.asarray(ret.bearing, dtype=float)
    steps = np.abs(wrap_pi(np.diff(bear[np.argsort(b, kind="stable")])))
    steps = steps[steps > 1e-9]
    step = float(np.median(steps)) if len(steps) else 0.0
    if not step > 0:
        return []
    need = math.radians(params.ring_min_coverage_deg) / step
    k = min(1.0, range_max_m / 10.0) if range_max_m else 1.0     # tolerances written for 10 m
    w = max(params.ring_halfwidth_m * k, 2.0 * bin_length)
    pad = params.ring_pad_m * k
    alive = np.ones(len(r), bool)
    out = []
    for _ in range(max_rings):
        idx = np.nonzero(alive)[0]
        if len(idx) < need:
            break
        order = idx[np.argsort(r[idx])]
        rs = r[order]
        hi = np.searchsorted(rs, rs + 2 * w, side="right")
        counts = hi - np.arange(len(rs))
        k = int(np.argmax(counts))
        if counts[k] < need:
            break
        sel = order[k:hi[k]]
        ringy = _ring_like_groups(b[sel], r[sel], bear[sel], gap=3, min_r2=params.ring_smile_r2)
        lo_r, hi_r = float(rs[k]), float(rs[hi[k] - 1])
        band = (r >= lo_r - pad) & (r <= hi_r + pad)
        alive &= ~band
        if len(np.unique(b[sel][ringy])) >= need:
            out.append((lo_r - pad, hi_r + pad))
    return out


def ring_spared_beams(ret: "Returns", rings: list[tuple[float, float]], n_beams: int,
                      params: SegmentParams = SegmentParams()) -> np.ndarray:
    """Beams whose return inside a ring band belongs to a wall's smile (:func:`_ring_like_groups`):
    a wall seen near normal incidence at the ring's range. :func:`mask_rings` leaves them alone, so
    that masking the ring does not cut the brightest part of that wall out."""
    spare = np.zeros(n_beams, bool)
    if not rings or len(ret) == 0:
        return spare
    r = np.asarray(ret.range, dtype=float)
    b = np.asarray(ret.beam)
    bear = np.asarray(ret.bearing, dtype=float)
    for lo, hi in rings:
        sel = np.nonzero((r >= lo) & (r <= hi))[0]
        if len(sel) == 0:
            continue
        # runs of consecutive beams only: a ring's returns are scattered between the walls in
        # front of it, a wall's smile is every beam that faces it
        ringy = _ring_like_groups(b[sel], r[sel], bear[sel], gap=1, min_r2=params.ring_smile_r2)
        wall = b[sel][~ringy]
        spare[wall[(wall >= 0) & (wall < n_beams)]] = True
    return spare


def mask_rings(scan: PolarImage, rings: list[tuple[float, float]], spare: Optional[np.ndarray] = None) -> PolarImage:
    """The scan with the bins of the ring bands set to zero, in every beam but the ``spare`` ones
    (:func:`ring_spared_beams`)."""
    if not rings:
        return scan
    img = np.array(scan.intensities, copy=True)
    rows = slice(None) if spare is None else np.nonzero(~spare)[0]
    for lo, hi in rings:
        j0 = int(np.searchsorted(scan.ranges, lo, side="left"))
        j1 = int(np.searchsorted(scan.ranges, hi, side="right"))
        img[rows, j0:j1] = 0
    return replace(scan, intensities=img)


def _n_spread_segments(data, fb: int, params: SegmentParams) -> int:
    """How many range segments :func:`_segment_median_spread` takes: ``params.spread_segments``,
    each of at least 32 bins beyond the blanking; 0 when the beams are too short for two."""
    cnt = data.shape[1] - fb
    k = int(min(params.spread_segments, cnt // 32)) if cnt > 0 else 0
    return k if k > 1 and data.shape[0] > 0 else 0


def _segment_median_spread(data, fb: int, scale: float, params: SegmentParams, spreads=None):
    """The median over beams and ``params.spread_segments`` range segments (of at least 32 bins,
    beyond the blanking) of each segment's 90th percentile less its median, histogram units; None
    when the beams are too short for two segments. ``data``: the stored values (uint8) or the
    shifted values :func:`noise_levels` quantises with ``scale``; ``spreads``: the segments'
    spreads when already computed."""
    k = _n_spread_segments(data, fb, params)
    if k == 0:
        return None
    if spreads is None:
        spreads = _segment_spreads(data, fb, float(scale), k, 0.5, 0.9)
    return float(np.median(spreads))


def _profile_zones(data, fb: int, scale: float, spread: float, min_bins: int, pad: int = 2, q: float = 0.2) -> list:
    """Runs of at least ``min_bins`` range bins (beyond ``fb``) where the median over beams (every
    ``n // 32``-th) stands more than one ``spread`` (histogram units) over the ``q`` quantile of that
    median along range: an echo from one range on every bearing that lasts (the floor met by the
    vertical beam), not the noise, nor a wall (a thin band, even where it lies at one range on
    every beam: a round tank, a sector square on to a wall). Each run widened by ``pad`` bins;
    ``[(a, b), ...]``."""
    n, m = data.shape
    if m - fb < 8 or n < 8:
        return []
    step = max(1, n // 32)
    if data.dtype == np.uint8:        # halves of counts: exact in float32
        prof = _col_medians_over_floor(data, step, fb, m, None).astype(np.float64) * scale
    else:
        prof = np.median(data[::step, fb:], axis=0).astype(np.float64) * scale
    on = prof > np.quantile(prof, q) + spread
    if not on.any():
        return []
    return _runs(on, fb, m, pad, min_bins)


def _runs(on: np.ndarray, start: int, m: int, pad: int, min_bins: int = 1) -> list:
    """The runs of ``on`` (indices from ``start``), those less than ``min_bins // 2`` apart joined
    (an echo fading along range crosses the level on and off at its tail), those of at least
    ``min_bins`` kept, each widened by ``pad`` within ``start..m``, overlapping ones merged."""
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
    joined = []
    gap = max(0, min_bins // 2)
    for a, b in zip(edges[::2], edges[1::2]):
        if joined and a - joined[-1][1] <= gap:
            joined[-1] = (joined[-1][0], b)
        else:
            joined.append((a, b))
    out = []
    for a, b in joined:
        if b - a < min_bins:
            continue
        a, b = max(start, start + int(a) - pad), min(m, start + int(b) + pad)
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return out


def noise_levels(scan: PolarImage, params: SegmentParams = SegmentParams()) -> tuple[np.ndarray, np.ndarray]:
    """The adaptive levels of ``level="noise"``: per beam, its noise floor and object threshold
    (stored units), from the bins beyond the blanking range (see the module docstring).

    >>> floor, thr = noise_levels(scan)           # doctest: +SKIP
    """
    img = scan.intensities
    fb = first_bin(scan.ranges, blanking(scan.ranges, params))
    lo_v = 0.0
    if img.dtype == np.uint8:
        full = 255.0
    else:
        full = float(getattr(scan.settings, "max_value", None) or 255.0)
        vmax = float(np.nanmax(img)) if img.size else 0.0
        if np.issubdtype(img.dtype, np.integer):
            if vmax > full:           # 16-bit data whose settings claim 8-bit: the type's range
                full = float(np.iinfo(img.dtype).max)
        else:                         # floats: the data's own span (dB may be negative, 0..1, ...)
            lo_v = float(np.nanmin(img)) if img.size else 0.0
            lo_v = min(lo_v, 0.0)
            full = max(vmax - lo_v, 1e-12) if not (0.0 <= lo_v and vmax <= full and vmax > 1.0) else full
    if img.dtype == np.uint8:
        scale = 1.0
        data = np.ascontiguousarray(img)
        q50, q90, spreads = _row_and_segment_quantiles_u8(data, fb, _n_spread_segments(data, fb, params), 0.5, 0.9)
    else:
        spreads = None
        scale = 256.0 / full
        data = np.ascontiguousarray(img, dtype=np.float64) - lo_v if lo_v != 0.0 else np.ascontiguousarray(img)
        data = np.nan_to_num(data, nan=0.0) if data.dtype.kind == "f" else data
        q50, q90 = _row_quantiles(data, fb, scale, 0.5, 0.9)
    seg = _segment_median_spread(data, fb, scale, params, spreads)
    if seg is not None and len(q50) and floor_rule_applies(scan, params):
        # an echo from one range on every bearing (the tank's floor) is no noise: the floor and
        # spread from the other bins, as long as it leaves a fifth of the beam
        zones = _profile_zones(data, fb, scale, max(seg, params.min_spread * 255.0), floor_min_bins(scan, params))
        if zones:
            cols = np.zeros(data.shape[1], np.bool_)
            cols[fb:] = True
            for a, b in zones:
                cols[a:b] = False
            if cols.sum() >= 0.2 * (data.shape[1] - fb) and cols.sum() >= 16:
                q50, q90 = _row_quantiles(np.ascontiguousarray(data[:, cols]), 0, float(scale), 0.5, 0.9)
    spread = float(np.median(q90 - q50)) if len(q50) else 0.0
    if seg is not None:
        spread = min(spread, params.spread_segment_factor * seg)
    spread = max(spread, params.min_spread * 256.0 * (255.0 / 256.0 if scale == 1.0 else 1.0))
    floor = q50 / scale + lo_v
    return floor, (q50 + params.noise_k * spread) / scale + lo_v


def scan_levels(scan: PolarImage, params: SegmentParams = SegmentParams(), noise=None) -> tuple[np.ndarray, float]:
    """The object threshold of every beam (stored units) and the blanking range (metres) in
    force for a scan, computed once (:func:`object_thresholds`, :func:`scan_blanking`).
    ``noise``: the scan's :func:`noise_levels` when already computed."""
    if params.level == "noise":
        noise = noise if noise is not None else noise_levels(scan, params)
        thr = noise[1]
    else:
        noise = None
        thr = object_thresholds(scan, params)
    if params.auto_blanking:
        blank = ringing_end(scan, params, noise=noise)
    else:
        blank = blanking(scan.ranges, params)
    return thr, blank


def object_thresholds(scan: PolarImage, params: SegmentParams = SegmentParams()) -> np.ndarray:
    """The object threshold of every beam, in stored units (``level`` ``"noise"`` or ``"fixed"``)."""
    n = scan.intensities.shape[0]
    if params.level == "noise":
        return noise_levels(scan, params)[1]
    if params.level != "fixed":
        raise ValueError(f"SegmentParams.level must be noise or fixed, not {params.level!r}")
    thr = counts_threshold(params.object_db, _db_per_count(scan, params), _db_offset(scan, params))
    if np.issubdtype(scan.intensities.dtype, np.integer):
        thr = math.ceil(thr)          # v >= thr  <=>  v >= ceil(thr) for integer values
    return np.full(n, float(thr))


def cfar_mask(scan: PolarImage, params: SegmentParams = SegmentParams(), blank_m: Optional[float] = None) -> np.ndarray:
    """Cell-averaging CFAR along each beam (boolean mask of detections).

    Stored values are treated as dB (``value * db_per_count``) and turned into linear power; a cell
    is a detection when its power exceeds ``alpha`` times the mean of ``cfar_train`` training cells
    on each side (``cfar_guard`` guard cells skipped), ``alpha = N (Pfa^(-1/N) - 1)`` for
    exponentially distributed power (Rayleigh amplitude), and it is above the noise threshold.
    """
    dpc = _db_per_count(scan, params)
    power = np.power(10.0, (scan.intensities.astype(np.float64) * dpc + _db_offset(scan, params)) / 10.0)
    n_train = 2 * params.cfar_train
    alpha = n_train * (params.cfar_pfa ** (-1.0 / n_train) - 1.0)
    if params.level == "noise":
        # the floor: half-way from the scan's noise floor to the adaptive object threshold
        nf, thr = noise_levels(scan, params)
        floor = 10.0 ** ((float(np.median(0.5 * (nf + thr))) * dpc + _db_offset(scan, params)) / 10.0)
    else:
        floor = 10.0 ** (params.noise_db / 10.0)
    if blank_m is None:
        blank_m = scan_blanking(scan, params)
    return _cfar_rows(power, first_bin(scan.ranges, blank_m), params.cfar_train, params.cfar_guard,
                      alpha, floor)


def segment_beams(scan: PolarImage, params: SegmentParams = SegmentParams(), levels=None, floor=None,
                  link: bool = True) -> Returns:
    """Segment every beam of a scan; returns the kept returns in beam order.

    Document A, "Data segmentation": blanking, the object threshold (the document's 22 dB with
    ``level="fixed"``; each beam's noise floor plus a margin by default), the highest return per
    beam, moved to its echo's first peak (``SegmentParams.first_peak_share``; 0: the highest bin
    stays). ``levels``: the scan's :func:`scan_levels` when already computed; ``floor``: each
    beam's noise floor (:func:`noise_levels`; computed when needed and not given), for the linked
    returns' level and the first peaks; ``link``: link returns from beam to beam
    (``SegmentParams.link_k``, :func:`link_returns`: ``link=False`` and then :func:`link_returns`
    give the same returns).
    """
    thr, blank = levels if levels is not None else scan_levels(scan, params)
    fb = first_bin(scan.ranges, blank)
    img = scan.intensities
    linking = link and params.method == "max" and links_apply(params)
    if floor is None and params.level == "noise" and (linking or _peak_moves(params)):
        floor = noise_levels(scan, params)[0]
    base = _peak_base(scan, params, floor)
    if params.method == "max":
        cols = _max_per_beam(img, fb, thr)
        rows = np.nonzero(cols >= 0)[0]
        cols[rows] = first_peaks(img, rows, cols[rows], base, fb, params, float(scan.bin_length))
        if linking:
            cols = _linked_first_peaks(scan, params, cols, fb, thr, floor, base)
        rows = np.nonzero(cols >= 0)[0]
        cols = cols[rows]
    elif params.method == "local_maxima":
        sep = max(1, int(round(params.min_separation_m / scan.bin_length)))
        rows, cols = _local_maxima(img, fb, thr, int(params.max_returns), sep)
    elif params.method == "cfar":
        det = cfar_mask(scan, params, blank)  # adaptive: replaces the fixed object threshold
        masked = np.where(det, img.astype(np.int32), -1)
        cols = masked.argmax(axis=1)
        rows = np.nonzero(masked[np.arange(len(cols)), cols] >= 0)[0]
        cols = cols[rows]
    else:
        raise ValueError(f"SegmentParams.method must be max, local_maxima or cfar, not {params.method!r}")
    if params.method == "cfar":
        cols = first_peaks(img, rows, cols, base, fb, params, float(scan.bin_length))
    return _returns(scan, params, rows, cols, blank)


def _peak_moves(params: SegmentParams) -> bool:
    """Whether the returns move to their echo's first peak (``first_peak_share``; not for
    ``local_maxima``, whose every maximum is a return)."""
    return params.first_peak_share > 0 and params.method != "local_maxima"


def _peak_base(scan: PolarImage, params: SegmentParams, floor):
    """What :func:`first_peaks` measures an echo's excess from: each beam's noise floor with the
    noise levels (``floor``, or computed), the document's 13 dB noise threshold with the fixed
    ones. None when the returns do not move (:func:`_peak_moves`)."""
    if not _peak_moves(params):
        return None
    if params.level == "noise":
        return floor if floor is not None else noise_levels(scan, params)[0]
    return counts_threshold(params.noise_db, _db_per_count(scan, params), _db_offset(scan, params))


def _linked_first_peaks(scan: PolarImage, params: SegmentParams, cols, fb: int, thr, floor, base) -> np.ndarray:
    """:func:`_linked_cols` on per-beam columns whose returns have moved to their first peaks, the
    returns it adds moved as well (one way for :func:`segment_beams` and :func:`link_returns`)."""
    new = _linked_cols(scan, params, cols, fb, thr, floor)
    added = np.nonzero((new >= 0) & (cols < 0))[0]
    new[added] = first_peaks(scan.intensities, added, new[added], base, fb, params, float(scan.bin_length))
    return new


@njit(cache=True)
def _first_peaks_nb(img, rows, cols, base, first_bin, gap, share_echo, share_peak, min_shift):
    """:func:`first_peaks`' loop. A peak is a bin (or the first of a run of equal bins) over its
    nearer neighbour (inside the blanking too: a ringing tail falling across the blanking's edge is
    no peak) whose run is followed by a lower bin or the beam's end. A return whose echo holds a
    bin brighter than its own (a linked or CFAR return on a brighter echo's flank) stays."""
    out = cols.copy()
    m = img.shape[1]
    for n in range(len(rows)):
        i = rows[n]
        j = cols[n]
        v = float(img[i, j])
        if not v > base[n]:
            continue
        lo_v = base[n] + share_echo * (v - base[n])
        hi_v = base[n] + share_peak * (v - base[n])
        start = j                     # the echo's nearest bin at lo_v or more
        k = j
        g = 0
        brighter = False
        while k - 1 >= first_bin:
            k -= 1
            if float(img[i, k]) > v:
                brighter = True
                break
            if float(img[i, k]) >= lo_v:
                start = k
                g = 0
            else:
                g += 1
                if g > gap:
                    break
        if brighter:                  # the return is not its echo's highest bin: it stays
            continue
        for kk in range(start, j - min_shift + 1):
            c = float(img[i, kk])
            if not (hi_v <= c <= v) or (kk > 0 and float(img[i, kk - 1]) >= c):
                continue
            e = kk                    # the run of equal bins from kk, and the bin after it
            while e + 1 < m and float(img[i, e + 1]) == c:
                e += 1
            if e + 1 >= m or float(img[i, e + 1]) < c:
                out[n] = kk
                break
    return out


def first_peaks(img: np.ndarray, rows, cols, base, first_bin_: int, params: SegmentParams = SegmentParams(),
                bin_m: float = 0.0) -> np.ndarray:
    """The bins of the returns (``rows``, their bins ``cols``) moved to the first peak of their echo
    (``SegmentParams.first_peak_share``). ``base``: what the echo's excess is measured from, one
    value or one per row of ``img`` (each beam's noise floor; None: no move); ``bin_m``: the bins'
    length, which ``first_peak_min_m`` needs (0: a move of any length). ``cols`` itself when the
    share is 0."""
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    if not params.first_peak_share > 0 or len(rows) == 0 or img.ndim != 2 or base is None:
        return cols
    b = np.asarray(base, dtype=np.float64)
    if not (b.ndim == 0 or b.shape == (img.shape[0],)):
        raise ValueError(f"first_peaks: base must be one value or one per row ({img.shape[0]}), not shape {b.shape}")
    b = np.broadcast_to(b, (img.shape[0],))[rows]
    shift = max(1, int(math.ceil(params.first_peak_min_m / bin_m - 1e-9))) if bin_m > 0 else 1
    return _first_peaks_nb(np.ascontiguousarray(img), rows, cols, np.ascontiguousarray(b), int(first_bin_),
                           int(params.echo_gap_bins), float(params.echo_share), float(params.first_peak_share), shift)


def _returns(scan: PolarImage, params: SegmentParams, rows, cols, blank: float) -> Returns:
    img = scan.intensities
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    rng = scan.ranges[cols]
    if params.subbin and len(cols) and img.shape[1] > 2:
        rng = rng + subbin_offset(img, rows, cols) * scan.bin_length
    return Returns(beam=rows, bin=cols, range=rng, bearing=scan.bearings[rows],
                   intensity=img[rows, cols], time=scan.times[rows], blanking_m=float(blank))


def link_returns(scan: PolarImage, ret: Returns, params: SegmentParams = SegmentParams(), levels=None,
                 floor=None) -> Returns:
    """``ret`` (:func:`segment_beams` with ``link=False``, one return a beam) with the returns
    linked from beam to beam added (``SegmentParams.link_k``), each moved to its echo's first peak
    as :func:`segment_beams` moves them; ``ret`` itself when none is."""
    if not links_apply(params) or scan.n_beams < 2:
        return ret
    thr = (levels if levels is not None else scan_levels(scan, params))[0]
    if floor is None:
        floor = noise_levels(scan, params)[0]
    cols = np.full(scan.n_beams, -1, np.int64)
    cols[ret.beam] = ret.bin
    fb = first_bin(scan.ranges, ret.blanking_m)
    new = _linked_first_peaks(scan, params, cols, fb, thr, floor, _peak_base(scan, params, floor))
    if np.array_equal(new, cols):
        return ret
    rows = np.nonzero(new >= 0)[0]
    return _returns(scan, params, rows, new[rows], ret.blanking_m)


def subbin_offset(img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Offset (in bins, within +-0.5) of the vertex of the parabola through bins ``c-1, c, c+1``."""
    m = img.shape[1]
    c = np.clip(cols, 1, m - 2)
    a = img[rows, c - 1].astype(np.float64)
    b = img[rows, c].astype(np.float64)
    d = img[rows, c + 1].astype(np.float64)
    den = a - 2 * b + d
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den < 0, 0.5 * (a - d) / den, 0.0)
    off = np.where(c == cols, off, 0.0)
    return np.clip(off, -0.5, 0.5)


@dataclass(frozen=True)
class AverageParams:
    """Document A: "an averaging filter is further applied to achieve an even distribution of
    data points (Ribas et al., 2009)"; in Ribas's work, which the document follows, the averaging
    filter smooths the acoustic image to diminish the speckle before the returns are picked. The
    document gives no size. sonarkit:

    * ``bins`` x ``beams``: a box filter on the intensities (along each beam x across
      neighbouring beams) applied before the maximum is taken (1 x 1 = off). It removes
      single-bin speckle maxima without moving the wall echo. The pipeline picks the size per
      detector when none is given (``msis.pipeline.DEFAULT_AVERAGE``, chosen with
      ``sonarkit eval msis``): 5 x 1 for the walls, 5 x 3 for the sliding window.
    * ``range_window`` / ``gate_m``: optionally, a moving average of the picked ranges over
      consecutive beams, only over neighbours within ``gate_m`` (so a jump in range is kept).
      Off by default (1): it rounds corners, and document A's inward validation down to the
      pair next to the mid-point then rejects them.
    """

    bins: int = 5
    beams: int = 1
    range_window: int = 1
    gate_m: float = 0.3


def average_image(intensities: np.ndarray, params: AverageParams = AverageParams()) -> np.ndarray:
    """Box-filter the polar intensities (``bins`` along a beam x ``beams`` across), same dtype.

    Beams wrap round (a 360 degree scan's first and last beams are neighbours) only through the
    reflect border; pass a full scan's rows in bearing order for a strictly circular filter.
    """
    if params.bins <= 1 and params.beams <= 1:
        return intensities
    import cv2

    src = np.ascontiguousarray(intensities)
    if src.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        src = src.astype(np.float32)
    return cv2.blur(src, (int(params.bins), int(params.beams)), borderType=cv2.BORDER_REFLECT)


@njit(cache=True)
def _gated_average(r, half, gate, closed):
    n = len(r)
    out = np.empty(n)
    for i in range(n):
        s = 0.0
        c = 0
        for d in range(-half, half + 1):
            j = i + d
            if closed:
                j %= n
            elif j < 0 or j >= n:
                continue
            if abs(r[j] - r[i]) <= gate:
                s += r[j]
                c += 1
        out[i] = s / c
    return out


def average_ranges(ranges: np.ndarray, params: AverageParams = AverageParams(), closed: bool = False) -> np.ndarray:
    """Gated moving average of consecutive returns' ranges (see :class:`AverageParams`)."""
    r = np.asarray(ranges, dtype=np.float64)
    if params.range_window <= 1 or len(r) < 2:
        return r.copy()
    return _gated_average(r, int(params.range_window) // 2, float(params.gate_m), bool(closed))


def is_full_scan(bearings: np.ndarray) -> bool:
    """Does a scan cover the whole circle (so its point sequence is closed)?"""
    if len(bearings) < 3:
        return False
    total, median = _step_stats(np.ascontiguousarray(bearings, dtype=np.float64))
    return total + median >= 2 * math.pi - 1e-6


@njit(cache=True)
def _step_stats(bearings):
    """The sum and the median of the absolute wrapped steps between consecutive bearings."""
    n = len(bearings) - 1
    steps = np.empty(n)
    total = 0.0
    for i in range(n):
        d = (bearings[i + 1] - bearings[i] + math.pi) % (2 * math.pi) - math.pi
        steps[i] = abs(d)
        total += steps[i]
    return total, float(np.median(steps))
