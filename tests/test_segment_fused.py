"""The fused detector's rule that a corner ends its wall (``FusedParams.beyond_ratio``): a ridge
corner with more of the same fitted wall beyond it (a window recess, the fading end of a smooth
wall's arc) is dropped, a corner where two walls meet is kept, and so is one whose wall's line
runs on only as a weaker mirrored ghost."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sonarkit.core.model import PolarImage, bin_ranges
from sonarkit.msis.walls import Wall
from sonarkit.segment.methods import FusedParams, _first_return_points, _wall_goes_on, polar_pixels

H, W, RANGE = 200, 399, 5.0
BEAR = np.radians(np.arange(H) * 1.8)


def _wall(x0, y0, x1, y1):
    L = math.hypot(x1 - x0, y1 - y0)
    n = (-(y1 - y0) / L, (x1 - x0) / L)
    return Wall(x0, y0, x1, y1, n, n[0] * x0 + n[1] * y0, 20, 0.01)


def _ray_hit(b, x_wall=2.0, y_wall=1.5, y_start=-1.0):
    """First hit of the ray at bearing b (sensor frame, x ahead, y = r sin b) on the drawn walls:
    A (x = 2, -1 <= y <= 1.5) and B (y = 1.5, 0 <= x <= 2); None if it meets neither."""
    c, s = math.cos(b), math.sin(b)
    hits = []
    if c > 1e-9:
        r = x_wall / c
        if y_start <= r * s <= y_wall:
            hits.append(r)
    if s > 1e-9:
        r = y_wall / s
        if 0 <= r * c <= x_wall:
            hits.append(r)
    return min(hits) if hits else None


def _scene(window_strength=60.0, corner_strength=100.0, ghost_strength=None):
    """Drawn first returns: a wall A at x = 2 m meeting a wall B at y = 1.5 m in a corner at
    (2, 1.5); a window recess on A at y = 0.5 (a dihedral echo above the wall's 50); optionally a
    ghost continuing A's line beyond the corner (as a smooth wall B would mirror it)."""
    scan = PolarImage(np.zeros((H, W), np.uint8), BEAR, bin_ranges(W, RANGE), np.arange(H) * 0.1)
    col = np.full(H, -1, np.int64)
    val = np.zeros(H, np.float32)
    for i, b in enumerate(BEAR):
        r = _ray_hit(float(b))
        if r is None:
            continue
        val[i] = 50.0
        if ghost_strength is not None and math.cos(b) > 0 and 1.6 < 2.0 * math.tan(b) <= 3.0:
            r = 2.0 / math.cos(b)      # B dark at grazing incidence; A's mirror image runs on
            val[i] = ghost_strength
        col[i] = int(round(float(polar_pixels([r], [float(b)], scan)[1][0])))
    lev, floor = np.full(H, 30.0), np.full(H, 10.0)
    corner_b = math.atan2(1.5, 2.0)
    window_b = math.atan2(0.5, 2.0)
    for b0, s in ((corner_b, corner_strength), (window_b, window_strength)):
        i = int(np.argmin(np.abs(BEAR - b0)))
        val[i] = s
    fr = (col, val, lev, floor)
    walls = [_wall(2.0, -1.0, 2.0, 1.5), _wall(0.0, 1.5, 2.0, 1.5)]
    return scan, fr, walls


def _goes_on(scan, fr, walls, x, y, params=FusedParams()):
    row, col = polar_pixels([math.hypot(x, y)], [math.atan2(y, x)], scan)
    return _wall_goes_on(scan, float(row[0]), float(col[0]), walls, params, fr, _first_return_points(scan, fr))


def test_a_window_recess_inside_a_straight_wall_is_rejected_and_the_corner_kept():
    scan, fr, walls = _scene()
    assert _goes_on(scan, fr, walls, 2.0, 0.5)          # the corner's echo lies farther along A
    assert not _goes_on(scan, fr, walls, 2.0, 1.5)      # the corner ends both walls


def test_the_fading_end_of_a_wall_is_rejected_when_the_wall_goes_on_beyond_it():
    scan, fr, walls = _scene()
    # a point on A at y = -0.3 (the other side of the foot): A's returns go on to y = -1 but the
    # wall there is only as strong as itself; a 50-strong arc end has them at the same strength
    i = int(np.argmin(np.abs(BEAR - (2 * math.pi + math.atan2(-0.3, 2.0)))))
    fr[1][i] = 50.0
    assert _goes_on(scan, fr, walls, 2.0, -0.3)
    # but at A's own far end (y = -1, nothing beyond) it is kept: the rule needs a wall beyond
    assert not _goes_on(scan, fr, walls, 2.0, -0.98)


def test_a_weaker_ghost_on_the_walls_line_beyond_the_corner_does_not_veto_it():
    scan, fr, walls = _scene(ghost_strength=40.0)      # 30 above the floor against the corner's 90
    assert not _goes_on(scan, fr, walls, 2.0, 1.5)
    scan, fr, walls = _scene(ghost_strength=100.0)     # as strong as the corner: the wall goes on
    assert _goes_on(scan, fr, walls, 2.0, 1.5)
    assert not _goes_on(scan, fr, walls, 2.0, 1.5, replace(FusedParams(), beyond_ratio=1.5))


def test_a_lone_beyond_return_needs_a_neighbouring_beam_to_confirm_it():
    scan, fr, walls = _scene()
    col = fr[0]
    # keep only one beam of A beyond the window (the corner's own beam): one speckle spike
    wb, cb = math.atan2(0.5, 2.0), math.atan2(1.5, 2.0)
    for i, b in enumerate(BEAR):
        if wb + math.radians(3) < b < cb - math.radians(0.5) or cb + math.radians(0.5) < b < math.pi / 2:
            col[i] = -1
    assert not _goes_on(scan, fr, walls, 2.0, 0.5)


@pytest.fixture(scope="module")
def one_scan(rough_campaign):
    return rough_campaign


def test_fused_default_drops_wall_detections_and_keeps_the_corners(one_scan):
    from sonarkit.eval.segment import load_dataset
    from sonarkit.segment.classify import classify
    from sonarkit.segment.methods import fused_detect

    items = load_dataset(one_scan.parent)
    off = replace(FusedParams(), beyond_ratio=0.0)
    removed_unc = lost = 0
    for it in items[:24]:
        a = fused_detect(it.scan, off)
        b = fused_detect(it.scan)
        pairs = {(round(r, 6), round(c, 6)) for r, c in zip(a.row, a.col)}
        assert {(round(r, 6), round(c, 6)) for r, c in zip(b.row, b.col)} <= pairs
        ra = classify(a, it.masks, it.scan.bearings, it.scan.bin_length)
        rb = classify(b, it.masks, it.scan.bearings, it.scan.bin_length)
        removed_unc += ra.uncertain - rb.uncertain
        lost += ra.correct - rb.correct
    assert removed_unc >= 3       # window recesses on the rough walls go
    assert lost == 0              # no corner with them
