"""The FLS chain on frames of the second FLS simulator (:mod:`sonarkit.sim.seabed`), as a user
would run it without a model of their own: the shipped model, the background estimated from each
frame itself. Scored as :func:`sonarkit.eval.fls.evaluate_set` scores our own simulator's sets
(ground fit classes against the annotator's outline, obstacles of 1 m or more found, precision,
background pixels within 3 sigma, interference false positives: these frames hold none), for the
default and for each variant of :data:`VARIANTS`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Optional

import numpy as np

from .harness import pct as _pct

__all__ = ["make_seabed_set", "evaluate_seabed", "seabed_table", "VARIANTS"]

#: name: (what, ClassifyParams changes)
VARIANTS = {"default": ("the chain's defaults", {}),
            "median_background": ("the frame's background by the median (before the lowest mode)",
                                  {"ground_background": "median"})}


def make_seabed_set(n_frames: int, seed: int):
    """``n_frames`` random frames of :mod:`sonarkit.sim.seabed` as a :class:`~sonarkit.eval.fls.SimSet`."""
    from ..sim.seabed import random_seabed, render_seabed
    from .fls import SimSet

    rng = np.random.default_rng([seed, 404])
    frames, labels, ids, truth = [], [], [], []
    for k in range(n_frames):
        f, lab, i, t = render_seabed(random_seabed(rng), rng, k)
        frames.append(f)
        labels.append(lab)
        ids.append(i)
        truth.append(t)
    return SimSet(frames, np.stack(labels), np.stack(ids), truth, None, None, None)


def evaluate_seabed(n_frames: int = 100, seed: int = 1, progress: Optional[Callable[[int, int], None]] = None) -> dict:
    from ..fls.model import default_model
    from ..fls.pipeline import ClassifyParams
    from .fls import evaluate_set

    ss = make_seabed_set(n_frames, seed)
    model = default_model()
    out = {"simulator": "sonarkit.sim.seabed", "n_frames": n_frames, "seed": seed, "variants": {}}
    total = n_frames * len(VARIANTS)
    for vi, (name, (what, changes)) in enumerate(VARIANTS.items()):
        params = replace(ClassifyParams(), **changes)
        prog = (lambda d, t, vi=vi: progress(vi * n_frames + d, total)) if progress else None
        res = evaluate_set(ss, model, params, progress=prog)
        s = res["summary"]
        o = s["details"]["obstacles"]
        g = s["details"]["ground_by_site"].get("seabed", {})
        out["variants"][name] = {
            "what": what, "ground_good_or_excellent": s["ground_good_or_excellent"],
            "ground_frames": s["details"]["ground_frames"], "ground_classes": g.get("classes"),
            "ground_good_or_excellent_strict": s["details"].get("ground_good_or_excellent_strict"),
            "obstacle_recall": s["obstacle_recall"], "obstacles_true": o["true_1m_labelled"], "obstacles_found": o["found"],
            "obstacles_detectable": o["detectable"]["n"], "obstacles_found_detectable": o["detectable"]["found"],
            "obstacle_recall_detectable": o["detectable"]["recall"],
            "detectable_min_contrast_sigma": o["detectable"]["min_contrast_sigma"],
            "obstacle_precision": s["obstacle_precision"], "obstacles_detected": o["detected"],
            "obstacles_by_display": o.get("by_display"),
            "background_explained": s["background_explained"],
            "modem_false_positive": s["modem"]["false_positive"], "pulse_false_positive": s["pulse"]["false_positive"],
            "ms_per_frame_median": s["details"].get("ms_per_frame_median")}
    return out


def seabed_table(res: dict) -> str:
    lines = [f"FLS frames of the second simulator ({res['n_frames']} frames, seed {res['seed']}); shipped model, "
             "each frame's own background:", "",
             "| variant | what | ground good or excellent | obstacles >= 1 m found | of those standing out | precision "
             "| background within 3 sigma | modem / pulse false positives |", "|---|---|---|---|---|---|---|---|"]
    for name, v in res["variants"].items():
        lines.append(f"| `{name}` | {v['what']} | {_pct(v['ground_good_or_excellent'])} of {v['ground_frames']} | "
                     f"{_pct(v['obstacle_recall'])} of {v['obstacles_true']} | "
                     f"{_pct(v['obstacle_recall_detectable'])} of {v['obstacles_detectable']} | "
                     f"{_pct(v['obstacle_precision'])} of "
                     f"{v['obstacles_detected']} | {_pct(v['background_explained'])} | "
                     f"{_pct(v['modem_false_positive'])} / {_pct(v['pulse_false_positive'])} |")
    v = next(iter(res["variants"].values()), None)
    if v is not None and v.get("obstacles_by_display"):
        from .fls import display_table

        d = display_table(v["obstacles_by_display"])
        if d:
            lines += ["", f"The first variant's obstacles per display law (`{next(iter(res['variants']))}`):", ""] + d[:-1]
    if v is not None:
        lines += ["", f"Standing out: the obstacles whose echo stands {v['detectable_min_contrast_sigma']:g} sigmas or more "
                  "over its surroundings on the smoothed display, the display's clipping included "
                  "(`sonarkit.sim.seabed.obstacle_contrast`); the column before counts every obstacle of 1 m or more."]
    return "\n".join(lines)
