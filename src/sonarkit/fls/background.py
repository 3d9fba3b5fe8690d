"""The acoustic-noise background model of document E (Sec. II.A, III.A, IV.A).

The background of a forward-looking sonar frame is low-intensity noise whose level "varies by angle
across the field of view", so one image-wide threshold does not describe it. Per bearing (a row of
our polar frames), a Gaussian is fitted to the intensity histogram of object-free training frames;
a pixel is background, with score 0.98, when it lies within 3 sigma of its bearing's mean::

    P_bg(a, r) = 0.98  if |I(a, r) - mu_a| < 3 sigma_a,  else 0

Everything runs on frames smoothed with a 5 x 5 Gaussian first (:func:`smooth`, Sec. II).

Beyond the document:

* :func:`fit_background_robust` estimates the model from frames that *do* hold objects (a user's
  recording with no training set; one frame is enough): per bearing, an iterated median / MAD with
  3-sigma clipping, so ground and obstacles do not bias it, then a running median across bearings.
* :func:`compare_histogram_fits` is the document's comparison of the Gaussian with an 8th-degree
  polynomial and an 8-term sum of sines by RMS error (Sec. III.A, Fig. 15-16).
* :func:`background_explained` is the document's BgFit measure, and :func:`background_roc` its ROC
  over the number of standard deviations (Fig. 18: from .01 to 17).
* A range profile (``BackgroundParams.range_profile``, on by default in :func:`fit_background`):
  the background's level also varies along the range (the transducer's ring-down in the first
  bins, a time-varied gain's error), which a per-bearing Gaussian cannot follow. The model is then
  ``mu_a p(r)`` and ``sigma_a p(r)``, ``p`` per range bin the median over the training frames'
  bearings of each pixel over its bearing's median (1 at the median bin), and the per-bearing
  Gaussian of the background test is fitted to the frames divided by it (``mu_p``, ``sigma_p``;
  the document's ``mu``, ``sigma`` are kept as the level the other models read). Without a profile
  (``profile`` None, as :func:`fit_background_robust` gives) the test is the document's.

Example
-------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> frames = rng.normal(40, 5, (3, 16, 200)).astype(np.float32)
>>> m = fit_background(frames, smoothed=True)
>>> bool(abs(m.mu.mean() - 40) < 1 and abs(m.sigma.mean() - 5) < 1)
True
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..core.jit import njit

__all__ = ["BackgroundParams", "BackgroundModel", "smooth", "fit_background", "fit_background_robust",
           "display_floor", "floor_clipped_rows", "floor_water_spread", "background_score", "background_inside", "background_explained", "background_roc", "compare_histogram_fits"]


@dataclass(frozen=True)
class BackgroundParams:
    """Document E, Sec. II.A (defaults are the document's).

    n_sigma: a pixel is background within ``n_sigma`` standard deviations of its bearing's mean (3).
    score: the background score of such a pixel (0.98, "determined from experimental results").
    hist_bins: bins of the per-bearing intensity histogram the Gaussian is fitted to (256: 8-bit
        images; ours, the document does not say).
    min_sigma: a floor on sigma, in intensity units (ours: keeps a constant column usable).
    robust_iter: iterations of the robust estimate's 3-sigma clipping (ours).
    robust_level: how :func:`fit_background_robust` finds each bearing's level (ours):
        ``"median"`` (the default) the median and MAD, clipped at 3 sigma ``robust_iter`` times;
        ``"lowest_mode"`` the lowest mode of the bearing's histogram that reaches a fifth of its
        highest, its sigma from the pixels below it (and within 3 of those sigmas above). The median
        takes whatever fills most of each bearing for the background: right where no ground is
        modelled (a tank's floor in an ARIS frame is what the objects stand out from), wrong where
        a bed seen from near range to the end of the range must be told from the water: the water's
        echo is the darkest mode of a bearing (shadows show the same noise floor), the bed's and the
        objects' lie above it. :class:`~sonarkit.fls.pipeline.ClassifyParams` ``ground_background``
        picks the level for frames whose ground is modelled.
    bearing_window: running-median window across bearings of the robust estimate (ours; 1: none).
    range_profile: :func:`fit_background` also fits the level's profile along the range (ours; see
        the module docstring); False: the document's per-bearing model.
    median_profile: :func:`fit_background_robust` by the median (``robust_level``) carries the
        water's range profile too, as the lowest mode does (ours, issue 9; False: the per-bearing
        Gaussian alone, the rule before). A frame whose bed brightens over part of the range (an
        ARIS frame's near tank floor) has a per-bearing spread several times the spread at any one
        range, and that spread floors the obstacles' local spread: on the ARIS water-tank frames
        (every 20th of the set) the profile raised the boxes found from 52.5 to 80.3 % (held out,
        the 93 frames 10 on: 46.6 to 73.6 %), at 3.64 instead of 1.83 obstacles outside a box a
        frame before the evidence floor (``ObstacleParams.min_evidence_m2``) took most of those away.
    """

    n_sigma: float = 3.0
    score: float = 0.98
    hist_bins: int = 256
    min_sigma: float = 0.5
    robust_iter: int = 4
    robust_level: str = "median"
    bearing_window: int = 9
    range_profile: bool = True
    median_profile: bool = True

    def __post_init__(self):
        if self.n_sigma <= 0 or not 0 < self.score <= 1 or self.hist_bins < 8 or self.bearing_window < 1:
            raise ValueError("BackgroundParams: n_sigma > 0, 0 < score <= 1, hist_bins >= 8, bearing_window >= 1")
        if self.robust_level not in ("lowest_mode", "median"):
            raise ValueError(f"BackgroundParams.robust_level must be 'lowest_mode' or 'median', not {self.robust_level!r}")


@dataclass
class BackgroundModel:
    """Per-bearing Gaussian: ``mu`` and ``sigma`` (n_beams,), fitted on ``n_frames`` frames at the
    bearings ``bearings`` (radians; used to carry the model to a frame of another beam count), and
    optionally a range ``profile`` (n_bins,) at the ranges ``profile_ranges`` with the per-bearing
    Gaussian of the frames divided by it, ``mu_p`` and ``sigma_p``: the background test is then
    ``|I / p(r) - mu_p| < k sigma_p`` (see the module docstring). ``mu`` and ``sigma`` stay the
    document's per-bearing fit, which the other models use as the background's level."""

    mu: np.ndarray
    sigma: np.ndarray
    bearings: np.ndarray
    n_frames: int = 0
    method: str = "histogram"
    profile: Optional[np.ndarray] = None
    profile_ranges: Optional[np.ndarray] = None
    mu_p: Optional[np.ndarray] = None
    sigma_p: Optional[np.ndarray] = None

    def for_bearings(self, bearings: np.ndarray, ranges: Optional[np.ndarray] = None) -> "BackgroundModel":
        """The model at other bearings (linear interpolation; the edge values beyond the span) and,
        given a frame's ``ranges``, its profile at those ranges."""
        bearings = np.asarray(bearings, dtype=float)
        same_b = bearings is self.bearings or (bearings.shape == self.bearings.shape
                                               and np.allclose(bearings, self.bearings))
        prof, pr = self.profile, self.profile_ranges
        if ranges is not None and prof is not None and pr is not None:
            ranges = np.asarray(ranges, dtype=float)
            if not (ranges.shape == pr.shape and np.allclose(ranges, pr)):
                prof, pr = np.interp(ranges, pr, prof), ranges
        if same_b and prof is self.profile:
            return self

        def at(v):
            return v if (v is None or same_b) else np.interp(bearings, self.bearings, v)

        return BackgroundModel(at(self.mu), at(self.sigma), bearings, self.n_frames, self.method, prof, pr,
                               at(self.mu_p), at(self.sigma_p))

    def test_arrays(self, n_bins: int):
        """``(profile or None, mu, sigma)`` of the background test on a frame of ``n_bins`` bins:
        the profiled Gaussian (the profile as float32) when the profile has that many bins, else the
        document's."""
        if self.profile is None or len(self.profile) != n_bins or self.mu_p is None or self.sigma_p is None:
            return None, self.mu, self.sigma
        return np.asarray(self.profile, dtype=np.float32), self.mu_p, self.sigma_p

    def to_dict(self) -> dict:
        d = {"mu": np.round(self.mu, 4).tolist(), "sigma": np.round(self.sigma, 4).tolist(),
             "bearings_deg": np.round(np.rad2deg(self.bearings), 6).tolist(), "n_frames": int(self.n_frames),
             "method": self.method}
        if self.profile is not None and self.mu_p is not None and self.sigma_p is not None:
            d["profile"] = np.round(self.profile, 5).tolist()
            d["mu_p"] = np.round(self.mu_p, 4).tolist()
            d["sigma_p"] = np.round(self.sigma_p, 4).tolist()
            if self.profile_ranges is not None:
                d["profile_ranges"] = np.round(self.profile_ranges, 5).tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "BackgroundModel":
        mu = np.asarray(d["mu"], dtype=float)
        sigma = np.asarray(d["sigma"], dtype=float)
        b = np.deg2rad(np.asarray(d["bearings_deg"], dtype=float))
        if not (mu.ndim == 1 and mu.shape == sigma.shape == b.shape and len(mu) >= 1):
            raise ValueError("background model: mu, sigma and bearings_deg need one entry per bearing")
        if len(b) > 1 and np.any(np.diff(b) <= 0):
            raise ValueError("background model: bearings_deg must be ascending")
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
            raise ValueError("background model: mu and sigma must be finite, sigma > 0")
        prof = pr = mp = sp = None
        if d.get("profile") is not None:
            prof = np.asarray(d["profile"], dtype=float)
            if prof.ndim != 1 or len(prof) < 1 or not np.all(np.isfinite(prof)) or not np.all(prof > 0):
                raise ValueError("background model: profile must be a list of positive numbers")
            mp = np.asarray(d.get("mu_p", []), dtype=float)
            sp = np.asarray(d.get("sigma_p", []), dtype=float)
            if not (mp.shape == sp.shape == mu.shape and np.all(np.isfinite(mp)) and np.all(np.isfinite(sp))
                    and np.all(sp > 0)):
                raise ValueError("background model: a profile needs mu_p and sigma_p, one finite entry per bearing")
            if d.get("profile_ranges") is not None:
                pr = np.asarray(d["profile_ranges"], dtype=float)
                if pr.shape != prof.shape or not np.all(np.isfinite(pr)) or (len(pr) > 1 and np.any(np.diff(pr) <= 0)):
                    raise ValueError("background model: profile_ranges needs one ascending entry per profile bin")
        return cls(mu, sigma, b, int(d.get("n_frames", 0)), str(d.get("method", "histogram")), prof, pr, mp, sp)


def smooth(polar: np.ndarray) -> np.ndarray:
    """The document's 5 x 5 Gaussian smoothing (Sec. II: "after smoothing with a 5x5 Gaussian
    filter"; OpenCV's sigma for a 5-tap kernel, 1.1 px), float32 out."""
    import cv2

    return cv2.GaussianBlur(np.ascontiguousarray(polar, dtype=np.float32), (5, 5), 0,
                            borderType=cv2.BORDER_REPLICATE)


def _stack(frames) -> np.ndarray:
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        return frames.astype(np.float32, copy=False)
    arrs = [np.asarray(getattr(f, "polar", f), dtype=np.float32) for f in frames]
    if not arrs:
        raise ValueError("no frames to fit a background to")
    if any(a.shape != arrs[0].shape for a in arrs):
        raise ValueError("background frames must share one shape")
    return np.stack(arrs)


def _gauss_fit_hist(counts: np.ndarray, centres: np.ndarray) -> tuple[float, float]:
    """Least-squares Gaussian ``a exp(-((x - b) / c)^2)`` to one histogram (document E, Sec.
    III.A); returns (mean, sigma) with sigma = c / sqrt(2)."""
    from scipy.optimize import curve_fit

    total = counts.sum()
    if total <= 0:
        return float("nan"), float("nan")
    m = float((counts * centres).sum() / total)
    s = float(np.sqrt(max((counts * (centres - m) ** 2).sum() / total, 1e-12)))
    try:
        p, _ = curve_fit(lambda x, a, b, c: a * np.exp(-((x - b) / c) ** 2), centres, counts,
                         p0=(counts.max(), m, max(s * np.sqrt(2), 1e-3)), maxfev=400)
        b, c = float(p[1]), abs(float(p[2]))
        if np.isfinite(b) and np.isfinite(c) and c > 0 and centres[0] - 3 * s <= b <= centres[-1] + 3 * s:
            return b, c / np.sqrt(2)
    except (RuntimeError, ValueError):
        pass
    return m, s


def fit_background(frames, masks=None, bearings: Optional[np.ndarray] = None,
                   params: BackgroundParams = BackgroundParams(), smoothed: bool = False,
                   ranges: Optional[np.ndarray] = None) -> BackgroundModel:
    """Document E, Sec. II.A / III.A: a Gaussian fitted to each bearing's intensity histogram of
    object-free training frames.

    frames: (F, n_beams, n_bins) array or a sequence of :class:`~sonarkit.core.fls.FLSFrame` or
        arrays; ``masks`` (same shape, True = annotated object, excluded: the document set "all
        annotated areas to 0"); pixels of intensity 0 (the image border) are excluded as in the
        document. ``smoothed``: the frames are already smoothed (else :func:`smooth` is applied).
        ``ranges``: the frames' range bins (for carrying the range profile to other frames; taken
        from the frames when they are :class:`FLSFrame`).

    The frames are read one at a time, twice (the levels' span and the range profile's sample,
    then the histograms), so ``frames`` and ``masks`` may be lazy sequences (``len`` and indexing)
    and a long training set needs the memory of a few frames, not of all of them (plus two
    ``(n_beams, hist_bins)`` int64 count tables: 4 MB at the defaults).
    """
    if isinstance(frames, np.ndarray) and frames.ndim != 3:
        raise ValueError("background frames: a (F, n_beams, n_bins) array or a sequence of frames")
    F = len(frames)
    if F == 0:
        raise ValueError("no frames to fit a background to")
    first = frames[0]
    f0 = first if not isinstance(frames, np.ndarray) else None
    if bearings is None:
        bearings = getattr(f0, "bearings", None)
    if ranges is None:
        ranges = getattr(f0, "ranges", None)
    shape = np.shape(getattr(first, "polar", first))
    if len(shape) != 2:
        raise ValueError("background frames must be 2-D (n_beams, n_bins)")
    nb, nr = shape
    del first
    if masks is not None and (isinstance(masks, np.ndarray) or not hasattr(masks, "__len__") or len(masks) != F):
        # one array (or anything else) of the frames' whole size, as np.asarray(...).reshape took it
        masks = np.asarray(masks, dtype=bool).reshape((F, nb, nr))

    def frame(k):
        f = frames[k]
        a = np.asarray(getattr(f, "polar", f), dtype=np.float32)
        if a.shape != shape:
            raise ValueError("background frames must share one shape")
        s = a if smoothed else smooth(a)
        v = s > 0
        if masks is not None:
            v &= ~np.asarray(masks[k], dtype=bool).reshape(s.shape)
        return s, v

    if bearings is None:
        bearings = np.linspace(-0.5, 0.5, nb)
    want_prof = bool(params.range_profile and nr >= 8)
    # pass 1: every pixel's maximum over the frames (the histograms' span) and the profile's sample
    # (every F // 16-th frame, 16 to 31 of them when there are more; at most 256 bearings of each)
    top = None
    f_step, b_step = max(1, F // 16), max(1, nb // 256)
    sample = []
    for k in range(F):
        s, v = frame(k)
        top = s.copy() if top is None else np.maximum(top, s)
        if want_prof and k % f_step == 0:
            sample.append(np.where(v[::b_step], s[::b_step], np.nan).astype(np.float32))
    prof = _profile_of_sample(np.stack(sample)) if want_prof else None
    edges = _edges(top, params)
    edges_p = _edges(top / prof[None, :], params) if prof is not None else None
    # pass 2: each bearing's histogram, frame by frame (np.histogram's bins)
    counts = np.zeros((nb, params.hist_bins), np.int64)
    counts_p = np.zeros((nb, params.hist_bins), np.int64) if prof is not None else None
    no_prof = np.ones(1, np.float32)
    for k in range(F):
        s, v = frame(k)
        _hist_rows_nb(s, v, edges, no_prof, False, counts)
        if prof is not None:
            _hist_rows_nb(s, v, edges_p, prof, True, counts_p)
    mu, sigma = _fit_counts(counts, edges, params)
    mu_p = sigma_p = pr = None
    if prof is not None:
        mu_p, sigma_p = _fit_counts(counts_p, edges_p, params)
        if ranges is not None and len(ranges) == nr:
            pr = np.asarray(ranges, dtype=float)
    return BackgroundModel(mu, sigma, np.asarray(bearings, dtype=float), F, "histogram",
                           None if prof is None else prof.astype(float), pr, mu_p, sigma_p)


def _edges(top: np.ndarray, params: BackgroundParams) -> np.ndarray:
    """The histograms' bin edges: ``params.hist_bins`` from 0 to the frames' brightest pixel (at
    least 1)."""
    hi = float(max(top.max(), 1.0))
    return np.linspace(0.0, hi, params.hist_bins + 1)


@njit(cache=True)
def _hist_rows_nb(s, v, edges, prof, use_prof, counts):
    """Adds to ``counts`` (n_rows, n_bins) each row's histogram of the values of ``s`` where ``v``
    (divided by ``prof`` along the row in float32, as numpy divides two float32 arrays, when
    ``use_prof``), in ``np.histogram``'s bins: ``edges[k] <= x < edges[k + 1]``, the last bin
    closed, the comparisons in float64."""
    nb, nr = s.shape
    n = len(edges) - 1
    e0 = edges[0]
    e1 = edges[n]
    scale = n / (e1 - e0) if e1 > e0 else 0.0
    for i in range(nb):
        for j in range(nr):
            if not v[i, j]:
                continue
            x = np.float64(s[i, j])
            if use_prof:
                x = np.float64(np.float32(x / np.float64(prof[j])))
            if not (x >= e0 and x <= e1):
                continue
            k = int((x - e0) * scale)
            if k > n - 1:
                k = n - 1
            if k < 0:
                k = 0
            while k > 0 and x < edges[k]:
                k -= 1
            while k < n - 1 and x >= edges[k + 1]:
                k += 1
            counts[i, k] += 1


def _fit_counts(counts: np.ndarray, edges: np.ndarray, params: BackgroundParams):
    """The per-bearing Gaussian fitted to each bearing's histogram ``counts[i]`` (fewer than 3
    pixels: none, filled from the neighbours), every bearing in one compiled pass
    (:func:`_gauss_fit_rows_nb`, the least squares of :func:`_gauss_fit_hist`)."""
    centres = 0.5 * (edges[1:] + edges[:-1])
    mu, sigma = _fit_rows(counts, centres)
    return _fill(mu, sigma, params)


def _fit_rows(counts: np.ndarray, centres: np.ndarray) -> tuple:
    """(mean, sigma) per row of ``counts``: :func:`_gauss_fit_rows_nb`, and the rows it did not
    see converge (a few in a hundred of hard shapes: a one-bin spike beside a wide mode, flat
    valleys) fitted again by :func:`_gauss_fit_hist` (scipy), so that every row gets scipy's
    answer where the compiled fit cannot vouch for its own."""
    c = np.ascontiguousarray(counts, dtype=np.float64)
    x = np.ascontiguousarray(centres, dtype=np.float64)
    mu, sigma, conv = _gauss_fit_rows_nb(c, x)
    for i in np.flatnonzero(~conv):
        mu[i], sigma[i] = _gauss_fit_hist(c[i], x)
    return mu, sigma


@njit(cache=True)
def _gauss_fit_rows_nb(counts, x):
    """:func:`_gauss_fit_hist` for every row of ``counts`` (ours, for speed: scipy's ``curve_fit``
    took 0.7 s for a frame's 1024 bearings). The same least squares, ``a exp(-((x - b) / c)^2)``
    from the same start (the row's peak count, its mean and its spread times sqrt 2), by
    Levenberg-Marquardt with the model's exact Jacobian and a trust region: at most 200 steps,
    until an undamped step changes the sum of squares by under 1.5e-8 of itself (MINPACK's
    ``ftol``) or each parameter by under 1.5e-8 of itself (``xtol``); then the same checks (``b``
    within the bins' span widened by 3 moment spreads, ``c > 0``), else the row's mean and spread.
    Rows of fewer than 3 pixels: NaN. Returns (mean, sigma = c / sqrt 2, converged) per row;
    ``converged`` False where the steps ran out or the damping grew past 1e6 (a fit it cannot
    vouch for: :func:`_fit_rows` asks scipy instead)."""
    nb, n = counts.shape
    mu = np.empty(nb)
    sg = np.empty(nb)
    conv = np.ones(nb, np.bool_)
    for i in range(nb):
        y = counts[i]
        tot = 0.0
        for j in range(n):
            tot += y[j]
        if tot < 3:
            mu[i] = np.nan
            sg[i] = np.nan
            continue
        m = 0.0
        ymax = 0.0
        for j in range(n):
            m += y[j] * x[j]
            if y[j] > ymax:
                ymax = y[j]
        m /= tot
        v = 0.0
        for j in range(n):
            v += y[j] * (x[j] - m) ** 2
        s = math.sqrt(max(v / tot, 1e-12))
        a, b, c = ymax, m, max(s * math.sqrt(2.0), 1e-3)
        lam = 1e-3
        sse = 0.0
        for j in range(n):
            r = y[j] - a * math.exp(-((x[j] - b) / c) ** 2)
            sse += r * r
        ok = False
        for _ in range(200):
            # normal equations of the exact Jacobian (f = a E, E = exp(-u^2), u = (x - b) / c)
            h00 = h01 = h02 = h11 = h12 = h22 = g0 = g1 = g2 = 0.0
            for j in range(n):
                u = (x[j] - b) / c
                e = math.exp(-u * u)
                r = y[j] - a * e
                j0 = e
                j1 = a * e * 2.0 * u / c
                j2 = a * e * 2.0 * u * u / c
                h00 += j0 * j0
                h01 += j0 * j1
                h02 += j0 * j2
                h11 += j1 * j1
                h12 += j1 * j2
                h22 += j2 * j2
                g0 += j0 * r
                g1 += j1 * r
                g2 += j2 * r
            improved = False
            for _t in range(30):
                d00, d11, d22 = h00 * (1 + lam), h11 * (1 + lam), h22 * (1 + lam)
                det = (d00 * (d11 * d22 - h12 * h12) - h01 * (h01 * d22 - h12 * h02)
                       + h02 * (h01 * h12 - d11 * h02))
                if not (abs(det) > 0.0) or not math.isfinite(det):
                    lam *= 10.0
                    continue
                da = (g0 * (d11 * d22 - h12 * h12) - h01 * (g1 * d22 - h12 * g2) + h02 * (g1 * h12 - d11 * g2)) / det
                db = (d00 * (g1 * d22 - h12 * g2) - g0 * (h01 * d22 - h12 * h02) + h02 * (h01 * g2 - g1 * h02)) / det
                dc = (d00 * (d11 * g2 - g1 * h12) - h01 * (h01 * g2 - g1 * h02) + g0 * (h01 * h12 - d11 * h02)) / det
                a2, b2, c2 = a + da, b + db, c + dc
                # a trust region, as MINPACK's: a step moves the centre by at most the width, the
                # width and height by at most half theirs (else more damping); from a start
                # between two modes an undamped step jumps to a far tail's fit
                if (abs(db) > abs(c) or abs(dc) > 0.5 * abs(c) or abs(da) > 0.5 * max(abs(a), ymax)
                        or c2 == 0.0 or not (math.isfinite(a2) and math.isfinite(b2) and math.isfinite(c2))):
                    lam *= 10.0
                    continue
                sse2 = 0.0
                for j in range(n):
                    r = y[j] - a2 * math.exp(-((x[j] - b2) / c2) ** 2)
                    sse2 += r * r
                if sse2 <= sse:
                    # converged: a small undamped step changes the sum by under ftol, or the
                    # parameters by under xtol (a damped step in a flat start is no minimum)
                    small = (abs(da) <= 1.49012e-8 * (abs(a) + 1e-12) and abs(db) <= 1.49012e-8 * (abs(b) + abs(c))
                             and abs(dc) <= 1.49012e-8 * abs(c))
                    done = lam <= 1e-2 and (small or sse - sse2 <= 1.49012e-8 * sse)
                    a, b, c, sse = a2, b2, c2, sse2
                    lam = max(lam * 0.1, 1e-12)
                    improved = True
                    if done:
                        ok = True
                    break
                lam *= 10.0
            if ok or not improved:
                ok = ok or (not improved and lam <= 1e6)    # no step lowers the sum: a minimum
                break
            if lam > 1e6:                        # damped to a crawl: no minimum it can vouch for
                break
        cc = abs(c)
        conv[i] = ok
        if ok and math.isfinite(b) and math.isfinite(cc) and cc > 0 and x[0] - 3 * s <= b <= x[n - 1] + 3 * s:
            mu[i] = b
            sg[i] = cc / math.sqrt(2.0)
        else:
            mu[i] = m
            sg[i] = s
    return mu, sg, conv


def _profile_of_sample(x: np.ndarray) -> Optional[np.ndarray]:
    """The background's range profile from a sample ``x`` of the frames (every F // 16-th frame,
    at most 256 bearings of each; NaN where not valid): per range bin, the median over the frames' bearings of
    each valid pixel over its bearing's median along the range; scaled to 1 at its median bin,
    floored at a twentieth. None when too few pixels are valid."""
    with warnings.catch_warnings():                                # all-NaN rows and columns: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        m = np.nanmedian(x, axis=2, keepdims=True)                 # per frame and bearing
        r = x / np.where(m > 0, m, np.nan)
        p = np.nanmedian(r.reshape(-1, r.shape[2]), axis=0)
    if not np.isfinite(p).any():
        return None
    idx = np.arange(len(p))
    ok = np.isfinite(p) & (p > 0)
    p = np.interp(idx, idx[ok], p[ok])
    p = p / float(np.median(p))
    return np.maximum(p, 0.05).astype(np.float32)


def _fill(mu, sigma, params):
    good = np.isfinite(mu) & np.isfinite(sigma)
    if not good.any():
        raise ValueError("no background pixels to fit (every pixel masked or 0)")
    idx = np.arange(len(mu))
    mu = np.interp(idx, idx[good], mu[good])
    sigma = np.maximum(np.interp(idx, idx[good], sigma[good]), params.min_sigma)
    return mu, sigma


def floor_water_spread(raw_frames, smoothed_frames, share: float = 0.1, frame_share: float = 0.75,
                       window: int = 15, local_share: float = 0.25, min_cells: int = 1000) -> Optional[float]:
    """The spread of water clipped at the display's floor (ours, issue 9), or None where the frames
    are not floor-clipped. When ``frame_share`` or more of the bearings (over the frames) are
    clipped at their frame's floor (:func:`floor_clipped_rows` at ``share``), the water is told
    by the floor itself, not by a level: the cells whose ``window`` x ``window`` neighbourhood of
    the raw frame holds ``local_share`` or more cells at the floor (on the second simulator's
    floor-clipped frames 99.1-100 % water; bright bed holds none). Per frame with ``min_cells`` of
    them or more, their smoothed values' upper spread (the 84th percentile less the median, over
    at most 20,000 of them evenly thinned; non-finite values left out); the median over such
    frames (None without any). The lowest mode of a floor-clipped bearing sits at the floor and its
    lower side is squeezed against it (a sigma of 0.5-0.7 counts against the water's 4): the
    ground's onset was then found in the water, and the nadir echo's blocks on its near range. On
    the second simulator (seeds 1-5, 100 frames each, fifteenth session of 2026-12-25) ground good
    or excellent 429 -> 434 of 500 frames, unacceptable 20 -> 12 (each of the eight dark-water
    frames that had been unacceptable, e 2,515-21,652, now poor or better), at the same obstacles
    found; our simulator's seeds 60-63 unchanged to the figure."""
    import cv2

    def frames_of(x):
        x = getattr(x, "polar", x)
        return [x] if isinstance(x, np.ndarray) and x.ndim == 2 else list(x)

    raws, sms = frames_of(raw_frames), frames_of(smoothed_frames)
    if len(raws) != len(sms):
        raise ValueError(f"floor_water_spread: {len(raws)} raw frames for {len(sms)} smoothed ones")
    flagged, n_rows, frames = 0, 0, []
    for r, sm in zip(raws, sms):
        r = np.asarray(getattr(r, "polar", r), dtype=np.float32)
        sm = np.asarray(getattr(sm, "polar", sm), dtype=np.float32)
        if r.shape != sm.shape:
            raise ValueError(f"floor_water_spread: a raw frame of shape {r.shape} for a smoothed one of {sm.shape}")
        lo = display_floor(r)
        if not math.isfinite(lo):
            continue                      # a frame without data counts no bearing either way
        fl = floor_clipped_rows(r, share, lo)
        flagged += int(fl.sum())
        n_rows += len(fl)
        frames.append((r, sm, lo))
    if n_rows == 0 or flagged < frame_share * n_rows:
        return None
    spreads = []
    for r, sm, lo in frames:
        pos = r > 0
        near = cv2.blur(((r <= lo) & pos).astype(np.float32), (int(window), int(window)),
                        borderType=cv2.BORDER_REPLICATE)
        v = np.asarray(sm, dtype=np.float32)[(near >= local_share) & pos]
        v = v[np.isfinite(v)]
        if len(v) < min_cells:
            continue
        v = v[::max(1, math.ceil(len(v) / 20_000))]
        q50, q84 = np.percentile(v, [50, 84])
        spreads.append(float(q84 - q50))
    return float(np.median(spreads)) if spreads else None


def fit_background_robust(frames, bearings: Optional[np.ndarray] = None,
                          params: BackgroundParams = BackgroundParams(), smoothed: bool = False,
                          raw=None) -> BackgroundModel:
    """Beyond the document: the background estimated from frames that may hold ground, obstacles
    and interference (one frame is enough). Per bearing, the level and sigma of its non-zero
    pixels' lowest mode (``params.robust_level``: see :class:`BackgroundParams`; or their median
    and MAD clipped at 3 sigma), then a running median over ``bearing_window`` bearings. The lowest
    mode's sigmas (``sigma`` and ``sigma_p``) are at least :func:`floor_water_spread` of the frames
    where their water is clipped at the display's floor; the range profile is fitted on the lowest
    mode's own. ``raw``: the unsmoothed frames (a list, one 2-D frame or one FLS frame) when
    ``frames`` are smoothed; without it, unsmoothed ``frames`` serve, and smoothed ones get no such
    floor."""
    from scipy.ndimage import median_filter

    stack = _stack(frames)
    if bearings is None and not isinstance(frames, np.ndarray):
        bearings = getattr(frames[0], "bearings", None)
    F, nb, nr = stack.shape
    if bearings is None:
        bearings = np.linspace(-0.5, 0.5, nb)
    raw_stack = None
    if raw is not None:
        raw = getattr(raw, "polar", raw)                 # one FLSFrame
        raw_stack = _stack([raw] if isinstance(raw, np.ndarray) and raw.ndim == 2 else raw)
        if raw_stack.shape != stack.shape:
            raise ValueError(f"fit_background_robust: raw frames of shape {raw_stack.shape} for frames of shape {stack.shape}")
    elif not smoothed:
        raw_stack = stack
    if not smoothed:
        stack = np.stack([smooth(s) for s in stack])
    spread = floor_water_spread(raw_stack, stack) if raw_stack is not None and params.robust_level == "lowest_mode" else None
    per = np.ascontiguousarray(stack.transpose(1, 0, 2).reshape(nb, -1), dtype=np.float64)
    def per_bearing(rows):
        if params.robust_level == "lowest_mode":
            m, sg = _lowest_mode_rows(rows, float(params.min_sigma))
        else:
            m, sg = _robust_rows(rows, max(1, int(params.robust_iter)), float(params.n_sigma), float(params.min_sigma))
        m, sg = _fill(m, sg, params)
        if params.bearing_window > 1 and nb >= params.bearing_window:
            m = median_filter(m, size=params.bearing_window, mode="nearest")
            sg = median_filter(sg, size=params.bearing_window, mode="nearest")
        return m, sg

    mu, sigma = per_bearing(per)
    # the floor-clipped water's spread floors the per-bearing sigma (the ground's edge and the nadir
    # blocks read it) and the profiled test's sigma_p (the pixel labels); the range profile is
    # fitted on the lowest mode's own spread: its water cells are those under mu + 6 sigma, and
    # with the floored spread they took in the bed (78.6 % of the bed labelled background on a
    # dark frame, against 7.1 % before; now 18.5 %)
    sigma_out = sigma if spread is None else np.maximum(sigma, spread)
    model = BackgroundModel(mu, sigma_out, np.asarray(bearings, dtype=float), F, "robust")
    if (params.robust_level == "lowest_mode" or params.median_profile) and params.range_profile and nr >= 8:
        # the water's level along the range (a ring-down near the sonar, a range gain), from the
        # pixels near the water's level only (the bed and the objects lie far above it)
        prof = _water_profile(stack, mu, sigma)
        if prof is not None:
            rows = np.ascontiguousarray((stack / prof[None, None, :]).transpose(1, 0, 2).reshape(nb, -1), dtype=np.float64)
            mp, sp = per_bearing(rows)
            if spread is not None:
                sp = np.maximum(sp, spread)
            model = BackgroundModel(mu, sigma_out, model.bearings, F, "robust", prof, None, mp, sp)
    return model


def _water_profile(stack: np.ndarray, mu: np.ndarray, sigma: np.ndarray, k: float = 6.0, window: int = 15,
                   min_count: int = 8) -> Optional[np.ndarray]:
    """The water's level along the range: per range bin, the median over frames and bearings (at
    most 256 of them) of ``I / mu`` over the pixels under ``mu + k sigma`` of their bearing; bins
    with fewer than ``min_count`` such pixels take their neighbours' (held at the ends), then a
    running median over ``window`` bins, scaled to 1 at its median bin. None without such pixels."""
    from scipy.ndimage import median_filter

    bs = slice(None, None, max(1, stack.shape[1] // 256))
    x = stack[:, bs].astype(np.float32)
    m = np.asarray(mu, dtype=np.float32)[bs][None, :, None]
    top = m + np.float32(k) * np.asarray(sigma, dtype=np.float32)[bs][None, :, None]
    ok = (x > 0) & (x < top)
    r = np.where(ok, x / np.maximum(m, 1e-6), np.nan).reshape(-1, x.shape[2])
    cnt = ok.reshape(-1, x.shape[2]).sum(axis=0)
    good = cnt >= min_count
    if good.sum() < 2:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p = np.nanmedian(r[:, good], axis=0)
    idx = np.arange(x.shape[2])
    p = np.interp(idx, idx[good], p)
    if window > 1 and len(p) >= window:
        p = median_filter(p, size=window, mode="nearest")
    med = float(np.median(p))
    if not med > 0:
        return None
    return np.maximum(p / med, 0.05).astype(np.float32)


@njit(cache=True)
def _positive_sorted(per, i, v):
    """Row ``i`` of ``per``'s positive values (zeros and NaN are outside the fan), sorted, in a
    copy (``v``: a scratch row of ``per``'s width)."""
    m = 0
    for j in range(per.shape[1]):
        x = per[i, j]
        if x > 0:
            v[m] = x
            m += 1
    return np.sort(v[:m])


@njit(cache=True)
def _cdf_count(cum, h, v0, bw, x):
    """How many of a histogram's values lie below ``x`` (linear within a bin)."""
    K = len(h)
    t = (x - v0) / bw
    if t <= 0:
        return 0.0
    if t >= K:
        return cum[K]
    k = int(t)
    return cum[k] + h[k] * (t - k)


@njit(cache=True)
def _cdf_value(cum, h, v0, bw, rank):
    """The value at ``rank`` (0..n) of a histogram's values (linear within a bin)."""
    K = len(h)
    if rank <= 0:
        return v0
    if rank >= cum[K]:
        return v0 + K * bw
    lo, hi = 0, K
    while hi - lo > 1:                       # the last bin whose cumulative start is <= rank
        mid = (lo + hi) // 2
        if cum[mid] <= rank:
            lo = mid
        else:
            hi = mid
    k = lo
    while k < K - 1 and h[k] == 0:
        k += 1
    return v0 + (k + (rank - cum[k]) / max(h[k], 1e-12)) * bw


@njit(cache=True)
def _lowest_mode_rows(per, min_sigma, n_hist=32, frac=0.2, n_fine=1024):
    """:func:`fit_background_robust`'s ``"lowest_mode"`` estimate per row of ``per`` (its positive
    values), from one fine histogram of each row (``n_fine`` bins over its span, or up to a tenth
    over its 99.5th percentile when that is under half the span: a few saturated pixels of a 16-bit
    frame; quantiles and medians read off it, linear within a bin): the histogram of the values between their 1st and
    99th percentiles in ``n_hist`` bins (32: with 64, a bearing of water alone, 461 values, gave
    noisy flanks whose first local maximum sat 0.5 sigma low), smoothed (1 2 3 2 1); its lowest local maximum reaching
    ``frac`` of the highest; sigma 1.4826 x the median distance below it of the values under it;
    then the median of the values within 2 sigma of it and the sigma again about that, and at least
    1.4826 x the values' median distance from it within 3 of those sigmas (speckle's upper tail).
    Values clipped at the row's top (a quarter of them or more within a thousandth of its span of
    its maximum: a saturated bed) are left out when 20 or more others remain (since 2026-12-25:
    a bearing four fifths saturated had taken the saturation for its water). NaN for a row
    without values."""
    nb, n = per.shape
    mu = np.full(nb, np.nan)
    sigma = np.full(nb, np.nan)
    h = np.zeros(n_fine)
    cum = np.zeros(n_fine + 1)
    hc = np.zeros(n_hist)
    hs = np.zeros(n_hist)
    for i in range(nb):
        vmin = np.inf
        vmax = -np.inf
        m = 0
        for j in range(n):
            x = per[i, j]
            if x > 0:
                m += 1
                if x < vmin:
                    vmin = x
                if x > vmax:
                    vmax = x
        if m == 0:
            continue
        if not vmax > vmin:
            mu[i] = vmin
            sigma[i] = min_sigma
            continue
        # values clipped at the row's maximum (a saturated bed: a quarter of the row or more within
        # a thousandth of the span of its top; a row of a few integer levels holds a fifth at its
        # top) say only "at least this bright", never the water's level, and as the row's highest
        # mode they would squeeze the water's under the 20 % floor: the mode is looked for among
        # the other values, when enough of them are left
        cap = np.inf
        near = vmax - 1e-3 * (vmax - vmin)
        n_top = 0
        for j in range(n):
            if per[i, j] >= near:
                n_top += 1
        if n_top >= 0.25 * m and m - n_top >= 20:
            cap = near
            m -= n_top
            vmax = -np.inf
            for j in range(n):
                x = per[i, j]
                if x > 0 and x < cap and x > vmax:
                    vmax = x
            if not vmax > vmin:
                mu[i] = vmin
                sigma[i] = min_sigma
                continue
        bw = (vmax - vmin) / n_fine * (1 + 1e-9)
        for rep in range(2):
            h[:] = 0.0
            for j in range(n):
                x = per[i, j]
                if x > 0 and x < cap:
                    t = (x - vmin) / bw
                    h[n_fine - 1 if t >= n_fine else int(t)] += 1.0      # above the span: the last bin
            cum[0] = 0.0
            for k in range(n_fine):
                cum[k + 1] = cum[k] + h[k]
            if rep == 1:
                break
            # a few very bright pixels (16-bit or float frames) would squeeze the rest into a few
            # bins: the span again up to the 99.5th percentile (and a tenth more)
            top = _cdf_value(cum, h, vmin, bw, 0.995 * m)
            if not (0.0 < top - vmin < 0.5 * (vmax - vmin)):
                break
            bw = 1.1 * (top - vmin) / n_fine
        lo = _cdf_value(cum, h, vmin, bw, 0.01 * (m - 1))
        hi = _cdf_value(cum, h, vmin, bw, 0.99 * (m - 1))
        if not hi > lo:
            mu[i] = _cdf_value(cum, h, vmin, bw, 0.5 * m)
            sigma[i] = min_sigma
            continue
        width = (hi - lo) / n_hist
        for k in range(n_hist):                  # the coarse histogram, from the fine one's CDF
            hc[k] = _cdf_count(cum, h, vmin, bw, lo + (k + 1) * width) - _cdf_count(cum, h, vmin, bw, lo + k * width)
        for k in range(n_hist):
            acc = 3.0 * hc[k]
            for d, wt in ((1, 2.0), (2, 1.0)):
                acc += wt * (hc[k - d] if k - d >= 0 else 0.0) + wt * (hc[k + d] if k + d < n_hist else 0.0)
            hs[k] = acc / 9.0
        top = hs.max()
        mode_k = int(np.argmax(hs))
        for k in range(n_hist):
            left = hs[k - 1] if k > 0 else -1.0
            right = hs[k + 1] if k + 1 < n_hist else -1.0
            if hs[k] >= frac * top and hs[k] >= left and hs[k] >= right:
                mode_k = k
                break
        c = lo + (mode_k + 0.5) * width
        sg = width
        for it in range(3):
            # sigma from the values below the level (the water's lower half: no bed, no object there)
            nb_below = _cdf_count(cum, h, vmin, bw, c)
            if nb_below >= 3:
                sg = 1.4826 * (c - _cdf_value(cum, h, vmin, bw, 0.5 * nb_below))
            else:
                sg = width
            sg = max(sg, min_sigma)
            if it == 2:
                break
            r0 = _cdf_count(cum, h, vmin, bw, c - 2 * sg)
            r1 = _cdf_count(cum, h, vmin, bw, c + 2 * sg)
            if r1 - r0 >= 3:
                c = _cdf_value(cum, h, vmin, bw, 0.5 * (r0 + r1))
        # the upper side too (speckle's tail is longer above), within 3 of the lower sigmas
        r0 = _cdf_count(cum, h, vmin, bw, c - 3 * sg)
        r1 = _cdf_count(cum, h, vmin, bw, c + 3 * sg)
        half = 0.5 * (r1 - r0)
        if half >= 1.5:
            a_, b_ = 0.0, 3 * sg                  # the distance d holding half of them within c +- d
            for _ in range(30):
                d = 0.5 * (a_ + b_)
                if _cdf_count(cum, h, vmin, bw, c + d) - _cdf_count(cum, h, vmin, bw, c - d) < half:
                    a_ = d
                else:
                    b_ = d
            sg = max(sg, 1.4826 * 0.5 * (a_ + b_))
        mu[i] = c
        sigma[i] = max(sg, min_sigma)
    return mu, sigma


@njit(cache=True)
def _robust_rows(per, n_iter, n_sigma, min_sigma):
    """:func:`fit_background_robust`'s estimate per row of ``per`` (its positive values; zeros and
    NaN are outside the fan): ``n_iter`` times the median and 1.4826 x the MAD of the values within
    ``n_sigma`` sigmas of the last estimate (all of them at first), sigma floored at ``min_sigma``;
    NaN for a row without values. As numpy's ``nanmedian`` (even counts: the mean of the two
    middle values), on one sorted copy of the row: the clipped values are a contiguous run of it,
    and the absolute deviations from the median are merged from its two sides in order."""
    nb, n = per.shape
    mu = np.full(nb, np.nan)
    sigma = np.full(nb, np.nan)
    v = np.empty(n)
    for i in range(nb):
        w = _positive_sorted(per, i, v)
        if len(w) == 0:
            continue
        lo = -np.inf
        hi = np.inf
        mu_i = np.nan
        sg_i = np.nan
        for _ in range(n_iter):
            a = np.searchsorted(w, lo, side="left")
            b = np.searchsorted(w, hi, side="right")
            c = b - a
            if c <= 0 or not (lo == lo and hi == hi):
                mu_i = np.nan
                sg_i = np.nan
                break
            h = c // 2
            mu_i = w[a + h] if c % 2 == 1 else (w[a + h - 1] + w[a + h]) / 2
            # the k-th smallest |w - mu| over w[a:b]: merge the two sides outwards from the median
            p = np.searchsorted(w[a:b], mu_i, side="left") + a - 1     # last below mu
            q = p + 1                                                  # first at or above mu
            k_hi = c // 2
            prev = 0.0
            cur = 0.0
            for t in range(k_hi + 1):
                if q < b and (p < a or w[q] - mu_i <= mu_i - w[p]):
                    cur = w[q] - mu_i
                    q += 1
                else:
                    cur = mu_i - w[p]
                    p -= 1
                if t == k_hi - 1:
                    prev = cur
            mad = cur if c % 2 == 1 else (prev + cur) / 2
            sg_i = max(1.4826 * mad, min_sigma)
            lo = mu_i - n_sigma * sg_i
            hi = mu_i + n_sigma * sg_i
        mu[i] = mu_i
        sigma[i] = sg_i
    return mu, sigma


def background_score(polar_smoothed: np.ndarray, model: BackgroundModel,
                     params: BackgroundParams = BackgroundParams(), n_sigma: Optional[float] = None) -> np.ndarray:
    """Document E, Sec. II.A: the per-pixel background score, ``params.score`` (0.98) within
    ``n_sigma`` (3) standard deviations of the bearing's mean, else 0 (float32, the frame's shape)."""
    inside = background_inside(polar_smoothed, model, params, n_sigma)
    return inside.astype(np.float32) * np.float32(params.score)


def background_inside(polar_smoothed: np.ndarray, model: BackgroundModel,
                      params: BackgroundParams = BackgroundParams(), n_sigma: Optional[float] = None) -> np.ndarray:
    """Where :func:`background_score` is non-zero: the boolean mask of the pixels within
    ``n_sigma`` standard deviations of their bearing's mean."""
    k = params.n_sigma if n_sigma is None else n_sigma
    img, mu, sg = _test_input(polar_smoothed, model)
    mu = mu.astype(np.float32)
    tol = (k * sg).astype(np.float32)
    if img.dtype == np.float32 and img.ndim == 2 and img.shape[0] == len(mu):
        return _inside_rows(img, mu, tol)                         # one pass, the same float32 sums
    return np.abs(img - mu[:, None]) < tol[:, None]


def _test_input(img, model: BackgroundModel):
    """``(image, mu, sigma)`` of the background test: ``img`` divided by the model's range profile
    with the profiled Gaussian, or (no profile, or not of the frame's bin count) as given with the
    document's."""
    img = np.asarray(img)
    p, mu, sg = model.test_arrays(img.shape[-1]) if img.ndim == 2 else (None, model.mu, model.sigma)
    if p is None:
        return img, mu, sg
    return img.astype(np.float32, copy=False) / p[None, :], mu, sg     # (p is float32)


@njit(cache=True)
def _inside_rows(img, mu, tol):
    nb, nr = img.shape
    out = np.empty((nb, nr), np.bool_)
    for i in range(nb):
        m = mu[i]
        t = tol[i]
        for j in range(nr):
            out[i, j] = abs(img[i, j] - m) < t
    return out


def background_explained(frames_smoothed, truth_background, model: BackgroundModel,
                         n_sigma: float = 3.0) -> float:
    """Document E, Sec. III.A's BgFit: of the non-zero pixels a ground truth calls background, the
    share within ``n_sigma`` of the model (one number over all given frames)."""
    fit = 0
    total = 0
    for img, bg in zip(frames_smoothed, truth_background):
        bg = np.asarray(bg, dtype=bool) & (np.asarray(img) > 0)
        x, mu, sg = _test_input(img, model)
        inside = np.abs(x - mu[:, None]) < n_sigma * sg[:, None]
        fit += int((inside & bg).sum())
        total += int(bg.sum())
    return fit / total if total else float("nan")


def background_roc(frames_smoothed, truth_background, model: BackgroundModel,
                   n_sigmas: Sequence[float] = tuple(np.r_[0.01, np.linspace(0.25, 17, 68)])):
    """Document E, Fig. 18: for each number of standard deviations, the share of background pixels
    classified background (true positive rate) and of non-background pixels misclassified as
    background (false positive rate). Returns ``(n_sigmas, fpr, tpr)`` arrays."""
    ks = np.asarray(n_sigmas, dtype=float)
    # per pixel, the distance from its bearing's mean in sigmas: one histogram answers every k
    d_bg = []
    d_ot = []
    for img, bg in zip(frames_smoothed, truth_background):
        img = np.asarray(img)
        bg = np.asarray(bg, dtype=bool)
        valid = img > 0
        x, mu, sg = _test_input(img, model)
        z = np.abs(x - mu[:, None]) / sg[:, None]
        d_bg.append(z[bg & valid])
        d_ot.append(z[~bg & valid])
    zb = np.sort(np.concatenate(d_bg)) if d_bg else np.zeros(0)
    zo = np.sort(np.concatenate(d_ot)) if d_ot else np.zeros(0)
    tpr = np.searchsorted(zb, ks, side="left") / max(len(zb), 1)
    fpr = np.searchsorted(zo, ks, side="left") / max(len(zo), 1)
    return ks, fpr, tpr


def compare_histogram_fits(frames_smoothed, masks=None, every: int = 16, hist_bins: int = 64) -> dict:
    """Document E, Sec. III.A / IV.A (Fig. 15-16): the Gaussian, an 8th-degree polynomial and an
    8-term sum of sines ``sum a_i sin(b_i x + c_i)`` fitted to per-bearing histograms by least
    squares; the mean RMS error of each, over every ``every``-th bearing (the sum of sines has 24
    non-linear parameters, so not all 1024 bearings are fitted), as a share of the histograms' peak
    count too. Returns ``{"gaussian": rms, "polynomial": rms, "sum_of_sines": rms, "peak": ...,
    "n_histograms": n}``."""
    from scipy.optimize import curve_fit

    stack = _stack(frames_smoothed)
    F, nb, nr = stack.shape
    valid = stack > 0
    if masks is not None:
        valid &= ~np.asarray(masks, dtype=bool).reshape(stack.shape)
    hi = float(max(stack.max(), 1.0))
    edges = np.linspace(0, hi, hist_bins + 1)
    x = 0.5 * (edges[1:] + edges[:-1])
    xs = x / hi                                        # scaled to [0, 1] for a conditioned fit
    rms = {"gaussian": [], "polynomial": [], "sum_of_sines": []}
    peaks = []

    def sines(xv, *p):
        p = np.asarray(p).reshape(-1, 3)
        return (p[:, :1] * np.sin(p[:, 1:2] * xv[None, :] + p[:, 2:3])).sum(axis=0)

    for i in range(0, nb, max(1, every)):
        v = stack[:, i, :][valid[:, i, :]]
        if v.size < 10:
            continue
        h, _ = np.histogram(v, bins=edges)
        h = h.astype(float)
        peaks.append(h.max())
        m, s = _gauss_fit_hist(h, x)
        # the Gaussian in the document's form, amplitude refitted in closed form
        g = np.exp(-((x - m) / (s * np.sqrt(2))) ** 2)
        a = float(g @ h / max(g @ g, 1e-12))
        rms["gaussian"].append(np.sqrt(np.mean((a * g - h) ** 2)))
        pc = np.polyfit(xs, h, 8)
        rms["polynomial"].append(np.sqrt(np.mean((np.polyval(pc, xs) - h) ** 2)))
        p0 = []
        for k in range(8):
            p0 += [h.max() / (k + 1), np.pi * (k + 1), 0.0]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                p, _ = curve_fit(sines, xs, h, p0=p0, maxfev=4000)
                fit = sines(xs, *p)
            except (RuntimeError, ValueError):
                fit = sines(xs, *p0)
        rms["sum_of_sines"].append(np.sqrt(np.mean((fit - h) ** 2)))
    out = {k: float(np.mean(v)) if v else float("nan") for k, v in rms.items()}
    out["peak"] = float(np.mean(peaks)) if peaks else float("nan")
    out["n_histograms"] = len(peaks)
    return out


def display_floor(raw: np.ndarray) -> float:
    """The display's floor of one unsmoothed frame (ours, issue 9): the 1st percentile of its
    positive cells (on every 4th row and column from the third, away from the outermost bearings
    and bins where a fan picture's blending is worst; all of them in a frame too small for that),
    so that a few stray cells under the floor (a fan picture's blended edges: 0.2-0.5 % of an
    8-bit picture's cells) do not hide it; on a floor-clipped frame (a tenth of a bearing's cells
    or more at the floor) the 1st percentile is the floor itself. NaN for a frame without
    positive cells."""
    r = np.asarray(raw, dtype=np.float32)
    if r.ndim != 2:
        raise ValueError(f"display_floor: one 2-D frame, not shape {r.shape}")
    sub = r[2::4, 2::4]
    sub = sub[sub > 0]
    if sub.size < 400:
        sub = r[r > 0]
    if sub.size == 0:
        return math.nan
    k = int(0.01 * (sub.size - 1))
    return float(np.partition(sub, k)[k])


def floor_clipped_rows(raw: np.ndarray, share: float = 0.1, floor: Optional[float] = None) -> np.ndarray:
    """Per bearing (row) of one unsmoothed frame, whether its display clips the water at a floor
    (ours, issue 9): ``share`` or more of the row's positive cells lie at or under the display's
    floor (``floor``, or :func:`display_floor`). A log display whose zero lies above the water's
    level (the second simulator's dark log frames: up to two thirds of the water at count 1)
    squeezes the water's lower side against it, and a lowest mode read from that side comes out a
    fraction of the water's spread. Float speckle on a linear display flags no bearing; a dark
    8-bit one (a mean of 3-5 counts) can flag most of them, which is why the flags serve only the
    log display's onset floor and :func:`floor_water_spread`'s frame-level rule. All False for a
    frame without positive cells."""
    r = np.asarray(raw)
    if r.ndim != 2:
        raise ValueError(f"floor_clipped_rows: one 2-D frame, not shape {r.shape}")
    lo = display_floor(r) if floor is None else float(floor)
    if not math.isfinite(lo):
        return np.zeros(r.shape[0], dtype=bool)
    return _floor_rows_nb(np.ascontiguousarray(r, dtype=np.float32), float(share), lo).view(np.bool_)


@njit(cache=True)
def _floor_rows_nb(r, share, lo):
    nb, nr = r.shape
    out = np.zeros(nb, np.uint8)
    for i in range(nb):
        n_pos = 0
        n_lo = 0
        for j in range(nr):
            x = r[i, j]
            if x > 0:
                n_pos += 1
                if x <= lo:
                    n_lo += 1
        if n_pos > 0 and n_lo >= share * n_pos:
            out[i] = 1
    return out


@njit(cache=True)
def order_stats(v, ranks):
    """The ``ranks``-th smallest values of ``v`` (finite float32): a 4096-bin histogram over the
    values' span (the bin a monotone function of the value), then only the bins holding a wanted
    rank gathered and sorted."""
    n = len(v)
    lo = v[0]
    hi = v[0]
    for i in range(n):
        x = v[i]
        if x < lo:
            lo = x
        if x > hi:
            hi = x
    nr = len(ranks)
    out = np.empty(nr, np.float32)
    if hi == lo:
        out[:] = lo
        return out
    nbin = 4096
    lo64 = np.float64(lo)
    scale = (nbin - 1) / (np.float64(hi) - lo64)
    h = np.zeros(nbin + 1, np.int64)
    for i in range(n):
        h[int((np.float64(v[i]) - lo64) * scale) + 1] += 1
    for k in range(nbin):                       # h[k]: the count of values in the bins before k
        h[k + 1] += h[k]
    slot = np.full(nbin, -1, np.int64)          # the wanted bins, each one buffer segment
    rb = np.empty(nr, np.int64)
    start = np.zeros(nr + 1, np.int64)
    ns = 0
    for r in range(nr):
        b = np.searchsorted(h, ranks[r], side="right") - 1     # h[b] <= rank < h[b + 1]
        rb[r] = b
        if slot[b] < 0:
            slot[b] = ns
            start[ns + 1] = start[ns] + h[b + 1] - h[b]
            ns += 1
    buf = np.empty(start[ns], np.float32)
    fill = start[:ns].copy()
    for i in range(n):
        x = v[i]
        q = slot[int((np.float64(x) - lo64) * scale)]
        if q >= 0:
            buf[fill[q]] = x
            fill[q] += 1
    for q in range(ns):
        buf[start[q]:start[q + 1]].sort()
    for r in range(nr):
        b = rb[r]
        out[r] = buf[start[slot[b]] + ranks[r] - h[b]]
    return out
