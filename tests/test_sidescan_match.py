"""Matching and geometric verification (sidescan.match) and ``sonarkit sidescan match``."""

import json
import math

import numpy as np
import pytest

from sonarkit.cli import main
from sonarkit.sidescan.features import METHODS, detect_and_describe
from sonarkit.sidescan.match import (MODELS, MatchParams, MatchResult, apply, bench_pair, corner_error,
                                     correct_mask, correct_matches, estimate, match_features, match_images,
                                     msac_similarity, plot_matches)
from sonarkit.sidescan.prep import NO_PREP

from test_sidescan_features import texture


def similarity(rot_deg, scale, tx, ty, cx=366.0, cy=150.0):
    """Rotation and scale about (cx, cy), then the shift."""
    t = math.radians(rot_deg)
    c, s = math.cos(t) * scale, math.sin(t) * scale
    return np.array([[c, -s, cx - c * cx + s * cy + tx], [s, c, cy - s * cx - c * cy + ty], [0, 0, 1.0]])


def warp(img, T, shape=None, noise=2.0, seed=1):
    """``img`` seen through ``T`` (B(T p) = A(p)), mild noise; and B's no-data mask."""
    import cv2

    h, w = shape or img.shape
    b = cv2.warpPerspective(img.astype(np.float32), T, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
    valid = cv2.warpPerspective(np.ones(img.shape, np.uint8), T, (w, h), flags=cv2.INTER_NEAREST, borderValue=0) > 0
    b = b + np.random.default_rng(seed).normal(0, noise, b.shape)
    b[~valid] = 0
    return np.clip(b, 0, 255).astype(np.uint8), ~valid


@pytest.fixture(scope="module")
def scene():
    return texture(seed=11)


@pytest.fixture(scope="module")
def sim_pair(scene):
    T = similarity(9.0, 1.06, 18.0, -12.0)
    b, mb = warp(scene, T)
    return scene, b, mb, T


# ------------------------------------------------------------------------------- hand-made cases

def test_corner_error_and_correct_matches_on_hand_cases():
    shift = np.array([[1.0, 0, 3], [0, 1, 4], [0, 0, 1]])
    assert corner_error(shift, np.eye(3), (10, 20)) == pytest.approx(5.0)
    assert corner_error(np.eye(3), np.eye(3), (10, 20)) == 0.0
    assert corner_error(None, np.eye(3), (10, 20)) == math.inf
    # a 90 degree turn about the origin against the identity: corners (0,0) (19,0) (19,9) (0,9)
    turn = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    d = [0.0, math.hypot(19, 19), math.hypot(19 + 9, 19 - 9), math.hypot(9, 9)]
    assert corner_error(turn, np.eye(3), (10, 20)) == pytest.approx(np.mean(d))
    xy_a = np.array([[10.0, 10], [20, 20], [30, 30], [40, 40]])
    xy_b = np.array([[13.0, 14], [23, 24], [33.5, 34], [0, 0]])
    r = MatchResult("x", "similarity", 4, 4, xy_a, xy_b, np.array([[0, 0], [1, 1], [2, 2], [3, 3], [0, 3]]),
                    np.zeros(5), np.zeros(5, bool), None)
    assert correct_mask(r, shift, 3.0).tolist() == [True, True, True, False, False]
    assert correct_matches(r, shift, 3.0) == 3
    assert correct_matches(r, shift, 0.25) == 2
    empty = MatchResult("x", "similarity", 0, 0, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2), int),
                        np.zeros(0), np.zeros(0, bool), None)
    assert correct_matches(empty, shift) == 0


def test_msac_similarity_recovers_the_transform_among_many_outliers():
    rng = np.random.default_rng(0)
    T = similarity(-14.0, 0.9, 25, 7)
    a = rng.uniform(0, 700, (300, 2))
    b = apply(T, a) + rng.normal(0, 0.3, a.shape)
    out = rng.random(300) < 0.75                              # three in four are outliers
    b[out] = rng.uniform(0, 700, (out.sum(), 2))
    E, inl = msac_similarity(a, b, threshold=2.0)
    assert corner_error(E, T, (299, 732)) < 0.5
    assert (inl == ~out).mean() > 0.98
    assert np.allclose(E[2], [0, 0, 1]) and np.isclose(E[0, 0], E[1, 1]) and np.isclose(E[0, 1], -E[1, 0])


