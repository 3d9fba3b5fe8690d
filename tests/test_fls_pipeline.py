"""Document E's chain: the mixture rule, training with ROC-calibrated detectors, the model file, the
whole-frame classification on a small seeded simulated set, and the command line."""

import csv
import json
import os
import math

import numpy as np
import pytest

from clihelp import one_line_error, run
from conftest import real_file
from sonarkit.core.errors import InputError
from sonarkit.core.fls import LABELS
from sonarkit.fls.model import FLSModel, load_model, save_model
from sonarkit.fls.pipeline import _mixture_fast, classify_frame, mixture, row_median_iqr
from sonarkit.fls.train import choose_detector, train_model
from sonarkit.sim.fls import simulate_set


def test_mixture_is_the_max_rule():
    bg = np.array([[0.98, 0, 0, 0.98]], np.float32)
    modem = np.array([[0, 1, 0, 1]], np.float32)
    ground = np.array([[0.95, 0.95, 0.95, 0]], np.float32)
    best, lab = mixture({"background": bg, "modem": modem, "ground": ground})
    np.testing.assert_allclose(best, [[0.98, 1, 0.95, 1]])
    assert lab.tolist() == [[LABELS["background"], LABELS["modem"], LABELS["ground"], LABELS["modem"]]]
    # the one-pass version used per frame gives the same on random score images
    rng = np.random.default_rng(0)
    p = [(rng.random((30, 40)) < 0.4) * v for v in (0.98, 1.0, 1.0, 0.95)]
    b1, l1 = mixture({"background": p[0], "modem": p[1], "pulse": p[2], "ground": p[3]})
    b2, l2 = _mixture_fast(*[x.astype(np.float32) for x in p])
    on = b1 > 0
    np.testing.assert_allclose(b1, b2)
    assert (l1[on] == l2[on]).all()


def test_row_median_iqr():
    rng = np.random.default_rng(1)
    img = rng.normal(50, 4, (6, 4000)).astype(np.float32)
    img[2] += 30
    mask = np.ones(img.shape, bool)
    mask[5] = False
    med, sig = row_median_iqr(img, mask)
    assert abs(med[2] - 80) < 0.6 and abs(med[0] - 50) < 0.6 and abs(sig[0] - 4) < 0.4
    assert abs(med[5] - np.median(med[:5])) < 1e-9          # an empty row takes the rows' median


def test_choose_detector_prefers_the_separating_score():
    truth = [True] * 10 + [False] * 90
    rng = np.random.default_rng(2)
    good = np.r_[rng.normal(5, 1, 10), rng.normal(0, 1, 90)]
    poor = rng.normal(0, 1, 100)
    d, table = choose_detector({"ncc": good, "mean": poor}, truth, 0.02)
    assert d["score"] == "ncc" and d["tpr"] >= 0.9 and d["fpr"] <= 0.02
    assert table["mean"]["tpr"] < d["tpr"]
    d, _ = choose_detector({"sad": -good}, truth, 0.02)      # SAD fires below its threshold
    assert d["greater"] is False and d["tpr"] >= 0.9


def test_choose_detector_ignores_the_frames_left_out():
    # a top-pulse detector calibrated on the top-pulse frames against the frames with no pulse at
    # all: bottom-only pulse frames (their band's faint middle reaches the top) are not its false
    # positives, so they must not lift its threshold
    rng = np.random.default_rng(3)
    top = [True] * 20 + [False] * 100 + [False] * 20          # 20 top, 100 clean, 20 bottom-only
    score = np.r_[rng.uniform(0.5, 1.0, 20), rng.uniform(0.0, 0.3, 100), rng.uniform(0.6, 0.9, 20)]
    use = [True] * 120 + [False] * 20
    d_all, _ = choose_detector({"code_top": score}, top, 0.02)
    d_use, _ = choose_detector({"code_top": score}, top, 0.02, use=use)
    assert d_use["fpr"] <= 0.02 and d_use["tpr"] == 1.0 and 0.2 <= d_use["threshold"] <= 0.5
    assert d_all["threshold"] > d_use["threshold"] and d_all["tpr"] < 1.0


@pytest.fixture(scope="module")
def trained():
    frames, truths = simulate_set(16, seed=5, modem_rate=0.5, pulse_rate=0.5, exact_rates=True)
    model = train_model(frames, [t["labels"] for t in truths])
    return model, frames, truths


def test_training_learns_every_model(trained, tmp_path):
    model, frames, truths = trained
    assert model.background is not None and len(model.background.mu) == frames[0].n_beams
    assert model.interference.modem is not None and model.ground is not None
    assert model.trained_on["n_modem"] == 8
    p = tmp_path / "m.json"
    save_model(model, p)
    m2 = load_model(p)
    np.testing.assert_allclose(m2.background.mu, model.background.mu, atol=1e-3)
    assert m2.detectors == json.loads(json.dumps(model.detectors))
    # each part's pulse score is chosen at the half budget it is used at: the one detecting the
    # most training frames there (ties: the lower false-positive rate), from every part score
    for part in ("top", "bottom"):
        table = model.trained_on["roc_tables"][f"pulse_{part}_half"]
        assert {f"code_{part}", f"prom_{part}"} <= set(table)
        d = model.detectors[f"pulse_{part}"]
        assert d["fpr"] <= 0.01 + 1e-12
        assert (d["tpr"], -d["fpr"]) == max((v["tpr"], -v["fpr"]) for v in table.values())


def test_classify_frame_on_simulated_frames(trained):
    model, _, _ = trained
    frames, truths = simulate_set(4, seed=6)
    for f, t in zip(frames, truths):
        r = classify_frame(f, model)
        assert r.labels.shape == f.polar.shape and r.labels.dtype == np.uint8
        lab = t["labels"]
        # the frame's true background is mostly labelled background, and the labels cover the fan
        bg = lab == LABELS["background"]
        assert (r.labels[bg] == LABELS["background"]).mean() > 0.8
        assert set(np.unique(r.labels)) <= set(LABELS.values())
        assert set(r.timings) == {"smooth", "background", "interference", "ground", "obstacles"}
        from sonarkit.fls.obstacles import ObstacleParams
        for o in r.obstacles:       # the default (evidence) detector keeps clusters of min_cells or more
            assert o["n_pixels"] >= ObstacleParams().min_cells and o["px"]["w"] >= 1


def test_the_shared_frame_statistics_change_no_result(trained, monkeypatch):
    """FrameStats (one range profile, display type and nadir blocks a frame, shared by the pulse's
    nadir line and the ground's edge) gives what computing each afresh gives, label for label."""
    from sonarkit.fls import ground as G

    model, _, _ = trained
    frames, _ = simulate_set(8, seed=9, modem_rate=0.4, pulse_rate=0.4, exact_rates=True)
    cached = [classify_frame(f, model) for f in frames]
    calls = {"n": 0}
    orig = G.FrameStats._mine

    def never(self, s, raw):                           # every question computed afresh
        calls["n"] += orig(self, s, raw)
        return False
    monkeypatch.setattr(G.FrameStats, "_mine", never)
    fresh = [classify_frame(f, model) for f in frames]
    assert calls["n"] > 2 * len(frames)                # the cache was asked (and would have answered)
    for a, b in zip(cached, fresh):
        assert np.array_equal(a.labels, b.labels) and np.array_equal(a.obstacle_labels, b.obstacle_labels)
        assert (a.modem, a.pulse, a.ground_class, a.pulse_exclude) == (b.modem, b.pulse, b.ground_class, b.pulse_exclude)


