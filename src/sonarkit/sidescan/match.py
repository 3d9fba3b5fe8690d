"""Keypoint matching between two side-scan images and its geometric verification.

Document C (Bandara 2017), section 3.3.4 "Keypoint Matching" and 4.3.4 "Keypoint Mapping": the
keypoints of the Day 1 and Day 2 images are matched by their descriptors and the outliers removed
by a geometric check, MSAC ("M-Estimator Sample Consensus", its list of abbreviations; MATLAB's
``estimateGeometricTransform``). The text ends before it gives any setting, so:

* **nearest neighbour** in descriptor space (Hamming for binary descriptors, L2 for SURF and
  SIFT), then either **Lowe's ratio test** (``strategy="ratio"``) or a **cross check**
  (``strategy="cross"``: mutual nearest neighbours). The ratio is 0.9, ours: Lowe (2004) suggests
  0.8 and MATLAB's ``matchFeatures`` uses 0.6, but with MSAC behind it a looser test keeps more
  correct matches on speckled side-scan pairs (on 40 real-seabed crop pairs with rotation up to
  20 degrees, scale 0.85-1.2, gamma, brightness, speckle and blur, 0.9 recovered as many pairs
  as 0.8 or up to 7 more, for every method). With ``unique`` (ours), a B keypoint keeps only its best A
  keypoint;
* **MSAC** under a ``model``: ``"similarity"`` (rotation, scale, shift: two passes over one
  seabed in ground-range waterfalls with square pixels), ``"affine"`` or ``"homography"``.
  Affine and homography use OpenCV's USAC with the MSAC score (``cv2.UsacParams`` with
  ``score = SCORE_METHOD_MSAC``, uniform sampling, inner local optimisation, least-squares
  polishing) through ``cv2.estimateAffine2D`` and ``cv2.findHomography``. OpenCV's
  ``estimateAffinePartial2D`` (the similarity) accepts no USAC parameters and only RANSAC or LMedS,
  so the similarity has our own MSAC (:func:`msac_similarity`: two-point samples, the truncated
  quadratic cost ``sum(min(e^2, t^2))``, least-squares local optimisation of each new best, the
  adaptive number of samples for ``confidence``). ``cv2.RHO`` is not used: it returns wrong
  transforms when outliers are many; nor ``USAC_MAGSAC``, which is MAGSAC++, not MSAC;
* the threshold is 3 px (MATLAB's default ``MaxDistance`` is 1.5 px; 3 px is the reprojection
  error under which our evaluation counts a match correct), confidence 0.99 (MATLAB's 99 %),
  at most 5000 samples (MATLAB: 1000);
* **no transform** (``transform = None``, never an exception) when there are fewer matches or
  inliers than :attr:`MatchParams.min_inliers` (6, ours) or the estimate is implausible (a
  reflection, or a scale change beyond :attr:`MatchParams.max_scale_change`).

Transforms are 3x3 and map pixel ``(x = column, y = row, 1)`` of image A to image B.

Example
-------
>>> import numpy as np
>>> H = np.array([[1.0, 0, 5], [0, 1, -3], [0, 0, 1]])
>>> round(corner_error(H, np.eye(3), (100, 200)), 3)
5.831
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from .features import METHODS, FeatureParams, Features, detect_and_describe
from .prep import NO_PREP, PrepParams, prepare, resize_matrix

__all__ = ["MatchParams", "MatchResult", "MODELS", "STRATEGIES", "match_features", "match_images", "nn_match",
           "estimate", "msac_similarity", "correct_mask", "correct_matches", "corner_error", "apply",
           "plot_matches", "bench_pair"]

MODELS = ("similarity", "affine", "homography")
STRATEGIES = ("ratio", "cross")
#: the smallest sample of each model
_MIN_SAMPLE = {"similarity": 2, "affine": 3, "homography": 4}


@dataclass(frozen=True)
class MatchParams:
    """Document C, sections 3.3.4 and 4.3.4 (the settings are ours or MATLAB's: see the module
    docstring).

    strategy: ``"ratio"`` (Lowe's ratio test) or ``"cross"`` (mutual nearest neighbours).
    ratio: the ratio test's bound, nearest < ``ratio`` x second nearest (ours, 0.9; Lowe's 0.8).
    unique: keep one match per B keypoint, the closest (ours).
    model: ``"similarity"``, ``"affine"`` or ``"homography"``.
    threshold_px: MSAC's inlier threshold, reprojection error in pixels.
    confidence: the probability of having drawn one all-inlier sample (MATLAB's 0.99).
    max_iters: the most samples MSAC draws.
    min_inliers: fewer matches or inliers than this: no transform.
    max_scale_change: an estimate scaling by more than this (or less than its inverse) is refused.
    seed: the samples' random seed (results are repeatable).
    """

    strategy: str = "ratio"
    ratio: float = 0.9
    unique: bool = True
    model: str = "similarity"
    threshold_px: float = 3.0
    confidence: float = 0.99
    max_iters: int = 5000
    min_inliers: int = 6
    max_scale_change: float = 4.0
    seed: int = 0

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, not {self.strategy!r}")
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, not {self.model!r}")
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"ratio must lie in (0, 1], not {self.ratio}")
        if not (self.threshold_px > 0 and math.isfinite(self.threshold_px)):
            raise ValueError(f"threshold_px must be a positive number, not {self.threshold_px}")
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f"confidence must lie in (0, 1), not {self.confidence}")
        if int(self.max_iters) < 1 or int(self.min_inliers) < 1:
            raise ValueError("max_iters and min_inliers must be at least 1")
        if not self.max_scale_change > 1.0:
            raise ValueError("max_scale_change must exceed 1")


@dataclass
class MatchResult:
    """One image pair matched.

    keypoints_a, keypoints_b: keypoint counts; xy_a, xy_b: every keypoint (``N x 2``, pixels of
    the images given, ``x`` = column). matches: ``K x 2`` indices into ``xy_a`` and ``xy_b`` after
    the ratio test or cross check; distances: their descriptor distances. inliers: bool ``K``, the
    matches within ``threshold_px`` of the transform (all False when there is none). transform:
    3x3 float mapping A's pixels to B's, or ``None``. time_ms: detection, description and
    matching (geometric check included) of both images; breakdown: its parts and the
    preparation's, in ms. message: why there is no transform.
    """

    method: str
    model: str
    keypoints_a: int
    keypoints_b: int
    xy_a: np.ndarray
    xy_b: np.ndarray
    matches: np.ndarray
    distances: np.ndarray
    inliers: np.ndarray
    transform: Optional[np.ndarray]
    time_ms: float = 0.0
    breakdown: dict = field(default_factory=dict)
    message: str = ""

    @property
    def n_matches(self) -> int:
        return int(len(self.matches))

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))

    def to_dict(self) -> dict:
        """The ``match.json`` record."""
        return {"method": self.method, "model": self.model, "keypoints_a": int(self.keypoints_a),
                "keypoints_b": int(self.keypoints_b), "matches": self.n_matches, "inliers": self.n_inliers,
                "transform": None if self.transform is None else [[float(v) for v in row] for row in self.transform],
                "time_ms": round(float(self.time_ms), 3),
                "breakdown_ms": {k: round(float(v), 3) for k, v in self.breakdown.items()},
                **({"message": self.message} if self.message else {})}


# ------------------------------------------------------------------------------------ geometry

def apply(T: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """``xy`` (``N x 2``) mapped by the 3x3 ``T`` (with the perspective division)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    h = np.column_stack([xy, np.ones(len(xy))]) @ np.asarray(T, np.float64).T
    w = h[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return h[:, :2] / w


def _residuals(T, pa, pb) -> np.ndarray:
    d = apply(T, pa) - pb
    r = np.hypot(d[:, 0], d[:, 1])
    return np.where(np.isfinite(r), r, np.inf)


def corner_error(H_est, H_true, shape) -> float:
    """The mean distance between the four corners of an image of ``shape`` (rows, cols) mapped
    by ``H_est`` and by ``H_true`` (pixel centres ``(0, 0)`` ... ``(cols - 1, rows - 1)``);
    ``inf`` when ``H_est`` is ``None`` or maps a corner to infinity."""
    if H_est is None:
        return math.inf
    h, w = int(shape[0]), int(shape[1])
    c = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])
    d = np.hypot(*(apply(H_est, c) - apply(H_true, c)).T)
    return float(d.mean()) if np.all(np.isfinite(d)) else math.inf


