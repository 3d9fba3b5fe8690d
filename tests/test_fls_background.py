"""The FLS data model and document E's background model, on synthetic frames with known answers."""

import json
import math

import numpy as np
import pytest

from sonarkit.core.fls import FLSFrame, InputGeometry, fan_to_cartesian
from sonarkit.fls.background import (BackgroundModel, background_explained, background_roc, background_score,
                                     compare_histogram_fits, fit_background, fit_background_robust, smooth)
from sonarkit.fls.obstacles import ObstacleParams, altitude_from_onset, find_obstacles


def _columns(rng, nb=64, nr=300, F=4):
    mu = 30 + 20 * np.sin(np.linspace(0, np.pi, nb))          # brighter in the middle of the fan
    sigma = 3 + 4 * np.linspace(0, 1, nb)
    frames = rng.normal(mu[None, :, None], sigma[None, :, None], (F, nb, nr)).astype(np.float32)
    return np.clip(frames, 1, None), mu, sigma


def test_gaussian_fit_recovers_each_bearing():
    rng = np.random.default_rng(1)
    frames, mu, sigma = _columns(rng)
    m = fit_background(frames, smoothed=True)
    assert np.max(np.abs(m.mu - mu)) < 1.0
    assert np.max(np.abs(m.sigma / sigma - 1)) < 0.15


def test_masks_and_zeros_are_left_out():
    rng = np.random.default_rng(2)
    frames, mu, sigma = _columns(rng)
    masks = np.zeros(frames.shape, bool)
    frames[:, :, 60:260] += 15                      # annotated objects over two thirds of the pixels,
    masks[:, :, 60:260] = True                      # overlapping the noise's own intensities
    frames[:, :, :20] = 0                           # the border
    m = fit_background(frames, masks=masks, smoothed=True)
    assert np.max(np.abs(m.mu - mu)) < 1.2
    unmasked = fit_background(frames, smoothed=True)
    assert np.median(unmasked.mu - mu) > 5


def test_robust_fit_ignores_bright_objects_in_one_frame():
    rng = np.random.default_rng(3)
    frames, mu, sigma = _columns(rng, F=1)
    frames[0, :, 200:260] += 120                    # ground across every bearing: 20 % of the pixels
    frames[0, 10:20, 50:70] = 250                   # an obstacle
    m = fit_background_robust(frames, smoothed=True)
    assert np.median(np.abs(m.mu - mu)) < 1.0
    assert np.median(np.abs(m.sigma / sigma - 1)) < 0.2


def test_median_fit_carries_the_range_profile():
    """A floor that darkens along the range, from 70 near the sonar to 40 at the far end, under
    speckle of 10 % (an ARIS frame's tank floor): the median's per-bearing sigma takes in the
    change along the range (11.4 here), the profiled spread (the frame divided by the water's range
    profile, ``median_profile``) is the speckle's own at each range (7.0 near, 4.0 far); without
    ``median_profile`` there is no profile."""
    from dataclasses import replace

    from sonarkit.fls.background import BackgroundParams

    rng = np.random.default_rng(7)
    nb, nr = 64, 300
    level = 40 + 30 * (1 - np.arange(nr) / nr)
    frames = (level[None, None, :] * (1 + 0.1 * rng.standard_normal((1, nb, nr)))).astype(np.float32)
    on = fit_background_robust(frames, smoothed=True)
    off = fit_background_robust(frames, smoothed=True, params=replace(BackgroundParams(), median_profile=False))
    assert BackgroundParams().median_profile and off.profile is None and on.profile is not None
    prof, mu_p, sig_p = on.test_arrays(nr)
    assert prof is not None
    # the profile follows the floor: the near 30 bins about 69 / 41 times the far 30 bins
    assert 1.5 < np.median(prof[:30]) / np.median(prof[-30:]) < 1.85
    assert np.median(off.sigma) > 10.0
    near, far = np.median(sig_p) * np.median(prof[:30]), np.median(sig_p) * np.median(prof[-30:])
    assert 6.0 < near < 8.0 and 3.4 < far < 4.6, (near, far)


