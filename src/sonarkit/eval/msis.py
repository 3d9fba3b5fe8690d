"""``sonarkit eval msis``: corner detection against the simulator's ground truth.

Protocol (issue 5): a table of *cells*, echo model (rough, smooth, mixed walls) x head gain (-6,
0, +6 dB) x corner echo (absent, present), each of ``n_scans`` simulated 360 degree scans in
their own random tank (4-15 m, rectangles and other polygons, random sonar position and heading,
noise, multipath, rings, dropped beams; within a cell the smooth walls' lobe, the levels and the
noise floor are drawn at random), drift on every second scan, plus cells with navigation noise
(the pipeline gets poses with a random walk of 0.2 deg/sqrt(s) in yaw and 2 cm/sqrt(s) in
position, as a DVL-aided INS drifts, while the truth stays exact) and cells of uncalibrated
Ping360 counts. For every scan and every variant (the default walls method, each of its corner
rules switched off, the document's fixed 22 dB, CFAR, no motion compensation, document A's sliding
window) the detected corners are matched one-to-one (greedy, nearest first) with the true corners:

* *detectable* corners: visible from the sonar (line of sight, inside (blanking + 0.3 m, range -
  0.3 m)), tank corners in the document's 70-120 degree band, and both walls echo above the noise
  floor (``NOISE_MARGIN_DB`` over the scan's mean noise level in the noise-free render) somewhere
  in the scan;
* *all visible*: every visible in-band tank corner, whether its walls echo or not;
* detection rate = detectable corners with a detection within ``TOL_M`` / detectable corners;
* false-corner rate = detections matched to no true corner / all detections; a detection matched
  to (or within 2 ``TOL_M`` of) a true corner that is not detectable (out of the band, a pillar,
  walls that never echo) is *excused*: neither a hit nor false, and reported beside.

Coordinates are compared in the sensor frame of each scan's middle beam. No real MSIS scan with
known corners exists here, so these figures are not like-for-like with document A's 93 % on
real pool scans.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from ..core.geometry import wrap_pi

TOL_M = 0.2
#: a looser tolerance reported beside (the tolerance of the independent tank scenes of issue 5)
TOL_LOOSE_M = 0.3
WALL_CHECK_M = 1.5
MIN_WALL_SEEN = 0.75
#: "above the noise floor": this many dB over the scan's mean noise level, in the noise-free render
NOISE_MARGIN_DB = 6.0


def ideal_echo(env, params, start, threshold_db: Optional[float] = None, scan_index: int = 0):
    """Scan ``scan_index`` rendered without noise, speckle, artefacts, multipath or dropped beams
    (and with the calibrated SeaNet mapping at the nominal gain, so that counts are dB): for each
    beam its pose, bearing and the boolean mask of bins whose echo reaches ``threshold_db``
    (default: the noise floor, ``params.noise_floor_db + NOISE_MARGIN_DB``)."""
    from ..sim import msis as sim

    if threshold_db is None:
        threshold_db = float(params.noise_floor_db) + NOISE_MARGIN_DB
    ip = params.replace(speckle=False, receiver_noise=False, beam_jitter_db=0.0, ringing=False,
                        surface_ring=False, bottom_ring=False, multipath=False, drop_prob=0.0,
                        counts_map=None, gain_db=0.0, gain=0.5)
    rec = sim.simulate_scans(env, ip, scan_index + 1, np.random.default_rng(0), start_pose=start)
    beams = rec.scan_beams(scan_index)
    img = np.stack([b.intensities for b in beams]).astype(float) * ip.db_per_count
    mask = img >= threshold_db
    mask[:, beams[0].ranges < ip.blanking_m] = False
    poses = np.stack([b.pose for b in beams])
    bearings = np.array([b.bearing for b in beams])
    return {"mask": mask, "poses": poses, "bearings": bearings, "ranges": np.asarray(beams[0].ranges)}


def wall_seen_fraction(corner_world, far_world, ideal: dict, length_m: float = WALL_CHECK_M,
                       tol_m: float = 0.15, n: int = 8) -> float:
    """Fraction of the first ``length_m`` of a wall from a corner whose echo, in the noise-free
    render, reaches the object threshold in the beam that points at it (each beam with its own
    pose), within ``tol_m`` of the true range."""
    (cx, cy), (fx, fy) = corner_world, far_world
    L = math.hypot(fx - cx, fy - cy)
    if L == 0:
        return 0.0
    d = np.linspace(0.1, min(length_m, L), n)
    px = cx + (fx - cx) / L * d
    py = cy + (fy - cy) / L * d
    P = ideal["poses"]
    dx = px[:, None] - P[None, :, 0]
    dy = py[:, None] - P[None, :, 1]
    r = np.hypot(dx, dy)
    bear = np.arctan2(dy, dx) - P[None, :, 5]                   # bearing of the point from each beam
    off = np.abs(wrap_pi(bear - ideal["bearings"][None, :]))
    k = off.argmin(axis=1)
    ranges = ideal["ranges"]
    seen = 0
    for q in range(len(d)):
        if off[q, k[q]] > math.radians(1.0):
            continue
        rq = r[q, k[q]]
        win = np.abs(ranges - rq) <= tol_m
        seen += bool(ideal["mask"][k[q], win].any())
    return seen / len(d)


def wall_echoes_somewhere(p0, p1, ideal: dict, step_m: float = 0.1) -> bool:
    """Does any part of the wall ``p0``-``p1`` echo above the noise floor in the noise-free
    render ``ideal`` (:func:`ideal_echo`), in the beam that points at it?"""
    L = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    return wall_seen_fraction(p0, p1, ideal, length_m=L, n=max(int(L / step_m), 2)) > 0


def truth_corners_for_scan(truth: dict, index: int, frame: str = "middle", band=(70.0, 120.0),
                           ideal: dict | None = None, rule: str = "somewhere") -> list[dict]:
    """True corners of scan ``index`` in the sensor frame of its ``frame`` beam.

    Returns dicts with ``x``, ``y``, ``angle_deg``, ``eligible``. A corner is eligible (a
    *detectable* corner, which a detector must find) when the simulator marks it visible (line of
    sight, range inside (blanking + 0.3 m, range - 0.3 m), inside the sector), it is an inside
    corner of the tank with an angle in the document's band, and -- when the noise-free render
    ``ideal`` (:func:`ideal_echo`) is given -- *both* walls that make it echo above the noise floor
    somewhere in the scan (``rule="somewhere"``, issue 5's definition), or (``rule="near"``, the
    definition of issue 2) at least ``MIN_WALL_SEEN`` of the first ``WALL_CHECK_M`` metres of both
    walls from the corner echo above the mask's threshold. The others come back with ``eligible``
    False and only excuse detections near them (a detection of a real corner out of range, out of
    the band or of a pillar is neither required nor false).
    """
    scans = truth["scans"]
    if index >= len(scans):
        return []
    walls_world = ({w["id"]: (w["p0"], w["p1"]) for w in truth["environment"]["walls"]}
                   if ideal is not None else {})
    out = []
    for c in scans[index]["corners"]:
        ang = float(c["angle_deg"])
        x, y = c["sensor"][frame]
        ok = c.get("visible", True) and band[0] <= ang <= band[1] and c.get("owner", "tank") == "tank" and c.get("type", "concave") == "concave"
        seen = []
        if ideal is not None and ok:
            cw = c["world"]
            for wid in c.get("walls", []):
                (ax, ay), (bx, by) = walls_world[wid]
                far = (bx, by) if math.hypot(ax - cw[0], ay - cw[1]) < math.hypot(bx - cw[0], by - cw[1]) else (ax, ay)
                if rule == "somewhere":
                    seen.append(1.0 if wall_echoes_somewhere(cw, far, ideal) else 0.0)
                else:
                    seen.append(wall_seen_fraction(cw, far, ideal))
            ok = len(seen) == 2 and min(seen) >= (MIN_WALL_SEEN if rule == "near" else 1.0)
        out.append({"x": float(x), "y": float(y), "angle_deg": ang, "owner": c.get("owner", "tank"),
                    "walls_seen": seen, "eligible": ok,
                    "visible_in_band": bool(c.get("visible", True) and band[0] <= ang <= band[1]
                                            and c.get("owner", "tank") == "tank")})
    return out


def match_corners(found, truth: list[dict], tol: float = TOL_M) -> dict:
    """Greedy nearest-first one-to-one matching of detections to true corners."""
    pairs = []
    for i, c in enumerate(found):
        for j, t in enumerate(truth):
            d = math.hypot(c.x - t["x"], c.y - t["y"])
            if d <= tol:
                pairs.append((d, i, j))
    pairs.sort()
    used_f, used_t = set(), set()
    errors = []
    for d, i, j in pairs:
        if i in used_f or j in used_t:
            continue
        used_f.add(i)
        used_t.add(j)
        if truth[j]["eligible"]:
            errors.append(d)
    n_true = sum(1 for t in truth if t["eligible"])
    n_hit = sum(1 for j in used_t if truth[j]["eligible"])
    excused = sum(1 for j in used_t if not truth[j]["eligible"])
    # detections near an ineligible corner (e.g. 130 degrees) within 2 tol are not false either
    n_false = 0
    for i, c in enumerate(found):
        if i in used_f:
            continue
        if any(math.hypot(c.x - t["x"], c.y - t["y"]) <= 2 * tol for t in truth if not t["eligible"]):
            excused += 1
            continue
        n_false += 1
    n_vis = sum(1 for t in truth if t.get("visible_in_band", t["eligible"]))
    n_vis_hit = sum(1 for j in used_t if truth[j].get("visible_in_band", truth[j]["eligible"]))
    return {"n_true": n_true, "n_hit": n_hit, "n_found": len(found), "n_false": n_false, "n_excused": excused,
            "n_visible": n_vis, "n_visible_hit": n_vis_hit, "errors_m": errors}


def _variants():
    from ..msis.corners import CornerParams
    from ..msis.pipeline import MsisParams
    from ..msis.segment import FIRST_PEAK_SHARE, SegmentParams
    from ..msis.walls import WallParams

    fixed = SegmentParams(level="fixed", auto_blanking=False)     # document A: 13 / 22 dB, 2 m blanking
    return {
        # name: (params, compensate with the poses given to the pipeline)
        "walls": MsisParams(),
        "walls_joined_only": MsisParams(walls=WallParams(extend=False)),
        "walls_no_echo_rule": MsisParams(walls=WallParams(echo_min_points=10 ** 9)),
        "walls_no_length_rule": MsisParams(walls=WallParams(extend_ratio=0.0)),
        "walls_adjacent": MsisParams(walls=WallParams(adjacent=True)),
        "walls_no_link": MsisParams(segment=SegmentParams(link_k=0.0)),
        "walls_first_peak": MsisParams(segment=SegmentParams(first_peak_share=FIRST_PEAK_SHARE)),
        "walls_spread_floor_4": MsisParams(segment=SegmentParams(min_spread=0.015)),
        "walls_fixed_22db": MsisParams(segment=fixed),
        "walls_fixed_22db_joined_only": MsisParams(segment=fixed, walls=WallParams(extend=False)),
        "walls_cfar": MsisParams(segment=SegmentParams(method="cfar")),
        "walls_nocomp": MsisParams(compensate=False),
        "window": MsisParams(method="window"),
        "window_fixed_22db": MsisParams(method="window", segment=fixed),
    }


VARIANT_NOTES = {
    "walls": "default: noise levels, walls joined or extended",
    "walls_joined_only": "no extension rule (issue 2's joining only)",
    "walls_no_echo_rule": "extension only for long straight walls",
    "walls_no_length_rule": "extension only to a corner echo",
    "walls_adjacent": "+ neighbouring walls meet (closed tank)",
    "walls_no_link": "no returns linked from beam to beam",
    "walls_first_peak": "each beam's echo's first peak, not its highest bin (--peak first)",
    "walls_spread_floor_4": "the noise spread floored at 4 counts (1.5 % of 255; 1.5 counts now)",
    "walls_fixed_22db": "document A's fixed 13/22 dB",
    "walls_fixed_22db_joined_only": "issue 2's default",
    "walls_cfar": "CA-CFAR",
    "walls_nocomp": "no motion compensation",
    "window": "document A's sliding window, noise levels",
    "window_fixed_22db": "document A as written: window, 22 dB",
}


def default_cells(n_scans: int) -> list[dict]:
    """The evaluation's cells (see the module docstring)."""
    cells = []
    for echo in ("rough", "smooth", "mixed"):
        for gain in (-6.0, 0.0, 6.0):
            for corner in (False, True):
                cells.append({"echo": echo, "gain_db": gain, "corner_echo": corner, "counts": "seanet",
                              "nav_noise": False, "n_scans": n_scans})
    for echo in ("rough", "smooth", "mixed"):
        cells.append({"echo": echo, "gain_db": 0.0, "corner_echo": True, "counts": "seanet", "nav_noise": True,
                      "n_scans": n_scans})
    for echo in ("rough", "smooth"):
        cells.append({"echo": echo, "gain_db": 0.0, "corner_echo": True, "counts": "ping360", "nav_noise": False,
                      "n_scans": n_scans})
    return cells