def test_model_file_errors(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text("{")
    with pytest.raises(InputError, match="not JSON"):
        load_model(p)
    p.write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match="not a sonarkit FLS model"):
        load_model(p)
    p.write_text(json.dumps({"format": "sonarkit-fls-model", "background": {"mu": [1], "sigma": [0],
                                                                              "bearings_deg": [0]}}))
    with pytest.raises(InputError, match="damaged"):
        load_model(p)
    with pytest.raises(InputError, match="no such"):
        load_model(tmp_path / "none.json")
    p.write_text(json.dumps({"format": "sonarkit-fls-model"}))         # nothing learned
    with pytest.raises(InputError, match="holds no background, interference or ground"):
        load_model(p)
    p.write_text(json.dumps({"format": "sonarkit-fls-model", "version": 99}))
    with pytest.raises(InputError, match="version 99, made by a newer sonarkit"):
        load_model(p)
    for v in ("1", 0, True):
        p.write_text(json.dumps({"format": "sonarkit-fls-model", "version": v}))
        with pytest.raises(InputError, match="must be a positive integer"):
            load_model(p)
    (tmp_path / "a_folder").mkdir()
    with pytest.raises(InputError, match="a_folder: is a folder, not a model file"):
        load_model(tmp_path / "a_folder")
    # a detector naming a score this sonarkit does not compute is refused, not run without it
    # (a NaN score never fires: the artifact would never be found); version 1 files still read
    d = json.loads(resources_model_text())
    assert d["version"] == 2 and d["detectors"]["pulse_top"]["score"] == "prom_top"
    d["detectors"]["pulse_top"]["score"] = "wavelet_top"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="'pulse_top' names the score 'wavelet_top', which this sonarkit does not"):
        load_model(p)
    for det, name in (("pulse_top", "peak_top"), ("pulse_top", "prom_middle"), ("modem", "prom_top")):
        bad = json.loads(json.dumps(d))
        bad["detectors"]["pulse_top"]["score"] = "prom_top"
        bad["detectors"][det]["score"] = name                         # a real score's parts, not one computed
        p.write_text(json.dumps(bad))
        with pytest.raises(InputError, match=f"'{det}' names the score '{name}'"):
            load_model(p)
    # a part's detector names a score of its own part (the pulse is marked where that score found it)
    for det, name in (("pulse_top", "prom_bottom"), ("pulse_bottom", "ncc_top"), ("pulse_bottom", "top_mean")):
        bad = json.loads(json.dumps(d))
        bad["detectors"]["pulse_top"]["score"] = "prom_top"
        bad["detectors"][det]["score"] = name
        p.write_text(json.dumps(bad))
        with pytest.raises(InputError, match=f"'{det}' names the score '{name}', which is the other part's"):
            load_model(p)
    d["detectors"]["pulse_top"]["score"] = "code_top"
    d["detectors"]["pulse_bottom"]["score"] = "bottom_median"
    d["version"] = 1
    p.write_text(json.dumps(d))
    assert load_model(p).detectors["pulse_top"]["score"] == "code_top"


def resources_model_text() -> str:
    from importlib import resources

    return resources.files("sonarkit").joinpath("data/fls/default_model.json").read_text()


def test_cli_train_and_sidecar_paths_are_checked_before_the_work(tmp_path, capsys):
    """``fls train --out FILE/m.json`` (FILE a file) had failed only after the training, with
    "File exists"; a folder given as ``--sidecar`` had been called missing."""
    (tmp_path / "afile").write_text("x")
    (tmp_path / "dir").mkdir()
    frames = tmp_path / "none.npz"                        # never read: the --out check comes first
    code, _, err = run(["fls", "train", str(frames), "--out", str(tmp_path / "afile" / "m.json")], capsys)
    assert one_line_error(code, err) and "cannot write here" in err and "afile is a file" in err
    code, _, err = run(["fls", "train", str(frames), "--out", str(tmp_path / "dir")], capsys)
    assert one_line_error(code, err) and "is a folder, not a file to write" in err
    pic = tmp_path / "p.png"
    import cv2
    cv2.imwrite(str(pic), np.full((40, 30), 9, np.uint8))
    code, _, err = run(["fls", "classify", str(pic), "--sidecar", str(tmp_path / "dir"), "--out",
                        str(tmp_path / "o")], capsys)
    assert one_line_error(code, err) and "is a folder, not a sidecar file" in err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="a FIFO needs os.mkfifo (POSIX)")
def test_a_sidecar_or_model_that_is_a_device_or_a_fifo_is_one_line(tmp_path, capsys):
    """/dev/zero as --sidecar had been read without end (a MemoryError traceback at 2.7 GB), a
    FIFO had hung: neither is a regular file. A sidecar that is not UTF-8 is one line too."""
    import cv2

    from sonarkit.fls.model import load_model
    from sonarkit.io.fls_image import load_sidecar

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    pic = tmp_path / "p.png"
    cv2.imwrite(str(pic), np.full((40, 30), 9, np.uint8))
    for bad in ("/dev/zero", str(fifo)):
        code, _, err = run(["fls", "classify", str(pic), "--sidecar", bad, "--out", str(tmp_path / "o")], capsys)
        assert one_line_error(code, err) and "not a regular file" in err, err
        with pytest.raises(InputError, match="not a regular file"):
            load_model(bad)
    assert not (tmp_path / "o").exists()
    latin = tmp_path / "latin.json"
    latin.write_bytes(b'{"layout": "fan", "note": "\xe9"}')
    with pytest.raises(InputError, match="latin.json: the sidecar file is not UTF-8 text"):
        load_sidecar(latin)


# ------------------------------------------------------------------------------------------ CLI

@pytest.fixture(scope="module")
def simdir(tmp_path_factory):
    from sonarkit.cli import main

    d = tmp_path_factory.mktemp("fls")
    for name, seed in (("train", 1), ("test", 2)):
        with pytest.raises(SystemExit) as e:
            main(["sim", "fls", "--out", str(d / name), "--frames", "12", "--seed", str(seed), "--modem-rate", "0.5",
                  "--pulse-rate", "0.5", "--exact-rates", "--background-frames", "6"])
        assert e.value.code == 0
    return d