def correct_mask(result: MatchResult, true_H, tol_px: float = 3.0) -> np.ndarray:
    """Bool ``K``: the matches whose A point mapped by the true 3x3 lands within ``tol_px`` of
    its B point."""
    if len(result.matches) == 0:
        return np.zeros(0, bool)
    pa = result.xy_a[result.matches[:, 0]]
    pb = result.xy_b[result.matches[:, 1]]
    return _residuals(np.asarray(true_H, np.float64), pa, pb) <= tol_px


def correct_matches(result: MatchResult, true_H, tol_px: float = 3.0) -> int:
    """The number of correct matches (:func:`correct_mask`), the document's "correct matches"."""
    return int(np.count_nonzero(correct_mask(result, true_H, tol_px)))


def _similarity_matrix(a: complex, b: complex) -> np.ndarray:
    return np.array([[a.real, -a.imag, b.real], [a.imag, a.real, b.imag], [0.0, 0.0, 1.0]])


def _fit_similarity(za: np.ndarray, zb: np.ndarray):
    """Least-squares similarity ``zb = a za + b`` (complex numbers ``x + iy``)."""
    ma, mb = za.mean(), zb.mean()
    ca, cb = za - ma, zb - mb
    den = float(np.sum(ca.real ** 2 + ca.imag ** 2))
    if den <= 1e-12:
        return None
    a = complex(np.sum(np.conj(ca) * cb) / den)
    return a, complex(mb - a * ma)


