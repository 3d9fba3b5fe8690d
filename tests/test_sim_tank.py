"""The second MSIS simulator (sonarkit.sim.tank), its evaluation and the noise spread it motivated."""

import dataclasses
import json
import math

import numpy as np
import pytest

from clihelp import one_line_error, run
from sonarkit.eval.msis_tanks import evaluate_tanks, tank_cells, tanks_table
from sonarkit.io import ping360
from sonarkit.msis.segment import FIRST_PEAK_SHARE, SegmentParams, average_image, noise_levels, segment_beams
from sonarkit.sim.tank import TankScene, _cast, backscatter, random_tank, render_tank, tank_bytes, tank_corners


def test_backscatter_laws_hand_computed():
    # smooth, n = 10, 30 degrees: cos(30)^10 = 0.75^5 = 0.2373
    assert backscatter("smooth", math.radians(30), 10.0) == pytest.approx(0.75 ** 5, rel=1e-9)
    # rough, 60 degrees: 0.9 * 0.25 + 0.1 * sqrt(0.5)
    assert backscatter("rough", math.radians(60)) == pytest.approx(0.225 + 0.1 * math.sqrt(0.5), rel=1e-9)
    assert backscatter("rough", 0.0) == pytest.approx(1.0) and backscatter("smooth", 0.0, 17.0) == pytest.approx(1.0)
    # a smooth wall fades far faster off normal incidence than a rough one
    assert backscatter("smooth", math.radians(40), 12.0) < 0.05 < backscatter("rough", math.radians(40))
    with pytest.raises(ValueError):
        backscatter("glass", 0.1)


def test_ray_casting_hand_computed():
    sc = TankScene(length_m=10.0, width_m=10.0, sensor_xy=(5.0, 5.0), heading_rad=0.0)
    r, wall, inc, dc = _cast(sc, np.radians([0.0, 30.0, 45.0, 180.0, -90.0]))
    assert r == pytest.approx([5.0, 5 / math.cos(math.radians(30)), 5 * math.sqrt(2), 5.0, 5.0])
    assert list(wall[[0, 1, 3, 4]]) == [1, 1, 3, 0]
    assert inc[:2] == pytest.approx([0.0, math.radians(30)])
    assert dc[2] == pytest.approx(0.0, abs=1e-9) and dc[0] == pytest.approx(5.0)


def test_corners_in_the_sensor_frame():
    # heading 90 degrees: ahead is the tank's +y, starboard its -x
    sc = TankScene(length_m=6.0, width_m=8.0, sensor_xy=(2.0, 3.0), heading_rad=math.pi / 2, range_m=10.0)
    c = {t["id"]: t for t in tank_corners(sc)}
    assert (c[0]["x"], c[0]["y"]) == pytest.approx((-3.0, 2.0))
    assert (c[2]["x"], c[2]["y"]) == pytest.approx((5.0, -4.0))
    assert c[2]["range_m"] == pytest.approx(math.hypot(5, 4)) and all(t["in_range"] for t in c.values())
    seen = tank_corners(sc, seen_m=[2.0, 0.1, 2.0, 2.0])
    # corner k joins walls k-1 and k: wall 1 unseen spoils corners 1 and 2
    assert [t["detectable"] for t in seen] == [True, False, False, True]


def test_stream_reads_back_with_the_wall_where_it_is(tmp_path):
    sc = TankScene(length_m=9.0, width_m=6.0, sensor_xy=(3.0, 3.0), heading_rad=0.0, step_grad=2, range_m=8.0,
                   snr_db=35.0, tvg=1.0, trail_m=0.03)
    data, info = tank_bytes(sc, np.random.default_rng(4), info=True)
    p = tmp_path / "tank.ping360"
    p.write_bytes(data)
    beams = list(ping360.read(p))
    assert len(beams) == 200 and all(len(b.intensities) == 600 for b in beams)
    assert beams[0].ranges[-1] == pytest.approx(8.0, abs=0.05)
    # angle 0 looks along the tank's x: the wall x = 9 at 6 m, the strongest return there
    b0 = beams[0]
    assert abs(b0.ranges[int(np.argmax(b0.intensities))] - 6.0) < 0.1
    # angle 100 gradians (90 degrees, starboard): the wall y = 6 at 3 m
    b90 = min(beams, key=lambda b: abs(b.bearing - math.pi / 2))
    assert b90.bearing == pytest.approx(math.pi / 2)
    assert abs(b90.ranges[int(np.argmax(b90.intensities))] - 3.0) < 0.1
    assert all(v > 1.0 for v in info["seen_m"])


