"""The forward-looking sonar simulator (sonarkit.sim.fls): determinism, labels consistent with the
image, interference rates, obstacle truth, background frames, the file round trip."""

import json
import math

import numpy as np
import pytest

from sonarkit.core.fls import LABELS
from sonarkit.sim import fls
from sonarkit.sim.fls_params import Obstacle, SensorParams, draw_params

SMALL = SensorParams(n_beams=256, n_bins=200)


def test_shape_and_determinism():
    a, ta = fls.simulate_set(3, seed=4)
    b, tb = fls.simulate_set(3, seed=4)
    assert a[0].polar.shape == (1024, 461) and a[0].polar.dtype == np.float32
    assert 0 <= a[0].polar.min() and a[0].polar.max() <= 255
    assert math.isclose(math.degrees(a[0].fov), 95.0, rel_tol=1e-6) and abs(a[0].range_max - 90.0) < 1e-6
    for x, y, s, t in zip(a, b, ta, tb):
        assert np.array_equal(x.polar, y.polar) and np.array_equal(s["labels"], t["labels"])
    c, _ = fls.simulate_set(1, seed=5)
    assert not np.array_equal(a[0].polar, c[0].polar)


def test_labels_consistent_with_image():
    frames, truths = fls.simulate_set(8, seed=1, sensor=SMALL, modem_rate=0.0, pulse_rate=0.0)
    for f, t in zip(frames, truths):
        lab = t["labels"]
        assert set(np.unique(lab)) <= set(LABELS.values())
        bg, gr = lab == LABELS["background"], lab == LABELS["ground"]
        assert bg.sum() > 0 and gr.sum() > 100
        assert f.polar[gr].mean() > f.polar[bg].mean()
        on = t["ground_onset_m"]
        # no ground nearer than the bed itself (the nadir return through the side lobes at r = h
        # is the earliest), and the main-lobe onset is finite on the beam axis
        first = np.array([f.ranges[np.argmax(r)] if r.any() else np.inf for r in gr])
        assert first.min() > t["altitude_m"] - 1.0 - 0.2 * t["params"].relief_m * 10
        assert np.isfinite(on[len(on) // 2])


def _wall_frame(seed=0):
    p = draw_params(np.random.default_rng(seed), site="silver_strand", vary=False, modem=False, pulse=False)
    from dataclasses import replace
    p = replace(p, altitude_m=4.0, ground_snr_db=15.0, relief_m=0.0, ripple=0.0,
                obstacles=(Obstacle("rock", 30.0, 0.0, size_m=3.0, width_m=3.0, height_m=2.0, strength=3.0),))
    return p


def test_obstacle_truth_and_shadow():
    p = _wall_frame()
    f, t = fls.simulate_frame(np.random.default_rng(1), p)
    (o,) = t["obstacles"]
    ids, lab = t["obstacle_ids"], t["labels"]
    assert o["visible"] and o["n_px"] == int((ids == 1).sum()) > 0
    assert np.all(lab[ids == 1] == LABELS["obstacle"]) and (ids > 0).sum() == (lab == LABELS["obstacle"]).sum()
    bb = o["bbox"]
    rows, cols = np.nonzero(ids == 1)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (bb["beam0"], bb["beam1"], bb["bin0"], bb["bin1"])
    assert abs(o["bearing_deg"]) < 1e-6 and 29 < o["range_m"] < 31 and o["height_m"] == 2.0
    assert o["area_m2"] > 0
    # the shadow behind the rock is darker than the ground beside it at the same ranges
    rb = slice(bb["bin1"] + 2, bb["bin1"] + 25)
    mid = (bb["beam0"] + bb["beam1"]) // 2
    shadow = f.polar[mid - 3:mid + 3, rb].mean()
    beside = np.r_[f.polar[mid - 80:mid - 60, rb].ravel(), f.polar[mid + 60:mid + 80, rb].ravel()].mean()
    assert shadow < 0.7 * beside
    assert f.polar[ids == 1].mean() > beside


def test_interference_rates_and_forcing():
    n = 200
    _, tr = fls.simulate_set(n, seed=3, sensor=SMALL, modem_rate=0.3, pulse_rate=0.1)
    m = np.mean([t["modem"] for t in tr]); pu = np.mean([t["pulse"] for t in tr])
    assert abs(m - 0.3) < 0.1 and abs(pu - 0.1) < 0.06
    for t in tr:
        assert t["modem"] == bool((t["labels"] == LABELS["modem"]).any())
        assert t["pulse"] == bool((t["labels"] == LABELS["pulse"]).any())
    _, tr = fls.simulate_set(20, seed=3, sensor=SMALL, modem_rate=0.25, pulse_rate=0.1, exact_rates=True)
    assert sum(t["modem"] for t in tr) == 5 and sum(t["pulse"] for t in tr) == 2


def test_modem_and_pulse_brighter_than_background():
    rng = np.random.default_rng(2)
    p = draw_params(rng, site="shell_island", modem=True, pulse=True)
    f, t = fls.simulate_frame(rng, p)
    lab = t["labels"]
    bg = f.polar[lab == LABELS["background"]].mean()
    assert f.polar[lab == LABELS["modem"]].mean() > bg and f.polar[lab == LABELS["pulse"]].mean() > bg
    assert (lab == LABELS["modem"]).mean() > 0.1


def test_background_frames_only_background():
    frames, truths = fls.simulate_set(4, seed=2, kind="background", sensor=SMALL, modem_rate=1.0, pulse_rate=1.0)
    for f, t in zip(frames, truths):
        assert np.all(t["labels"] == LABELS["background"]) and not t["modem"] and not t["pulse"]
        assert t["obstacles"] == [] and t["obstacle_ids"] is None


def test_write_round_trip(tmp_path):
    from sonarkit.io.fls_npz import read_fls_npz, read_fls_npz_extras

    res = fls.write_sim_fls(tmp_path / "sim", n_frames=3, seed=7, modem_rate=1.0, pulse_rate=0.0)
    frames = list(read_fls_npz(res["frames"]))
    ex = read_fls_npz_extras(res["frames"])
    ref, tr = fls.simulate_set(3, seed=7, modem_rate=1.0, pulse_rate=0.0)
    assert len(frames) == 3 and ex["labels"].shape == (3, 1024, 461) and ex["labels"].dtype == np.uint8
    assert np.array_equal(frames[1].polar, ref[1].polar) and np.array_equal(ex["labels"][2], tr[2]["labels"])
    doc = json.loads((tmp_path / "sim" / "truth.json").read_text())
    assert [d["index"] for d in doc["frames"]] == [0, 1, 2] and all(d["modem"] for d in doc["frames"])
    for k in ("site", "pulse", "altitude_m", "tilt_deg", "obstacles", "ground_onset_m"):
        assert k in doc["frames"][0]
    assert not list((tmp_path / "sim").glob(".*part"))


def test_unknown_site():
    with pytest.raises(ValueError):
        fls.simulate_set(1, site="atlantis")
    _, t = fls.simulate_set(1, site="LC", sensor=SMALL)
    assert t[0]["site"] == "lovers_cove"


def test_sand_ripples_are_straight_crests_not_rings_of_one_range():
    # crests straight on the bed: in the polar frame a crest's range changes with bearing, so the
    # ripple pattern of the edge bearings is not the centre bearing's (rings of one range on every
    # bearing are a pattern no bed makes, and one a range-coherent interference detector fires on)
    from dataclasses import replace

    from sonarkit.sim.fls_render import _Geom, _bed_textures

    p = draw_params(np.random.default_rng(0), site="silver_strand", vary=False, modem=False, pulse=False)
    p = replace(p, patchiness=0.0, ripple=0.3, ripple_m=2.0)
    g = _Geom(p)
    lags = []
    for seed in range(6):
        refl, _ = _bed_textures(np.random.default_rng(seed), p, g, 0)
        a = refl - refl.mean(axis=1, keepdims=True)
        assert a.std() > 0.1                                   # the ripples are there
        # correlation of each bearing's range profile with the centre bearing's
        c = a @ a[len(a) // 2] / (np.linalg.norm(a, axis=1) * np.linalg.norm(a[len(a) // 2]) + 1e-12)
        lags.append(min(c[0], c[-1]))
    assert min(lags) < 0.5                                     # the edge bearings see other crests


def test_obstacle_roughness_is_random_not_a_checkerboard():
    # a product of sines drew a periodic checkerboard on every rock and wall face (a spatial
    # frequency the modem detector saw); the lattice noise decorrelates within two lattice cells
    from sonarkit.sim.fls_params import Obstacle
    from sonarkit.sim.fls_render import _lattice, _roughness

    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(20):
        o = Obstacle("wall", 0.0, 0.0, size_m=30.0, width_m=30.0, height_m=2.0)
        lat, cell = _roughness(rng, o)
        u = np.arange(-12.0, 12.0, 0.05)
        row = _lattice(lat, cell, u, np.full_like(u, 0.3))
        row = row - row.mean()
        for lag_m in (2.5, 3.5, 5.0):
            k = int(round(lag_m / 0.05))
            c = float(np.corrcoef(row[:-k], row[k:])[0, 1])
            worst = max(worst, abs(c))
    assert worst < 0.5


def test_obstacle_contrast_hand_computed():
    """The truth's contrast: (90th percentile of the object's noise-free amplitude - the surroundings'
    median) / sqrt((median cv)^2 + (1.4826 MAD)^2), over the cells within the margin of its box."""
    from sonarkit.sim.fls_render import obstacle_contrast

    A0 = np.full((20, 40), 10.0, np.float32)
    labels = np.ones(A0.shape, np.uint8)
    ids = np.zeros(A0.shape, np.uint16)
    A0[8:12, 18:22] = 16.0                      # object 1: 6 over a flat 10, speckle cv 0.2 -> 3 sigma
    ids[8:12, 18:22] = 1
    labels[8:12, 18:22] = LABELS["obstacle"]
    c = obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3))
    assert math.isclose(c[1], 6.0 / 2.0, rel_tol=1e-6)
    # a textured surround (half 8, half 12: median 10 or 12 by count, MAD 2) lowers it
    A0[5:15, 15:25][::2] = 8.0
    A0[5:15, 15:25][1::2] = 12.0
    A0[8:12, 18:22] = 16.0
    sur = A0[5:15, 15:25][ids[5:15, 15:25] == 0]
    L = float(np.median(sur))
    T = 1.4826 * float(np.median(np.abs(sur - L)))
    c2 = obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3))
    assert math.isclose(c2[1], (16.0 - L) / math.sqrt((0.2 * L) ** 2 + T ** 2), rel_tol=1e-5) and c2[1] < c[1]
    # the display's saturation caps both: at 14 the object shows 4 over the flat 10 (2 sigma), at
    # 10 (the bed itself saturated) it stands out by nothing
    A0[5:15, 15:25] = 10.0
    A0[8:12, 18:22] = 16.0
    assert math.isclose(obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3), saturation=14.0)[1], 2.0, rel_tol=1e-6)
    assert obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3), saturation=10.0)[1] == 0.0
    assert math.isclose(obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3), saturation=99.0)[1], 3.0, rel_tol=1e-6)
    # a bed above the saturation is capped too: the object shows as the bed does (8 and 8)
    assert obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3), saturation=8.0)[1] == 0.0
    # interference cells are not surroundings; nothing left: no contrast
    labels[:] = LABELS["modem"]
    labels[ids == 1] = LABELS["obstacle"]
    assert obstacle_contrast(A0, labels, ids, cv=0.2, margin=(3, 3)) == {}


