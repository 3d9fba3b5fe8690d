"""Writing what the MSIS chain found: corners.json, corners.csv, a PNG per scan
(:func:`plot_scan`) and one overview PNG of a whole run (:func:`plot_overview`)."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.geometry import sensor_to_world, wrap_pi
from ..core.model import PolarImage
from ..core.pose import PoseTrack
from .motion import beam_poses, compensate
from .pipeline import ScanFeatures, instrument_bearing_deg


def corner_record(scan: PolarImage, c) -> dict:
    return {
        "range_m": round(c.range, 4),
        "bearing_deg": round(instrument_bearing_deg(scan, c.bearing), 3),
        "x_m": round(c.x, 4),
        "y_m": round(c.y, 4),
        "angle_deg": round(math.degrees(c.angle), 2),
        "wall_dirs_deg": [round(math.degrees(math.atan2(d[1], d[0])), 2) for d in c.wall_dirs],
        "cov_m2": [[round(float(v), 6) for v in row] for row in np.asarray(c.cov)],
        "method": c.method,
        "rule": c.rule or None,
        "extension_m": round(float(c.extension_m), 3),
    }


def scan_record(scan: PolarImage, f: ScanFeatures) -> dict:
    return {
        "index": f.index,
        "t_start": None if scan.metadata.get("times_synthetic") else f.t_start,
        "t_end": None if scan.metadata.get("times_synthetic") else f.t_end,
        "n_beams": f.n_beams,
        "n_returns": len(f.returns),
        "kind": scan.metadata.get("kind"),
        "complete": bool(scan.metadata.get("complete", True)),
        "ref_pose": None if f.ref_pose is None else [round(float(v), 5) for v in f.ref_pose],
        "corners": [corner_record(scan, c) for c in f.corners],
        "walls": [w.to_dict() for w in f.walls],
    }


def _atomic_text(path: Path, text: str) -> None:
    from ..io.base import atomic_write

    with atomic_write(path, "w") as fh:
        fh.write(text)


def write_json(path: Path, doc: dict) -> None:
    """``doc`` as strict JSON (numpy values as Python ones, a non-finite number as null)."""
    from ..core.jsonsafe import jsonable

    _atomic_text(Path(path), json.dumps(jsonable(doc), indent=1, allow_nan=False))


def write_corners_csv(path: Path, scans: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["scan", "t_start", "t_end", "range_m", "bearing_deg", "x_m", "y_m", "angle_deg", "method"])
    for s in scans:
        for c in s["corners"]:
            w.writerow([s["index"], s["t_start"], s["t_end"], c["range_m"], c["bearing_deg"], c["x_m"], c["y_m"],
                        c["angle_deg"], c["method"]])
    _atomic_text(Path(path), buf.getvalue())


def topdown_image(scan: PolarImage, poses: Optional[np.ndarray], ref_pose: Optional[np.ndarray],
                  resolution: float, half_width: float) -> np.ndarray:
    """The scan's dB image top-down in the sensor frame of ``ref_pose``, every bin placed with its
    own beam's pose (the motion compensation of :func:`~sonarkit.msis.motion.compensate`, so the
    image lies under the compensated points); ``poses`` or ``ref_pose`` ``None``: the plain polar
    geometry. A square raster of side ``2 half_width`` centred on the reference beam's origin,
    row 0 forward (``x = +half_width``), column 0 port; each pixel holds the strongest bin that
    falls in it (NaN where none does). Each beam is drawn as sub-beams across its angular step
    so that far bins leave no gaps between beams."""
    db = scan.to_db().astype(np.float32)
    n_beams, n_bins = db.shape
    n_px = int(math.ceil(2 * half_width / resolution))
    img = np.full((n_px, n_px), -np.inf, dtype=np.float32)
    if n_beams == 0 or n_bins == 0:
        return np.full((n_px, n_px), np.nan, dtype=np.float32)
    step = float(np.median(np.abs(wrap_pi(np.diff(scan.bearings))))) if n_beams > 1 else 0.0
    r = np.asarray(scan.ranges, dtype=float)
    n_sub = int(np.clip(math.ceil(r[-1] * step / resolution), 1, 16))
    offsets = ((np.arange(n_sub) + 0.5) / n_sub - 0.5) * step
    comp = poses is not None and ref_pose is not None
    for off in offsets:
        bear = np.repeat(np.asarray(scan.bearings, dtype=float) + off, n_bins)
        rr = np.tile(r, n_beams)
        if comp:
            x, y = compensate(rr, bear, None, np.repeat(np.asarray(poses, dtype=float), n_bins, axis=0), ref_pose)
        else:
            x, y = compensate(rr, bear, None, None, None)
        row = np.floor((half_width - x) / resolution).astype(np.int64)
        col = np.floor((y + half_width) / resolution).astype(np.int64)
        ok = (row >= 0) & (row < n_px) & (col >= 0) & (col < n_px)
        np.maximum.at(img, (row[ok], col[ok]), db.ravel()[ok])
    img[~np.isfinite(img)] = np.nan
    return img


def plot_scan(path: Path, scan: PolarImage, f: ScanFeatures, title: str = "",
              truth_xy: Optional[np.ndarray] = None, db_levels=(13.0, 22.0),
              track: Optional[PoseTrack] = None, segment=None) -> None:
    """Three panels: the polar image, the segmented returns on it, and the scan top-down (forward
    up, starboard right) with the points, corners and walls. The top-down image is motion
    compensated like the points (each beam with its pose from ``track`` or the scan's own poses,
    in the frame of ``f.ref_pose``); a scan processed without compensation is drawn plain.
    ``segment`` (:class:`~sonarkit.msis.segment.SegmentParams`): the levels drawn in the middle
    panel -- each beam's noise floor and object level (``level="noise"``, the default) or the
    fixed ``db_levels``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.base import atomic_write

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.8))
    db = scan.to_db()
    vmax = max(40.0, float(db.max())) if db.size else 40.0
    ext = [scan.ranges[0], scan.ranges[-1], 0, scan.n_beams]
    ax[0].imshow(db, aspect="auto", origin="lower", extent=ext, cmap="viridis", vmin=0, vmax=vmax)
    ax[0].set_xlabel("range (m)")
    ax[0].set_ylabel("beam (in time order)")
    ax[0].set_title("polar image (dB)")
    from .segment import SegmentParams, average_image, noise_levels

    seg = segment if segment is not None else SegmentParams()
    lvl = np.zeros_like(db)
    ret = f.returns
    if getattr(ret, "levels", None) is not None and len(ret.levels) == scan.n_beams and scan.n_beams:
        # the levels the pipeline used, on the image it used (averaged), and its blanking
        avg = f.extra.get("average")
        v = average_image(scan.intensities, avg) if avg is not None else scan.intensities
        v = np.asarray(v, dtype=float)
        lvl[v >= ret.levels[:, None]] = 2
        lvl[:, scan.ranges < ret.blanking_m] = 1
        lvl_title = f"object level in force (each beam's), blanking {ret.blanking_m:.2f} m, returns (red)"
    elif seg.level == "noise" and scan.n_beams:
        floor, thr = noise_levels(scan, seg)
        v = scan.intensities.astype(float)
        lvl[v > floor[:, None]] = 1
        lvl[v >= thr[:, None]] = 2
        lvl_title = "> noise floor, > object level (each beam's), returns (red)"
    else:
        lo, hi = (seg.noise_db, seg.object_db) if segment is not None else db_levels
        lvl[db > lo] = 1
        lvl[db > hi] = 2
        lvl_title = f"> {lo:g} dB, > {hi:g} dB, returns (red)"
    ax[1].imshow(lvl, aspect="auto", origin="lower", extent=ext, cmap="Greys", vmin=0, vmax=3)
    if len(f.returns):
        ax[1].plot(f.returns.range, f.returns.beam + 0.5, ".", ms=2, color="red")
    ax[1].set_xlabel("range (m)")
    ax[1].set_title(lvl_title)
    a = ax[2]
    comp = f.ref_pose is not None
    try:
        half = float(scan.ranges[-1]) * 1.05
        poses = beam_poses(scan, track) if comp else None
        top = topdown_image(scan, poses, f.ref_pose, resolution=max(2 * half / 400, 1e-3), half_width=half)
        a.imshow(top, cmap="Greys", vmin=0, vmax=vmax, extent=[-half, half, -half, half], interpolation="nearest")
    except Exception:  # pragma: no cover - a plot must never fail the run
        pass
    a.plot(f.y, f.x, ".", ms=3, color="tab:orange", label="returns" + (" (compensated)" if comp else ""))
    for w in f.walls:
        a.plot([w.y0, w.y1], [w.x0, w.x1], "-", color="tab:blue", lw=2)
    if truth_xy is not None and len(truth_xy):
        a.plot(truth_xy[:, 1], truth_xy[:, 0], "s", mfc="none", mec="green", ms=12, label="true corners")
    if f.corners:
        a.plot([c.y for c in f.corners], [c.x for c in f.corners], "x", color="red", ms=10, mew=2, label="corners")
    a.plot([0], [0], "^", color="k")
    if len(f.x):
        pad = 0.5
        a.set_xlim(min(f.y.min(), 0) - pad, max(f.y.max(), 0) + pad)
        a.set_ylim(min(f.x.min(), 0) - pad, max(f.x.max(), 0) + pad)
    a.set_aspect("equal")
    a.set_xlabel("y starboard (m)")
    a.set_ylabel("x forward (m)")
    a.legend(loc="best", fontsize=7, framealpha=0.6)
    a.set_title(f"{len(f.corners)} corners, {len(f.walls)} walls"
                + (" (image and points compensated)" if comp else " (no poses: uncompensated)"), fontsize=9)
    fig.suptitle(title or f"scan {f.index}")
    fig.subplots_adjust(left=0.05, right=0.98, bottom=0.11, top=0.86, wspace=0.25)   # no tight_layout: one draw less
    with atomic_write(Path(path), "wb") as fh:
        fig.savefig(fh, format="png", dpi=80)
    plt.close(fig)