def test_random_tanks_vary_and_stay_valid():
    rng = np.random.default_rng(0)
    scenes = [random_tank(rng) for _ in range(40)]
    assert {s.step_grad for s in scenes} == {1, 2}
    assert min(s.gain_db for s in scenes) < -3 and max(s.gain_db for s in scenes) > 3
    assert any("smooth" in s.materials and "rough" in s.materials for s in scenes)
    for s in scenes:
        assert all(t["in_range"] for t in tank_corners(s))
    with pytest.raises(ValueError):
        random_tank(rng, material="glass")


def test_noise_spread_holds_when_echoes_fill_a_tenth_of_each_beam():
    """A small tank: thick wall echoes over 30 % of every beam's bins beyond the blanking. The
    whole-beam 90th percentile is then an echo; the range segments' median spread stays near the noise's."""
    from sonarkit.core.model import PolarImage

    rng = np.random.default_rng(1)
    nb, nr = 200, 600
    noise = 30 + 4 * 10 * np.log10(rng.exponential(1.0, (nb, nr)))
    img = noise.copy()
    img[:, 300:400] += 120                          # bins 300..400 of 120..600: 21 % of them, every beam
    img[:, 420:460] += 90
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    clean = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
    ranges = (np.arange(nr) + 0.5) * 0.01
    bearings = np.linspace(0, 2 * np.pi, nb, endpoint=False)

    def margin(data, **kw):
        scan = PolarImage(intensities=data, bearings=bearings, ranges=ranges, times=np.arange(nb) * 0.1)
        f, t = noise_levels(scan, SegmentParams(**kw))
        return float(np.median(t - f))

    ref = margin(clean)
    # on noise alone the whole beams' spread stands (the segments' only caps it)
    assert ref == pytest.approx(margin(clean, spread_segments=1))
    # with the echoes: capped at 1.5 times the segments' spread, against over twice the noise's uncapped
    assert ref <= margin(img) <= 1.6 * ref
    assert margin(img, spread_segments=1) > 2 * ref


def test_tank_evaluation_small_seeded():
    res = evaluate_tanks(1, seed=7)
    tot = res["totals"]
    assert len(res["cells"]) == len(tank_cells()) == 12
    assert tot["walls"]["n_true"] == 48 and 0 < tot["walls"]["n_detectable"] <= 48
    assert tot["walls"]["detection_rate"] >= 0.85 and tot["walls"]["false_rate"] <= 0.05
    assert tot["walls"]["detection_rate"] >= tot["window"]["detection_rate"] + 0.3
    assert tot["walls"]["detection_rate"] >= tot["walls_before"]["detection_rate"]


def test_cli_eval_msis_tanks(capsys, tmp_path):
    code, out, err = run(["eval", "msis-tanks", "--scenes", "1", "--seed", "2", "--json", "--out", str(tmp_path / "o")],
                         capsys)
    assert code in (0, None)
    doc = json.loads(out)
    assert doc["totals"]["walls"]["n_true"] == 48
    assert json.loads((tmp_path / "o" / "eval_msis_tanks.json").read_text())["seed"] == 2
    code, out, err = run(["eval", "msis-tanks", "--scenes", "0"], capsys)
    assert one_line_error(code, err)


