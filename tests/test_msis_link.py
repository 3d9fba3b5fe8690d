"""Returns linked from beam to beam (SegmentParams.link_k): a fading echo followed under the object
level where it continues a neighbouring beam's return, and nowhere else."""

import math

import numpy as np

from sonarkit.core import PolarImage, SensorSettings, bin_ranges
from sonarkit.msis.segment import SegmentParams, _link_beams, noise_levels, segment_beams

OFF = SegmentParams(link_k=0.0)


def test_link_beams_follows_a_fading_line_both_ways_and_stops_where_it_ends():
    img = np.full((12, 200), 10.0)
    cols = np.full(12, -1, np.int64)
    for b in (5, 6):                                   # two strong returns, a slope of +2 bins a beam
        cols[b] = 100 + 2 * (b - 5)
        img[b, cols[b]] = 90.0
    for b in list(range(7, 10)) + [2, 3, 4]:           # the faint continuation, on the same slope
        img[b, 100 + 2 * (b - 5)] = 30.0
    img[10, 150] = 30.0                                # faint, but far from where beam 9 points
    img[0, 94] = 15.0                                  # on the line, under the low level
    low = np.full(12, 20.0)
    out = _link_beams(img, 0, cols, low, 5, np.arange(12.0), 1.5, False)
    for b in range(2, 10):
        assert out[b] == 100 + 2 * (b - 5), b
    assert out[10] == -1 and out[11] == -1            # nothing in beam 10's window: the chain ends
    assert out[0] == -1 and out[1] == -1              # beam 1 holds nothing, beam 0 is under the level
    assert np.array_equal(out[[5, 6]], cols[[5, 6]])  # the strong returns stay


def test_link_beams_takes_no_window_edge_and_needs_a_neighbour():
    img = np.full((3, 50), 10.0)
    img[1, 30] = 40.0                                  # the brightest of beam 1's window, at its edge
    cols = np.array([20, -1, -1], np.int64)
    out = _link_beams(img, 0, cols, np.full(3, 20.0), 10, np.arange(3.0), 1.5, False)
    assert out[1] == -1                                # a flank of something beyond, not a peak
    img2 = np.full((3, 50), 10.0)
    img2[2, 20] = 40.0
    out2 = _link_beams(img2, 0, np.array([20, -1, -1], np.int64), np.full(3, 20.0), 3, np.arange(3.0), 1.5, False)
    assert out2[2] == -1                               # beam 1 has no return: beam 2 is nobody's continuation


def _scan(img, step_deg=1.8, range_m=10.0):
    n, m = img.shape
    return PolarImage(np.clip(img, 0, 255).astype(np.uint8), np.deg2rad(np.arange(n) * step_deg),
                      bin_ranges(m, range_m), np.arange(n) * 0.1, settings=SensorSettings(db_per_count=80 / 255))


def test_segment_beams_links_a_smooth_walls_fading_echo_from_its_strong_middle():
    rng = np.random.default_rng(5)
    n, m = 200, 600
    img = rng.uniform(20.0, 40.0, (n, m))             # bounded noise: no beam's maximum is a noise peak
    ranges = bin_ranges(m, 10.0)
    # a flat wall 5 m away, normal at beam 100: strong near normal incidence, faint further out
    bear = np.deg2rad((np.arange(n) - 100) * 1.8)
    truth = {}
    for b in range(80, 121):
        r = 5.0 / math.cos(bear[b])
        j = int(np.argmin(np.abs(ranges - r)))
        truth[b] = j
        img[b, j] = 200.0 if abs(b - 100) <= 3 else 55.0   # the tail: over 2.5 noise spreads, under 4
    scan = _scan(img)
    floor, thr = noise_levels(scan)
    low = floor + (thr - floor) * (2.5 / 4.0)
    faint = [b for b in truth if img[b, truth[b]] < thr[b] and img[b, truth[b]] >= low[b]]
    assert len(faint) >= 20                            # the drawn tail is under the object level
    off = segment_beams(scan, OFF)
    on = segment_beams(scan)
    got_off = dict(zip(off.beam.tolist(), off.bin.tolist()))
    got_on = dict(zip(on.beam.tolist(), on.bin.tolist()))
    assert not any(b in got_off for b in faint)
    assert all(got_on.get(b) == truth[b] for b in faint)
    # away from the wall the same returns (linking only fills beams next to a return)
    far = [b for b in range(n) if b < 70 or b > 130]
    assert {b: got_on[b] for b in far if b in got_on} == {b: got_off[b] for b in far if b in got_off}


