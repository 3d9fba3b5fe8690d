"""Sector scans, the 0/360 seam, reversed sweeps, the ground truth's checks, the log false scale,
one detection per corner echo, and seeds that do not depend on the echo models asked for."""

import json
import math
import shutil

import numpy as np
import pytest

from sonarkit.cli import main
from sonarkit.core.model import PolarImage, bin_ranges
from sonarkit.segment.cluster import clusters, components
from sonarkit.segment.methods import polar_pixels, ridge_detect
from sonarkit.segment.scoring import normalised_metrics
from sonarkit.segment.truth import corner_masks
from sonarkit.sim.campaign import campaign_plan, scan_seed

SQUARE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])


def test_a_corner_outside_a_sector_is_not_visible():
    # the sonar at the centre looking north (yaw 0); the corners lie at 45, 135, 225, 315 deg
    sector = np.radians(np.arange(40) * 1.8)               # 0..70 deg: only the 45 deg corner
    m = corner_masks(SQUARE, (2.0, 2.0, 0.0), sector, 399, 5.0, full_turn=False)
    vis = [c for c in m.corners if c["visible"]]
    assert len(vis) == 1
    assert math.degrees(vis[0]["bearing_rad"]) == pytest.approx(45.0)
    assert vis[0]["row"] == pytest.approx(25.0)
    assert m.positive.sum() > 0 and set(np.unique(m.region)) == {0, 1 + m.corners.index(vis[0])}
    full = np.radians(np.arange(200) * 1.8)
    assert corner_masks(SQUARE, (2.0, 2.0, 0.0), full, 399, 5.0).n_visible == 4


def test_a_streak_across_the_seam_is_one_component_on_a_full_turn():
    m = np.zeros((200, 50), bool)
    m[195:200, 10] = True
    m[0:5, 10] = True
    assert len(components(m)) == 2                          # the plain image: two pieces
    c = components(m, wrap_rows=True)
    assert len(c) == 1 and c.area[0] == 10 and c.row[0] == pytest.approx(199.5)
    assert len(clusters(m, full_turn=True)) == 1
    assert len(clusters(m, full_turn=False)) == 2           # 195..199 and 0..4 are 195 lines apart
    # a diagonal touch across the seam counts too (8-connectivity)
    d = np.zeros((200, 50), bool)
    d[199, 20] = True
    d[0, 21] = True
    assert len(components(d, wrap_rows=True)) == 1


def test_polar_pixels_on_a_reversed_sweep_at_its_last_beam():
    bear = np.radians(60.0 - np.arange(30) * 2.0)           # 60 -> 2 degrees, decreasing
    ranges = bin_ranges(100, 10.0)
    scan = PolarImage(np.zeros((30, 100), np.uint8), bear, ranges, np.arange(30.0))
    for b_deg, row in ((2.0 - 0.6, 29.3), (2.0 + 0.6, 28.7), (60.0 - 0.6, 0.3)):
        r, c = polar_pixels([5.0], [math.radians(b_deg)], scan)
        assert r[0] == pytest.approx(row, abs=1e-9), b_deg
        assert c[0] == pytest.approx(5.0 / 0.1 - 0.5)


def test_the_log_false_scale_separates_few_from_many():
    lin = normalised_metrics([3, 3, 3], [0.3, 50.0, 1500.0], [0.01] * 3, [0.01] * 3, [1, 1, 1])
    log = normalised_metrics([3, 3, 3], [0.3, 50.0, 1500.0], [0.01] * 3, [0.01] * 3, [1, 1, 1], false_scale="log")
    assert lin["c_fd"][1] > 0.96                          # eq. 3.5: 50 false a scan scores like 0.3
    assert log["c_fd"][0] == 1.0 and log["c_fd"][2] == 0.0
    assert log["c_fd"][1] == pytest.approx(1 - (math.log1p(50) - math.log1p(0.3)) /
                                           (math.log1p(1500) - math.log1p(0.3)))
    assert log["c_fd"][1] < 0.5
    with pytest.raises(ValueError):
        normalised_metrics([1], [1], [1], [1], [1], false_scale="sqrt")