def test_floor_echo_on_every_bearing_is_not_noise():
    """The floor met by the vertical beam: an echo from 2.8 m on out on every bearing, over more
    than half of each beam. Its bins are kept out of the noise floor, and the walls of a square tank
    (2.6-3.7 m away, in front of the floor's onset and behind it) are still each beam's return
    (dering_rings); without, the floor is the floor echo's and fewer walls behind it are seen."""
    from sonarkit.core.model import PolarImage
    from sonarkit.msis.pipeline import MsisParams, scan_points

    rng = np.random.default_rng(3)
    nb, nr = 400, 600
    ranges = (np.arange(nr) + 0.5) * 0.01
    bearings = np.linspace(0, 2 * np.pi, nb, endpoint=False)
    noise = 20 + 3 * 10 * np.log10(rng.exponential(1.0, (nb, nr)))
    floor_echo = np.where(ranges >= 2.8, 45 * np.exp(-(ranges - 2.8) / 3.0), 0.0)
    img = noise + floor_echo[None, :]
    wall_r = 2.6 / np.maximum(np.abs(np.cos(bearings)), np.abs(np.sin(bearings)))
    wall_bin = np.floor(wall_r / 0.01).astype(int)
    for i, j in enumerate(wall_bin):
        img[i, j - 2:j + 3] += 40
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    scan = PolarImage(intensities=img, bearings=bearings, ranges=ranges, times=np.arange(nb) * 0.1)
    clean = PolarImage(intensities=np.clip(np.rint(noise), 0, 255).astype(np.uint8), bearings=bearings,
                       ranges=ranges, times=np.arange(nb) * 0.1)
    f_ref, _ = noise_levels(clean)
    f, _ = noise_levels(scan)
    f_off, _ = noise_levels(scan, SegmentParams(dering_rings=False))
    assert abs(float(np.median(f)) - float(np.median(f_ref))) <= 3
    assert float(np.median(f_off)) > float(np.median(f_ref)) + 10

    def on_wall(params, which):
        ret, _, _, _ = scan_points(scan, params)
        got = dict(zip(ret.beam.tolist(), ret.bin.tolist()))
        return sum(1 for i in which if abs(got.get(i, -99) - wall_bin[i]) <= 3)

    everywhere = range(nb)
    behind = [i for i in range(nb) if wall_r[i] > 2.9]
    assert len(behind) > 0.3 * nb
    assert on_wall(MsisParams(), everywhere) >= 0.9 * nb
    # the floor rule alone (linking beam to beam, SegmentParams.link_k, also recovers the wall behind
    # the floor echo here: both give 164 of its beams)
    on = MsisParams(segment=SegmentParams(link_k=0.0))
    off = MsisParams(segment=SegmentParams(dering_rings=False, link_k=0.0))
    assert on_wall(on, behind) >= on_wall(off, behind) + 5
    assert on_wall(MsisParams(), behind) >= on_wall(on, behind)
    # with the default linking the floor rule still matters over the whole turn
    linked_off = MsisParams(segment=SegmentParams(dering_rings=False))
    assert on_wall(MsisParams(), everywhere) >= on_wall(linked_off, everywhere) + 50


def test_a_wall_over_the_floor_echo_is_kept_at_floor_k_spreads():
    """Inside a floor echo's run the bins are kept at ``floor_k`` (2.5) of their range's spreads
    across beams, not ``dering_k`` (3): a square tank's walls 8 dB over a floor echo 20 dB over
    the noise (fading over 1.5 m, as the second simulator draws it) are each beam's return on
    many more beams, while the floor echo alone gives no return."""
    from sonarkit.core.model import PolarImage
    from sonarkit.msis.pipeline import MsisParams, scan_points
    from sonarkit.msis.segment import _ring_zones, floor_min_bins

    rng = np.random.default_rng(3)
    nb, nr = 400, 600
    ranges = (np.arange(nr) + 0.5) * 0.01
    bearings = np.linspace(0, 2 * np.pi, nb, endpoint=False)
    power = 1 + np.where(ranges >= 2.0, 100 * np.exp(-(ranges - 2.0) / 1.5), 0.0)
    floor_only = 20 + 3 * 10 * np.log10(rng.exponential(1.0, (nb, nr)) * power[None, :])   # 3 counts a dB
    wall_r = 2.6 / np.maximum(np.abs(np.cos(bearings)), np.abs(np.sin(bearings)))
    wall_bin = np.floor(wall_r / 0.01).astype(int)
    img = floor_only.copy()
    for i, j in enumerate(wall_bin):
        img[i, j - 2:j + 3] += 25                     # about 8 dB
    scans = [PolarImage(intensities=np.clip(np.rint(a), 0, 255).astype(np.uint8), bearings=bearings, ranges=ranges,
                        times=np.arange(nb) * 0.1) for a in (img, floor_only)]
    fl, thr = noise_levels(scans[0])
    zones = _ring_zones(scans[0].intensities, 50, fl, float(np.median(thr - fl)) / SegmentParams().noise_k,
                        floor_min_bins(scans[0], SegmentParams()))
    assert zones and zones[0][0] <= 200 and zones[0][1] >= wall_bin.max()     # the walls lie in the floor's run

    def on_off(scan, k):
        ret, _, _, _ = scan_points(scan, MsisParams(segment=SegmentParams(floor_k=k, link_k=0.0)))
        got = dict(zip(ret.beam.tolist(), ret.bin.tolist()))
        on = sum(1 for i in range(nb) if abs(got.get(i, -99) - wall_bin[i]) <= 3)
        return on, len(got) - on

    assert SegmentParams().floor_k == 2.5
    on_d, off_d = on_off(scans[0], None)              # None: the ringing's dering_k (3)
    on_k, off_k = on_off(scans[0], 2.5)
    assert on_k >= on_d + 40 and off_k == off_d == 0
    assert on_off(scans[1], 2.5) == (0, 0)            # the floor echo alone is no return


