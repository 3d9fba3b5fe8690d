"""The corner chain on tank scenes of the second simulator (:mod:`sonarkit.sim.tank`), as a user
would run it: each scene's one full turn written as a Ping360 byte stream, read back by
:mod:`sonarkit.io.ping360`, cut into scans (:func:`~sonarkit.msis.scans.assemble_scans`) and put
through :func:`~sonarkit.msis.pipeline.process_scan`.

Cells: wall material (rough, smooth, mixed: a material per wall) x corner echo (absent, present)
x head step (1, 2 gradians); head gain, receiver scale, noise, range gain, echo trail and
transmit ring drawn at random in every scene. A true corner is one of the tank's four; all four
are in line of sight and within the range. A corner is found when a detection lies within
``TOL_M`` (0.3 m, the tolerance of issue 5's independent scenes; 0.2 m beside it, the
tolerance of ``sonarkit eval msis``), one-to-one, nearest first; every other detection is false.
The headline's denominator is every corner of every scene; beside it, the *detectable* ones: both
walls' noise-free echo 10 dB over the noise floor along at least 0.5 m of wall
(:data:`~sonarkit.sim.tank.SEEN_DB`, :data:`~sonarkit.sim.tank.SEEN_MIN_M`).
"""

from __future__ import annotations

import os
import tempfile
from typing import Callable, Optional

import numpy as np

from .harness import pct as _pct
from .msis import VARIANT_NOTES as _MSIS_NOTES    # the variants both evaluations run, said once

__all__ = ["SCENE_LIMITS", "evaluate_tanks", "scene_overrides", "tank_cells", "tank_scene", "tanks_table", "TOL_M", "TOL_TIGHT_M"]

TOL_M = 0.3
TOL_TIGHT_M = 0.2


def tank_cells() -> list[dict]:
    return [{"material": m, "glint": g, "step_grad": s}
            for m in ("rough", "smooth", "mixed") for g in ("absent", "present") for s in (1, 2)]


def _variants() -> dict:
    from ..msis.pipeline import MsisParams
    from ..msis.segment import FIRST_PEAK_SHARE, SegmentParams

    return {"walls": MsisParams(),
            "walls_no_spread_cap": MsisParams(segment=SegmentParams(spread_segments=1)),
            "walls_no_floor_rule": MsisParams(segment=SegmentParams(dering_rings=False)),
            "walls_no_link": MsisParams(segment=SegmentParams(link_k=0.0)),
            "walls_first_peak": MsisParams(segment=SegmentParams(first_peak_share=FIRST_PEAK_SHARE)),
            "walls_spread_floor_4": MsisParams(segment=SegmentParams(min_spread=0.015)),
            "walls_before": MsisParams(segment=SegmentParams(spread_segments=1, dering_rings=False, link_k=0.0)),
            "window": MsisParams(method="window")}


VARIANT_NOTES = {"walls": "default",
                 "walls_no_spread_cap": "noise spread over whole beams only (no range-segment cap)",
                 "walls_no_floor_rule": "no floor rule (an echo from one range on every bearing counted as noise)",
                 **{v: _MSIS_NOTES[v] for v in ("walls_no_link", "walls_first_peak", "walls_spread_floor_4")},
                 "walls_before": "neither level rule nor linking (the levels before this check)",
                 "window": _MSIS_NOTES["window"]}


def _match(found, truth, tol):
    """``(hits, false)``: :func:`sonarkit.eval.msis.match_corners`, every true corner eligible."""
    from .msis import match_corners

    m = match_corners(found, [dict(t, eligible=True) for t in truth], tol=tol)
    return m["n_hit"], m["n_false"]


#: the :class:`~sonarkit.sim.tank.TankScene` fields an evaluation's scenes may be given
#: (:func:`scene_overrides`) and the values they may take, inclusive: the receiver's and the echoes'
#: settings (the tank's size, which the head's place depends on, and the cells' own corner echo and
#: step stay as drawn); a Ping360 stores at most 1200 samples a ping
SCENE_LIMITS = {"heading_rad": (-10.0, 10.0), "corner_m": (0.0, 2.0), "range_m": (0.5, 50.0), "n_samples": (50, 1200),
                "gain_db": (-40.0, 40.0), "tvg": (0.0, 1.5), "counts_per_db": (0.1, 20.0), "floor_counts": (0.0, 200.0),
                "snr_db": (0.0, 80.0), "trail_m": (0.0, 3.0), "beam_deg": (0.2, 20.0), "n_rays": (1, 99),
                "ring_m": (0.0, 5.0), "ring_db": (0.0, 80.0), "floor_m": (0.0, 50.0), "floor_db": (0.0, 60.0),
                "floor_decay_m": (0.01, 50.0), "ghost_factor": (0.0, 5.0), "ghost_db": (-80.0, 20.0)}


