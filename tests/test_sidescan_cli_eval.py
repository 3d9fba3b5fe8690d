"""``sonarkit sim sidescan-pairs``, ``sonarkit sidescan evaluate`` and ``sonarkit bench sidescan``."""

import csv
import json

import numpy as np
import pytest

from clihelp import one_line_error, run
from conftest import real_file
from sonarkit.eval.sidescan import summarise

XTF = ("xtf", "scotsman-iver2.xtf")      # the real pairs are crops of this sample's waterfall


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    import pytest as _p

    real_file(*XTF)                      # skip (or fail under SONARKIT_REQUIRE_DATA) without it
    out = tmp_path_factory.mktemp("pairs") / "p"
    with _p.raises(SystemExit) as e:
        from sonarkit.cli import main
        main(["sim", "sidescan-pairs", "--out", str(out), "--real", "3", "--sim", "1", "--seed", "2"])
    assert e.value.code == 0
    return out


def test_the_pair_set_has_its_files_and_truths(pairs):
    idx = json.loads((pairs / "pairs.json").read_text())
    kinds = [p["kind"].split("-")[0] for p in idx["pairs"]]
    assert kinds.count("real") == 3 and kinds.count("sim") == 1 and "featureless" in kinds and "self" in kinds
    for p in idx["pairs"]:
        doc = json.loads((pairs / p["json"]).read_text())
        T = np.array(doc["transform"])
        assert T.shape == (3, 3) and abs(np.linalg.det(T)) > 1e-6
        for k in ("a", "b", "mask_a", "mask_b"):
            assert (pairs / doc[k]).is_file()


def test_evaluate_writes_the_tables_and_recovers_the_self_pair(pairs, tmp_path, capsys):
    code, out, err = run(["sidescan", "evaluate", str(pairs), "--out", str(tmp_path / "e"), "--methods",
                          "orb,akaze", "--no-plots"], capsys)
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "e" / "per_pair.csv")))
    assert len(rows) == 2 * 6
    selfs = [r for r in rows if r["kind"] == "self"]
    assert all(r["recovered"] == "True" and float(r["corner_err_px"]) < 0.5 for r in selfs)
    flat = [r for r in rows if r["kind"] == "featureless"]
    assert all(r["recovered"] == "False" for r in flat)
    methods = list(csv.DictReader(open(tmp_path / "e" / "methods.csv")))
    assert [m["method"] for m in methods] == ["orb", "akaze"]
    for m in methods:
        mine = [r for r in rows if r["method"] == m["method"]]
        head = [r for r in mine if float(r["overlap"]) >= 0.3 and r["kind"] != "featureless"]
        assert int(m["n_pairs"]) == len(head)
        assert int(m["recovered"]) == sum(r["recovered"] == "True" for r in head)
    md = (tmp_path / "e" / "methods.md").read_text()
    assert md.startswith("| method |") and "`akaze`" in md
    s = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert s["n_pairs"] == 6 and {m["method"] for m in s["methods"]} == {"orb", "akaze"}


def test_summarise_counts_only_pairs_with_enough_overlap():
    rows = [{"pair": "a", "kind": "real-all", "overlap": 0.5, "method": "m", "keypoints_a": 10, "keypoints_b": 10,
             "matches": 5, "matched_pct": 50.0, "inliers": 4, "correct": 4, "corner_err_px": 1.0, "recovered": True,
             "time_ms": 3.0},
            {"pair": "b", "kind": "real-all", "overlap": 0.2, "method": "m", "keypoints_a": 10, "keypoints_b": 10,
             "matches": 5, "matched_pct": 50.0, "inliers": 0, "correct": 0, "corner_err_px": float("inf"),
             "recovered": False, "time_ms": 5.0},
            {"pair": "c", "kind": "featureless", "overlap": 0.9, "method": "m", "keypoints_a": 0, "keypoints_b": 0,
             "matches": 0, "matched_pct": 0.0, "inliers": 0, "correct": 0, "corner_err_px": float("inf"),
             "recovered": False, "time_ms": 1.0}]
    (s,) = summarise(rows)
    assert (s["n_pairs"], s["recovered"], s["recovered_pct"]) == (1, 1, 100.0)
    assert s["recovered_all_pct"] == pytest.approx(100 / 3)
    assert s["featureless_recovered"] is False and s["median_corner_err_px"] == 1.0