def msac_similarity(pa: np.ndarray, pb: np.ndarray, threshold: float = 3.0, confidence: float = 0.99,
                    max_iters: int = 5000, seed: int = 0, max_scale: float = 4.0):
    """MSAC (Torr & Zisserman 2000) for the similarity ``B = s R A + t``: two-point samples (256
    at a time, vectorised), the cost ``sum(min(e^2, t^2))`` over every match, each new best
    refined by least squares on its inliers (three rounds), the number of samples adapted to the
    best inlier ratio ``w`` as ``log(1 - confidence) / log(1 - w^2)``. Samples whose scale lies
    outside ``[1 / max_scale, max_scale]`` are skipped.

    Returns ``(3x3 or None, inlier mask)``.
    """
    pa = np.asarray(pa, np.float64)
    pb = np.asarray(pb, np.float64)
    k = len(pa)
    if k < 2:
        return None, np.zeros(k, bool)
    rng = np.random.default_rng(seed)
    za = pa[:, 0] + 1j * pa[:, 1]
    zb = pb[:, 0] + 1j * pb[:, 1]
    t2 = float(threshold) ** 2
    best_cost, best = math.inf, None
    needed, drawn, batch = int(max_iters), 0, 256

    def score(a, b):
        e = np.abs(a * za + b - zb) ** 2
        return float(np.minimum(e, t2).sum()), e < t2

    while drawn < min(needed, int(max_iters)):
        nb = min(batch, int(max_iters) - drawn)
        i = rng.integers(0, k, nb)
        j = rng.integers(0, k - 1, nb)
        j = j + (j >= i)
        dza = za[i] - za[j]
        ok = np.abs(dza) > 1e-6
        a = np.where(ok, (zb[i] - zb[j]) / np.where(ok, dza, 1.0), 0.0)
        s = np.abs(a)
        ok &= (s > 1.0 / max_scale) & (s < max_scale)
        b = zb[i] - a * za[i]
        drawn += nb
        if not ok.any():
            continue
        a, b = a[ok], b[ok]
        e = np.abs(a[:, None] * za[None, :] + b[:, None] - zb[None, :]) ** 2
        cost = np.minimum(e, t2).sum(axis=1)
        h = int(np.argmin(cost))
        if cost[h] >= best_cost:
            continue
        cand = (complex(a[h]), complex(b[h]))
        c, inl = score(*cand)
        for _ in range(3):                                  # local optimisation
            if inl.sum() < 2:
                break
            fit = _fit_similarity(za[inl], zb[inl])
            if fit is None:
                break
            c2, inl2 = score(*fit)
            if c2 >= c:
                break
            cand, c, inl = fit, c2, inl2
        if c < best_cost:
            best_cost, best = c, cand
            w = inl.sum() / k
            if w >= 1.0:
                needed = 0
            elif w > 0:
                needed = int(math.ceil(math.log(1.0 - confidence) / math.log(1.0 - w * w)))
    if best is None:
        return None, np.zeros(k, bool)
    _, inl = score(*best)
    return _similarity_matrix(*best), inl


def _usac_params(p: MatchParams):
    import cv2

    u = cv2.UsacParams()
    u.score = cv2.SCORE_METHOD_MSAC
    u.sampler = cv2.SAMPLING_UNIFORM
    u.loMethod = cv2.LOCAL_OPTIM_INNER_LO
    u.final_polisher = cv2.LSQ_POLISHER
    u.threshold = float(p.threshold_px)
    u.confidence = float(p.confidence)
    u.maxIterations = int(p.max_iters)
    u.randomGeneratorState = int(p.seed) & 0x7FFFFFFF
    u.isParallel = False
    return u


