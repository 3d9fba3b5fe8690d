"""`sonarkit msis` option checks: values out of any scale and options that change nothing."""

import numpy as np
from clihelp import one_line_error
from clihelp import run as run_cli

from sonarkit.io.base import write_beams
from sonarkit.sim import msis as sim


def test_object_db_out_of_any_scale_is_one_line(tmp_path, capsys):
    for v in ("1e308", "-1e308", "1001"):
        code, _, err = run_cli(["msis", "live", "-", "--out", str(tmp_path / "o"), "--object-db", v], capsys)
        assert one_line_error(code, err) and "--object-db must be within -1000..1000 dB" in err, err
    assert not (tmp_path / "o").exists()


def test_options_that_change_nothing_say_so(tmp_path, capsys):
    env, params, start = sim.random_scenario(2, drift=False, n_bins=300, step_deg=1.8, drop_prob=0.0)
    rec = sim.simulate_scans(env, params, 1, np.random.default_rng(2), start_pose=start)
    f = tmp_path / "one.npz"
    write_beams(f, rec.beams, format="npz")
    code, _, err = run_cli(["msis", "corners", str(f), "--out", str(tmp_path / "o"), "--window", "13", "--plots", "0"],
                           capsys)
    assert code == 0 and "--window and --max-span set the sliding window's corners; with --method walls" in err, err
    code, _, err = run_cli(["msis", "corners", str(f), "--out", str(tmp_path / "o2"), "--method", "window",
                            "--window", "13", "--plots", "0"], capsys)
    assert code == 0 and "change nothing" not in err, err


def test_report_json_is_strict(tmp_path):
    """corners.json, match.json and the evaluations' JSON parse with any reader: a NaN (a beam
    without a time, a missing fit) is null, numpy values are plain numbers."""
    import json

    import numpy as np
    import pytest

    from sonarkit.msis.report import write_json

    p = tmp_path / "r.json"
    write_json(p, {"a": float("nan"), "b": np.float32(1.5), "c": np.array([1.0, np.inf]), "d": {"e": np.int64(3)}})
    doc = json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert doc == {"a": None, "b": 1.5, "c": [1.0, None], "d": {"e": 3}}
