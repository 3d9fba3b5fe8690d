import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clihelp import one_line_error
from sonarkit.cli import main
from sonarkit.core import Beam, SensorSettings, bin_ranges
from sonarkit.io.base import write_beams


def run(args, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    out = capsys.readouterr()
    return e.value.code, out.out, out.err


def tank_beams(n_turns=2, step=0.9, n_bins=500, range_m=10.0, W=8.0, H=6.0, sx=3.0, sy=2.5):
    """A rectangle tank seen from (sx, sy): a bright bin at the wall range of every beam."""
    rng = np.random.default_rng(0)
    r = bin_ranges(n_bins, range_m)
    st = SensorSettings(instrument="test", range_m=range_m, n_bins=n_bins)
    beams = []
    for i, deg in enumerate(np.arange(0, 360 * n_turns, step)):
        b = math.radians(deg % 360 - 180)
        c, s = math.cos(b), math.sin(b)
        tx = (W - sx) / c if c > 1e-9 else (-sx / c if c < -1e-9 else math.inf)
        ty = (H - sy) / s if s > 1e-9 else (-sy / s if s < -1e-9 else math.inf)
        wall = min(tx, ty)
        v = rng.integers(0, 30, n_bins).astype(np.uint8)
        j = int(np.argmin(abs(r - wall)))
        if wall < range_m:
            v[max(0, j - 1): j + 2] = 200
        beams.append(Beam(b, v, r, time=i * 0.1, settings=st, instrument_bearing_deg=deg % 360))
    return beams


def inconsistent_npz(p):
    """A sonarkit .npz whose poses array is shorter than its beams (a reader error mid-run)."""
    write_beams(p, tank_beams(1))
    d = dict(np.load(p))
    d["poses"] = d["poses"][:10]
    np.savez(p, **d)
    return p


def test_help_is_cheap():
    out = subprocess.run([sys.executable, "-c", "import sys, sonarkit.cli; print('numba' in sys.modules, 'cv2' in sys.modules)"],
                         capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_msis_corners_on_npz(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams())
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--plots", "1"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "corners.json").read_text())
    assert len(doc["scans"]) == 2
    s = doc["scans"][0]
    assert set(s) >= {"index", "t_start", "t_end", "n_beams", "corners", "walls"}
    assert s["n_beams"] == 400
    # the four corners of the tank, seen from (3, 2.5)
    truth = [(-3.0, -2.5), (-3.0, 3.5), (5.0, -2.5), (5.0, 3.5)]
    for tx, ty in truth:
        assert min(math.hypot(c["x_m"] - tx, c["y_m"] - ty) for c in s["corners"]) < 0.2
    for c in s["corners"]:
        assert set(c) >= {"range_m", "bearing_deg", "x_m", "y_m", "angle_deg"}
        # instrument bearing = ours + 180 deg in this synthetic recording
        ours = math.degrees(math.atan2(c["y_m"], c["x_m"]))
        assert ((c["bearing_deg"] - ours - 180) + 180) % 360 - 180 == pytest.approx(0, abs=2e-3)
    assert (tmp_path / "o" / "corners.csv").read_text().count("\n") == 1 + sum(len(s["corners"]) for s in doc["scans"])
    assert (tmp_path / "o" / "scan_0000.png").stat().st_size > 1000
    assert not (tmp_path / "o" / "scan_0001.png").exists()


def test_bad_inputs_give_one_line_errors(tmp_path, capsys):
    code, out, err = run(["msis", "corners", str(tmp_path / "nope.V4LOG"), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "nope.V4LOG" in err and "no such file" in err and "Traceback" not in err
    junk = tmp_path / "junk.bin"
    junk.write_bytes(np.random.default_rng(1).bytes(3000))
    code, out, err = run(["msis", "corners", str(junk), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "junk.bin" in err and len(err.strip().splitlines()) == 1
    empty = tmp_path / "empty.V4LOG"
    empty.write_bytes(b"")
    code, out, err = run(["msis", "corners", str(empty), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "empty" in err
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--method", "magic"], capsys)
    assert code == 2 and "--method" in err
    bad_pose = tmp_path / "pose.csv"
    bad_pose.write_text("a,b\n1,2\n")
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--pose", str(bad_pose)], capsys)
    assert code == 2 and "pose.csv" in err
    assert not (tmp_path / "o" / "corners.json").exists()


def test_formats_lists_readers(capsys):
    code, out, err = run(["formats"], capsys)
    assert code == 0
    for name in ("npz", "seanet", "ping360"):
        assert name in out
    # the forward-looking sonar's frame formats too, under their own heading
    fls = out.split("forward-looking sonar frames")[1]
    for name in ("oculus", "image", "rosbag", "fls-npz"):
        assert f"  {name} " in fls


def test_truncated_recording_gives_what_is_readable_and_one_warning(tmp_path, capsys):
    from sonarkit.io.base import write_beams as wb

    full = tmp_path / "full.V4LOG"
    wb(full, tank_beams(2), format="seanet")
    data = full.read_bytes()
    cut = tmp_path / "cut.V4LOG"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    code, out, err = run(["msis", "corners", str(cut), "--out", str(tmp_path / "o"), "--plots", "0"], capsys)
    assert code == 0
    warns = [line for line in err.splitlines() if "warning" in line]
    assert len(warns) == 1 and "cut.V4LOG" in warns[0] and "byte" in warns[0]
    doc = json.loads((tmp_path / "o" / "corners.json").read_text())
    assert 600 < doc["n_beams_read"] < 800          # 80 % of 800 beams, give or take a packet
    assert len(doc["scans"]) >= 1
    # cut before its first beam: one line, the reader's reason folded in (it had been a warning
    # line and then the error); the same for convert
    early = tmp_path / "early.V4LOG"
    early.write_bytes(data[:300])
    for args in (["msis", "corners", str(early), "--out", str(tmp_path / "o2")],
                 ["convert", str(early), str(tmp_path / "e.npz")]):
        code, _, err = run(args, capsys)
        assert one_line_error(code, err) and "no beams could be read (" in err and "byte" in err, err


def test_wrong_format_flag_is_a_clear_error(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    code, out, err = run(["msis", "corners", str(p), "--format", "ping360", "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "tank.npz" in err and "Ping360" in err and "Traceback" not in err


@pytest.mark.parametrize("args", [["msis", "corners", "x.V4LOG"], ["msis", "corners", "x", "--out", "d", "--bogus"],
                                  ["nonsense"], ["sim", "msis", "--out", "d", "--seed", "-1"],
                                  ["msis", "corners", "x", "--out", "d", "--plots", "abc"]])
def test_usage_errors_exit_2_without_traceback(args, capsys):
    code, out, err = run(args, capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sonarkit: error: ") and "Traceback" not in err


@pytest.mark.parametrize("opt", [["--object-db", "nan"], ["--blanking", "nan"], ["--blanking", "-1"],
                                 ["--db-per-count", "inf"], ["--db-per-count", "0"],
                                 ["--segment", "local_maxima", "--method", "window"]])
def test_bad_numbers_and_combinations(opt, tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o")] + opt, capsys)
    assert code == 2 and opt[0] in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("sector", ["0:360", "10:10", "nan:5", "inf:5", "0:400", "abc", "1:2:3"])
def test_bad_sector_strings(sector, tmp_path, capsys):
    code, out, err = run(["sim", "msis", "--out", str(tmp_path / "s"), "--sector", sector], capsys)
    assert code == 2 and "--sector" in err
    assert not (tmp_path / "s").exists()


def test_no_complete_scan_is_a_warning(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1)[:150])                 # 135 degrees of a turn
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--scan-mode", "full"], capsys)
    assert code == 0 and "150 beams read but no complete scan in them with --scan-mode full" in err
    assert json.loads((tmp_path / "o" / "corners.json").read_text())["scans"] == []


def test_demo_with_a_missing_data_folder(tmp_path, capsys):
    code, out, err = run(["demo", "--out", str(tmp_path / "d"), "--data", str(tmp_path / "nowhere")], capsys)
    assert code == 2 and "nowhere" in err


def test_errors_mid_run_leave_no_output(tmp_path, capsys):
    p = inconsistent_npz(tmp_path / "bad.npz")
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "bad.npz" in err
    assert not (tmp_path / "o").exists()


def test_output_paths_that_cannot_be_made(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    afile = tmp_path / "afile"
    afile.write_text("x")
    for args in (["msis", "corners", str(p), "--out", str(afile / "sub")],
                 ["sim", "msis", "--out", str(afile / "sub")],
                 ["eval", "msis", "--scans", "1", "--out", str(afile / "sub")]):
        code, out, err = run(args, capsys)
        assert code == 2 and "afile" in err and len(err.strip().splitlines()) == 1


def test_failed_run_removes_the_folders_it_made(tmp_path, capsys):
    p = inconsistent_npz(tmp_path / "bad.npz")
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "new" / "deeper")], capsys)
    assert code == 2 and not (tmp_path / "new").exists()


def test_rerun_into_a_folder_replaces_the_earlier_run(tmp_path, capsys):
    import os
    import stat

    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(3))
    keep = tmp_path / "o" / "notes.txt"
    keep.parent.mkdir()
    keep.write_text("mine")
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 0 and len(list((tmp_path / "o").glob("scan_*.png"))) == 3
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--plots", "1"], capsys)
    assert code == 0 and [q.name for q in (tmp_path / "o").glob("scan_*.png")] == ["scan_0000.png"]
    assert keep.read_text() == "mine" and not list((tmp_path / "o").glob(".sonarkit-*"))
    mode = stat.S_IMODE(os.stat(tmp_path / "o" / "corners.json").st_mode)
    assert mode & 0o044                      # readable by others under a usual umask, not 0600


def test_poses_that_cover_only_part_of_the_recording_warn(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(2))                       # 80 s of beams
    pose = tmp_path / "p.csv"
    pose.write_text("t,x,y,yaw\n0,0,0,0\n30,0,0,0\n")
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--pose", str(pose)], capsys)
    assert code == 0 and "do not cover" in err and len([x for x in err.splitlines() if "warning" in x]) == 1


def test_poses_that_overlap_no_scan_are_one_line_error_and_no_output(tmp_path, capsys):
    """A pose file on another clock (or of another recording): not one beam within it is an error,
    not a warning and corners placed by the nearest end pose."""
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(2))                       # 80 s of beams from t = 0
    pose = tmp_path / "p.csv"
    pose.write_text("t,x,y,yaw\n5000,0,0,0\n5100,0,0,0\n")
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--pose", str(pose)], capsys)
    assert code == 2 and err.strip().splitlines() == [err.strip()] and "do not overlap the scans" in err, err
    assert not (tmp_path / "o").exists()


def test_sim_msis_refuses_more_scans_than_memory_holds(tmp_path, capsys):
    from sonarkit.cli.sim import MAX_SIM_SCANS

    code, out, err = run(["sim", "msis", "--out", str(tmp_path / "o"), "--scans", str(MAX_SIM_SCANS + 1)], capsys)
    assert code == 2 and f"at most {MAX_SIM_SCANS} a run" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_an_unwritable_output_folder_is_named_as_such(tmp_path, monkeypatch):
    import os as _os

    from sonarkit.cli.common import check_out_dir
    from sonarkit.core.errors import InputError

    ro = tmp_path / "ro"
    ro.mkdir()
    real = _os.access
    monkeypatch.setattr(_os, "access", lambda p, mode: False if Path(p) == ro else real(p, mode))
    with pytest.raises(InputError, match="ro: the output folder is not writable"):
        check_out_dir(ro)
    with pytest.raises(InputError, match="cannot make this folder, .*ro is not writable"):
        check_out_dir(ro / "sub" / "new")        # under it: its nearest existing ancestor decides


def test_convert_between_formats(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    code, out, err = run(["convert", str(p), str(tmp_path / "tank.V4LOG")], capsys)
    assert code == 0, err
    from sonarkit.io.base import read_beams

    a, b = list(read_beams(p)), list(read_beams(tmp_path / "tank.V4LOG"))
    assert len(a) == len(b) == 400
    assert all(np.array_equal(x.intensities, y.intensities) for x, y in zip(a, b))
    code, out, err = run(["convert", str(p), str(tmp_path / "x.out"), "--to", "ping360"], capsys)
    assert code == 0 and len(list(read_beams(tmp_path / "x.out", format="ping360"))) == 400
    code, out, err = run(["convert", str(p), str(tmp_path / "x.unknown")], capsys)
    assert code == 2 and "x.unknown" in err
    code, out, err = run(["convert", str(p), str(p)], capsys)
    assert code == 2 and "overwrite" in err


def test_corner_parameters_on_the_cli(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    for method in ("window", "walls"):
        # the document's fixed 22 dB level (--object-db implies it), so that the window test sees the walls
        code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / method), "--method", method,
                              "--plots", "0", "--object-db", "22"], capsys)
        assert code == 0
        n = len(json.loads((tmp_path / method / "corners.json").read_text())["scans"][0]["corners"])
        assert n == 4 if method == "walls" else n >= 3
        # a band that excludes right angles finds none
        code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / (method + "b")), "--method", method,
                              "--angles", "100:120", "--plots", "0", "--object-db", "22"], capsys)
        assert code == 0
        assert json.loads((tmp_path / (method + "b") / "corners.json").read_text())["scans"][0]["corners"] == []
    for bad in (["--window", "12"], ["--angles", "120:70"], ["--angles", "x"], ["--max-span", "0"]):
        code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "z")] + bad, capsys)
        assert code == 2 and bad[0] in err


def test_default_plots_are_a_few_scans_and_one_overview(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(6, n_bins=300))
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    assert sorted(q.name for q in (tmp_path / "o").glob("*.png")) == \
        ["overview.png", "scan_0000.png", "scan_0001.png", "scan_0002.png", "scan_0003.png"]
    assert (tmp_path / "o" / "overview.png").stat().st_size > 1000
    # --plots 0: no PNG at all, and a re-run removes the earlier run's
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o"), "--plots", "0"], capsys)
    assert code == 0 and not list((tmp_path / "o").glob("*.png"))


@pytest.mark.parametrize("args, words", [
    (["--window", "abc"], "'--window'"),
    (["--plots", "-2"], "--plots"),
    (["--level", "loud"], "--level"),
])
def test_option_errors_are_one_line(args, words, tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    code, out, err = run(["msis", "corners", str(p), "--out", str(tmp_path / "o")] + args, capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("sonarkit: error: ") and words in lines[0]
    assert not (tmp_path / "o").exists()


def test_unreadable_inputs_are_one_line(tmp_path, capsys):
    d = tmp_path / "adir"
    d.mkdir()
    code, out, err = run(["msis", "corners", str(d), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and err.strip().splitlines() == [f"sonarkit: error: {d}: is a directory, not a recording"]
    code, out, err = run(["msis", "corners", str(tmp_path / "tank.npz"), "--out", str(tmp_path / "o"), "--pose", str(d)],
                         capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and err.startswith("sonarkit: error: ")


def test_convert_names_its_own_options(tmp_path, capsys):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    code, out, err = run(["convert", str(p), str(tmp_path / "x.xyz")], capsys)
    assert code == 2 and "x.xyz" in err and "--to" in err and "format=" not in err
    junk = tmp_path / "x.xyz"
    junk.write_bytes(b"\x01\x02" * 100)
    code, out, err = run(["convert", str(junk), str(tmp_path / "out.npz")], capsys)
    assert code == 2 and "x.xyz" in err and "--format" in err and "format=" not in err
    assert not (tmp_path / "out.npz").exists()


def test_topdown_image_is_compensated_like_the_points():
    """A straight wall seen while the head's vehicle turns 30 degrees during the scan: with each
    beam's pose the image draws the wall straight where the compensated points are; without,
    the wall is bent away from it."""
    from sonarkit.core.model import PolarImage
    from sonarkit.msis.report import topdown_image

    n_bins, range_m = 400, 10.0
    r = bin_ranges(n_bins, range_m)
    st = SensorSettings(instrument="test", range_m=range_m, n_bins=n_bins, db_per_count=80 / 255)
    beams = []
    n = 200
    for i in range(n):
        yaw = math.radians(30.0) * i / (n - 1)
        b = math.radians(-40 + 80 * i / (n - 1))
        v = np.zeros(n_bins, np.uint8)
        wall = 5.0 / math.cos(yaw + b)                # the wall x = 5 of the world
        if wall < range_m - 0.1:
            v[int(np.argmin(abs(r - wall)))] = 250
        beams.append(Beam(b, v, r, time=i * 0.1, settings=st, pose=(0.0, 0.0, 0.0, 0.0, 0.0, yaw)))
    scan = PolarImage.from_beams(beams)
    ref = scan.poses[(n - 1) // 2]
    half, res = 10.0, 0.05
    # the wall in the reference beam's frame: x cos(ref yaw) - y sin(ref yaw) = 5
    def off_wall(img):
        rows, cols = np.nonzero(np.nan_to_num(img, nan=0.0) > 40)
        x = half - (rows + 0.5) * res
        y = -half + (cols + 0.5) * res
        return np.abs(x * math.cos(ref[5]) - y * math.sin(ref[5]) - 5.0)
    comp = off_wall(topdown_image(scan, scan.poses, ref, res, half))
    plain = off_wall(topdown_image(scan, None, None, res, half))
    assert len(comp) > 50 and len(plain) > 50
    assert np.percentile(comp, 95) < 0.1
    assert np.percentile(plain, 95) > 0.5


def test_sim_msis_echo_options_reach_the_truth(tmp_path, capsys):
    import json as _json

    from sonarkit.cli import main as _main

    out = tmp_path / "s"
    with pytest.raises(SystemExit) as e:
        _main(["sim", "msis", "--out", str(out), "--seed", "3", "--scans", "1", "--echo", "smooth", "--gain-db", "-6",
               "--no-corner-echo", "--counts", "ping360"])
    assert e.value.code == 0
    truth = _json.loads((out / "sim-msis-3.truth.json").read_text())
    p = truth["params"]
    assert p["wall_echo"]["model"] == "smooth" and p["gain_db"] == -6.0 and p["corner_db"] is None
    assert p["counts_map"] is not None
    with pytest.raises(SystemExit) as e:
        _main(["sim", "msis", "--out", str(tmp_path / "t"), "--echo", "glass"])
    assert e.value.code == 2 and "--echo" in capsys.readouterr().err


def test_corners_keep_partial_keeps_the_cut_sweep(tmp_path, capsys):
    """One and a half sweeps of the real Ping360 sample: the half sweep is dropped and counted by
    default, and kept (``"complete": false``) with --keep-partial."""
    from conftest import real_file

    from sonarkit.io.base import read_beams, write_beams

    beams = list(read_beams(real_file("ping360", "sector-201-251grad.ping360.bin")))
    rec = tmp_path / "cut.npz"
    write_beams(rec, beams[:75], format="npz")
    code, _, err = run(["msis", "corners", str(rec), "--out", str(tmp_path / "a"), "--plots", "0"], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "a" / "corners.json").read_text())
    assert len(doc["scans"]) == 1 and doc["n_partial_scans_dropped"] == 1
    code, _, err = run(["msis", "corners", str(rec), "--out", str(tmp_path / "b"), "--plots", "0", "--keep-partial"],
                       capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "b" / "corners.json").read_text())
    assert [s["complete"] for s in doc["scans"]] == [True, False]
    assert doc["n_partial_scans_dropped"] == 0 and doc["scans"][-1]["n_beams"] == 24


def test_staged_replace_patterns_reach_sub_folders_but_never_through_a_link(tmp_path):
    from sonarkit.cli.common import Staged

    out = tmp_path / "o"
    (out / "sub").mkdir(parents=True)
    (out / "sub" / "old.txt").write_text("earlier run")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("not ours")
    (out / "linked").symlink_to(elsewhere, target_is_directory=True)
    with Staged(out, replace=("sub/*", "linked/*")) as stage:
        (stage / "new.txt").write_text("this run")
    assert not (out / "sub").exists()                       # emptied, so removed
    assert (elsewhere / "keep.txt").read_text() == "not ours"
    assert (out / "new.txt").read_text() == "this run"
