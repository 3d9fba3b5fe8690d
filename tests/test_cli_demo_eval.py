"""The demo's success path and the evaluation's table (its numbers are those of --json)."""

import json
import re

from sonarkit.cli.demo import default_data_dirs
from test_cli import run


def test_demo_on_simulated_data(tmp_path, capsys):
    empty = tmp_path / "data"                      # a data folder without the real samples
    empty.mkdir()
    code, out, err = run(["demo", "--out", str(tmp_path / "d"), "--data", str(empty)], capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "d" / "summary.json").read_text())
    rows = summary["simulated"]
    comp = [r for r in rows if r["compensated"]]
    assert len(comp) == 2 and len(rows) == 4
    # the compensated drifting scans find their detectable corners, with no false one
    assert sum(r["true"] for r in comp) > 0
    assert sum(r["found"] for r in comp) >= 0.8 * sum(r["true"] for r in comp)
    assert sum(r["false"] for r in comp) <= 1
    for r in rows:
        assert f"scan {r['scan']} {'compensated  ' if r['compensated'] else 'uncompensated'}: " \
               f"{r['found']}/{r['true']} found, {r['false']} false" in out
    # the real samples are absent, and the message says where they were looked for
    for fmt, v in summary["real"].items():
        assert v.startswith("absent (looked for ") and str(empty) in v
        assert f"real {fmt}: absent (looked for {empty}" in out
    # one PNG naming with msis corners
    assert sorted(p.name for p in (tmp_path / "d" / "sim").glob("*.png")) == ["scan_0000.png", "scan_0001.png"]
    assert not list((tmp_path / "d").glob(".sonarkit-*"))


def test_demo_default_data_folder_is_found_beside_the_source_tree(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                    # nothing beside the current folder
    dirs = default_data_dirs()
    assert dirs[0] == (tmp_path / ".." / "shared" / "data").resolve()
    from pathlib import Path

    import sonarkit

    clone = Path(sonarkit.__file__).resolve().parents[2]
    assert (clone.parent / "shared" / "data").resolve() in dirs


def test_eval_table_matches_its_json(tmp_path, capsys):
    code, table, err = run(["eval", "msis", "--scans", "2", "--cells", "1,9", "--out", str(tmp_path / "e")], capsys)
    assert code == 0, err
    code, js, err = run(["eval", "msis", "--scans", "2", "--cells", "1,9", "--json"], capsys)
    assert code == 0, err
    res = json.loads(js)
    assert res == json.loads((tmp_path / "e" / "eval_msis.json").read_text())
    assert res["n_scans"] == 4 and f"variants over all {res['n_scans']} scans" in table
    assert [c["cell"] for c in res["cells"]] == ["rough, -6 dB, corner echo on", "smooth, +0 dB, corner echo on"]
    assert len(res["variants"]) >= 2
    for name, r in res["variants"].items():
        rows = [line for line in table.splitlines() if re.search(rf"[│|]\s*{re.escape(name)}\s*[│|]", line)]
        assert len(rows) == 1, name
        cells = [c.strip() for c in re.split(r"[│|]", rows[0])[1:-1]]
        det = "-" if r["detection_rate"] is None else f"{100 * r['detection_rate']:.1f} %"
        assert cells[2] == det and cells[3] == f"{100 * r['false_rate']:.1f} %"
        assert str(r["n_true"]) in cells and str(r["n_found"]) in cells


def test_eval_fuzz_command_reports_every_format(tmp_path, capsys):
    code, out, err = run(["eval", "fuzz", "--files", "6", "--seed", "3", "--json", "--out", str(tmp_path / "f")], capsys)
    assert code == 0, err
    rep = json.loads(out)
    assert set(rep["formats"]) == {"seanet-v4log", "seanet-stream", "ping360", "pingviewer", "npz"}
    for fmt, s in rep["formats"].items():
        assert s["files"] == 6 and s["uncaught"] == 0 and s["hangs"] == 0, fmt
        assert s["clean"] + s["warned"] + s["our_errors"] == 6, fmt
    assert rep == json.loads((tmp_path / "f" / "eval_fuzz.json").read_text())
    code, out, err = run(["eval", "fuzz", "--files", "0"], capsys)
    assert code == 2 and "--files" in err


def test_eval_msis_fails_on_a_bad_out_before_it_evaluates(tmp_path, capsys, monkeypatch):
    import sonarkit.eval.msis as em
    from clihelp import one_line_error

    ran = []
    monkeypatch.setattr(em, "evaluate", lambda *a, **k: ran.append(1) or {})
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(["eval", "msis", "--scans", "2", "--cells", "1", "--out", str(blocker / "e")], capsys)
    assert one_line_error(code, err) and not ran, err


def test_eval_msis_refuses_a_cell_listed_twice(capsys):
    from clihelp import one_line_error

    code, _, err = run(["eval", "msis", "--scans", "2", "--cells", "0,0"], capsys)
    assert one_line_error(code, err) and "each cell once" in err, err


def test_version(capsys):
    import sonarkit

    code, out, err = run(["--version"], capsys)
    assert code == 0 and out.strip() == f"sonarkit {sonarkit.__version__}" and not err
