import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sonarkit.core import Beam, PolarImage, PoseTrack, SensorSettings, bin_ranges
from sonarkit.msis.corners import (CornerParams, corner_candidates, corner_candidates_oracle, detect_corners)
from sonarkit.msis.motion import compensate
from sonarkit.msis.scans import ScanAssembler, ScanParams, assemble_scans, repair_times
from sonarkit.msis.segment import (AverageParams, SegmentParams, average_image, average_ranges, cfar_mask, counts_threshold,
                                   segment_beams)
from sonarkit.msis.walls import WallParams, extract_walls, wall_corners

R = bin_ranges(100, 10.0)


def beams_at(bearings_deg, t0=0.0, dt=0.1):
    return [Beam(math.radians(b), np.zeros(100, np.uint8), R, time=t0 + i * dt) for i, b in enumerate(bearings_deg)]


# ---------------------------------------------------------------- scan assembly
def test_full_turns_detected_wherever_the_stream_starts():
    bs = (np.arange(0, 3 * 360, 1.8) + 77.0) % 360 - 180   # wrapped to [-180, 180)
    scans = list(assemble_scans(beams_at(bs)))
    assert [s.n_beams for s in scans] == [200, 200, 200]
    assert all(s.metadata["kind"] == "full" for s in scans)


def test_anticlockwise_rotation_and_dropped_beams():
    bs = -np.arange(0, 2 * 360, 0.9)
    keep = np.ones(len(bs), bool)
    keep[[10, 11, 12, 500, 501]] = False                     # dropped beams
    scans = list(assemble_scans(beams_at(bs[keep])))
    assert len(scans) == 2
    assert sum(s.n_beams for s in scans) == keep.sum()
    span = np.ptp(np.unwrap(scans[0].bearings))
    assert 355 < math.degrees(span) < 360


def test_back_and_forth_sector_one_sweep_a_scan():
    up = np.arange(135, 225.01, 3.6)
    bs = np.r_[up, up[::-1][1:], up[1:], up[::-1][1:]]
    scans = list(assemble_scans(beams_at(bs)))
    assert len(scans) == 4
    for s in scans:
        assert s.metadata["kind"] == "sector"
        d = np.diff(np.rad2deg(s.bearings))
        assert (d > 0).all() or (d < 0).all()               # one direction a sweep
    assert sum(s.n_beams for s in scans) == len(bs)


def test_repeated_beam_at_the_turn_stays_in_its_sweep():
    up = list(np.arange(0, 40.6, 4.5))                  # 0 .. 40.5
    down = [36.0, 36.0, 31.5, 27.0, 22.5, 18.0, 13.5, 9.0, 4.5, 0.0]
    bs = up + [40.5] + down + up[1:]
    scans = list(assemble_scans(beams_at(bs)))
    first = np.rad2deg(scans[0].bearings)
    assert len(first) == 11 and list(np.round(first[-2:], 6)) == [40.5, 40.5]
    second = np.rad2deg(scans[1].bearings)
    assert second[0] == pytest.approx(36.0) and list(np.round(second[:2], 6)) == [36.0, 36.0]
    assert sum(s.n_beams for s in scans) == len(bs)


def test_one_way_sector_with_fly_back():
    sweep = list(np.arange(-40, 40.1, 2.0))
    bs = sweep * 3
    scans = list(assemble_scans(beams_at(bs)))
    assert len(scans) == 3 and all(s.n_beams == len(sweep) for s in scans)
    assert all(np.all(np.diff(np.rad2deg(s.bearings)) > 0) for s in scans)
    # and with the start drifting by a degree each sweep
    bs = [b + d for d in (0.0, 1.0, 2.0) for b in sweep]
    scans = list(assemble_scans(beams_at(bs)))
    assert [s.n_beams for s in scans] == [len(sweep)] * 3


def test_partial_first_sweep_is_dropped_unless_kept():
    up = list(np.arange(-45, 45.1, 3.0))
    bs = up[15:] + up[::-1][1:] + up[1:] + up[::-1][1:]      # starts mid-sector
    scans = list(assemble_scans(beams_at(bs)))
    assert [s.n_beams for s in scans] == [len(up) - 1, len(up) - 1, len(up) - 1]
    kept = list(assemble_scans(beams_at(bs), ScanParams(keep_partial=True)))
    assert [s.n_beams for s in kept][0] == len(up[15:])


def test_stream_without_clock_gets_one_running_clock():
    bs = beams_at(np.arange(0, 2 * 360, 1.8))
    for b in bs:
        b.time = float("nan")
    scans = list(assemble_scans(bs, ScanParams(beam_period_s=0.1)))
    assert len(scans) == 2 and all(s.metadata["times_synthetic"] for s in scans)
    assert scans[1].times[0] == pytest.approx(20.0) and scans[0].times[0] == 0.0


def test_repeated_bearings_do_not_reverse_and_can_be_dropped():
    bs = list(np.arange(0, 360, 1.8))
    bs = bs[:50] + [bs[49]] * 3 + bs[50:] + list(np.arange(0, 360, 1.8))
    scans = list(assemble_scans(beams_at(bs), ScanParams(drop_repeats=True)))
    assert len(scans) == 2 and scans[0].n_beams == 200


def test_online_assembler_matches_batch():
    bs = np.arange(0, 2 * 360 + 30, 0.9)
    asm = ScanAssembler()
    online = []
    for b in beams_at(bs):
        online.extend(asm.push(b))
    online.extend(asm.flush())
    batch = list(assemble_scans(beams_at(bs)))
    assert [s.n_beams for s in online] == [s.n_beams for s in batch] == [400, 400]
    for a, b in zip(online, batch):
        np.testing.assert_array_equal(a.bearings, b.bearings)
        np.testing.assert_array_equal(a.times, b.times)


def test_time_repair():
    t, n = repair_times(np.array([np.nan, 1.0, np.nan, 3.0, 2.5, np.nan]), 0.1)
    np.testing.assert_allclose(t, [0.9, 1.0, 2.0, 3.0, 3.1, 3.2])
    assert n == 4
    assert np.all(np.diff(t) >= 0)