@pytest.mark.parametrize("display", ["linear", "log"])
def test_display_saturation_is_where_the_display_reaches_its_top_count(display):
    from dataclasses import replace

    from sonarkit.sim.fls_render import display_counts, display_saturation

    ss = replace(fls.FLSSimParams().session, display=display, bg_level=30.0, db_scale=3.0)
    gain = 1.7
    a = display_saturation(ss, gain)
    below = 0.995 if display == "linear" else 0.975                  # 1.3 / 0.66 counts under the top
    shown = display_counts(np.array([below * a, 0.9999 * a, a, 1.5 * a], np.float32), ss, gain)
    assert shown[0] <= 254 and shown[1] >= 254 and shown[2] == 255 and shown[3] == 255
    assert display_saturation(replace(ss, bg_level=0.0, db_scale=0.0), gain) == math.inf   # no cap


def test_the_truths_contrast_is_taken_through_the_display(monkeypatch):
    """A bright linear display saturates the near-range bed: the obstacles' and the pulse's contrasts
    (render's truth) are capped there, the frame itself is the same as without the cap."""
    from dataclasses import replace

    from sonarkit.sim import fls_render

    rng = np.random.default_rng(5)
    p = draw_params(rng, site="silver_strand", pulse=True, modem=False, sensor=SMALL)
    p = replace(p, session=replace(p.session, display="linear", bg_level=45.0), gain=2.0, ground_snr_db=25.0,
                obstacles=tuple(Obstacle("rock", r, b, size_m=3.0, width_m=3.0, height_m=2.0, strength=3.0)
                                for r, b in ((12.0, -20.0), (15.0, 0.0), (20.0, 25.0), (60.0, 10.0))))
    f1, t1 = fls.simulate_frame(np.random.default_rng(9), p)
    monkeypatch.setattr(fls_render, "display_saturation", lambda ss, gain: math.inf)
    f2, t2 = fls.simulate_frame(np.random.default_rng(9), p)
    assert np.array_equal(f1.polar, f2.polar)
    pairs = [(a["contrast_sigma"], b["contrast_sigma"]) for a, b in zip(t1["obstacles"], t2["obstacles"])
             if a["contrast_sigma"] is not None]                   # (None: no labelled cells)
    assert len(pairs) >= 2 and all(b is not None and a <= b + 1e-9 for a, b in pairs)
    assert any(a < 0.5 * b for a, b in pairs)                      # a saturated one stands out far less
    assert t1["pulse_band"]["contrast_sigma"] < t2["pulse_band"]["contrast_sigma"]