def test_ridge_gives_one_detection_per_corner_echo():
    # a square tank's four corners as isolated two-beam echoes on a dark, noisy scan
    rng = np.random.default_rng(3)
    H, W = 200, 399
    img = rng.integers(0, 30, (H, W)).astype(np.uint8)
    for row in (25, 75, 125, 175):
        img[row - 1:row + 2, 200:204] = 220
    bear = np.radians(np.arange(H) * 1.8)
    scan = PolarImage(img, bear, bin_ranges(W, 5.0), np.arange(H) * 0.1)
    det = ridge_detect(scan)
    assert len(det) == 4
    assert sorted(np.round(det.row).astype(int).tolist()) == [25, 75, 125, 175]
    assert np.all(np.abs(det.col - 201.5) < 1.0)


def test_a_scan_renders_the_same_whichever_echo_models_are_asked_for():
    smooth_only = [it for it in campaign_plan(["smooth"])]
    every = [it for it in campaign_plan() if it["echo"] == "smooth"]
    assert [scan_seed(0, a) for a in smooth_only] == [scan_seed(0, b) for b in every]
    assert len({scan_seed(0, it) for it in campaign_plan()}) == 144
    assert scan_seed(1, every[0]) != scan_seed(0, every[0])


@pytest.fixture(scope="module")
def one_scan(rough_campaign):
    return rough_campaign


@pytest.mark.parametrize("field,value,says", [
    ("corner_ids", [0, 99], "corner_ids"), ("corner_ids", "abc", "corner_ids"), ("corner_ids", [-1], "corner_ids"),
    ("range_m", -5, "range_m"), ("range_m", "abc", "range_m"), ("range_m", 50.0, "disagrees"),
    ("beam_width_deg", "x", "beam_width_deg"), ("scan_index", 100, "scan_index"), ("scan_index", -1, "scan_index"),
    ("pose", {"x": float("nan"), "y": 1.0, "yaw_deg": 0.0}, "pose.x"), ("polygon", [[0, 0], [1, 1]], "polygon"),
])
def test_a_bad_ground_truth_field_is_one_line_naming_it(one_scan, tmp_path, capsys, field, value, says):
    ds = tmp_path / "ds"
    ds.mkdir()
    shutil.copy(one_scan / "p5_r05_g050.npz", ds / "p5_r05_g050.npz")
    t = json.loads((one_scan / "p5_r05_g050.truth.json").read_text())
    t[field] = value
    (ds / "p5_r05_g050.truth.json").write_text(json.dumps(t))
    with pytest.raises(SystemExit) as e:
        main(["segment", "evaluate", str(ds), "--out", str(tmp_path / "o"), "--repeat", "1", "--no-plots"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2 and len(lines) == 1 and lines[0].startswith("sonarkit: error:"), err
    assert says in err and "p5_r05_g050" in err
    assert not (tmp_path / "o" / "results.csv").exists()


def test_fused_inside_wall_rule_only_removes_ridge_corners_inside_one_wall(one_scan):
    from dataclasses import replace

    from sonarkit.eval.segment import load_dataset
    from sonarkit.segment.classify import classify
    from sonarkit.segment.methods import FusedParams, fused_detect

    items = load_dataset(one_scan.parent)
    removed = kept_correct = 0
    for it in items[:12]:
        base = fused_detect(it.scan)
        strict = fused_detect(it.scan, replace(FusedParams(), inside_wall_m=0.6))
        # every strict detection is one of the default ones
        pairs = {(round(r, 6), round(c, 6)) for r, c in zip(base.row, base.col)}
        assert {(round(r, 6), round(c, 6)) for r, c in zip(strict.row, strict.col)} <= pairs
        removed += len(base) - len(strict)
        rb = classify(base, it.masks, it.scan.bearings, it.scan.bin_length)
        rs = classify(strict, it.masks, it.scan.bearings, it.scan.bin_length)
        assert rs.uncertain + rs.false <= rb.uncertain + rb.false
        kept_correct += rs.correct - rb.correct
    assert removed > 0                 # rough walls with windows: some bumps inside walls go
    assert kept_correct >= -1          # and (almost) no corner with them