def test_score_is_document_rule():
    m = BackgroundModel(np.array([10.0, 50.0]), np.array([2.0, 5.0]), np.array([-0.1, 0.1]))
    img = np.array([[10, 15.9, 16.1, 3.0], [50, 64.9, 65.1, 36]], np.float32)
    s = background_score(img, m)
    np.testing.assert_allclose(s, [[0.98, 0.98, 0, 0], [0.98, 0.98, 0, 0.98]], atol=1e-6)


def test_explained_and_roc_monotone():
    rng = np.random.default_rng(4)
    frames, mu, sigma = _columns(rng, F=2)
    truth = np.ones(frames.shape, bool)
    frames[:, :, 250:] += 100
    truth[:, :, 250:] = False
    m = BackgroundModel(mu, sigma, np.linspace(-0.5, 0.5, len(mu)))
    share = background_explained(frames, truth, m)
    assert 0.99 < share < 1.0                       # 3 sigma holds 99.7 % of a Gaussian
    ks, fpr, tpr = background_roc(frames, truth, m)
    assert np.all(np.diff(tpr) >= 0) and np.all(np.diff(fpr) >= 0)
    assert tpr[0] < 0.05 and tpr[-1] == 1.0 and fpr[np.searchsorted(ks, 3.0)] == 0.0


def test_gaussian_beats_polynomial_and_sines_on_gaussian_noise():
    rng = np.random.default_rng(5)
    frames, _, _ = _columns(rng, nb=32, F=3)
    r = compare_histogram_fits(frames, every=8)
    assert r["n_histograms"] == 4
    assert r["gaussian"] < r["sum_of_sines"]
    assert r["gaussian"] / r["peak"] < 0.1


def test_model_json_round_trip_and_carried_to_other_bearings():
    m = BackgroundModel(np.array([1.0, 3.0]), np.array([1.0, 2.0]), np.deg2rad([-10.0, 10.0]), 5)
    m2 = BackgroundModel.from_dict(m.to_dict())
    np.testing.assert_allclose(m2.mu, m.mu)
    mid = m.for_bearings(np.deg2rad([-10.0, 0.0, 10.0]))
    np.testing.assert_allclose(mid.mu, [1, 2, 3])
    with pytest.raises(ValueError):
        BackgroundModel.from_dict({"mu": [1.0], "sigma": [0.0], "bearings_deg": [0.0]})


def test_smooth_is_5x5():
    img = np.zeros((11, 11), np.float32)
    img[5, 5] = 1
    s = smooth(img)
    assert abs(s.sum() - 1) < 1e-5 and s[5, 2] == 0 and s[5, 3] > 0


def _frame(nb=90, nr=200, rmax=30.0):
    b = np.deg2rad(np.linspace(-45, 45, nb))
    r = (np.arange(nr) + 0.5) * rmax / nr
    return FLSFrame(np.zeros((nb, nr)), b, r)


def test_cartesian_puts_a_beam_where_its_bearing_says():
    f = _frame()
    polar = np.zeros(f.polar.shape, np.float32)
    polar[67, 100] = 100           # bearing +22.75 deg ... near 22.5
    c = fan_to_cartesian(f, polar, height_px=200)
    row, col = np.unravel_index(np.argmax(c.image), c.image.shape)
    x, y = c.pixel_to_xy(row, col)
    assert abs(math.hypot(x, y) - f.ranges[100]) < 0.3
    assert abs(math.degrees(math.atan2(y, x)) - math.degrees(f.bearings[67])) < 1.5


def test_obstacles_cluster_measure_and_box():
    f = _frame()
    un = np.zeros(f.polar.shape, bool)
    un[40:46, 100:110] = True          # 6 beams x 10 bins at 15 m: 1.5 m long, ~1.6 m across
    un[41, 112:114] = True             # within the link distance: the same obstacle
    un[80, 20] = True                  # a lone pixel: speckle
    obs, lab = find_obstacles(un, f, params=ObstacleParams(open_px=0))
    assert len(obs) == 1
    o = obs[0]
    assert abs(o["range_m"] - f.ranges[100]) < 1e-9
    exp_area = (np.abs(f.ranges[100:110]).sum() * 6 + f.ranges[112:114].sum()) * np.deg2rad(90 / 89) * 0.15
    assert abs(o["area_m2"] - exp_area) / exp_area < 1e-6
    assert o["px"] == {"col": 100, "row": 40, "w": 14, "h": 6}
    assert (lab > 0).sum() == 62