# ---------------------------------------------------------------- segmentation
FIXED = SegmentParams(level="fixed", auto_blanking=False)     # the document's 13 / 22 dB and 2 m blanking


def scan_with(values, db_per_count=80 / 255):
    img = np.asarray(values, dtype=np.uint8)
    st_ = SensorSettings(db_per_count=db_per_count)
    return PolarImage(img, np.deg2rad(np.arange(len(img)) * 1.8), bin_ranges(img.shape[1], 10.0),
                      np.arange(len(img)) * 0.1, settings=st_)


def test_threshold_units_db_to_counts():
    assert counts_threshold(22.0, 80 / 255) == pytest.approx(70.125)
    img = np.zeros((3, 100), np.uint8)
    img[0, 50] = 71        # 22.3 dB: kept
    img[1, 50] = 70        # 21.96 dB: below 22 dB
    img[2, 10] = 250       # strong, but inside the 2 m blanking (bin 10 = 1.05 m)
    ret = segment_beams(scan_with(img), FIXED)
    assert list(ret.beam) == [0] and list(ret.bin) == [50]
    # the same counts with another instrument scale (0.5 dB/count): 71 counts = 35.5 dB, 70 = 35 dB
    ret2 = segment_beams(scan_with(img, 0.5), FIXED)
    assert list(ret2.beam) == [0, 1]


def test_maximum_per_beam_and_local_maxima():
    img = np.zeros((1, 100), np.uint8)
    img[0, 30], img[0, 60], img[0, 61], img[0, 90] = 120, 200, 150, 90
    assert list(segment_beams(scan_with(img)).bin) == [60]
    lm = segment_beams(scan_with(img), SegmentParams(method="local_maxima", max_returns=3))
    assert list(lm.bin) == [30, 60, 90]


def test_cfar_adapts_to_background():
    rng = np.random.default_rng(1)
    img = np.clip(rng.normal(90, 3, (2, 400)), 0, 255).astype(np.uint8)   # ~28 dB clutter: above 22 dB
    img[0, 300] = 160
    fixed = segment_beams(scan_with(img), FIXED)
    assert len(fixed) == 2                       # the fixed threshold takes clutter on the empty beam
    cf = segment_beams(scan_with(img), SegmentParams(method="cfar", level="fixed"))
    assert list(cf.beam) == [0] and list(cf.bin) == [300]
    assert cfar_mask(scan_with(img), FIXED).sum() < 5
    # the noise levels see the clutter as the floor: only the echo on beam 0 stands out
    nl = segment_beams(scan_with(img))
    assert list(nl.beam) == [0] and list(nl.bin) == [300]


def test_gated_average_keeps_jumps():
    r = np.array([5.0, 5.1, 5.0, 8.0, 8.1, 8.0])
    a = average_ranges(r, AverageParams(range_window=3, gate_m=0.3))
    assert a[2] == pytest.approx(5.05) and a[3] == pytest.approx(8.05)


# ---------------------------------------------------------------- motion compensation
def test_compensation_undoes_translation():
    # a static wall 5 m north; the vehicle moves north 1 m during the scan, yaw 0
    n = 50
    t = np.linspace(0, 10, n)
    track = PoseTrack(t, np.c_[t / 10, np.zeros((n, 4)), np.zeros(n)])
    ranges = 5.0 - t / 10                       # the wall gets closer
    bearings = np.zeros(n)
    x, y = compensate(ranges, bearings, t, track.at(t), track.at(t[0]))
    np.testing.assert_allclose(x, 5.0)
    x0, _ = compensate(ranges, bearings, t, None, None)
    assert np.ptp(x0) == pytest.approx(1.0, abs=0.05)


def test_compensation_undoes_rotation():
    n = 40
    t = np.linspace(0, 10, n)
    yaw = np.deg2rad(np.linspace(0, 20, n))
    track = PoseTrack(t, np.c_[np.zeros((n, 5)), yaw])
    # a point fixed at world (4, 0) seen from a turning vehicle: its bearing drifts by -yaw
    bearings = -yaw
    x, y = compensate(np.full(n, 4.0), bearings, t, track.at(t), track.at(t[-1]))
    np.testing.assert_allclose(np.hypot(x, y), 4.0)
    np.testing.assert_allclose(np.arctan2(y, x), -yaw[-1], atol=1e-9)


# ---------------------------------------------------------------- corners
def square_points(noise=0.0, step_deg=0.9, seed=0, W=8.0, H=6.0, sx=3.0, sy=2.5):
    rng = np.random.default_rng(seed)
    b = np.deg2rad(np.arange(0, 360, step_deg))
    c, s = np.cos(b), np.sin(b)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (W - sx) / c, np.where(c < 0, -sx / c, np.inf))
        ty = np.where(s > 0, (H - sy) / s, np.where(s < 0, -sy / s, np.inf))
    r = np.minimum(tx, ty) + rng.normal(0, noise, len(b))
    return r * c, r * s


def test_corners_of_a_rectangle_found_with_right_angle():
    x, y = square_points()
    cs = detect_corners(x, y, CornerParams(closed=True))
    assert len(cs) == 4
    for tx, ty in [(0.0, 0.0), (0.0, 6.0), (8.0, 0.0), (8.0, 6.0)]:
        assert min(math.hypot(c.x + 3.0 - tx, c.y + 2.5 - ty) for c in cs) < 0.15
    for c in cs:
        assert math.degrees(c.angle) == pytest.approx(90.0, abs=2.0)
        assert c.cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(c.cov) > 0)


def test_straight_wall_has_no_corner_and_band_is_inclusive():
    t = np.linspace(0, 5, 60)
    assert len(corner_candidates(t, np.full_like(t, 3.0), CornerParams())) == 0
    # a 120 degree vertex: exactly on the band edge
    a = math.radians(120)
    pts = [(-m * 0.1, 0.0) for m in range(6, 0, -1)] + [(0.0, 0.0)] + \
          [(m * 0.1 * math.cos(math.pi - a), m * 0.1 * math.sin(math.pi - a)) for m in range(1, 7)]
    pts = np.array(pts)
    assert list(corner_candidates(pts[:, 0], pts[:, 1], CornerParams())) == [6]
    assert corner_candidates_oracle(pts) == [6]
    assert list(corner_candidates(pts[:, 0], pts[:, 1], CornerParams(angle_max_deg=119.0))) == []