def scene_overrides(text: str) -> dict:
    """``"trail_m=0.4,floor_m=0"`` as ``{"trail_m": 0.4, "floor_m": 0.0}``: fields of
    :class:`~sonarkit.sim.tank.TankScene` that every scene of an evaluation takes instead of its
    random draw (a sweep outside the simulator's ranges), within :data:`SCENE_LIMITS`. ValueError
    naming the bad entry (an unknown or repeated field, not a number, out of its range, a whole
    number expected)."""
    import dataclasses

    from ..sim.tank import TankScene

    kinds = {f.name: f.type for f in dataclasses.fields(TankScene)}
    numeric = set(SCENE_LIMITS)
    out: dict = {}
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        name, eq, val = part.partition("=")
        name = name.strip()
        if not eq or name not in numeric:
            raise ValueError(f"{part!r}: expected FIELD=NUMBER with FIELD one of {', '.join(sorted(numeric))}")
        if name in out:
            raise ValueError(f"{part!r}: {name} is given twice")
        try:
            num = float(val)
        except ValueError:
            raise ValueError(f"{part!r}: {val.strip()!r} is not a number") from None
        lo, hi = SCENE_LIMITS[name]
        if not lo <= num <= hi:
            raise ValueError(f"{part!r}: {name} must be within {lo:g}..{hi:g}")
        whole = kinds[name] in ("int", int)
        if whole and num != int(num):
            raise ValueError(f"{part!r}: {name} must be a whole number")
        out[name] = int(num) if whole else num
    return out                            # within the limits, every TankScene check holds


def tank_scene(seed: int, ci: int, k: int, cell: Optional[dict] = None, overrides: Optional[dict] = None):
    """Scene ``k`` of cell ``ci`` (:func:`tank_cells`) as the evaluation draws it: ``(scans,
    truth)``, the scans read back from its Ping360 byte stream and its corners within range
    (:func:`~sonarkit.sim.tank.tank_corners`). ``overrides``: scene fields set after the draw
    (:func:`scene_overrides`)."""
    import dataclasses

    from ..io.ping360 import read as read_ping360
    from ..msis.scans import assemble_scans
    from ..sim.tank import random_tank, tank_bytes, tank_corners

    cell = cell if cell is not None else tank_cells()[ci]
    rng = np.random.default_rng([seed, ci, k])
    sc = random_tank(rng, cell["material"], cell["glint"], cell["step_grad"])
    if overrides:
        sc = dataclasses.replace(sc, **overrides)
    data, info = tank_bytes(sc, rng, info=True)
    fd, path = tempfile.mkstemp(suffix=".ping360")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        scans = list(assemble_scans(read_ping360(path)))
    finally:
        os.unlink(path)
    return scans, [t for t in tank_corners(sc, info["seen_m"]) if t["in_range"]]


def _one(job) -> dict:
    from ..msis.pipeline import process_scan

    ci, cell, k, seed, overrides = job
    scans, truth = tank_scene(seed, ci, k, cell, overrides)
    det = [t for t in truth if t["detectable"]]
    out = {"cell": ci, "n_true": len(truth), "n_detectable": len(det), "n_scans": len(scans), "variants": {}}
    for name, p in _variants().items():
        corners = process_scan(scans[0], p).corners if scans else []
        hit, false = _match(corners, truth, TOL_M)
        hit_t, false_t = _match(corners, truth, TOL_TIGHT_M)
        hit_d, _ = _match(corners, det, TOL_M)
        out["variants"][name] = {"hit": hit, "false": false, "found": len(corners), "hit_tight": hit_t,
                                 "false_tight": false_t, "hit_detectable": hit_d}
    return out