def test_obstacle_box_in_a_fan_pictures_pixels():
    f = _frame()
    f.geometry = InputGeometry("fan", (300, 400), apex_px=(200.0, 299.0), px_per_m=10.0)
    un = np.zeros(f.polar.shape, bool)
    un[44:47, 100:104] = True          # straight ahead at ~15 m
    obs, _ = find_obstacles(un, f, params=ObstacleParams(min_area_m2=0.0, min_pixels=1))
    px = obs[0]["px"]
    assert abs(px["row"] - (299 - 10 * f.ranges[103])) < 2 and abs(px["col"] + px["w"] / 2 - 200) < 3


def test_altitude_from_onset():
    assert abs(altitude_from_onset(10.0) - 10 * math.sin(math.radians(13.5))) < 1e-12
    assert math.isnan(altitude_from_onset(float("nan")))


def test_local_level_is_the_surroundings_and_an_object_stands_out():
    from sonarkit.fls.obstacles import local_level
    rng = np.random.default_rng(3)
    img = rng.normal(40, 2, (200, 400)).astype(np.float32)
    img[:, 200:] += 30                                  # a brighter ground from bin 200 on
    img[100:110, 300:310] += 40                         # an object on it
    lv = local_level(img)
    L, S = lv.at(np.array([50, 50, 105]), np.array([100, 300, 305]))
    assert abs(L[0] - 40) < 1 and abs(L[1] - 70) < 1 and abs(L[2] - 70) < 2   # the object moves no level
    assert abs(S[1] - 2) < 0.6
    bright = img > lv.threshold(3.0)
    assert bright[100:110, 300:310].mean() > 0.9        # the object stands out of its ground
    assert bright[:, 220:290].mean() < 0.01             # the ground's own texture does not


@pytest.mark.parametrize("shape,k", [((512, 58), 11), ((30, 40), 11), ((20, 13), 11), ((5, 7), 3), ((64, 64), 5)])
def test_the_median_blur_is_opencvs(shape, k):
    import cv2

    from sonarkit.fls.obstacles import _median_blur
    rng = np.random.default_rng(6)
    q = (rng.random(shape) ** 3 * 255).astype(np.uint8)
    np.testing.assert_array_equal(_median_blur(q, k), cv2.medianBlur(q, k))


def test_local_level_exceeds_is_the_threshold_image():
    from sonarkit.fls.obstacles import local_level
    rng = np.random.default_rng(7)
    img = rng.normal(40, 2, (203, 401)).astype(np.float32)
    lv = local_level(img)
    where = rng.random(img.shape) < 0.7
    np.testing.assert_array_equal(lv.exceeds(img, 3.0), img > lv.threshold(3.0))
    np.testing.assert_array_equal(lv.exceeds(img, 3.0, where), (img > lv.threshold(3.0)) & where)


def test_local_level_range_profile_ignores_an_arc_on_every_bearing():
    """A bright arc at one range on every bearing (a near-field ring-down, the nadir ring) is the
    sonar's, not an object: with the range profile it does not stand out; a compact object at the
    same level on a few bearings still does."""
    from sonarkit.fls.obstacles import LocalParams, local_level

    rng = np.random.default_rng(0)
    img = (10 + rng.normal(0, 1, (256, 300))).astype(np.float32)
    img[:, 40:44] += 15                      # the arc: 4 range bins on every bearing
    img[100:110, 200:204] += 15              # an object: 10 bearings
    for rp in (False, True):
        lv = local_level(img, params=LocalParams(range_profile=rp))
        m = lv.exceeds(img, 3.0)
        if rp:
            assert m[:, 40:44].mean() < 0.1                # vs 1.0 without the profile
        assert m[100:110, 200:204].mean() > 0.9
        np.testing.assert_array_equal(m, img > lv.threshold(3.0))