def test_distance_test_rejects_wide_windows():
    x, y = square_points()
    assert len(corner_candidates(x, y, CornerParams(closed=True, max_span_m=0.2))) == 0


@settings(max_examples=150, deadline=None)
@given(n=st.integers(0, 80), window=st.sampled_from([3, 5, 7, 13, 21]), span=st.floats(0.1, 5.0),
       amin=st.floats(30, 100), width=st.floats(0, 80), arm=st.floats(0, 0.5), closed=st.booleans(),
       seed=st.integers(0, 2**31 - 1), kind=st.sampled_from(["random", "walk", "square"]),
       min_pair=st.integers(1, 4))
def test_numba_window_equals_the_plain_python_oracle(n, window, span, amin, width, arm, closed, seed, kind,
                                                     min_pair):
    rng = np.random.default_rng(seed)
    if kind == "random":
        pts = rng.uniform(-3, 3, (n, 2))
    elif kind == "walk":
        pts = np.cumsum(rng.normal(0, 0.1, (n, 2)), axis=0)
    else:
        x, y = square_points(noise=0.03, step_deg=360 / max(n, 1), seed=seed)
        pts = np.c_[x, y]
    p = CornerParams(window=window, max_span_m=span, angle_min_deg=amin, angle_max_deg=amin + width,
                     min_arm_m=arm, closed=closed, min_pair=min_pair)
    fast = list(corner_candidates(pts[:, 0], pts[:, 1], p)) if len(pts) else []
    slow = corner_candidates_oracle(pts, window, span, amin, amin + width, arm, closed, min_pair) if len(pts) else []
    assert fast == slow


def test_window_must_be_odd():
    with pytest.raises(ValueError):
        corner_candidates(np.zeros(20), np.zeros(20), CornerParams(window=12))


# ---------------------------------------------------------------- walls
def test_walls_and_their_corners_on_a_noisy_rectangle():
    x, y = square_points(noise=0.03, seed=3)
    walls = extract_walls(x, y, WallParams())
    assert len(walls) == 4
    # the 6 m and 8 m walls, each short of its corners by less than the points' spacing and noise
    lengths = sorted(w.length for w in walls)
    assert 5.4 <= lengths[0] <= lengths[1] <= 6.1 and 7.6 <= lengths[2] <= lengths[3] <= 8.1
    cs = wall_corners(walls)
    got = sorted((round(c.x + 3.0), round(c.y + 2.5)) for c in cs)
    assert got == [(0, 0), (0, 6), (8, 0), (8, 6)]
    for c in cs:
        assert math.degrees(c.angle) == pytest.approx(90.0, abs=3.0)


def test_db_offset_shifts_the_threshold():
    img = np.zeros((2, 100), np.uint8)
    img[0, 50] = 40
    img[1, 50] = 30
    st_ = SensorSettings(db_per_count=0.3, db_offset=10.0)      # 40 -> 22 dB, 30 -> 19 dB
    scan = PolarImage(img, np.zeros(2), bin_ranges(100, 10.0), np.arange(2.0), settings=st_)
    assert list(segment_beams(scan, FIXED).beam) == [0]
    assert scan.to_db()[0, 50] == pytest.approx(22.0)


def test_threshold_above_the_type_range_keeps_nothing():
    img = np.full((3, 100), 255, np.uint8)
    scan = scan_with(img)
    assert len(segment_beams(scan, SegmentParams(object_db=90.0, level="fixed"))) == 0
    assert len(segment_beams(scan, SegmentParams(object_db=80.0, level="fixed"))) == 3


def test_auto_blanking_ends_where_the_ringing_ends():
    from sonarkit.msis.segment import ringing_end, scan_blanking

    rng = np.random.default_rng(3)
    ranges = bin_ranges(600, 10.0)
    img = rng.exponential(8.0, (200, 600))                       # noise of a few counts
    ring = ranges < 0.8                                          # ringing in every beam to 0.8 m
    img[:, ring] += 120.0 * (1.0 - ranges[ring] / 0.8)[None, :] + 30.0
    img[40:60, 300] = 200.0                                       # a wall echo at 5 m on some beams
    scan = PolarImage(np.clip(img, 0, 255).astype(np.uint8), np.deg2rad(np.arange(200) * 1.8), ranges,
                      np.arange(200) * 0.1, settings=SensorSettings(db_per_count=80 / 255))
    b = ringing_end(scan)
    assert 0.8 <= b <= 0.95                                      # the ringing, plus three bins
    assert scan_blanking(scan, SegmentParams(auto_blanking=False)) == pytest.approx(2.0, abs=0.01)
    # a wall at 1.5 m, inside the document's 2 m blanking, is kept with the ringing's blanking
    img2 = np.array(scan.intensities)
    img2[100:110, 90] = 250                                      # bin 90 = 1.51 m
    s2 = PolarImage(img2, scan.bearings, ranges, scan.times, settings=scan.settings)
    got = segment_beams(s2)
    assert set(range(100, 110)) <= set(got.beam[got.bin == 90].tolist())
    assert not (segment_beams(s2, FIXED).bin == 90).any()


def test_surface_ring_found_and_masked_but_not_a_wall_seen_square_on():
    from sonarkit.msis.segment import Returns, ring_ranges

    n = 400
    bear = np.deg2rad(np.arange(n) * 0.9)
    rng = np.random.default_rng(1)
    # a ring: one range (2.1 m) with speckle, in 150 consecutive beams
    r_ring = 2.1 + rng.normal(0, 0.04, 150)
    ring = Returns(beam=np.arange(150), bin=np.zeros(150, int), range=r_ring, bearing=bear[:150],
                   intensity=np.full(150, 90), time=np.arange(150.0))
    bands = ring_ranges(ring, 0.017)
    assert len(bands) == 1 and bands[0][0] < 2.1 < bands[0][1]
    # four walls 2.1 m away seen square on from the middle of a square tank: each a smile d / cos
    beams, ranges = [], []
    for k in range(4):
        phi = np.deg2rad(np.arange(-22, 23) * 0.9)
        beams.append((k * 100 + np.arange(-22, 23)) % n)
        ranges.append(2.1 / np.cos(phi) + rng.normal(0, 0.005, len(phi)))
    b_ = np.concatenate(beams)
    walls = Returns(beam=b_, bin=np.zeros(len(b_), int), range=np.concatenate(ranges), bearing=bear[b_],
                    intensity=np.full(len(b_), 90), time=b_.astype(float))
    assert ring_ranges(walls, 0.017) == []