def test_cli_train_evaluate(simdir, tmp_path, capsys):
    model = tmp_path / "model.json"
    code, out, err = run(["fls", "train", str(simdir / "train" / "frames.npz"), "--out", str(model)], capsys)
    assert code == 0, err
    assert json.loads(model.read_text())["format"] == "sonarkit-fls-model"
    code, out, err = run(["fls", "evaluate", str(simdir / "test"), "--model", str(model), "--out",
                          str(tmp_path / "ev")], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert s["details"]["background_explained_on"] == "object-free test frames"
    assert s["n_frames"] == 12
    for k in ("modem", "pulse"):
        assert 0 <= s[k]["detection"] <= 1 and 0 <= s[k]["false_positive"] <= 1
    assert s["details"]["background_experiment"]["by_training_frames"]
    assert 0.9 < s["background_explained"] <= 1.0     # object-free frames within 3 sigma
    assert (tmp_path / "ev" / "summary.md").read_text().count("|") > 20
    assert (tmp_path / "ev" / "roc_modem.png").stat().st_size > 1000
    # the obstacles standing out from their surroundings, and per kind: the same obstacles split
    o = s["details"]["obstacles"]
    dt, kinds = o["detectable"], o["by_kind"]
    assert dt["n"] + dt["removed_faint"] == o["true_1m_labelled"] and dt["found"] <= min(dt["n"], o["found"])
    assert sum(v["n"] for v in kinds.values()) == o["true_1m_labelled"]
    assert sum(v["found"] for v in kinds.values()) == o["found"]
    assert sum(v["found_detectable"] for v in kinds.values()) == dt["found"]
    bi = o["by_interference"]
    assert sum(v["n"] for v in bi.values()) == o["true_1m_labelled"]
    assert sum(v["found"] for v in bi.values()) == o["found"]
    assert sum(v["frames"] for v in bi.values()) == 12
    n_modem = sum(1 for t in json.loads((simdir / "test" / "truth.json").read_text())["frames"] if t["modem"])
    assert bi.get("modem", {"frames": 0})["frames"] == n_modem
    # per display law (the truth's): the same obstacles and detections split
    bd = o["by_display"]
    laws = {t["display"] for t in json.loads((simdir / "test" / "truth.json").read_text())["frames"]}
    assert set(bd) == laws and sum(v["frames"] for v in bd.values()) == 12
    assert sum(v["found"] for v in bd.values()) == o["found"]
    assert sum(v["detected"] for v in bd.values()) == o["detected"]
    assert sum(v["detected_correct"] for v in bd.values()) == o["detected_correct"]
    # the pulse frames by contrast: every pulse frame in one bin, the filtered figure beside
    pc = s["details"]["pulse_by_contrast"]
    assert sum(b["n"] for b in pc["bins"]) + pc["detectable"]["unmeasured"] == s["pulse"]["n_with"]
    assert pc["with_modem"]["n"] + pc["without_modem"]["n"] == s["pulse"]["n_with"]
    truth = json.loads((simdir / "test" / "truth.json").read_text())["frames"]
    n_std = sum(1 for t in truth for ob in t["obstacles"] if ob["size_m"] >= 1 and ob["n_px"] > 0
                and (ob["contrast_sigma"] or 0) >= dt["min_contrast_sigma"])
    assert dt["n"] == n_std
    # the ground against the outline of the ground visible on the smoothed frame, beside the others
    gv = s["details"]["ground_good_or_excellent_visible"]
    assert gv is not None and 0 <= gv <= 1
    # the headline is the visible ground's outline (the set carries it), the labels' beside it
    assert s["details"]["ground_outline"] == "visible" and s["ground_good_or_excellent"] == gv
    assert 0 <= s["details"]["ground_good_or_excellent_labels"] <= 1
    rows = list(csv.DictReader(open(tmp_path / "ev" / "frames.csv")))
    ge = [r for r in rows if r["ground_class"] in ("excellent", "good")]
    assert len(ge) == round(gv * s["details"]["ground_frames"])
    assert all(float(r["ground_e"]) == float(r["ground_e_visible"]) for r in rows if r["ground_e"] not in ("", "nan"))
    assert "standing out" in (tmp_path / "ev" / "summary.md").read_text()


def test_cli_evaluate_without_interference_writes_strict_json(tmp_path, capsys, monkeypatch):
    """A set with no modem and no pulse frame: their detection shares are null (no frames to
    share), not NaN, so the summary parses with a strict reader. (The training-frames experiment,
    12 of this test's 13 s, is left out: it shares nothing.)"""
    import sonarkit.eval.fls as evf

    monkeypatch.setattr(evf, "background_experiment", lambda bs, **kw: {
        "by_training_frames": {}, "histogram_fit_rms": None, "n_test_per_site": 0, "sites": []})
    code, _, err = run(["sim", "fls", "--out", str(tmp_path / "s"), "--frames", "4", "--seed", "3",
                        "--modem-rate", "0", "--pulse-rate", "0"], capsys)
    assert code == 0, err
    code, out, err = run(["fls", "evaluate", str(tmp_path / "s"), "--out", str(tmp_path / "e")], capsys)
    assert code == 0, err
    assert "outside the model's sonar" not in err           # the shipped model's own sonar
    text = (tmp_path / "e" / "summary.json").read_text()

    def strict(c):
        raise ValueError(c)
    s = json.loads(text, parse_constant=strict)
    assert s["modem"]["detection"] is None and s["pulse"]["detection"] is None
    assert s["modem"]["n_with"] == 0 and s["modem"]["false_positive"] == 0.0
    assert "modem - at" in out



def test_cli_train_on_a_sim_folder_reads_its_labels(simdir, tmp_path, capsys):
    # `sonarkit sim fls`'s output folder as the input: its frames.npz with its labels (every model),
    # not the frames alone (a background-only model)
    m_file, m_dir = tmp_path / "file.json", tmp_path / "dir.json"
    code, _, err = run(["fls", "train", str(simdir / "train" / "frames.npz"), "--out", str(m_file)], capsys)
    assert code == 0, err
    code, _, err = run(["fls", "train", str(simdir / "train"), "--out", str(m_dir)], capsys)
    assert code == 0, err
    assert "background only" not in err
    a, b = json.loads(m_file.read_text()), json.loads(m_dir.read_text())
    assert b["detectors"] and a["detectors"] == b["detectors"]
    code, _, err = run(["fls", "train", str(tmp_path / "empty"), "--out", str(tmp_path / "x.json")], capsys)
    assert one_line_error(code, err)
    (tmp_path / "empty").mkdir()
    code, _, err = run(["fls", "train", str(tmp_path / "empty"), "--out", str(tmp_path / "x.json")], capsys)
    assert one_line_error(code, err) and "no FLS frame files" in err


def test_cli_train_reads_a_ros2_bag_folder_once(tmp_path, capsys):
    # a ROS 2 bag is a folder too, but one recording: its frames once, not once per storage file
    pytest.importorskip("rosbags")
    from test_io_fls import write_sonar_bag

    import shutil

    bag = tmp_path / "s_bag"
    write_sonar_bag(bag, n=3)
    db = next(bag.glob("*.db3"))
    shutil.copy(db, bag / ("x_" + db.name))          # a second storage file in the folder
    model = tmp_path / "m.json"
    code, out, err = run(["fls", "train", str(bag), "--out", str(model)], capsys)
    assert code == 0, err
    assert json.loads(model.read_text())["trained_on"]["n_frames"] == 3


def test_cli_classify_npz_and_errors(simdir, tmp_path, capsys):
    out = tmp_path / "c"
    code, _, err = run(["fls", "classify", str(simdir / "test" / "frames.npz"), "--out", str(out)], capsys)
    assert code == 0, err
    doc = json.loads((out / "frames.json").read_text())
    assert len(doc["frames"]) == 12 and len(list(out.glob("frame_*.png"))) == 12
    f0 = doc["frames"][0]
    assert {"index", "source", "modem", "pulse", "ground_fit_score", "obstacles", "obstacles_px"} <= set(f0)
    assert all(r["model_applies"] for r in doc["frames"]) and "outside the model's sonar" not in err
    assert f0["source"] == "frames.npz"
    code, _, err = run(["fls", "classify", str(tmp_path / "none.png"), "--out", str(out)], capsys)
    assert one_line_error(code, err)
    code, _, err = run(["fls", "train", str(simdir / "test" / "frames.npz"), "--out", str(tmp_path)], capsys)
    assert one_line_error(code, err)
    code, _, err = run(["fls", "evaluate", str(tmp_path), "--out", str(tmp_path / "e")], capsys)
    assert one_line_error(code, err)
    code, _, err = run(["sim", "fls", "--out", str(tmp_path / "s"), "--site", "moon"], capsys)
    assert one_line_error(code, err)


def test_cli_classify_real_samples_with_boxes(tmp_path, capsys):
    aris = real_file("aris", "boxes.json").parent
    oculus = real_file("oculus", "three_pings_8bit.raw")
    out = tmp_path / "r"
    code, _, err = run(["fls", "classify", str(aris), str(oculus), "--out", str(out), "--boxes",
                        str(aris / "boxes.json")], capsys)
    assert code == 0, err
    doc = json.loads((out / "frames.json").read_text())
    assert [f["source"] for f in doc["frames"]][:3] == sorted(p.name for p in aris.glob("*.png"))
    assert doc["boxes_summary"]["frames"] == 3 and doc["boxes_summary"]["boxes"] == 6
    # per class (the annotation's names): Wall twice, one each of the others; found counts add up
    by = doc["boxes_summary"]["by_class"]
    assert {k: v["boxes"] for k, v in by.items()} == {"Chain": 1, "Drink-carton": 1, "Propeller": 1, "Valve": 1,
                                                        "Wall": 2}
    assert sum(v["found"] for v in by.values()) == doc["boxes_summary"]["found"]
    assert all(0 <= v["found"] <= v["boxes"] for v in by.values())
    for f in doc["frames"][:3]:
        assert len(f["obstacles_px"]) == len(f["obstacles"])
        for b in f["obstacles_px"]:        # boxes in the 320 x 480 input picture
            assert 0 <= b["col"] <= 320 and 0 <= b["row"] <= 480


def test_cli_classify_evidence_obstacles_on_the_aris_frames(tmp_path, capsys):
    """``--obstacles evidence`` (the default) hits every box with at most one obstacle outside them a
    frame, and more boxes than ``--obstacles old``; an unknown detector is one error line."""
    aris = real_file("aris", "boxes.json").parent
    got = {}
    for det in ("old", "evidence"):
        out = tmp_path / det
        code, _, err = run(["fls", "classify", str(aris), "--out", str(out), "--boxes", str(aris / "boxes.json"),
                            "--no-images", "--obstacles", det], capsys)
        assert code == 0, err
        got[det] = json.loads((out / "frames.json").read_text())["boxes_summary"]
    # the old detector (one scale, the bearing's spread floor) hits 3 of the 6 boxes since the
    # evidence floor (min_evidence_m2); the evidence detector all 6 at no more than one outside a frame
    assert got["evidence"]["found"] == 6 > got["old"]["found"]
    assert got["evidence"]["obstacles_outside_per_frame"] <= 1.0
    code, _, err = run(["fls", "classify", str(aris), "--out", str(tmp_path / "x"), "--obstacles", "best"], capsys)
    assert code == 2 and err.strip().splitlines() == ["sonarkit: error: --obstacles must be old or evidence, not 'best'"]


def test_cli_whole_objects_on_the_aris_frames(tmp_path, capsys):
    """The default two-scale detection covers each annotated box well (the mean IoU of the union's
    bounding box of the obstacles touching it; 0.52 at the fine scale alone, the wall of frame 1001
    0.27), and ``--whole-objects``, which grew the fine scale's obstacles to the same end, now
    changes nothing and says so."""
    aris = real_file("aris", "boxes.json").parent
    truth = json.loads((aris / "boxes.json").read_text())["frames"]

    def iou(a, b):
        iw = max(0, min(a[2], b[2]) - max(a[0], b[0]))
        ih = max(0, min(a[3], b[3]) - max(a[1], b[1]))
        i = iw * ih
        return i / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i)

    got = {}
    warned = {}
    for flag in ([], ["--whole-objects"]):
        out = tmp_path / ("w" if flag else "d")
        code, _, err = run(["fls", "classify", str(aris), "--out", str(out), "--boxes", str(aris / "boxes.json"),
                            "--no-images"] + flag, capsys)
        assert code == 0, err
        warned[bool(flag)] = "--whole-objects" in err and "changes nothing" in err
        doc = json.loads((out / "frames.json").read_text())
        ious = []
        for f in doc["frames"]:
            obs = [(o["col"], o["row"], o["col"] + o["w"], o["row"] + o["h"]) for o in f["obstacles_px"]]
            for b in truth[f["source"]]:
                bb = (b["x"], b["y"], b["x"] + b["w"], b["y"] + b["h"])
                hit = [o for o in obs if iou(o, bb) > 0]
                u = (min(o[0] for o in hit), min(o[1] for o in hit), max(o[2] for o in hit), max(o[3] for o in hit)) \
                    if hit else None
                ious.append(iou(u, bb) if u else 0.0)
        got[bool(flag)] = (doc["boxes_summary"], float(np.mean(ious)))
    (d, iou_d), (w, iou_w) = got[False], got[True]
    assert w == d and w["found"] == 6 and iou_w == iou_d        # the flag is ignored ...
    assert warned[True] and not warned[False]                   # ... and says so
    assert iou_d > 0.6, iou_d


