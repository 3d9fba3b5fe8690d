"""``sonarkit bench msis`` on tiny inputs (no timing thresholds), and the CI's missing-data strictness.

The benchmark tests run the real code path with ``repeats=1`` and small sizes and check what the
output says: its structure, positive times, ratios and rates consistent with the figures they were
computed from, the real-sample rows measured when the samples exist and marked skipped (with the
folder tried) when they do not.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import DATA, REQUIRE_ENV
from sonarkit.core import Beam, SensorSettings, bin_ranges
from sonarkit.core.errors import InputError
from sonarkit.eval import bench_msis
from sonarkit.eval.bench_msis import REAL_SAMPLES, BenchConfig, repeat_records, run_bench
from sonarkit.eval.harness import BenchResult, to_json, to_table
from sonarkit.io.base import read_beams, write_beams

TINY = BenchConfig(reader_beams=250, pingparser_messages=30, parser_repeats=1, reader_repeats=1,
                   memory_multiples=(1, 2, 3), window_points=200)
ROW_KEYS = {"name", "median_ms", "target_ms", "ratio", "target_ratio", "met", "better", "skipped", "info"}
REAL_ROWS = ("read_seanet_real_", "read_ping360_real_", "ping360_reader_vs_PingParser_real_",
             "stream_memory_seanet_real_", "stream_memory_ping360_real_")
# beams in each real sample (the data folder's README)
SAMPLE_BEAMS = {"seanet": 468, "ping360": 100}


def _rows(results: list[BenchResult]) -> dict[str, dict]:
    doc = json.loads(to_json(results))
    assert set(doc) == {"benchmarks"}
    rows = doc["benchmarks"]
    for r in rows:
        assert set(r) == ROW_KEYS, r["name"]
    names = [r["name"] for r in rows]
    assert len(set(names)) == len(names)
    return {r["name"]: r for r in rows}


def _one(rows: dict[str, dict], prefix: str) -> dict:
    hits = [r for n, r in rows.items() if n.startswith(prefix)]
    assert len(hits) == 1, (prefix, list(rows))
    return hits[0]


def _check_measured(results: list[BenchResult]) -> None:
    """Every measured row: positive figures, ``met`` recomputed from its targets, ratios and rates
    consistent with the times they came from."""
    for r in results:
        if r.skipped is not None:
            assert r.median_ms is None and r.ratio is None and r.met is None
            continue
        assert r.median_ms is not None or r.ratio is not None, r.name
        if r.median_ms is not None:
            assert r.median_ms > 0, r.name
        if r.ratio is not None:
            assert r.ratio > 0, r.name
        want = []
        if r.target_ms is not None and r.median_ms is not None:
            want.append(r.median_ms <= r.target_ms)
        if r.target_ratio is not None:
            want.append(r.ratio >= r.target_ratio if r.better == "higher" else r.ratio <= r.target_ratio)
        assert r.met == (all(want) if want else None), r.name
        if r.name.startswith("read_"):
            beams = r.info["beams"]
            assert r.target_ms == pytest.approx(beams / 20000 * 1e3)        # the 20,000 beams/s target
            assert r.info["beams_per_s"] == pytest.approx(beams / (r.median_ms / 1e3), rel=1e-6, abs=1)
        if r.name.startswith("ping360_reader_vs_PingParser"):
            assert r.ratio == pytest.approx(r.info["pingparser_ms"] / r.median_ms, rel=1e-3)
            n = r.info["messages"]
            assert r.info["pingparser_msgs_per_s"] == pytest.approx(n / (r.info["pingparser_ms"] / 1e3), rel=1e-3, abs=1)
        if "_vs_oracle" in r.name:
            assert r.ratio == pytest.approx(r.info["oracle_ms"] / r.median_ms, rel=1e-3)
            assert r.info["same_result"] is True
        if r.name.startswith("stream_memory_"):
            peaks = [v for k, v in r.info.items() if k.startswith("peak_")]
            assert len(peaks) == 3 and all(p > 0 for p in peaks)
            assert r.ratio == pytest.approx(peaks[2] / peaks[1], abs=0.02)   # MB rounded to 0.01


@pytest.fixture(scope="module")
def with_data() -> list[BenchResult]:
    if not DATA.is_dir():
        from conftest import missing_data

        missing_data(DATA, "folder of real samples")
    return run_bench(1, DATA.parent, TINY)        # the shared data folder, as --data takes it


def test_bench_rows_with_real_samples(with_data):
    rows = _rows(with_data)
    _check_measured(with_data)
    # the existing rows keep their names; sizes follow the config
    for name in ("msis_segment_and_corners_400x600_walls", "msis_segment_and_corners_400x600_window",
                 "read_seanet_250_beams", "read_ping360_250_beams", "ping360_reader_vs_PingParser_30",
                 "stream_memory_seanet_3x_vs_2x", "stream_memory_ping360_3x_vs_2x"):
        assert name in rows and rows[name]["skipped"] is None, name
    assert rows["msis_segment_and_corners_400x600_walls"]["info"]["shape"] == "400x600"
    for prefix in REAL_ROWS:
        r = _one(rows, prefix)
        assert r["skipped"] is None and (r["median_ms"] or r["ratio"]) > 0, r
    # the real rows read the real files, their records repeated to at least the asked size
    for fmt in ("seanet", "ping360"):
        r = _one(rows, f"read_{fmt}_real_")
        n, times = SAMPLE_BEAMS[fmt], math.ceil(TINY.reader_beams / SAMPLE_BEAMS[fmt])
        assert r["name"] == f"read_{fmt}_real_{n}_beams_repeated_x{times}"
        assert r["info"]["beams"] == n * times >= TINY.reader_beams
        assert REAL_SAMPLES[fmt][1] in r["info"]["source"]
    pp = _one(rows, "ping360_reader_vs_PingParser_real_")
    assert pp["info"]["messages"] == 100 * math.ceil(TINY.pingparser_messages / 100)
    # the memory rows use the real samples' lengths; the real memory rows stream the samples repeated
    for fmt, n in SAMPLE_BEAMS.items():
        assert rows[f"stream_memory_{fmt}_3x_vs_2x"]["info"]["beams_3x"] == 3 * n
        r = rows[f"stream_memory_{fmt}_real_{n}_beams_repeated_3x_vs_2x"]
        assert r["info"]["beams_3x"] == 3 * n and REAL_SAMPLES[fmt][1] in r["info"]["source"]


def test_bench_without_data_keeps_the_real_rows_as_skipped(tmp_path, monkeypatch):
    cwd = tmp_path / "clone"
    cwd.mkdir()
    monkeypatch.chdir(cwd)                       # ../shared/data from here does not exist
    small = BenchConfig(reader_beams=64, pingparser_messages=8, parser_repeats=1, reader_repeats=1,
                        memory_multiples=(1, 2, 3), window_points=100)
    res = run_bench(1, None, small)
    _check_measured(res)
    rows = _rows(res)
    tried = str((tmp_path / "shared" / "data").resolve())
    for prefix in REAL_ROWS:
        r = _one(rows, prefix)
        assert r["skipped"] == f"{tried} absent" and r["met"] is None and r["median_ms"] is None
    table = to_table(res)
    assert table.count("skipped: ") == 5 and table.count("absent") == 5
    # without the samples the memory rows fall back to the samples' known lengths
    assert rows["stream_memory_seanet_3x_vs_2x"]["info"]["beams_3x"] == 3 * 468
    assert sum(1 for r in rows.values() if r["skipped"] is None) == len(rows) - 5


def test_bench_data_folder_without_samples_names_each_file(tmp_path):
    found, absent = bench_msis.find_samples(tmp_path)        # a folder, but no samples in it
    assert found == {}
    assert absent == {fmt: f"{tmp_path.resolve().joinpath(*parts)} absent" for fmt, parts in REAL_SAMPLES.items()}
    # DIR/real is used when it exists, and a sample found there is returned
    (tmp_path / "real" / "ping360").mkdir(parents=True)
    (tmp_path / "real" / "ping360" / REAL_SAMPLES["ping360"][1]).write_bytes(b"")
    found, absent = bench_msis.find_samples(tmp_path)
    assert list(found) == ["ping360"] and found["ping360"].parent == (tmp_path / "real" / "ping360").resolve()
    assert absent == {"seanet": f"{(tmp_path / 'real').resolve().joinpath(*REAL_SAMPLES['seanet'])} absent"}


def test_bench_explicit_missing_data_is_an_input_error(tmp_path, capsys):
    with pytest.raises(InputError, match="no such folder"):
        run_bench(1, tmp_path / "nope", TINY)
    assert capsys.readouterr().out == ""                     # refused before any row ran


def test_cli_bench_missing_data_one_line_exit_2(tmp_path):
    exe = Path(sys.executable).with_name("sonarkit")
    if not exe.exists():
        pytest.skip(f"console script {exe} not installed")
    p = subprocess.run([str(exe), "bench", "msis", "--json", "--data", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sonarkit: error: ") and "nope" in lines[0]


def _tiny_v4log(path: Path, n: int = 7) -> list[Beam]:
    rng = np.random.default_rng(5)
    st = SensorSettings(instrument="t", range_m=10.0, n_bins=50, gain=0.5, step_deg=1.8)
    beams = [Beam(bearing=math.radians(i * 1.8 - 20), intensities=rng.integers(0, 255, 50, dtype=np.uint8),
                  ranges=bin_ranges(50, 10.0), time=1.6e9 + i * 0.1, settings=st) for i in range(n)]
    write_beams(path, beams, format="seanet")
    return beams


@pytest.mark.parametrize("fmt", ["seanet", "ping360"])
def test_repeat_records_repeats_every_beam_and_nothing_else(tmp_path, fmt):
    src = tmp_path / f"src.{fmt}"
    if fmt == "seanet":
        _tiny_v4log(src)
    else:
        bench_msis._make_recording("ping360", 7, 120, src)
    once = list(read_beams(src, format=fmt))
    dst = tmp_path / f"x3.{fmt}"
    repeat_records(fmt, src, 3, dst)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # no truncation or garbage warning
        thrice = list(read_beams(dst, format=fmt))
    assert len(once) == 7 and len(thrice) == 21
    for k, b in enumerate(thrice):
        a = once[k % 7]
        assert b.bearing == a.bearing and np.array_equal(b.intensities, a.intensities)
    if fmt == "seanet":
        from sonarkit.io.seanet import _HEADER

        h0, h3 = _HEADER.unpack_from(src.read_bytes()), _HEADER.unpack_from(dst.read_bytes())
        grow = dst.stat().st_size - src.stat().st_size
        assert h3[4] == 3 * h0[4]                            # record count
        assert h3[5:9] == tuple(o + grow for o in h0[5:9])   # sections after the records moved
        assert dst.read_bytes()[-(src.stat().st_size - h0[5]):] == src.read_bytes()[h0[5]:]


def test_skipped_row_in_table_and_judge():
    r = BenchResult("x", target_ms=1.0, skipped="/somewhere absent").judge()
    assert r.met is None
    assert "skipped: /somewhere absent" in to_table([r, BenchResult("y", median_ms=0.5, target_ms=1.0).judge()])
    assert json.loads(to_json([r]))["benchmarks"][0]["skipped"] == "/somewhere absent"


# ------------------------------------------------------------------------------------------------
# SONARKIT_REQUIRE_DATA: "sample data absent" skips fail (tests/conftest.py), other skips stay skips

_INNER = '''
import pytest
from conftest import real_file

MISSING = "/nowhere/../shared/data/real/x.bin"

@pytest.fixture
def sample():
    pytest.skip(f"real sample not available at {MISSING}")

def test_fixture_skip(sample):
    pass

def test_body_skip():
    pytest.skip(f"decoded text sample not available at {MISSING}")

def test_helper():
    real_file("no-such-folder", "x.bin")

def test_unrelated_skip():
    pytest.skip("needs a GPU")

def test_passes():
    assert True
'''


def _inner_run(tmp_path: Path, require: str | None) -> dict[str, str]:
    d = tmp_path / ("strict" if require else "lenient")
    d.mkdir()
    shutil.copy(Path(__file__).with_name("conftest.py"), d / "conftest.py")
    (d / "test_inner.py").write_text(_INNER)
    env = {k: v for k, v in os.environ.items() if k != REQUIRE_ENV}
    if require is not None:
        env[REQUIRE_ENV] = require
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "test_inner.py"],
                       cwd=d, env=env, capture_output=True, text=True, timeout=120)
    out = {}
    for line in p.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] in ("PASSED", "FAILED", "ERROR", "SKIPPED"):
            name = parts[1] if parts[0] != "SKIPPED" else parts[2]
            out[name.split("::")[-1].rstrip(":")] = parts[0]
    out["returncode"] = str(p.returncode)
    return out


def test_require_data_turns_data_skips_into_failures(tmp_path):
    lenient = _inner_run(tmp_path, None)
    assert lenient["returncode"] == "0"
    assert lenient["test_passes"] == "PASSED"
    assert list(lenient.values()).count("SKIPPED") == 4       # every skip is a skip without the variable
    strict = _inner_run(tmp_path, "1")
    assert strict["returncode"] == "1"
    assert strict["test_fixture_skip"] == "ERROR"             # skipped in setup: reported as an error
    assert strict["test_body_skip"] == "FAILED" and strict["test_helper"] == "FAILED"
    assert strict["test_passes"] == "PASSED"
    assert list(strict.values()).count("SKIPPED") == 1        # the unrelated skip stays a skip


def test_require_data_zero_means_off(tmp_path):
    assert _inner_run(tmp_path, "0")["returncode"] == "0"


def test_bench_fls_reports_the_modem_frames_apart():
    # a few frames and the shipped model (no training): the modem row counts exactly the frames
    # the chain finds modem noise in, and the reference row's ratio is the frame time over it
    from sonarkit.eval.bench_fls import run_bench
    from sonarkit.fls.model import default_model
    from sonarkit.fls.pipeline import classify_frame
    from sonarkit.sim.fls import simulate_set

    model = default_model()
    rows = {r.name: r for r in run_bench(repeats=1, n_frames=6, seed=3, model=model)}
    assert set(rows) == {"fls_classify_frame", "fls_classify_modem_frame", "fls_reference_smooth_5x5"}
    frames, _ = simulate_set(6, seed=3, modem_rate=0.3, pulse_rate=0.3, exact_rates=True)
    n_modem = sum(classify_frame(f, model).modem for f in frames)
    assert n_modem > 0 and rows["fls_classify_modem_frame"].info["frames"] == n_modem
    assert rows["fls_classify_modem_frame"].median_ms > 0 and rows["fls_classify_modem_frame"].met is None
    ref = rows["fls_reference_smooth_5x5"]
    assert ref.ratio == pytest.approx(rows["fls_classify_frame"].median_ms / ref.median_ms)