@pytest.mark.parametrize("method", ["window", "walls"])
def test_corner_covariance_matches_the_scatter(method):
    """Monte Carlo: the reported covariance of a corner agrees with the scatter of its estimate."""
    rng = np.random.default_rng(4)
    est, covs = [], []
    sigma = 0.03
    for trial in range(150):
        x, y = square_points(noise=0.0, step_deg=0.9, seed=trial)
        r = np.hypot(x, y) + rng.normal(0, sigma, len(x))
        b = np.arctan2(y, x)
        x, y = r * np.cos(b), r * np.sin(b)
        if method == "window":
            cs = detect_corners(x, y, CornerParams(closed=True, min_pair=3, sigma_floor_m=0.0))
        else:
            wp = WallParams(seed=trial, sigma_floor_m=0.0)
            cs = wall_corners(extract_walls(x, y, wp), wp)
        near = [c for c in cs if math.hypot(c.x - 5.0, c.y - 3.5) < 0.3]      # the corner at (8, 6)
        if near:
            est.append((near[0].x, near[0].y))
            covs.append(near[0].cov)
    est = np.array(est)
    assert len(est) > 100
    emp = np.trace(np.cov(est.T))
    rep = np.mean([np.trace(c) for c in covs])
    assert 0.4 < emp / rep < 2.5, (emp, rep)


def test_glitch_reversal_in_a_rotating_stream_returns_to_full_scans():
    bs = list(np.arange(0, 3 * 360, 0.9))
    bs = bs[:150] + [bs[149] - 0.9, bs[149] - 1.8] + bs[150:]     # two steps back, once
    scans = list(assemble_scans(beams_at(bs)))
    kinds = [s.metadata["kind"] for s in scans]
    assert kinds.count("full") >= 2
    assert all(s.n_beams >= 399 for s in scans if s.metadata["kind"] == "full")


def test_fly_back_after_a_back_step_loses_no_beam():
    sweep = list(np.arange(-40, 40.1, 2.0))
    one = sweep[:20] + [sweep[19] - 1.0] + sweep[20:]              # a small step back mid-sweep
    bs = one + sweep + sweep
    scans = list(assemble_scans(beams_at(bs)))
    assert [s.n_beams for s in scans] == [len(one), len(sweep), len(sweep)]


def test_leading_missing_times_are_repaired_from_the_real_clock():
    bs = beams_at(np.arange(0, 2 * 360, 1.8), t0=1000.0)
    for b in bs[:3]:
        b.time = float("nan")
    scans = list(assemble_scans(bs, ScanParams(beam_period_s=0.1)))
    assert not scans[0].metadata["times_synthetic"]
    np.testing.assert_allclose(scans[0].times[:4], [1000.0, 1000.1, 1000.2, 1000.3])


# ---------------------------------------------------------------- walls that stop short of their corner
def _two_walls(stop_m, length_m, seed=0, corner=(6.0, 2.0), spacing=0.1, noise=0.01):
    """Points on two walls meeting at a right angle at ``corner`` (sensor at the origin, inside
    the corner's wedge), each wall's points ending ``stop_m`` before the corner."""
    rng = np.random.default_rng(seed)
    cx, cy = corner
    t = np.arange(stop_m, stop_m + length_m, spacing)
    ax, ay = cx - t, np.full_like(t, cy)                    # wall A runs from the corner towards -x
    bx, by = np.full_like(t, cx), cy - t                    # wall B runs from the corner towards -y
    x = np.concatenate([ax, bx]) + rng.normal(0, noise, 2 * len(t))
    y = np.concatenate([ay, by]) + rng.normal(0, noise, 2 * len(t))
    return x, y


def _corner_echo(corner=(6.0, 2.0), n=5, beam_deg=3.0):
    """A dihedral echo: an arc at the corner's range across the beam width."""
    r = math.hypot(*corner)
    b = math.atan2(corner[1], corner[0]) + np.deg2rad(np.linspace(-beam_deg / 2, beam_deg / 2, n))
    return r * np.cos(b), r * np.sin(b)


def test_wall_extension_rules_on_a_corner_whose_walls_stop_3m_short():
    x, y = _two_walls(stop_m=3.0, length_m=1.2)
    walls = extract_walls(x, y)
    assert len(walls) == 2
    # today's joining rule alone: the walls end 3 m from their meeting point, beyond 1.2 m + 10 cm/m
    assert wall_corners(walls, WallParams(extend=False), points=(x, y)) == []
    # short walls, no echo: 4 m of extension on 1.2 m walls (more than three times their length)
    # is not supported; 3 m on them (2.5 times) is, and so is 3 m on 2 m walls
    assert len(wall_corners(extract_walls(*_two_walls(stop_m=3.0, length_m=2.0)), WallParams())) == 1
    assert len(wall_corners(walls, WallParams(), points=(x, y))) == 1
    x4, y4 = _two_walls(stop_m=4.0, length_m=1.2)
    st_ = {}
    assert wall_corners(extract_walls(x4, y4), WallParams(), points=(x4, y4), stats=st_) == []
    assert st_["rejected_evidence"] == 1
    # at the ratio of before (2), the 3 m on 1.2 m walls was not supported either
    assert wall_corners(walls, WallParams(extend_ratio=2.0), points=(x, y)) == []
    # the corner's own echo near the meeting point supports it; the position is the corner's
    ex, ey = _corner_echo()
    px, py = np.concatenate([x, ex]), np.concatenate([y, ey])
    inten = np.concatenate([np.full(len(x), 80.0), np.full(len(ex), 200.0)])
    cs = wall_corners(walls, WallParams(), points=(px, py, inten))
    assert len(cs) == 1 and cs[0].rule == "extended_echo"
    assert math.hypot(cs[0].x - 6.0, cs[0].y - 2.0) < 0.1
    assert cs[0].extension_m == pytest.approx(3.0, abs=0.15)
    # long straight walls: 3 m beside 6 m of wall is a short extrapolation
    xl, yl = _two_walls(stop_m=3.0, length_m=6.0)
    wl = extract_walls(xl, yl)
    cl = wall_corners(wl, WallParams(), points=(xl, yl))
    assert len(cl) == 1 and cl[0].rule == "extended_length"
    assert math.hypot(cl[0].x - 6.0, cl[0].y - 2.0) < 0.1
    # the covariance grows with the extension: the same long walls reaching into the corner
    xj, yj = _two_walls(stop_m=0.1, length_m=6.0)
    cj = wall_corners(extract_walls(xj, yj), WallParams(), points=(xj, yj))
    assert len(cj) == 1 and cj[0].rule == "joined"
    assert np.trace(cl[0].cov) > 1.5 * np.trace(cj[0].cov)