def evaluate_tanks(n_per_cell: int = 30, seed: int = 1, progress: Optional[Callable[[int, int], None]] = None,
                   cells: Optional[list] = None, overrides: Optional[dict] = None) -> dict:
    """Run every cell of :func:`tank_cells` (or ``cells``) on ``n_per_cell`` random tanks; returns
    per cell and variant the corners, hits and false detections, and the totals. ``overrides``:
    scene fields every tank takes instead of its draw (:func:`scene_overrides`)."""
    cells = cells if cells is not None else tank_cells()
    overrides = dict(overrides or {})
    jobs = [(ci, c, k, seed, overrides) for ci, c in enumerate(cells) for k in range(n_per_cell)]
    names = list(_variants())
    zero = {"n_true": 0, "n_detectable": 0, "hit": 0, "hit_detectable": 0, "false": 0, "found": 0, "hit_tight": 0,
            "false_tight": 0, "scenes": 0, "no_scan": 0}
    acc = [{v: dict(zero) for v in names} for _ in cells]
    for n, job in enumerate(jobs):
        r = _one(job)
        for v, m in r["variants"].items():
            a = acc[r["cell"]][v]
            a["n_true"] += r["n_true"]
            a["n_detectable"] += r["n_detectable"]
            a["scenes"] += 1
            a["no_scan"] += r["n_scans"] == 0
            for key in ("hit", "false", "found", "hit_tight", "false_tight", "hit_detectable"):
                a[key] += m[key]
        if progress:
            progress(n + 1, len(jobs))

    def rates(a):
        return dict(a, detection_rate=a["hit"] / a["n_true"] if a["n_true"] else None,
                    detection_rate_detectable=a["hit_detectable"] / a["n_detectable"] if a["n_detectable"] else None,
                    false_rate=a["false"] / a["found"] if a["found"] else 0.0,
                    detection_rate_tight=a["hit_tight"] / a["n_true"] if a["n_true"] else None,
                    false_rate_tight=a["false_tight"] / a["found"] if a["found"] else 0.0)

    out_cells = [{"cell": c, "variants": {v: rates(acc[ci][v]) for v in names}} for ci, c in enumerate(cells)]
    totals = {}
    for v in names:
        t = dict(zero)
        for ci in range(len(cells)):
            for key in t:
                t[key] += acc[ci][v][key]
        totals[v] = rates(t)
    return {"simulator": "sonarkit.sim.tank", "n_per_cell": n_per_cell, "seed": seed, "overrides": overrides,
            "tolerance_m": TOL_M,
            "tight_tolerance_m": TOL_TIGHT_M, "cells": out_cells, "totals": totals,
            "variant_notes": VARIANT_NOTES}


def tanks_table(res: dict) -> str:
    """The evaluation as Markdown tables: per cell the default, then every variant over all cells."""
    ov = res.get("overrides") or {}
    lines = [f"Tank scenes of the second simulator ({res['n_per_cell']} a cell, seed {res['seed']}"
             + (", every scene with " + ", ".join(f"{k}={v}" for k, v in ov.items()) if ov else "") + "); "
             f"found within {res['tolerance_m']} m (within {res['tight_tolerance_m']} m beside it); detectable: both "
             "walls echo 10 dB over the noise floor along at least 0.5 m:",
             "", "| cell | corners (detectable) | walls: found, of all | of detectable | false | within 0.2 m "
             "| window: found | false |", "|---|---|---|---|---|---|---|---|"]
    for c in res["cells"]:
        cell, w, win = c["cell"], c["variants"]["walls"], c["variants"]["window"]
        name = f"{cell['material']}, corner echo {cell['glint']}, {cell['step_grad']} grad"
        lines.append(f"| {name} | {w['n_true']} ({w['n_detectable']}) | {_pct(w['detection_rate'])} "
                     f"| {_pct(w['detection_rate_detectable'])} | {_pct(w['false_rate'])} of {w['found']} "
                     f"| {_pct(w['detection_rate_tight'])} | {_pct(win['detection_rate'])} | {_pct(win['false_rate'])} |")
    lines += ["", "| variant | what | found, of all | of detectable | false | within 0.2 m: found / false "
              "| scenes without a scan |", "|---|---|---|---|---|---|---|"]
    for v, t in res["totals"].items():
        lines.append(f"| `{v}` | {res['variant_notes'].get(v, '')} | {_pct(t['detection_rate'])} of {t['n_true']} | "
                     f"{_pct(t['detection_rate_detectable'])} of {t['n_detectable']} | "
                     f"{_pct(t['false_rate'])} of {t['found']} | {_pct(t['detection_rate_tight'])} / "
                     f"{_pct(t['false_rate_tight'])} | {t['no_scan']} of {t['scenes']} |")
    return "\n".join(lines)