def cell_name(c: dict) -> str:
    return (f"{c['echo']}, {c['gain_db']:+.0f} dB, corner echo {'on' if c['corner_echo'] else 'off'}"
            + (", Ping360 counts" if c["counts"] != "seanet" else "") + (", nav noise" if c["nav_noise"] else ""))


_KEYS = ("n_true", "n_hit", "n_found", "n_false", "n_excused", "n_visible", "n_visible_hit", "n_hit_loose",
         "n_false_loose")


def _run_scan(job: tuple) -> dict:
    """One simulated scan of one cell through every variant (a worker's unit of work)."""
    from ..msis.pipeline import process_scan
    from ..msis.scans import assemble_scans
    from ..sim import msis as sim

    ci, cell, k, seed, scenario, detectable = job
    s_seed = seed * 1000003 + ci * 10007 + k
    drift = k % 2 == 1 or cell["nav_noise"]
    env, params, start = sim.random_scenario(s_seed, drift=drift, echo=cell["echo"], gain_db=cell["gain_db"],
                                             corner_echo=cell["corner_echo"], counts=cell["counts"], **scenario)
    rec = sim.simulate_scans(env, params, 1, np.random.default_rng(s_seed), start_pose=start)
    scans = list(assemble_scans(rec.beams))
    out = {"cell": ci, "drift": drift, "variants": {}}
    if not scans:
        return out
    scan = scans[0]
    ideal = ideal_echo(env, params, start, threshold_db=22.0 if detectable == "near" else None)
    truth = truth_corners_for_scan(rec.truth, 0, "middle", ideal=ideal, rule=detectable)
    track = None
    if cell["nav_noise"]:
        t_mid = float(rec.truth["scans"][0]["times"]["middle"])
        track = sim.noisy_track(rec.track, np.random.default_rng(s_seed + 1), t_ref=t_mid)
    for name, p in _variants().items():
        f = process_scan(scan, p, track)
        m = match_corners(f.corners, truth)
        ml = match_corners(f.corners, truth, tol=TOL_LOOSE_M)
        m["n_hit_loose"], m["n_false_loose"] = ml["n_hit"], ml["n_false"]
        out["variants"][name] = {k2: m[k2] for k2 in _KEYS} | {"errors_m": m["errors_m"]}
    return out


