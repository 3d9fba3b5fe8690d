"""The evidence obstacle detector (issue 9): a cluster is an obstacle by its peak contrast over the
local ground model, by a weaker peak with a shadow behind it on the fitted ground, or by a large
summed echo whatever its peak; then its evidence (the summed echo against the frame's dynamic
range, or in local sigmas) must reach a floor."""

import math
from dataclasses import replace

import numpy as np
import pytest

from sonarkit.core.fls import FLSFrame
from sonarkit.fls.background import BackgroundModel, smooth
from sonarkit.fls.obstacles import ObstacleParams, fan_area_m2, local_level, obstacle_stage, significant_clusters

NB, NR = 256, 300


def _frame(polar):
    b = np.deg2rad(np.linspace(-45, 45, NB))
    r = 2.0 + (np.arange(NR) + 0.5) * 0.1          # 2-32 m, 0.1 m bins
    return FLSFrame(np.asarray(polar, np.float32), b, r)


def _ground(seed=0, level=60.0):
    """A speckled ground (Rayleigh amplitude, smoothed as the chain smooths) over the whole frame."""
    rng = np.random.default_rng(seed)
    return level * np.sqrt(rng.standard_exponential((NB, NR))) / 0.886


def _bg():
    return BackgroundModel(np.full(NB, 5.0), np.full(NB, 1.0), np.deg2rad(np.linspace(-45, 45, NB)))


def _run(polar, gmask=None, params=ObstacleParams(detector="evidence")):
    f = _frame(polar)
    s = smooth(f.polar)
    observed = np.ones(s.shape, bool)
    gm = np.ones(s.shape, bool) if gmask is None else gmask
    return obstacle_stage(f, s, _bg(), observed, gm, None, params)


def _hits(olab, rows, cols):
    return bool((olab[rows, cols] > 0).any())


def test_a_bright_blob_over_speckled_ground_is_found():
    img = _ground()
    img[120:130, 150:158] *= 3.0                      # a compact echo three times the ground's
    obs, olab, _ = _run(img)
    assert _hits(olab, slice(120, 130), slice(150, 158))


def test_plain_ground_as_bright_as_its_surroundings_gives_no_obstacle():
    for seed in range(3):
        img = _ground(seed)
        img[100:140, 100:160] *= 1.05                 # a patch at the surroundings' level (5 %)
        obs, olab, _ = _run(img)
        assert not _hits(olab, slice(100, 140), slice(100, 160)), seed