def _plausible(T: np.ndarray, p: MatchParams) -> str:
    if T is None or not np.all(np.isfinite(T)) or abs(T[2, 2]) < 1e-12:
        return "the estimate is degenerate"
    T = T / T[2, 2]
    lin = T[:2, :2]
    if np.linalg.det(lin) <= 0:
        return "the estimate mirrors the image"
    sv = np.linalg.svd(lin, compute_uv=False)
    if sv.max() > p.max_scale_change or sv.min() < 1.0 / p.max_scale_change:
        return f"the estimate scales by {sv.min():.2f} to {sv.max():.2f} (limit {p.max_scale_change:g})"
    return ""


def estimate(pa: np.ndarray, pb: np.ndarray, params: MatchParams = MatchParams()):
    """The transform of ``pa`` to ``pb`` (``K x 2`` each) under ``params.model`` by MSAC.

    Returns ``(3x3 or None, inlier mask K, message)``; the inliers are the matches within
    ``threshold_px`` of the returned transform.
    """
    import cv2

    p = params
    k = len(pa)
    none = np.zeros(k, bool)
    need = max(int(p.min_inliers), _MIN_SAMPLE[p.model])
    if k < need:
        return None, none, f"{k} matches, fewer than the {need} needed"
    pa = np.ascontiguousarray(pa, np.float64)
    pb = np.ascontiguousarray(pb, np.float64)
    if p.model == "similarity":
        T, _ = msac_similarity(pa, pb, p.threshold_px, p.confidence, p.max_iters, p.seed, p.max_scale_change)
    else:
        try:
            fn = cv2.estimateAffine2D if p.model == "affine" else cv2.findHomography
            M, _ = fn(pa.astype(np.float32), pb.astype(np.float32), params=_usac_params(p))
        except cv2.error:
            M = None
        if M is None or np.size(M) == 0:
            T = None
        else:
            T = np.vstack([M, [0.0, 0.0, 1.0]]) if M.shape == (2, 3) else np.asarray(M, np.float64)
    if T is None:
        return None, none, "the geometric check found no consensus"
    T = np.asarray(T, np.float64)
    T = T / T[2, 2] if abs(T[2, 2]) > 1e-12 else T
    why = _plausible(T, p)
    if why:
        return None, none, why
    inl = _residuals(T, pa, pb) <= p.threshold_px
    if inl.sum() < need:
        return None, none, f"the best model has {int(inl.sum())} inliers, fewer than the {need} needed, so none is kept"
    return T, inl, ""


# ------------------------------------------------------------------------------------ matching

def nn_match(fa: Features, fb: Features, params: MatchParams = MatchParams()):
    """Descriptor matches of ``fa`` to ``fb``: ``(K x 2 indices, K distances)`` after the ratio
    test or the cross check (and ``unique``)."""
    import cv2

    empty = np.zeros((0, 2), int), np.zeros(0)
    if len(fa) == 0 or len(fb) == 0:
        return empty
    if fa.norm != fb.norm or fa.descriptors.shape[1] != fb.descriptors.shape[1]:
        raise ValueError("the two images' descriptors differ in kind (were they made by one method?)")
    norm = cv2.NORM_HAMMING if fa.norm == "hamming" else cv2.NORM_L2
    da, db = fa.descriptors, fb.descriptors
    if params.strategy == "cross":
        ms = cv2.BFMatcher(norm, crossCheck=True).match(da, db)
        idx = np.array([[m.queryIdx, m.trainIdx] for m in ms], int).reshape(-1, 2)
        dist = np.array([m.distance for m in ms], float)
    else:
        if len(fb) < 2:
            return empty
        knn = cv2.BFMatcher(norm).knnMatch(da, db, k=2)
        rows = [(m[0].queryIdx, m[0].trainIdx, m[0].distance) for m in knn
                if len(m) == 2 and m[0].distance < params.ratio * m[1].distance]
        if not rows:
            return empty
        arr = np.array(rows, float)
        idx, dist = arr[:, :2].astype(int), arr[:, 2]
    if params.unique and len(idx):
        order = np.lexsort((dist, idx[:, 1]))            # by B index, then distance
        first = np.ones(len(order), bool)
        first[1:] = idx[order[1:], 1] != idx[order[:-1], 1]
        keep = np.sort(order[first])
        idx, dist = idx[keep], dist[keep]
    return idx, dist