def test_bowed_wall_hand_computed():
    """Wall 1 (x = 10) bowed 0.1 m out of the tank: the ray along +x from (5, 5) meets the arc's
    middle at 5.1 m, at normal incidence; the corners stay where they were."""
    sc = TankScene(length_m=10.0, width_m=10.0, sensor_xy=(5.0, 5.0), heading_rad=0.0, bows_m=(0.0, 0.1, 0.0, 0.0))
    r, wall, inc, dc = _cast(sc, np.radians([0.0, 45.0, 20.0]))
    assert r[0] == pytest.approx(5.1, abs=1e-9) and inc[0] == pytest.approx(0.0, abs=1e-6)
    assert r[1] == pytest.approx(5 * math.sqrt(2), abs=1e-6)       # the corner itself
    flat = TankScene(length_m=10.0, width_m=10.0, sensor_xy=(5.0, 5.0), heading_rad=0.0)
    r0, _, inc0, _ = _cast(flat, np.radians([20.0]))
    assert r[2] > r0[0] and abs(inc[2] - inc0[0]) > 1e-3


@pytest.mark.parametrize("sector_deg, nb", [(360, 400), (20, 44), (30, 67)])
def test_floor_rule_keeps_walls_at_one_range_on_every_beam(sector_deg, nb):
    """A round tank around the head, or a narrow sector square on to a wall: a thin band at one
    range on (nearly) every beam is a wall, not a floor echo; every beam keeps its return, and
    without ringing blanking or dering the floor rule does not touch the levels."""
    from sonarkit.core.model import PolarImage
    from sonarkit.msis.pipeline import MsisParams, scan_points

    rng = np.random.default_rng(1)
    n = 600
    ranges = (np.arange(n) + 0.5) * 10 / n
    bear = np.radians(np.linspace(-sector_deg / 2, sector_deg / 2, nb, endpoint=sector_deg < 360))
    img = np.clip(rng.normal(20, 4, (nb, n)), 0, 255)
    for i, b in enumerate(bear):
        j = int(round((5.0 / max(math.cos(b), 0.2) if sector_deg < 360 else 5.0) / (10 / n)))
        img[i, j:j + 4] += rng.uniform(100, 180)
    img = np.clip(img, 0, 255).astype(np.uint8)
    scan = PolarImage(img, bear, ranges, np.arange(nb) * 0.01)
    ret, _, _, _ = scan_points(scan, MsisParams())
    assert len(np.unique(ret.beam)) >= 0.95 * nb
    f1, t1 = noise_levels(scan, SegmentParams(dering=False))
    f2, t2 = noise_levels(scan, SegmentParams(dering=False, dering_rings=False))
    assert np.array_equal(t1, t2)


# --- the sixteenth session: an echo's first peak, and the smallest noise spread --------------------

FP = SegmentParams(first_peak_share=FIRST_PEAK_SHARE)       # the option under test (off by default)


def _beam_scan(rows: np.ndarray, bin_m: float = 0.02):
    from sonarkit.core.model import PolarImage

    nb, nr = rows.shape
    return PolarImage(intensities=np.clip(np.rint(rows), 0, 255).astype(np.uint8),
                      bearings=np.linspace(0, 2 * np.pi, nb, endpoint=False), ranges=(np.arange(nr) + 0.5) * bin_m,
                      times=np.arange(nb) * 0.1)


