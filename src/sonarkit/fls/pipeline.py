"""One forward-looking sonar frame classified into background, interference, ground and obstacles.

Document E's processing chain (Sec. II): "The four models were then applied to the original sonar
image after smoothing with a 5x5 Gaussian filter. [...] noise and backscatter background was
estimated, followed by a search for the presence of artifacts from other acoustic sources. Areas
not well described by the first three techniques were fit with a ground model. Remaining pixels
that were not well described were grouped by proximity". The image is the mixture of the models'
scores, ``I(x, y) = max_i p_i(x, y)`` (:func:`mixture`).

:func:`classify_frame` runs it on one :class:`~sonarkit.core.fls.FLSFrame`:

1. :func:`~sonarkit.fls.background.smooth` (5 x 5 Gaussian);
2. background score, 0.98 within 3 sigma of the bearing's mean (:mod:`sonarkit.fls.background`);
3. pulse and modem detection (one score each against a threshold calibrated on annotated frames)
   and, when detected, their pixels (:mod:`sonarkit.fls.interference`);
4. the ground: the Cartesian image of the pixels still unexplained, its clusters over 300 px as
   seeds, the 5-parameter template fitted by Nelder-Mead on NCC (:mod:`sonarkit.fls.ground`); inside
   the fitted ground a pixel scores ``ground_score`` unless it is far brighter than the ground's own
   level on its bearing (an object standing on the ground);
5. the mixture rule, then the unexplained pixels clustered into obstacles (:mod:`sonarkit.fls.obstacles`).

Beyond the document: the self-check fit score. The document scores the ground fit against an
annotated ground; a frame being classified has none, so ``ground_fit_score`` is the document's ``e``
against the frame's own *observed* ground, outlined as an annotator outlines it
(:func:`observed_outline`: per bearing, from where a run of pixels above the background's 3 sigma
that no noise model explained begins, to the far range), in the Cartesian image, on the bearings
that can show the bed. Where an interference model claims most of a bearing (a modem frame), that
bearing is left out; when the fit's bearings are mostly such, or the outline holds under 30 % of
the fitted ground (the background model explains the bed's echo, as a frame's own background
estimated where the bed fills every bearing can), the score is NaN and the class
``"unassessed"``. (Until the fifth session of 2026-12-24 the reference was the observed pixels
themselves, patchy where the outline is whole: on simulated seed 53 it called 147 of the 192
frames the evaluation scores excellent "unacceptable"; ``self_check="pixels"`` keeps it.) The
evaluation scores against the true ground instead.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from ..core.fls import LABELS, FLSFrame, fan_to_cartesian
from ..core.jit import njit
from .background import BackgroundParams, background_inside, fit_background_robust, smooth
from .ground import EdgeParams, GroundParams
from .obstacles import LocalParams, ObstacleParams, obstacle_stage
from .interference import DestripeParams

__all__ = ["ClassifyParams", "FrameResult", "classify_frame", "mixture", "frame_background", "own_background", "background_params_for",
           "row_median_iqr", "model_applies", "observed_outline"]


@dataclass(frozen=True)
class ClassifyParams:
    """The chain's settings (defaults: the document's where it gives them).

    background, ground, obstacles: the models' parameters.
    refine_edge, edge: after the document's template fit, the ground's top edge refined per bearing
        in the polar frame (:func:`~sonarkit.fls.ground.refine_ground_edge`, beyond the document).
    cart_height_px: the Cartesian image's height (333, the BlueView's Cartesian image, Sec. I.B).
    model_range_factor, model_fov_factor: the learned templates and detectors are used on frames
        whose far range and field of view are within these factors of the training frames' (ours:
        :func:`model_applies`).
    ground_score: the score of a pixel inside the fitted ground (ours: below the background's 0.98,
        so a background-like pixel inside the ground's outline stays background).
    ground_bright_k: inside the fitted ground, a pixel brighter than the ground's median on its
        bearing by more than this many robust sigmas is not ground (an object on the ground; ours).
    min_score: a pixel whose best score is below this is unexplained (ours; every model scores 0 or
        its constant, so any value in (0, 0.95) is the same rule).
    ground_background: the level of the background estimated from the frames themselves (no
        background in the model) where the ground is modelled (:func:`model_applies`):
        ``BackgroundParams.robust_level`` ``"lowest_mode"`` (ours): a bed filling most of each
        bearing is then not taken for the water (on the second simulator, :mod:`sonarkit.sim.seabed`,
        the ground was good or excellent in 12.5 % of the frames with the median, see the README);
        elsewhere ``background.robust_level`` (the median) stands.
    self_check, self_check_min_seen, self_check_min_observed: the reference of the self-check
        score (module docstring): ``"outline"`` (ours, the default: the outline of the observed
        ground, judged where at least ``self_check_min_seen`` of the fit's bearings can show the
        bed and the outline holds at least ``self_check_min_observed`` of the fitted ground there,
        else unassessed) or ``"pixels"`` (the observed pixels themselves, the earlier rule).
    pulse_nadir_share: the seabed's nadir line (:func:`~sonarkit.fls.ground.nadir_line`: lit on
        this share of the bearings' blocks, thinner than ``edge.nadir_max_m``, dark water before it)
        is left out of the pulse's code score (ours, issue 9; 0: off). Its side-lobe echo is one
        range on every bearing, the same fine range structure on every row, as a digital code's;
        the natural-rate seeds' false pulses were mostly such lines (with the ripples behind them).
        Measured on the coherence profiles of the six training sets and seeds 40-43 with the
        shipped thresholds: false pulses 20 -> 14 of 843 training frames, 32 -> 13 of 682 on the
        seeds, detection unchanged (327 of 357, 112 of 118); share 0.8: 15 and 17 false at the same
        detection, 0.95: one seed-42 pulse lost. The shipped detectors were calibrated without it.
    modem_destripe, destripe, modem_margin: in a frame found to hold modem noise, the obstacles are
        looked for with the modem's periodic pattern (:func:`~sonarkit.fls.interference.modem_pattern`,
        ``destripe`` its parameters) taken out of the smoothed frame, and ``modem_margin`` of it
        again, and the modem's label is the pattern's cells (:func:`~sonarkit.fls.interference.
        pattern_mask`) instead of the document's band between the background's 3 sigma and the
        modem level (ours, issue 9). The document's modem pixels hide whatever lies under the
        pattern, the ground and the obstacles, and the pattern's cells brighter than the modem
        level were taken for objects: in the 304 modem frames of development seeds 40-47, 23 of
        their 469 obstacles of 1 m or more were found (4.9 %), with 3,078 detections of which 29
        touch an obstacle (0.9 %); with the pattern taken out, 130 (27.7 %) with 1,941 detections,
        186 of them on an obstacle (9.6 %). If no pattern is found (no cell over the background's
        n sigma) the document's mask stays. The ground stage keeps the document's mask (with the
        destriped frame a seed lost 1-7 ground fits on 4 of the 8 seeds). The margin: the pattern
        found holds about 40 % of the pattern's mean and its cells vary in level, so what is left
        of the brighter ones looked like objects; margin 0.25 / 0.5 / 0.75 on the same frames:
        167 / 135 / 107 found with 4,871 / 1,954 / 1,209 detections (4.8 / 9.9 / 12.7 % on an
        obstacle).
    """

    background: BackgroundParams = field(default_factory=BackgroundParams)
    ground: GroundParams = field(default_factory=GroundParams)
    obstacles: ObstacleParams = field(default_factory=ObstacleParams)
    edge: EdgeParams = field(default_factory=EdgeParams)
    local: LocalParams = field(default_factory=LocalParams)
    refine_edge: bool = True
    cart_height_px: int = 333
    model_range_factor: float = 3.0
    model_fov_factor: float = 1.5
    ground_score: float = 0.95
    ground_bright_k: float = 4.0
    min_score: float = 0.5
    ground_background: str = "lowest_mode"
    self_check: str = "outline"
    self_check_min_seen: float = 0.5
    self_check_min_observed: float = 0.3
    pulse_nadir_share: float = 0.9
    modem_destripe: bool = True
    destripe: DestripeParams = field(default_factory=DestripeParams)
    modem_margin: float = 0.5

    def __post_init__(self):
        if self.self_check not in ("outline", "pixels"):
            raise ValueError(f"ClassifyParams.self_check must be 'outline' or 'pixels', not {self.self_check!r}")
        if not (0.0 <= self.self_check_min_seen <= 1.0 and 0.0 <= self.self_check_min_observed <= 1.0):
            raise ValueError("ClassifyParams.self_check_min_seen and self_check_min_observed must be within 0..1")


@dataclass
class FrameResult:
    """What :func:`classify_frame` found in one frame.

    labels: (n_beams, n_bins) uint8 polar label image (:data:`~sonarkit.core.fls.LABELS`);
    modem, pulse: the frame-level decisions, with their ``scores``; ground: the fit's parameters
    (``GroundFit.to_dict()``, None without a template), ``ground_mask`` its polar mask,
    ``ground_fit_score`` the self-check score (see the module docstring) and its class;
    obstacles: the obstacles' dicts (:func:`~sonarkit.fls.obstacles.find_obstacles`);
    timings: seconds per stage.
    """

    labels: np.ndarray
    modem: bool
    pulse: bool
    scores: dict
    ground: Optional[dict]
    ground_mask: np.ndarray
    ground_fit_score: float
    ground_class: str
    obstacles: list
    obstacle_labels: np.ndarray
    timings: dict
    fit: object = None
    pulse_exclude: Optional[tuple] = None


def mixture(scores: dict) -> tuple:
    """Document E, Sec. II: ``I(x, y) = max_i p_i(x, y)``. ``scores`` maps a label name to its
    per-pixel score array (all one shape); returns ``(best, label)``: the highest score and the
    :data:`LABELS` code of the model giving it (the first in ``scores``' order on ties)."""
    names = list(scores)
    stack = np.stack([np.asarray(scores[n], dtype=np.float32) for n in names])
    k = np.argmax(stack, axis=0)
    best = np.take_along_axis(stack, k[None], axis=0)[0]
    codes = np.array([LABELS[n] for n in names], dtype=np.uint8)
    return best, codes[k]


def _mixture_fast(p_bg, p_modem, p_pulse, p_ground):
    """:func:`mixture` of the four models in one pass: each model scores either 0 or its own
    constant, so the maximum is decided by the order of those constants (modem and pulse 1,
    background 0.98, ground ``ground_score``), ties going to the first as in :func:`mixture`."""
    cands = [(1, p_bg), (2, p_modem), (3, p_pulse), (4, p_ground)]
    level = {code: float(p.max()) if p.size else 0.0 for code, p in cands}
    order = sorted(cands, key=lambda c: -level[c[0]])          # stable: ties keep the order above
    lab = np.zeros(p_bg.shape, np.uint8)
    for code, p in reversed(order):                            # the highest constant written last
        if level[code] > 0:
            np.copyto(lab, np.uint8(code), where=p > 0)
    lut = np.zeros(5, np.float32)
    for code, _ in cands:
        lut[code] = level[code]
    return lut[lab], lab



def observed_outline(observed: np.ndarray, valid: np.ndarray, known: Optional[np.ndarray] = None,
                     window_frac: float = 0.03, fill: float = 0.5, min_known: float = 0.5):
    """The ground an annotator would outline from the frame's own observed pixels (ours, for the
    self-check score): per bearing, from the first range bin where at least ``fill`` of the known
    cells of the next ``window_frac`` of the bins are observed (a run of bed, not a speck of
    speckle; a window needs a quarter of its cells known), from the run's first observed cell to
    the far range, inside the fan. ``known``: the cells no interference model claimed (default:
    every valid cell). Returns ``(outline, seen)``: the outline (n_beams, n_bins) and, per
    bearing, whether at least ``min_known`` of its valid cells are known (the bearings the check
    can judge)."""
    code = _outline_code(observed, valid, known, window_frac, fill, min_known)
    return (code & 4) > 0, (code & 8).any(axis=1)


def _outline_code(observed, valid, known, window_frac=0.03, fill=0.5, min_known=0.5) -> np.ndarray:
    """One uint8 image of the masks the ground stage remaps (one nearest-neighbour remap for all):
    bit 0 valid, bit 1 observed, bit 2 the observed outline (:func:`observed_outline`), bit 3 the
    valid cells of a bearing the self-check can judge."""
    val = np.ascontiguousarray(valid, dtype=np.bool_)
    obs = np.ascontiguousarray(observed, dtype=np.bool_)
    kn = val if known is None else np.ascontiguousarray(known, dtype=np.bool_)
    nr = obs.shape[1]
    w = max(3, int(round(window_frac * nr)))
    return _outline_code_nb(obs, val, kn, w, float(fill), float(min_known))


@njit(cache=True)
def _outline_code_nb(obs, val, kn, w, fill, min_known):
    nb, nr = obs.shape
    code = np.zeros((nb, nr), np.uint8)
    for i in range(nb):
        n_val = 0
        n_kn = 0
        for j in range(nr):
            if val[i, j]:
                code[i, j] = 1
                n_val += 1
                if kn[i, j]:
                    n_kn += 1
                if obs[i, j]:
                    code[i, j] |= 2
        if n_val > 0 and n_kn >= min_known * n_val:
            for j in range(nr):
                if val[i, j]:
                    code[i, j] |= 8
        if nr < w:
            continue
        # the first window of w bins whose known cells are at least a quarter of it and at least
        # ``fill`` of them observed
        ro = 0
        rk = 0
        for j in range(w):
            if val[i, j] and kn[i, j]:
                rk += 1
                if obs[i, j]:
                    ro += 1
        start = -1
        for j in range(nr - w + 1):
            if rk >= 0.25 * w and ro >= fill * rk:
                start = j
                break
            if j + w < nr:
                if val[i, j] and kn[i, j]:
                    rk -= 1
                    if obs[i, j]:
                        ro -= 1
                jj = j + w
                if val[i, jj] and kn[i, jj]:
                    rk += 1
                    if obs[i, jj]:
                        ro += 1
        if start < 0:
            continue
        while start < nr and not (obs[i, start] and kn[i, start] and val[i, start]):
            start += 1
        for j in range(start, nr):
            if val[i, j]:
                code[i, j] |= 4
    return code


def _self_check(fit, gmask, code, cart_code, params) -> float:
    """The self-check score (module docstring): the document's ``e`` of the fitted ground against
    the outline of the frame's own observed ground (:func:`observed_outline`; ``code`` and its
    Cartesian remap ``cart_code`` as :func:`_outline_code` makes them), on the bearings that can
    show the bed (an interference model claimed under half of their cells); NaN (unassessed) when
    those are under ``self_check_min_seen`` of the bearings the fit covers, or the outline holds
    under ``self_check_min_observed`` of the fitted ground there."""
    from .ground import ground_fit_score

    covered = gmask.any(axis=1)
    n_seen = np.count_nonzero((code & 8).any(axis=1) & covered)
    if n_seen == 0 or n_seen < params.self_check_min_seen * covered.sum():
        return math.nan
    judged = gmask & (code & 8).any(axis=1)[:, None]
    if judged.any() and np.count_nonzero(judged & ((code & 4) > 0)) < params.self_check_min_observed * judged.sum():
        # the observed pixels show almost none of the fitted ground: the background model explains
        # the bed's echo (a frame's own background, estimated where the bed fills every bearing),
        # or there is no bed; either way there is nothing to judge the fit by
        return math.nan
    judged_cart = (cart_code & 8) > 0
    tmpl = np.asarray(fit.mask, bool) & judged_cart
    return float(ground_fit_score(tmpl, ((cart_code & 4) > 0) & judged_cart, water_side=params.ground.water_side))


def _unexplained(valid, *masks):
    """The valid cells that none of the noise models' ``masks`` (None: empty) explains."""
    out = valid.copy()
    for m in masks:
        if m is not None:
            out &= ~m
    return out


def _ground_level(s, gmask, observed):
    """The ground's median per bearing over its observed cells (:func:`row_median_iqr`), None
    without any."""
    inside = gmask & observed
    return row_median_iqr(s, inside)[0] if inside.any() else None


def _mixture_labels(models, valid, olab, min_score):
    """The final label image from the models' boolean masks ``[(code, mask or None, constant)]``
    (in :func:`_mixture_fast`'s order): a model's level is its constant where its mask has any cell,
    the highest level wins (ties: the first), then :func:`_final_labels`' relabelling."""
    present = [(code, m, lvl if (m is not None and lvl > 0 and m.any()) else 0.0) for code, m, lvl in models]
    order = sorted(present, key=lambda c: -c[2])                 # stable: ties keep the order above
    order = [c for c in order if c[2] > 0]
    bg = LABELS["background"]
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    masks, codes = [], []
    for code, m, lvl in order[:4]:
        masks.append(np.ascontiguousarray(m, dtype=np.bool_))
        # a best score below min_score leaves the cell unexplained: background (as float32 scores)
        codes.append(code if float(np.float32(lvl)) >= min_score else bg)
    while len(masks) < 4:
        masks.append(np.zeros_like(valid))
        codes.append(bg)
    codes.append(bg)                                             # no model: unexplained
    return _final_labels(masks[0], masks[1], masks[2], masks[3], np.array(codes, np.uint8), valid,
                         np.ascontiguousarray(olab, dtype=np.int32), LABELS["obstacle"], LABELS["none"])


def row_median_iqr(img: np.ndarray, mask: np.ndarray, bins: int = 256):
    """Per row of ``img``, the median of the masked pixels and a robust sigma (the interquartile
    range / 1.349), from one per-row histogram (``bins`` levels over the image's range: exact to a
    level); NaN rows (nothing masked) take the rows' median."""
    nb = img.shape[0]
    img = np.ascontiguousarray(img, dtype=np.float32)
    lo = float(img.min())
    hi = float(img.max())
    scale = (bins - 1) / max(hi - lo, 1e-9)
    # per row, the histogram of the masked pixels' levels (float32 arithmetic, as NumPy's on a
    # float32 image) and the first level whose cumulative count reaches each quantile
    k, n = _row_quantile_bins(img, np.ascontiguousarray(mask, dtype=np.bool_), np.float32(lo), np.float32(scale),
                              bins, np.array([0.25, 0.5, 0.75]))
    out = [np.where(n > 0, lo + k[:, i] / scale, np.nan) for i in range(3)]
    q1, med, q3 = out
    sig = (q3 - q1) / 1.349
    if np.isfinite(med).any():
        med = np.where(np.isfinite(med), med, np.nanmedian(med))
        sig = np.where(np.isfinite(sig), sig, np.nanmedian(sig))
    else:
        med = np.zeros(nb)
        sig = np.ones(nb)
    return med, np.maximum(sig, 1.0 / scale)



@njit(cache=True)
def _row_quantile_bins(img, mask, lo, scale, bins, fracs):
    """:func:`row_median_iqr`'s per-row histograms: per row the first level ``k`` whose cumulative
    count of masked pixels reaches ``max(f n, 1)`` for each ``f`` of ``fracs``, and ``n``."""
    nb, nr = img.shape
    nf = len(fracs)
    ks = np.zeros((nb, nf), np.int64)
    ns = np.zeros(nb, np.int64)
    h = np.zeros(bins, np.int64)
    for i in range(nb):
        h[:] = 0
        cnt = 0
        for j in range(nr):
            if mask[i, j]:
                q = int((img[i, j] - lo) * scale)
                h[q] += 1
                cnt += 1
        ns[i] = cnt
        for f in range(nf):
            t = max(fracs[f] * cnt, 1.0)
            c = 0
            kk = 0
            for b in range(bins):
                c += h[b]
                if c >= t:
                    kk = b
                    break
            ks[i, f] = kk
    return ks, ns


@njit(cache=True)
def _final_labels(m1, m2, m3, m4, c, valid, olab, obstacle, none):
    """The label image from up to four boolean masks in priority order (``m1`` first; ``c[q]`` the
    label a cell of mask ``q`` gets, ``c[4]`` that of a cell in none), then obstacle cells
    (``olab > 0``) ``obstacle`` and cells outside ``valid`` ``none``."""
    nb, nr = valid.shape
    out = np.empty((nb, nr), np.uint8)
    c1, c2, c3, c4, c0 = c[0], c[1], c[2], c[3], c[4]
    for i in range(nb):
        for j in range(nr):
            v = c0
            if m4[i, j]:
                v = c4
            if m3[i, j]:
                v = c3
            if m2[i, j]:
                v = c2
            if m1[i, j]:
                v = c1
            if olab[i, j] > 0:
                v = obstacle
            if not valid[i, j]:
                v = none
            out[i, j] = v
    return out


def frame_background(frames, params: BackgroundParams = BackgroundParams()):
    """A background model from the frames to be classified themselves (robust: objects do not bias
    it; one frame is enough): :func:`~sonarkit.fls.background.fit_background_robust` (``params``:
    see :func:`background_params_for`)."""
    frames = list(frames)
    return fit_background_robust([smooth(f.polar) for f in frames], bearings=frames[0].bearings,
                                 params=params, smoothed=True, raw=[f.polar for f in frames])


def own_background(frame: FLSFrame, smoothed: np.ndarray, model, params: "ClassifyParams"):
    """The frame's own background, as :func:`classify_frame` estimates it when neither a
    background nor the model's applies: :func:`~sonarkit.fls.background.fit_background_robust` of
    the frame's ``smoothed`` image, its raw one for the display's floor, at
    :func:`background_params_for`'s level."""
    return fit_background_robust([smoothed], bearings=frame.bearings, params=background_params_for(model, frame, params),
                                 smoothed=True, raw=[frame.polar])


def background_params_for(model, frame, params: "ClassifyParams") -> BackgroundParams:
    """The background parameters of a frame's own background estimate: ``params.background`` at
    ``params.ground_background``'s level where the model's ground applies to the frame."""
    if model_applies(model, frame, params) and getattr(model, "ground", None) is not None:
        return replace(params.background, robust_level=params.ground_background)
    return params.background


def _score_value(v) -> float:
    if v is None:
        return math.nan
    return float(getattr(v, "score", v))


def _decide(det: Optional[dict], scores: dict) -> bool:
    if not det:
        return False
    v = _score_value(scores.get(det["score"]))
    if math.isnan(v):
        return False
    return v >= det["threshold"] if det.get("greater", True) else v <= det["threshold"]


def model_applies(model, frame, params: "ClassifyParams") -> bool:
    """The learned templates and detector thresholds belong to the sonar they were learned on: the
    ground template is sized in metres, the interference detectors are calibrated on its frames.
    They are used on a frame whose far range and field of view are within
    ``params.model_range_factor`` and ``params.model_fov_factor`` of the training frames' (or when the
    model does not say what it was trained on); on another sonar only the background and the
    obstacles are modelled. A frame in pixel units (no geometry) is no sonar's: False."""
    if frame.units != "m":
        return False
    t = model.trained_on or {}
    r = t.get("range_max_m")
    fov = t.get("fov_deg")
    if r and np.isfinite(r) and r > 0:
        k = max(float(params.model_range_factor), 1.0)
        if not r / k <= frame.range_max <= r * k:
            return False
    if fov and np.isfinite(fov) and fov > 0 and frame.n_beams > 1:
        k = max(float(params.model_fov_factor), 1.0)
        f = float(np.degrees(frame.fov))
        if not fov / k <= f <= fov * k:
            return False
    return True


def classify_frame(frame: FLSFrame, model, params: ClassifyParams = ClassifyParams(),
                   background=None) -> FrameResult:
    """Classify one frame (see the module docstring). ``model``: an
    :class:`~sonarkit.fls.model.FLSModel`; ``background``: a background model to use instead of the
    model's (e.g. :func:`frame_background` of the recording); with neither, the frame's own."""
    from .ground import (FrameStats, fit_class, fit_ground, ground_fit_score, ground_mask_polar, ground_seeds,
                         nadir_line, refine_ground_edge)
    from .interference import (interference_scores, modem_mask, modem_pattern, pattern_mask, pulse_marks,
                               pulse_mask, score_info)

    if min(np.shape(frame.polar)) < 2:
        raise ValueError(f"classify_frame: a frame of at least 2 beams and 2 ranges, not {np.shape(frame.polar)}")
    t = {}
    t0 = time.perf_counter()
    s = smooth(frame.polar)
    valid = frame.polar > 0
    stats = FrameStats(s, frame.polar)      # the range profile and display type, shared by the edge steps
    t["smooth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    applies = model_applies(model, frame, params)
    # a model's background is its sonar's: for a frame of another sonar, the frame's own
    bg = background if background is not None else (model.background if applies else None)
    if bg is None:
        bg = own_background(frame, s, model, params)
    else:
        bg = bg.for_bearings(frame.bearings, frame.ranges)
    m_bg = background_inside(s, bg, params.background)          # background_score > 0
    t["background"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    det = model.detectors or {}
    it = model.interference
    scores = {}
    modem = pulse = False
    m_modem = m_pulse = None                                    # boolean masks, None: empty
    pulse_exclude = None
    pattern = None                                              # the modem's pattern (modem_destripe)
    if it is not None and applies:
        want_m = tuple({score_info(det["modem"]["score"])[0]} - {None}) if "modem" in det else ()
        want_p = tuple({score_info(det[k]["score"])[0] for k in ("pulse_top", "pulse_bottom") if k in det} - {None})
        if "stats" in want_p and it.pulse is not None and not {"ncc", "sad"} & set(want_p):
            want_p = want_p + ("ncc",)        # the statistics' band is marked where a template matches best
        if want_p and params.pulse_nadir_share > 0:
            pulse_exclude = nadir_line(s, frame.polar, bg, frame.ranges, params.edge, share=params.pulse_nadir_share,
                                       stats=stats)
        sc = interference_scores(s, it, want_p, want_m, exclude_bins=pulse_exclude) if (want_m or want_p) \
            else {"modem": {}, "pulse": {}}
        ms, ps = sc["modem"], sc["pulse"]
        scores = {"modem": {k: _score_value(v) for k, v in ms.items() if score_info(k)[0]},
                  "pulse": {k: _score_value(v) for k, v in ps.items() if score_info(k)[0]}}
        modem = _decide(det.get("modem"), ms)
        top = _decide(det.get("pulse_top"), ps)
        bottom = _decide(det.get("pulse_bottom"), ps)
        pulse = top or bottom
        if modem and it.modem_levels is not None:
            m_modem = modem_mask(s, bg, it.modem_levels, it.modem_params.n_sigma)
        if modem and params.modem_destripe:
            pattern = modem_pattern(s, params.destripe)
            m_cells = pattern_mask(pattern, bg, it.modem_params.n_sigma)
            if not m_cells.any():                   # no periodic pattern found: the document's mask
                pattern = None
        if pulse:                               # each part marked by its own detector's method
            m_pulse = pulse_mask(s.shape, pulse_marks(ps, det, top, bottom, s.shape, it.pulse))
    t["interference"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # pixels not explained by a noise model (inside the fan): the ground's and obstacles' candidates
    observed = _unexplained(valid, m_bg, m_modem, m_pulse)
    gmask = np.zeros(s.shape, bool)
    gdict = None
    fit = None
    e_self = math.nan
    g_class = "none"
    g_level = None
    if model.ground is not None and frame.units == "m" and applies:
        cart = fan_to_cartesian(frame, s, params.cart_height_px)
        # the masks in one nearest-neighbour remap (bits: valid, observed, the self-check's outline
        # of the observed ground and the bearings it can judge; see _outline_code)
        code = _outline_code(observed, valid, _unexplained(valid, m_modem, m_pulse))
        cart_code = fan_to_cartesian(frame, code, params.cart_height_px, "nearest").image
        cart_obs = (cart_code & 2) > 0
        cart_valid = (cart_code & 1) > 0
        seeds = ground_seeds(cart_obs, params.ground.min_cluster_px)
        fit = fit_ground(cart, model.ground, seeds, params.ground, smoothed=True, valid=cart_valid)
        if params.refine_edge:
            fit = refine_ground_edge(fit, frame, s, bg, params.edge, cart_valid=cart_valid, stats=stats)
        if fit.accepted:
            gdict = fit.to_dict()
            gmask = ground_mask_polar(fit, frame) & valid
            if params.self_check == "outline":
                e_self = _self_check(fit, gmask, code, cart_code, params)
                g_class = "unassessed" if math.isnan(e_self) else fit_class(e_self)
            else:
                e_self = ground_fit_score(fit.mask, cart_obs, water_side=params.ground.water_side)
                g_class = fit_class(e_self)
            g_level = _ground_level(s, gmask, observed)       # per bearing, for the shadows' depth
    t["ground"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # an object stands out from its local surroundings (the ground at its bearing and range, or
    # the background); texture at the surroundings' own level is not one
    if pattern is not None:
        # ours: the obstacles looked for with the modem's periodic pattern taken out of the frame
        # (the document's modem pixels hide whatever lies under the pattern), and modem_margin
        # of it again (its cells' own levels vary); its cells brighter than the background's
        # n sigma are the modem's label
        s = s - np.float32(1.0 + params.modem_margin) * pattern
        observed = _unexplained(valid, background_inside(s, bg, params.background), m_pulse)
        m_modem = m_cells
        g_level = _ground_level(s, gmask, observed)
    obstacles, olab, bright = obstacle_stage(frame, s, bg, observed, gmask, g_level, params.obstacles, params.local)
    m_ground = gmask & ~bright
    # the mixture (as _mixture_fast: every model scores 0 or its constant), then: unexplained
    # cells at their surroundings' level are ground texture the template missed; unexplained
    # specks too small to be a hazard are background; obstacles; cells outside the fan none
    labels = _mixture_labels([(LABELS["background"], m_bg, float(params.background.score)),
                              (LABELS["modem"], m_modem, 1.0), (LABELS["pulse"], m_pulse, 1.0),
                              (LABELS["ground"], m_ground, float(params.ground_score))],
                             valid, olab, params.min_score)
    t["obstacles"] = time.perf_counter() - t0
    return FrameResult(labels=labels, modem=bool(modem), pulse=bool(pulse), scores=scores, ground=gdict,
                       ground_mask=gmask, ground_fit_score=float(e_self), ground_class=g_class,
                       obstacles=obstacles, obstacle_labels=olab, timings=t, fit=fit, pulse_exclude=pulse_exclude)