def match_features(fa: Features, fb: Features, params: MatchParams = MatchParams()) -> MatchResult:
    """Match two images' features and verify them geometrically (see the module docstring)."""
    t0 = time.perf_counter()
    idx, dist = nn_match(fa, fb, params)
    t1 = time.perf_counter()
    if len(idx):
        T, inl, why = estimate(fa.xy[idx[:, 0]], fb.xy[idx[:, 1]], params)
    else:
        T, inl, why = None, np.zeros(0, bool), "no descriptor matches"
    t2 = time.perf_counter()
    bd = {"match_ms": 1000.0 * (t1 - t0), "verify_ms": 1000.0 * (t2 - t1)}
    return MatchResult(fa.method, params.model, len(fa), len(fb), fa.xy, fb.xy, idx, dist, inl, T,
                       time_ms=bd["match_ms"] + bd["verify_ms"], breakdown=bd, message=why)


def match_images(img_a, img_b, method: str, params: MatchParams = MatchParams(), mask_a=None, mask_b=None,
                 prep: Optional[PrepParams] = PrepParams(), features: Optional[FeatureParams] = None) -> MatchResult:
    """Prepare (:func:`.prep.prepare`, ``prep=None`` or :data:`.prep.NO_PREP`: only to 8 bits),
    detect and describe by ``method`` (:func:`.features.detect_and_describe`) and match
    (:func:`match_features`) two images; ``mask_a`` / ``mask_b``: no-data masks (``True`` = no
    data). Keypoints and the transform are in the pixels of the images given (the preparation's
    resizing undone)."""
    prep = NO_PREP if prep is None else prep
    t0 = time.perf_counter()
    ua, ma = prepare(img_a, mask_a, prep)
    ub, mb = prepare(img_b, mask_b, prep)
    t_prep = 1000.0 * (time.perf_counter() - t0)
    fa = detect_and_describe(ua, method, ma, features)
    fb = detect_and_describe(ub, method, mb, features)
    res = match_features(fa, fb, params)
    ha, wa = np.asarray(img_a).shape[:2]
    hb, wb = np.asarray(img_b).shape[:2]
    Sa = resize_matrix((wa, ha), (ua.shape[1], ua.shape[0]))
    Sb = resize_matrix((wb, hb), (ub.shape[1], ub.shape[0]))
    if not (np.allclose(Sa, np.eye(3)) and np.allclose(Sb, np.eye(3))):
        res.xy_a = apply(np.linalg.inv(Sa), res.xy_a) if len(res.xy_a) else res.xy_a
        res.xy_b = apply(np.linalg.inv(Sb), res.xy_b) if len(res.xy_b) else res.xy_b
        if res.transform is not None:
            T = np.linalg.inv(Sb) @ res.transform @ Sa
            res.transform = T / T[2, 2]
    bd = {"prep_ms": t_prep,
          "detect_a_ms": fa.timings.get("detect_ms", 0.0), "describe_a_ms": fa.timings.get("describe_ms", 0.0),
          "detect_b_ms": fb.timings.get("detect_ms", 0.0), "describe_b_ms": fb.timings.get("describe_ms", 0.0),
          **res.breakdown}
    res.breakdown = bd
    res.time_ms = sum(v for k, v in bd.items() if k != "prep_ms")
    return res


# ------------------------------------------------------------------------------------ plotting

def _display_u8(img) -> np.ndarray:
    from .prep import to_unit

    a = np.asarray(img)
    if a.ndim == 3:
        import cv2

        a = cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_BGR2GRAY)
    if a.dtype == np.uint8:
        return a
    return np.clip(np.rint(to_unit(a) * 255.0), 0, 255).astype(np.uint8)