def test_first_peak_of_a_trailing_echo_hand_drawn():
    """A face at bin 100 (70 counts over a floor of 10), trailing off behind it, with a brighter
    speckle at bin 130: the highest bin is 130, the echo's first peak the face."""
    from sonarkit.msis.segment import first_peaks

    row = np.full(300, 10.0)
    row[100:200] = 10 + 70 * np.exp(-np.arange(100) / 200.0)     # 60 counts 30 bins on
    row[101] = 82.0                      # the face's own peak: 85 % of the excess is 10 + 0.85 * 80 = 78
    row[130] = 90.0                      # the trail's brightest speckle, the beam's highest bin
    img = row[None, :].repeat(4, axis=0)
    got = first_peaks(img, np.arange(4), np.full(4, 130), np.full(4, 10.0), 20, FP)
    assert got.tolist() == [101] * 4
    # the document's highest bin with the share at 0 (the default)
    assert first_peaks(img, np.arange(4), np.full(4, 130), 10.0, 20, SegmentParams()).tolist() == [130] * 4
    # through segment_beams: every beam's return at the face (bin 101), 2.03 m
    scan = _beam_scan(img)
    ret = segment_beams(scan, SegmentParams(link_k=0.0, ring_filter=False, first_peak_share=FIRST_PEAK_SHARE), (np.full(4, 40.0), 0.2), floor=np.full(4, 10.0))
    assert ret.bin.tolist() == [101] * 4
    assert np.all(np.abs(ret.range - 2.03) < 0.02)


def test_first_peak_keeps_a_symmetric_echo_and_a_separate_earlier_one_apart():
    from sonarkit.msis.segment import first_peaks

    j = np.arange(300)
    row = 10 + 70 * np.exp(-0.5 * ((j - 150) / 2.5) ** 2)       # a thin echo: its peak is its first
    got = first_peaks(row[None, :], [0], [150], 10.0, 20, FP)
    assert got.tolist() == [150]
    # a speckle peak on its rising flank, 2 bins (4 cm) before the highest: the highest bin stays
    # (first_peak_min_m 5 cm); without the bins' length the flank's peak is taken
    flank = row.copy()
    flank[148] = flank[150] - 2.0
    assert first_peaks(flank[None, :], [0], [150], 10.0, 20, FP, bin_m=0.02).tolist() == [150]
    assert first_peaks(flank[None, :], [0], [150], 10.0, 20, FP).tolist() == [148]
    # an earlier echo as bright (bin 100) behind 40 bins of floor is another echo, not this one's start
    row2 = row.copy()
    row2[98:103] = [40, 70, 79, 70, 40]
    assert first_peaks(row2[None, :], [0], [150], 10.0, 20, FP).tolist() == [150]
    # joined to it by bins at half the excess (45 counts) it is one echo: its first peak is bin 100
    row3 = row2.copy()
    row3[103:146] = 48.0
    assert first_peaks(row3[None, :], [0], [150], 10.0, 20, FP).tolist() == [100]
    # a gap of three bins under half the excess ends the echo (echo_gap_bins 2)
    row4 = row3.copy()
    row4[120:123] = 20.0
    assert first_peaks(row4[None, :], [0], [150], 10.0, 20, FP).tolist() == [150]


def test_thick_echoes_keep_the_walls_where_their_faces_are():
    """Trails of 0.4 m behind every wall face (a long pulse): the highest bins scatter along the
    trail, the echoes' first peaks stay at the faces (no floor echo, which the floor rule would
    take thick wall echoes for; see README, *A second simulator*)."""
    from sonarkit.msis.pipeline import MsisParams, scan_points

    errs = {}
    for share in (FIRST_PEAK_SHARE, 0.0):
        e = []
        for k in range(3):
            rng = np.random.default_rng([16, k])
            sc = random_tank(rng, "rough", "absent", 1)
            sc = dataclasses.replace(sc, trail_m=0.4, floor_m=0.0, ghost_factor=0.0)
            data = tank_bytes(sc, rng)
            scan = _read_tank(data)
            ret = scan_points(scan, MsisParams(segment=SegmentParams(first_peak_share=share)))[0]
            face = _cast(sc, sc.heading_rad + ret.bearing)[0]
            e.append(ret.range - face)
        errs[share] = np.abs(np.concatenate(e))
    f = errs[FIRST_PEAK_SHARE]
    assert np.median(f) < 0.06 and np.percentile(f, 75) < 0.1
    assert np.percentile(errs[0.0], 75) > 1.5 * np.percentile(f, 75)


