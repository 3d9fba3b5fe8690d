"""A BlueView-like forward-looking sonar simulator with per-pixel ground truth (issue 9, item 3).

It renders the frames the acoustic image models of document E are evaluated on (Masek,
*Acoustic Image Models for Navigation with Forward-Looking Sonars*, NPS 2008,
``004_b3da63c0abbf7cb0.txt``): a BlueView 450X (95 degree swath, 1 x 15 degree beams, 90 m,
Sec. I.A.3 / Table II) on a REMUS flying low over the four sites of Table III, with

* a background whose mean varies with bearing (Sec. II.A) and a little with range, with speckle;
* the ground ensonified from the sonar's tilt and the vehicle's pitch and altitude (Sec. I.D,
  II.C: 5 degrees down plus about 1), starting where the vertical beam's lower edge meets the
  bed, strongest near the beam axis; flat sand, rough rock, a rock outcrop, kelp, and the water
  surface in shallow water (Table III);
* obstacles (rocks, walls, debris on the bed, bodies in mid-water, kelp stands) with their
  acoustic shadows where the ground behind them is ensonified (Sec. I.D);
* modem interference in about 7 % of frames and the digital pulse in about 1 % (Sec. II.B);
* the sonar's 5 x 5 point spread (optional) and 8-bit intensities (Sec. III).

The physics and every drawn range are documented in :mod:`sonarkit.sim.fls_render` and
:mod:`sonarkit.sim.fls_params`, with what comes from the document and what is our choice.

API:

* :func:`simulate_frame` ``(rng, params) -> (FLSFrame, truth)``;
* :func:`simulate_set` ``(n_frames, seed, site=None, vary=True, modem_rate=0.07,
  pulse_rate=0.01, kind="scene", ...) -> (frames, truths)``;
* :func:`write_sim_fls` ``(out_dir, n_frames, seed, ...)``: ``out_dir/frames.npz``
  (:func:`sonarkit.io.fls_npz.write_fls_npz`, extra ``labels`` (F, n_beams, n_bins) uint8) and
  ``out_dir/truth.json``.

Frames are :class:`~sonarkit.core.fls.FLSFrame` with ``polar`` (n_beams, n_bins), 1024 x 461 by
default (rows = bearings port to starboard, columns = range bins). Labels use
:data:`sonarkit.core.fls.LABELS`. A frame set shares one background per site ("session",
seeded by ``seed`` and the site only), so that ``kind="background"`` frames of the same seed
train a background model valid for its ``kind="scene"`` frames.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..core.fls import LABELS, FLSFrame
from .fls_params import (SITE_NAMES, SITES, FLSSimParams, ModemParams, Obstacle, PulseParams, SensorParams,
                         SessionParams, Site, default_params, draw_params, draw_session, site_key)

__all__ = ["FLSSimParams", "SensorParams", "SessionParams", "Obstacle", "ModemParams", "PulseParams", "Site",
           "SITES", "SITE_NAMES", "LABELS", "draw_params", "draw_session", "default_params", "simulate_frame",
           "simulate_set", "write_sim_fls", "truth_to_json"]

FRAME_PERIOD_S = 1.25     # the 450X's refresh at 90 m range (document Sec. I.D)


def _footprint(o: Obstacle) -> float:
    if o.kind in ("wall", "debris"):
        return float(o.size_m * o.width_m)
    return float(math.pi * o.size_m * o.width_m / 4)


def _obstacle_truth(p: FLSSimParams, ids, ranges, dphi, dr, contrast=None) -> list:
    """Per obstacle: its geometry, labelled cells (``n_px``, ``area_m2``, ``bbox``, ``bbox_px``) and
    ``contrast_sigma``, how far its echo stands out from its surroundings (see
    :func:`~sonarkit.sim.fls_render.obstacle_contrast`; None without labelled cells)."""
    out = []
    contrast = contrast or {}
    if not p.obstacles:
        return out
    n = len(p.obstacles)
    if ids is not None:
        rows, cols = np.nonzero(ids)
        k = ids[rows, cols].astype(np.int64)
        cnt = np.bincount(k, minlength=n + 1)
        area = np.bincount(k, weights=ranges[cols] * dphi * dr, minlength=n + 1)
        order = np.argsort(k, kind="stable")
        ks, rs, cs = k[order], rows[order], cols[order]
        starts = np.searchsorted(ks, np.arange(n + 2))
    for i, o in enumerate(p.obstacles, start=1):
        dz = p.altitude_m - (o.z_m if not o.on_bed else o.height_m / 2)
        dist = math.hypot(o.x_m, o.y_m)
        d = {"id": i, "kind": o.kind, "range_m": round(math.hypot(dist, dz), 3),
             "bearing_deg": round(math.degrees(math.atan2(o.y_m, o.x_m)), 3),
             "x_m": round(o.x_m, 3), "y_m": round(o.y_m, 3),
             "size_m": round(max(o.size_m, o.width_m), 3), "width_m": round(min(o.size_m, o.width_m), 3),
             "footprint_m2": round(_footprint(o), 3), "midwater": not o.on_bed,
             "height_m": round(o.height_m if o.on_bed else o.z_m + o.height_m / 2, 3),
             "bottom_m": round(0.0 if o.on_bed else max(0.0, o.z_m - o.height_m / 2), 3),
             "n_px": 0, "area_m2": 0.0, "visible": False, "bbox": None, "bbox_px": None,
             "contrast_sigma": None}
        if ids is not None and cnt[i] > 0:
            a, b = starts[i], starts[i + 1]
            r_, c_ = rs[a:b], cs[a:b]
            b0, b1, c0, c1 = int(r_.min()), int(r_.max()) + 1, int(c_.min()), int(c_.max()) + 1
            d.update(n_px=int(cnt[i]), area_m2=round(float(area[i]), 3), visible=True,
                     bbox={"beam0": b0, "beam1": b1, "bin0": c0, "bin1": c1},
                     bbox_px={"col": c0, "row": b0, "w": c1 - c0, "h": b1 - b0})
            if i in contrast and math.isfinite(contrast[i]):
                d["contrast_sigma"] = round(float(contrast[i]), 2)
        out.append(d)
    return out


def simulate_frame(rng: np.random.Generator, params: Optional[FLSSimParams] = None, index: int = 0):
    """One frame and its ground truth.

    Returns ``(frame, truth)``: ``frame`` an :class:`FLSFrame` (polar counts 0..255 as float32);
    ``truth`` a dict with ``labels`` (n_beams, n_bins) uint8 (:data:`LABELS` codes),
    ``obstacle_ids`` (same shape, uint16: 1 + the obstacle's index on its labelled pixels, or
    None), ``ground_visible`` (same shape, bool: the ground as it shows on the smoothed frame, see
    :mod:`sonarkit.sim.fls_render`; None for a background frame), the frame flags ``modem`` /
    ``pulse`` (the interference shows: at least one pixel is labelled with it) and
    ``modem_injected`` / ``pulse_injected`` (it was added), ``site``, ``kind``, the geometry
    (``altitude_m``, ``tilt_deg`` = sonar tilt + pitch, ``sonar_tilt_deg``, ``pitch_deg``,
    ``roll_deg``, ``vbeam_deg``, ``water_depth_m``, ``ground_onset_m`` per bearing: the flat bed's
    first ensonified range, inf where never), ``surface`` (the water surface is in frame),
    ``obstacles`` (see :func:`truth_to_json`), ``modem_region`` / ``pulse_band`` and ``params``."""
    from .fls_render import render

    p = params if params is not None else draw_params(rng)
    polar, labels, ids, info = render(rng, p)
    g = info["geom"]
    s = p.sensor
    # the frame flags say what shows: an interference whose every pixel is outshone (a pulse band
    # under a bright bed) raises no labelled pixel and no detector can see it
    modem = p.modem is not None and bool((labels == LABELS["modem"]).any())
    pulse = p.pulse is not None and bool((labels == LABELS["pulse"]).any())
    frame = FLSFrame(polar=polar, bearings=g.bearings, ranges=g.ranges, time_s=index * FRAME_PERIOD_S,
                     index=index, source="sonarkit.sim.fls",
                     extra={"site": p.site, "kind": p.kind, "modem": modem, "pulse": pulse})
    truth = {
        "index": index, "kind": p.kind, "site": p.site, "site_code": SITES[p.site].code,
        "modem": modem, "pulse": pulse,
        "modem_injected": p.modem is not None, "pulse_injected": p.pulse is not None,
        "altitude_m": float(p.altitude_m), "tilt_deg": float(s.depression_deg), "sonar_tilt_deg": float(s.tilt_deg),
        "pitch_deg": float(s.pitch_deg), "roll_deg": float(s.roll_deg), "vbeam_deg": float(s.vbeam_deg),
        "water_depth_m": float(p.water_depth_m), "ground_onset_m": info["onset_m"] if p.kind == "scene" else None,
        "surface": bool(info["surface"]), "noise": p.session.noise, "display": p.session.display,
        "label_sigma": p.label_sigma, "noise_cv": float(info["cv"]),
        "obstacles": _obstacle_truth(p, ids, g.ranges, g.dphi, g.dr, info.get("contrast")) if p.kind == "scene" else [],
        "labels": labels, "obstacle_ids": ids, "ground_visible": info.get("ground_visible"), "params": p,
        "modem_region": None, "pulse_band": None,
    }
    if p.modem is not None:
        rows = np.nonzero((labels == LABELS["modem"]).any(axis=1))[0]
        truth["modem_region"] = {"coverage": float(p.modem.coverage_beams * p.modem.coverage_bins),
                                 "beam0": int(rows.min()) if rows.size else None,
                                 "beam1": int(rows.max()) + 1 if rows.size else None}
    if p.pulse is not None:
        pp = p.pulse
        truth["pulse_band"] = {"bin0": int(pp.start_bin), "bin1": int(min(s.n_bins, pp.start_bin + pp.width_px)),
                               "top_rows": int(pp.top_rows), "bottom_rows": int(pp.bottom_rows),
                               "middle": float(pp.middle)}
        pc = info.get("pulse_contrast") or {}
        for key, name in (("max", "contrast_sigma"), ("top", "contrast_top"), ("bottom", "contrast_bottom")):
            v = pc.get(key)
            truth["pulse_band"][name] = None if v is None or not math.isfinite(v) else round(float(v), 3)
    return frame, truth


def _flags(n, rate, rng, exact):
    if exact:
        k = int(round(rate * n))
        f = np.zeros(n, bool)
        f[rng.choice(n, size=min(k, n), replace=False)] = True
        return f
    return rng.random(n) < rate


def simulate_set(n_frames: int, seed: int = 0, site: Optional[str] = None, vary: bool = True,
                 modem_rate: float = 0.07, pulse_rate: float = 0.01, kind: str = "scene",
                 exact_rates: bool = False, sensor: Optional[SensorParams] = None,
                 progress: Optional[Callable[[int, int], None]] = None):
    """``n_frames`` frames and truths. ``site``: one site (name or FF / LC / PC / SD) or None
    (the four in turn). ``modem_rate`` / ``pulse_rate``: each frame's chance of the interference
    (document Sec. II.B: 7 % and 1 %); ``exact_rates``: exactly ``round(rate n)`` frames of each,
    chosen at random (an evaluation set with enough positives). ``kind="background"``:
    object-free frames of the same sessions. ``progress(i, n)`` is called after each frame.
    Deterministic in ``seed``: frame ``i`` depends on ``(seed, i, kind)`` and its site's session
    on ``(seed, site)`` only."""
    n = int(n_frames)
    sites = [site_key(site)] * n if site is not None else [SITE_NAMES[i % len(SITE_NAMES)] for i in range(n)]
    sessions = {k: draw_session(np.random.default_rng([int(seed), 1000 + SITE_NAMES.index(k)]), vary)
                for k in set(sites)}
    frng = np.random.default_rng([int(seed), 77])
    modem = _flags(n, modem_rate, frng, exact_rates)
    pulse = _flags(n, pulse_rate, frng, exact_rates)
    kcode = {"scene": 0, "background": 1}[kind]
    frames, truths = [], []
    for i in range(n):
        rng = np.random.default_rng([int(seed), i, kcode])
        p = draw_params(rng, site=sites[i], kind=kind, vary=vary, modem=bool(modem[i]), pulse=bool(pulse[i]),
                        session=sessions[sites[i]], sensor=sensor)
        f, t = simulate_frame(rng, p, index=i)
        frames.append(f)
        truths.append(t)
        if progress is not None:
            progress(i + 1, n)
    return frames, truths


def _r(x, nd=3):
    return None if x is None else round(float(x), nd)


def truth_to_json(t: dict) -> dict:
    """The JSON-able part of a frame's truth (no arrays but the per-bearing onset)."""
    on = t.get("ground_onset_m")
    out = {k: t[k] for k in ("index", "kind", "site", "site_code", "modem", "pulse", "modem_injected",
                             "pulse_injected", "altitude_m", "tilt_deg", "sonar_tilt_deg", "pitch_deg", "roll_deg",
                             "vbeam_deg", "water_depth_m", "surface",
                             "noise", "display", "label_sigma", "noise_cv", "obstacles", "modem_region",
                             "pulse_band")}
    for k in ("altitude_m", "tilt_deg", "sonar_tilt_deg", "pitch_deg", "roll_deg", "vbeam_deg", "water_depth_m",
              "noise_cv"):
        out[k] = _r(out[k], 4)
    if on is not None:
        fin = np.isfinite(on)
        out["ground_onset_m"] = [round(float(v), 2) if f else None for v, f in zip(on, fin)]
        out["ground_onset_axis_m"] = _r(on[len(on) // 2], 3) if fin[len(on) // 2] else None
    else:
        out["ground_onset_m"] = None
        out["ground_onset_axis_m"] = None
    p = t["params"]
    out["session"] = asdict(p.session)
    out["ground_snr_db"] = _r(p.ground_snr_db)
    return out


def write_sim_fls(out_dir, n_frames: int = 100, seed: int = 0, site: Optional[str] = None, vary: bool = True,
                  modem_rate: float = 0.07, pulse_rate: float = 0.01, kind: str = "scene",
                  exact_rates: bool = False, write_ids: bool = False, sensor: Optional[SensorParams] = None,
                  progress: Optional[Callable[[int, int], None]] = None, keep_first: int = 0) -> dict:
    """Simulate a set and write ``out_dir/frames.npz`` (sonarkit-fls, extra ``labels``; and
    ``obstacle_ids`` and ``ground_visible`` when ``write_ids``) and ``out_dir/truth.json``
    (``{"simulator", "seed", "labels", "frames": [per frame truth]}``), each through a temporary
    file renamed into place.
    ``sensor``: the sonar (:class:`SensorParams`; default the BlueView-like one). Returns
    ``{"frames": path, "truth": path, "n_frames", "n_modem", "n_pulse"}``, and with ``keep_first``
    ``"first"``: the first ``keep_first`` frames with their label images, ``[(frame, labels)]``."""
    from ..io.base import atomic_write
    from ..io.fls_npz import write_fls_npz

    out = Path(out_dir)
    frames, truths = simulate_set(n_frames, seed=seed, site=site, vary=vary, modem_rate=modem_rate,
                                  pulse_rate=pulse_rate, kind=kind, exact_rates=exact_rates, sensor=sensor,
                                  progress=progress)
    extras = {"labels": np.stack([t["labels"] for t in truths]).astype(np.uint8)}
    if write_ids:
        extras["obstacle_ids"] = np.stack([t["obstacle_ids"] if t["obstacle_ids"] is not None else
                                           np.zeros_like(t["labels"], np.uint16) for t in truths])
        extras["ground_visible"] = np.stack([t["ground_visible"] if t.get("ground_visible") is not None else
                                             np.zeros(t["labels"].shape, bool) for t in truths]).astype(np.uint8)
    meta = {"simulator": "sonarkit.sim.fls", "seed": int(seed), "kind": kind, "labels": LABELS}
    fpath, tpath = out / "frames.npz", out / "truth.json"
    write_fls_npz(fpath, frames, extras=extras, meta=meta)
    doc = {"simulator": "sonarkit.sim.fls", "seed": int(seed), "kind": kind, "n_frames": len(frames),
           "modem_rate": modem_rate, "pulse_rate": pulse_rate, "labels": LABELS,
           "frames": [truth_to_json(t) for t in truths]}
    with atomic_write(tpath, "w") as fh:
        json.dump(doc, fh, indent=1, allow_nan=False)
    info = {"frames": str(fpath), "truth": str(tpath), "n_frames": len(frames),
            "n_modem": int(sum(t["modem"] for t in truths)), "n_pulse": int(sum(t["pulse"] for t in truths))}
    if keep_first > 0:
        info["first"] = [(f, t["labels"]) for f, t in zip(frames[:keep_first], truths[:keep_first])]
    return info
