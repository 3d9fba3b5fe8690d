"""``sonarkit sim echo``, ``sonarkit echo depth`` and ``sonarkit echo map``; the traces format."""

import csv
import json

import numpy as np
import pytest

from clihelp import one_line_error, run
from conftest import real_file
from sonarkit.core.traces import EchoTraces
from sonarkit.echo.track import ringdown_end
from sonarkit.io.traces_npz import read_traces, write_traces


@pytest.fixture(scope="module")
def transect(tmp_path_factory):
    from sonarkit.cli import main

    out = tmp_path_factory.mktemp("sim") / "s"
    with pytest.raises(SystemExit) as e:
        main(["sim", "echo", "--out", str(out), "--mode", "vertical", "--seed", "3"])
    assert e.value.code == 0
    return out


def test_depth_on_the_simulated_transect_is_within_5_cm(transect, tmp_path, capsys):
    code, out, err = run(["echo", "depth", str(transect / "transect.npz"), "--out", str(tmp_path / "d"),
                          "--filters", "nn,mr,er"], capsys)
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "d" / "depth.csv")))
    assert list(rows[0]) == ["ping", "time_s", "depth_m", "confidence", "unit_depth_m"]
    truth = json.loads((transect / "truth.json").read_text())
    d = np.array([float(r["depth_m"]) if r["depth_m"] else np.nan for r in rows])
    t = np.array([np.nan if v is None else v for v in truth["depth_m"]], float)
    ok = np.isfinite(d) & np.isfinite(t)
    assert ok.sum() >= 0.9 * np.isfinite(t).sum()
    assert np.median(np.abs(d[ok] - t[ok])) <= 0.05
    assert (tmp_path / "d" / "echogram.png").stat().st_size > 1000


def test_depth_of_the_transect_as_a_lowrance_sl3_log(transect, tmp_path, capsys):
    """The simulated transect written as a Lowrance SL3 log (its primary channel): the command
    tells the format from the suffix and finds the same bed, within 5 cm of the truth (below the
    transducer: an SL3 log carries no transducer depth, 6 cm in the simulation)."""
    import dataclasses

    from sonarkit.io.lowrance import write_lowrance

    tr = read_traces(transect / "transect.npz")
    tr = dataclasses.replace(tr, channel="primary", samples=np.clip(tr.samples, 0, 255).astype(np.uint8))
    log = tmp_path / "transect.sl3"
    write_lowrance(log, [tr], fmt=3)
    code, out, err = run(["echo", "depth", str(log), "--out", str(tmp_path / "d"), "--filters", "nn,mr,er"], capsys)
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "d" / "depth.csv")))
    truth = json.loads((transect / "truth.json").read_text())
    d = np.array([float(r["depth_m"]) if r["depth_m"] else np.nan for r in rows])
    t = np.array([np.nan if v is None else v for v in truth["depth_m"]], float) - tr.transducer_depth_m
    ok = np.isfinite(d) & np.isfinite(t)
    assert tr.transducer_depth_m > 0.05 and len(rows) == tr.n_pings and ok.sum() >= 0.9 * np.isfinite(t).sum()
    assert np.median(np.abs(d[ok] - t[ok])) <= 0.05


def test_a_channel_of_zeros_is_said(transect, tmp_path, capsys):
    """A channel that holds no echo (the DownScan of real SL3 logs: zeros) is said, not left as
    "found 0 %"; the log's other channel still gives its bed."""
    import dataclasses

    from sonarkit.io.lowrance import write_lowrance

    tr = read_traces(transect / "transect.npz")
    prim = dataclasses.replace(tr, channel="primary", samples=np.clip(tr.samples, 0, 255).astype(np.uint8))
    down = dataclasses.replace(prim, channel="downscan", samples=np.zeros_like(prim.samples))
    log = tmp_path / "two.sl3"
    write_lowrance(log, [prim, down], fmt=3)
    code, out, err = run(["echo", "depth", str(log), "--channel", "downscan", "--out", str(tmp_path / "d")], capsys)
    assert code == 0 and "channel downscan holds almost no echo (0.00 %" in err
    code, out, err = run(["echo", "depth", str(log), "--out", str(tmp_path / "p")], capsys)
    assert code == 0 and "no echo" not in err and "(primary)" in out