@pytest.mark.parametrize("model", MODELS)
def test_estimate_each_model_with_outliers(model):
    rng = np.random.default_rng(1)
    if model == "homography":
        T = np.array([[1.02, 0.05, 10], [-0.03, 0.98, -6], [2e-5, -1e-5, 1.0]])
    elif model == "affine":
        T = np.array([[1.05, 0.12, 10], [-0.08, 0.93, -6], [0, 0, 1.0]])
    else:
        T = similarity(6.0, 1.1, 10, -6)
    a = rng.uniform(0, 700, (200, 2))
    b = apply(T, a) + rng.normal(0, 0.3, a.shape)
    out = rng.random(200) < 0.5
    b[out] = rng.uniform(0, 700, (out.sum(), 2))
    E, inl, why = estimate(a, b, MatchParams(model=model))
    assert why == "" and corner_error(E, T, (299, 732)) < 1.0
    assert (inl == ~out).mean() > 0.95


def test_estimate_gives_no_transform_rather_than_an_exception():
    rng = np.random.default_rng(2)
    for k in (0, 1, 3, 5):
        E, inl, why = estimate(rng.random((k, 2)), rng.random((k, 2)), MatchParams())
        assert E is None and len(inl) == k and "fewer" in why
    a = rng.uniform(0, 700, (100, 2))
    E, _, why = estimate(a, rng.uniform(0, 700, (100, 2)), MatchParams(model="homography"))
    assert E is None and why
    mirror = a * [-1, 1]                                      # a reflection is no seabed motion
    E, _, why = estimate(a, mirror, MatchParams(model="affine"))
    assert E is None and "mirror" in why
    with pytest.raises(ValueError):
        MatchParams(model="projective")
    with pytest.raises(ValueError):
        MatchParams(ratio=1.5)


# ------------------------------------------------------------------------------- known transforms

@pytest.mark.parametrize("method", METHODS)
def test_every_method_recovers_a_known_similarity(sim_pair, method):
    a, b, mb, T = sim_pair
    r = match_images(a, b, method, MatchParams(), mask_b=mb)
    assert r.transform is not None, r.message
    assert corner_error(r.transform, T, a.shape) < 2.0
    n_ok = correct_matches(r, T, 3.0)
    assert n_ok >= 15 and r.n_inliers >= 15
    # the inliers are the correct matches (a few borderline ones aside)
    ok = correct_mask(r, T, 3.0)
    assert (ok[r.inliers]).mean() > 0.9
    assert r.time_ms > 0 and set(r.breakdown) >= {"prep_ms", "detect_a_ms", "describe_a_ms", "match_ms", "verify_ms"}
    assert r.matches.shape == (r.n_matches, 2) and r.inliers.dtype == bool


@pytest.mark.parametrize("model,method", [("homography", "sift"), ("homography", "orb"), ("affine", "suhasu")])
def test_homography_and_affine_models(scene, model, method):
    T = (np.array([[1.03, 0.04, 12], [-0.02, 0.97, -8], [3e-5, 2e-5, 1.0]]) if model == "homography"
         else np.array([[1.04, 0.10, 12], [-0.07, 0.95, -8], [0, 0, 1.0]]))
    b, mb = warp(scene, T)
    r = match_images(scene, b, method, MatchParams(model=model), mask_b=mb)
    assert r.transform is not None and corner_error(r.transform, T, scene.shape) < 2.0
    assert correct_matches(r, T) >= 20


def test_cross_check_strategy(sim_pair):
    a, b, mb, T = sim_pair
    r = match_images(a, b, "orb", MatchParams(strategy="cross"), mask_b=mb)
    assert corner_error(r.transform, T, a.shape) < 2.0
    # mutual nearest neighbours: each index at most once
    assert len(set(r.matches[:, 0])) == len(set(r.matches[:, 1])) == r.n_matches


def test_unique_keeps_one_match_per_b_keypoint(sim_pair):
    a, b, mb, T = sim_pair
    fa, fb = detect_and_describe(a, "fast"), detect_and_describe(b, "fast", mb)
    loose = match_features(fa, fb, MatchParams(ratio=1.0, unique=False))
    strict = match_features(fa, fb, MatchParams(ratio=1.0, unique=True))
    assert len(np.unique(loose.matches[:, 1])) < loose.n_matches
    assert len(np.unique(strict.matches[:, 1])) == strict.n_matches


def test_resized_images_give_the_transform_in_their_own_pixels(scene):
    """Preparation resizes to 732 x 299: keypoints and the transform come back in the pixels of the
    images given."""
    import cv2

    big = cv2.resize(scene, (1098, 449), interpolation=cv2.INTER_CUBIC)     # 1.5 x
    T = similarity(5.0, 1.0, 20, 10, cx=549, cy=224)
    b, mb = warp(big, T)
    r = match_images(big, b, "sift", MatchParams(), mask_b=mb)
    assert corner_error(r.transform, T, big.shape) < 3.0
    assert r.xy_a[:, 0].max() > 740                          # beyond the 732 of the prepared image
    assert correct_matches(r, T, 4.5) > 0.8 * r.n_inliers


