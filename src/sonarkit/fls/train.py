"""Training an FLS model from annotated frames (document E, Sec. III): everything
:func:`~sonarkit.fls.pipeline.classify_frame` needs, learned, not drawn by hand.

:func:`train_model` takes polar frames and their label images (:data:`~sonarkit.core.fls.LABELS`):

* the background model: per-bearing Gaussians fitted to the histograms of the frames with every
  annotated (non-background) pixel left out, the document's Bg_N models ("randomly sampling 1, 10,
  25 and 50 images [...] with all annotated areas set to 0", Sec. III.A);
* the top- and bottom-pulse templates, the modem template and the modem levels, averaged from
  the annotated interference (:mod:`sonarkit.fls.interference`);
* the ground template, averaged from the annotated grounds in the Cartesian image
  (:mod:`sonarkit.fls.ground`);
* the frame-level detectors: every score of every frame (Sec. III.A.1-2's experiments), a ROC per
  score, and per artifact the score detecting the most annotated frames within a false-positive
  budget (``max_fpr``: 1 % for the modem, 2 % for the pulse, the issue's targets), its threshold
  the highest that detects that many (:func:`~sonarkit.fls.interference.threshold_at_fpr`: halfway
  between the last admitted score and the next); the top- and bottom-pulse detectors then
  get half the pulse budget each, since a frame has pulse noise when either fires. Each part's
  detector is calibrated on the frames with that part's pulse against the frames with no pulse at
  all: a frame whose pulse is in the other part is neither (its band's faint middle reaches across
  the frame, and counting it a false positive of this part set the threshold far too high)
  (:func:`joint_thresholds`, the best pair for the frame's budget, fitted the training frames and
  did not carry to held-out ones: it is kept as a function, not used).

Without labels for an artifact (no annotated frame shows it) its template and detector are left
out and the model never reports it.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Sequence
from typing import Callable, Optional

import numpy as np

from ..core.fls import LABELS, FLSFrame, fan_to_cartesian
from .background import BackgroundParams, fit_background, smooth
from .model import FLSModel

__all__ = ["TrainParams", "train_model", "frame_scores", "choose_detector", "joint_thresholds"]


@dataclass(frozen=True)
class TrainParams:
    """max_fpr_modem, max_fpr_pulse: the detectors' false-positive budgets on the training frames
    (ours: the issue's targets, 1 % and 2 %). min_part_pixels: a frame's top or bottom part holds
    pulse noise when at least this many of its pixels are annotated so (ours). cart_height_px: the
    Cartesian image the ground template is learned in (333, the BlueView's). ground_shape: the
    template's grid (rows, cols; ours). pulse_nadir_share, nadir_max_m: the seabed's nadir line
    left out of the pulse's code score as ``ClassifyParams.pulse_nadir_share`` and
    ``EdgeParams.nadir_max_m`` leave it out when classifying (set them alike; 0: off)."""

    max_fpr_modem: float = 0.01
    max_fpr_pulse: float = 0.02
    min_part_pixels: int = 200
    cart_height_px: int = 333
    ground_shape: tuple = (48, 64)
    background: BackgroundParams = BackgroundParams()
    pulse_nadir_share: float = 0.9
    nadir_max_m: float = 5.0


def frame_scores(smoothed: np.ndarray, interference, exclude_bins: Optional[tuple] = None) -> dict:
    """Every modem and pulse score of one smoothed frame, as floats: ``{"modem": {...}, "pulse":
    {...}}`` (the keys of :func:`~sonarkit.fls.interference.interference_scores`; ``exclude_bins``:
    the range bins the pulse's code score leaves out, as
    :func:`~sonarkit.fls.pipeline.classify_frame` finds them, ``FrameResult.pulse_exclude``)."""
    from .interference import interference_scores, score_info

    out = {"modem": {}, "pulse": {}}
    if interference is None:
        return out
    sc = interference_scores(smoothed, interference, exclude_bins=exclude_bins)
    for kind in ("modem", "pulse"):
        for k, v in sc[kind].items():
            if score_info(k)[0] is not None:
                out[kind][k] = float(getattr(v, "score", v)) if v is not None else float("nan")
    return out


def choose_detector(scores: dict, truth: Sequence[bool], max_fpr: float, names: Optional[Sequence[str]] = None,
                    use: Optional[Sequence[bool]] = None):
    """Of the named score columns (``scores[name]``: one value per frame), the one detecting the
    most ``truth`` frames at a false-positive rate within ``max_fpr`` (ties: the lower false-positive
    rate, then the first). ``use``: only these frames count (neither positive nor negative
    otherwise; e.g. a bottom-only pulse frame when the top-pulse detector is calibrated). Returns
    ``({"score", "threshold", "greater", "tpr", "fpr"}, per-score table)``, or ``(None, table)``
    when no frame is positive."""
    from .interference import score_info, threshold_at_fpr

    t = np.asarray(truth, bool)
    keep = np.ones(t.shape, bool) if use is None else np.asarray(use, bool)
    t = t[keep]
    table = {}
    if not t.any():
        return None, table
    best = None
    for name in (names or list(scores)):
        method, g = score_info(name)
        if method is None:
            continue
        s = np.asarray(scores[name], dtype=float)[keep]
        if not np.isfinite(s).any():
            continue
        thr, tpr, fpr = threshold_at_fpr(s, t, max_fpr, greater=g)
        table[name] = {"threshold": thr, "tpr": tpr, "fpr": fpr, "greater": g}
        key = (tpr, -fpr)
        if best is None or key > best[0]:
            best = (key, name)
    if best is None:
        return None, table
    name = best[1]
    return {"score": name, **{k: table[name][k] for k in ("threshold", "greater", "tpr", "fpr")}}, table


def _candidates(v: np.ndarray, neg: np.ndarray, k: int) -> np.ndarray:
    """Thresholds (``score >= t`` fires) halfway between the ``k`` highest distinct negative
    scores and the next lower ones, and one above every score (nothing fires)."""
    fin = v[np.isfinite(v)]
    top = float(fin.max()) if fin.size else 0.0
    out = [top + max(abs(top) * 1e-6, 1e-9)]
    nv = np.unique(v[neg & np.isfinite(v)])[::-1]
    allv = np.unique(fin)
    for x in nv[:k]:
        below = allv[allv < x]
        out.append((x + below[-1]) / 2 if below.size else x - max(abs(x) * 1e-6, 1e-9))
    if not nv.size and allv.size:                        # no negative scored: fire on every positive
        out.append(float(allv[0]) - max(abs(float(allv[0])) * 1e-6, 1e-9))
    return np.asarray(out)


def joint_thresholds(top, bottom, greater_top: bool, greater_bottom: bool, truth, max_fpr: float):
    """Thresholds of two part detectors whose OR is the frame's decision: the pair detecting the
    most ``truth`` frames with a frame false-positive rate within ``max_fpr`` (ties: the lower
    rate). Returns ``(t_top, t_bottom, tpr, fpr)`` or None without positives or negatives."""
    t = np.asarray(truth, bool)
    if not t.any() or t.all():
        return None
    a = np.asarray(top, float) * (1 if greater_top else -1)
    b = np.asarray(bottom, float) * (1 if greater_bottom else -1)
    a = np.where(np.isfinite(a), a, -np.inf)
    b = np.where(np.isfinite(b), b, -np.inf)
    neg = ~t
    k = int(np.ceil(max_fpr * neg.sum())) * 3 + 3
    ca, cb = _candidates(a, neg, k), _candidates(b, neg, k)
    fa = (a[:, None] >= ca[None, :]).astype(np.int64)
    fb = (b[:, None] >= cb[None, :]).astype(np.int64)
    both_n = fa[neg].T @ fb[neg]
    fp = fa[neg].sum(0)[:, None] + fb[neg].sum(0)[None, :] - both_n
    both_p = fa[t].T @ fb[t]
    tp = fa[t].sum(0)[:, None] + fb[t].sum(0)[None, :] - both_p
    fpr = fp / neg.sum()
    tpr = tp / t.sum()
    ok = fpr <= max_fpr + 1e-12
    score = np.where(ok, tpr - 1e-6 * fpr, -np.inf)
    i, j = np.unravel_index(int(np.argmax(score)), score.shape)
    ta = float(ca[i]) * (1 if greater_top else -1)
    tb = float(cb[j]) * (1 if greater_bottom else -1)
    return ta, tb, float(tpr[i, j]), float(fpr[i, j])


class _FrameError(Exception):
    """A frame's own error, carried through a learner that takes ValueError for "nothing to learn"."""


class _Smoothed(Sequence):
    """The frames' smoothed images (:func:`~sonarkit.fls.background.smooth`), computed on each
    access."""

    def __init__(self, frames):
        self.frames = frames

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, k):
        return smooth(self.frames[k].polar)

    def frame_shape(self, k):
        """The shape of frame ``k`` (without smoothing it)."""
        return self.frames[k].polar.shape


class _NotBackground(Sequence):
    """Per frame, the pixels its label image does not mark background, computed on each access."""

    def __init__(self, labels):
        self.labels = labels

    def __len__(self):
        return len(self.labels)

    def __getitem__(self, k):
        return np.asarray(self.labels[k]) != LABELS["background"]


def train_model(frames: Sequence[FLSFrame], labels: Sequence[np.ndarray], params: TrainParams = TrainParams(),
                progress: Optional[Callable[[int, int], None]] = None) -> FLSModel:
    """Learn an :class:`~sonarkit.fls.model.FLSModel` from annotated polar frames (see the module
    docstring). ``labels``: one (n_beams, n_bins) label image per frame."""
    from .ground import learn_ground_template
    from .interference import (InterferenceModel, PulseTemplates, learn_modem_levels, learn_modem_template,
                               learn_pulse_templates, part_rows)

    frames = frames if isinstance(frames, Sequence) else list(frames)
    labels = labels if isinstance(labels, Sequence) else list(labels)
    if not len(frames) or len(frames) != len(labels):
        raise ValueError("train_model: one label image per frame, at least one frame")
    shape = frames[0].polar.shape
    if any(f.polar.shape != shape for f in frames) or any(np.shape(lab) != shape for lab in labels):
        raise ValueError("train_model: the frames and label images must share one shape")
    n = len(frames)
    # the frames are smoothed where they are used, one at a time (a 5 x 5 Gaussian costs a
    # fraction of a millisecond): the training set is held once, as given, not three times over
    sm = _Smoothed(frames)
    has_modem, has_top, has_bot, n_ground = [], [], [], []
    nb = shape[0]
    pp = InterferenceModel().pulse_params
    rows = pp.rows_for(nb)
    top_r, bot_r = part_rows(nb, "top", rows), part_rows(nb, "bottom", rows)
    for i, lab in enumerate(labels):
        lab = np.asarray(lab)
        has_modem.append(bool((lab == LABELS["modem"]).sum() >= params.min_part_pixels))
        has_top.append(bool((lab[top_r[0]:top_r[1]] == LABELS["pulse"]).sum() >= params.min_part_pixels))
        has_bot.append(bool((lab[bot_r[0]:bot_r[1]] == LABELS["pulse"]).sum() >= params.min_part_pixels))
        n_ground.append(int((lab == LABELS["ground"]).sum()))
        if progress:
            progress(i + 1, 3 * n)
    bgm = fit_background(sm, masks=_NotBackground(labels), bearings=frames[0].bearings,
                         params=params.background, smoothed=True, ranges=frames[0].ranges)

    def _try(fn, *a, **k):
        try:
            return fn(*a, **k)
        except ValueError:                    # nothing annotated to learn from
            return None

    pulse = _try(learn_pulse_templates, sm, labels, smoothed=True) if (any(has_top) or any(has_bot)) else None
    if pulse is not None and pulse.top is None and pulse.bottom is None:
        pulse = None
    modem = _try(learn_modem_template, sm, labels, smoothed=True) if any(has_modem) else None
    levels = _try(learn_modem_levels, sm, labels, bgm, smoothed=True) if any(has_modem) else None
    inter = InterferenceModel(pulse=pulse if pulse is not None else PulseTemplates(None, None), modem=modem,
                              modem_levels=levels)

    # the ground's frames, each drawn in Cartesian coordinates as the learner reaches it
    g_idx = [i for i in range(n) if n_ground[i] >= 300]

    def cart(i, img, mode="linear"):
        try:
            return fan_to_cartesian(frames[i], img, params.cart_height_px, mode)
        except ValueError as exc:             # the frame's own fault: not "nothing to learn" (_try)
            raise _FrameError(exc) from None

    carts = (cart(i, sm[i]) for i in g_idx)
    masks = (cart(i, (np.asarray(labels[i]) == LABELS["ground"]).astype(np.uint8), "nearest").image > 0
             for i in g_idx)
    try:
        ground = _try(learn_ground_template, carts, masks, shape=params.ground_shape, smoothed=True) if g_idx else None
    except _FrameError as exc:
        raise exc.args[0] from None
    if progress:
        progress(2 * n, 3 * n)

    from dataclasses import replace as _replace

    from .ground import EdgeParams, nadir_line

    cols = {"modem": {}, "pulse": {}}
    edge = _replace(EdgeParams(), nadir_max_m=params.nadir_max_m)
    for i in range(n):
        s = sm[i]
        # the pulse's code score leaves out the seabed's nadir line, as classify_frame does
        # (ClassifyParams.pulse_nadir_share), so that the thresholds fit its scores
        excl = None
        if frames[i].units == "m" and params.pulse_nadir_share > 0:
            excl = nadir_line(s, frames[i].polar, bgm.for_bearings(frames[i].bearings, frames[i].ranges),
                              frames[i].ranges, edge, share=params.pulse_nadir_share)
        sc = frame_scores(s, inter, exclude_bins=excl)
        for kind in ("modem", "pulse"):
            for k, v in sc[kind].items():
                cols[kind].setdefault(k, []).append(v)
        if progress:
            progress(2 * n + i + 1, 3 * n)
    detectors = {}
    tables = {}
    if modem is not None or any(has_modem):
        d, tables["modem"] = choose_detector(cols["modem"], has_modem, params.max_fpr_modem)
        if d:
            detectors["modem"] = d
    # a part's detector is calibrated on the frames with that part's pulse against the frames with
    # no pulse at all: a pulse in the other part (its band's middle reaches across the frame) is no
    # false positive of the frame, whose decision is "either part fires"
    any_pulse = np.array([a or b for a, b in zip(has_top, has_bot)], bool)
    part_use = {"top": np.asarray(has_top, bool) | ~any_pulse, "bottom": np.asarray(has_bot, bool) | ~any_pulse}
    part_names = {part: [k for k in cols["pulse"] if part in k.split("_")] for part in ("top", "bottom")}
    for part, truth in (("top", has_top), ("bottom", has_bot)):
        names = part_names[part]
        if names:
            d, tables["pulse_" + part] = choose_detector(cols["pulse"], truth, params.max_fpr_pulse, names,
                                                         use=part_use[part])
            if d:
                detectors["pulse_" + part] = d
    if "pulse_top" in detectors and "pulse_bottom" in detectors:
        # a frame has pulse noise when either part fires: each part gets half the budget, so that
        # the frame's false-positive rate stays within it (a joint search over both thresholds
        # fitted the training frames and did not carry to held-out ones); the score is chosen
        # again at that budget, where it is used (at the whole budget the code score and its
        # prominence tie on the training sets, at half of it the prominence detects more)
        for part, truth in (("top", has_top), ("bottom", has_bot)):
            d, tables["pulse_" + part + "_half"] = choose_detector(cols["pulse"], truth, params.max_fpr_pulse / 2,
                                                                   part_names[part], use=part_use[part])
            if d:
                detectors["pulse_" + part] = d
        pulse_truth = any_pulse
        fire = np.zeros(len(pulse_truth), bool)
        for part in ("top", "bottom"):
            d = detectors["pulse_" + part]
            v = np.asarray(cols["pulse"][d["score"]], float)
            fire |= (v >= d["threshold"]) if d["greater"] else (v <= d["threshold"])
        tables["pulse_frame"] = {"tpr": float(fire[pulse_truth].mean()) if pulse_truth.any() else float("nan"),
                                 "fpr": float(fire[~pulse_truth].mean()) if (~pulse_truth).any() else float("nan")}
    trained = {"n_frames": n, "n_modem": int(sum(has_modem)), "n_pulse_top": int(sum(has_top)),
               "n_pulse_bottom": int(sum(has_bot)), "n_ground": len(g_idx), "shape": list(shape),
               "range_max_m": float(frames[0].range_max), "fov_deg": float(np.degrees(frames[0].fov)),
               "units": frames[0].units,
               "roc_tables": tables}
    return FLSModel(background=bgm, interference=inter, ground=ground, detectors=detectors, trained_on=trained)
