"""Bottom tracking along a series of pings, and the depth corrections (beyond document D).

Document D estimates the range of one trace; a sounder's pings form a series in which the bed is
continuous. :func:`bottom_track`:

1. runs the one-trace chain on every ping (:func:`sonarkit.echo.range.estimate_ranges`, NN + MR by
   default), keeping each ping's candidates (the maxima the filters kept);
2. starts from a robust reference, the median of the first ``init_pings`` pings' ranges;
3. per ping, the ER filter with the reference as the expectation: the strongest candidate inside
   the gate ``max(gate_m, gate_frac x reference)`` is the bed; the reference is the running
   median of the last ``history`` accepted ranges;
4. with no candidate in the gate, the ping's own pick is an outlier (NaN, confidence 0) -- and is
   counted a **multipath lock** when it lies at about 2x (or 3x) the reference (the first echo is
   then weak or gone from this ping: the double must not be followed). A real change of depth
   (a step, a new bottom after a gap) is re-acquired when ``reacquire_pings`` consecutive
   outliers agree among themselves and are not at a multiple of the reference (at a multiple,
   ``lock_reacquire_factor`` times as many are needed).

The corrections (:func:`correct_depth`): the instrument converts time to range with the sound
speed it assumed (``EchoTraces.sound_speed``); with the true one, ``range x c_true / c_assumed``;
the transducer's depth below the surface (draft) is added, and an oblique beam's range is
projected on the vertical (``x sin(angle)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Optional, Sequence, Tuple

import numpy as np

from ..core.jit import njit
from .onset import OnsetParams, estimate_onsets
from .range import RangeParams, candidate_snr, estimate_ranges

__all__ = ["TrackParams", "TrackResult", "track", "bottom_track", "recording_params", "ringdown_end", "correct_depth",
           "sound_speed_factor", "return_length"]


@dataclass(frozen=True)
class TrackParams:
    """Bottom tracking (our choices; document D has one-trace ranges only).

    range: the one-trace chain's parameters.
    filters: the one-trace filters before tracking (NN + MR; ER is the tracker's gate).
    init_pings: pings whose median range starts the reference, 15.
    history: accepted ranges in the running median, 9.
    gate_m, gate_frac: the gate half width ``max(gate_m, gate_frac x reference)``, 0.3 m and 0.1.
    reacquire_pings: consecutive agreeing outliers that re-acquire a new depth, 8.
    lock_reacquire_factor: as many times more when they sit at a multiple of the reference, 5.
    multiple_tol_frac: "at about k x the reference" within this fraction, 0.12.
    sound_speed: the true sound speed (m/s); None: the instrument's own (no correction).
    transducer_depth_m: the draft added to depths; None: the traces' own.
    detector: the one-trace bed detector whose candidates are tracked: ``peak`` (document D's
        chain, :mod:`sonarkit.echo.range`), ``onset`` (the leading edge of an extended return,
        :mod:`sonarkit.echo.onset`) or ``auto`` (default): per recording, the peak chain unless it
        finds the bed in fewer than ``auto_min_found`` of the pings while the onset detector's
        track finds at least ``auto_gain`` times as many -- the signature of a bed that is the
        onset of a long bright return rather than a peak above the noise -- or unless the bed's
        return is long (:func:`return_length`, its median over the pings at least
        ``auto_long_m`` and ``auto_long_frac`` of the depth, with the onset's track finding the
        bed in at least ``auto_long_found`` of the pings): the peak of a return that stays bright
        over metres lies anywhere in it (real SL3 logs of an HDS unit at 11 m, a 3.9 m long
        return: the peak chain 0.8 and 2.3 m below the unit's depth, the onset 2-3 cm from it).
    onset: the onset detector's parameters.
    onset_blanking_m: the onset detector's blanking (m); None: ``range.blanking_m``. The onset's
        before window tolerates the ring-down's tail (a falling step), so it needs no margin
        beyond the ring-down's end.
    auto_min_found, auto_gain: 0.7 and 1.25.
    auto_long_m, auto_long_frac, auto_long_found: 1.0 m, 0.1 and 0.5 (ours, issue D's held-out
        check; a bed's return of a pulse and a footprint is decimetres long: metres are a plateau).
    method: ``dp`` (default): one cheapest path through all pings' candidates (Viterbi; a
        candidate costs -log(strength / the recording's typical bed), a skipped ping
        ``skip_cost``, a step within the gate its fraction of the gate, beyond it
        ``reacquire_pings``, x ``lock_reacquire_factor`` at a multiple; a candidate at 2x / 3x
        another of its ping at least ``skip_cost + multiple_penalty``), then a ``smooth_pings``
        running median; ``gate``: the running-median gate below (steps 2-4).
    max_gap, multiple_penalty, smooth_pings, skip_cost: 10 pings, 1, 9 pings, 1.
    multiple_base_frac: a candidate is another's double (at about 2x or 3x its range, within
        ``multiple_tol_frac``) only when that other is at least this share as strong, 0.5 (ours,
        issue D's held-out check): a double is weaker than its first echo. Without it, on three
        real 146 m-range SL3 logs the bed at 11 m, the strongest candidate, was taken for the
        double of a faint line at 5.8 m (or 3.6 m) and the path ran on the near field at 0.6 m
        (10.5 m from the unit's depth; 3.9-11.6 cm with it); the simulated profile runs keep their
        median errors and miss 0.0-0.6 points fewer pings.
    clear_snr: a candidate's strength in the DP is also measured against its own ping's noise
        level (:func:`~sonarkit.echo.range.candidate_snr`; the peak chain's median + 3 MAD, the
        onset's 3 robust sigma of its step response): ``-log min(1, max(strength / typical bed,
        snr / clear_snr))``, so a weak bed clearly above its ping's noise (a mud patch, a far bed)
        costs nothing and is not skipped, while noise-level candidates cost what they did. 4; 0
        turns it off.
    """

    range: RangeParams = field(default_factory=RangeParams)
    filters: Tuple[str, ...] = ("nn", "mr")
    init_pings: int = 15
    history: int = 9
    gate_m: float = 0.3
    gate_frac: float = 0.1
    reacquire_pings: int = 8
    lock_reacquire_factor: int = 5
    multiple_tol_frac: float = 0.12
    sound_speed: Optional[float] = None
    transducer_depth_m: Optional[float] = None
    detector: str = "auto"
    onset: OnsetParams = field(default_factory=OnsetParams)
    onset_blanking_m: Optional[float] = None
    auto_min_found: float = 0.7
    auto_gain: float = 1.25
    auto_long_m: float = 1.0
    auto_long_frac: float = 0.1
    auto_long_found: float = 0.5
    method: str = "dp"
    max_gap: int = 10
    multiple_penalty: float = 1.0
    smooth_pings: int = 9
    skip_cost: float = 1.0
    clear_snr: float = 4.0
    multiple_base_frac: float = 0.5


DETECTORS = ("auto", "peak", "onset")
METHODS = ("dp", "gate")


@dataclass
class TrackResult:
    """Per ping: ``range_m`` (beam range, NaN: none), ``depth_m`` (corrected), ``confidence``,
    ``single_m`` (the one-trace pick), ``lock`` (True where a jump to a multiple was rejected),
    ``detector`` (``peak`` or ``onset``: the one whose candidates were tracked)."""

    range_m: np.ndarray
    depth_m: np.ndarray
    confidence: np.ndarray
    single_m: np.ndarray
    lock: np.ndarray
    detector: str = "peak"


def sound_speed_factor(c_true: Optional[float], c_assumed: float) -> float:
    """``c_true / c_assumed`` (1 when either is unknown)."""
    if c_true is None or not (c_assumed and c_assumed > 0) or not (c_true > 0):
        return 1.0
    return float(c_true) / float(c_assumed)


def correct_depth(range_m, angle_rad=math.pi / 2, c_true: Optional[float] = None, c_assumed: float = 1500.0,
                  draft_m: float = 0.0):
    """Depth below the surface: ``range x c_true / c_assumed x sin(angle) + draft``."""
    r = np.asarray(range_m, float)
    return r * sound_speed_factor(c_true, c_assumed) * np.sin(np.asarray(angle_rad, float)) + draft_m


def _is_multiple(r, ref, tol_frac):
    for k in (2, 3):
        if abs(r - k * ref) <= tol_frac * k * ref:
            return True
    return False


def track(traces, params: TrackParams = TrackParams(), expected_m=None) -> TrackResult:
    """Track the bed through ``traces`` (an EchoTraces); ``expected_m``: an optional first
    reference (beam range, m) instead of the median of the first pings. ``params.detector``
    chooses whose candidates are tracked (``auto``: see :class:`TrackParams`)."""
    det = str(params.detector).lower()
    orp = params.range if params.onset_blanking_m is None else replace(params.range, blanking_m=params.onset_blanking_m)
    if det not in DETECTORS:
        raise ValueError(f"unknown detector {params.detector!r}; choose from {DETECTORS}")
    if det == "onset":
        return _track(traces, params, expected_m, estimate_onsets(traces, params.onset, orp, 12), "onset")
    res = _track(traces, params, expected_m, estimate_ranges(traces, params.range, params.filters,
                                                             max_candidates=12), "peak")
    P = traces.n_pings
    if det != "auto" or not P:
        return res

    def onset_track():
        return _track(traces, params, expected_m, estimate_onsets(traces, params.onset, orp, 12), "onset")

    n_peak = int(np.isfinite(res.range_m).sum())
    if n_peak < params.auto_min_found * P:
        alt = onset_track()
        return alt if np.isfinite(alt.range_m).sum() >= params.auto_gain * max(1, n_peak) else res

    def long_return(tr, r):
        L = return_length(tr, r)
        return np.isfinite(L) and L >= max(params.auto_long_m, params.auto_long_frac * float(np.nanmedian(r)))

    # (first on the one-trace onsets of a few pings: a peaked bed, the common case, costs no onset
    # track)
    idx = np.linspace(0, P - 1, min(P, 60)).round().astype(int)
    sub = traces.subset(idx)
    sub_onsets = np.where(np.isfinite(res.range_m[idx]), estimate_onsets(sub, params.onset, orp).range_m, np.nan)
    if long_return(sub, sub_onsets):
        alt = onset_track()
        if np.isfinite(alt.range_m).sum() >= params.auto_long_found * P and long_return(traces, alt.range_m):
            return alt
    return res


def return_length(traces, onset_m, max_pings: int = 60, before_m: Tuple[float, float] = (1.0, 0.2),
                  top_m: float = 1.0, smooth_m: float = 0.05) -> float:
    """The median length (m) of the bed's return over (at most ``max_pings``, evenly spread) pings
    with an onset: from its first sample past the onset above half-way, the run of the trace (a
    running mean over ``smooth_m``) above half-way between the water before it (the median over
    ``before_m``, 1.0 to 0.2 m before the onset) and the return's top (its maximum within
    ``top_m`` beyond the onset). NaN without a ping to measure."""
    from scipy.ndimage import uniform_filter1d

    idx = np.flatnonzero(np.isfinite(np.asarray(onset_m, float)))
    if len(idx) == 0:
        return math.nan
    idx = idx[np.linspace(0, len(idx) - 1, min(max_pings, len(idx))).round().astype(int)]
    out = []
    for i in idx:
        dr = float(traces.sample_m[i])
        n = int(traces.n_samples[i])
        if not dr > 0 or n < 8:
            continue
        r0 = float(traces.range_start_m[i]) if np.isfinite(traces.range_start_m[i]) else 0.0
        z = uniform_filter1d(np.asarray(traces.samples[i, :n], float), max(1, int(round(smooth_m / dr))),
                             mode="nearest")
        r = r0 + (np.arange(n) + 0.5) * dr
        o = float(onset_m[i])
        w = (r >= o - before_m[0]) & (r < o - before_m[1])
        j = int(np.searchsorted(r, o))
        top = z[j:j + max(1, int(round(top_m / dr))) + 1]
        if w.sum() < 3 or len(top) == 0:
            continue
        half = 0.5 * (float(np.median(z[w])) + float(top.max()))
        k0 = j + int(np.argmax(top >= half))             # the return's first sample above half
        above = z[k0:] >= half
        k = int(np.argmin(above)) if not above.all() else len(above)
        out.append(k * dr)
    return float(np.median(out)) if out else math.nan


def _track(traces, params, expected_m, b, detector) -> TrackResult:
    if params.method == "dp" and expected_m is None:
        return _track_dp(traces, params, b, detector)
    return _track_gate(traces, params, expected_m, b, detector)


def _multiples(cr, tol, ca=None, base_frac: float = 0.0):
    """(P, K) True where a candidate lies at about 2x or 3x another candidate of its ping (with
    ``ca``, one at least ``base_frac`` as strong as it: a double is weaker than its first echo, so
    a faint candidate at half a strong one's range is no first echo of it)."""
    m = np.zeros(cr.shape, bool)
    if cr.size == 0:
        return m
    with np.errstate(invalid="ignore"):
        for k in (2.0, 3.0):
            d = np.abs(cr[:, :, None] - k * cr[:, None, :]) <= tol * k * cr[:, None, :]
            if ca is not None and base_frac > 0:
                d &= ca[:, None, :] >= base_frac * ca[:, :, None]
            m |= np.nan_to_num(d, nan=False).astype(bool).any(axis=2)
    return m


def _track_dp(traces, params, b, detector) -> TrackResult:
    P = traces.n_pings
    cr = np.ascontiguousarray(b.cand_r, float)
    ca = np.ascontiguousarray(b.cand_a, float)
    fin = np.isfinite(cr)
    mult = _multiples(cr, params.multiple_tol_frac, ca, params.multiple_base_frac)
    # the recording's typical bed strength: the median over pings of the strongest candidate that
    # is not a multiple of another (a rising multipath train must not set the scale)
    pmax = np.where(fin & ~mult, ca, -np.inf).max(axis=1) if P else np.zeros(0)
    pmax = pmax[np.isfinite(pmax)]
    a_ref = float(np.median(pmax)) if len(pmax) else 1.0
    snr = np.nan_to_num(candidate_snr(b), nan=0.0)
    path = _dp_path(cr, ca, snr, float(params.clear_snr), mult, a_ref, float(params.gate_m), float(params.gate_frac), int(params.max_gap), float(params.skip_cost),
                    float(params.reacquire_pings), float(params.lock_reacquire_factor), float(params.multiple_penalty),
                    float(params.multiple_tol_frac)) if P else np.zeros(0, np.int64)
    rng = np.full(P, np.nan)
    conf = np.zeros(P)
    lock = np.zeros(P, bool)
    single = b.range_m
    on = path >= 0
    idx = np.nonzero(on)[0]
    rng[idx] = cr[idx, path[idx]]
    raw = rng.copy()
    h = max(0, int(params.smooth_pings)) // 2
    if h:
        # one ping's edge is noisy (speckle, a weed across it); the bed is continuous: each kept
        # range becomes the median of the kept ranges within +-h pings (a median keeps steps)
        for i in idx:
            w = raw[max(0, i - h): i + h + 1]
            rng[i] = float(np.median(w[np.isfinite(w)]))
    # the path's own running reference (median of the last kept ranges) for the confidence and locks
    ref = np.full(P, np.nan)
    hist: list = []
    for i in range(P):
        if hist:
            ref[i] = float(np.median(hist[-params.history:]))
        if on[i]:
            hist.append(rng[i])
    for i in range(P):
        s = single[i]
        if on[i]:
            c = b.confidence[i] if np.isfinite(s) and abs(s - raw[i]) < 1e-9 else 0.5 * b.confidence[i]
            rf = ref[i] if np.isfinite(ref[i]) else rng[i]
            gate = max(params.gate_m, params.gate_frac * rf)
            conf[i] = max(0.0, min(1.0, c if c > 0 else 0.3)) * (1.0 - 0.5 * min(1.0, abs(rng[i] - rf) / gate))
        elif np.isfinite(s) and np.isfinite(ref[i]):
            lock[i] = _is_multiple(s, ref[i], params.multiple_tol_frac)
    draft = traces.transducer_depth_m if params.transducer_depth_m is None else params.transducer_depth_m
    depth = correct_depth(rng, traces.angle_rad, params.sound_speed, traces.sound_speed, draft or 0.0)
    return TrackResult(rng, depth, conf, single, lock, detector)


def _track_gate(traces, params, expected_m, b, detector) -> TrackResult:
    P = traces.n_pings
    rng = np.full(P, np.nan)
    conf = np.zeros(P)
    lock = np.zeros(P, bool)
    single = b.range_m
    if expected_m is not None and np.isfinite(expected_m):
        ref0 = float(expected_m)
    else:
        first = single[: max(1, params.init_pings)]
        first = first[np.isfinite(first)]
        if len(first) == 0:
            fin = single[np.isfinite(single)]
            first = fin[: params.init_pings]
        ref0 = float(np.median(first)) if len(first) else math.nan
    hist: list = [ref0] if np.isfinite(ref0) else []
    pending: list = []
    for i in range(P):
        if not hist:
            if np.isfinite(single[i]):
                hist = [single[i]]
            else:
                continue
        ref = float(np.median(hist[-params.history:]))
        gate = max(params.gate_m, params.gate_frac * ref)
        cr, ca = b.cand_r[i], b.cand_a[i]
        ok = np.isfinite(cr) & (np.abs(cr - ref) <= gate)
        if ok.any():
            j = int(np.nonzero(ok)[0][np.argmax(ca[ok])])
            rng[i] = cr[j]
            c = b.confidence[i] if np.isfinite(single[i]) and abs(single[i] - cr[j]) < 1e-9 else 0.5 * b.confidence[i]
            conf[i] = max(0.0, min(1.0, c if c > 0 else 0.3)) * (1.0 - 0.5 * abs(cr[j] - ref) / gate)
            hist.append(float(cr[j]))
            pending = []
            continue
        s = single[i]
        if not np.isfinite(s):
            continue
        mult = _is_multiple(s, ref, params.multiple_tol_frac)
        lock[i] = mult
        pending.append(float(s))
        need = params.reacquire_pings * (params.lock_reacquire_factor if mult else 1)
        if len(pending) >= need:
            recent = np.asarray(pending[-need:])
            med = float(np.median(recent))
            if np.all(np.abs(recent - med) <= max(params.gate_m, params.gate_frac * med)):
                hist = list(recent[-params.history:])
                rng[i] = s
                conf[i] = 0.5 * b.confidence[i]
                lock[i] = False
                pending = []
    draft = traces.transducer_depth_m if params.transducer_depth_m is None else params.transducer_depth_m
    depth = correct_depth(rng, traces.angle_rad, params.sound_speed, traces.sound_speed, draft or 0.0)
    return TrackResult(rng, depth, conf, single, lock, detector)


@njit(cache=True)
def _dp_path(cand_r, cand_a, cand_snr, clear_snr, is_mult, a_ref, gate_m, gate_frac, max_gap, skip, restart, lock_factor,
             mult_pen, tol):
    """The cheapest path through the candidates (Viterbi); -1 where a ping is skipped."""
    P, K = cand_r.shape
    INF = 1e300
    D = np.full((P, K), INF)
    bp_i = np.full((P, K), -1, np.int64)       # the previous ping of the path (-1: a restart from F)
    bp_j = np.full((P, K), -1, np.int64)
    F = np.empty(P + 1)                        # F[i + 1]: the best path over pings 0..i, its end skipped or not
    Fj = np.full(P + 1, -1, np.int64)          # which candidate of ping i ends it (-1: ping i skipped)
    F[0] = 0.0
    for i in range(P):
        for j in range(K):
            r = cand_r[i, j]
            if not np.isfinite(r):
                continue
            a = cand_a[i, j]
            q = a / a_ref if a_ref > 0 else 1.0
            if clear_snr > 0:
                q = max(q, cand_snr[i, j] / clear_snr)
            e = -math.log(min(1.0, max(q, 1e-6)))
            if is_mult[i, j]:
                # at about twice or three times another candidate of the same ping: its double,
                # whatever its strength -- never better than no bed at all
                e = max(e, skip) + mult_pen
            best = F[i] + restart
            bi, bj = -1, -1
            for g in range(1, max_gap + 1):
                ip = i - g
                if ip < 0:
                    break
                for jp in range(K):
                    dp = D[ip, jp]
                    if dp >= INF:
                        continue
                    rp = cand_r[ip, jp]
                    gate = max(gate_m, gate_frac * min(r, rp)) * math.sqrt(g)
                    dr = abs(r - rp)
                    if dr <= gate:
                        c = dp + (g - 1) * skip + dr / gate
                    else:
                        mult = False
                        for k in (2.0, 3.0):
                            if abs(r - k * rp) <= tol * k * rp or abs(rp - k * r) <= tol * k * r:
                                mult = True
                        c = dp + (g - 1) * skip + restart * (lock_factor if mult else 1.0)
                    if c < best:
                        best = c
                        bi, bj = ip, jp
            D[i, j] = best + e
            bp_i[i, j] = bi
            bp_j[i, j] = bj
        # F: the ping skipped after the best path so far, or the path ends at one of ping i's candidates
        F[i + 1] = F[i] + skip
        Fj[i + 1] = -1
        for j in range(K):
            if D[i, j] < F[i + 1]:
                F[i + 1] = D[i, j]
                Fj[i + 1] = j
    # back through F and the pointers
    path = np.full(P, -1, np.int64)
    i = P - 1
    while i >= 0:
        j = Fj[i + 1]
        if j < 0:
            i -= 1
            continue
        # follow the path from (i, j) back to its restart
        while True:
            path[i] = j
            pi, pj = bp_i[i, j], bp_j[i, j]
            if pi < 0:
                i -= 1
                break
            i, j = pi, pj
        # from a restart at ping i + 1: continue from F[i + 1]
    return path


def bottom_track(traces, params: TrackParams = TrackParams()) -> Tuple[np.ndarray, np.ndarray]:
    """(depth_m, confidence) per ping: :func:`track`'s depth (NaN where no bottom is found)."""
    r = track(traces, params)
    return r.depth_m, r.confidence


def recording_params(traces, params: TrackParams = TrackParams()) -> TrackParams:
    """``params`` with the blanking set for this recording (what ``sonarkit echo depth`` runs):
    where the transducer's ring-down ends (:func:`ringdown_end`) when beyond ``params``'
    blanking, x 1.2 for the peak chain (a maximum on the ring-down's tail is not the bed), the end
    itself for the onset detector (its before window tolerates that tail: a falling step scores
    nothing), so a bed just beyond the ring-down keeps its leading edge."""
    blank = ringdown_end(traces)
    if blank > params.range.blanking_m:
        params = replace(params, range=replace(params.range, blanking_m=1.2 * blank), onset_blanking_m=blank)
    return params


def ringdown_end(traces, frac: float = 0.25, max_m: float = 1.5, smooth_m: float = 0.05) -> float:
    """Where the transducer's ring-down ends in a recording (m): the median trace over all pings
    (the bed moves from ping to ping and is smeared out of it; the ring-down stays) falls from its
    near-field peak to ``frac`` of the way down to the water column's level (its minimum within
    2 m). Beyond the document (its
    cable-robot head had a fixed blanking); a recreational sounder rings for 0.5-1 m. Never more
    than ``max_m``; 0 for fewer than 10 pings. The median trace is first smoothed by a running
    mean over ``smooth_m`` (0.05 m)."""
    P = traces.n_pings
    if P < 10:
        return 0.0
    n = int(np.min(traces.n_samples))
    if n < 8:
        return 0.0
    dr = float(np.nanmedian(traces.sample_m))
    if not dr > 0:
        return 0.0
    prof = np.median(traces.samples[:, :n].astype(np.float64), axis=0)
    # a running mean over smooth_m first: one bright sample (a DownScan log's sample 0) is not
    # the near-field peak, the ring-down's level is
    w = max(1, int(round(smooth_m / dr)))
    if w > 1 and n > w:
        prof = np.convolve(prof, np.ones(w) / w, mode="same")
    k_peak = int(np.argmax(prof[: max(int(1.0 / dr), 4)]))
    peak = float(prof[k_peak])
    # the water column's own level just beyond the ring-down (not the whole trace's median:
    # the noise far beyond the bed is lower than the water column near the transducer)
    floor = float(np.min(prof[k_peak: max(k_peak + 2, min(n, int(2.0 / dr)))]))
    if peak <= floor:
        return 0.0
    level = floor + frac * (peak - floor)
    below = np.nonzero(prof[k_peak:] <= level)[0]
    if not len(below):
        return 0.0
    return float(min((k_peak + below[0] + 1) * dr + float(np.nanmedian(traces.range_start_m)), max_m))