def _read_tank(data: bytes):
    import os
    import tempfile

    from sonarkit.msis.scans import assemble_scans

    fd, path = tempfile.mkstemp(suffix=".ping360")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        scans = list(assemble_scans(ping360.read(path)))
    finally:
        os.unlink(path)
    assert len(scans) == 1
    return scans[0]


def test_one_count_a_db_gets_the_level_of_three_counts_a_db():
    """The same scene stored at 1 and at 3 counts a dB: the object level stands as many dB over the
    noise floor on both (the smallest spread, 1.5 counts, does not bind at one count a dB; at 4
    counts, the floor before, it did)."""
    from sonarkit.msis.pipeline import DEFAULT_AVERAGE

    margins = {}
    for cpd in (1.0, 3.0):
        rng = np.random.default_rng(5)
        sc = dataclasses.replace(random_tank(rng, "smooth", "absent", 1), counts_per_db=cpd, floor_m=0.0, ghost_factor=0.0,
                                 floor_counts=10.0)
        scan = _read_tank(tank_bytes(sc, rng))
        scan = dataclasses.replace(scan, intensities=average_image(scan.intensities, DEFAULT_AVERAGE["walls"]))
        for ms in (0.006, 0.015):
            f, t = noise_levels(scan, SegmentParams(min_spread=ms))
            margins[cpd, ms] = float(np.median(t - f)) / cpd
    assert abs(margins[1.0, 0.006] - margins[3.0, 0.006]) < 2.0
    assert margins[1.0, 0.015] > margins[3.0, 0.015] + 4.0          # the old floor: 15 against 8 dB


def test_scene_overrides_parse_and_refuse(capsys):
    from sonarkit.eval.msis_tanks import scene_overrides

    assert scene_overrides("trail_m=0.4, floor_m=0,n_rays=3") == {"trail_m": 0.4, "floor_m": 0.0, "n_rays": 3}
    assert scene_overrides("") == {} == scene_overrides(",,")
    for bad in ("trail_m", "length_m=3", "trail_m=x", "step_grad=2", "glint=1", "snr_db=inf", "n_rays=1.7",
                "n_samples=100000", "range_m=1000", "trail_m=-1", "counts_per_db=0", "heading_rad=nan",
                "trail_m=0.4,trail_m=0.5"):
        with pytest.raises(ValueError):
            scene_overrides(bad)
    for bad in ("trail_m=x", "n_samples=100000", "step_grad=1e20"):
        code, out, err = run(["eval", "msis-tanks", "--scenes", "1", "--scene", bad], capsys)
        assert one_line_error(code, err) and "--scene" in err, (bad, err)
    res = evaluate_tanks(1, seed=3, cells=tank_cells()[:2], overrides={"trail_m": 0.3, "floor_m": 0.0})
    assert res["overrides"] == {"trail_m": 0.3, "floor_m": 0.0}
    assert "trail_m=0.3" in tanks_table(res)


