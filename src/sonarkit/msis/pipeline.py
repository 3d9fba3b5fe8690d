"""Document A's whole MSIS chain on one scan, and over a recording.

segment (blanking, 22 dB, maximum per beam) -> average ranges -> polar to Cartesian with each
beam's pose (motion compensation) -> sliding-window corners (or walls and their intersections).
Each step is a function of its own module; this module only strings them together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, Iterator, Optional

import numpy as np

from ..core.geometry import wrap_pi
from ..core.model import PolarImage
from ..core.pose import PoseTrack
from .corners import Corner, CornerParams, detect_corners
from .motion import beam_poses, compensate, reference_index
from .scans import ScanParams, assemble_scans
from .segment import (AverageParams, Returns, SegmentParams, _step_stats, average_image, average_ranges, is_full_scan,
                      dering, link_returns, mask_rings, noise_levels, ring_ranges, ring_spared_beams, scan_levels, segment_beams)
from .walls import Wall, WallParams, drop_rings, extract_walls, square_on_walls, wall_corners

METHODS = ("window", "walls")


#: the averaging filter each detector works best with on simulated scans (``sonarkit eval msis``):
#: walls want the returns of each beam sharp (5 bins along the beam), the window test wants the
#: speckle along the wall smoothed too (5 bins x 3 beams).
DEFAULT_AVERAGE = {"walls": AverageParams(bins=5, beams=1), "window": AverageParams(bins=5, beams=3)}


@dataclass(frozen=True)
class MsisParams:
    """All parameters of the chain (each step's defaults are document A's).

    ``average=None`` takes the detector's own default (:data:`DEFAULT_AVERAGE`).
    """

    segment: SegmentParams = SegmentParams()
    average: Optional[AverageParams] = None
    corners: CornerParams = CornerParams()
    walls: WallParams = WallParams()
    method: str = "walls"
    frame: str = "middle"
    compensate: bool = True


@dataclass
class ScanFeatures:
    """What the chain found in one scan; coordinates in the sensor frame of the reference beam."""

    index: int
    t_start: float
    t_end: float
    n_beams: int
    returns: Returns
    x: np.ndarray
    y: np.ndarray
    corners: list[Corner]
    walls: list[Wall]
    ref_pose: Optional[np.ndarray]
    ref_instrument_offset_deg: float = 0.0
    extra: dict = field(default_factory=dict)


def scan_points(scan: PolarImage, params: MsisParams = MsisParams(), track: Optional[PoseTrack] = None,
                method: Optional[str] = None):
    """Segmented, averaged, motion-compensated points of a scan: (returns, x, y, ref_pose).

    The object levels and blanking in force are left in ``returns.levels`` / ``returns.blanking_m``."""
    avg = params.average if params.average is not None else DEFAULT_AVERAGE[method or params.method]
    img = scan.intensities
    if img.dtype.kind == "f" and np.isnan(img).any():
        img = np.nan_to_num(img, nan=float(np.nanmin(img)) if np.isfinite(img).any() else 0.0)   # NaN: no echo
        scan = replace(scan, intensities=img)
    if (avg.bins > 1 or avg.beams > 1) and img.size:
        scan = replace(scan, intensities=average_image(scan.intensities, avg))
    noise = noise_levels(scan, params.segment) if params.segment.level == "noise" else None
    levels = scan_levels(scan, params.segment, noise=noise)
    ringing = float(levels[1])
    scan, levels = dering(scan, levels, params.segment, noise=noise)
    nfloor = noise[0] if noise is not None else None
    # the rings are found on the returns over the object level alone: linked returns along a ring
    # would look like a wall's smile and spare it (SegmentParams.link_k)
    ret = segment_beams(scan, params.segment, levels, floor=nfloor, link=False)
    r_max = float(scan.ranges[-1] + scan.bin_length / 2) if len(scan.ranges) else None
    rings = ring_ranges(ret, scan.bin_length, params.segment, range_max_m=r_max)
    if rings:                       # pick the returns again with the surface / bottom rings masked
        spare = ring_spared_beams(ret, rings, scan.n_beams, params.segment)
        ret = segment_beams(mask_rings(scan, rings, spare), params.segment, levels, floor=nfloor)
    else:
        ret = link_returns(scan, ret, params.segment, levels, floor=nfloor)
    ret.levels = np.asarray(levels[0], dtype=float)
    ret.ringing_m = ringing if levels[1] < ringing else 0.0
    closed = is_full_scan(scan.bearings)
    poses = beam_poses(scan, track) if params.compensate else None
    ref = poses[reference_index(scan.n_beams, params.frame)] if poses is not None and scan.n_beams else None
    if len(ret) == 0:
        return ret, np.zeros(0), np.zeros(0), ref
    r = average_ranges(ret.range, avg, closed=closed)
    if poses is not None:
        x, y = compensate(r, ret.bearing, ret.time, poses[ret.beam], ref)
    else:
        x, y = compensate(r, ret.bearing, ret.time, None, None)
    return ret, x, y, ref


#: the range setting the wall tolerances (in metres) are written for; shorter ranges scale them down
WALL_REFERENCE_RANGE_M = 10.0
#: the head step the corner-echo point count is written for; coarser steps need fewer beams
WALL_REFERENCE_STEP_RAD = math.radians(0.9)


def adapt_walls(wp: WallParams, ranges: np.ndarray, bearings: np.ndarray,
                range_max_m: Optional[float] = None, bin_m: Optional[float] = None) -> WallParams:
    """Scale the wall extraction to the scan (``wp.adaptive``).

    * Point spacing: at a median return range ``r`` and a step ``d`` between beams the points are
      ``r d`` apart, so a wall needs ``min_length_m / (r d)`` points (kept within
      5..``min_points``) and a gap is at least three spacings. At 10 m and 0.9 degrees this is the
      plain default; at 20 m and 1.8 degrees walls of sparse points are still found.
    * Head step: the corner echo's ``echo_min_points`` are written for 0.9 degree steps; a
      coarser step needs proportionally fewer (at least 2), as the echo spans the beam width.
    * Range setting: the tolerances in metres (inlier band, gap, minimum length, join distance,
      echo radius, minimum extended wall) are written for a 10 m range; below it they shrink in
      proportion (a 2 m Ping360 scan gets a 2.4 cm inlier band, not 12 cm, which would lay
      "walls" through scattered returns), never below two range bins. Above 10 m the minimum
      wall length grows with the square root of the range (1.04 m at 30 m).
    """
    if not wp.adaptive or len(ranges) < 2 or len(bearings) < 2:
        return wp
    # to a nanometre: a range window that differs by a float rounding (a recording converted to
    # another format, whose bins are stored as a start and a length) scales nothing differently
    range_max_m = None if range_max_m is None else round(float(range_max_m), 9)
    bin_m = None if bin_m is None else round(float(bin_m), 12)
    ch: dict = {}                     # the changes, applied in one replace (it costs ~40 us a call)

    def get(name):
        return ch.get(name, getattr(wp, name))
    if range_max_m is not None and range_max_m > WALL_REFERENCE_RANGE_M:
        # long ranges: speckle and multipath lay more short spurious "walls"; ask a little more
        ch["min_length_m"] = wp.min_length_m * math.sqrt(range_max_m / WALL_REFERENCE_RANGE_M)
    if range_max_m is not None and 0 < range_max_m < WALL_REFERENCE_RANGE_M:
        k = range_max_m / WALL_REFERENCE_RANGE_M
        floor = 2.0 * (bin_m or 0.0)
        ch.update(inlier_m=max(wp.inlier_m * k, floor), gap_m=wp.gap_m * k,
                  min_length_m=max(wp.min_length_m * k, floor), join_m=wp.join_m * k,
                  echo_radius_m=wp.echo_radius_m * k, extend_min_length_m=wp.extend_min_length_m * k,
                  echo_min_length_m=wp.echo_min_length_m * k,
                  echo_blob_m=max(wp.echo_blob_m * k, floor), echo_sigma_m=wp.echo_sigma_m * k,
                  ring_min_rms_m=wp.ring_min_rms_m * k, merge_m=wp.merge_m * k,
                  sigma_floor_m=wp.sigma_floor_m * k)
    step = _step_stats(np.ascontiguousarray(bearings, dtype=np.float64))[1]
    if step > WALL_REFERENCE_STEP_RAD:
        # a corner's echo spans the beam width: fewer beams see it at coarser steps
        ch["echo_min_points"] = max(2, int(round(wp.echo_min_points * WALL_REFERENCE_STEP_RAD / step)))
    spacing = float(np.median(ranges)) * step
    if not spacing > 0:
        return replace(wp, **ch) if ch else wp
    n_min = int(np.clip(round(get("min_length_m") / spacing), 5, wp.min_points))
    ch.update(min_points=n_min, gap_m=max(get("gap_m"), 3.0 * spacing))
    return replace(wp, **ch)


def process_scan(scan: PolarImage, params: MsisParams = MsisParams(), track: Optional[PoseTrack] = None,
                 method: Optional[str] = None) -> ScanFeatures:
    """Run the chain on one scan."""
    method = method or params.method
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, not {method!r}")
    if scan.n_beams == 0 or scan.intensities.ndim != 2 or scan.intensities.shape[1] < 2:
        empty = Returns(*(np.zeros(0, dt) for dt in (np.int64, np.int64, float, float, float, float)))
        t = np.asarray(scan.times, dtype=float)
        return ScanFeatures(index=int(scan.metadata.get("index", 0)), t_start=float(t[0]) if len(t) else math.nan,
                            t_end=float(t[-1]) if len(t) else math.nan, n_beams=scan.n_beams, returns=empty,
                            x=np.zeros(0), y=np.zeros(0), corners=[], walls=[], ref_pose=None)
    ret, x, y, ref = scan_points(scan, params, track, method)
    closed = is_full_scan(scan.bearings)
    walls: list[Wall] = []
    stats: dict = {}
    if method == "window":
        cp = params.corners
        if cp.closed != closed:
            cp = CornerParams(**{**cp.__dict__, "closed": closed})
        corners = detect_corners(x, y, cp) if len(x) else []
        if len(x) >= params.walls.min_points:
            walls = extract_walls(x, y, params.walls)
    else:
        wp = adapt_walls(params.walls, ret.range, scan.bearings, float(scan.ranges[-1] + scan.bin_length / 2),
                         float(scan.bin_length))
        walls = drop_rings(extract_walls(x, y, wp), x, y, wp) if len(x) >= wp.min_points else []
        if wp.square_on and ret.ringing_m > 0:
            walls = walls + square_on_walls(x, y, ret.intensity, walls, ret.ringing_m + wp.square_on_margin_m, wp)
        ch = {}
        if not math.isfinite(wp.max_range_m):
            ch["max_range_m"] = float(scan.ranges[-1] + scan.bin_length / 2)
        if wp.min_range_m <= 0:
            ch["min_range_m"] = ret.blanking_m
        if ch:
            wp = replace(wp, **ch)
        corners = wall_corners(walls, wp, points=(x, y, ret.intensity, ret.range), stats=stats)
    return ScanFeatures(index=int(scan.metadata.get("index", 0)), t_start=float(scan.times[0]),
                        t_end=float(scan.times[-1]), n_beams=scan.n_beams, returns=ret, x=x, y=y,
                        corners=corners, walls=walls, ref_pose=ref,
                        extra={"corner_rules": stats, "average": params.average if params.average is not None
                               else DEFAULT_AVERAGE[method]})


def process_stream(beams: Iterable, params: MsisParams = MsisParams(), track: Optional[PoseTrack] = None,
                   scan_params: ScanParams = ScanParams(), method: Optional[str] = None
                   ) -> Iterator[tuple[PolarImage, ScanFeatures]]:
    """Assemble scans from a beam stream and run the chain on each as it completes."""
    for scan in assemble_scans(beams, scan_params):
        yield scan, process_scan(scan, params, track, method)


def instrument_bearing_deg(scan: PolarImage, bearing: float) -> float:
    """Our bearing (radians) in the instrument's own convention (degrees), from the scan's beams.

    The offset between the two is read off the scan's beams (the median difference), so the
    reader's own mapping is inverted whatever it was (including a mirrored head).
    """
    ours = np.rad2deg(scan.bearings)
    inst = scan.instrument_bearings_deg
    if inst is None or not np.isfinite(inst).any():
        return math.degrees(bearing) % 360.0
    # inst = sign * ours + offset (sign -1 for a mirrored head)
    d_plus = wrap_pi(np.deg2rad(inst - ours))
    d_minus = wrap_pi(np.deg2rad(inst + ours))
    if np.std(np.unwrap(d_plus)) <= np.std(np.unwrap(d_minus)):
        off = math.degrees(float(np.angle(np.mean(np.exp(1j * d_plus)))))
        return (math.degrees(bearing) + off) % 360.0
    off = math.degrees(float(np.angle(np.mean(np.exp(1j * d_minus)))))
    return (-math.degrees(bearing) + off) % 360.0