def test_linking_adds_little_on_pure_noise():
    rng = np.random.default_rng(9)
    img = rng.exponential(6.0, (400, 600)) + 20.0
    scan = _scan(img, step_deg=0.9)
    off, on = segment_beams(scan, OFF), segment_beams(scan)
    # about a third of the beams peak over the object level on noise alone; linking may give their
    # neighbours a return (a 13-bin window on noise reaches 2.5 spreads now and then), no chains
    assert 0.2 * 400 < len(off) < 0.5 * 400
    old = dict(zip(off.beam.tolist(), off.bin.tolist()))
    new = dict(zip(on.beam.tolist(), on.bin.tolist()))
    assert all(new[b] == c for b, c in old.items())
    added = sorted(set(new) - set(old))
    assert len(added) <= 0.15 * len(off)
    # each next to a return it continues (12 bins: the slope's shift plus the window)
    assert all((b - 1 in new and abs(new[b] - new[b - 1]) <= 12) or (b + 1 in new and abs(new[b] - new[b + 1]) <= 12)
               for b in added)
    # and rarely the continuation of a continuation
    chained = [b for b in added if (b - 1 in added) or (b + 1 in added)]
    assert len(chained) <= 0.2 * len(added) + 2


def test_linking_finds_the_far_wall_of_a_tank_scene_it_missed():
    """A second-simulator tank (seed 3, smooth walls, 2 gradian steps, scene 28; the scene that led
    to the rule): its far short wall's echo at about 5 m is over the object level in only 7 of
    its 13 beams, too few points for a wall, and its two corners were missed."""
    from sonarkit.eval.msis_tanks import tank_cells, tank_scene
    from sonarkit.msis.pipeline import MsisParams, process_scan

    import numpy as np

    from sonarkit.sim.tank import random_tank

    assert tank_cells()[5] == {"material": "smooth", "glint": "absent", "step_grad": 2}
    # the scene as drawn when the rule was made, 2-5 counts a dB (now 1-5: the same uniform draw)
    cpd = random_tank(np.random.default_rng([3, 5, 28]), "smooth", "absent", 2).counts_per_db
    scans, truth = tank_scene(3, 5, 28, overrides={"counts_per_db": 2.0 + 3.0 * (cpd - 1.0) / 4.0})
    scan = scans[0]

    def hits(params):
        cs = process_scan(scan, params).corners
        return sum(any(math.hypot(c.x - t["x"], c.y - t["y"]) <= 0.3 for c in cs) for t in truth), len(cs)

    h_off, n_off = hits(MsisParams(segment=OFF))
    h_on, n_on = hits(MsisParams())
    assert h_off == 0 and n_off == 0
    assert h_on >= 2 and n_on == h_on


def _wall_scan(centre_beam, n=200, step_deg=1.8, seed=5):
    """A full turn of bounded noise with a flat wall 5 m away, its normal at ``centre_beam``:
    strong within 3 beams of it, under the object level but over the linking level for 17 more
    beams on each side."""
    rng = np.random.default_rng(seed)
    img = rng.uniform(20.0, 40.0, (n, 600))
    ranges = bin_ranges(600, 10.0)
    truth = {}
    for off in range(-20, 21):
        b = (centre_beam + off) % n
        j = int(np.argmin(np.abs(ranges - 5.0 / math.cos(math.radians(off * step_deg)))))
        truth[b] = j
        img[b, j] = 200.0 if abs(off) <= 3 else 55.0
    return _scan(img, step_deg=step_deg), truth