def test_the_corner_echo_carries_no_wall_shorter_than_echo_min_length():
    """A 0.7 m segment (a pillar's face, a fragment) extended 2 m to an echo: its direction is too
    loose to carry that far, and it lay behind most false echo corners of our simulator."""
    ex, ey = _corner_echo()

    def echo_corners(length_m, params=WallParams()):
        x, y = _two_walls(stop_m=2.0, length_m=length_m, spacing=0.05)
        walls = extract_walls(x, y, params)
        assert len(walls) == 2 and min(w.length for w in walls) == pytest.approx(length_m, abs=0.1)
        px, py = np.concatenate([x, ex]), np.concatenate([y, ey])
        inten = np.concatenate([np.full(len(x), 80.0), np.full(len(ex), 200.0)])
        return [c for c in wall_corners(walls, params, points=(px, py, inten)) if c.rule == "extended_echo"]

    assert len(echo_corners(0.95)) == 1
    assert echo_corners(0.7) == []
    assert len(echo_corners(0.7, WallParams(echo_min_length_m=0.0))) == 1   # the rule off
    # a short wall that reaches the corner is not carried: with a long one extended to the echo, a corner
    t = np.arange(0.05, 0.75, 0.05)
    t2 = np.arange(2.0, 4.0, 0.05)
    x = np.concatenate([6.0 - t, np.full_like(t2, 6.0)])
    y = np.concatenate([np.full_like(t, 2.0), 2.0 - t2])
    walls = extract_walls(x, y)
    assert len(walls) == 2
    px, py = np.concatenate([x, ex]), np.concatenate([y, ey])
    inten = np.concatenate([np.full(len(x), 80.0), np.full(len(ex), 200.0)])
    cs = wall_corners(walls, WallParams(), points=(px, py, inten))
    assert len(cs) == 1 and cs[0].rule == "extended_echo" and math.hypot(cs[0].x - 6.0, cs[0].y - 2.0) < 0.1


def test_extended_corner_needs_the_sonar_inside_its_wedge_and_a_clear_sight_line():
    xl, yl = _two_walls(stop_m=3.0, length_m=6.0)
    walls = extract_walls(xl, yl)
    # the same two walls seen from outside the corner (shift everything so the sonar is behind wall A)
    sx, sy = xl - 3.0, yl - 5.0         # corner at (3, -3): the sonar at the origin is outside the wedge
    w2 = extract_walls(sx, sy)
    st_ = {}
    assert wall_corners(w2, WallParams(), points=(sx, sy), stats=st_) == []
    assert st_["rejected_wedge"] + st_["rejected_sight"] >= 1
    # a third wall between the sonar and the corner hides it
    t = np.arange(-1.0, 1.0, 0.05)
    bx = 3.0 + 0.3 * t                  # a wall across the sight line to (6, 2)
    by = 1.0 + t
    px, py = np.concatenate([xl, bx]), np.concatenate([yl, by])
    w3 = extract_walls(px, py)
    assert len(w3) == 3
    st_ = {}
    assert all(math.hypot(c.x - 6.0, c.y - 2.0) > 0.5 for c in wall_corners(w3, WallParams(), points=(px, py), stats=st_))
    assert st_["rejected_sight"] >= 1


def test_a_short_face_beside_the_sight_line_does_not_hide_the_corner():
    """A pillar's 0.7 m face near the sonar blocks sight only along its own length: extended by its
    length (as a wall that goes on), it would cross the sight line to the corner and hide it."""
    xl, yl = _two_walls(stop_m=3.0, length_m=6.0)
    t = np.arange(0.0, 0.72, 0.04)
    fx, fy = np.full_like(t, 2.0), 1.0 + t          # x = 2, y 1.0 .. 1.68; the sight line crosses x = 2 at y 0.67
    px, py = np.concatenate([xl, fx]), np.concatenate([yl, fy])
    walls = extract_walls(px, py)
    assert len(walls) == 3 and min(w.length for w in walls) < 1.0

    def at_corner(params):
        return [c for c in wall_corners(walls, params, points=(px, py)) if math.hypot(c.x - 6.0, c.y - 2.0) < 0.1]

    assert len(at_corner(WallParams())) == 1
    assert not at_corner(WallParams(sight_min_length_m=0.0))
    # a face as long as the limit is a wall that goes on, and hides the corner again
    t2 = np.arange(0.0, 1.2, 0.04)
    gx, gy = np.full_like(t2, 2.0), 0.8 + t2         # 1.16 m: y 0.8 .. 1.96, extended: crosses y 0.67
    qx, qy = np.concatenate([xl, gx]), np.concatenate([yl, gy])
    w2 = extract_walls(qx, qy)
    assert len(w2) == 3
    assert not [c for c in wall_corners(w2, WallParams(), points=(qx, qy)) if math.hypot(c.x - 6.0, c.y - 2.0) < 0.1]
    # a near wall seen square on is short but goes on: still extended as an occluder
    from dataclasses import replace as _rep

    from sonarkit.msis.walls import sight_segments

    face = [w for w in walls if w.length < 1.0][0]
    (sx0, sy0, sx1, sy1), = sight_segments([face])
    assert math.hypot(sx1 - sx0, sy1 - sy0) == pytest.approx(face.length)
    (qx0, qy0, qx1, qy1), = sight_segments([_rep(face, square_on=True)])
    r = WallParams().sight_extend_ratio                # extended by that share of its length at both ends
    assert math.hypot(qx1 - qx0, qy1 - qy0) == pytest.approx((1 + 2 * r) * face.length)