def test_cli_peak_option(tmp_path, capsys):
    """``--peak`` chooses the return of each beam; ``--level fixed`` alone is document A's highest bin."""
    from sonarkit.cli.msis import msis_params

    assert msis_params(None, None, "auto")[0].segment.first_peak_share == 0
    assert msis_params(None, None, "auto", peak="first")[0].segment.first_peak_share == FIRST_PEAK_SHARE
    assert msis_params(None, None, "auto", level="fixed")[0].segment.first_peak_share == 0
    assert msis_params(None, None, "auto", level="fixed", peak="first")[0].segment.first_peak_share == FIRST_PEAK_SHARE
    rng = np.random.default_rng([16, 3])        # trails of 0.6 m: 4 of 4 corners on first peaks, 2 on the highest bins
    sc = dataclasses.replace(random_tank(rng, "rough", "absent", 2), trail_m=0.6, floor_m=0.0, ghost_factor=0.0)
    p = tmp_path / "t.ping360"
    p.write_bytes(tank_bytes(sc, rng))
    docs = {}
    for peak in ("first", "highest"):
        code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / peak), "--plots", "0", "--peak", peak], capsys)
        assert code in (0, None)
        docs[peak] = json.loads((tmp_path / peak / "corners.json").read_text())
        assert docs[peak]["peak"] == peak
    r = {k: [c for s in d["scans"] for c in s["corners"]] for k, d in docs.items()}
    truth = [t for t in tank_corners(sc) if t["in_range"]]

    def hits(cs):
        return sum(any(math.hypot(c["x_m"] - t["x"], c["y_m"] - t["y"]) < 0.3 for c in cs) for t in truth)
    assert hits(r["first"]) == 4 and hits(r["highest"]) <= 3
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "bad"), "--peak", "top"], capsys)
    assert one_line_error(code, err)


def test_first_peak_is_no_flat_step_and_no_brighter_bin():
    from sonarkit.msis.segment import first_peaks

    row = np.full(300, 10.0)
    row[100:111] = [90, 90, 92, 93, 94, 95, 96, 97, 98, 99, 100]     # rising to its highest bin, flat at first
    row[111:140] = 60.0
    assert first_peaks(row[None, :], [0], [110], 10.0, 20, FP).tolist() == [110]
    # a flat top is a peak at its first bin
    top = row.copy()
    top[100:106] = [90, 99, 99, 99, 97, 95]
    assert first_peaks(top[None, :], [0], [110], 10.0, 20, FP).tolist() == [101]
    # a return that is not its beam's highest bin (a linked or CFAR return) keeps off a brighter echo
    bright = row.copy()
    bright[95:100] = 200.0
    assert first_peaks(bright[None, :], [0], [110], 10.0, 20, FP).tolist() == [110]
    # a ringing tail falling across the blanking's edge (bin 20) is no peak: the wall's bin stays
    edge = np.full(60, 10.0)
    edge[:20] = 200.0                      # ringing inside the blanking (bins 0-19)
    edge[20:40] = [95, 90, 85, 85, 100] + [60.0] * 15
    assert first_peaks(edge[None, :], [0], [24], 10.0, 20, FP).tolist() == [24]
    # the echo ends before a brighter bin: a bump on a brighter echo's falling flank is not taken
    flank = np.full(300, 10.0)
    flank[90:100] = [150, 200, 200, 170, 140, 120, 95, 97, 92, 90]
    flank[100:111] = [90, 90, 92, 93, 94, 95, 96, 97, 98, 99, 100]
    assert first_peaks(flank[None, :], [0], [110], 10.0, 20, FP).tolist() == [110]
    with pytest.raises(ValueError):
        first_peaks(row[None, :], [0], [110], np.ones(3), 20, FP)


def test_linked_returns_move_alike_on_both_paths():
    """segment_beams with linking, and without it then link_returns (the pipeline takes either,
    as rings are found or not), give the same returns; link_returns finds the floor itself."""
    from sonarkit.eval.msis_tanks import tank_scene
    from sonarkit.msis.pipeline import DEFAULT_AVERAGE
    from sonarkit.msis.segment import dering, link_returns, scan_levels

    p = FP
    n_linked = 0
    for k in range(3):
        scans, _ = tank_scene(1, 0, k, overrides={"trail_m": 0.4, "floor_m": 0.0})
        scan = dataclasses.replace(scans[0], intensities=average_image(scans[0].intensities, DEFAULT_AVERAGE["walls"]))
        nl = noise_levels(scan, p)
        s2, lv = dering(scan, scan_levels(scan, p, noise=nl), p, noise=nl)
        one = segment_beams(s2, p, lv, floor=nl[0], link=True)
        base = segment_beams(s2, p, lv, floor=nl[0], link=False)
        two = link_returns(s2, base, p, lv, floor=nl[0])
        three = link_returns(s2, base, p, lv)
        assert one.beam.tolist() == two.beam.tolist() == three.beam.tolist()
        assert one.bin.tolist() == two.bin.tolist() == three.bin.tolist()
        n_linked += len(one) - len(base)
    assert n_linked > 0