def test_shadow_rescue_keeps_a_faint_echo_with_a_shadow_and_not_one_without():
    """Issue 9's shadow cue: two equally faint clusters on a textured ground (too faint for the
    main cut); the one with a dark run behind it is an obstacle, the other is ground texture. The
    cut is the ground's own behind-ratio quantile, not a fixed level."""
    from sonarkit.fls.obstacles import local_level, shadow_rescue

    f = _frame()
    rng = np.random.default_rng(3)
    nb, nr = f.polar.shape
    s = (40 + rng.normal(0, 2, (nb, nr))).astype(np.float32)
    ground = np.zeros((nb, nr), bool)
    ground[:, 50:] = True
    s[10:20, 150:153] += 5                  # faint echo ...
    s[10:20, 153:170] = 12                  # ... with a shadow behind it
    s[60:70, 150:153] += 5                  # the same echo, no shadow
    lv = local_level(s)
    faint = lv.exceeds(s, 2.0) & ground
    assert not lv.exceeds(s, 3.0)[10:20, 150:153].all()
    p = ObstacleParams()
    g_level = np.full(nb, 40.0)
    obs, lab = shadow_rescue([], np.zeros((nb, nr), np.int32), faint, f, s, ground, 10.0, p, g_level, None, lv)
    assert len(obs) == int(lab.max()) >= 1
    assert (lab[10:20, 150:153] > 0).any()
    assert not (lab[60:70, 150:153] > 0).any()
    assert all(o["shadow_ratio"] < 0.9 for o in obs)
    # the rescued are judged by their shadow, not by an evidence floor of either kind
    from dataclasses import replace
    for q in (replace(p, min_evidence_m2=1e3), replace(p, min_range_evidence_m2=1e3, sigma_evidence_fraction=0.0)):
        obs_q, lab_q = shadow_rescue([], np.zeros((nb, nr), np.int32), faint, f, s, ground, 10.0, q, g_level, None, lv)
        assert len(obs_q) == len(obs) and np.array_equal(lab_q > 0, lab > 0)
    # without a fitted ground the cue is off
    obs0, lab0 = shadow_rescue([], np.zeros((nb, nr), np.int32), faint, f, s, np.zeros((nb, nr), bool), 10.0, p,
                               g_level, None, lv)
    assert obs0 == [] and not lab0.any()


