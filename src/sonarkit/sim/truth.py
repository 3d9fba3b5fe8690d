"""Ground truth of the MSIS simulator: per-scan corners and walls, and the truth JSON file.

The truth of a recording (``SimRecording.truth``, written by :func:`write_truth`) is one JSON
object::

    {"format": "sonarkit-sim-msis-truth", "version": 1, "convention": "...",
     "params": {every MsisSimParams field, "period_s", "wall_echo": {"model": ...}},
     "start_pose": [x, y, z, roll, pitch, yaw],
     "environment": {"polygon", "orientation", "signed_area_m2", "walls", "corners", "pillars"},
     "scans": [{"index", "t_start", "t_end", "beam_start", "beam_end", "n_beams", "n_dropped",
                "direction", "bearing_start_deg", "bearing_end_deg", "poses", "times",
                "corners", "walls", "beam_wall_range_m", "beam_ghost_range_m"}, ...]}

Per scan, ``poses`` / ``times`` hold the first, middle and last (kept) beam's pose and time;
each corner gives its world position, angles, type, its position in the sensor frame of those
three poses, its range and bearing from the middle pose and the flags ``visible`` = line of sight
and in range ``(blanking_m + 0.3, range_m - 0.3)`` and in the sector. Each wall gives its ends in
the world and the three sensor frames, the distance of its line from the middle pose, whether the
foot of the perpendicular lies on it, and the distance to the segment. ``beam_wall_range_m`` /
``beam_ghost_range_m``: per kept beam, the central ray's first wall hit and multipath ghost range
(null where none in range). Angles are degrees, poses radians. With per-wall materials, each
environment wall also carries ``"material"``.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.geometry import world_to_sensor
from ..core.jsonsafe import jsonable
from .params import MsisSimParams
from .scene import Environment, _dist_to_segments, line_of_sight

__all__ = ["build_truth", "scan_truth", "write_truth"]

CONVENTION = ("world x north, y east; sensor x forward, y starboard; bearings/yaw clockwise from "
              "above; angles in degrees in this file, poses [x, y, z, roll, pitch, yaw] in metres and "
              "radians; corner bearing_deg/range_m from the scan's middle-beam pose")


def _f(x) -> Optional[float]:
    x = float(x)
    return x if math.isfinite(x) else None


def _pose_list(a) -> list:
    return [float(v) for v in a]


def scan_truth(env: Environment, p: MsisSimParams, corners, segs, circ, poses3: dict) -> tuple[list, list]:
    """The corners and walls entries of one scan (see the module docstring) from its first,
    middle and last poses ``poses3``."""
    mid = poses3["middle"]
    cxy = np.array([c["xy"] for c in corners]).reshape(-1, 2)
    r = np.hypot(cxy[:, 0] - mid[0], cxy[:, 1] - mid[1])
    los = line_of_sight(segs, circ, mid[0], mid[1], cxy[:, 0], cxy[:, 1], tol=1e-3) if len(cxy) else np.zeros(0, bool)
    sxm, sym = world_to_sensor(cxy[:, 0], cxy[:, 1], mid[0], mid[1], mid[5])
    bear = np.degrees(np.arctan2(sym, sxm)) % 360.0
    if p.sector is None:
        in_sector = np.ones(len(cxy), bool)
    else:
        span = (p.sector[1] - p.sector[0]) % 360.0
        in_sector = ((bear - p.sector[0]) % 360.0) <= span
    in_range = (r > p.blanking_m + 0.3) & (r < p.range_m - 0.3)
    vis = los & in_range & in_sector
    sens = {k: world_to_sensor(cxy[:, 0], cxy[:, 1], q[0], q[1], q[5]) for k, q in poses3.items()}
    out_c = []
    for i, c in enumerate(corners):
        out_c.append({
            "id": c["id"], "world": c["xy"], "angle_deg": c["angle_deg"], "water_angle_deg": c["water_angle_deg"],
            "type": c["type"], "owner": c["owner"], "walls": c["walls"],
            "sensor": {k: [float(v[0][i]), float(v[1][i])] for k, v in sens.items()},
            "range_m": float(r[i]), "bearing_deg": float(bear[i]), "visible": bool(vis[i]),
            "line_of_sight": bool(los[i]), "in_range": bool(in_range[i]), "in_sector": bool(in_sector[i]),
        })
    out_w = []
    for i, s in enumerate(segs):
        ex, ey = s[2] - s[0], s[3] - s[1]
        L = math.hypot(ex, ey)
        u = ((mid[0] - s[0]) * ex + (mid[1] - s[1]) * ey) / (L * L)
        dline = abs((mid[0] - s[0]) * ey - (mid[1] - s[1]) * ex) / L
        sw = {}
        for k, q in poses3.items():
            a = world_to_sensor(np.array([s[0], s[2]]), np.array([s[1], s[3]]), q[0], q[1], q[5])
            sw[k] = [[float(a[0][0]), float(a[1][0])], [float(a[0][1]), float(a[1][1])]]
        out_w.append({"id": i, "world": [[float(s[0]), float(s[1])], [float(s[2]), float(s[3])]], "sensor": sw,
                      "distance_m": float(dline), "foot_on_segment": bool(0.0 <= u <= 1.0),
                      "min_distance_m": float(_dist_to_segments(np.array(mid[0]), np.array(mid[1]), s[None])[0])})
    return out_c, out_w


def params_dict(p: MsisSimParams) -> dict:
    """The parameters as written into the truth: every field, ``period_s``, the default wall
    material as ``{"model": ..., ...}`` and the counts map (None: SeaNet counts)."""
    d = asdict(p)
    d["period_s"] = p.period
    d["wall_echo"] = p.wall_material().to_dict()
    return d


def build_truth(env: Environment, p: MsisSimParams, start, scans: list) -> dict:
    """The whole truth object of a recording from its per-scan entries."""
    truth = {
        "format": "sonarkit-sim-msis-truth", "version": 1,
        "convention": CONVENTION,
        "params": jsonable(params_dict(p)),
        "start_pose": _pose_list(start),
        "environment": env.to_dict(),
        "scans": scans,
    }
    return jsonable(truth)


def write_truth(path, truth: dict) -> None:
    """Write the ground truth as JSON (to a temporary file in the same folder, then rename)."""
    from ..io.base import atomic_write

    with atomic_write(Path(path), "w") as fh:
        json.dump(jsonable(truth), fh, indent=1, allow_nan=False)
