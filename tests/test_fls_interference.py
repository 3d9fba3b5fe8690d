"""The pulse and modem interference models of document E (sonarkit.fls.interference)."""

import json
import math

import numpy as np
import pytest

from sonarkit.core.fls import LABELS
from sonarkit.fls import interference as I

NB, NR = 1024, 461


def _noise(rng, n=1, mu=40.0, sd=4.0):
    return rng.normal(mu, sd, (n, NB, NR)).astype(np.float32)


def _checker(h, w, amp=50.0, cell=(8, 6)):
    r, c = np.mgrid[0:h, 0:w]
    return (amp * (((r // cell[0]) + (c // cell[1])) % 2)).astype(np.float32) + 40.0


def _plant(img, tmpl, row, col):
    out = img.copy()
    out[row:row + tmpl.shape[0], col:col + tmpl.shape[1]] = tmpl
    return out


@pytest.mark.parametrize("downsample", [1, 4])
def test_ncc_finds_a_planted_template_and_separates_it_from_noise(downsample):
    rng = np.random.default_rng(0)
    tmpl = _checker(160, 64)
    noise = _noise(rng, 6)
    img = _plant(noise[0], tmpl + rng.normal(0, 4, tmpl.shape).astype(np.float32), 100, 237)
    m = I.ncc_score(img, tmpl, rows=(0, 400), downsample=downsample)
    assert abs(m.row - 100) <= downsample and abs(m.col - 237) <= downsample
    others = [I.ncc_score(n, tmpl, rows=(0, 400), downsample=downsample).score for n in noise[1:]]
    assert m.score > 0.8 and max(others) < 0.5


@pytest.mark.parametrize("downsample,coarse,stride", [(2, 1, 1), (2, 1, 2), (4, 4, 1)])
def test_sad_finds_a_planted_template_and_separates_it_from_noise(downsample, coarse, stride):
    rng = np.random.default_rng(1)
    tmpl = _checker(160, 64)
    noise = _noise(rng, 6)
    row = NB - 200
    img = _plant(noise[0], tmpl + rng.normal(0, 4, tmpl.shape).astype(np.float32), row, 120)
    m = I.sad_score(img, tmpl, rows=(NB - 400, NB), downsample=downsample, coarse=coarse, stride=stride)
    assert abs(m.row - row) <= downsample and abs(m.col - 120) <= downsample
    others = [I.sad_score(n, tmpl, rows=(NB - 400, NB), downsample=downsample, coarse=coarse, stride=stride).score
              for n in noise[1:]]
    assert m.score < 0.5 * min(others)


def test_sad_strided_and_coarse_to_fine_agree_with_the_exhaustive_search():
    rng = np.random.default_rng(2)
    import cv2

    region = rng.normal(40, 4, (120, 200)).astype(np.float32)
    # a smooth, non-periodic template (a periodic one has near-minima a period away)
    tmpl = cv2.GaussianBlur(rng.normal(40, 30, (40, 32)).astype(np.float32), (0, 0), 3) * 4
    region[37:77, 91:123] = tmpl
    exact = I._sad_small(region, tmpl, 1, 1)
    assert exact[1] == (37, 91) and exact[0] == pytest.approx(0.0, abs=1e-5)
    for coarse, stride in ((1, 3), (2, 1), (4, 2)):
        assert I._sad_small(region, tmpl, coarse, stride)[1] == (37, 91)
    # the per-pixel normalisation: a constant offset of 5 everywhere gives 5
    assert I._sad_small(region[37:77, 91:123] + 5, tmpl, 1, 1)[0] == pytest.approx(5.0, rel=1e-5)


def _pulse_frame(rng, col, top=True, bottom=True, rows=300):
    img = _noise(rng)[0]
    lab = np.full((NB, NR), LABELS["background"], np.uint8)
    band = _checker(rows, 75, amp=60, cell=(24, 5))
    if top:
        img[:rows, col:col + 75] += band - 40
        lab[:rows, col:col + 75] = LABELS["pulse"]
    if bottom:
        img[NB - rows:, col:col + 75] += band - 40
        lab[NB - rows:, col:col + 75] = LABELS["pulse"]
    return img, lab


def test_pulse_template_learning_recovers_the_planted_band_and_its_size():
    rng = np.random.default_rng(3)
    frames, labels = zip(*[_pulse_frame(rng, col) for col in (40, 150, 220, 300, 350)])
    pt = I.learn_pulse_templates(frames, labels, smoothed=True)
    ctx = pt.top.margin_cols
    assert pt.top.image.shape == (300, 75 + 2 * ctx) and pt.bottom.image.shape == (300, 75 + 2 * ctx)
    assert pt.top.n_samples == 5 and pt.top.row0 == 0 and pt.bottom.row0 == NB - 300
    truth = _checker(300, 75, amp=60, cell=(24, 5))
    band = pt.top.image[:, ctx:ctx + 75]
    assert np.corrcoef(band.ravel(), truth.ravel())[0, 1] > 0.95
    assert pt.top.image[:, :ctx].mean() < band.mean() - 20          # the context is background
    # only top pulses: no bottom template
    frames, labels = zip(*[_pulse_frame(rng, col, bottom=False) for col in (40, 200)])
    assert I.learn_pulse_templates(frames, labels, smoothed=True).bottom is None


def test_pulse_scores_detect_the_band_and_mark_it_at_the_detected_distance():
    rng = np.random.default_rng(4)
    frames, labels = zip(*[_pulse_frame(rng, col) for col in (40, 150, 300)])
    pt = I.learn_pulse_templates(frames, labels, smoothed=True)
    img, lab = _pulse_frame(rng, 260, bottom=False)
    s = I.pulse_scores(img, pt)
    clean = I.pulse_scores(_noise(rng)[0], pt)
    assert s["ncc_top"].score > 0.8 > 0.5 > clean["ncc_top"].score
    assert s["sad_top"].score < 0.6 * clean["sad_top"].score
    assert abs(s["ncc_top"].col + pt.top.margin_cols - 260) <= 4
    assert s["top_mean"] > clean["top_mean"] + 5 and s["top_median"] > clean["top_median"] + 5
    assert abs(s["top_mean_col"] - 260) <= 2
    # the bottom detector did not fire, yet the bottom band is marked at the top's distance
    boxes = I.pulse_boxes(pt, s["ncc_top"], s["ncc_bottom"], True, False, img.shape)
    assert len(boxes) == 2 and all(abs(b[2] - 260) <= 4 and b[3] - b[2] == 75 for b in boxes)
    mask = I.pulse_mask(img.shape, boxes)
    truth = lab == LABELS["pulse"]
    assert (mask & truth).sum() / truth.sum() > 0.9
    assert I.pulse_boxes(pt, s["ncc_top"], s["ncc_bottom"], False, False, img.shape) == []


def _modem_frame(rng, phase):
    img = _noise(rng)[0]
    lab = np.full((NB, NR), LABELS["background"], np.uint8)
    r, c = np.mgrid[0:NB, 0:NR]
    u = c * 0.5 + r * np.sqrt(3) / 2 + phase                         # 60 degree stripes
    on = ((u % 24) < 10) & ((r // 6 + c // 4) % 2 == 0) & (r > 200)
    img[on] += 60
    lab[on] = LABELS["modem"]
    return img, lab


def test_modem_template_learning_and_detection():
    rng = np.random.default_rng(5)
    frames, labels = zip(*[_modem_frame(rng, p) for p in (0, 7, 13, 19)])
    mt = I.learn_modem_template(frames, labels, smoothed=True)
    assert mt.image.shape == I.ModemParams().template_shape and mt.n_samples == 4
    assert mt.row0 >= NB - 0.2 * NB - 1                              # cropped from the bottom 20 %
    # the crops were aligned: the average keeps the pattern's contrast
    assert mt.image.std() > 0.6 * frames[0][NB - 96:, :128].std()
    img, _ = _modem_frame(rng, 5)
    clean = _noise(rng)[0]
    s, c = I.modem_scores(img, mt), I.modem_scores(clean, mt)
    assert s["ncc"].score > 0.6 > 0.3 > c["ncc"].score
    assert s["sad"].score < 0.7 * c["sad"].score
    assert s["mean"] > c["mean"] + 5 and s["median"] >= c["median"]
    assert s["ncc"].row >= NB - round(0.2 * NB) - 1


def test_modem_marking_rule_on_a_hand_made_case():
    img = np.array([[10, 20, 30, 40],
                    [10, 20, 30, 40],
                    [10, 20, 30, 40]], np.float32)
    mu, sigma = np.array([5.0, 10.0, 5.0]), np.array([1.0, 2.0, 5.0])   # t_bg = 8, 16, 20
    levels = np.array([35.0, 25.0, 100.0])
    got = I.modem_mask(img, (mu, sigma), levels)
    want = np.array([[1, 1, 1, 0],          # 8 < I < 35
                     [0, 1, 0, 0],          # 16 < I < 25
                     [0, 0, 1, 1]], bool)   # 20 < I < 100 (20 itself is not above)
    np.testing.assert_array_equal(got, want)
    assert not I.modem_mask(img, {"mu": mu, "sigma": sigma}, I.ModemLevels(levels), n_sigma=50).any()


def test_modem_levels_are_the_mean_of_the_brightest_modem_pixels_per_bearing():
    nb, nr = 4, 100
    frames, labels = [], []
    for peak in (100.0, 120.0):
        img = np.full((nb, nr), 10.0, np.float32)
        lab = np.zeros((nb, nr), np.uint8)
        img[:3, :50] = np.linspace(30, peak, 50)                      # bearing 3: no modem
        lab[:3, :50] = LABELS["modem"]
        frames.append(img)
        labels.append(lab)
    bg = (np.full(nb, 10.0), np.full(nb, 1.0))
    lv = I.learn_modem_levels(frames, labels, bg, I.ModemParams(brightest_fraction=0.1, min_pixels=1), smoothed=True)
    # the brightest 5 of 50 in each frame, then averaged over the two frames
    want = np.mean([np.linspace(30, p, 50)[-5:].mean() for p in (100.0, 120.0)])
    np.testing.assert_allclose(lv.levels, want)                      # bearing 3 from its neighbour
    assert lv.n_frames == 2


def test_statistics_window_medians_match_numpy():
    rng = np.random.default_rng(6)
    part = rng.gamma(3, 10, (50, 80)).astype(np.float32)
    got = I._window_medians(part, 19, 512)
    want = np.array([np.median(part[:, c:c + 19]) for c in range(80 - 19 + 1)])
    tol = float(part.max() - part.min()) / 512 * 1.5
    np.testing.assert_allclose(got, want, atol=tol)
    assert I._median(part, 512) == pytest.approx(float(np.median(part)), abs=tol)


def test_roc_and_threshold_at_fpr():
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    truth = np.array([1, 1, 0, 1, 0, 0], bool)
    fpr, tpr, thr = I.roc(scores, truth)
    np.testing.assert_allclose(fpr, [0, 0, 0, 1 / 3, 1 / 3, 2 / 3, 1])
    np.testing.assert_allclose(tpr, [0, 1 / 3, 2 / 3, 2 / 3, 1, 1, 1])
    th, t, f = I.threshold_at_fpr(scores, truth, 0.0)
    assert (t, f) == (2 / 3, 0.0) and th == pytest.approx(0.75)
    th, t, f = I.threshold_at_fpr(scores, truth, 0.34)
    assert t == 1.0 and th == pytest.approx(0.55)
    # SAD: lower fires
    th, t, f = I.threshold_at_fpr(-scores, truth, 0.0, greater=False)
    assert th == pytest.approx(-0.75) and I.decide(-0.8, th, greater=False) and not I.decide(-0.7, th, greater=False)
    assert not I.decide(None, 0.0) and not I.decide(float("nan"), 0.0)


def test_threshold_at_fpr_does_not_spend_the_budget_on_negatives_alone():
    """Apart classes: every positive over 0.6, negatives up to 0.3 (and one at 0.5). With a budget
    of a third, admitting the negatives 0.5 and 0.3 detects nothing more: the threshold sits in the
    gap between the lowest positive and the next score (0.55), where it detects all at fpr 0."""
    scores = np.array([0.9, 0.8, 0.6, 0.5, 0.3, 0.2, 0.1, 0.05, 0.01])
    truth = np.array([1, 1, 1, 0, 0, 0, 0, 0, 0], bool)
    th, t, f = I.threshold_at_fpr(scores, truth, 1 / 3)
    assert (t, f) == (1.0, 0.0) and th == pytest.approx(0.55)
    # overlapping classes: the budget is spent where it buys positives
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3])
    truth = np.array([1, 0, 1, 0, 1, 0, 0], bool)
    th, t, f = I.threshold_at_fpr(scores, truth, 0.5)
    assert (t, f) == (1.0, 0.5) and th == pytest.approx(0.45)


def test_learned_model_json_round_trip():
    rng = np.random.default_rng(7)
    frames, labels = zip(*[_pulse_frame(rng, col) for col in (40, 200)])
    mframes, mlabels = zip(*[_modem_frame(rng, p) for p in (0, 9)])
    bg = (np.full(NB, 40.0), np.full(NB, 4.0))
    model = I.InterferenceModel(I.learn_pulse_templates(frames, labels, smoothed=True),
                                I.learn_modem_template(mframes, mlabels, smoothed=True),
                                I.learn_modem_levels(mframes, mlabels, bg, smoothed=True),
                                modem_params=I.ModemParams(brightest_fraction=0.2))
    back = I.InterferenceModel.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(back.pulse.top.image, model.pulse.top.image)
    np.testing.assert_array_equal(back.pulse.bottom.image, model.pulse.bottom.image)
    np.testing.assert_array_equal(back.modem.image, model.modem.image)
    np.testing.assert_allclose(back.modem_levels.levels, model.modem_levels.levels, atol=1e-4)
    assert back.pulse.top.margin_cols == model.pulse.top.margin_cols and back.pulse.top.frame_shape == (NB, NR)
    assert back.modem_params == model.modem_params and back.pulse_params == model.pulse_params
    with pytest.raises(ValueError):
        I.Template.from_dict({"image": {"shape": [3, 3], "b64": ""}, "frame_shape": [NB, NR]})


def test_templates_rescale_to_another_frame_shape():
    rng = np.random.default_rng(8)
    frames, labels = zip(*[_pulse_frame(rng, col) for col in (40, 200)])
    pt = I.learn_pulse_templates(frames, labels, smoothed=True)
    t = pt.top.for_shape((512, 230))
    assert t.image.shape == (150, round(pt.top.image.shape[1] * 230 / NR)) and t.frame_shape == (512, 230)
    small = np.ascontiguousarray(frames[0][::2, ::2])
    s = I.pulse_scores(small, pt)
    assert s["ncc_top"].score > 0.7


def test_the_spectral_modem_detector_is_phase_invariant():
    rng = np.random.default_rng(9)
    frames, labels = zip(*[_modem_frame(rng, p) for p in (0, 7, 13)])
    clean = [_noise(rng)[0] for _ in range(3)]
    cl = [np.full((NB, NR), LABELS["background"], np.uint8)] * 3
    spec = I.learn_modem_spectrum(list(frames) + clean, list(labels) + cl, smoothed=True)
    assert spec.n_samples == 3                                       # the bottom parts (the top has none)
    pos = [I.modem_spectral_score(_modem_frame(rng, p)[0], spec) for p in (3.5, 17.2)]
    neg = [I.modem_spectral_score(_noise(rng)[0], spec) for _ in range(4)]
    assert min(pos) > max(neg)
    back = I.InterferenceModel.from_dict(json.loads(json.dumps(I.InterferenceModel(modem_spectrum=spec).to_dict())))
    np.testing.assert_array_equal(back.modem_spectrum.image, spec.image)


def _ground(img, bearing_gain=True):
    """A ground-like range profile, alike on every bearing, and (optionally) a bearing-dependent
    gain."""
    prof = 40.0 + 80.0 * np.exp(-0.5 * ((np.arange(NR) - 120) / 40.0) ** 2)
    rows = np.linspace(0.7, 1.3, NB)[:, None] if bearing_gain else 1.0
    return (img - 40.0 + prof[None, :]) * rows


def test_the_modem_peak_detector_fires_on_modem_patterns_whatever_their_phase_gain_and_offset():
    rng = np.random.default_rng(11)
    pos = [I.modem_peak_score(a * _modem_frame(rng, p)[0] + b)
           for p, a, b in ((0, 1, 0), (9.3, 0.2, 30), (17, 3, -20))]
    neg = [I.modem_peak_score(a * _ground(_noise(rng)[0]) + b) for a, b in ((1, 0), (0.2, 30), (3, -20))]
    assert min(pos) > 2 * max(neg)
    # gain and offset do not change the score
    f = _modem_frame(rng, 4)[0]
    assert I.modem_peak_score(5 * f + 7) == pytest.approx(I.modem_peak_score(f), rel=1e-3)


@pytest.mark.parametrize("top,bottom", [(True, False), (False, True), (True, True)])
def test_the_pulse_band_detector_finds_the_band_and_its_part_over_a_ground_profile(top, bottom):
    rng = np.random.default_rng(12)
    img, lab = _pulse_frame(rng, 210, top=top, bottom=bottom)
    s = I.pulse_band_scores(_ground(img, bearing_gain=False))
    neg = [I.pulse_band_scores(_ground(_noise(rng)[0], bearing_gain=False)) for _ in range(3)]
    worst = max(max(n["band_top"].score, n["band_bottom"].score) for n in neg)
    for part, on in (("top", top), ("bottom", bottom)):
        m = s[f"band_{part}"]
        if on:
            assert m.score > 2 * worst and m.score > 3
            assert abs(m.col - 210) <= 8
        else:
            assert m.score < max(worst * 1.5, 3)
    boxes = I.pulse_band_boxes(s, top, bottom, img.shape)
    mask = I.pulse_mask(img.shape, boxes)
    truth = lab == LABELS["pulse"]
    assert (mask & truth).sum() / truth.sum() > 0.7 and (mask & truth).sum() / mask.sum() > 0.7


def test_a_bright_object_on_a_few_bearings_is_no_pulse_band():
    rng = np.random.default_rng(13)
    img = _ground(_noise(rng)[0], bearing_gain=False)
    base = I.pulse_band_scores(img)["band_top"].score
    img[40:80, 200:270] += 150                                      # an object: 40 bearings only
    assert I.pulse_band_scores(img)["band_top"].score < 2 * base + 1


def test_new_scores_are_registered():
    assert I.score_info("peak") == ("peak", True)
    assert I.score_info("band_top") == ("band", True) and I.score_info("band_bottom_rows") == (None, None)
    sc = I.interference_scores(_noise(np.random.default_rng(1))[0], I.InterferenceModel())
    assert "peak" in sc["modem"] and "band_top" in sc["pulse"] and "band_bottom" in sc["pulse"]
    assert all(I.score_info(k)[0] is not None for k in ("ncc_top", "sad_bottom", "top_mean", "median"))


def _peak_reference(image, top=16, axis_bins=2, downsample=2):
    """modem_peak_score on the full complex spectrum (its definition, before the half-spectrum
    speed-up)."""
    import cv2

    a = I.Pyramid(image).level(downsample)
    a = a - a.mean(axis=1, keepdims=True)
    a = a - a.mean(axis=0, keepdims=True)
    h, w = a.shape
    F = cv2.dft(np.ascontiguousarray(a * I._hann((h, w))), flags=cv2.DFT_COMPLEX_OUTPUT)
    pw = F[..., 0] ** 2 + F[..., 1] ** 2
    k = axis_bins
    pw[:k + 1] = 0
    pw[h - k:] = 0
    pw[:, :k + 1] = 0
    pw[:, w - k:] = 0
    n = min(top, pw.size)
    return float(np.partition(pw.ravel(), -n)[-n:].sum() / pw.sum())


@pytest.mark.parametrize("shape", [(256, 120), (130, 91), (64, 50), (40, 31)])
def test_the_modem_peak_score_from_the_half_spectrum_is_the_full_spectrums(shape):
    rng = np.random.default_rng(4)
    img = rng.normal(40, 3, shape).astype(np.float32)
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
    img += 20 * (np.sin(0.9 * rr + 0.5 * cc) > 0.3)
    for top in (1, 16, 40):
        for ab in (0, 2, 5):
            ref = _peak_reference(img, top, ab)
            got = I.modem_peak_score(img, top=top, axis_bins=ab)
            assert abs(got - ref) <= 1e-5 * abs(ref)


def test_band_contrast_kernels_match_numpy():
    rng = np.random.default_rng(5)
    img = rng.normal(40, 3, (320, 200)).astype(np.float32)
    B = I._block_means(img, 20, 16)
    np.testing.assert_array_equal(B, img.reshape(20, 16, 200).mean(axis=1, dtype=np.float64))
    np.testing.assert_array_equal(I._col_medians(B, 6, 13), np.median(B[6:13], axis=0))
    Z = rng.normal(0, 1, (7, 33))
    mad = np.median(np.abs(Z - np.median(Z, axis=1, keepdims=True)), axis=1)
    np.testing.assert_array_equal(I._row_mad(Z), mad)


def test_the_pulse_code_detector_sees_a_faint_code_repeated_on_the_edge_bearings_not_a_ground_step():
    from sonarkit.fls.interference import pulse_code_scores, score_info
    rng = np.random.default_rng(3)
    nb, nr = 512, 461
    base = np.ones((nb, 1)) * np.r_[np.full(250, 30.0), np.full(nr - 250, 60.0)]   # a ground onset step
    bits = np.repeat((rng.random(20) < 0.5) * 0.7 + 0.3, 4)[:75]
    clean = base + rng.gamma(2.0, 8.0, (nb, nr))
    img = clean.copy()
    img[:100, 120:195] += 6.0 * bits                                   # faint: under the speckle's sd
    sm = lambda a: __import__("cv2").GaussianBlur(a.astype(np.float32), (5, 5), 1.0)
    s, s0 = pulse_code_scores(sm(img)), pulse_code_scores(sm(clean))
    assert s["code_top"].score > s0["code_top"].score + 0.1
    assert s["code_top"].score > s["code_bottom"].score + 0.1
    assert abs(s["code_top"].col - 120) <= 6 and s["code_top"].row == 0
    # gain and an affine display do not change it
    s2 = pulse_code_scores(sm(img * 3.0 + 10.0))
    assert abs(s2["code_top"].score - s["code_top"].score) < 1e-3
    assert score_info("code_top") == ("code", True) and score_info("code_top_rows") == (None, None)


def test_the_nadir_line_leaves_the_code_score_and_a_code_beside_it_stays():
    # the seabed's nadir echo: a thin line at one range on every bearing, the same fine range
    # structure on every row, which the code score takes for a code; left out (exclude_bins), the
    # line scores as speckle, and a real code elsewhere in the frame keeps its score
    from sonarkit.fls.ground import nadir_line
    from sonarkit.fls.interference import pulse_code_scores

    rng = np.random.default_rng(8)
    nb, nr = 512, 461
    ranges = (np.arange(nr) + 0.5) * 0.195
    clean = 30.0 * rng.gamma(4.0, 0.25, (nb, nr))
    line = clean.copy()
    j = np.arange(40, 62)
    line[:, 40:62] *= 4.0 + 2.0 * np.sin(1.3 * j)                      # 7.8-12.1 m, every bearing, ringing
    sm = lambda a: __import__("cv2").GaussianBlur(a.astype(np.float32), (5, 5), 1.0)

    class _BG:
        mu = np.full(nb, 30.0, np.float32)
        sigma = np.full(nb, 30.0 * 0.5 / 2.5, np.float32)             # the smoothed frames' spread
    sl, s0 = sm(line), sm(clean)
    ex = nadir_line(sl, line, _BG, ranges)
    assert ex is not None and ex[0] <= 40 and ex[1] >= 62 and ex[1] - ex[0] <= 30
    assert nadir_line(s0, clean, _BG, ranges) is None                # speckle: no line
    half = clean.copy()
    half[: nb // 2, 40:62] *= 4.0                                      # on half the bearings: not the bed below
    assert nadir_line(sm(half), half, _BG, ranges) is None
    wide = clean.copy()
    wide[:, 40:75] *= 4.0                                              # 6.8 m: no line (nadir_max_m 5 m)
    wide[:, 75:] *= 2.0                                                # and the bed after it
    assert nadir_line(sm(wide), wide, _BG, ranges) is None
    with_line = pulse_code_scores(sl)["code_top"].score
    left_out = pulse_code_scores(sl, exclude_bins=ex)["code_top"].score
    speckle = pulse_code_scores(s0)["code_top"].score
    assert with_line > speckle + 0.3 and left_out < speckle + 0.05
    bits = np.repeat((rng.random(20) < 0.5) * 0.7 + 0.3, 4)[:75]
    coded = line.copy()
    coded[:100, 200:275] += 40.0 * bits
    sc = sm(coded)
    a, b = pulse_code_scores(sc), pulse_code_scores(sc, exclude_bins=nadir_line(sc, coded, _BG, ranges))
    assert b["code_top"].score > speckle + 0.3 and abs(b["code_top"].col - 200) <= 6
    assert abs(b["code_top"].score - a["code_top"].score) < 0.05 or a["code_top"].col < 100


def _code_coherence_reference(part, hp, depths):
    """The numpy definition of :func:`I._code_coherence` (before its numba kernel)."""
    a = np.ascontiguousarray(part[::2], dtype=np.float64)
    c = np.cumsum(np.pad(a, ((0, 0), (hp + 1, hp)), mode="edge"), axis=1)
    H = a - (c[:, 2 * hp + 1:] - c[:, :-2 * hp - 1]) / (2 * hp + 1)
    H /= np.abs(H).mean(axis=1, keepdims=True) + 1e-6
    out, prev = [], 0
    for k in depths:
        k2 = max(prev + 1, (k + 1) // 2)
        prev = k2
        M, E = H[:k2].mean(axis=0), (H[:k2] ** 2).mean(axis=0)
        out.append(M * M / (E + 0.05 * np.median(E) + 1e-9))
    return out


def test_the_code_kernels_match_their_numpy_definitions():
    rng = np.random.default_rng(11)
    for x in (rng.integers(0, 4, 157).astype(float), rng.normal(0, 1, 230)):    # ties, no ties
        for w in (1, 2, 7, 10, 47):
            ref = np.array([np.median(x[j:j + w]) for j in range(len(x) - w + 1)])
            np.testing.assert_array_equal(I._sliding_medians(x, w), ref)
    assert I._sliding_medians(np.ones(3), 5).size == 0
    part = rng.gamma(2.0, 8.0, (61, 97)).astype(np.float32)
    for got, ref in zip(I._code_coherence(part, 6, [10, 20, 61]), _code_coherence_reference(part, 6, [10, 20, 61])):
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-7)


def _stripes(shape, period=12.0, amp=40.0):
    r, c = np.mgrid[0:shape[0], 0:shape[1]]
    return amp * (np.cos(2 * np.pi * (c * 0.5 + r * np.sqrt(3) / 2) / period) > 0.3)


def test_the_modem_tile_detector_wants_the_periodic_peak_over_most_of_the_frame():
    rng = np.random.default_rng(21)
    full = [a * (_noise(rng)[0] + _stripes((NB, NR))) + b for a, b in ((1, 0), (0.2, 30), (3, -20))]
    part = []                                                       # as strong, on the far 40 % only
    for a, b in ((1, 0), (0.2, 30), (3, -20)):
        img = _noise(rng)[0]
        img[:, 3 * NR // 5:] += _stripes((NB, NR))[:, 3 * NR // 5:]
        part.append(a * img + b)
    pos = [I.modem_tile_score(f) for f in full]
    assert min(pos) > 0.9
    assert max(I.modem_tile_score(f) for f in part) <= 0.5
    assert max(I.modem_tile_score(_ground(_noise(rng)[0])) for _ in range(3)) < 0.2
    # gain and offset do not change the score; the peak share alone cannot tell the partial pattern
    assert I.modem_tile_score(5 * full[0] + 7) == pytest.approx(pos[0])
    assert I.modem_peak_score(part[0]) > 0.5 * I.modem_peak_score(full[0])
    assert I.score_info("tile") == ("tile", True)
    assert "tile" in I.interference_scores(full[0], I.InterferenceModel())["modem"]


def test_tile_score_holds_on_a_sonar_with_few_beams():
    """A 256-beam, 60 degree sonar: the tiles shrink with the frame (8 tiles across 256 beams could
    hold no cycle of the pattern), so modem frames score high and clean frames low."""
    from sonarkit.fls.background import smooth
    from sonarkit.sim import fls as simfls
    from sonarkit.sim.fls_params import SensorParams

    sensor = SensorParams(n_beams=256, n_bins=600, fov_deg=60.0, range_max_m=30.0, tilt_deg=10.0)
    with_m, without, fixed = [], [], []
    for seed in range(6):
        frames, truths = simfls.simulate_set(2, seed=seed, modem_rate=0.5, pulse_rate=0.0, exact_rates=True,
                                             sensor=sensor)
        for f, t in zip(frames, truths):
            s = smooth(f.polar)
            (with_m if t["modem"] else without).append(I.modem_tile_score(s))
            if t["modem"]:
                fixed.append(I.modem_tile_score(s, tiles=(8, 4)))
    assert with_m and without
    assert min(with_m) > max(without) and min(with_m) >= 0.3
    assert np.median(fixed) < np.median(with_m)          # the document-size tiles see less of it


# ----------------------------------------------------------------------------------------------
# the modem pattern's removal (ours, issue 9)
# ----------------------------------------------------------------------------------------------

def _modem_grid(shape, rows, cols, rng, cell=(6, 4), period=30.0, slope_deg=60.0, duty=0.5, level=60.0,
                spread=0.4):
    """A modem-like pattern drawn here (not by the simulator): cells of ``cell`` pixels in sloping
    stripes of ``period`` rows, each cell's level ``level * (1 - spread * U)``, inside the
    ``rows`` x ``cols`` rectangle; and its on-cells."""
    h, w = shape
    r, c = np.mgrid[0:h, 0:w]
    gi, gj = (r // cell[0]) * cell[0], (c // cell[1]) * cell[1]
    on = np.mod(gi - math.tan(math.radians(slope_deg)) * gj, period) < duty * period
    lev = level * (1 - spread * rng.random((h // cell[0] + 1, w // cell[1] + 1)))
    inside = np.zeros(shape, bool)
    inside[rows[0]:rows[1], cols[0]:cols[1]] = True
    on &= inside
    return np.where(on, lev[r // cell[0], c // cell[1]], 0.0).astype(np.float32), on, inside


def _speckle(shape, rng, mean=40.0):
    return (mean * rng.gamma(2.0, 0.5, shape)).astype(np.float32)


def _smooth(img):
    from sonarkit.fls.background import smooth

    return smooth(img)


def test_modem_pattern_takes_out_a_sloping_grid_and_leaves_an_object():
    rng = np.random.default_rng(3)
    shape = (512, 240)
    grid, on, inside = _modem_grid(shape, (180, 512), (60, 240), rng)
    base = _speckle(shape, rng)
    r, c = np.mgrid[0:shape[0], 0:shape[1]]
    obj = ((r - 340) ** 2 / 12.0 ** 2 + (c - 150) ** 2 / 8.0 ** 2) <= 1.0    # an echo under the pattern
    img = _smooth(base + grid + np.where(obj, 60.0, 0.0).astype(np.float32))
    # what no periodic model can take out: the cells' own levels about their mean (0.8 x 60)
    ideal = _smooth(base + grid - np.where(on, 48.0, 0.0).astype(np.float32))
    base = _smooth(base)
    pat = I.modem_pattern(img)
    clean = img - pat
    region = inside & ~obj
    # the grid's variation is mostly gone inside its rectangle (2.4-2.5 times what no periodic
    # model removes before, 1.2-1.3 after, over 41 seeds of this scene) ...
    assert np.std(img[region]) > 1.8 * np.std(ideal[region])
    assert np.std(clean[region]) < 1.4 * np.std(ideal[region])
    # ... and some of its mean: the pattern found adds 40 % of the drawn cells' mean (its peaks
    # miss the cells' sharp edges; the chain takes out ClassifyParams.modem_margin more), the
    # median left over them 0.29-0.31 of the cells' level of 48 (41 seeds) ...
    assert float(pat[region].mean()) > 0.3 * float(grid[region].mean())
    assert abs(float(np.median(clean[region])) - float(np.median(base[region]))) < 0.4 * 48.0
    # ... nothing is taken from the frame away from it (its edge is blurred over about half a
    # 41-pixel fitting window; 75th percentile at most 0.04 sigma over 61 seeds) ...
    from scipy.ndimage import distance_transform_edt

    outside = distance_transform_edt(~inside) > 64
    assert outside.sum() > 20000
    assert np.percentile(np.abs(pat[outside]), 75) < 0.25 * np.std(base)
    # ... and the object stands out of its surroundings as much as it was planted (60)
    ring = inside & ~obj & (((r - 340) ** 2 / 30.0 ** 2 + (c - 150) ** 2 / 20.0 ** 2) <= 1.0)
    assert float(np.median(clean[obj]) - np.median(clean[ring])) > 40.0
    # the pattern's cells are the modem's label: most of the drawn cells (59-67 %), almost none
    # of the pixels between them or away from them
    bgm = (np.full(shape[0], 40.0, np.float32), np.full(shape[0], float(np.std(base)), np.float32))
    m = I.pattern_mask(pat, bgm, 3.0)
    assert m[on].mean() > 0.5 and m[inside & ~on].mean() < 0.05 and m[outside].mean() < 0.01


def test_modem_pattern_follows_the_pattern_s_strength():
    # the same pattern three times as bright on one half of the bearings: the periodic part and its
    # local amplitude follow it; the floor, one level over the frame, makes the found pattern's
    # cells 1.7-1.8 times as bright there (20 seeds), not 3 (a floor of the local size followed it
    # to 3.0 but left the cells at a pattern's edge to be taken for objects, and found as many
    # obstacles in the development seeds' modem frames, 137 against 132 of 469)
    rng = np.random.default_rng(5)
    shape = (512, 240)
    grid, on, inside = _modem_grid(shape, (0, 512), (0, 240), rng, level=30.0, spread=0.0)
    grid[256:] *= 3.0
    pat = I.modem_pattern(_smooth(_speckle(shape, rng) + grid))
    lo, hi = on.copy(), on.copy()
    lo[220:], hi[:292] = False, False                                  # (away from the step)
    ratio = float(pat[hi].mean() / pat[lo].mean())
    flat = I.modem_pattern(_smooth(_speckle(shape, np.random.default_rng(5)) + np.where(on, 60.0, 0.0)))
    assert 1.5 < ratio < 3.5
    assert 0.85 < float(flat[hi].mean() / flat[lo].mean()) < 1.15               # (the same strength)


def test_modem_pattern_is_nothing_on_a_frame_without_one():
    rng = np.random.default_rng(4)
    shape = (512, 240)
    img = _speckle(shape, rng) * np.linspace(1.4, 0.8, shape[1], dtype=np.float32)[None, :]
    r, c = np.mgrid[0:shape[0], 0:shape[1]]
    img[((r - 200) ** 2 + (c - 100) ** 2) < 100] += 80.0                  # an object, no pattern
    img = _smooth(img)
    pat = I.modem_pattern(img)
    assert np.percentile(np.abs(pat), 99) < 0.2 * np.std(img)
    bgm = (np.full(shape[0], 40.0, np.float32), np.full(shape[0], float(np.std(img)), np.float32))
    assert I.pattern_mask(pat, bgm, 3.0).mean() < 0.001
    for bad in ({"peak_factor": 1.0}, {"floor_quantile": 1.5}, {"floor_quantile": -0.1},
                {"min_corr": 0.3, "full_corr": 0.2}):
        with pytest.raises(ValueError):
            I.DestripeParams(**bad)
    # a frame with a NaN is no frame without a pattern: the NaN is left out, the pattern found
    rng = np.random.default_rng(3)
    grid, on, _ = _modem_grid(shape, (180, 512), (60, 240), rng)
    img = _smooth(_speckle(shape, rng) + grid)
    img[10, 10] = np.nan
    pat = I.modem_pattern(img)
    assert np.isfinite(pat).all() and pat[on].mean() > 15.0


def test_classify_frame_finds_an_object_under_the_modem_pattern():
    # the wiring: a BlueView-sized frame whose modem the shipped detector finds; the object under
    # the pattern is an obstacle once the pattern is taken out, and hidden in the modem's pixels
    # without (the document's mask)
    from dataclasses import replace as _rep

    from sonarkit.core.fls import FLSFrame
    from sonarkit.fls.model import default_model
    from sonarkit.fls.pipeline import ClassifyParams, classify_frame

    rng = np.random.default_rng(11)
    shape = (1024, 461)
    b = np.radians(np.linspace(-47.5, 47.5, shape[0]))
    ranges = (np.arange(shape[1]) + 0.5) * 90.0 / shape[1]
    img = 30.0 * rng.gamma(4.0, 0.25, shape)
    grid, on, inside = _modem_grid(shape, (200, 1024), (60, 461), rng, cell=(8, 4), period=40.0, level=90.0)
    r, c = np.mgrid[0:shape[0], 0:shape[1]]
    obj = ((r - 600) ** 2 / 20.0 ** 2 + (c - 250) ** 2 / 8.0 ** 2) <= 1.0
    img = img + (grid + np.where(obj, 120.0, 0.0)) * rng.gamma(4.0, 0.25, shape)
    fr = FLSFrame(polar=np.clip(img, 1, 255).astype(np.float32), bearings=b, ranges=ranges)

    def hits(res):
        return [o for o in res.obstacles if o["box"][0] <= 600 <= o["box"][1] and o["box"][2] <= 250 <= o["box"][3]]

    res = classify_frame(fr, default_model(), ClassifyParams())
    # (over 60 seeds of this scene: the object found in each, 0-5 false obstacles, 1.0 a frame)
    assert res.modem and len(hits(res)) == 1 and len(res.obstacles) - 1 <= 5
    lab = res.labels == LABELS["modem"]                                     # the pattern's cells
    assert lab[on].mean() > 0.95 and lab[inside & ~on].mean() < 0.25
    off = classify_frame(fr, default_model(), _rep(ClassifyParams(), modem_destripe=False))
    assert off.modem and not hits(off)


def test_the_code_prominence_keeps_a_lone_code_and_drops_a_bed_coherent_at_every_range():
    # prom_*: the code score less the part's best band elsewhere along range. A code is one band at
    # one range: its prominence is its code score less a speckle band's. A bed whose patches span
    # the part's bearings (a bed seen at short range) gives every range the same fine structure on
    # every row: its best band is no better than the bands beside it, so its prominence is small
    from sonarkit.fls.interference import _best_elsewhere, pulse_code_scores, score_info

    rng = np.random.default_rng(11)
    nb, nr = 512, 461
    sm = lambda a: __import__("cv2").GaussianBlur(a.astype(np.float32), (5, 5), 1.0)
    clean = 30.0 * rng.gamma(4.0, 0.25, (nb, nr))
    bits = np.repeat((rng.random(20) < 0.5) * 0.7 + 0.3, 4)[:75]
    coded = clean.copy()
    coded[:100, 200:275] += 40.0 * bits
    s = pulse_code_scores(sm(coded))
    assert s["code_top"].score > 0.4 and abs(s["code_top"].col - 200) <= 6
    assert s["prom_top"].col == s["code_top"].col and s["prom_top"].row == 0
    assert s["code_top"].score - 0.1 < s["prom_top"].score <= s["code_top"].score
    # patches 8-20 bins long, each spanning the first 170 bearings, at every range
    bed = clean.copy()
    j, prof = 0, np.ones(nr)
    while j < nr:
        n = int(rng.integers(8, 21))
        prof[j:j + n] = rng.uniform(0.6, 1.6)
        j += n
    bed[:170] *= prof[None, :]
    b = pulse_code_scores(sm(bed))
    assert b["code_top"].score > 0.3                                   # the code score takes it for a code
    assert b["prom_top"].score < b["code_top"].score - 0.15            # its prominence much less
    assert s["prom_top"].score > b["prom_top"].score + 0.3
    assert b["prom_bottom"].score <= b["code_bottom"].score
    assert score_info("prom_top") == ("code", True)
    # a second code a band's width or more away along range takes the first's prominence; one
    # nearer (inside the gap left on each side of the best band) does not
    far, near = coded.copy(), coded.copy()
    far[:100, 360:435] += 40.0 * bits                                  # 85 bins after the first code's end
    near[:100, 300:375] += 40.0 * bits                                 # 25 bins after it: in the gap
    f, n = pulse_code_scores(sm(far)), pulse_code_scores(sm(near))
    assert f["code_top"].score > 0.4 and f["prom_top"].score < 0.15
    assert n["prom_top"].score > n["code_top"].score - 0.1
    # the helper: the best band ending a band's width before, or starting a band's width after
    j0 = np.arange(0, 100)
    con = np.zeros(100)
    con[10], con[40], con[75] = 0.9, 0.7, 0.3                         # best at 40, half width 10
    assert _best_elsewhere([(j0, 10, con)], 40, 10) == 0.9             # 10 + 10 < 30
    con[10] = 0.0
    con[25] = 0.8                                                      # 25 + 10 >= 30: overlaps the gap
    assert _best_elsewhere([(j0, 10, con)], 40, 10) == 0.3             # 75 > 60
    assert _best_elsewhere([(j0, 10, -np.ones(100))], 40, 10) == 0.0
    for j, counted in ((19, True), (20, False), (60, False), (61, True)):   # the rule's edges
        c = np.zeros(100)
        c[40], c[j] = 0.9, 0.5
        assert _best_elsewhere([(j0, 10, c)], 40, 10) == (0.5 if counted else 0.0), j


def test_the_known_score_names_are_the_scores_computed():
    # a model's detector is refused unless it names a score this sonarkit computes
    # (fls.model.FLSModel.from_dict): the two sets must be exactly the scores' keys
    from sonarkit.fls.interference import MODEM_SCORES, PULSE_SCORES, interference_scores, score_info
    from sonarkit.fls.model import default_model

    it = default_model().interference
    img = np.random.default_rng(2).gamma(4.0, 8.0, (256, 200)).astype(np.float32)
    sc = interference_scores(img, it)
    got_p = {k for k in sc["pulse"] if score_info(k)[0] is not None}
    got_m = {k for k in sc["modem"] if score_info(k)[0] is not None}
    assert got_p == PULSE_SCORES
    assert got_m == MODEM_SCORES - ({"spectral"} if it.modem_spectrum is None else set())


def test_pulse_marks_each_part_by_its_own_detectors_method():
    # a model may detect the top part by the code's prominence and the bottom by a template (fls
    # train chooses per part): each part is marked where its own detector put it
    rng = np.random.default_rng(21)
    frames, labels = zip(*[_pulse_frame(rng, col) for col in (40, 150, 300)])
    pt = I.learn_pulse_templates(frames, labels, smoothed=True)
    M, ctx = I.Match, pt.bottom.margin_cols
    s = {"code_top": M(0.4, 0, 260), "prom_top": M(0.35, 0, 260), "code_top_rows": 120, "code_top_width": 80,
         "code_bottom": M(0.1, NB - 120, 30), "prom_bottom": M(0.05, NB - 120, 30), "code_bottom_rows": 120,
         "code_bottom_width": 60,
         "band_top": M(5.0, 0, 200), "band_top_rows": 200, "band_top_width": 70,
         "band_bottom": M(1.0, NB - 200, 10), "band_bottom_rows": 200, "band_bottom_width": 70,
         "ncc_top": M(0.3, 0, 400 - ctx), "ncc_bottom": M(0.9, NB - 300, 90 - ctx)}
    shape = (NB, NR)
    mixed = {"pulse_top": {"score": "prom_top"}, "pulse_bottom": {"score": "ncc_bottom"}}
    boxes = I.pulse_marks(s, mixed, True, True, shape, pt)
    # the code's band for the top (its rows and width), the bottom template at its match, and
    # nothing else: the top, which the code marked, is not marked again by the bottom's template
    assert sorted(boxes) == sorted([(0, 120, 260, 340), (NB - 300, NB, 90, 165)])
    # a template part alone marks the other part at the detected distance, as the document does
    alone = I.pulse_marks(s, mixed, False, True, shape, pt)
    assert (NB - 300, NB, 90, 165) in alone and len(alone) == 2 and all(b[2] == 90 for b in alone)
    # a part that did not fire is not marked
    assert I.pulse_marks(s, mixed, True, False, shape, pt) == [(0, 120, 260, 340)]
    # band_* marks at its own band, not the code's
    assert I.pulse_marks(s, {"pulse_top": {"score": "band_top"}}, True, False, shape, pt) == [(0, 200, 200, 270)]
    # the statistics mark at the templates' best match, as the template scores do
    tm = I.pulse_marks(s, {"pulse_bottom": {"score": "bottom_mean"}}, False, True, shape, pt)
    assert tm and tm == I.pulse_boxes(pt, s["ncc_top"], s["ncc_bottom"], False, True, shape)
    assert I.pulse_marks(s, mixed, False, False, shape, pt) == []


def test_the_code_method_computes_the_code_scores_alone_and_the_same():
    # the chain asks only for the scores its detectors name: "code" (the shipped model's prominence)
    # gives the code's scores as "band" does, without the band scores
    rng = np.random.default_rng(8)
    img, _ = _pulse_frame(rng, 150)
    both = I.pulse_scores(img, None, methods=("band",))
    code = I.pulse_scores(img, None, methods=("code",))
    assert set(code) == {k for k in both if k.startswith(("code_", "prom_"))}
    assert all(code[k] == both[k] for k in code)
    assert not any(k.startswith("band_") for k in code) and any(k.startswith("band_") for k in both)