def test_robust_rows_match_numpys_clipped_nanmedian_and_mad():
    """The compiled robust estimate is numpy's iterated nanmedian / MAD with 3-sigma clipping (the
    code it replaced), ties, empty rows, zeros (outside the fan) and bright objects included."""
    import warnings

    from sonarkit.fls.background import _robust_rows

    def oracle(per, n_iter, k, min_sigma):
        data = np.where(per > 0, per, np.nan)
        lo = np.full(per.shape[0], -np.inf)
        hi = np.full(per.shape[0], np.inf)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for _ in range(n_iter):
                d = np.where((data >= lo[:, None]) & (data <= hi[:, None]), data, np.nan)
                mu = np.nanmedian(d, axis=1)
                sigma = np.maximum(1.4826 * np.nanmedian(np.abs(d - mu[:, None]), axis=1), min_sigma)
                lo, hi = mu - k * sigma, mu + k * sigma
        return mu, sigma

    rng = np.random.default_rng(0)
    empty = 0
    for _ in range(200):
        nb, n = int(rng.integers(1, 40)), int(rng.integers(1, 200))
        per = rng.normal(50, rng.uniform(0.1, 20), (nb, n))
        if rng.random() < 0.5:
            per = np.round(per)
        per[rng.random((nb, n)) < rng.uniform(0, 0.6)] = 0
        per[rng.random((nb, n)) < 0.05] = 200
        if rng.random() < 0.2:
            per[0] = 0
            empty += 1
        it = int(rng.integers(1, 6))
        m0, s0 = oracle(per, it, 3.0, 0.5)
        m1, s1 = _robust_rows(np.ascontiguousarray(per), it, 3.0, 0.5)
        np.testing.assert_allclose(m1, m0, rtol=0, atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(s1, s0, rtol=0, atol=1e-12, equal_nan=True)
    assert empty > 10


def _ringdown_frames(n=6, nb=64, nr=200, seed=0):
    """Speckled background frames whose level falls along the range: a ring-down five times the
    level in the first bins, decaying over 15 bins, and a slight time-varied gain's slope."""
    rng = np.random.default_rng(seed)
    r = np.arange(nr)
    prof = (1 + 4 * np.exp(-r / 5.0)) * (1 + 0.002 * (r - nr / 2))
    lev = 40 * (1 + 0.2 * np.sin(np.linspace(0, 3, nb)))[:, None] * prof[None, :]
    return [(lev * np.sqrt(rng.standard_exponential((nb, nr))) / 0.886).astype(np.float32) for _ in range(n)], prof


def test_range_profile_explains_a_ring_down_the_per_bearing_model_cannot():
    from sonarkit.fls.background import BackgroundParams, background_explained, fit_background, smooth

    frames, prof = _ringdown_frames()
    sm = [smooth(f) for f in frames]
    ranges = 1.0 + 0.1 * np.arange(sm[0].shape[1])
    m = fit_background(sm[:4], smoothed=True, ranges=ranges)
    md = fit_background(sm[:4], smoothed=True, params=BackgroundParams(range_profile=False))
    assert m.profile is not None and md.profile is None
    # the fitted profile follows the drawn one (up to its scale)
    p = m.profile / m.profile[100]
    q = prof / prof[100]
    assert np.max(np.abs(p[10:] - q[10:]) / q[10:]) < 0.15 and p[0] > 3
    truth = [np.ones(x.shape, bool) for x in sm[4:]]
    ours, doc = background_explained(sm[4:], truth, m), background_explained(sm[4:], truth, md)
    assert ours > 0.985 and ours > doc + 0.02
    # the document's mu / sigma are kept as they were (the other models read them)
    np.testing.assert_allclose(m.mu, md.mu)
    np.testing.assert_allclose(m.sigma, md.sigma)


def test_range_profile_round_trip_and_carried_to_other_ranges():
    from sonarkit.fls.background import BackgroundModel, fit_background, smooth

    frames, _ = _ringdown_frames(n=3, nb=16, nr=120)
    ranges = 1.0 + 0.1 * np.arange(120)
    m = fit_background([smooth(f) for f in frames], smoothed=True, ranges=ranges)
    m2 = BackgroundModel.from_dict(json.loads(json.dumps(m.to_dict())))
    np.testing.assert_allclose(m2.profile, m.profile, atol=1e-4)
    np.testing.assert_allclose(m2.mu_p, m.mu_p, atol=1e-3)
    # carried to a frame of half the bins over the same span: interpolated at its ranges
    r2 = ranges[::2] + 0.05
    m3 = m.for_bearings(m.bearings, r2)
    assert len(m3.profile) == 60
    np.testing.assert_allclose(m3.profile, np.interp(r2, ranges, m.profile))
    # a frame with another bin count and no ranges: the document's test
    p, mu, sg = m.test_arrays(77)
    assert p is None and mu is m.mu
    bad = m.to_dict()
    del bad["mu_p"]
    with pytest.raises(ValueError):
        BackgroundModel.from_dict(bad)


def _stacked_fit_oracle(frames, masks, params, smoothed):
    """The background fit as it was written before it streamed: every frame stacked, one
    np.histogram a bearing over all frames (the code it replaced), each fitted by the same fitter
    (since the eighteenth session the compiled one, which scipy's curve_fit is checked against)."""
    from sonarkit.fls.background import _fill, _fit_rows, _profile_of_sample

    stack = np.stack([np.asarray(f, np.float32) for f in frames])
    if not smoothed:
        stack = np.stack([smooth(s) for s in stack])
    valid = stack > 0
    if masks is not None:
        valid &= ~np.asarray(masks, bool)

    def rows(prof=None):
        top = stack.max(axis=0) if prof is None else stack.max(axis=0) / prof[None, :]
        edges = np.linspace(0.0, float(max(top.max(), 1.0)), params.hist_bins + 1)
        centres = 0.5 * (edges[1:] + edges[:-1])
        mu, sg = np.empty(stack.shape[1]), np.empty(stack.shape[1])
        for i in range(stack.shape[1]):
            row = stack[:, i, :] if prof is None else stack[:, i, :] / prof[None, :]
            v = row[valid[:, i, :]]
            if v.size < 3:
                mu[i] = sg[i] = np.nan
                continue
            m1, s1 = _fit_rows(np.histogram(v, bins=edges)[0].astype(float)[None, :], centres)
            mu[i], sg[i] = m1[0], s1[0]
        return _fill(mu, sg, params)

    fs = slice(None, None, max(1, stack.shape[0] // 16))
    bs = slice(None, None, max(1, stack.shape[1] // 256))
    prof = _profile_of_sample(np.where(valid[fs, bs], stack[fs, bs], np.nan).astype(np.float32)) \
        if params.range_profile and stack.shape[2] >= 8 else None
    return rows(), (rows(prof) if prof is not None else None), prof


@pytest.mark.parametrize("F,nb,smoothed,profile", [(1, 40, True, True), (5, 300, False, True), (37, 64, True, False),
                                                   (20, 520, True, True)])
def test_the_streamed_fit_equals_the_stacked_one(F, nb, smoothed, profile):
    from sonarkit.fls.background import BackgroundParams

    rng = np.random.default_rng(F + nb)
    frames, _, _ = _columns(rng, nb=nb, nr=120, F=F)
    frames[:, :, :9] = 0                                   # the border
    frames *= np.linspace(2.0, 0.6, 120)[None, None, :].astype(np.float32)   # a range profile
    masks = rng.random(frames.shape) < 0.1
    params = BackgroundParams(range_profile=profile)
    (mu, sg), prow, prof = _stacked_fit_oracle(frames, masks, params, smoothed)
    for given in (frames, list(frames)):                   # an array, and a sequence of frames
        m = fit_background(given, masks=list(masks), params=params, smoothed=smoothed)
        np.testing.assert_array_equal(m.mu, mu)
        np.testing.assert_array_equal(m.sigma, sg)
        assert (m.profile is None) == (prof is None)
        if prof is not None:
            np.testing.assert_array_equal(m.profile, prof.astype(float))
            np.testing.assert_array_equal(m.mu_p, prow[0])
            np.testing.assert_array_equal(m.sigma_p, prow[1])


def test_the_streamed_fit_reads_a_lazy_sequence_once_a_pass():
    class Lazy:
        def __init__(self, frames):
            self.frames, self.reads = frames, 0

        def __len__(self):
            return len(self.frames)

        def __getitem__(self, k):
            self.reads += 1
            return self.frames[k].copy()

    rng = np.random.default_rng(4)
    frames, mu, _ = _columns(rng, nb=32, nr=100, F=6)
    lazy = Lazy(frames)
    m = fit_background(lazy, smoothed=True)
    assert lazy.reads == 2 * 6 + 1                         # two passes, and the first frame for its shape
    np.testing.assert_array_equal(m.mu, fit_background(frames, smoothed=True).mu)
    with pytest.raises(ValueError):
        fit_background(frames, masks=[np.zeros(frames.shape[1:], bool)] * 5, smoothed=True)


def test_the_streamed_fit_takes_masks_as_the_stacked_fit_did():
    rng = np.random.default_rng(6)
    frames, _, _ = _columns(rng, nb=16, nr=40, F=3)
    masks = rng.random(frames.shape) < 0.2
    ref = fit_background(frames, masks=list(masks), smoothed=True)
    for given in (masks, masks.reshape(3 * 16, 40), masks.reshape(-1)):     # any array of the frames' size
        np.testing.assert_array_equal(fit_background(frames, masks=given, smoothed=True).mu, ref.mu)
    one = fit_background(frames[:1], masks=masks[0], smoothed=True)        # one frame, a bare 2-D mask
    np.testing.assert_array_equal(one.mu, fit_background(frames[:1], masks=[masks[0]], smoothed=True).mu)
    with pytest.raises(ValueError):
        fit_background(frames, masks=masks[:, :8], smoothed=True)


def test_the_compiled_fit_is_scipys_least_squares_on_every_kind_of_histogram():
    """_fit_counts fits every bearing in one compiled Levenberg-Marquardt pass (for speed); on
    seeded histograms of Gaussian, Rayleigh, gamma and two-mode intensities, clipped to 0..255 (a
    spike at 0), it reaches scipy curve_fit's minimum from the same start: the same sum of squares
    and the same mean and spread, or both fall back to the moments."""
    from sonarkit.fls.background import _fit_rows, _gauss_fit_hist, _gauss_fit_rows_nb

    rng = np.random.default_rng(12)
    edges = np.linspace(0, 255, 257)
    x = 0.5 * (edges[1:] + edges[:-1])
    rows = []
    for k in range(120):
        n = int(rng.integers(20, 20000))
        v = (rng.normal(rng.uniform(10, 200), rng.uniform(1, 30), n), rng.rayleigh(rng.uniform(5, 60), n),
             np.concatenate([rng.normal(rng.uniform(10, 80), 5, n), rng.normal(rng.uniform(100, 200), 10, n // 3)]),
             rng.gamma(rng.uniform(0.5, 4), rng.uniform(2, 30), n))[k % 4]
        rows.append(np.histogram(np.clip(v, 0, 255), bins=edges)[0])
    rows.append(np.zeros(256))                                      # no pixel: NaN
    C = np.array(rows, float)
    mu, sg = _fit_rows(C, x)
    assert np.isnan(mu[-1]) and np.isnan(sg[-1])
    assert _gauss_fit_rows_nb(C, x)[2][:-1].mean() > 0.9          # the compiled fit vouches for most

    def sse(c, b, s):
        e = np.exp(-((x - b) / (s * np.sqrt(2))) ** 2)
        a = (c * e).sum() / (e * e).sum()
        return ((c - a * e) ** 2).sum()

    for c, m, s in zip(C[:-1], mu[:-1], sg[:-1]):
        rm, rs = _gauss_fit_hist(c, x)
        assert abs(m - rm) <= 0.01 and abs(s - rs) <= 0.01, (m, s, rm, rs)
        assert sse(c, m, s) <= sse(c, rm, rs) * (1 + 1e-6)


def test_hard_histograms_get_scipys_fit():
    """Shapes where the compiled fit cannot vouch for its own answer (a review's reproducers: a
    one-bin spike at the display's floor beside a wide mode over 1024 bins, a flat histogram with
    a spike in the last bin, two modes over 64 bins) are fitted again by scipy: _fit_rows gives
    _gauss_fit_hist's mean and spread, never a fit of sigma 1e8."""
    from sonarkit.fls.background import _fit_rows, _gauss_fit_hist

    rng = np.random.default_rng(3)
    cases = []
    e = np.linspace(0, 255, 1025)
    cases.append((np.histogram(np.clip(rng.normal(5, 30, 100000), 0, 255), bins=e)[0].astype(float), e))
    e = np.linspace(0, 255, 257)
    flat = np.full(256, 10.0)
    flat[-1] = 1000.0
    cases.append((flat, e))
    e = np.linspace(0, 255, 65)
    xc = 0.5 * (e[1:] + e[:-1])
    two = np.round(1000 * np.exp(-0.5 * ((xc - 40) / 8) ** 2) + 1000 * np.exp(-0.5 * ((xc - 200) / 10) ** 2))
    cases.append((two, e))
    for c, e in cases:
        x = 0.5 * (e[1:] + e[:-1])
        (m,), (s,) = _fit_rows(c[None, :], x)
        rm, rs = _gauss_fit_hist(c, x)
        assert abs(m - rm) <= 0.01 and abs(s - rs) <= 0.01, (m, s, rm, rs)
        assert s < 1e4