def test_obstacle_truth_carries_contrast():
    p = _wall_frame()
    f, t = fls.simulate_frame(np.random.default_rng(1), p)
    (o,) = t["obstacles"]
    assert o["contrast_sigma"] is not None and o["contrast_sigma"] > 3      # a strong rock on a smooth bed
    from dataclasses import replace
    faint = replace(p, obstacles=(replace(p.obstacles[0], strength=0.05),))
    _, t2 = fls.simulate_frame(np.random.default_rng(1), faint)
    (o2,) = t2["obstacles"]
    assert o2["contrast_sigma"] is None or o2["contrast_sigma"] < o["contrast_sigma"]


def test_ground_visible_on_the_smoothed_frame_holds_the_labelled_ground():
    """``ground_visible`` asks for 3 sigmas of the *smoothed* frame's speckle: every labelled ground
    cell is in it, no obstacle cell is, and it reaches farther than the per-pixel labels."""
    frames, truths = fls.simulate_set(6, seed=3, sensor=SMALL, modem_rate=0.0, pulse_rate=0.0)
    more = 0
    for t in truths:
        gv, lab = t["ground_visible"], t["labels"]
        assert gv is not None and gv.shape == lab.shape and gv.dtype == bool
        assert gv[lab == LABELS["ground"]].all()
        assert not gv[lab == LABELS["obstacle"]].any()
        more += int(gv.sum()) - int((lab == LABELS["ground"]).sum())
    assert more > 0
    _, tb = fls.simulate_set(2, seed=3, sensor=SMALL, kind="background")
    assert all(t["ground_visible"] is None or not t["ground_visible"].any() for t in tb)