def test_map_writes_the_ply_grid_and_sediment(transect, tmp_path, capsys):
    code, out, err = run(["echo", "map", str(transect / "transect.npz"), "--out", str(tmp_path / "m")], capsys)
    assert code == 0, err
    ply = (tmp_path / "m" / "map.ply").read_text().splitlines()
    assert ply[0] == "ply"
    n = int(next(line.split()[-1] for line in ply if line.startswith("element vertex")))
    assert n > 10
    for f in ("depth_grid.png", "sediment.png"):
        assert (tmp_path / "m" / f).stat().st_size > 1000
    assert "eq. 2" in out


def test_traces_round_trip_and_bad_files(tmp_path):
    tr = EchoTraces(np.arange(12, dtype=np.uint8).reshape(3, 4), [4, 3, 2], 0.01, None, [0.0, 0.1, 0.2], [1.0, np.nan, 1.2],
                    None, None, channel="c", extra={"mode": "vertical"})
    write_traces(tmp_path / "t.npz", tr)
    back = read_traces(tmp_path / "t.npz")
    assert np.array_equal(back.samples, tr.samples) and back.n_samples.tolist() == [4, 3, 2]
    assert back.channel == "c" and back.extra["mode"] == "vertical" and np.isnan(back.unit_depth_m[1])
    (tmp_path / "x.npz").write_bytes(b"not a zip")
    from sonarkit.core.errors import InputError

    with pytest.raises(InputError, match="x.npz"):
        read_traces(tmp_path / "x.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="marker"):
        read_traces(tmp_path / "other.npz")


def test_a_cut_short_traces_file_gives_its_whole_pings_and_one_warning(transect, tmp_path, capsys):
    """The per-ping fields are written before the samples: a file cut short (30 bytes were enough
    to refuse it: 'not an .npz archive') keeps its whole pings, and echo depth runs on them."""
    from sonarkit.core.errors import FormatError, TruncatedDataWarning

    full = read_traces(transect / "transect.npz")
    data = (transect / "transect.npz").read_bytes()
    row = full.samples.shape[1] * full.samples.dtype.itemsize
    for cut in (30, len(data) // 2):
        p = tmp_path / f"cut{cut}.npz"
        p.write_bytes(data[:len(data) - cut])
        with pytest.warns(TruncatedDataWarning, match=rf"cut{cut}\.npz: file ends (inside|after) the samples") as rec:
            tr = read_traces(p)
        assert len(rec) == 1
        k = tr.n_pings
        assert (k == full.n_pings) if cut == 30 else (0 < k < full.n_pings and k >= (len(data) - cut) // row - 2)
        np.testing.assert_array_equal(tr.samples, full.samples[:k])
        np.testing.assert_array_equal(tr.sample_m, full.sample_m[:k])
        assert tr.channel == full.channel
    code, _, err = run(["echo", "depth", str(tmp_path / "cut30.npz"), "--out", str(tmp_path / "d")], capsys)
    assert code == 0 and err.count("warning") == 1, err
    early = tmp_path / "early.npz"
    early.write_bytes(data[:200])
    with pytest.raises(FormatError, match="early.npz"):
        read_traces(early)


def test_a_cut_short_traces_file_of_the_old_member_order_is_refused_not_read_with_defaults(transect, tmp_path):
    """Before 2026-12-25 the samples came before the per-ping fields: such a file cut after its
    first fields had been read with the rest as defaults (every range start 0, every position
    NaN: depths off by the range start), with only the cut-short warning."""
    import io as _io
    import json

    from sonarkit.core.errors import FormatError
    from sonarkit.io.traces_npz import MAGIC, _VEC

    full = read_traces(transect / "transect.npz")
    arrays = {"format": np.array(MAGIC), "meta": np.array(json.dumps({"channel": full.channel})),
              "samples": full.samples}
    arrays.update({k: np.asarray(getattr(full, k)) for k in _VEC})
    buf = _io.BytesIO()
    np.savez(buf, **arrays)                                          # the old order: samples first
    data = buf.getvalue()
    cut = data.index(b"range_start_m.npy") - 30                      # inside its local header
    p = tmp_path / "old.npz"
    p.write_bytes(data[:cut])
    with pytest.raises(FormatError, match=r"old\.npz: a truncated sonarkit traces file written before 2026-12-25"):
        read_traces(p)


def test_fuzz_traces_reader(transect, tmp_path):
    """Seeded mutations of a simulated traces file: traces, at most one warning, or our one-line
    error -- never another exception."""
    import warnings

    from conftest import fuzz_case
    from sonarkit.core.errors import InputError

    blob = (transect / "transect.npz").read_bytes()
    p = tmp_path / "m.npz"
    outcomes = {"read": 0, "error": 0}
    for i in range(150):
        rng = np.random.default_rng([9900, i])
        p.write_bytes(fuzz_case(blob, rng, 600))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                tr = read_traces(p)
                assert tr.samples.ndim == 2 and tr.n_samples.shape == (tr.n_pings,)
                outcomes["read"] += 1
            except InputError as exc:
                assert "\n" not in str(exc) and "m.npz" in str(exc)
                outcomes["error"] += 1
        assert len(caught) <= 1, [str(w.message) for w in caught]
    assert outcomes["read"] > 0 and outcomes["error"] > 0, outcomes


def test_ringdown_end_finds_a_synthetic_ring_down():
    P, n, dr = 50, 400, 0.01
    rng = np.random.default_rng(0)
    r = (np.arange(n) + 0.5) * dr
    base = 40 + 200 * np.exp(-r / 0.15)                     # rings down over ~0.3 m
    S = base[None, :] + rng.normal(0, 2, (P, n))
    for i in range(P):                                     # a bed that moves from ping to ping
        S[i, 150 + 4 * i: 155 + 4 * i] += 150
    tr = EchoTraces(S, None, dr, None, np.arange(P), None, None, None)
    end = ringdown_end(tr)
    # level 40 + 0.25 * 200 = 90 is reached where 200 exp(-r / 0.15) = 50: r = 0.15 ln 4 = 0.208 m
    assert 0.19 <= end <= 0.24


@pytest.mark.parametrize("args,says", [
    (["echo", "depth", "/nonexistent.sl2", "--out", "OUT"], "no such file"),
    (["echo", "depth", "TEXT", "--out", "OUT"], "format"),
    (["echo", "depth", "SIM", "--out", "OUT", "--filters", "nn,zz"], "--filters"),
    (["echo", "depth", "SIM", "--out", "OUT", "--filters", " , "], "give at least one"),
    (["echo", "map", "SIM", "--out", "OUT", "--cell", "0"], "--cell"),
    (["sim", "echo", "--out", "OUT", "--mode", "sideways"], "--mode"),
])
def test_bad_input_is_one_line(transect, tmp_path, capsys, args, says):
    (tmp_path / "t.txt").write_text("hello")
    args = [a.replace("OUT", str(tmp_path / "o")).replace("TEXT", str(tmp_path / "t.txt"))
            .replace("SIM", str(transect / "transect.npz")) for a in args]
    code, out, err = run(args, capsys)
    assert one_line_error(code, err) and says in err, err
    assert not (tmp_path / "o").exists()


def test_depth_on_the_humminbird_sample_stays_on_the_first_echo(tmp_path, capsys):
    dat = real_file("humminbird", "test.DAT")
    code, out, err = run(["echo", "depth", str(dat), "--out", str(tmp_path / "h")], capsys)
    assert code == 0, err
    rows = list(csv.DictReader(open(tmp_path / "h" / "depth.csv")))
    assert len(rows) == 1727
    d = np.array([float(r["depth_m"]) if r["depth_m"] else np.nan for r in rows])
    u = np.array([float(r["unit_depth_m"]) if r["unit_depth_m"] else np.nan for r in rows])
    # pings 1200-1700: the unit jumps onto the double echo; ours must not
    sl = slice(1200, 1700)
    assert np.nansum(u[sl] > 1.6 * d[sl]) > 100          # the unit does lock on the double
    med = np.nanmedian(d[sl])
    assert np.nansum(d[sl] > 1.6 * med) == 0             # ours never does
    # where the unit is self-consistent (first 1150 pings, within 0.3 m of its running median)
    from scipy.ndimage import median_filter

    um = median_filter(np.nan_to_num(u), 11)
    sc = (np.abs(u - um) < 0.3) & (np.arange(len(u)) < 1150) & np.isfinite(d)
    assert sc.sum() > 800
    assert np.median(np.abs(d[sc] - u[sc])) <= 0.10


def test_er_on_a_tracked_recording_says_it_changes_nothing(tmp_path, capsys):
    """The tracker's own gate is the expected-range test: --filters nn,mr,er gives nn,mr's depths
    on a tracked recording (a simulated ping series), and one warning says so."""
    code, _, err = run(["sim", "echo", "--out", str(tmp_path / "p"), "--mode", "profile", "--seed", "2"], capsys)
    assert code == 0, err
    depths = {}
    for fs in ("nn,mr", "nn,mr,er", "nn,nn,mr"):
        code, out, err = run(["echo", "depth", str(tmp_path / "p" / "transect.npz"), "--out", str(tmp_path / fs),
                              "--filters", fs], capsys)
        assert code == 0, err
        assert ("changes nothing" in err) == ("er" in fs.split(",")), err
        depths[fs] = (tmp_path / fs / "depth.csv").read_text()
    assert depths["nn,mr"] == depths["nn,mr,er"] == depths["nn,nn,mr"]


def test_map_of_a_tiny_cell_keeps_its_sparse_map_and_draws_a_bounded_grid(transect, tmp_path, capsys):
    """A 0.1 mm cell: the sparse map holds every bed point in its own cell, the depth grid PNG is
    drawn at a coarser resolution (it had asked for hundreds of GB), no traceback."""
    from sonarkit.mapping.occupancy import MAX_GRID_CELLS, OccupancyParams, SparseOccupancy

    code, out, err = run(["echo", "map", str(transect / "transect.npz"), "--out", str(tmp_path / "m"),
                          "--cell", "0.0001"], capsys)
    assert code == 0, err
    assert (tmp_path / "m" / "depth_grid.png").stat().st_size > 1000
    occ = SparseOccupancy(OccupancyParams(cell_m=0.0001))
    occ.insert(np.array([[0.0, 0.0, 1.0], [30.0, 20.0, 2.0]]))
    with pytest.raises(ValueError, match="coarser resolution"):
        occ.depth_grid()
    res = occ.grid_resolution_for()
    g, _, _ = occ.depth_grid(res)
    assert g.size <= MAX_GRID_CELLS and res < 2 * (30.0 * 20.0 / MAX_GRID_CELLS) ** 0.5 * 1.25


def test_map_of_a_cell_too_fine_for_its_extent_is_one_line(transect, tmp_path, capsys):
    """A cell index must fit the sparse map's keys (2^20 cells each way): a micrometre cell over a
    transect of tens of metres had ended in a traceback after the tracking."""
    code, _, err = run(["echo", "map", str(transect / "transect.npz"), "--out", str(tmp_path / "m"),
                        "--cell", "1e-6"], capsys)
    assert one_line_error(code, err) and "too fine for this map" in err and "--cell" in err
    assert not (tmp_path / "m").exists()


def test_map_cell_check_holds_with_unknown_positions_and_its_suggestion_is_fine_enough(transect, tmp_path, capsys):
    """A ping without a position (NaN) had made the map's reach NaN, so the cell check passed and
    the sparse map's key packing raised a traceback; and the suggested cell, rounded to two digits,
    could itself be too fine. Positions over 216 m with the first one unknown: one line, then the
    suggested cell maps."""
    import dataclasses
    import re

    from sonarkit.io.traces_npz import read_traces, write_traces

    tr = read_traces(transect / "transect.npz")
    x = np.linspace(0.0, 216.0, tr.n_pings)
    x[0] = np.nan
    tr = dataclasses.replace(tr, x=x, y=np.zeros(tr.n_pings))
    write_traces(tmp_path / "far.npz", tr)
    code, _, err = run(["echo", "map", str(tmp_path / "far.npz"), "--out", str(tmp_path / "m"), "--cell", "1e-6"],
                       capsys)
    assert one_line_error(code, err) and "too fine for this map" in err, err
    assert not (tmp_path / "m").exists()
    least = re.search(r"--cell (\S+) or more", err).group(1)
    code, _, err = run(["echo", "map", str(tmp_path / "far.npz"), "--out", str(tmp_path / "m2"), "--cell", least],
                       capsys)
    assert code == 0, err


def test_grid_resolution_ends_for_any_cell_budget():
    from sonarkit.mapping.occupancy import OccupancyParams, SparseOccupancy

    occ = SparseOccupancy(OccupancyParams(cell_m=0.01))
    occ.insert(np.array([[0.0, 0.0, 1.0], [5.0, 3.0, 2.0]]))
    for cells in (0, 1, 3, 100):
        res = occ.grid_resolution_for(cells)
        g, _, _ = occ.depth_grid(res)
        assert res >= 0.01 and g.size <= max(cells, 16)
