"""Document E's evaluation against a simulated ground truth (``sonarkit sim fls``): every figure of
the document's results beside ours.

For each frame of a simulated set (``frames.npz`` with its ``labels`` and ``obstacle_ids``, and
``truth.json``) the frame is classified (:func:`sonarkit.fls.pipeline.classify_frame`) and compared
with the truth. The background model of a frame is its site's (sonar session's), fitted on the
first eight object-free frames of ``background/`` as a vehicle calibrates at the start of a
mission; without that folder, the model file's, else each frame's own robust estimate.

* **modem / pulse** (document Sec. IV.A.1-2, Fig. 19-26): the frame-level decision against the
  frame's flag (detection = detected / frames with it, false positive = flagged / frames without
  it), and a ROC curve per score (every detector of :func:`sonarkit.fls.train.frame_scores`);
* **background** (Sec. IV.A, Fig. 17-18): the share of the truth's background pixels within 3
  sigma of the background model used (BgFit), and its ROC over the number of sigmas;
* **ground** (Sec. IV.B, Tables VI-IX): per frame with a true ground (the visible one where the set
  carries it, else the labels') of at least 300 Cartesian pixels, the document's fit score ``e`` of the fitted ground against what an annotator outlines
  (per bearing, everything from the first ground cell out: a patchy bed is one ground) in the
  333-row Cartesian image, and its class; the share good or excellent per site. The annotator's
  ground is the ground as it shows on the display (the simulator's ``ground_visible``: its echo 3
  sigma of the *smoothed* frame's speckle over the background; the document's annotators outlined
  what they saw), where the set carries it, else the per-pixel labels' ground. Beside it the
  outline of the per-pixel labels (a cell is ground when its echo rises 3 sigma of the *raw*
  speckle: a dim patch of bed over 15-25 bearings is then background from the near range on, and
  its outline has radial slits no annotator draws), and the strict figure, against the per-column
  silhouette of the per-pixel truth (every patch and gap of a patchy bed moves its top);
* **obstacles**: a true obstacle is found when a detected obstacle's pixels touch its labelled
  pixels. The headline is obstacles of 1 m or more with labelled pixels (an obstacle that echoes
  nothing above the noise cannot be seen); the unfiltered figure (every true obstacle) is reported
  beside it with what the filter removed. Precision: detected obstacles touching any true obstacle
  / all detected.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..core.errors import InputError
from ..core.fls import LABELS
from ..core.jsonsafe import jsonable
from .fls_metrics import auc, match_obstacles
from .harness import pct as _pct

__all__ = ["load_sim_set", "evaluate_set", "write_outputs", "outside_model_note", "DOCUMENT"]

#: the document's figures (Sec. IV; abstract), beside which ours are shown
DOCUMENT = {
    "modem": "100 % detected, < 3 % false positives (best template, SAD); statistics 97 %, no false positive",
    "pulse": "top pulse 90 % (NCC), 92 % (SAD); bottom pulse <= 70 % before false positives",
    "background_explained": "> 96.5 % of background pixels",
    "ground_good_or_excellent": "ground correct > 93 % of the time in most sites",
    "obstacle_recall": "not measured (obstacles shown in two figures)",
    "speed": "MATLAB: up to a minute a frame; sonar refresh 1.25 s",
}
TARGETS = {"modem": (0.99, 0.01), "pulse": (0.95, 0.02), "background_explained": 0.97,
           "ground_good_or_excellent": 0.95, "obstacle_recall": 0.95}


@dataclass
class SimSet:
    frames: list
    labels: np.ndarray
    ids: Optional[np.ndarray]
    truth: list
    path: Path
    background: Optional["SimSet"] = None
    ground_visible: Optional[np.ndarray] = None


def load_sim_set(root) -> SimSet:
    """A ``sonarkit sim fls`` folder (``frames.npz`` + ``truth.json``)."""
    from ..io.fls_npz import read_fls_npz, read_fls_npz_extras

    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder (give the output folder of `sonarkit sim fls`)")
    fp, tp = root / "frames.npz", root / "truth.json"
    for p in (fp, tp):
        if not p.is_file():
            raise InputError(f"{p}: missing (give the output folder of `sonarkit sim fls`)")
    frames = list(read_fls_npz(fp))
    ex = read_fls_npz_extras(fp)
    if "labels" not in ex:
        raise InputError(f"{fp}: holds no ground-truth labels")
    labels = ex["labels"]
    if labels.shape != (len(frames),) + frames[0].polar.shape:
        raise InputError(f"{fp}: labels of shape {labels.shape} for {len(frames)} frames of {frames[0].polar.shape}")
    try:
        truth = json.loads(tp.read_text())["frames"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{tp}: not a sonarkit sim truth file ({exc.__class__.__name__})") from None
    if len(truth) != len(frames):
        raise InputError(f"{tp}: {len(truth)} truth entries for {len(frames)} frames")
    bg = load_sim_set(root / "background") if (root / "background" / "frames.npz").is_file() else None
    gv = ex.get("ground_visible")
    if gv is not None and gv.shape != labels.shape:
        gv = None
    return SimSet(frames, labels, ex.get("obstacle_ids"), truth, root, bg, gv)


def background_experiment(bs: "SimSet", ks=(1, 4, 8), n_test: int = 4) -> dict:
    """Document E, Sec. III.A / IV.A (Fig. 17): per site (a sonar session), background models
    fitted on the first ``k`` object-free frames and applied to its last ``n_test`` ones; the
    share of their (non-zero) pixels within 3 sigma (BgFit), pooled over the sites, per ``k``. Also
    the document's comparison of the Gaussian with the polynomial and sum-of-sines fits (RMS)."""
    from ..fls.background import background_explained, compare_histogram_fits, fit_background, smooth

    by_site = {}
    for f, t in zip(bs.frames, bs.truth):
        by_site.setdefault(t.get("site", "?"), []).append(f)
    n_site = min((len(v) for v in by_site.values()), default=0)
    if n_site < 2:
        return {"by_training_frames": {}, "histogram_fit_rms": None, "n_test_per_site": 0, "sites": sorted(by_site)}
    n_test = max(1, min(n_test, n_site // 3))
    ks = [k for k in ks if k + n_test <= n_site] or [n_site - n_test]
    out = {}
    rms = None
    from ..fls.background import BackgroundModel

    for k in ks:
        fit_n = fit_d = tot = 0
        for site, fs in by_site.items():
            if len(fs) < k + n_test:
                continue
            train = [smooth(f.polar) for f in fs[:k]]
            test = [smooth(f.polar) for f in fs[-n_test:]]
            m = fit_background(train, bearings=fs[0].bearings, smoothed=True, ranges=fs[0].ranges)
            md = BackgroundModel(m.mu, m.sigma, m.bearings, m.n_frames, m.method)   # the document's: no profile
            truth = [np.ones(x.shape, bool) for x in test]
            n = sum(int((x > 0).sum()) for x in test)
            fit_n += background_explained(test, truth, m) * n
            fit_d += background_explained(test, truth, md) * n
            tot += n
            if rms is None and k == max(ks):
                rms = compare_histogram_fits(train, every=32)
        out[str(k)] = {"explained": _rate(fit_n, tot), "explained_document": _rate(fit_d, tot), "pixels": tot}
    return {"by_training_frames": out, "histogram_fit_rms": rms, "n_test_per_site": n_test,
            "sites": sorted(by_site)}


def _rate(num, den):
    return (num / den) if den else float("nan")


#: the pulse contrasts (the truth's ``pulse_band.contrast_sigma``) the evaluation tabulates
PULSE_CONTRAST_BINS = (0.0, 1.0, 2.0, 4.0, 8.0, math.inf)


def display_table(by_display: Optional[dict]) -> list:
    """The Markdown lines of the obstacles per display law (the truth's ``display``: ``linear``
    amplitude or ``log`` compressed), or none when the set holds one law only or does not say."""
    if not by_display or len(by_display) < 2:
        return []
    lines = ["| display (truth) | frames | obstacles >= 1 m found | detections | precision | false obstacles a frame |",
             "|---|---|---|---|---|---|"]
    for k, v in by_display.items():
        fpf = v["false_per_frame"]
        lines.append(f"| {k} | {v['frames']} | {v['found']} / {v['n']} ({_pct(v['recall'])}) | {v['detected']} | "
                     f"{_pct(v['precision'])} | {'-' if fpf is None else f'{fpf:.1f}'} |")
    return lines + [""]


def pulse_by_contrast(rows: list, min_contrast_sigma: float = 3.0) -> dict:
    """Pulse detection by how far each pulse stands out (the simulator's truth
    ``pulse_band.contrast_sigma``: its amplitude in speckle sigmas of what it is seen against, on
    the median cell of its stronger part; see :func:`sonarkit.sim.fls_render.pulse_contrast`).
    ``rows``: the evaluation's per-frame rows. Returns ``{"bins": [{"lo", "hi", "n", "found"}],
    "with_modem": {"n", "found"}, "without_modem": {...}, "detectable": {"min_contrast_sigma", "n",
    "found", "detection", "removed_faint", "unmeasured"}}`` (the last bin's ``hi`` None: no upper bound); the detectable figure counts the pulse frames at ``min_contrast_sigma`` or
    more; ``removed_faint`` those under it, ``unmeasured`` those whose truth carries no contrast
    (sets made before it was recorded), both left out of it."""
    pulses = [r for r in rows if r["pulse"]]
    bins = []
    for lo, hi in zip(PULSE_CONTRAST_BINS[:-1], PULSE_CONTRAST_BINS[1:]):
        sel = [r for r in pulses if r.get("pulse_contrast_sigma") is not None and lo <= r["pulse_contrast_sigma"] < hi]
        bins.append({"lo": lo, "hi": hi if math.isfinite(hi) else None, "n": len(sel),
                     "found": sum(bool(r["pulse_found"]) for r in sel)})
    measured = [r for r in pulses if r.get("pulse_contrast_sigma") is not None]
    strong = [r for r in measured if r["pulse_contrast_sigma"] >= min_contrast_sigma]
    found = sum(bool(r["pulse_found"]) for r in strong)
    by_modem = {}
    for key, flag in (("with_modem", True), ("without_modem", False)):
        sel = [r for r in pulses if bool(r.get("modem")) == flag]
        by_modem[key] = {"n": len(sel), "found": sum(bool(r["pulse_found"]) for r in sel)}
    return {"bins": bins, **by_modem,
            "detectable": {"min_contrast_sigma": min_contrast_sigma, "n": len(strong), "found": found,
                           "detection": _rate(found, len(strong)), "removed_faint": len(measured) - len(strong),
                           "unmeasured": len(pulses) - len(measured)}}


_OUTLINE = {"visible": "the ground as it shows on the smoothed frame",
            "labels": "the per-pixel labels' ground"}


def _outline(frame, ground_polar: np.ndarray, height_px: int) -> np.ndarray:
    """What an annotator outlines as the ground (document E annotated "the silhouette of all
    objects" with LabelMe): per bearing, everything from its first true ground cell to the far
    range, the patchy bed's dim gaps and the side lobes' nadir ring included; in the Cartesian
    image."""
    from ..core.fls import fan_to_cartesian

    g = np.asarray(ground_polar, bool)
    has = g.any(axis=1)
    first = np.argmax(g, axis=1)
    cols = np.arange(g.shape[1])[None, :]
    out = has[:, None] & (cols >= first[:, None]) & (frame.polar > 0)
    return fan_to_cartesian(frame, out.astype(np.uint8), height_px, "nearest").image > 0


def _site_backgrounds(bs: "SimSet", k: int = 8) -> dict:
    """Per site (a sonar session), the background model of its first ``k`` object-free frames: the
    calibration a vehicle makes at the start of a mission (document E, Sec. III.A trains the
    background on object-free frames; its figure says ten are enough)."""
    from ..fls.background import fit_background

    by_site = {}
    for f, t in zip(bs.frames, bs.truth):
        by_site.setdefault(t.get("site", "?"), []).append(f)
    return {site: fit_background(fs[:k]) for site, fs in by_site.items()}


def evaluate_set(ss: SimSet, model, params=None, progress: Optional[Callable[[int, int], None]] = None,
                 min_obstacle_m: float = 1.0, min_contrast_sigma: float = 3.0,
                 min_pulse_contrast_sigma: float = 3.0) -> dict:
    """Classify every frame of ``ss`` with ``model`` and score it (see the module docstring).
    Returns the summary dict (the issue's ``summary.json`` keys, shares 0 to 1, plus details) and
    the per-frame rows under ``"rows"``, ROC inputs under ``"roc"``."""
    from ..core.fls import fan_to_cartesian
    from ..fls.background import background_explained, background_roc, smooth
    from ..fls.ground import fit_class, ground_fit_score, silhouette
    from ..fls.pipeline import ClassifyParams, classify_frame, model_applies, own_background
    from ..fls.train import frame_scores

    params = params or ClassifyParams()
    rows = []
    score_cols = {"modem": {}, "pulse": {}}
    flags = {"modem": [], "pulse": [], "pulse_top": [], "pulse_bottom": []}
    bg_smoothed, bg_truth, bg_models = [], [], []
    obs_all = obs_kept = 0
    found_all = found_kept = 0
    removed = {"small": 0, "unlabelled": 0}
    n_det = found_det = 0                 # kept and standing out from their surroundings
    faint = 0                             # kept, but under min_contrast_sigma (or unmeasured)
    by_kind = {}
    by_interf = {}
    by_display = {}                       # per the frame's display law (truth): linear or log
    n_pred = n_pred_ok = 0
    n_outside = 0                         # frames outside the model's sonar: no interference, no ground
    times = []
    by_site = {}
    nb = ss.frames[0].n_beams
    from ..fls.interference import PulseParams, part_rows

    pr = PulseParams().rows_for(nb)
    top_r, bot_r = part_rows(nb, "top", pr), part_rows(nb, "bottom", pr)
    site_bg = _site_backgrounds(ss.background) if ss.background is not None else {}
    for i, (f, lab, t) in enumerate(zip(ss.frames, ss.labels, ss.truth)):
        s = smooth(f.polar)
        if t.get("site") in site_bg:
            bgm = site_bg[t["site"]].for_bearings(f.bearings, f.ranges)
        elif model.background is not None:
            bgm = model.background.for_bearings(f.bearings, f.ranges)
        else:
            bgm = own_background(f, s, model, params)
        import time as _t
        t0 = _t.perf_counter()
        res = classify_frame(f, model, params, background=bgm)
        n_outside += not model_applies(model, f, params)
        times.append(_t.perf_counter() - t0)
        sc = frame_scores(s, model.interference, exclude_bins=res.pulse_exclude)
        for kind in ("modem", "pulse"):
            for k, v in sc[kind].items():
                score_cols[kind].setdefault(k, []).append(v)
        pl = lab == LABELS["pulse"]
        flags["modem"].append(bool(t["modem"]))
        flags["pulse"].append(bool(t["pulse"]))
        flags["pulse_top"].append(bool(pl[top_r[0]:top_r[1]].any()))
        flags["pulse_bottom"].append(bool(pl[bot_r[0]:bot_r[1]].any()))
        if i % 4 == 0:                    # the background's pixels of every fourth frame (memory)
            bg_smoothed.append(s)
            bg_truth.append(lab == LABELS["background"])
            bg_models.append(bgm)
        # ground
        g_true = lab == LABELS["ground"]
        e = e_strict = e_vis = e_lab = math.nan
        cls = strict_cls = vis_cls = lab_cls = "no ground"
        if res.fit is not None:
            cart_true = fan_to_cartesian(f, g_true.astype(np.uint8), params.cart_height_px, "nearest").image > 0
            # a frame has ground when the headline's ground (the visible one where the set carries
            # it, else the labels') covers at least min_cluster_px Cartesian pixels
            cart_sel = cart_true if ss.ground_visible is None else fan_to_cartesian(
                f, (ss.ground_visible[i] > 0).astype(np.uint8), params.cart_height_px, "nearest").image > 0
            if cart_sel.sum() >= params.ground.min_cluster_px:
                fit_mask = np.asarray(res.fit.mask, bool) if res.fit.accepted else np.zeros(cart_true.shape, bool)
                e_lab = ground_fit_score(fit_mask, _outline(f, g_true, params.cart_height_px),
                                         water_side=params.ground.water_side)
                lab_cls = fit_class(e_lab)
                e_strict = ground_fit_score(fit_mask, silhouette(cart_true), water_side=params.ground.water_side)
                strict_cls = fit_class(e_strict)
                if ss.ground_visible is not None:
                    e_vis = ground_fit_score(fit_mask, _outline(f, ss.ground_visible[i] > 0, params.cart_height_px),
                                             water_side=params.ground.water_side)
                    vis_cls = fit_class(e_vis)
                # the headline: the annotator's outline of the ground as it shows on the display
                # (the smoothed frame), else of the per-pixel labels
                e, cls = (e_vis, vis_cls) if ss.ground_visible is not None else (e_lab, lab_cls)
        # obstacles
        ids = ss.ids[i] if ss.ids is not None else None
        masks_all, masks_kept, det_flags, kinds = [], [], [], []
        for k, o in enumerate(t.get("obstacles") or []):
            m = (ids == int(o.get("id", k + 1))) if ids is not None else np.zeros(lab.shape, bool)
            obs_all += 1
            masks_all.append(m)
            big = float(o.get("size_m", 0.0)) >= min_obstacle_m
            if not big:
                removed["small"] += 1
            elif not m.any():
                removed["unlabelled"] += 1
            else:
                masks_kept.append(m)
                c = o.get("contrast_sigma")
                det_flags.append(c is not None and float(c) >= min_contrast_sigma)
                kinds.append(str(o.get("kind", "?")))
        fa, correct = match_obstacles(res.obstacle_labels, masks_all)
        fk, _ = match_obstacles(res.obstacle_labels, masks_kept)
        df = np.asarray(det_flags, bool)
        n_det += int(df.sum())
        found_det += int((fk & df).sum()) if len(df) else 0
        faint += int((~df).sum())
        for kd, hit, dd in zip(kinds, fk, df):
            e_ = by_kind.setdefault(kd, {"n": 0, "found": 0, "n_detectable": 0, "found_detectable": 0})
            e_["n"] += 1
            e_["found"] += int(hit)
            e_["n_detectable"] += int(dd)
            e_["found_detectable"] += int(hit and dd)
        # per the frame's interference (truth): how much of the recall modem / pulse frames hold
        cond = "modem" if t.get("modem") else ("pulse" if t.get("pulse") else "clean")
        e_ = by_interf.setdefault(cond, {"frames": 0, "n": 0, "found": 0})
        e_["frames"] += 1
        e_["n"] += len(masks_kept)
        e_["found"] += int(fk.sum())
        e_ = by_display.setdefault(str(t.get("display") or "?"), {"frames": 0, "n": 0, "found": 0, "detected": 0,
                                                                   "detected_correct": 0})
        e_["frames"] += 1
        e_["n"] += len(masks_kept)
        e_["found"] += int(fk.sum())
        e_["detected"] += len(correct)
        e_["detected_correct"] += int(correct.sum())
        found_all += int(fa.sum())
        found_kept += int(fk.sum())
        obs_kept += len(masks_kept)
        n_pred += len(correct)
        n_pred_ok += int(correct.sum())
        site = t.get("site", "?")
        st = by_site.setdefault(site, {"frames": 0, "ground_frames": 0, "good_or_excellent": 0,
                                       "classes": {"excellent": 0, "good": 0, "poor": 0, "unacceptable": 0}})
        st["frames"] += 1
        if cls in st["classes"]:
            st["ground_frames"] += 1
            st["classes"][cls] += 1
            st["good_or_excellent"] += cls in ("excellent", "good")
            st["strict_good_or_excellent"] = st.get("strict_good_or_excellent", 0) + (strict_cls in ("excellent", "good"))
            st["visible_good_or_excellent"] = st.get("visible_good_or_excellent", 0) + (vis_cls in ("excellent", "good"))
            st["labels_good_or_excellent"] = st.get("labels_good_or_excellent", 0) + (lab_cls in ("excellent", "good"))
        pb = t.get("pulse_band") or {}
        rows.append({"index": i, "site": site, "modem": bool(t["modem"]), "modem_found": res.modem,
                     "pulse": bool(t["pulse"]), "pulse_found": res.pulse,
                     "pulse_contrast_sigma": pb.get("contrast_sigma") if t["pulse"] else None,
                     "ground_e": e, "ground_class": cls,
                     "ground_e_strict": e_strict, "ground_e_visible": e_vis, "ground_e_labels": e_lab,
                     "obstacles_true": len(masks_all), "obstacles_true_1m": len(masks_kept),
                     "obstacles_found_1m": int(fk.sum()), "obstacles_detected": len(correct),
                     "obstacles_detected_correct": int(correct.sum()), "ms": 1000 * times[-1]})
        if progress:
            progress(i + 1, len(ss.frames))

    def det(kind):
        truth = np.array([r[kind] for r in rows])
        found = np.array([r[kind + "_found"] for r in rows])
        P, N = int(truth.sum()), int((~truth).sum())
        return {"detection": _rate(int((truth & found).sum()), P), "false_positive": _rate(int((~truth & found).sum()), N),
                "n_with": P, "n_without": N}

    # background: BgFit with each frame's own model, pooled over the sampled frames
    fit_n = tot_n = 0
    for img, bt, bm in zip(bg_smoothed, bg_truth, bg_models):
        share = background_explained([img], [bt], bm)
        n = int((bt & (img > 0)).sum())
        if n:
            fit_n += share * n
            tot_n += n
    bg_roc = None
    if bg_smoothed:
        ks, fpr, tpr = background_roc(bg_smoothed[:1], bg_truth[:1], bg_models[0])
        bg_roc = {"n_sigma": ks.tolist(), "fpr": fpr.tolist(), "tpr": tpr.tolist()}
    bexp = background_experiment(ss.background) if ss.background is not None else None
    # the headline's background figure: on object-free test frames when the set holds them,
    # else on the scenes' background pixels (each frame's own model)
    from_free = bool(bexp and bexp["by_training_frames"])
    gf = sum(s["ground_frames"] for s in by_site.values())
    ge = sum(s["good_or_excellent"] for s in by_site.values())
    for s in by_site.values():
        s["share"] = _rate(s["good_or_excellent"], s["ground_frames"])
        s["labels_share"] = _rate(s.get("labels_good_or_excellent", 0), s["ground_frames"])
        s["strict_share"] = _rate(s.get("strict_good_or_excellent", 0), s["ground_frames"])
    ge_strict = sum(s.get("strict_good_or_excellent", 0) for s in by_site.values())
    ge_vis = sum(s.get("visible_good_or_excellent", 0) for s in by_site.values())
    ge_lab = sum(s.get("labels_good_or_excellent", 0) for s in by_site.values())
    summary = {
        "n_frames": len(rows),
        "modem": det("modem"),
        "pulse": det("pulse"),
        "background_explained": (bexp["by_training_frames"][max(bexp["by_training_frames"], key=int)]["explained"]
                                 if from_free else _rate(fit_n, tot_n)),
        "ground_good_or_excellent": _rate(ge, gf),
        "obstacle_recall": _rate(found_kept, obs_kept),
        "obstacle_precision": _rate(n_pred_ok, n_pred),
        "details": {
            "ground_frames": gf, "ground_by_site": by_site, "frames_outside_model": n_outside,
            "background_explained_on": "object-free test frames" if from_free else
            "the scenes' background pixels (the set holds no object-free frames)",
            "pulse_by_contrast": pulse_by_contrast(rows, min_pulse_contrast_sigma),
            "ground_good_or_excellent_strict": _rate(ge_strict, gf),
            "ground_good_or_excellent_visible": _rate(ge_vis, gf) if ss.ground_visible is not None else None,
            "ground_good_or_excellent_labels": _rate(ge_lab, gf),
            "ground_outline": "visible" if ss.ground_visible is not None else "labels",
            "obstacles": {"true_1m_labelled": obs_kept, "found": found_kept, "true_all": obs_all,
                          "found_all": found_all, "recall_all": _rate(found_all, obs_all),
                          "removed_by_filter": removed, "detected": n_pred, "detected_correct": n_pred_ok,
                          "min_size_m": min_obstacle_m,
                          "detectable": {"min_contrast_sigma": min_contrast_sigma, "n": n_det,
                                         "found": found_det, "recall": _rate(found_det, n_det),
                                         "removed_faint": faint},
                          "by_kind": {k: dict(v, recall=_rate(v["found"], v["n"]),
                                              recall_detectable=_rate(v["found_detectable"], v["n_detectable"]))
                                      for k, v in sorted(by_kind.items())},
                          "by_interference": {k: dict(v, recall=_rate(v["found"], v["n"]))
                                              for k, v in sorted(by_interf.items())},
                          "by_display": {k: dict(v, recall=_rate(v["found"], v["n"]),
                                                 precision=_rate(v["detected_correct"], v["detected"]),
                                                 false_per_frame=_rate(v["detected"] - v["detected_correct"], v["frames"]))
                                         for k, v in sorted(by_display.items())}},
            "background_pixels": tot_n,
            "background_in_scenes": _rate(fit_n, tot_n),
            "background_experiment": bexp,
            "ms_per_frame_median": float(np.median(times)) * 1000 if times else float("nan"),
            "detectors": dict(model.detectors or {}),
        },
    }
    return {"summary": summary, "rows": rows,
            "roc": {"scores": score_cols, "flags": flags, "background": bg_roc}}


def _roc_curves(scores: dict, truth, names):
    from ..fls.interference import roc, score_info

    out = {}
    t = np.asarray(truth, bool)
    if not t.any() or t.all():
        return out
    for n in names:
        method, greater = score_info(n)
        v = np.asarray(scores.get(n, []), float)
        if method is None or len(v) != len(t) or not np.isfinite(v).any():
            continue
        fpr, tpr, _ = roc(v, t, greater)
        out[n] = (fpr, tpr)
    return out


def _plot_roc(path: Path, curves: dict, title: str, budget: Optional[float] = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    for name, (fpr, tpr) in curves.items():
        ax.step(fpr, tpr, where="post", label=f"{name} (AUC {auc(fpr, tpr):.3f})")
    if budget is not None:
        ax.axvline(budget, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("false positive rate (frames without it)")
    ax.set_ylabel("true positive rate (frames with it)")
    ax.set_xlim(-0.01, 1.0)
    ax.set_ylim(0, 1.02)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _bg_on(details: dict) -> str:
    """What the headline's background figure was measured on (its row in the Markdown table)."""
    on = details.get("background_explained_on", "object-free test frames")
    return "object-free test frames; range-profiled model" if on == "object-free test frames" else \
        "no object-free frames in the set: the scenes' background pixels, each frame's own model"


def _doc_bg(details: dict):
    """The object-free frames' share within 3 sigma of the document's per-bearing model (the
    background experiment's largest training set), or None."""
    be = details.get("background_experiment") or {}
    by = be.get("by_training_frames") or {}
    if not by:
        return None
    return by[max(by, key=int)].get("explained_document")


def outside_model_note(n: int, n_frames: int) -> str:
    """What :func:`evaluate_set`'s figures mean for frames outside the model's sonar (one sentence)."""
    return (f"{n} of {n_frames} frames are outside the model's sonar (its far range and field of view): their "
            "interference and ground are not modelled, so the ground figures leave them out and the modem and "
            "pulse figures count them as not detected; train a model on frames of this sonar (sonarkit fls train) "
            "to score those.")


def write_outputs(result: dict, out: Path) -> None:
    """``summary.json``, ``frames.csv``, ``summary.md`` (ours beside the document's figures) and the
    ROC plots (``roc_modem.png``, ``roc_pulse_top.png``, ``roc_pulse_bottom.png``,
    ``roc_background.png``) into ``out``."""
    import csv

    out = Path(out)
    s = result["summary"]
    # shares of no frames (a set without modem or pulse frames) are null, not NaN: strict JSON
    (out / "summary.json").write_text(json.dumps(jsonable(s), indent=1, allow_nan=False))
    rows = result["rows"]
    if rows:
        with (out / "frames.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    roc = result["roc"]
    sc, fl = roc["scores"], roc["flags"]
    curves = {
        "modem": _roc_curves(sc["modem"], fl["modem"], list(sc["modem"])),
        "pulse_top": _roc_curves(sc["pulse"], fl["pulse_top"], [k for k in sc["pulse"] if "top" in k.split("_")]),
        "pulse_bottom": _roc_curves(sc["pulse"], fl["pulse_bottom"],
                                    [k for k in sc["pulse"] if "bottom" in k.split("_")]),
    }
    for name, c in curves.items():
        if c:
            _plot_roc(out / f"roc_{name}.png", c, f"{name} detection, {s['n_frames']} frames",
                      0.01 if name == "modem" else 0.02)
    if roc.get("background"):
        b = roc["background"]
        _plot_roc(out / "roc_background.png", {"background (0.01-17 sigma)": (np.array(b["fpr"]), np.array(b["tpr"]))},
                  "background pixels: within k sigma of the model")
    d = s["details"]
    o = d["obstacles"]
    lines = [
        f"# FLS evaluation: {s['n_frames']} simulated frames",
        "",
        "| figure | ours | target | document |",
        "|---|---|---|---|",
        f"| modem detected / false positives | {_pct(s['modem']['detection'])} of {s['modem']['n_with']} / "
        f"{_pct(s['modem']['false_positive'])} of {s['modem']['n_without']} | >= 99 % / <= 1 % | {DOCUMENT['modem']} |",
        f"| pulse detected / false positives | {_pct(s['pulse']['detection'])} of {s['pulse']['n_with']} / "
        f"{_pct(s['pulse']['false_positive'])} of {s['pulse']['n_without']} | >= 95 % / <= 2 % | {DOCUMENT['pulse']} |",
        *([f"| pulse standing out (>= {pc['detectable']['min_contrast_sigma']:g} speckle sigmas) detected | "
           f"{_pct(pc['detectable']['detection'])} of {pc['detectable']['n']} | - | - |"]
          if (pc := d.get("pulse_by_contrast")) and pc["detectable"]["n"] else []),
        f"| background pixels explained ({_bg_on(d)}) | "
        f"{_pct(s['background_explained'])} | >= 97 % | {DOCUMENT['background_explained']} |",
        f"| background pixels explained, the document's per-bearing model | {_pct(_doc_bg(d))} | - | - |",
        f"| background pixels of the scenes within 3 sigma (each frame's own model) | "
        f"{_pct(d['background_in_scenes'])} of {d['background_pixels']:,} | - | - |",
        f"| ground good or excellent (annotator's outline: {_OUTLINE[d.get('ground_outline', 'labels')]}) | "
        f"{_pct(s['ground_good_or_excellent'])} of {d['ground_frames']} frames | >= 95 % | "
        f"{DOCUMENT['ground_good_or_excellent']} |",
        *([f"| ground good or excellent (outline of the per-pixel labels' ground) | "
           f"{_pct(d['ground_good_or_excellent_labels'])} of {d['ground_frames']} frames | - | - |"]
          if d.get("ground_outline") == "visible" and d.get("ground_good_or_excellent_labels") is not None else []),
        f"| ground good or excellent (strict: per-pixel truth's silhouette) | "
        f"{_pct(d['ground_good_or_excellent_strict'])} of {d['ground_frames']} frames | - | - |",
        f"| obstacles >= {o['min_size_m']:g} m found | {_pct(s['obstacle_recall'])} of {o['true_1m_labelled']} "
        f"(all obstacles: {_pct(o['recall_all'])} of {o['true_all']}) | >= 95 % | {DOCUMENT['obstacle_recall']} |",
        *([f"| obstacles >= {o['min_size_m']:g} m standing out (>= {o['detectable']['min_contrast_sigma']:g} sigma "
           f"over their surroundings) found | {_pct(o['detectable']['recall'])} of {o['detectable']['n']} | - | - |"]
          if o.get("detectable") else []),
        f"| obstacle precision | {_pct(s['obstacle_precision'])} of {o['detected']} detected | - | - |",
        f"| time a frame (median, this run) | {d['ms_per_frame_median']:.1f} ms | <= 25 ms (bench fls) | "
        f"{DOCUMENT['speed']} |",
        "",
        f"The obstacle filter removed {o['removed_by_filter']['small']} obstacles under {o['min_size_m']:g} m and "
        f"{o['removed_by_filter']['unlabelled']} of 1 m or more with no pixel above the noise.",
        "",
    ]
    if d.get("frames_outside_model"):
        lines += [outside_model_note(d["frames_outside_model"], s["n_frames"]), ""]
    dt = o.get("detectable")
    if dt:
        lines += [
            f"Of the {o['true_1m_labelled']} obstacles of 1 m or more, {dt['n']} stand out from their surroundings by "
            f"at least {dt['min_contrast_sigma']:g} sigmas of their surroundings' speckle and texture in the "
            f"noise-free echo (the truth's `contrast_sigma`; the other {dt['removed_faint']} are hidden in the bed or "
            f"background around them): {_pct(dt['recall'])} of those found, beside {_pct(s['obstacle_recall'])} of all "
            f"{o['true_1m_labelled']}.",
            "",
            "| obstacle kind (>= 1 m) | found | found, standing out |",
            "|---|---|---|",
        ]
        for kd, v in (o.get("by_kind") or {}).items():
            lines.append(f"| {kd} | {v['found']} / {v['n']} ({_pct(v['recall'])}) | "
                         f"{v['found_detectable']} / {v['n_detectable']} ({_pct(v['recall_detectable'])}) |")
        lines.append("")
    pc = d.get("pulse_by_contrast")
    if pc and (pc["detectable"]["n"] or pc["detectable"]["removed_faint"]):
        dp = pc["detectable"]
        lines += [
            f"Pulse frames by how far the pulse stands out (the truth's `contrast_sigma`: its amplitude in speckle "
            f"sigmas of what it is seen against, on the median cell of its stronger part): "
            f"{dp['n']} at {dp['min_contrast_sigma']:g} or more, {_pct(dp['detection'])} of those detected, beside "
            f"{_pct(s['pulse']['detection'])} of all {s['pulse']['n_with']}; the filter removed {dp['removed_faint']}"
            + (f" ({dp['unmeasured']} pulse frames carry no contrast)" if dp["unmeasured"] else "") + ".",
            "",
            "| pulse contrast (sigma) | pulse frames | detected |",
            "|---|---|---|",
        ]
        for b in pc["bins"]:
            hi = "" if b["hi"] is None else f"{b['hi']:g}"
            lines.append(f"| {b['lo']:g}-{hi} | {b['n']} | {b['found']} ({_pct(_rate(b['found'], b['n']))}) |")
        wm, wo = pc["with_modem"], pc["without_modem"]
        lines += ["", f"Pulse frames with modem noise too: {wm['found']} of {wm['n']} detected "
                      f"({_pct(_rate(wm['found'], wm['n']))}); without: {wo['found']} of {wo['n']} "
                      f"({_pct(_rate(wo['found'], wo['n']))}).", ""]
    bi = o.get("by_interference")
    if bi:
        names = {"clean": "neither modem nor pulse", "modem": "modem (with or without pulse)", "pulse": "pulse only"}
        lines += ["| frames (truth) | frames | obstacles >= 1 m found |", "|---|---|---|"]
        for k in ("clean", "pulse", "modem"):
            if k in bi:
                v = bi[k]
                lines.append(f"| {names[k]} | {v['frames']} | {v['found']} / {v['n']} ({_pct(v['recall'])}) |")
        lines.append("")
    lines += display_table(o.get("by_display"))
    lines += [
        f"Ground classes per site against the annotator's outline ({_OUTLINE[d.get('ground_outline', 'labels')]}):",
        "",
        "| site | frames with ground | excellent | good | poor | unacceptable | good or excellent | labels' outline | strict |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for site, st in sorted(d["ground_by_site"].items()):
        c = st["classes"]
        lines.append(f"| {site} | {st['ground_frames']} | {c['excellent']} | {c['good']} | {c['poor']} | "
                     f"{c['unacceptable']} | {_pct(st['share'])} | {_pct(st.get('labels_share'))} | "
                     f"{_pct(st['strict_share'])} |")
    be = d.get("background_experiment")
    if be:
        lines += ["", f"Background model from k object-free frames of a site, tested on its last {be['n_test_per_site']} "
                  f"({', '.join(be['sites'])}): " + "; ".join(
                      f"k = {k}: {_pct(v['explained'])} of {v['pixels']:,} pixels (the document's per-bearing model: "
                      f"{_pct(v.get('explained_document'))})" for k, v in be["by_training_frames"].items())]
        r = be.get("histogram_fit_rms")
        if r:
            lines += [f"Histogram fits, mean RMS error over {r['n_histograms']} bearings (peak count {r['peak']:.0f}): "
                      f"Gaussian {r['gaussian']:.1f}, 8th-degree polynomial {r['polynomial']:.1f}, "
                      f"8-term sum of sines {r['sum_of_sines']:.1f}"]
    if d.get("detectors"):
        lines += ["", "Detectors (chosen in training): " + "; ".join(
            f"{k}: {v['score']} {'>=' if v.get('greater', True) else '<='} {v['threshold']:.4g}"
            for k, v in d["detectors"].items())]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