def test_a_featureless_pair_gives_no_transform_and_no_exception():
    rng = np.random.default_rng(5)
    flat_a = np.full((299, 732), 120, np.uint8)
    flat_b = (np.linspace(60, 180, 732)[None, :] * np.ones((299, 1))).astype(np.uint8)
    noise_a = (rng.random((299, 732)) * 255).astype(np.uint8)
    noise_b = (rng.random((299, 732)) * 255).astype(np.uint8)
    for m in ("surf", "harris", "suhasu", "orb", "sift", "brisk"):
        for a, b in ((flat_a, flat_b), (noise_a, noise_b)):
            r = match_images(a, b, m)
            assert r.transform is None and r.message and r.n_inliers == 0
            assert r.inliers.shape == (r.n_matches,)
    # no keypoints at all on one side
    r = match_images(flat_a, noise_b, "orb")
    assert r.keypoints_a == 0 and r.transform is None and r.n_matches == 0


def test_a_self_pair_matches_everything_exactly(scene):
    r = match_images(scene, scene, "suhasu")
    assert corner_error(r.transform, np.eye(3), scene.shape) < 0.05
    assert r.n_inliers == r.n_matches > 0.8 * r.keypoints_a


def test_plot_matches_writes_a_side_by_side_png(tmp_path, sim_pair):
    import cv2

    a, b, mb, T = sim_pair
    r = match_images(a, b, "orb", mask_b=mb)
    plot_matches(tmp_path / "m.png", a, b, r)
    img = cv2.imread(str(tmp_path / "m.png"))
    assert img.shape[1] == a.shape[1] + 8 + b.shape[1] and img.shape[0] > a.shape[0]
    green = (img[..., 1] > 150) & (img[..., 0] < 80) & (img[..., 2] < 80)
    assert green.sum() > 500
    none = match_images(a, np.full_like(b, 100), "orb")
    plot_matches(tmp_path / "n.png", a.astype(np.uint16) * 200, b, none)     # 16-bit shown too
    assert (tmp_path / "n.png").stat().st_size > 0


def test_bench_pair_reports_medians_on_one_thread(sim_pair):
    import cv2

    a, b, mb, T = sim_pair
    before = cv2.getNumThreads()
    out = bench_pair(a, b, ["orb", "fast"], repeats=2, mask_b=mb)
    assert cv2.getNumThreads() == before
    assert out["threads"] == 1 and set(out["methods"]) == {"orb", "fast"}
    for m, v in out["methods"].items():
        assert v["time_ms"] > 0 and v["transform_found"] and v["inliers"] > 10
        assert v["time_ms"] >= v["detect_describe_ms"]


# ------------------------------------------------------------------------------------------ CLI

from clihelp import one_line_error, run  # noqa: E402


@pytest.fixture(scope="module")
def pair_files(sim_pair, tmp_path_factory):
    import cv2

    a, b, mb, T = sim_pair
    d = tmp_path_factory.mktemp("pair")
    cv2.imwrite(str(d / "a.png"), a)
    cv2.imwrite(str(d / "b.tif"), b.astype(np.uint16) * 257)                 # 16-bit TIFF
    cv2.imwrite(str(d / "b_mask.png"), mb.astype(np.uint8) * 255)
    cv2.imwrite(str(d / "flat.png"), np.full((299, 732), 90, np.uint8))
    (d / "notes.txt").write_text("not an image\n")
    return d, T


def test_cli_match_writes_json_and_png(pair_files, tmp_path, capsys):
    d, T = pair_files
    out = tmp_path / "m"
    code, so, se = run(["sidescan", "match", str(d / "a.png"), str(d / "b.tif"), "--mask-b", str(d / "b_mask.png"),
                        "--method", "orb", "--out", str(out)], capsys)
    assert code == 0, se
    doc = json.loads((out / "match.json").read_text())
    for k in ("method", "keypoints_a", "keypoints_b", "matches", "inliers", "transform", "time_ms", "breakdown_ms"):
        assert k in doc
    assert doc["method"] == "orb" and doc["inliers"] > 15 and doc["settings"]["mask_b"] is True
    assert corner_error(np.array(doc["transform"]), T, (299, 732)) < 2.0
    assert (out / "matches.png").stat().st_size > 1000
    assert "inliers" in so and len(so.strip().splitlines()) == 1
    assert not [p for p in out.iterdir() if p.name.startswith(".")]          # nothing staged left