def _to_world(x, y, pose):
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    return (x, y) if pose is None else sensor_to_world(x, y, pose[0], pose[1], pose[5])


def plot_overview(path: Path, records: list[dict], title: str = "") -> None:
    """One PNG of a whole run from its scan records (:func:`scan_record`): left, every scan's
    walls and corners in one frame -- the world frame when the scans have reference poses (a
    vehicle's track, or a simulator's), else each scan's own sensor frame on top of each other
    (a fixed head) -- coloured by scan; right, corners and walls found per scan along the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.base import atomic_write

    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 5.2), gridspec_kw={"width_ratios": [1.1, 1]})
    n = len(records)
    cmap = plt.get_cmap("viridis")
    world = n > 0 and all(r.get("ref_pose") is not None for r in records)
    for k, r in enumerate(records):
        col = cmap(k / max(n - 1, 1))
        pose = r.get("ref_pose") if world else None
        for w in r["walls"]:
            wx, wy = _to_world([w["x0_m"], w["x1_m"]], [w["y0_m"], w["y1_m"]], pose)
            a.plot(wy, wx, "-", color=col, lw=1.2, alpha=0.7)
        if r["corners"]:
            cx, cy = _to_world([c["x_m"] for c in r["corners"]], [c["y_m"] for c in r["corners"]], pose)
            a.plot(cy, cx, "x", color=col, ms=7, mew=1.5)
        if pose is not None:
            a.plot([pose[1]], [pose[0]], "^", color=col, ms=5)
    if not world:
        a.plot([0], [0], "^", color="k", ms=7)
    a.set_aspect("equal", adjustable="datalim")
    a.set_xlabel("y east (m)" if world else "y starboard (m)")
    a.set_ylabel("x north (m)" if world else "x forward (m)")
    a.set_title(("world frame" if world else "sensor frame (no poses)")
                + f": walls (lines), corners (x) of {n} scans", fontsize=9)
    idx = [r["index"] for r in records]
    b.plot(idx, [len(r["corners"]) for r in records], "o-", ms=3, label="corners")
    b.plot(idx, [len(r["walls"]) for r in records], "s-", ms=3, alpha=0.7, label="walls")
    b.set_xlabel("scan")
    b.set_ylabel("per scan")
    b.set_title(f"{sum(len(r['corners']) for r in records)} corners in {n} scans", fontsize=9)
    b.legend(loc="best", fontsize=8)
    fig.suptitle(title or "overview")
    fig.tight_layout()
    with atomic_write(Path(path), "wb") as fh:
        fig.savefig(fh, format="png", dpi=80)
    plt.close(fig)