def test_pulse_contrast_hand_computed():
    """The pulse's contrast per part: the median over the part's cells of its amplitude over the
    speckle sigma (noise-free amplitude x cv) of what it is seen against; the stronger part's is the
    frame's."""
    from sonarkit.sim.fls_params import PulseParams
    from sonarkit.sim.fls_render import pulse_contrast

    nb, nw = 40, 10
    A0 = np.full((nb, nw), 10.0, np.float32)
    A0[30:] = 40.0                                  # the bottom part lies on a bright bed
    Ap = np.zeros((nb, nw), np.float32)
    Ap[:10] = 6.0                                   # top 10 bearings: 6 over 10 x 0.2 -> 3 sigma
    Ap[30:] = 4.0                                   # bottom 10: 4 over 40 x 0.2 -> 0.5 sigma
    pp = PulseParams(top_rows=10, bottom_rows=10)
    c = pulse_contrast(Ap, A0, 0.2, pp)
    assert math.isclose(c["top"], 3.0, rel_tol=1e-6) and math.isclose(c["bottom"], 0.5, rel_tol=1e-6)
    assert c["max"] == c["top"]
    c = pulse_contrast(Ap, A0, 0.2, PulseParams(top_rows=0, bottom_rows=10))
    assert c["top"] is None and math.isclose(c["max"], 0.5, rel_tol=1e-6)
    assert pulse_contrast(Ap, A0, 0.0, pp)["max"] is None
    # under the display's saturation a pulse counts by what it adds below it: at 13 the top's 6
    # over 10 shows 3 (1.5 sigma); the bottom's bed (40) is saturated: nothing
    c = pulse_contrast(Ap, A0, 0.2, pp, saturation=13.0)
    assert math.isclose(c["top"], 1.5, rel_tol=1e-6) and c["bottom"] == 0.0 and c["max"] == c["top"]
    assert pulse_contrast(Ap, A0, 0.2, pp, saturation=1e6) == pulse_contrast(Ap, A0, 0.2, pp)


