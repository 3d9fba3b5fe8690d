"""The second FLS simulator (sonarkit.sim.seabed), its evaluation and the lowest-mode background."""

import json
import math

import numpy as np
import pytest

from clihelp import one_line_error, run
from sonarkit.core.fls import LABELS
from sonarkit.fls.background import BackgroundParams, fit_background_robust
from sonarkit.sim.seabed import SeabedScene, random_seabed, render_seabed


def test_bed_onset_follows_altitude_and_tilt():
    """A flat bed 6 m below a sonar tilted 10 degrees down: the vertical beam's centre meets it at
    6 / sin(10 deg) = 34.6 m; the labelled ground begins before that (the beam's skirt on the
    steeper, brighter bed near by) and never nearer than the altitude; 3 m higher, later."""
    sc = SeabedScene(altitude_m=6.0, tilt=math.radians(10.0), vbeam=math.radians(15.0), range_max_m=90.0,
                     texture_db=0.5, bed_db=20.0)
    f, lab, ids, t = render_seabed(sc, np.random.default_rng(0))
    centre = lab[lab.shape[0] // 2]
    first = f.ranges[np.argmax(centre == LABELS["ground"])]
    assert 6.0 < first < 6.0 / math.sin(math.radians(10.0))
    assert (centre[f.ranges < 6.0] == LABELS["background"]).all()
    f2, lab2, _, _ = render_seabed(SeabedScene(altitude_m=9.0, tilt=math.radians(10.0), vbeam=math.radians(15.0),
                                               range_max_m=90.0, texture_db=0.5, bed_db=20.0), np.random.default_rng(0))
    c2 = lab2[lab2.shape[0] // 2]
    assert f2.ranges[np.argmax(c2 == LABELS["ground"])] > first + 3
    assert t["altitude_m"] == 6.0 and f.polar.shape == (1024, 461) and f.polar.min() >= 1


def test_boxes_echo_and_cast_shadows():
    sc = SeabedScene(altitude_m=5.0, tilt=math.radians(8.0), range_max_m=60.0, texture_db=0.5, bed_db=15.0,
                     obstacles=((40.0, 0.0, 3.0, 1.0, 15.0),))
    f, lab, ids, t = render_seabed(sc, np.random.default_rng(1))
    box = ids == 1
    assert box.any() and (lab[box] == LABELS["obstacle"]).all()
    c = f.polar.shape[0] // 2
    near = f.polar[c - 3:c + 3, (f.ranges > 36) & (f.ranges < 38)].mean()
    on = f.polar[c - 3:c + 3, (f.ranges > 39.5) & (f.ranges < 41)].mean()
    # the shadow: L = H r / (z - H) = 1 x 41.5 / 4 = 10.4 m behind the box's far face
    behind = f.polar[c - 3:c + 3, (f.ranges > 43) & (f.ranges < 50)].mean()
    assert on > 2 * near and behind < 0.8 * near
    assert t["obstacles"][0]["size_m"] == 3.0 and t["obstacles"][0]["visible"]


def test_lowest_mode_background_is_the_water_not_the_bed():
    """A bearing whose pixels are 70 % bed: the median lands on the bed, the lowest mode on the water."""
    rng = np.random.default_rng(2)
    nb, nr = 64, 400
    water = 20 + 2 * rng.standard_normal((nb, nr))
    img = water.copy()
    img[:, 120:] = 60 + 8 * rng.standard_normal((nb, nr - 120))
    img = np.clip(img, 1, 255).astype(np.float32)
    bearings = np.linspace(-0.8, 0.8, nb)
    low = fit_background_robust([img], bearings=bearings, smoothed=True, params=BackgroundParams(robust_level="lowest_mode"))
    med = fit_background_robust([img], bearings=bearings, smoothed=True, params=BackgroundParams(robust_level="median"))
    assert np.median(low.mu) == pytest.approx(20, abs=1.0) and np.median(low.sigma) == pytest.approx(2, abs=0.6)
    assert np.median(med.mu) > 40
    with pytest.raises(ValueError):
        BackgroundParams(robust_level="mode")


def test_seabed_evaluation_small_seeded():
    from sonarkit.eval.fls_seabed import evaluate_seabed

    res = evaluate_seabed(12, seed=3)
    d, m = res["variants"]["default"], res["variants"]["median_background"]
    assert d["ground_frames"] == 12
    # the lowest mode finds the ground the median swallowed
    assert d["ground_good_or_excellent"] >= 0.6 and d["ground_good_or_excellent"] >= m["ground_good_or_excellent"] + 0.3
    assert d["obstacle_recall"] >= m["obstacle_recall"]
    assert d["background_explained"] > 0.9
    # the obstacles per display law add up to the whole, and the table shows them
    from sonarkit.eval.fls_seabed import seabed_table

    by = d["obstacles_by_display"]
    assert set(by) <= {"linear", "log"} and sum(v["frames"] for v in by.values()) == 12
    assert sum(v["n"] for v in by.values()) == d["obstacles_true"]
    assert sum(v["found"] for v in by.values()) == d["obstacles_found"]
    assert sum(v["detected"] for v in by.values()) == d["obstacles_detected"]
    for v in by.values():
        assert v["false_per_frame"] == pytest.approx((v["detected"] - v["detected_correct"]) / v["frames"])
    if len(by) == 2:
        assert "| linear |" in seabed_table(res) and "false obstacles a frame" in seabed_table(res)


def test_lowest_mode_background_leaves_a_saturated_bed_out():
    """A bearing 84 % saturated (a bright bed clipped at 255 on a linear display) and 16 % water:
    the saturation had been the lowest mode reaching a fifth of the highest, so the water's level
    came out as 255 and the ground vanished there (42 bearings of a second-simulator frame). Left
    out, the water's level is found; a bearing unclipped is as it was."""
    rng = np.random.default_rng(5)
    nb, nr = 32, 461
    img = (50 + 5 * rng.standard_normal((nb, nr))).astype(np.float32)
    img[:16, 75:] = 255.0                                            # half the bearings clipped
    img[16:, 75:] = np.clip(150 + 30 * rng.standard_normal((16, nr - 75)), 1, 254)
    bearings = np.linspace(-0.8, 0.8, nb)
    got = fit_background_robust([img], bearings=bearings, smoothed=True,
                                params=BackgroundParams(robust_level="lowest_mode"))
    # (75 water values a bearing: each bearing's mode is noisy, the running median across them not)
    assert np.all(np.abs(got.mu[:16] - 50) < 6) and np.all(got.sigma[:16] < 12), got.mu[:16]   # (its sigma: 5)
    assert np.all(np.abs(got.mu[16:] - 50) < 6)
    # a bearing of saturation only, or nearly: nothing else to take, its level the clip's
    img[:4, :] = 255.0
    got = fit_background_robust([img], bearings=bearings, smoothed=True,
                                params=BackgroundParams(robust_level="lowest_mode", bearing_window=1))
    assert np.all(got.mu[:4] > 250)


def test_lowest_mode_background_of_a_few_integer_levels_is_no_saturation():
    """Rows of a few integer levels (raw counts, unsmoothed) hold a fifth of their values at the
    top level: that is no saturation, and the spread stays the rows' own (a tenth had been enough to
    drop the top level and double the spread)."""
    rng = np.random.default_rng(3)
    img = np.rint(10 + 0.6 * rng.standard_normal((200, 300))).astype(np.float32)
    got = fit_background_robust([img], bearings=np.linspace(-0.8, 0.8, 200), smoothed=True,
                                params=BackgroundParams(robust_level="lowest_mode", bearing_window=1))
    top = (img == img.max(axis=1, keepdims=True)).mean(axis=1)       # each row's share at its top level
    fired = top >= 0.1                                                # (what the tenth took for saturation)
    assert fired.sum() > 10 and np.all(got.sigma[fired] < 0.8), got.sigma[fired]
    assert np.all(np.abs(got.mu - 10) < 0.5)


def test_random_seabeds_vary():
    rng = np.random.default_rng(0)
    scenes = [random_seabed(rng) for _ in range(30)]
    assert {s.display for s in scenes} == {"linear", "log"} and {s.speckle for s in scenes} == {"rayleigh", "k"}
    assert min(s.altitude_m for s in scenes) < 4 and max(s.altitude_m for s in scenes) > 9
    assert any(len(s.obstacles) == 0 for s in scenes) and any(len(s.obstacles) >= 3 for s in scenes)


def test_an_obstacle_as_clipped_as_its_bed_stands_out_by_nothing():
    """The truth's contrast is measured on the display the chain sees: a box 20 dB over a bright
    bed on a linear 8-bit display is clipped with the bed around it and stands out by under 3
    sigmas, the same scene on a log display by far more; the contrast's own speckle draws leave
    the frame as it was."""
    kw = dict(altitude_m=5.0, tilt=math.radians(8.0), range_max_m=60.0, texture_db=0.5, bed_db=25.0,
              background_counts=45.0, obstacles=((40.0, 0.0, 3.0, 1.0, 20.0),))
    f_lin, _, ids, t_lin = render_seabed(SeabedScene(display="linear", **kw), np.random.default_rng(1))
    _, _, _, t_log = render_seabed(SeabedScene(display="log", **kw), np.random.default_rng(1))
    box = ids == 1
    assert (f_lin.polar[box] >= 255).mean() > 0.9                    # the box clipped ...
    c_lin, c_log = t_lin["obstacles"][0]["contrast_sigma"], t_log["obstacles"][0]["contrast_sigma"]
    assert c_lin < 3.0 < c_log, (c_lin, c_log)
    f2, _, _, _ = render_seabed(SeabedScene(display="linear", **kw), np.random.default_rng(1))
    assert np.array_equal(f2.polar, f_lin.polar)


def test_cli_eval_fls_seabed(capsys, tmp_path):
    code, out, err = run(["eval", "fls-seabed", "--frames", "3", "--seed", "2", "--json", "--out", str(tmp_path / "o")],
                         capsys)
    assert code in (0, None)
    doc = json.loads(out)
    assert doc["variants"]["default"]["ground_frames"] == 3
    d = doc["variants"]["default"]
    assert d["obstacles_detectable"] <= d["obstacles_true"] and d["obstacles_found_detectable"] <= d["obstacles_found"]
    assert json.loads((tmp_path / "o" / "eval_fls_seabed.json").read_text())["seed"] == 2
    code, out, err = run(["eval", "fls-seabed", "--frames", "0"], capsys)
    assert one_line_error(code, err)


def test_lowest_mode_follows_the_waters_ring_down():
    """The water brighter near the sonar (a ring-down: +60 % decaying over 25 bins), the bed over the
    far 60 % of every bearing: with the water's range profile its pixels stay background, without it
    the ring-down's are left out."""
    from sonarkit.fls.background import background_inside

    rng = np.random.default_rng(5)
    nb, nr = 64, 400
    ring = 1 + 0.6 * np.exp(-np.arange(nr) / 25.0)
    water = (20 + 1.5 * rng.standard_normal((nb, nr))) * ring[None, :]
    img = water.copy()
    img[:, 160:] = 70 + 8 * rng.standard_normal((nb, nr - 160))
    img = np.clip(img, 1, 255).astype(np.float32)
    b = np.linspace(-0.8, 0.8, nb)
    with_p = fit_background_robust([img], bearings=b, smoothed=True, params=BackgroundParams(robust_level="lowest_mode"))
    without = fit_background_robust([img], bearings=b, smoothed=True,
                                    params=BackgroundParams(robust_level="lowest_mode", range_profile=False))
    assert with_p.profile is not None and without.profile is None
    w_in = background_inside(img, with_p)[:, :160].mean()
    wo_in = background_inside(img, without)[:, :160].mean()
    assert w_in > 0.95 and w_in > wo_in + 0.1
    assert background_inside(img, with_p)[:, 160:].mean() < 0.01          # the bed is not background


def test_lowest_mode_holds_with_a_few_saturated_16_bit_pixels():
    """A 16-bit bearing of N(300, 50) with 20 pixels at 65535: the span is taken again up to the
    99.5th percentile, so the water's mode is not squeezed into a few bins."""
    from sonarkit.fls.background import _lowest_mode_rows

    rng = np.random.default_rng(0)
    for mu, sg in ((300.0, 50.0), (100.0, 10.0), (50.0, 5.0)):
        x = rng.normal(mu, sg, (1, 4600))
        x[0, :20] = 65535
        m, s = _lowest_mode_rows(np.ascontiguousarray(x), 0.5)
        assert abs(m[0] - mu) < 0.15 * sg and abs(s[0] - sg) < 0.15 * sg


def test_lowest_mode_of_a_bearing_of_water_alone_is_not_biased_low():
    """461 values of water alone (a frame's bearing with no bed): the estimate's median within
    0.1 sigma of the truth and its 5th percentile within 0.4 sigma (noisy histogram flanks)."""
    from sonarkit.fls.background import _lowest_mode_rows

    rng = np.random.default_rng(1)
    m, s = _lowest_mode_rows(np.ascontiguousarray(rng.normal(100.0, 10.0, (300, 461))), 0.5)
    assert abs(np.median(m) - 100.0) < 1.0 and np.percentile(m, 5) > 96.0
    assert abs(np.median(s) - 10.0) < 1.0


def test_water_clipped_at_a_log_displays_floor_is_told_by_the_floor():
    """A log display whose zero lies above the water's level leaves most of the water at its floor
    (the second simulator's development seed 3, frame 3: two thirds of the water at count 1). The
    lowest mode's sigma, read below the mode, is squeezed against the floor (0.69 counts), and the
    bed's edge was found in the water (61 % of the water taken for ground). The cells whose
    neighbourhood is a quarter at the floor are the water; their upper spread floors the sigma."""
    from sonarkit.eval.fls_seabed import make_seabed_set
    from sonarkit.fls.background import display_floor, floor_clipped_rows, floor_water_spread, smooth
    from sonarkit.fls.model import default_model
    from sonarkit.fls.pipeline import ClassifyParams, classify_frame

    ss = make_seabed_set(4, 3)
    f, lab = ss.frames[3], ss.labels[3]
    water = lab == LABELS["background"]
    assert ss.truth[3]["display"] == "log" and np.mean(f.polar[water] == 1) > 0.5
    assert floor_clipped_rows(f.polar).mean() > 0.9
    s = smooth(f.polar)
    up = np.percentile(s[water], 84) - np.percentile(s[water], 50)       # the water's upper spread
    got = floor_water_spread([f.polar], [s])
    assert got is not None and 0.7 * up < got < 1.3 * up, (got, up)
    p = BackgroundParams(robust_level="lowest_mode")
    with_raw = fit_background_robust([s], bearings=f.bearings, smoothed=True, params=p, raw=[f.polar])
    without = fit_background_robust([s], bearings=f.bearings, smoothed=True, params=p)
    assert np.median(without.sigma) < 0.3 * up <= 0.7 * up < np.median(with_raw.sigma)
    assert np.array_equal(with_raw.mu, without.mu)                       # the level stays the mode's
    # the range profile is fitted on the lowest mode's own spread; the profiled test's is floored
    assert np.array_equal(with_raw.profile, without.profile)
    assert np.all(with_raw.sigma_p >= without.sigma_p) and np.median(with_raw.sigma_p) > 2 * np.median(without.sigma_p)
    # the chain (the frame's own background): the water is no longer taken for ground, and most of
    # the bed is not labelled water (a first version fitted the range profile on the floored
    # spread: 79 % of the bed became background, against 7 % before; now 18.5 %)
    r = classify_frame(f, default_model(), ClassifyParams())
    g = r.ground_mask
    bed = lab == LABELS["ground"]
    assert g[water].mean() < 0.1 and g[bed].mean() > 0.9
    assert (r.labels[bed] == LABELS["background"]).mean() < 0.25
    # one NaN cell (a float TIFF) leaves the spread finite, and the whole background with it
    y = f.polar.copy()
    y[0, -1] = np.nan
    m = fit_background_robust([smooth(y)], bearings=f.bearings, smoothed=True, params=p, raw=y)
    assert np.isfinite(m.sigma).all() and abs(np.median(m.sigma) - np.median(with_raw.sigma)) < 0.5
    # a few stray cells under the floor (a fan picture's blended edges) do not hide it
    y2 = np.where(f.polar > 0, f.polar + 1, 0).astype(np.float32)    # the floor at count 2
    y2[500, 200] = 1.0
    y2[10, 5:40] = 0.5
    assert display_floor(y2) == 2.0 and floor_clipped_rows(y2).mean() > 0.9
    assert floor_water_spread([y2], [smooth(y2)]) is not None
    # nor do a fan picture's blended edges (the frame drawn as an 8-bit fan picture with its floor at
    # 2 and read back through its geometry: 0.28 % of the cells under the floor, most of them on
    # the outermost bearings and bins, which the floor's sample had read four times too often)
    import math

    from sonarkit.core.fls import fan_to_cartesian
    from sonarkit.io.fls_image import _fan_frame, parse_sidecar

    ci = fan_to_cartesian(f, polar=np.where(f.polar > 0, f.polar + 1, 0).astype(np.float32), height_px=333)
    img = np.clip(np.round(ci.image), 0, 255).astype(np.uint8)
    h, w = img.shape
    fov = math.degrees(f.bearings[-1] - f.bearings[0] + np.median(np.diff(f.bearings)))
    rmax = float(f.ranges[-1] + (f.ranges[1] - f.ranges[0]) / 2)
    fan = _fan_frame(img, parse_sidecar({"layout": "fan", "fov_deg": fov, "range_min_m": 0.0, "range_max_m": rmax,
                                         "apex_px": [w / 2, h], "px_per_m": h / rmax}), "fan.png").polar
    assert 0.1 < np.mean(fan[fan > 0] < 2) * 100 < 1.0
    assert display_floor(fan) == 2.0 and floor_clipped_rows(fan).mean() > 0.75
    assert floor_water_spread([fan], [smooth(fan)]) is not None
    # frames without data (a recording's blank pings) count no bearing for or against the rule
    z = np.zeros_like(f.polar)
    assert floor_water_spread([f.polar] + [z] * 6, [s] + [z] * 6) == pytest.approx(got)
    with pytest.raises(ValueError):
        floor_water_spread([f.polar, f.polar], [s])
    # the set's other frames (linear displays) are not floor-clipped: their estimates unchanged
    for f2 in ss.frames[:3]:
        s2 = smooth(f2.polar)
        assert floor_water_spread([f2.polar], [s2]) is None
        a = fit_background_robust([s2], bearings=f2.bearings, smoothed=True, params=p, raw=[f2.polar])
        c = fit_background_robust([s2], bearings=f2.bearings, smoothed=True, params=p)
        assert np.array_equal(a.sigma, c.sigma) and np.array_equal(a.mu, c.mu)
    with pytest.raises(ValueError):
        fit_background_robust([s], bearings=f.bearings, smoothed=True, params=p, raw=[f.polar[:, :100]])


def test_log_display_onset_floor_leaves_out_floor_clipped_and_bed_dominated_bearings():
    """A log display's onset level is floored by the background's sigma, one spread on every
    bearing (additive speckle). The median over the bearings had been inflated by bearings that are
    mostly bed (a sonar 2.1 m over it: the bed's mode taken for the water's) and would be squeezed by
    bearings clipped at the display's floor: the 25th percentile over the unclipped bearings. On
    the second simulator's seed 1 frame 7 the ground fit goes from poor to good against the
    annotator's outline (the median: e 621; the new floor: 437)."""
    from dataclasses import replace

    from sonarkit.eval.fls import SimSet, evaluate_set
    from sonarkit.eval.fls_seabed import make_seabed_set
    from sonarkit.fls.ground import EdgeParams, _log_floor_sigma
    from sonarkit.fls.model import default_model
    from sonarkit.fls.pipeline import ClassifyParams, background_params_for
    from sonarkit.fls.background import floor_clipped_rows, smooth

    ss = make_seabed_set(8, 1)
    i = 7
    f = ss.frames[i]
    assert ss.truth[i]["display"] == "log" and ss.truth[i]["altitude_m"] < 3
    model, P = default_model(), ClassifyParams()
    s = smooth(f.polar)
    bg = fit_background_robust([s], bearings=f.bearings, smoothed=True, params=background_params_for(model, f, P))
    new = _log_floor_sigma(f.polar, bg.sigma, EdgeParams())
    assert new < 0.9 * np.median(bg.sigma)                                          # (9.1 against 11.1)
    one = SimSet([f], ss.labels[i:i + 1], ss.ids[i:i + 1], [ss.truth[i]], None)
    e_new = evaluate_set(one, model, P)["rows"][0]["ground_e"]
    old = replace(P, edge=EdgeParams(log_sigma_quantile=50.0, floor_share=2.0))    # the median of all
    assert _log_floor_sigma(f.polar, bg.sigma, old.edge) == pytest.approx(np.median(bg.sigma))
    e_old = evaluate_set(one, model, old)["rows"][0]["ground_e"]
    assert e_new < 500 <= e_old, (e_new, e_old)
    # floor-clipped bearings are left out; with too few left, the median of all
    raw = f.polar.copy()
    raw[:800] = np.where(raw[:800] > 0, np.minimum(raw[:800], 1.0), 0)              # 800 bearings at the floor
    assert floor_clipped_rows(raw)[:800].all()
    sg = np.asarray(bg.sigma, float).copy()
    sg[:800] = 0.5
    assert _log_floor_sigma(raw, sg, EdgeParams()) == pytest.approx(np.median(sg))
    sg2 = np.asarray(bg.sigma, float).copy()
    sg2[:200] = 0.5                                                                  # squeezed, and clipped
    raw2 = f.polar.copy()
    raw2[:200] = np.where(raw2[:200] > 0, 1.0, 0)
    assert _log_floor_sigma(raw2, sg2, EdgeParams()) == pytest.approx(np.percentile(sg2[200:], 25))


def test_floor_clipped_rows_of_linear_speckle_and_of_no_data():
    """Rayleigh speckle on a linear display, even a dark one, leaves well under a tenth of a
    bearing at its lowest count: not flagged. Cells outside the fan (0) are not counted."""
    from sonarkit.fls.background import floor_clipped_rows
    from sonarkit.fls.ground import EdgeParams

    rng = np.random.default_rng(8)
    a = np.sqrt(rng.exponential(1.0, (64, 400)))
    raw = np.clip(np.rint(15 * a / 0.886), 1, 255).astype(np.float32)
    raw[:, :40] = 0                                                      # outside the fan
    assert not floor_clipped_rows(raw).any()
    raw[:8, 40:] = 1                                                     # eight bearings at the floor
    got = floor_clipped_rows(raw)
    assert got[:8].all() and not got[8:].any()
    assert not floor_clipped_rows(np.zeros((5, 10), np.float32)).any()
    with pytest.raises(ValueError):
        floor_clipped_rows(np.zeros((2, 3, 4)))
    with pytest.raises(ValueError):
        EdgeParams(log_sigma_quantile=101.0)
    with pytest.raises(ValueError):
        EdgeParams(floor_share=float("nan"))