def test_the_old_cell_rule_finds_speckle_the_evidence_rule_rejects():
    """The cell-level rule (3 sigma, 30 cells after an opening) is the baseline; on a strongly
    speckled ground (K-like: a Rayleigh field times a coarse texture) the evidence rule must give no
    more false obstacles than it."""
    rng = np.random.default_rng(7)
    tex = np.kron(rng.gamma(1.5, 1 / 1.5, (NB // 8, NR // 8 + 1)), np.ones((8, 8)))[:, :NR]
    img = _ground(7) * np.sqrt(tex)
    new, _, _ = _run(img)
    old, _, _ = _run(img, params=ObstacleParams(detector="old"))
    assert len(new) <= len(old)


def _faint_blob_with_or_without_shadow(shadow):
    img = _ground(3)
    f = _frame(img)
    s = smooth(f.polar)
    lv = local_level(s, _bg())
    L, S = lv.at(np.array([125]), np.array([150]))
    # a blob whose peak over the local level is between k_peak_shadow (4) and k_peak (6) sigmas
    img[122:128, 146:152] = float(L[0] + 6.5 * S[0])
    if shadow:
        img[122:128, 154:175] = 5.0                   # the bed behind it not ensonified: background level
    return img


def _significant(img, ground=True, p=ObstacleParams(detector="evidence")):
    """``significant_clusters`` on ``img`` (smoothed, local level, candidates at ``k_low``), the
    whole frame fitted ground or none: ``(smoothed, level, candidates, keep, info)``."""
    f = _frame(img)
    s = smooth(f.polar)
    lv = local_level(s, _bg())
    cand = lv.exceeds(s, p.k_low, np.ones(s.shape, bool))
    keep, info = significant_clusters(cand, f, s, lv, np.full(s.shape, bool(ground)), p)
    return s, lv, cand, keep, info


def test_a_shadow_behind_a_faint_echo_raises_its_support():
    p = ObstacleParams(detector="evidence")
    res = {}
    for shadow in (False, True):
        _, _, _, keep, info = _significant(_faint_blob_with_or_without_shadow(shadow), p=p)
        at = bool(keep[122:128, 146:152].any())
        peak = float(info["peak"][0]) if at else math.nan
        res[shadow] = (at, peak, info["shadow"][0] if at else 0.0)
    assert res[True][0], res                          # kept with its shadow
    assert p.k_peak_shadow <= res[True][1] < p.k_peak  # by the shadow rule, not the peak rule
    assert res[True][2] >= p.shadow_share
    assert not res[False][0], res                     # the same echo without a shadow is not


def test_no_shadow_support_without_a_fitted_ground():
    _, _, _, keep, _ = _significant(_faint_blob_with_or_without_shadow(True), ground=False)
    assert not keep[122:128, 146:152].any()


def _straight_wall(img, rows, d_m, bins=2, gain=4.0):
    """A straight wall (in the plane) square-on to the beam axis at ``d_m``, over ``rows``: its
    range ``d / cos(bearing)`` on each bearing, ``bins`` deep."""
    b = np.deg2rad(np.linspace(-45, 45, NB))
    for i in range(*rows):
        j = int(round((d_m / math.cos(b[i]) - 2.0) / 0.1 - 0.5))
        if 0 <= j < NR:
            img[i, j:j + bins] *= gain
    return img


def test_a_wall_two_bins_thick_survives_without_the_opening():
    img = _straight_wall(_ground(5), (60, 200), 22.05)   # a thin wall across 140 beams, 2 bins deep
    obs, olab, _ = _run(img)
    assert _hits(olab, slice(60, 200), slice(199, 230))
    o = [o for o in obs if o["box"][0] <= 130 <= o["box"][1]]
    assert o and o[0]["box"][1] - o[0]["box"][0] >= 60   # one long obstacle, not specks


def test_a_near_wall_square_on_is_not_taken_for_a_ring():
    """The ring rule (a run of range bins lit on a share of the bearings) must not take a straight
    wall for a ring: even 6 m away square-on, its range changes across the swath."""
    img = _straight_wall(_ground(6), (60, 200), 6.0)
    obs, olab, _ = _run(img)
    lit = np.unique(np.nonzero(olab[60:200, 35:70])[0])
    assert len(lit) > 0.8 * 140


def test_min_cells_and_peak_rules_are_honoured():
    img = _ground(1)
    img[120:130, 150:158] *= 3.0
    no_peak = ObstacleParams(detector="evidence", k_peak=1e6, k_peak_min=1e6, k_peak_shadow=1e6)
    _, olab, _ = _run(img, params=replace(no_peak, strong_evidence_fraction=0.0))
    assert not (olab > 0).any()
    # the strong-evidence path keeps what no peak rule passes, and only over its own floor
    _, olab, _ = _run(img, params=replace(no_peak, strong_evidence_fraction=1e-6))
    assert _hits(olab, slice(120, 130), slice(150, 158))
    _, olab, _ = _run(img, params=replace(no_peak, strong_evidence_fraction=0.5))
    assert not (olab > 0).any()
    for p in (ObstacleParams(detector="evidence", min_cells=10_000),
              replace(no_peak, strong_evidence_fraction=1e-6, min_cells=10_000)):
        _, olab, _ = _run(img, params=p)
        assert not (olab > 0).any()
    with pytest.raises(ValueError):
        ObstacleParams(evidence="peak")
    with pytest.raises(ValueError):
        ObstacleParams(min_range_evidence_m2=-0.1)


def _ring_scene(seed=0):
    img = _ground(seed)
    img[:, 80:84] *= 3.0                              # a ring: one range (10-10.4 m), every bearing
    img[40:52, 200:210] *= 3.0                        # a compact echo beyond it
    img[150:162, 80:92] *= 3.0                        # a compact echo on the ring, longer than it
    return img


def test_a_ring_across_the_swath_is_no_obstacle_but_objects_beside_it_are():
    from sonarkit.fls.obstacles import ring_columns

    img = _ring_scene()
    f = _frame(img)
    s = smooth(f.polar)
    lv = local_level(s, _bg())
    cand = lv.exceeds(s, ObstacleParams().k_low, np.ones(s.shape, bool))
    cols = ring_columns(cand, f)
    assert cols[80:84].all() and not cols[:70].any() and not cols[100:].any()
    obs, olab, _ = _run(img)
    rows_with = np.unique(np.nonzero(olab[:, 78:86])[0])
    assert len(rows_with) < 0.2 * NB                  # the ring is not one (before: every bearing)
    assert _hits(olab, slice(40, 52), slice(200, 210))
    assert _hits(olab, slice(150, 162), slice(84, 92))
    # without the rule the ring is an obstacle on nearly every bearing
    _, olab0, _ = _run(img, params=ObstacleParams(detector="evidence", ring_share=0))
    assert len(np.unique(np.nonzero(olab0[:, 78:86])[0])) > 0.8 * NB


def test_the_ring_rule_needs_a_wide_swath_and_a_fitted_ground():
    img = _ring_scene(1)
    # no fitted ground: a circular tank's wall round the sonar is a ring too, and is kept
    f = _frame(img)
    s = smooth(f.polar)
    _, olab, _ = obstacle_stage(f, s, _bg(), np.ones(s.shape, bool), np.zeros(s.shape, bool), None,
                                ObstacleParams(detector="evidence"))
    assert len(np.unique(np.nonzero(olab[:, 78:86])[0])) > 0.8 * NB
    # a narrow sonar (30 degrees) cannot tell a ring from a wall square-on: kept
    b = np.deg2rad(np.linspace(-15, 15, NB))
    fn = FLSFrame(np.asarray(img, np.float32), b, 2.0 + (np.arange(NR) + 0.5) * 0.1)
    sn = smooth(fn.polar)
    bg = BackgroundModel(np.full(NB, 5.0), np.full(NB, 1.0), b)
    _, olab, _ = obstacle_stage(fn, sn, bg, np.ones(sn.shape, bool), np.ones(sn.shape, bool), None,
                                ObstacleParams(detector="evidence"))
    assert len(np.unique(np.nonzero(olab[:, 78:86])[0])) > 0.8 * NB


def _water(seed=3, level=30.0):
    rng = np.random.default_rng(seed)
    return level * np.sqrt(rng.standard_exponential((NB, NR))) / 0.886


def test_coarse_level_sees_past_an_object_wider_than_the_window():
    from sonarkit.fls.obstacles import LocalParams, coarse_level, local_level

    img = _water()
    img[60:200, 80:200] *= 4.0                       # 140 beams x 120 bins: wider than the window
    s = smooth(np.asarray(img, np.float32))
    fine = local_level(s, _bg(), LocalParams())
    coarse = coarse_level(fine, _bg(), 3)
    rows, cols = np.arange(110, 150).repeat(40), np.tile(np.arange(120, 160), 40)
    lf, _ = fine.at(rows, cols)
    lc, _ = coarse.at(rows, cols)
    water = float(np.median(s[:40, :]))
    obj = float(np.median(s[110:150, 120:160]))
    assert abs(np.median(lf) - obj) < 0.25 * obj          # the fine window: the object is its own level
    assert np.median(lc) < water + 0.3 * (obj - water)    # the coarse one: the water's
    # kept cells keep the fine level
    keep = np.zeros(s.shape, bool)
    keep[100:160, 110:170] = True
    lk, _ = coarse_level(fine, _bg(), 3, keep=keep).at(rows, cols)
    assert np.allclose(lk, lf)


def test_whole_objects_grows_a_wide_object_but_adds_no_new_one():
    no_ground = np.zeros((NB, NR), bool)
    p = ObstacleParams(detector="evidence", detect_coarse=0)     # the fine scale alone, then grown
    img = _water()
    img[60:200, 80:200] *= 4.0                       # a wide object: the fine scale finds its rim
    polar = np.asarray(img, np.float32)
    obs0, lab0, _ = _run(polar, gmask=no_ground, params=p)
    obs1, lab1, _ = _run(polar, gmask=no_ground, params=replace(p, grow_coarse=3))
    cov0, cov1 = (lab0[60:200, 80:200] > 0).mean(), (lab1[60:200, 80:200] > 0).mean()
    assert cov0 < 0.6 and cov1 > 0.9, (cov0, cov1)
    assert 1 <= len(obs1) <= len(obs0)
    big = max(obs1, key=lambda o: o["n_pixels"])
    b0, b1, c0, _ = big["box"]                     # beams, bins (inclusive)
    assert b0 <= 64 and b1 >= 195 and c0 <= 84, big["box"]
    # with a contrast floor the grown object is measured against the coarse surroundings and kept
    pc = replace(p, min_contrast_sigma=1.0)
    _, lab4, _ = _run(polar, gmask=no_ground, params=replace(pc, grow_coarse=3))
    assert (lab4[60:200, 80:200] > 0).mean() > 0.9
    # a faint wide object beside a compact bright one: every grown obstacle holds a cell the fine
    # scale found (growth adds no obstacle of its own), and the compact one stays compact
    img = _water()
    img[20:90, 60:220] *= 1.6
    img[170:180, 140:150] *= 8.0
    polar = np.asarray(img, np.float32)
    obs2, lab2, _ = _run(polar, gmask=no_ground, params=p)
    obs3, lab3, _ = _run(polar, gmask=no_ground, params=replace(p, grow_coarse=3))
    for k in range(1, len(obs3) + 1):
        assert (lab2[lab3 == k] > 0).any()
    small2 = lab2[170:180, 140:150].max()
    small3 = lab3[170:180, 140:150].max()
    assert small2 > 0 and small3 > 0
    assert (lab3 == small3).sum() < 3 * (lab2 == small2).sum()


def test_min_evidence_weighs_area_by_contrast():
    """A cluster stays when its area times its mean contrast reaches ``min_evidence_m2`` (sigma
    m2): a blob goes when the floor passes its own evidence and stays just under it; a smaller blob
    twice as bright, of about the same evidence, stays at the same floor, where an area floor at
    the first blob's area drops it."""
    g = _ground()
    rows, cols = slice(128, 134), slice(180, 188)
    g[rows, cols] += 250
    p = ObstacleParams(detector="evidence", evidence="sigma", min_evidence_m2=0.0)
    obs, olab, _ = _run(g, params=p)
    assert _hits(olab, rows, cols)
    o = obs[int(olab[130, 183]) - 1]
    ev = o["area_m2"] * o["contrast_sigma"]
    assert ev > ObstacleParams().min_evidence_m2                     # the default keeps it
    _, lab_hi, _ = _run(g, params=replace(p, min_evidence_m2=1.05 * ev))
    _, lab_lo, _ = _run(g, params=replace(p, min_evidence_m2=0.95 * ev))
    assert not _hits(lab_hi, rows, cols) and _hits(lab_lo, rows, cols)
    # a smaller, brighter blob elsewhere: under the first blob's area, at a comparable evidence
    g2 = _ground()
    r2, c2 = slice(60, 64), slice(100, 106)
    g2[r2, c2] += 700
    obs2, olab2, _ = _run(g2, params=p)
    o2 = obs2[int(olab2[62, 103]) - 1]
    ev2 = o2["area_m2"] * o2["contrast_sigma"]
    assert o2["area_m2"] < o["area_m2"] and ev2 > 0.5 * ev, (o2, o)
    _, lab_e, _ = _run(g2, params=replace(p, min_evidence_m2=0.9 * ev2))
    _, lab_a, _ = _run(g2, params=replace(p, min_area_m2=o["area_m2"]))
    assert _hits(lab_e, r2, c2) and not _hits(lab_a, r2, c2)
    with pytest.raises(ValueError):
        ObstacleParams(min_evidence_m2=-1.0)


def test_range_evidence_weighs_the_echo_against_the_frames_dynamic_range():
    """The default evidence (``evidence`` "range") is a cluster's summed excess over its
    surroundings times the cells' areas, in units of the frame's dynamic range (99.9th percentile
    less median): two blobs of the same size, each three times its surroundings, one on a ground
    three times darker, have about the same evidence in sigmas but a third of it in range units, and
    a floor between them keeps only the bright one (and the dark one too when its sigma evidence
    reaches ``sigma_evidence_fraction`` of the fan). A gain or an offset on the whole frame leaves
    the range evidence as it is."""
    p = ObstacleParams(detector="evidence", min_range_evidence_m2=0.0, strong_evidence_fraction=0.0,
                       sigma_evidence_fraction=0.0)
    img = _ground(3)
    img[:128] /= 3.0                                  # a darker half
    dark, bright = (slice(60, 70), slice(150, 158)), (slice(190, 200), slice(150, 158))
    img[dark] *= 3.0
    img[bright] *= 3.0
    obs, olab, _ = _run(img, params=p)
    assert _hits(olab, *dark) and _hits(olab, *bright)
    od, ob = (obs[int(olab[r.start + 5, c.start + 4]) - 1] for r, c in (dark, bright))
    assert 0.7 < (od["area_m2"] * od["contrast_sigma"]) / (ob["area_m2"] * ob["contrast_sigma"]) < 1.4, (od, ob)
    assert 2.0 < ob["evidence_m2"] / od["evidence_m2"] < 4.5, (od, ob)
    floor = math.sqrt(ob["evidence_m2"] * od["evidence_m2"])
    _, lab2, _ = _run(img, params=replace(p, min_range_evidence_m2=floor))
    assert _hits(lab2, *bright) and not _hits(lab2, *dark)
    # ... unless its sigma evidence reaches sigma_evidence_fraction of the fan (a rope in dark water)
    sig_d = od["area_m2"] * od["contrast_sigma"]
    fan = fan_area_m2(_frame(img))
    for f, kept in ((0.95, True), (1.05, False)):
        _, lab3, _ = _run(img, params=replace(p, min_range_evidence_m2=floor, sigma_evidence_fraction=f * sig_d / fan))
        assert _hits(lab3, *bright) and _hits(lab3, *dark) == kept, f
    # the floor against one obstacle's own evidence, on either side of it
    _, lab_hi, _ = _run(img, params=replace(p, min_range_evidence_m2=1.02 * ob["evidence_m2"]))
    _, lab_lo, _ = _run(img, params=replace(p, min_range_evidence_m2=0.98 * ob["evidence_m2"]))
    assert not _hits(lab_hi, *bright) and _hits(lab_lo, *bright)
    for g, off in ((8.0, 0.0), (1.0, 40.0)):
        obs2, olab2, _ = _run(img * g + off, params=p)
        assert olab2[bright[0].start + 5, bright[1].start + 4] > 0
        o2 = obs2[int(olab2[bright[0].start + 5, bright[1].start + 4]) - 1]
        assert o2["evidence_m2"] == pytest.approx(ob["evidence_m2"], rel=0.02), (g, off)


def test_range_evidence_is_the_same_from_the_evidence_pass_and_from_find_obstacles():
    """The chain's obstacles carry the sums of the evidence pass; ``find_obstacles`` on the same
    clusters sums them itself (as the old detector, the shadow rescue and growing do): the same
    obstacles, range evidence and contrast either way."""
    from sonarkit.fls.obstacles import coarse_level, find_obstacles

    img = _ground(5)
    img[120:130, 150:158] *= 3.0
    img[40:60, 60:64] *= 2.0
    f = _frame(img)
    s = smooth(f.polar)
    gm = np.ones(s.shape, bool)
    p = ObstacleParams(detector="evidence", min_range_evidence_m2=0.0, sigma_evidence_fraction=0.0)
    obs, olab, _ = obstacle_stage(f, s, _bg(), np.ones(s.shape, bool), gm, None, p)
    assert len(obs) >= 1
    level = coarse_level(local_level(s, _bg()), _bg(), p.detect_coarse, keep=gm)
    keep = (olab > 0).astype(np.uint8)
    obs2, olab2 = find_obstacles(keep, f, s, gm, float("nan"), replace(p, open_px=0, min_pixels=1), None, _bg(),
                                 level=level, components=(int(olab.max()) + 1, olab))
    assert np.array_equal(olab2, olab) and len(obs2) == len(obs)
    for a, b in zip(obs, obs2):
        assert b["evidence_m2"] == pytest.approx(a["evidence_m2"], rel=1e-9)
        assert b["contrast_sigma"] == pytest.approx(a["contrast_sigma"], rel=1e-9)


def test_the_dynamic_range_is_measured_over_the_cells_with_data():
    """Cells of 0 (no data: outside a fan's picture) do not count: a frame with a third of its
    cells empty has the dynamic range of its other cells, not the lower median's larger one."""
    s = smooth(_ground(7))
    cut = s.copy()
    cut[:, :100] = 0.0
    lv = local_level(cut, _bg())
    bb, br = lv.bb, lv.br
    d = cut[bb // 2::bb, br // 2::br].ravel()            # the decimated cells it measures on
    seen = np.sort(d[d > 0])
    want = seen[int(0.999 * (len(seen) - 1))] - seen[int(0.5 * (len(seen) - 1))]
    srt = np.sort(d)
    with_empty = srt[int(0.999 * (len(d) - 1))] - srt[int(0.5 * (len(d) - 1))]
    assert lv.dynamic_range == pytest.approx(want, rel=1e-3)
    assert with_empty > 1.1 * want                       # the empty cells would have pulled the median down
    assert math.isnan(local_level(np.zeros_like(s), _bg()).dynamic_range)


def test_without_a_dynamic_range_the_sigma_evidence_applies():
    """A level that knows no dynamic range (built by hand; a frame flat to its 99.9th percentile)
    gives NaN range evidence and the sigma floor; ``evidence`` "sigma" has no strong path."""
    from sonarkit.fls.obstacles import LocalLevel, find_obstacles

    img = _ground(6)
    img[120:130, 150:158] *= 3.0
    f = _frame(img)
    s = smooth(f.polar)
    lv = local_level(s, _bg())
    bare = LocalLevel(lv.level, lv.spread, lv.bb, lv.br, lv.shape, lv.profile, floor=lv.floor)
    assert math.isnan(bare.dynamic_range) and lv.dynamic_range > 0
    cand = lv.exceeds(s, 3.0)
    p = ObstacleParams(detector="evidence", min_evidence_m2=0.0)
    obs, _ = find_obstacles(cand, f, s, None, float("nan"), p, None, _bg(), level=bare)
    assert obs and all(math.isnan(o["evidence_m2"]) for o in obs)
    big = max(o["area_m2"] * o["contrast_sigma"] for o in obs)
    obs_hi, _ = find_obstacles(cand, f, s, None, float("nan"), replace(p, min_evidence_m2=1.01 * big), None, _bg(),
                               level=bare)
    assert obs_hi == []
    # the strong path belongs to the range evidence: "sigma" with no peak rule finds nothing
    no_peak = ObstacleParams(detector="evidence", k_peak=1e6, k_peak_min=1e6, k_peak_shadow=1e6,
                             strong_evidence_fraction=1e-6)
    _, olab, _ = _run(img, params=no_peak)
    assert (olab > 0).any()
    _, olab, _ = _run(img, params=replace(no_peak, evidence="sigma"))
    assert not (olab > 0).any()
    for bad in ({"sigma_evidence_fraction": -0.1}, {"strong_evidence_fraction": -1.0}):
        with pytest.raises(ValueError):
            ObstacleParams(**bad)


def test_two_scale_detection_finds_a_wide_object_whole():
    """The default evidence detector measures each cell against the lower of the fine and the
    coarse surroundings (``detect_coarse`` 3): the wide object the fine scale finds only the rim of
    is found whole, with no more obstacles; on the fitted ground the fine level is kept, so a
    compact echo there is found as before."""
    no_ground = np.zeros((NB, NR), bool)
    img = _water()
    img[60:200, 80:200] *= 4.0
    polar = np.asarray(img, np.float32)
    p = ObstacleParams(detector="evidence")
    assert p.detect_coarse == 3
    obs_f, lab_f, _ = _run(polar, gmask=no_ground, params=replace(p, detect_coarse=0))
    obs_c, lab_c, _ = _run(polar, gmask=no_ground, params=p)
    cov_f, cov_c = (lab_f[60:200, 80:200] > 0).mean(), (lab_c[60:200, 80:200] > 0).mean()
    assert cov_f < 0.6 and cov_c > 0.9, (cov_f, cov_c)
    assert 1 <= len(obs_c) <= len(obs_f)
    # growing at the detection's own scale is skipped; a coarser growth still grows
    _, lab_g, _ = _run(polar, gmask=no_ground, params=replace(p, grow_coarse=3))
    assert np.array_equal(lab_g, lab_c)
    _, lab_g5, _ = _run(polar, gmask=no_ground, params=replace(p, grow_coarse=5))
    assert (lab_g5 > 0).sum() >= (lab_c > 0).sum()
    with pytest.raises(ValueError):
        ObstacleParams(detect_coarse=-1)
    # the same wide object on the fitted ground: the ground keeps the fine level (its far texture
    # is not the nearer water's), so only the rim is found, cell for cell as at the fine scale
    on_ground = np.ones((NB, NR), bool)
    _, lab_kf, _ = _run(polar, gmask=on_ground, params=replace(p, detect_coarse=0))
    _, lab_kc, _ = _run(polar, gmask=on_ground, params=p)
    assert np.array_equal(lab_kf > 0, lab_kc > 0)
    assert (lab_kc[60:200, 80:200] > 0).mean() < 0.6


def test_coarse_level_needs_local_levels_own_answer():
    import pytest as _pytest

    from sonarkit.fls.obstacles import LocalLevel, coarse_level

    bare = LocalLevel(np.ones((4, 4), np.float32), np.ones((4, 4), np.float32), 2, 8, (8, 32))
    with _pytest.raises(ValueError, match="local_level"):
        coarse_level(bare, None, 3)


def test_min_area_is_a_share_of_the_fan():
    """The smallest obstacle is a share of the fan's area: 0.23 m2 on a 95 degree, 90 m sonar, a few
    cm2 on a 30 degree, 5 m one; a blob goes when the share passes its area."""
    from sonarkit.fls.obstacles import min_area_m2

    def fan(fov_deg, r_max, nb=256, nr=400):
        b = np.deg2rad(np.linspace(-fov_deg / 2, fov_deg / 2, nb))
        r = (np.arange(nr) + 0.5) * r_max / nr
        return FLSFrame(np.ones((nb, nr), np.float32), b, r)

    big, small = fan(95, 90.0), fan(30, 5.0)
    a_big = 0.5 * big.fov * (big.ranges.max() ** 2 - big.ranges.min() ** 2) * 3.5e-5
    assert min_area_m2(big) == pytest.approx(a_big) and 0.2 < a_big < 0.26
    assert min_area_m2(small) < 3e-4
    assert min_area_m2(big, ObstacleParams(min_area_m2=1.0)) == 1.0
    assert min_area_m2(big, ObstacleParams(min_area_fraction=0.0)) == 0.0
    # a bright blob at 20 m on the 32 m test frame: kept at the default share; a share of the fan
    # just above its own area drops it, one just under keeps it
    g = _ground()
    rows, cols = slice(128, 131), slice(180, 184)
    g[rows, cols] += 400
    obs, olab, _ = _run(g)
    assert _hits(olab, rows, cols)
    k = int(olab[129, 182]) - 1
    f = _frame(g)
    fan_area = 0.5 * f.fov * (f.ranges.max() ** 2 - f.ranges.min() ** 2)
    area = obs[k]["area_m2"]
    assert area > min_area_m2(f)
    _, olab2, _ = _run(g, params=ObstacleParams(detector="evidence", min_area_fraction=1.05 * area / fan_area))
    _, olab3, _ = _run(g, params=ObstacleParams(detector="evidence", min_area_fraction=0.95 * area / fan_area))
    assert not _hits(olab2, rows, cols) and _hits(olab3, rows, cols)


# --- the frame's own peak threshold (peak_threshold) and the profiled spread floor -------------

def test_peak_threshold_on_a_hand_computed_tail():
    from sonarkit.fls.obstacles import peak_threshold

    p = ObstacleParams()
    # 20 clusters of 20 cells peaking at 3.8 (excess 0.3 over peak_tail_from 3.5), 5 small ones
    # (under min_cells, ignored) at 9 and 5 under the tail's start
    z = np.r_[np.full(20, 3.8), np.full(5, 9.0), np.full(5, 3.0)]
    n = np.r_[np.full(20, 20), np.full(5, 10), np.full(5, 20)]
    # scale = median excess / ln 2 = 0.3 / 0.6931; k = 3.5 + scale * ln(20 / 0.5) = 5.0966
    assert peak_threshold(z, n, p) == pytest.approx(3.5 + 0.3 / math.log(2) * math.log(40), abs=1e-9)
    assert peak_threshold(z, n, p) == pytest.approx(5.0966, abs=1e-4)
    assert peak_threshold(z, n, ObstacleParams(peak_false=0)) == p.k_peak          # off: the fixed 6
    assert peak_threshold(np.full(20, 3.0), np.full(20, 20), p) == p.k_peak        # no tail at all
    # the scale is the median excess: a few objects far out in the tail hardly move it
    z2 = np.r_[np.full(20, 3.8), [12.0, 15.0, 20.0]]
    n2 = np.full(23, 20)
    assert peak_threshold(z2, n2, p) == pytest.approx(3.5 + 0.3 / math.log(2) * math.log(46), abs=1e-9)
    # a heavy tail (excess 3 sigmas) would ask for 19.5: never over the fixed k_peak
    assert peak_threshold(np.full(20, 6.5), np.full(20, 20), p) == p.k_peak
    # a more permissive budget (2 false clusters a frame) gives a lower threshold
    assert peak_threshold(z, n, ObstacleParams(peak_false=2.0)) < peak_threshold(z, n, p)


def test_a_light_tailed_frame_lowers_the_peak_threshold_and_keeps_an_echo_the_fixed_rule_drops():
    """A frame whose 30 noise-like clusters peak just over 3.5 sigmas (a light tail: excess 0.2)
    gets a threshold of about 3.5 + 0.2 / ln 2 x ln(31 / 0.5) = 4.69 sigmas; an echo 5.2 sigmas
    over its surroundings is then an obstacle, while the fixed rule (6 sigmas) drops it. The
    clusters themselves stay under the threshold."""
    from sonarkit.fls.obstacles import peak_threshold

    rng = np.random.default_rng(3)
    img = 60.0 + 0.2 * rng.standard_normal((NB, NR))   # flat, far under the spread floor (1.0)
    for a in range(6):
        for b in range(5):
            if (a, b) != (3, 3):
                img[10 + 40 * a:18 + 40 * a, 20 + 55 * b:28 + 55 * b] = 60.0 + 3.7
    img[122:134, 185:195] = 60.0 + 5.2                  # the echo, where blob (3, 3) would be
    p = ObstacleParams(detector="evidence")
    s, lv, cand, _, info = _significant(img, p=p)
    n, lab = info["components"]
    z = np.array([float(((s - lv.threshold(0.0)) / (lv.threshold(1.0) - lv.threshold(0.0)))[lab == k].max())
                  for k in range(1, n)])
    cnt = np.bincount(lab[cand], minlength=n)[1:]
    k = peak_threshold(z, cnt, p)
    assert 4.5 <= k < 5.0, k                           # lowered, from the noise clusters' own tail
    found = {}
    for pf in (0.5, 0.0):
        # (the peak rule alone: the strong-evidence path off)
        obs, olab, _ = _run(img, params=ObstacleParams(detector="evidence", peak_false=pf, strong_evidence_fraction=0.0))
        found[pf] = (_hits(olab, slice(122, 134), slice(185, 195)), len(obs))
    assert found[0.5] == (True, 1) and found[0.0] == (False, 0), found


def test_too_few_noise_clusters_keep_the_fixed_threshold():
    """Under ``peak_tail_min`` clusters over 3.5 sigmas there is no tail to fit: the fixed 6 (a lone
    cluster would otherwise set the threshold at its own peak)."""
    from sonarkit.fls.obstacles import peak_threshold

    p = ObstacleParams()
    assert peak_threshold(np.array([5.2]), np.array([40]), p) == p.k_peak
    assert peak_threshold(np.full(p.peak_tail_min - 1, 3.8), np.full(p.peak_tail_min - 1, 20), p) == p.k_peak
    assert peak_threshold(np.full(p.peak_tail_min, 3.8), np.full(p.peak_tail_min, 20), p) < p.k_peak
    img = 60.0 + 0.2 * np.random.default_rng(3).standard_normal((NB, NR))
    img[122:134, 185:195] = 60.0 + 5.2                  # the lone echo of 5.2 sigmas
    # the peak rule alone (on a frame this flat the echo is many dynamic ranges over its
    # surroundings: the strong-evidence path keeps it)
    _, olab, _ = _run(img, params=ObstacleParams(detector="evidence", strong_evidence_fraction=0.0))
    assert not _hits(olab, slice(122, 134), slice(185, 195))
    _, olab, _ = _run(img)
    assert _hits(olab, slice(122, 134), slice(185, 195))


def test_a_heavy_tailed_frame_keeps_the_fixed_threshold():
    """On a K-like ground (Rayleigh times a coarse texture) the noise clusters' tail asks for more
    than 6 sigmas: the frame keeps the fixed rule, obstacle for obstacle."""
    rng = np.random.default_rng(11)
    tex = np.kron(rng.gamma(1.5, 1 / 1.5, (NB // 8, NR // 8 + 1)), np.ones((8, 8)))[:, :NR]
    img = _ground(11) * np.sqrt(tex)
    img[120:130, 150:158] *= 4.0
    a, la, _ = _run(img)
    b, lb, _ = _run(img, params=ObstacleParams(detector="evidence", peak_false=0))
    assert np.array_equal(la > 0, lb > 0) and len(a) == len(b) > 0


def test_the_spread_floor_follows_the_background_range_profile():
    """The local spread is floored at the background's spread: with a range profile, the smaller of
    the bearing's sigma (over every range) and the profiled sigma at the cell's range."""
    from sonarkit.fls.obstacles import LocalParams

    b = np.deg2rad(np.linspace(-45, 45, NB))
    prof = np.linspace(0.5, 1.5, NR)
    bg = BackgroundModel(np.full(NB, 50.0), np.full(NB, 8.0), b, profile=prof,
                         profile_ranges=_frame(np.zeros((NB, NR))).ranges, mu_p=np.full(NB, 40.0),
                         sigma_p=np.full(NB, 6.0))
    s = smooth(np.full((NB, NR), 60.0, np.float32) + 0.01 * np.random.default_rng(0).standard_normal((NB, NR)))
    lv = local_level(s, bg)
    cols = np.arange(NR)
    _, S = lv.at(np.full(NR, 100), cols)
    j = np.minimum(cols // lv.br, lv.spread.shape[1] - 1)            # the decimated column of each bin
    want = np.minimum(8.0, 6.0 * prof[j * lv.br + lv.br // 2])     # 3.0 near, 8.0 (the bearing's) far
    assert np.allclose(S, want, rtol=1e-5)
    assert S.min() == pytest.approx(6.0 * prof[lv.br // 2], rel=1e-5) and S.max() == pytest.approx(8.0)
    _, S_b = local_level(s, bg, LocalParams(floor="bearing")).at(np.full(NR, 100), cols)
    assert np.allclose(S_b, 8.0)
    # without a profile the bearing's sigma, as before
    _, S_n = local_level(s, _bg()).at(np.full(NR, 100), cols)
    assert np.allclose(S_n, 1.0)
    # the coarse scale (whole objects) keeps the same floor
    from sonarkit.fls.obstacles import coarse_level

    lc = coarse_level(lv, bg)
    assert lc is not lv
    _, S_c = lc.at(np.full(NR, 100), cols)
    assert np.allclose(S_c, want, rtol=1e-5)


def test_the_old_detector_keeps_the_bearing_floor():
    """The profiled floor is the evidence detector's: the old detector gives the same obstacles
    whichever floor is asked for."""
    from sonarkit.fls.obstacles import LocalParams

    b = np.deg2rad(np.linspace(-45, 45, NB))
    bg = BackgroundModel(np.full(NB, 50.0), np.full(NB, 8.0), b, profile=np.linspace(0.5, 1.5, NR),
                         profile_ranges=_frame(np.zeros((NB, NR))).ranges, mu_p=np.full(NB, 40.0),
                         sigma_p=np.full(NB, 2.0))
    img = _ground(4, level=20.0)
    img[120:130, 150:158] *= 3.0
    f = _frame(img)
    s = smooth(f.polar)
    one = np.ones(s.shape, bool)
    res = {}
    for det in ("old", "evidence"):
        for fl in ("profiled", "bearing"):
            _, olab, _ = obstacle_stage(f, s, bg, one, one, None, ObstacleParams(detector=det), LocalParams(floor=fl))
            res[det, fl] = olab > 0
    assert np.array_equal(res["old", "profiled"], res["old", "bearing"])
    assert not np.array_equal(res["evidence", "profiled"], res["evidence", "bearing"])   # (the floor binds here)