def test_a_full_turn_links_across_its_seam_and_a_sector_does_not_wrap():
    for centre in (100, 196, 3):
        scan, truth = _wall_scan(centre)
        got = dict(zip(*(a.tolist() for a in (segment_beams(scan).beam, segment_beams(scan).bin))))
        assert all(got.get(b) == j for b, j in truth.items()), centre
    # the same beams as an open sector (a half turn, its ends 180 degrees apart): nothing wraps
    scan, truth = _wall_scan(196)
    half = PolarImage(scan.intensities, scan.bearings * 0.5, scan.ranges, scan.times, settings=scan.settings)
    r = segment_beams(half)
    assert not any(b in r.beam.tolist() for b in range(0, 17))


def test_no_link_across_dropped_beams():
    """An arc at one range (a round tank's wall), strong on 7 beams and faint on the others: the
    faint part is followed up to a gap of dropped beams and not across it."""
    rng = np.random.default_rng(6)
    img = rng.uniform(20.0, 40.0, (200, 600))
    img[60:141, 300] = 55.0
    img[97:104, 300] = 200.0
    scan = _scan(img)
    keep = np.r_[0:110, 125:200]                       # 15 beams (27 degrees) dropped
    cut = PolarImage(scan.intensities[keep], scan.bearings[keep], scan.ranges, scan.times[keep], settings=scan.settings)
    beams = keep[segment_beams(cut).beam].tolist()
    assert set(range(60, 110)) <= set(beams)           # followed both ways up to the gap
    assert not any(125 <= b <= 140 for b in beams)     # not across it
    full = segment_beams(scan).beam.tolist()
    assert set(range(60, 141)) <= set(full)            # with every beam there, the whole arc


def test_rings_are_found_before_the_linking():
    """A scan of our simulator (seed 1, smooth walls at 0 dB with a corner echo, scan 84) with a
    surface ring at 2.1 m: linked along the ring, its returns traced a wall's smile, the ring was
    spared, and a wall and two of the four corners were lost."""
    from sonarkit.eval import msis as E
    from sonarkit.msis.pipeline import MsisParams, process_scan
    from sonarkit.msis.scans import assemble_scans
    from sonarkit.sim import msis as sim

    ci, k, seed = 9, 84, 1
    cell = E.default_cells(100)[ci]
    assert (cell["echo"], cell["gain_db"], cell["corner_echo"]) == ("smooth", 0.0, True)
    s_seed = seed * 1000003 + ci * 10007 + k
    env, prm, start = sim.random_scenario(s_seed, drift=False, echo=cell["echo"], gain_db=cell["gain_db"],
                                          corner_echo=cell["corner_echo"], counts=cell["counts"])
    rec = sim.simulate_scans(env, prm, 1, np.random.default_rng(s_seed), start_pose=start)
    scan = list(assemble_scans(rec.beams))[0]
    truth = E.truth_corners_for_scan(rec.truth, 0, "middle", ideal=E.ideal_echo(env, prm, start), rule="somewhere")
    m = E.match_corners(process_scan(scan, MsisParams()).corners, truth)
    assert m["n_true"] == 4 and m["n_hit"] == 4 and m["n_false"] == 0


def test_the_slope_is_not_taken_across_dropped_beams():
    img = np.full((8, 200), 10.0)
    cols = np.full(8, -1, np.int64)
    cols[4], cols[5] = 100, 120                        # beam 4, then ten dropped beams, then beam 5
    img[4, 100] = img[5, 120] = 90.0
    img[6, 120] = img[7, 120] = 30.0                   # a faint flat continuation of beam 5
    bear = np.array([0.0, 1, 2, 3, 4, 15, 16, 17])
    out = _link_beams(img, 0, cols, np.full(8, 20.0), 5, bear, 1.5, False)
    assert out[6] == 120 and out[7] == 120