def test_the_mask_mixture_is_the_score_mixture():
    from sonarkit.fls.pipeline import _mixture_labels
    rng = np.random.default_rng(8)
    shape = (40, 50)
    valid = rng.random(shape) < 0.9
    olab = (rng.random(shape) < 0.05).astype(np.int32)
    for consts in ((0.98, 1.0, 1.0, 0.95), (0.98, 1.0, 1.0, 0.98), (0.4, 1.0, 1.0, 0.95), (0.98, 0.3, 1.0, 0.99)):
        masks = [rng.random(shape) < 0.4 for _ in range(4)]
        masks[1 + int(rng.integers(0, 3))][:] = False                # an empty model
        best, lab = _mixture_fast(*[m.astype(np.float32) * np.float32(c) for m, c in zip(masks, consts)])
        ref = lab.copy()
        ref[(best < 0.5) & valid] = LABELS["background"]
        ref[olab > 0] = LABELS["obstacle"]
        ref[~valid] = LABELS["none"]
        got = _mixture_labels([(LABELS[n], m, c) for n, m, c in
                               zip(("background", "modem", "pulse", "ground"), masks, consts)], valid, olab, 0.5)
        np.testing.assert_array_equal(got, ref)


def test_row_median_iqr_matches_the_numpy_histogram():
    rng = np.random.default_rng(9)
    img = rng.gamma(3, 10, (50, 300)).astype(np.float32)
    mask = rng.random(img.shape) < 0.5
    mask[7] = False
    lo, hi = float(img.min()), float(img.max())
    scale = 255 / (hi - lo)
    med, sig = row_median_iqr(img, mask)
    for i in (0, 3, 49):
        q = ((img[i][mask[i]] - lo) * scale).astype(np.int64)
        c = np.cumsum(np.bincount(q, minlength=256))
        qs = [lo + np.argmax(c >= max(f * c[-1], 1)) / scale for f in (0.25, 0.5, 0.75)]
        assert med[i] == qs[1] and abs(sig[i] - max((qs[2] - qs[0]) / 1.349, 1 / scale)) < 1e-12


def test_learned_models_only_on_their_sonar(trained):
    from sonarkit.core.fls import FLSFrame
    from sonarkit.fls.pipeline import ClassifyParams, model_applies

    model, frames, _ = trained
    p = ClassifyParams()
    f = frames[0]
    assert model_applies(model, f, p)
    tank = FLSFrame(f.polar, f.bearings, f.ranges / 18.0)          # a 5 m tank sonar
    narrow = FLSFrame(f.polar, f.bearings * 30 / 95, f.ranges)     # a 30 degree fan
    assert not model_applies(model, tank, p) and not model_applies(model, narrow, p)
    r = classify_frame(tank, model)
    assert r.fit is None and not (r.labels == LABELS["ground"]).any() and r.scores == {}
    # a frame in pixel units is no sonar's, whatever its numbers (the chain models no ground or
    # interference there, and frames.json says so)
    px = FLSFrame(f.polar, f.bearings, f.ranges, units="px")
    assert not model_applies(model, px, p)
    r = classify_frame(px, model)
    assert r.fit is None and r.scores == {}
    # nor the model's background (its sonar's levels): the frame's own, as with no background at all
    from dataclasses import replace as _replace

    assert model.background is not None
    no_bg = _replace(model, background=None)
    bright = FLSFrame(f.polar * 4 + 40, f.bearings, f.ranges / 18.0)    # another sonar's levels too
    for other in (tank, narrow, px, bright):
        np.testing.assert_array_equal(classify_frame(other, model).labels, classify_frame(other, no_bg).labels)
    assert (classify_frame(bright, no_bg).labels == LABELS["background"]).mean() > 0.5


def test_cli_classify_a_picture_without_geometry_says_no_model_applies(tmp_path, capsys):
    import cv2

    img = (np.random.default_rng(2).random((200, 120)) * 200).astype(np.uint8)
    pic = tmp_path / "frame.png"
    cv2.imwrite(str(pic), img)
    code, _, err = run(["fls", "classify", str(pic), "--out", str(tmp_path / "o"), "--no-images"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "frames.json").read_text())
    assert [r["model_applies"] for r in doc["frames"]] == [False]
    assert "pixel units" in err and "outside the model's sonar" not in err


def test_cli_classify_an_all_black_picture_is_one_line_error_and_no_output(tmp_path, capsys):
    # a picture with no echo at all: nothing to estimate a background from; one line, no folder
    import cv2

    pic = tmp_path / "black.png"
    cv2.imwrite(str(pic), np.zeros((200, 120), np.uint8))
    code, _, err = run(["fls", "classify", str(pic), "--out", str(tmp_path / "o")], capsys)
    last = err.strip().splitlines()[-1]                               # after the no-sidecar warning
    assert code == 2 and "Traceback" not in err and err.count("sonarkit: error:") == 1
    assert last.startswith("sonarkit: error: black.png: no echo")
    assert not (tmp_path / "o").exists()


def test_cli_classify_leaves_out_one_beam_frames_with_a_warning(tmp_path, capsys):
    # a damaged message's 1-beam ping: left out with a warning; alone, one line and exit 2
    from sonarkit.core.fls import FLSFrame
    from sonarkit.fls.pipeline import classify_frame
    from sonarkit.fls.model import default_model
    from sonarkit.io.fls_npz import write_fls_npz

    rng = np.random.default_rng(4)

    def frame(nb):
        b = np.linspace(-0.5, 0.5, nb) if nb > 1 else np.zeros(1)
        return FLSFrame(polar=(rng.random((nb, 60)) * 100 + 1).astype(np.float32), bearings=b,
                        ranges=np.linspace(1.0, 30.0, 60))
    write_fls_npz(tmp_path / "tiny.npz", [frame(1)])
    write_fls_npz(tmp_path / "good.npz", [frame(64)])
    code, _, err = run(["fls", "classify", str(tmp_path / "tiny.npz"), str(tmp_path / "good.npz"), "--out",
                        str(tmp_path / "b"), "--no-images"], capsys)
    assert code == 0, err
    assert "fewer than 2 beams" in err and len(json.loads((tmp_path / "b" / "frames.json").read_text())["frames"]) == 1
    code, _, err = run(["fls", "classify", str(tmp_path / "tiny.npz"), "--out", str(tmp_path / "a")], capsys)
    assert code == 2 and "Traceback" not in err and err.strip().splitlines()[-1].startswith("sonarkit: error: tiny.npz")
    assert not (tmp_path / "a").exists()
    with pytest.raises(ValueError, match="at least 2 beams"):
        classify_frame(frame(1), default_model())