def _worker_signals() -> None:
    """Evaluation workers leave Ctrl-C and SIGTERM to the parent process (which stops the pool)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _rates(a: dict) -> dict:
    return {"detection_rate": a["n_hit"] / a["n_true"] if a["n_true"] else None,
            "false_rate": a["n_false"] / a["n_found"] if a["n_found"] else 0.0,
            "detection_rate_all_visible": a["n_visible_hit"] / a["n_visible"] if a["n_visible"] else None,
            "detection_rate_loose": a["n_hit_loose"] / a["n_true"] if a["n_true"] else None,
            "false_rate_loose": a["n_false_loose"] / a["n_found"] if a["n_found"] else 0.0,
            **{k: a[k] for k in _KEYS},
            "median_error_m": float(np.median(a["errors_m"])) if a["errors_m"] else None}


def evaluate(n_scans: int = 100, seed: int = 1, progress: Optional[Callable] = None,
             scenario: Optional[dict] = None, cells: Optional[list] = None, workers: int = 0,
             detectable: str = "somewhere") -> dict:
    """Run the protocol of the module docstring: ``n_scans`` scans in each cell of
    :func:`default_cells` (or ``cells``). ``scenario`` overrides the simulator's random scenarios
    (e.g. ``{"range_m": 20, "n_bins": 800, "step_deg": 1.8, "size_range": (8, 25)}``). ``workers``:
    processes (0: one per core, at most 2 busy on a 2-core machine; 1: in this process).
    ``detectable``: ``"somewhere"`` (issue 5: both walls echo above the noise floor somewhere) or
    ``"near"`` (issue 2: 75 % of the first 1.5 m of both walls above 22 dB), for comparisons with
    the figures of issue 2."""
    if detectable not in ("somewhere", "near"):
        raise ValueError(f"detectable must be 'somewhere' or 'near', not {detectable!r}")
    import os

    scenario = dict(scenario or {})
    cells = cells if cells is not None else default_cells(n_scans)
    jobs = [(ci, c, k, seed, scenario, detectable) for ci, c in enumerate(cells) for k in range(int(c.get("n_scans", n_scans)))]
    names = list(_variants())
    acc = [{v: {k: 0 for k in _KEYS} | {"errors_m": []} for v in names} for _ in cells]
    acc_drift = {v: {"drift": {k: 0 for k in _KEYS} | {"errors_m": []},
                     "static": {k: 0 for k in _KEYS} | {"errors_m": []}} for v in names}
    n_done = [0] * len(cells)

    def take(res):
        ci = res["cell"]
        if not res["variants"]:
            return
        n_done[ci] += 1
        for v, m in res["variants"].items():
            for tgt in (acc[ci][v], acc_drift[v]["drift" if res["drift"] else "static"]):
                for k in _KEYS:
                    tgt[k] += m[k]
                tgt["errors_m"].extend(m["errors_m"])

    bar_ctx = progress() if progress else None
    bar = bar_ctx.__enter__() if bar_ctx else None
    task = bar.add_task("simulated scans", total=len(jobs)) if bar else None
    try:
        n_workers = workers or min(os.cpu_count() or 1, 2)
        if n_workers > 1 and len(jobs) > 4:
            from concurrent.futures import ProcessPoolExecutor

            ex = ProcessPoolExecutor(n_workers, initializer=_worker_signals)
            try:
                for res in ex.map(_run_scan, jobs, chunksize=4):
                    take(res)
                    if bar:
                        bar.advance(task)
            finally:
                # on an interrupt too: drop the queued work and let the workers go
                ex.shutdown(wait=True, cancel_futures=True)
        else:
            for job in jobs:
                take(_run_scan(job))
                if bar:
                    bar.advance(task)
    finally:
        if bar_ctx:
            bar_ctx.__exit__(None, None, None)
    total = {v: {k: 0 for k in _KEYS} | {"errors_m": []} for v in names}
    for a in acc:
        for v in names:
            for k in _KEYS:
                total[v][k] += a[v][k]
            total[v]["errors_m"].extend(a[v]["errors_m"])
    targets = {"detection_rate": 0.97, "false_rate": 0.03, "all_visible_rate": 0.90,
               "nav_noise_detection_rate": 0.95, "nav_noise_false_rate": 0.05}
    return {
        "n_scans": sum(n_done), "n_scans_per_cell": n_scans, "seed": seed, "tolerance_m": TOL_M,
        "loose_tolerance_m": TOL_LOOSE_M, "detectable": detectable,
        "noise_margin_db": NOISE_MARGIN_DB,
        "scenario": {k: (list(v) if isinstance(v, tuple) else v) for k, v in scenario.items()},
        "targets": targets, "document_a_success": 0.93, "variant_notes": VARIANT_NOTES,
        "cells": [{"cell": cell_name(c), **c, "n_scans_done": n_done[ci],
                   "variants": {v: _rates(acc[ci][v]) for v in names}} for ci, c in enumerate(cells)],
        "variants": {v: _rates(total[v]) | {"drift": _rates(acc_drift[v]["drift"]),
                                             "static": _rates(acc_drift[v]["static"])} for v in names},
    }


def _pct(v):
    return "-" if v is None else f"{100 * v:.1f} %"


def _table(res: dict) -> str:
    from io import StringIO

    from rich.console import Console
    from rich.table import Table

    sc = ", ".join(f"{k}={v}" for k, v in res.get("scenario", {}).items())
    buf = StringIO()
    con = Console(file=buf, width=200)
    t = Table(title=f"MSIS corners per cell ({res['n_scans_per_cell']} simulated scans a cell, a hit within "
                    f"{res['tolerance_m']} m){'; ' + sc if sc else ''}")
    for c in ("cell", "walls: detected", "false", "excused", "of all visible", f"within {res['loose_tolerance_m']} m",
              "false", "detectable", "visible", "window: detected", "false", "window 22 dB: detected", "false"):
        t.add_column(c)
    for c in res["cells"]:
        w, d, d22 = c["variants"]["walls"], c["variants"]["window"], c["variants"]["window_fixed_22db"]
        t.add_row(c["cell"], _pct(w["detection_rate"]), _pct(w["false_rate"]), str(w["n_excused"]),
                  _pct(w["detection_rate_all_visible"]), _pct(w["detection_rate_loose"]), _pct(w["false_rate_loose"]),
                  str(w["n_true"]), str(w["n_visible"]),
                  _pct(d["detection_rate"]), _pct(d["false_rate"]), _pct(d22["detection_rate"]), _pct(d22["false_rate"]))
    con.print(t)
    t2 = Table(title=f"variants over all {res['n_scans']} scans")
    for c in ("variant", "what", "detected", "false", "excused", "of all visible", "detected, drift",
              "detected, static", "median err m", "detectable", "found"):
        t2.add_column(c)
    for name, r in res["variants"].items():
        t2.add_row(name, res["variant_notes"].get(name, ""), _pct(r["detection_rate"]), _pct(r["false_rate"]),
                   str(r["n_excused"]), _pct(r["detection_rate_all_visible"]), _pct(r["drift"]["detection_rate"]),
                   _pct(r["static"]["detection_rate"]),
                   "-" if r["median_error_m"] is None else f"{r['median_error_m']:.3f}", str(r["n_true"]),
                   str(r["n_found"]))
    con.print(t2)
    tg = res["targets"]
    return buf.getvalue() + (
        f"targets, every cell, default settings: >= {100 * tg['detection_rate']:.0f} % of detectable corners, <= "
        f"{100 * tg['false_rate']:.0f} % false, >= {100 * tg['all_visible_rate']:.0f} % of all visible; with navigation "
        f"noise >= {100 * tg['nav_noise_detection_rate']:.0f} % / <= {100 * tg['nav_noise_false_rate']:.0f} %. "
        "Document A: 93 % on real pool scans (not like-for-like: no real scan with known corners exists here).\n"
        + (f"detectable: in the band, in sight and range, both walls echo {res['noise_margin_db']:.0f} dB over the noise "
           "floor somewhere in the noise-free scan" if res.get("detectable", "somewhere") == "somewhere" else
           "detectable (issue 2's rule): in the band, in sight and range, 75 % of the first 1.5 m of both walls echo "
           "above 22 dB in the noise-free scan")
        + "; 'excused': matched to a corner that is not detectable; "
        "'of all visible': hits among every visible in-band tank corner.\n")