def test_pulse_truth_carries_contrast_and_leaves_the_frame_unchanged():
    """A pulse frame's truth carries its contrast (stronger for a stronger pulse); recording it
    draws nothing from the random stream, so the frames are those rendered without it."""
    from dataclasses import replace

    rng = np.random.default_rng(5)
    p = draw_params(rng, site="silver_strand", pulse=True, modem=False, sensor=SMALL)
    f1, t1 = fls.simulate_frame(np.random.default_rng(9), p)
    pb = t1["pulse_band"]
    assert pb["contrast_sigma"] is not None and pb["contrast_sigma"] > 0
    assert pb["contrast_sigma"] == max(v for v in (pb["contrast_top"], pb["contrast_bottom"]) if v is not None)
    strong = replace(p, pulse=replace(p.pulse, level=4 * p.pulse.level))
    f2, t2 = fls.simulate_frame(np.random.default_rng(9), strong)
    # four times the amplitude: four times the contrast where the display does not saturate, less
    # where it does (the contrast counts what the display shows)
    assert pb["contrast_sigma"] < t2["pulse_band"]["contrast_sigma"] <= 4 * pb["contrast_sigma"] * (1 + 1e-3)
    # the same random draws: outside the pulse's band the two frames are the same
    c0, c1 = pb["bin0"], pb["bin1"]
    assert np.array_equal(f1.polar[:, :max(0, c0 - 3)], f2.polar[:, :max(0, c0 - 3)])
    assert not np.array_equal(f1.polar[:, c0:c1], f2.polar[:, c0:c1])
    assert fls.simulate_frame(np.random.default_rng(9), replace(p, pulse=None))[1]["pulse_band"] is None