def test_joint_thresholds_keep_the_frame_budget():
    from sonarkit.fls.train import joint_thresholds

    rng = np.random.default_rng(7)
    n = 400
    truth = np.zeros(n, bool)
    truth[:80] = True
    top = rng.normal(0, 1, n)
    bottom = rng.normal(0, 1, n)
    top[:40] += 4            # half the positives show at the top, half at the bottom
    bottom[40:80] += 4
    ta, tb, tpr, fpr = joint_thresholds(top, bottom, True, True, truth, 0.02)
    fire = (top >= ta) | (bottom >= tb)
    assert abs(fire[truth].mean() - tpr) < 1e-12 and abs(fire[~truth].mean() - fpr) < 1e-12
    assert fpr <= 0.02 and tpr > 0.8
    # each part alone at 2 % could reach up to 4 % on the frame
    ta2, tb2, _, _ = joint_thresholds(-top, -bottom, False, False, truth, 0.02)
    assert abs(ta2 + ta) < 1e-9 and abs(tb2 + tb) < 1e-9


def test_cli_sim_fls_other_sonar(tmp_path, capsys):
    out = tmp_path / "s"
    code, _, err = run(["sim", "fls", "--out", str(out), "--frames", "3", "--beams", "128", "--bins", "150",
                        "--fov", "60", "--range", "30", "--tilt", "10", "--background-frames", "1"], capsys)
    assert code == 0, err
    from sonarkit.io.fls_npz import read_fls_npz
    frames = list(read_fls_npz(out / "frames.npz"))
    assert frames[0].polar.shape == (128, 150)
    assert math.isclose(math.degrees(frames[0].fov), 60.0, rel_tol=1e-6) and abs(frames[0].range_max - 30.0) < 1e-6
    bg = list(read_fls_npz(out / "background" / "frames.npz"))
    assert bg[0].polar.shape == (128, 150)
    # classified with the shipped (BlueView-like) model: said once, and marked per frame
    code, _, err = run(["fls", "classify", str(out / "frames.npz"), "--out", str(tmp_path / "c"), "--no-images"],
                       capsys)
    assert code == 0, err
    assert err.count("outside the model's sonar") == 1 and "frames.npz" in err
    doc = json.loads((tmp_path / "c" / "frames.json").read_text())
    assert [r["model_applies"] for r in doc["frames"]] == [False] * 3
    assert not list((tmp_path / "c").glob("*.png"))
    # evaluated with the shipped model: the frames outside its sonar are counted and said, once
    code, _, err = run(["fls", "evaluate", str(out), "--out", str(tmp_path / "e")], capsys)
    assert code == 0, err
    assert err.count("3 of 3 frames are outside the model's sonar") == 1
    s = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert s["details"]["frames_outside_model"] == 3 and s["details"]["ground_frames"] == 0
    assert "3 of 3 frames are outside the model's sonar" in (tmp_path / "e" / "summary.md").read_text()
    for bad in (["--beams", "4"], ["--fov", "200"], ["--range", "nan"], ["--previews", "-1"]):
        code, _, err = run(["sim", "fls", "--out", str(tmp_path / "x"), "--frames", "2", *bad], capsys)
        assert one_line_error(code, err), bad
    assert not (tmp_path / "x").exists()
    # the first frames as pictures: the Cartesian (fan) image beside its true classes
    import cv2

    pv = sorted(p.name for p in (out / "previews").glob("preview_*.png"))
    assert pv == ["preview_0000.png", "preview_0001.png", "preview_0002.png"]          # 3 frames, at most 4
    img = cv2.imread(str(out / "previews" / pv[0]))
    assert img is not None and img.shape[1] > 2 * img.shape[0] * 0.9                  # two fans side by side
    code, _, err = run(["sim", "fls", "--out", str(tmp_path / "np"), "--frames", "2", "--beams", "64", "--bins", "64",
                        "--background-frames", "0", "--previews", "0"], capsys)
    assert code == 0, err
    assert (tmp_path / "np" / "frames.npz").exists() and not (tmp_path / "np" / "previews").exists()
    # the previews in a folder of their own: the set's folder read as frames is its frames only
    from sonarkit.io.fls import read_frames
    assert sum(1 for _ in read_frames(out)) == 3
    # a later run into the same folder replaces them (an earlier run's stale top-level ones too)
    (out / "preview_0009.png").write_bytes((out / "previews" / "preview_0000.png").read_bytes())
    code, _, err = run(["sim", "fls", "--out", str(out), "--frames", "2", "--beams", "64", "--bins", "64",
                        "--background-frames", "0", "--previews", "1"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (out / "previews").iterdir()) == ["preview_0000.png"]
    assert not list(out.glob("preview_*.png"))


def test_cli_classify_modem_mask_choice(simdir, tmp_path, capsys):
    # --modem-mask document: the document's modem pixels (what lies under the pattern hidden);
    # the default takes the pattern out. Frames without modem come out the same either way
    docs = {}
    for mm in ("pattern", "document"):
        code, _, err = run(["fls", "classify", str(simdir / "test" / "frames.npz"), "--out", str(tmp_path / mm),
                            "--no-images", "--modem-mask", mm], capsys)
        assert code == 0, err
        docs[mm] = json.loads((tmp_path / mm / "frames.json").read_text())["frames"]
    a, b = docs["pattern"], docs["document"]
    assert [f["modem"] for f in a] == [f["modem"] for f in b] and any(f["modem"] for f in a)
    assert all(x["obstacles"] == y["obstacles"] for x, y in zip(a, b) if not x["modem"])
    assert any(x["obstacles"] != y["obstacles"] for x, y in zip(a, b) if x["modem"])
    code, _, err = run(["fls", "classify", str(simdir / "test" / "frames.npz"), "--out", str(tmp_path / "x"),
                        "--modem-mask", "none"], capsys)
    assert code == 2 and err.strip().splitlines() == [
        "sonarkit: error: --modem-mask must be pattern or document, not 'none'"]


def test_cli_classify_a_folder_skips_an_unreadable_file_with_one_warning(tmp_path, capsys):
    """A damaged picture in a folder does not stop the others: they are classified and the skipped
    file is named in one warning; a folder of nothing readable is one error, and no output."""
    import cv2

    d = tmp_path / "frames"
    d.mkdir()
    rng = np.random.default_rng(4)
    for k in range(2):
        cv2.imwrite(str(d / f"f{k}.png"), (rng.random((160, 100)) * 200 + 20).astype(np.uint8))
    (d / "broken.png").write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    code, _, err = run(["fls", "classify", str(d), "--out", str(tmp_path / "o"), "--no-images"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "frames.json").read_text())
    assert sorted(r["source"] for r in doc["frames"]) == ["f0.png", "f1.png"]
    skip = [ln for ln in err.splitlines() if "skipped" in ln]
    assert len(skip) == 1 and "1 of 3 frame files" in skip[0] and "broken.png" in skip[0]
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.png").write_bytes(b"not a picture")
    code, _, err = run(["fls", "classify", str(bad), "--out", str(tmp_path / "o2")], capsys)
    assert one_line_error(code, err) and "no readable frame file" in err
    assert not (tmp_path / "o2").exists()


def test_cli_classify_refuses_an_input_folder_as_output_before_reading(tmp_path, capsys):
    import cv2

    d = tmp_path / "frames"
    d.mkdir()
    cv2.imwrite(str(d / "f0.png"), (np.random.default_rng(1).random((160, 100)) * 200 + 20).astype(np.uint8))
    code, _, err = run(["fls", "classify", str(d), "--out", str(d)], capsys)
    assert one_line_error(code, err) and "is also an input folder" in err
    assert sorted(p.name for p in d.iterdir()) == ["f0.png"]
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run(["fls", "classify", str(d), "--out", str(f)], capsys)
    assert one_line_error(code, err) and "exists and is not a folder" in err     # before the no-sidecar warning


def test_cli_classify_chooses_a_bag_topic_and_takes_a_sidecar(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from test_io_fls import write_sonar_bag

    bag = tmp_path / "two.bag"
    write_sonar_bag(bag, n=2, ros1=True, image_topic=True)
    # a second sonar topic: the bag's reader cannot choose
    from sonarkit.io.fls_rosbag import sonar_typestore
    from test_io_fls import _sonar_msg

    bag2 = tmp_path / "twosonar.bag"
    from rosbags.rosbag1 import Writer
    ts = sonar_typestore()
    t = "marine_acoustic_msgs/msg/ProjectedSonarImage"
    with Writer(bag2) as w:
        c1, c2 = w.add_connection("/a", t, typestore=ts), w.add_connection("/b", t, typestore=ts)
        for i, c in enumerate((c1, c2, c1)):
            w.write(c, 1000 + i, ts.serialize_ros1(_sonar_msg(ts, seed=i)[0], t))
    code, _, err = run(["fls", "classify", str(bag2), "--out", str(tmp_path / "o0")], capsys)
    assert one_line_error(code, err) and "choose one with --topic" in err
    code, _, err = run(["fls", "classify", str(bag2), "--topic", "/a", "--out", str(tmp_path / "o1"),
                        "--no-images"], capsys)
    assert code == 0, err
    assert len(json.loads((tmp_path / "o1" / "frames.json").read_text())["frames"]) == 2
    side = tmp_path / "g.json"
    side.write_text(json.dumps({"layout": "polar", "fov_deg": 30, "range_max_m": 2}))
    code, _, err = run(["fls", "classify", str(bag), "--topic", "/camera", "--sidecar", str(side), "--out",
                        str(tmp_path / "o2"), "--no-images"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "o2" / "frames.json").read_text())
    assert [r["units"] for r in doc["frames"]] == ["m", "m"] and "pixel units" not in err
    code, _, err = run(["fls", "classify", str(bag), "--sidecar", str(tmp_path / "none.json"), "--out",
                        str(tmp_path / "o3")], capsys)
    assert one_line_error(code, err) and "no such sidecar" in err and not (tmp_path / "o3").exists()


def test_observed_outline_follows_a_run_of_bed_not_a_speck():
    from sonarkit.fls.pipeline import observed_outline

    nb, nr = 6, 400                              # runs of 12 bins (3 % of the range), half observed
    valid = np.ones((nb, nr), bool)
    obs = np.zeros((nb, nr), bool)
    obs[:, 5] = True                             # a speck of speckle on every bearing
    obs[0:3, 140:] = True                        # the bed from bin 140 on bearings 0-2
    obs[0:3, 200:220] = False                    # a dim gap in it: still the bed
    obs[3, 70:74] = True                         # four cells: no run
    out, seen = observed_outline(obs, valid)
    assert out[0:3, 140:].all() and not out[0:3, :140].any()
    assert not out[3:].any() and seen.all()
    # the cells an interference model claimed are unknown: a bearing mostly claimed is not seen,
    # and the run is judged on the known cells only
    known = valid.copy()
    known[4, :] = False
    known[1, 130:140] = False
    obs[1, 136:140] = True                       # claimed cells do not count, observed or not
    out, seen = observed_outline(obs, valid, known=known)
    assert not seen[4] and seen[:4].all() and out[1, 140:].all() and not out[1, :140].any()


def test_self_check_agrees_with_a_good_fit_and_says_unassessed_when_blind(tmp_path, capsys):
    """With the site's background (as the evaluation has it), the self-check of frames whose fit the
    evaluation scores excellent is mostly good or excellent (the old reference, the patchy observed
    pixels themselves, called nearly all of them unacceptable); with every bearing claimed by
    interference there is nothing to judge by: unassessed, not unacceptable."""
    import dataclasses

    from sonarkit.eval.fls import _site_backgrounds, load_sim_set
    from sonarkit.fls.model import default_model
    from sonarkit.core.fls import fan_to_cartesian
    from sonarkit.fls.pipeline import ClassifyParams, _outline_code, _self_check

    code, _, err = run(["sim", "fls", "--out", str(tmp_path / "s"), "--frames", "8", "--seed", "8", "--site", "FF",
                        "--modem-rate", "0", "--pulse-rate", "0"], capsys)
    assert code == 0, err
    ss = load_sim_set(tmp_path / "s")
    bg = _site_backgrounds(ss.background)
    model = default_model()
    new, old = [], []
    for f, t in zip(ss.frames, ss.truth):
        b = bg[t["site"]].for_bearings(f.bearings, f.ranges)
        new.append(classify_frame(f, model, background=b).ground_class)
        old.append(classify_frame(f, model, ClassifyParams(self_check="pixels"), background=b).ground_class)
    good = sum(c in ("excellent", "good") for c in new)
    assert good >= 5 and good > sum(c in ("excellent", "good") for c in old), (new, old)
    # every bearing claimed by interference: unassessed
    f, t = ss.frames[0], ss.truth[0]
    r = classify_frame(f, model, background=bg[t["site"]].for_bearings(f.bearings, f.ranges))
    valid = f.polar > 0
    code = _outline_code(valid, valid, np.zeros_like(valid))             # nothing known: all claimed
    cart = fan_to_cartesian(f, code, ClassifyParams().cart_height_px, "nearest").image
    assert math.isnan(_self_check(r.fit, r.ground_mask, code, cart, ClassifyParams()))
    # the same masks with everything known and the fitted ground observed: judged, and good
    code = _outline_code(r.ground_mask, valid, None)
    cart = fan_to_cartesian(f, code, ClassifyParams().cart_height_px, "nearest").image
    e_all = _self_check(r.fit, r.ground_mask, code, cart, ClassifyParams())
    assert e_all < 500
    # half the bearings mostly claimed by interference (their near 60 %): not judged, and their
    # outline beyond does not count against the fit either
    known = valid.copy()
    nb, nr = valid.shape
    known[: nb // 2, : int(0.6 * nr)] = False
    code = _outline_code(r.ground_mask, valid, known)
    assert (code[: nb // 2] & 4).any() and not (code[: nb // 2] & 8).any()
    cart = fan_to_cartesian(f, code, ClassifyParams().cart_height_px, "nearest").image
    assert _self_check(r.fit, r.ground_mask, code, cart, ClassifyParams()) <= e_all + 50
    with pytest.raises(ValueError, match="self_check"):
        ClassifyParams(self_check="other")
    with pytest.raises(ValueError, match="min_seen"):
        dataclasses.replace(ClassifyParams(), self_check_min_seen=2.0)


def test_cli_train_skips_an_unreadable_file_of_a_folder_and_checks_a_sidecar_once(simdir, tmp_path, capsys):
    import shutil

    d = tmp_path / "set"
    d.mkdir()
    shutil.copy(simdir / "train" / "frames.npz", d / "a.npz")
    (d / "b.png").write_bytes(b"not a picture")
    code, out, err = run(["fls", "train", str(d), "--out", str(tmp_path / "m.json")], capsys)
    assert code == 0, err
    assert err.count("skipped, unreadable") == 1 and "b.png" in err and (tmp_path / "m.json").exists()
    e = tmp_path / "junk"
    e.mkdir()
    (e / "x.png").write_bytes(b"no")
    code, _, err = run(["fls", "train", str(d), str(e), "--out", str(tmp_path / "m2.json")], capsys)
    assert one_line_error(code, err) and "junk: no readable frame file" in err and not (tmp_path / "m2.json").exists()
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"layout": "x"}))
    code, _, err = run(["fls", "classify", str(d), "--sidecar", str(bad), "--out", str(tmp_path / "o")], capsys)
    assert one_line_error(code, err) and "bad.json" in err and "layout" in err and "skipped" not in err


def test_training_memory_grows_with_the_frames_far_less_than_the_frames_do():
    # the frames are smoothed where they are used and the background streams: a longer training set
    # costs little beyond the input itself (the code before held three copies of every frame)
    import tracemalloc

    from sonarkit.sim.fls_params import SensorParams

    frames, truths = simulate_set(96, seed=21, modem_rate=0.3, pulse_rate=0.3, exact_rates=True,
                                  sensor=SensorParams(n_beams=256, n_bins=160))
    labels = [t["labels"] for t in truths]
    train_model(frames[:2], labels[:2])                       # compile and warm up first
    peaks, sizes = [], []
    for n in (32, 96):            # both beyond the background's profile sample (at most 31 frames)
        sizes.append(sum(f.polar.nbytes for f in frames[:n]) + sum(lab.nbytes for lab in labels[:n]))
        tracemalloc.start()
        train_model(frames[:n], labels[:n])
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    growth = (peaks[1] - peaks[0]) / (sizes[1] - sizes[0])
    assert growth < 0.5, f"training memory grew by {growth:.2f} bytes per input byte ({peaks}, {sizes})"


def test_the_learners_still_take_iterators_and_a_frames_fault_still_raises():
    from dataclasses import replace as _replace

    from sonarkit.fls.interference import learn_modem_template, learn_pulse_templates

    frames, truths = simulate_set(6, seed=22, modem_rate=0.5, pulse_rate=0.5, exact_rates=True)
    labels = [t["labels"] for t in truths]
    a = learn_pulse_templates(frames, labels)
    b = learn_pulse_templates((f for f in frames), iter(labels))          # generators, read once
    for part in ("top", "bottom"):
        ta, tb = getattr(a, part), getattr(b, part)
        assert (ta is None) == (tb is None)
        if ta is not None:
            np.testing.assert_array_equal(ta.image, tb.image)
    np.testing.assert_array_equal(learn_modem_template(iter(frames), iter(labels)).image,
                                  learn_modem_template(frames, labels).image)
    bad = [_replace(f, ranges=np.r_[np.nan, f.ranges[1:]]) for f in frames]
    with pytest.raises(ValueError):                    # a frame's own fault, not "nothing to learn"
        train_model(bad, labels)


def test_cli_refuses_to_overwrite_its_inputs_and_checks_boxes(simdir, tmp_path, capsys):
    import shutil

    # fls train --out naming one of its inputs: the recording would be replaced by the model
    rec = tmp_path / "rec.npz"
    shutil.copyfile(simdir / "train" / "frames.npz", rec)
    before = rec.read_bytes()
    code, _, err = run(["fls", "train", str(rec), "--out", str(rec)], capsys)
    assert one_line_error(code, err) and "is one of the inputs" in err, err
    assert rec.read_bytes() == before
    # nor a file inside an input folder (a ROS 2 bag's storage or metadata), nor a picture's sidecar
    from test_io_fls import write_sonar_bag

    bag = tmp_path / "bag"
    write_sonar_bag(bag, n=3)
    for inp, victim in ((bag, next(bag.glob("*.db3"))), (next(bag.glob("*.db3")), bag / "metadata.yaml")):
        before = victim.read_bytes()
        code, _, err = run(["fls", "train", str(inp), "--out", str(victim)], capsys)
        assert one_line_error(code, err) and "part of one" in err, err
        assert victim.read_bytes() == before
    png = tmp_path / "pic.png"
    shutil.copyfile(real_file("aris", "marine-debris-aris3k-1001.png"), png)
    code, _, err = run(["fls", "train", str(png), "--out", str(tmp_path / "pic.png.json")], capsys)
    last = err.strip().splitlines()[-1]                       # (after the picture's no-sidecar warning)
    assert code == 2 and last.startswith("sonarkit: error:") and "a sidecar" in last, err
    assert not (tmp_path / "pic.png.json").exists() and "Traceback" not in err
    # fls evaluate --out the simulated set's own folder: its ROC plots would be read as frames
    sim = tmp_path / "sim"
    shutil.copytree(simdir / "test", sim)
    code, _, err = run(["fls", "evaluate", str(sim), "--out", str(sim)], capsys)
    assert one_line_error(code, err) and "is a frames folder of the simulated set" in err, err
    code, _, err = run(["fls", "evaluate", str(sim), "--out", str(sim / "background")], capsys)
    assert one_line_error(code, err) and "is a frames folder of the simulated set" in err, err
    assert not list(sim.glob("roc_*.png"))
    # boxes without a field, with text for a number, with no width: one line naming the box
    img = real_file("aris", "marine-debris-aris3k-1001.png")
    for box, what in (({"x": 1}, "needs a number 'y'"), ({"x": "a", "y": 1, "w": 2, "h": 2}, "needs a number 'x'"),
                      ({"x": 10 ** 400, "y": 1, "w": 2, "h": 2}, "needs a number 'x'"),
                      ({"x": 1, "y": 1, "w": -2, "h": 2}, "width or height")):
        bj = tmp_path / "bb.json"
        bj.write_text(json.dumps({"frames": {"marine-debris-aris3k-1001.png": [box]}}))
        code, _, err = run(["fls", "classify", str(img), "--out", str(tmp_path / "o"), "--boxes", str(bj)], capsys)
        assert one_line_error(code, err) and "bb.json: box 0 of marine-debris-aris3k-1001.png" in err and what in err, err
        assert not (tmp_path / "o").exists()


def test_cli_train_reads_a_file_given_twice_once_and_boxes_naming_no_frame_warn(simdir, tmp_path, capsys):
    f = simdir / "train" / "frames.npz"
    code, out, err = run(["fls", "train", str(f), str(f), "--out", str(tmp_path / "m.json")], capsys)
    assert code == 0 and "given more than once; read once" in err, err
    assert json.loads((tmp_path / "m.json").read_text())["trained_on"]["n_frames"] == 12
    bj = tmp_path / "bb.json"
    bj.write_text(json.dumps({"frames": {"elsewhere.png": [{"x": 1, "y": 1, "w": 2, "h": 2}]}}))
    code, out, err = run(["fls", "classify", str(simdir / "test" / "frames.npz"), "--out", str(tmp_path / "c"),
                          "--boxes", str(bj), "--no-images"], capsys)
    assert code == 0 and "bb.json: none of its 1 frame name(s) is an input frame's" in err, err


def test_cli_topic_on_no_bag_says_it_changes_nothing(tmp_path, capsys):
    raw = real_file("oculus", "three_pings_8bit.raw")
    code, _, err = run(["fls", "classify", str(raw), "--topic", "/x", "--out", str(tmp_path / "o"), "--no-images"],
                       capsys)
    assert code == 0 and "--topic /x: no input is a ROS bag; it changes nothing" in err, err


def test_cli_classify_refuses_an_output_inside_an_input_folder_or_beside_an_input_picture(tmp_path, capsys):
    import cv2

    d = tmp_path / "frames"
    d.mkdir()
    cv2.imwrite(str(d / "f0.png"), (np.random.default_rng(2).random((160, 100)) * 200 + 20).astype(np.uint8))
    for args, why in (([str(d), "--out", str(d / "out")], "lies inside the input folder"),
                      ([str(d / "f0.png"), "--out", str(d)], "is the folder holding the input")):
        code, _, err = run(["fls", "classify", *args], capsys)
        assert one_line_error(code, err) and why in err, err
        assert sorted(p.name for p in d.iterdir()) == ["f0.png"]           # nothing written there
    code, _, err = run(["fls", "classify", str(d / "f0.png"), "--out", str(tmp_path / "elsewhere"), "--no-images"],
                       capsys)
    assert code == 0, err


def test_cli_classify_tells_recordings_of_the_same_name_apart(tmp_path, capsys):
    """Two sets' frames.npz: each its own source name in frames.json and its own background (the
    second set's frames 40 counts brighter give other obstacles only if they share one)."""
    import dataclasses

    from sonarkit.io.fls_npz import write_fls_npz
    from sonarkit.sim.fls_params import SensorParams

    frames, _ = simulate_set(2, seed=7, sensor=SensorParams(n_beams=256, n_bins=160))
    bright = [dataclasses.replace(f, polar=np.clip(f.polar + 40, 0, 255).astype(f.polar.dtype)) for f in frames]
    for name, fs in (("a", frames), ("b", bright)):
        (tmp_path / name).mkdir()
        write_fls_npz(tmp_path / name / "frames.npz", fs)
    code, _, err = run(["fls", "classify", str(tmp_path / "a" / "frames.npz"), str(tmp_path / "b" / "frames.npz"),
                        "--out", str(tmp_path / "o"), "--no-images"], capsys)
    assert code == 0, err
    rows = json.loads((tmp_path / "o" / "frames.json").read_text())["frames"]
    assert [r["source"] for r in rows] == ["a/frames.npz"] * 2 + ["b/frames.npz"] * 2
    for name, fs in (("a", frames), ("b", bright)):       # as each set classified alone
        code, _, err = run(["fls", "classify", str(tmp_path / name / "frames.npz"),
                            "--out", str(tmp_path / ("o" + name)), "--no-images"], capsys)
        assert code == 0, err
        alone = json.loads((tmp_path / ("o" + name) / "frames.json").read_text())["frames"]
        assert [r["source"] for r in alone] == ["frames.npz"] * 2
        both = [r for r in rows if r["source"] == f"{name}/frames.npz"]
        assert [r["obstacles"] for r in both] == [r["obstacles"] for r in alone]


def test_cli_sim_rerun_without_object_free_frames_leaves_none_behind(tmp_path, capsys):
    """A set simulated again into its folder with --background-frames 0 keeps no earlier
    background/ (fls evaluate would score the new set's background on the old frames), and the
    evaluation then says its background figure is the scenes' own."""
    out = tmp_path / "s"
    common = ["sim", "fls", "--out", str(out), "--frames", "2", "--beams", "256", "--bins", "160", "--previews", "0"]
    code, _, err = run(common + ["--background-frames", "1", "--site", "FF"], capsys)
    assert code == 0, err
    assert (out / "background" / "frames.npz").is_file()
    code, _, err = run(common + ["--background-frames", "0", "--seed", "3"], capsys)
    assert code == 0, err
    assert not (out / "background").exists()
    code, _, err = run(["fls", "evaluate", str(out), "--out", str(tmp_path / "ev")], capsys)
    assert code == 0, err
    s = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert s["details"]["background_explained_on"].startswith("the scenes' background pixels")
    assert "no object-free frames in the set" in (tmp_path / "ev" / "summary.md").read_text()


def test_cli_convert_names_a_forward_looking_recording_as_such(tmp_path, capsys):
    from sonarkit.io.fls_npz import write_fls_npz
    from sonarkit.sim.fls_params import SensorParams

    frames, _ = simulate_set(1, seed=2, sensor=SensorParams(n_beams=64, n_bins=80))
    write_fls_npz(tmp_path / "f.npz", frames)
    code, _, err = run(["convert", str(tmp_path / "f.npz"), str(tmp_path / "o.npz")], capsys)
    assert one_line_error(code, err) and "forward-looking sonar recording" in err and "fls classify" in err
    assert not (tmp_path / "o.npz").exists()


def test_cli_convert_names_a_real_oculus_capture_as_such(tmp_path, capsys):
    oculus = real_file("oculus", "three_pings_8bit.raw")
    code, _, err = run(["convert", str(oculus), str(tmp_path / "o.npz")], capsys)
    assert one_line_error(code, err) and "(oculus)" in err


def test_the_path_a_frame_was_read_from_is_not_written_into_an_npz(tmp_path, capsys):
    """Frames read from one file and written to another: the new file's frames carry their own
    path, and one file given twice (two spellings) is one recording with one name."""
    from sonarkit.io.fls import read_frames
    from sonarkit.io.fls_npz import write_fls_npz
    from sonarkit.sim.fls_params import SensorParams

    frames, _ = simulate_set(2, seed=4, sensor=SensorParams(n_beams=128, n_bins=96))
    (tmp_path / "x").mkdir()
    write_fls_npz(tmp_path / "x" / "a.npz", frames)
    again = list(read_frames(tmp_path / "x" / "a.npz"))
    assert {f.extra["path"] for f in again} == {str(tmp_path / "x" / "a.npz")}
    (tmp_path / "y").mkdir()
    write_fls_npz(tmp_path / "y" / "a.npz", again)
    assert {f.extra["path"] for f in read_frames(tmp_path / "y" / "a.npz")} == {str(tmp_path / "y" / "a.npz")}
    code, _, err = run(["fls", "classify", str(tmp_path / "x" / "a.npz"), str(tmp_path / "x" / ".." / "x" / "a.npz"),
                        "--out", str(tmp_path / "o"), "--no-images"], capsys)
    assert code == 0, err
    rows = json.loads((tmp_path / "o" / "frames.json").read_text())["frames"]
    assert {r["source"] for r in rows} == {"a.npz"}


def test_fuzzed_model_files_are_read_or_refused_with_our_error():
    # the shipped model file with one or two of its members replaced by a value of another type
    # (a list, a string, NaN, a huge or negative number, null): loading it and classifying two
    # simulated frames with it gives a result or our one-line InputError, never another exception
    # (a list for "interference" had raised AttributeError; a modem "n_sigma" of null, a ground
    # "centre_xy_m" of [] and a "trained_on" "range_max_m" of "x" had failed inside the chain)
    import random
    import warnings

    from sonarkit.fls.pipeline import ClassifyParams

    d0 = json.loads(resources_model_text())

    def members(o, pre=()):
        if pre:
            yield pre
        if isinstance(o, dict):
            for k, v in o.items():
                yield from members(v, pre + (k,))
        elif isinstance(o, list) and o and not isinstance(o[0], (int, float)):
            for i, v in enumerate(o[:2]):
                yield from members(v, pre + (i,))

    paths = [p for p in members(d0) if p[0] != "trained_on" or len(p) <= 2]
    values = [None, "x", -1, 0, 3, 0.5, -5.5, 1e308, float("nan"), True, [], {}, [1, 2, 3], [[1, 2], [3]],
              [None], {"a": 1}, 10 ** 12]
    frames, _ = simulate_set(2, seed=3, modem_rate=0.5, pulse_rate=0.5, exact_rates=True)
    rnd = random.Random(17)
    outcomes = {"read": 0, "refused": 0}
    for _ in range(120):
        d = json.loads(json.dumps(d0))
        for _ in range(rnd.randint(1, 2)):
            o, p = d, rnd.choice(paths)
            for k in p[:-1]:
                o = o[k] if isinstance(o, (dict, list)) and (k in o if isinstance(o, dict) else k < len(o)) else None
            if isinstance(o, dict) or (isinstance(o, list) and p[-1] < len(o)):
                o[p[-1]] = rnd.choice(values)
        try:
            m = FLSModel.from_dict(json.loads(json.dumps(d)), "fuzzed.json")
        except InputError as exc:
            assert str(exc).startswith("fuzzed.json: ")
            outcomes["refused"] += 1
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for f in frames:
                res = classify_frame(f, m, ClassifyParams())
                assert res.labels.shape == f.polar.shape
        outcomes["read"] += 1
    assert outcomes["read"] > 10 and outcomes["refused"] > 10, outcomes


@pytest.mark.parametrize("top_score, bottom_score", [("prom_top", "ncc_bottom"), ("prom_top", "bottom_mean"),
                                                     ("band_top", "bottom_mean")])
def test_classify_marks_a_mixed_models_pulse_parts_each_by_its_own_method(top_score, bottom_score):
    """A model whose top pulse detector is the code's prominence and whose bottom one a template (or
    the statistics) score, both firing: the chain's pulse label is exactly pulse_marks' boxes, the
    top at the code's band and the bottom at the template's best match (inside the fan)."""
    from dataclasses import replace

    from sonarkit.fls.background import smooth
    from sonarkit.fls.interference import interference_scores, pulse_marks, pulse_mask
    from sonarkit.fls.model import default_model

    m = default_model()
    det = dict(m.detectors)
    det["pulse_top"] = {"score": top_score, "threshold": -1e9, "greater": True}
    det["pulse_bottom"] = {"score": bottom_score, "threshold": -1e9, "greater": True}
    mixed = replace(m, detectors=det)
    (f,), _ = simulate_set(1, seed=3, modem_rate=0.0, pulse_rate=1.0, exact_rates=True)
    r = classify_frame(f, mixed)
    assert r.pulse
    ps = interference_scores(smooth(f.polar), mixed.interference, ("band", "stats", "ncc"), (),
                             exclude_bins=r.pulse_exclude)["pulse"]
    boxes = pulse_marks(ps, det, True, True, f.polar.shape, mixed.interference.pulse)
    pre = "band" if top_score.startswith("band") else "code"
    band = ps[f"{pre}_top"]
    assert (0, int(ps[f"{pre}_top_rows"]), band.col, band.col + int(ps[f"{pre}_top_width"])) in boxes
    assert len(boxes) == 2 and any(b[1] == f.polar.shape[0] for b in boxes)
    expected = pulse_mask(f.polar.shape, boxes) & (f.polar > 0)
    got = r.labels == LABELS["pulse"]
    assert got.any() and not (got & ~expected).any()
    assert (got & expected).sum() >= 0.9 * expected.sum()