def plot_matches(path, img_a, img_b, result: MatchResult, max_outliers: int = 300) -> None:
    """A side-by-side PNG of A and B: every keypoint as a grey dot, the inlier matches as green
    lines, outlier matches red (at most ``max_outliers`` of them, evenly chosen), the counts on
    top. ``img_a`` / ``img_b`` are the images ``result``'s coordinates refer to."""
    import cv2

    from ..io.image import write_image

    a, b = _display_u8(img_a), _display_u8(img_b)
    head = 22
    h = max(a.shape[0], b.shape[0])
    gap = 8
    canvas = np.full((h + head, a.shape[1] + gap + b.shape[1], 3), 255, np.uint8)
    canvas[head:head + a.shape[0], :a.shape[1]] = a[..., None]
    canvas[head:head + b.shape[0], a.shape[1] + gap:] = b[..., None]
    off_b = np.array([a.shape[1] + gap, head], float)
    off_a = np.array([0.0, head])
    sh = 4                                                    # sub-pixel bits of cv2's drawing

    def pt(v):
        return tuple(int(round(c * (1 << sh))) for c in v)

    for xy, off in ((result.xy_a, off_a), (result.xy_b, off_b)):
        for v in np.asarray(xy).reshape(-1, 2):
            if np.all(np.isfinite(v)):
                cv2.circle(canvas, pt(v + off), 2 << sh, (150, 150, 150), 1, cv2.LINE_AA, sh)
    m = np.asarray(result.matches).reshape(-1, 2)
    inl = np.asarray(result.inliers, bool) if len(result.inliers) == len(m) else np.zeros(len(m), bool)
    out = np.nonzero(~inl)[0]
    if len(out) > max_outliers:
        out = out[np.linspace(0, len(out) - 1, max_outliers).astype(int)]
    for sel, colour in ((out, (40, 40, 230)), (np.nonzero(inl)[0], (30, 170, 30))):
        for i in sel:
            pa = result.xy_a[m[i, 0]] + off_a
            pb = result.xy_b[m[i, 1]] + off_b
            if np.all(np.isfinite(pa)) and np.all(np.isfinite(pb)):
                cv2.line(canvas, pt(pa), pt(pb), colour, 1, cv2.LINE_AA, sh)
    found = "no transform" if result.transform is None else "transform found"
    text = (f"{result.method}: {result.keypoints_a} / {result.keypoints_b} keypoints, {result.n_matches} matches, "
            f"{result.n_inliers} inliers ({result.model}, {found})")
    cv2.putText(canvas, text, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    write_image(path, canvas)


# ---------------------------------------------------------------------------------- benchmark

def bench_pair(img_a, img_b, methods: Sequence[str] = METHODS, repeats: int = 5, params: MatchParams = MatchParams(),
               prep: Optional[PrepParams] = PrepParams(), mask_a=None, mask_b=None,
               features: Optional[FeatureParams] = None, threads: int = 1) -> dict:
    """Speed of detect + describe + match (geometric check included) per method on one pair, on
    ``threads`` OpenCV threads (1: one core; restored afterwards). The pair is prepared once
    (its time reported apart); each method runs once untimed, then ``repeats`` times; the medians
    are kept.

    Returns ``{"threads", "repeats", "shape_a", "shape_b", "prep_ms", "methods": {method:
    {"time_ms", "detect_describe_ms", "match_ms", "verify_ms", "keypoints_a", "keypoints_b",
    "matches", "inliers", "transform_found"}}}``.
    """
    import cv2

    if repeats < 1:
        raise ValueError("repeats must be at least 1")
    old = cv2.getNumThreads()
    cv2.setNumThreads(int(threads))
    try:
        t0 = time.perf_counter()
        ua, ma = prepare(img_a, mask_a, NO_PREP if prep is None else prep)
        ub, mb = prepare(img_b, mask_b, NO_PREP if prep is None else prep)
        prep_ms = 1000.0 * (time.perf_counter() - t0)
        out = {"threads": int(threads), "repeats": int(repeats), "shape_a": list(ua.shape), "shape_b": list(ub.shape),
               "prep_ms": round(prep_ms, 3), "methods": {}}
        for m in methods:
            match_images(ua, ub, m, params, ma, mb, prep=NO_PREP, features=features)        # warm-up
            runs = [match_images(ua, ub, m, params, ma, mb, prep=NO_PREP, features=features) for _ in range(repeats)]

            def med(f):
                return round(float(np.median([f(r) for r in runs])), 3)

            r0 = runs[-1]
            out["methods"][m] = {
                "time_ms": med(lambda r: r.time_ms),
                "detect_describe_ms": med(lambda r: sum(r.breakdown[k] for k in ("detect_a_ms", "describe_a_ms",
                                                                                 "detect_b_ms", "describe_b_ms"))),
                "match_ms": med(lambda r: r.breakdown["match_ms"]),
                "verify_ms": med(lambda r: r.breakdown["verify_ms"]),
                "keypoints_a": r0.keypoints_a, "keypoints_b": r0.keypoints_b, "matches": r0.n_matches,
                "inliers": r0.n_inliers, "transform_found": r0.transform is not None}
        return out
    finally:
        cv2.setNumThreads(old)