def test_cli_match_reads_a_waterfall_folder(pair_files, tmp_path, capsys):
    import cv2

    d, T = pair_files
    wf = tmp_path / "wf"
    wf.mkdir()
    cv2.imwrite(str(wf / "waterfall.png"), cv2.imread(str(d / "b.tif"), cv2.IMREAD_UNCHANGED))
    cv2.imwrite(str(wf / "nadir_mask.png"), cv2.imread(str(d / "b_mask.png"), cv2.IMREAD_UNCHANGED))
    (wf / "waterfall.json").write_text(json.dumps({"rows": 299, "cols": 732}))
    for b in (wf, wf / "waterfall.json"):
        code, so, se = run(["sidescan", "match", str(d / "a.png"), str(b), "--method", "fast", "--out",
                            str(tmp_path / "o")], capsys)
        assert code == 0, se
        assert "no-data mask" in so
        doc = json.loads((tmp_path / "o" / "match.json").read_text())
        assert corner_error(np.array(doc["transform"]), T, (299, 732)) < 2.0


def test_cli_no_transform_is_a_warning_and_exit_0(pair_files, tmp_path, capsys):
    d, _ = pair_files
    out = tmp_path / "n"
    code, so, se = run(["sidescan", "match", str(d / "a.png"), str(d / "flat.png"), "--method", "harris",
                        "--out", str(out)], capsys)
    assert code == 0
    doc = json.loads((out / "match.json").read_text())
    assert doc["transform"] is None and doc["inliers"] == 0
    warn = [ln for ln in se.strip().splitlines() if ln]
    assert len(warn) == 1 and warn[0].startswith("sonarkit: warning:") and "no transform" in warn[0]
    assert (out / "matches.png").exists()



def test_a_model_of_too_few_inliers_is_named_as_rejected():
    """Four matches that agree (a shift) and four that do not: the best model's inliers are named as
    too few and none kept, so the reported inlier count (0) and the message agree."""
    from sonarkit.sidescan.match import MatchParams, estimate

    rng = np.random.default_rng(5)
    pa = rng.uniform(0, 200, (8, 2))
    pb = pa + [5.0, -3.0]
    pb[4:] = rng.uniform(0, 200, (4, 2))
    T, inl, why = estimate(pa, pb, MatchParams(model="similarity", min_inliers=6))
    assert T is None and not inl.any()
    assert why.startswith("the best model has ") and "fewer than the 6 needed, so none is kept" in why


def test_cli_ratio_with_cross_check_says_it_is_not_used(pair_files, tmp_path, capsys):
    d, _ = pair_files
    code, so, se = run(["sidescan", "match", str(d / "a.png"), str(d / "b.tif"), "--cross-check", "--ratio", "0.8",
                        "--out", str(tmp_path / "x")], capsys)
    assert code == 0 and "--ratio 0.8: not used with --cross-check" in se
    assert json.loads((tmp_path / "x" / "match.json").read_text())["settings"]["ratio"] is None


@pytest.mark.parametrize("case", ["missing", "text", "method", "model", "ratio", "folder", "mask-size"])
def test_cli_bad_input_is_one_line_and_exit_2(pair_files, tmp_path, capsys, case):
    d, _ = pair_files
    a, b = str(d / "a.png"), str(d / "b.tif")
    extra = []
    if case == "missing":
        b = str(d / "nope.png")
    elif case == "text":
        b = str(d / "notes.txt")
    elif case == "method":
        extra = ["--method", "kaze"]
    elif case == "model":
        extra = ["--model", "projective"]
    elif case == "ratio":
        extra = ["--ratio", "1.5"]
    elif case == "folder":
        b = str(tmp_path)
    else:
        import cv2

        cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint8))
        extra = ["--mask-b", str(tmp_path / "small.png")]
    out = tmp_path / "e"
    code, so, se = run(["sidescan", "match", a, b, "--out", str(out), *extra], capsys)
    assert one_line_error(code, se), se
    assert not out.exists()


def test_cli_choices_are_the_librarys():
    from sonarkit.cli.sidescan_match import METHOD_CHOICES, MODEL_CHOICES

    assert METHOD_CHOICES == METHODS and MODEL_CHOICES == MODELS


def test_cli_module_imports_nothing_heavy():
    import subprocess
    import sys

    code = ("import sys, sonarkit.cli.sidescan_match; heavy = ('numba', 'cv2', 'matplotlib', 'scipy', 'mahotas'); "
            "print(*sorted(m for m in sys.modules if m in heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == []


def test_no_prep_option(pair_files, tmp_path, capsys):
    d, T = pair_files
    code, so, se = run(["sidescan", "match", str(d / "a.png"), str(d / "b.tif"), "--mask-b", str(d / "b_mask.png"),
                        "--method", "sift", "--no-prep", "--model", "affine", "--out", str(tmp_path / "p")], capsys)
    assert code == 0, se
    doc = json.loads((tmp_path / "p" / "match.json").read_text())
    assert doc["settings"]["prep"] is False and doc["model"] == "affine"
    assert corner_error(np.array(doc["transform"]), T, (299, 732)) < 2.0
    assert NO_PREP.resize is None
