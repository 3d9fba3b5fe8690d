"""The second MSIS simulator (sonarkit.sim.tank), its evaluation and the noise spread it motivated."""

import json
import math

import numpy as np
import pytest

from clihelp import one_line_error, run
from sonarkit.eval.msis_tanks import evaluate_tanks, tank_cells
from sonarkit.io import ping360
from sonarkit.msis.segment import SegmentParams, noise_levels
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