def _overshoot_corner(tilt_deg, noise=0.01, seed=1):
    """Wall A on y = 2 from x = 2 to 8.5, running 2.5 m (38 % of its length) past the corner at
    (6, 2) behind wall B (its mirror image in B); wall B from 1 to 4 m off the corner, tilted by
    ``tilt_deg`` from the perpendicular."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 6.5, 0.1)
    ax, ay = 2.0 + t, np.full_like(t, 2.0)
    u = np.arange(1.0, 4.0, 0.1)
    th = math.radians(tilt_deg)
    bx, by = 6.0 + u * math.sin(th), 2.0 - u * math.cos(th)
    x = np.concatenate([ax, bx]) + rng.normal(0, noise, len(t) + len(u))
    y = np.concatenate([ay, by]) + rng.normal(0, noise, len(t) + len(u))
    return x, y


def test_a_mirror_image_past_a_right_angle_corner_is_no_crossing():
    x, y = _overshoot_corner(0.0)
    walls = extract_walls(x, y)
    assert len(walls) == 2
    cs = wall_corners(walls, WallParams(), points=(x, y))
    assert len(cs) == 1 and math.hypot(cs[0].x - 6.0, cs[0].y - 2.0) < 0.1
    st_ = {}
    assert wall_corners(walls, WallParams(overshoot_perp_deg=0.0), points=(x, y), stats=st_) == []
    assert st_["rejected_crossing"] == 1
    # 10 degrees off the perpendicular the mirror image would leave the wall's line: walls that cross
    x2, y2 = _overshoot_corner(10.0)
    w2 = extract_walls(x2, y2)
    assert len(w2) == 2
    st_ = {}
    assert wall_corners(w2, WallParams(), points=(x2, y2), stats=st_) == [] and st_["rejected_crossing"] == 1


def test_noise_levels_keep_the_same_returns_at_minus_and_plus_6_db():
    """The default (noise) levels follow the data: a head gain of -6 or +6 dB (an offset in dB,
    i.e. in SeaNet counts) or an uncalibrated scale keeps the returns; the fixed 22 dB does not."""
    from sonarkit.sim import msis as sim

    env, params, start = sim.random_scenario(5)
    rec = sim.simulate_scans(env, params, 1, np.random.default_rng(5), start_pose=start)
    scan = next(iter(assemble_scans(rec.beams)))
    db = scan.intensities.astype(float) * scan.settings.db_per_count
    got, fixed = {}, {}
    for g in (-6.0, 0.0, 6.0):
        img = np.clip(np.rint((db + g) / scan.settings.db_per_count), 0, 255).astype(np.uint8)
        s = PolarImage(img, scan.bearings, scan.ranges, scan.times, settings=scan.settings)
        r = segment_beams(s)
        got[g] = dict(zip(r.beam.tolist(), r.bin.tolist()))
        fixed[g] = len(segment_beams(s, SegmentParams(level="fixed", object_db=22.0)))
    # an uncalibrated scale (counts = 0.6 x dB-counts + 20): the same returns again
    img = np.clip(np.rint(0.6 * db / scan.settings.db_per_count + 20), 0, 255).astype(np.uint8)
    r = segment_beams(PolarImage(img, scan.bearings, scan.ranges, scan.times, settings=scan.settings))
    got["scaled"] = dict(zip(r.beam.tolist(), r.bin.tolist()))
    base = got[0.0]
    assert len(base) > 0.5 * scan.n_beams
    for k, v in got.items():
        same = sum(1 for b, c in v.items() if abs(base.get(b, -99) - c) <= 1)
        # (at -6 dB the noise floor is clipped at 0 counts, which changes its spread a little)
        assert same >= 0.9 * len(base) and len(v) <= 1.1 * len(base), k
    # the fixed level's count of returns moves with the gain far more than the noise levels' does
    assert fixed[6.0] - fixed[-6.0] > 3 * abs(len(got[6.0]) - len(got[-6.0]))


def test_adjacent_walls_rule_is_a_closed_tank_option():
    # two 2 m walls ending 3 m short of their corner, no echo: with the length rule at 0.75 of a
    # wall's length (the default allows twice), not enough evidence
    x, y = _two_walls(stop_m=3.0, length_m=2.0)
    walls = extract_walls(x, y)
    wp = WallParams(max_range_m=10.0, extend_ratio=0.75)
    assert wall_corners(walls, wp, points=(x, y)) == []
    # neighbours round the sonar with the meeting point in the gap between them: a tank's corner
    cs = wall_corners(walls, WallParams(max_range_m=10.0, extend_ratio=0.75, adjacent=True), points=(x, y))
    assert len(cs) == 1 and cs[0].rule == "extended_adjacent"
    assert math.hypot(cs[0].x - 6.0, cs[0].y - 2.0) < 0.15
    # a third wall showing in that gap (bearings 0..5 degrees, 9 m away, off the corner's sight
    # line at 18 degrees) breaks the adjacency
    t = np.arange(0.0, 1.0, 0.025)
    wx = np.full_like(t, 9.0)
    wy = 0.8 * t
    px, py = np.concatenate([x, wx]), np.concatenate([y, wy])
    w3 = extract_walls(px, py)
    assert len(w3) == 3
    st_ = {}
    got = wall_corners(w3, WallParams(max_range_m=10.0, extend_ratio=0.75, adjacent=True, extend_min_length_m=0.3), points=(px, py),
                       stats=st_)
    assert all(math.hypot(c.x - 6.0, c.y - 2.0) > 0.5 for c in got) and st_["rejected_evidence"] >= 1
    # beyond 85 % of the range the rule does not speak
    assert wall_corners(walls, WallParams(max_range_m=7.0, extend_ratio=0.75, adjacent=True), points=(x, y)) == []


def test_wall_continued_past_its_corner_by_its_mirror_image_still_makes_the_corner():
    # wall B (x = 6) reaches into the corner (6, 2) and, as its multipath image in wall A does,
    # goes on 1.5 m beyond it, behind wall A (y = 2) as seen from the sonar at the origin
    rng = np.random.default_rng(2)
    ta = np.arange(3.0, 6.0, 0.1)
    ax, ay = 6.0 - ta, np.full_like(ta, 2.0)
    tb = np.arange(-1.5, 5.0, 0.1)
    bx, by = np.full_like(tb, 6.0), 2.0 - tb
    x = np.concatenate([ax, bx]) + rng.normal(0, 0.01, len(ta) + len(tb))
    y = np.concatenate([ay, by]) + rng.normal(0, 0.01, len(ta) + len(tb))
    walls = extract_walls(x, y)
    assert len(walls) == 2
    ex, ey = _corner_echo()
    pts = (np.concatenate([x, ex]), np.concatenate([y, ey]),
           np.concatenate([np.full(len(x), 80.0), np.full(len(ex), 200.0)]))
    cs = wall_corners(walls, WallParams(), points=pts)
    assert len(cs) == 1 and math.hypot(cs[0].x - 6.0, cs[0].y - 2.0) < 0.15
    assert math.degrees(cs[0].angle) == pytest.approx(90.0, abs=3.0)
    # the same overshoot on the sonar's side of wall A is no corner (the walls cross there, and
    # the sonar is outside the wedge they would make)
    bx2, by2 = np.full_like(tb, 6.0), 2.0 + tb                   # wall B now runs from y = 3.5 up
    x2 = np.concatenate([ax, bx2]) + rng.normal(0, 0.01, len(ta) + len(tb))
    y2 = np.concatenate([ay, by2]) + rng.normal(0, 0.01, len(ta) + len(tb))
    w2 = extract_walls(x2, y2)
    st_ = {}
    assert wall_corners(w2, WallParams(), points=(x2, y2), stats=st_) == []
    assert st_["rejected_crossing"] + st_["rejected_wedge"] == 1


def _ringing_scan(seed=4, wall_bins=None, wall_excess=40.0):
    """200 beams of speckle with ringing in every beam to 1.2 m (bins 0..71 of 600 over 10 m,
    each beam's ringing level jittered), optionally a wall echo ``wall_excess`` counts over the
    ringing at ``wall_bins`` (beam slice, bin)."""
    rng = np.random.default_rng(seed)
    ranges = bin_ranges(600, 10.0)
    img = rng.exponential(8.0, (200, 600))
    ring = ranges < 1.2
    img[:, ring] += (150.0 * (1.0 - ranges[ring] / 1.2))[None, :] + 30.0 + rng.normal(0, 3.0, (200, 1))
    if wall_bins is not None:
        rows, col = wall_bins
        img[rows, col - 1:col + 2] += wall_excess
    img = average_image(np.clip(img, 0, 255).astype(np.uint8), AverageParams(bins=5))   # as the pipeline
    return PolarImage(img, np.deg2rad(np.arange(200) * 1.8), ranges, np.arange(200) * 0.1,
                      settings=SensorSettings(db_per_count=80 / 255))


def test_dering_finds_a_wall_inside_the_ringing_and_nothing_in_ringing_alone():
    from sonarkit.msis.segment import dering, scan_levels

    p = SegmentParams(link_k=0.0)       # dering alone (linking is tested in test_msis_link.py)
    # ringing alone: the blanking ends with it, and looking inside it finds (almost) nothing
    scan = _ringing_scan()
    lv = scan_levels(scan, p)
    assert lv[1] >= 1.2
    s2, lv2 = dering(scan, lv, p)
    assert lv2[1] == pytest.approx(p.min_blanking_m)
    r = segment_beams(s2, p, lv2)
    # (a lower blanking alone would pick the ringing in all 200 beams)
    assert np.count_nonzero(r.range < 1.2) <= 10
    # with the default linking, a speck's neighbours at most (12 of 200 beams)
    assert np.count_nonzero(segment_beams(s2, SegmentParams(), lv2).range < 1.2) <= 15
    # a wall 0.6 m away (bin 36) on 20 beams, 60 counts over the ringing: hidden by the blanking,
    # found by looking inside the ringing; gone again when dering is off
    scan = _ringing_scan(wall_bins=(slice(90, 110), 36), wall_excess=60.0)
    lv = scan_levels(scan, p)
    hidden = segment_beams(scan, p, lv)
    assert not np.any(hidden.range < 1.0)
    s2, lv2 = dering(scan, lv, p)
    got = segment_beams(s2, p, lv2)
    near = got.beam[np.abs(got.bin - 36) <= 1]
    assert set(range(90, 110)) <= set(near.tolist())
    off = SegmentParams(dering=False)
    assert dering(scan, lv, off)[0] is scan
    # fixed levels (document A) and narrow sectors leave the scan alone
    assert dering(scan, lv, SegmentParams(level="fixed"))[0] is scan
    few = PolarImage(scan.intensities[:20], scan.bearings[:20], scan.ranges, scan.times[:20], settings=scan.settings)
    assert dering(few, scan_levels(few, p), p)[0] is few


def test_ring_mask_spares_a_wall_seen_square_on_at_the_rings_range():
    from sonarkit.msis.segment import Returns, mask_rings, ring_spared_beams

    n = 400
    bear = np.deg2rad(np.arange(n) * 0.9)
    rng = np.random.default_rng(2)
    # the ring at 3.4 m in scattered beams 0..399 (every third), a wall's smile centred on beam
    # 200 at 3.39 m over 40 consecutive beams
    rb = np.arange(0, n, 3)
    rb = rb[np.abs(rb - 200) > 25]
    rr = 3.4 + rng.normal(0, 0.03, len(rb))
    wb = np.arange(180, 220)
    wr = 3.39 / np.cos(np.deg2rad((wb - 200) * 0.9)) + rng.normal(0, 0.004, len(wb))
    b_ = np.concatenate([rb, wb])
    r_ = np.concatenate([rr, wr])
    o = np.argsort(b_)
    ret = Returns(beam=b_[o], bin=np.zeros(len(b_), int), range=r_[o], bearing=bear[b_[o]],
                  intensity=np.full(len(b_), 90), time=b_[o].astype(float))
    rings = [(3.3, 3.5)]
    spare = ring_spared_beams(ret, rings, n)
    assert spare[185:216].all()                        # the smile's beams inside the band
    assert not spare[rb].any()                         # the ring's own beams are masked
    img = np.full((n, 600), 50, np.uint8)
    scan = PolarImage(img, bear, bin_ranges(600, 10.0), np.arange(n) * 0.1)
    m = mask_rings(scan, rings, spare).intensities
    band = (scan.ranges >= 3.3) & (scan.ranges <= 3.5)
    assert (m[200, band] == 50).all() and (m[0, band] == 0).all()
    assert (mask_rings(scan, rings).intensities[200, band] == 0).all()     # no spares: every beam


def test_square_on_near_wall_gives_its_corners_from_the_bearing():
    from sonarkit.msis.walls import square_on_walls

    rng = np.random.default_rng(7)
    # a smooth wall 0.9 m away along x = -0.9, seen only over bearings 173-187 degrees (inside the
    # ringing: 0.22 m of arc), brightest square on; a long wall along y = 4.2 from x = -0.2 to 2.5
    ph = np.deg2rad(np.arange(173.0, 187.01, 0.9))
    rn = 0.9 / np.abs(np.cos(ph)) + rng.normal(0, 0.003, len(ph))
    nx_, ny_ = rn * np.cos(ph), rn * np.sin(ph)
    ni = 120.0 - 3.0 * np.abs(np.rad2deg(ph) - 180.0)
    t = np.arange(-0.2, 2.5, 0.05)
    fx, fy = t, np.full_like(t, 4.2) + rng.normal(0, 0.005, len(t))
    x, y = np.concatenate([nx_, fx]), np.concatenate([ny_, fy])
    inten = np.concatenate([ni, np.full(len(t), 80.0)])
    walls = extract_walls(fx, fy)
    assert len(walls) == 1
    sq = square_on_walls(x, y, inten, walls, max_range_m=1.2)
    assert len(sq) == 1 and sq[0].square_on
    assert sq[0].offset == pytest.approx(0.9, abs=0.01)
    assert abs(sq[0].normal[0]) == pytest.approx(1.0, abs=1e-3)      # normal along the x axis
    # the corner 4.2 m along the near wall, from a 0.22 m arc: within 10 cm
    wp = WallParams(max_range_m=10.0)
    cs = wall_corners(walls + sq, wp, points=(x, y, inten))
    assert len(cs) == 1 and math.hypot(cs[0].x + 0.9, cs[0].y - 4.2) < 0.1
    # the same arc as an ordinary wall is no wall at all (too short), so no corner
    assert wall_corners(walls + extract_walls(nx_, ny_), wp, points=(x, y, inten)) == []
    # the arc's points already on a wall, or an arc of under 12 degrees, make no square-on wall
    assert square_on_walls(x, y, inten, walls + sq, max_range_m=1.2) == []
    short = np.abs(np.rad2deg(ph) - 180.0) <= 5.0
    assert square_on_walls(nx_[short], ny_[short], ni[short], [], max_range_m=1.2) == []


def test_echo_off_walls_places_the_corner_by_its_echo_not_a_walls_last_returns():
    # wall B (towards -y) stops 3 m short of the corner at (6, 2); wall A (towards -x) reaches to
    # 0.3 m of it with bright last returns; the corner's own echo is a faint arc at the corner
    x, y = _two_walls(stop_m=3.0, length_m=2.0)
    n = len(x) // 2
    ta = np.arange(0.3, 3.0, 0.05)                               # wall A's part near the corner
    ax, ay = 6.0 - ta, np.full_like(ta, 2.0)
    ex, ey = _corner_echo()
    px = np.concatenate([x[:n], ax, x[n:], ex])
    py = np.concatenate([y[:n], ay, y[n:], ey])
    inten = np.concatenate([np.full(n, 80.0), np.where(ta < 0.6, 250.0, 80.0), np.full(len(x) - n, 80.0),
                            np.full(len(ex), 150.0)])
    walls = extract_walls(px, py)
    assert len(walls) == 2
    err = {}
    for off in (False, True):
        cs = wall_corners(walls, WallParams(echo_fuse=True, echo_off_walls=off), points=(px, py, inten))
        assert len(cs) == 1 and cs[0].rule == "extended_echo"
        err[off] = math.hypot(cs[0].x - 6.0, cs[0].y - 2.0)
    assert err[True] < 0.08 and err[False] > err[True] + 0.03
    # the default places it where the two straight walls' lines meet, the echo only accepting it
    cs = wall_corners(walls, WallParams(), points=(px, py, inten))
    assert len(cs) == 1 and cs[0].rule == "extended_echo"
    assert math.hypot(cs[0].x - 6.0, cs[0].y - 2.0) < 0.03


def test_dering_compiled_uint8_pass_is_the_general_one():
    from sonarkit.msis.segment import dering, scan_levels

    p = SegmentParams()
    scan = _ringing_scan(seed=9, wall_bins=(slice(40, 70), 30), wall_excess=70.0)
    lv = scan_levels(scan, p)
    fast, lv_fast = dering(scan, lv, p)                                # uint8: the compiled pass
    wide = PolarImage(scan.intensities.astype(np.int16), scan.bearings, scan.ranges, scan.times,
                      settings=scan.settings)
    slow, lv_slow = dering(wide, scan_levels(wide, p), p)               # int16: numpy's partition
    assert lv_fast[1] == lv_slow[1] and fast.intensities.dtype == np.uint8
    d = np.abs(fast.intensities.astype(int) - np.clip(slow.intensities.astype(int), 0, 255))   # uint8 clips
    # one count at most: float32 rounding of values that fall on a half (the gain is 4/3 of a ratio)
    assert d.max() <= 1 and np.count_nonzero(d) <= 0.02 * d.size
    assert not np.array_equal(fast.intensities, scan.intensities)      # it did change the zone