@pytest.mark.parametrize("args,says", [
    (["sidescan", "evaluate", "/nonexistent/pairs", "--out", "OUT"], "not a folder"),
    (["sidescan", "evaluate", "EMPTY", "--out", "OUT"], "no pair JSON"),
    (["sidescan", "evaluate", "PAIRS", "--out", "OUT", "--methods", "foo"], "--methods"),
    (["sim", "sidescan-pairs", "--out", "OUT", "--real", "-1"], "negative"),
])
def test_bad_input_is_one_line(pairs, tmp_path, capsys, args, says):
    (tmp_path / "empty").mkdir()
    args = [a.replace("OUT", str(tmp_path / "o")).replace("EMPTY", str(tmp_path / "empty"))
            .replace("PAIRS", str(pairs)) for a in args]
    code, out, err = run(args, capsys)
    assert one_line_error(code, err) and says in err, err
    assert not (tmp_path / "o").exists()


def test_a_broken_pair_json_is_one_line(pairs, tmp_path, capsys):
    import shutil

    d = tmp_path / "broken"
    shutil.copytree(pairs, d)
    first = json.loads((d / "pairs.json").read_text())["pairs"][0]["json"]
    (d / first).write_text("{not json")
    code, out, err = run(["sidescan", "evaluate", str(d), "--out", str(tmp_path / "o")], capsys)
    assert one_line_error(code, err) and first in err, err


def test_bench_sidescan_rows(monkeypatch):
    import sonarkit.eval.bench_sidescan as B
    import sonarkit.sidescan.features as F

    real_file(*XTF)                      # the pair rows time a crop of the sample's waterfall

    monkeypatch.setattr(F, "METHODS", ("orb", "suha"))
    rows = B.run_bench(repeats=1)
    names = [r.name for r in rows]
    assert names[-2:] == ["sidescan_pair_orb", "sidescan_pair_suha"]
    pair_rows = {r.name: r for r in rows if r.name.startswith("sidescan_pair_")}
    assert pair_rows["sidescan_pair_orb"].target_ms == 150.0 and pair_rows["sidescan_pair_suha"].target_ms == 300.0
    for r in pair_rows.values():
        assert r.median_ms > 0 and r.info["keypoints"][0] > 0
        assert r.info["corner_err_px"] is not None and r.info["corner_err_px"] < 3.0
    wf = [r for r in rows if r.name == "sidescan_waterfall"][0]
    if wf.skipped is None:
        assert wf.ratio > 0 and wf.target_ratio == 0.5 and wf.better == "higher"


def test_a_pair_with_a_null_overlap_or_tiny_images_is_one_line(pairs, tmp_path, capsys):
    import shutil

    import cv2

    d = tmp_path / "bad"
    shutil.copytree(pairs, d)
    first = json.loads((d / "pairs.json").read_text())["pairs"][0]["json"]
    doc = json.loads((d / first).read_text())
    doc["overlap"] = None
    (d / first).write_text(json.dumps(doc))
    code, out, err = run(["sidescan", "evaluate", str(d), "--out", str(tmp_path / "o")], capsys)
    assert one_line_error(code, err) and "overlap" in err, err
    doc["overlap"] = 0.5
    (d / first).write_text(json.dumps(doc))
    cv2.imwrite(str(d / doc["a"]), np.zeros((1, 1), np.uint8))
    cv2.imwrite(str(d / doc["mask_a"]), np.zeros((1, 1), np.uint8))
    code, out, err = run(["sidescan", "evaluate", str(d), "--out", str(tmp_path / "o")], capsys)
    assert one_line_error(code, err) and "too small" in err, err


def test_match_takes_a_plain_waterfall_pngs_zeros_as_no_data(tmp_path):
    from sonarkit.cli.sidescan_match import read_input

    import cv2

    img = np.random.default_rng(0).integers(1, 256, (200, 300)).astype(np.uint8)
    img[:, 140:160] = 0                                    # the nadir strip of a waterfall.png
    cv2.imwrite(str(tmp_path / "w.png"), img)
    _, mask, desc = read_input(tmp_path / "w.png")
    assert mask is not None and mask[:, 141:159].all() and not mask[:, :130].any() and "no data" in desc
    cv2.imwrite(str(tmp_path / "full.png"), np.full((50, 60), 7, np.uint8))
    assert read_input(tmp_path / "full.png")[1] is None
