"""``sonarkit convert``: an OUT that cannot be written is one line and exit 2, and nothing is
left behind; an existing folder, device or FIFO is never replaced."""

import os

import pytest

from sonarkit.core.errors import InputError
from sonarkit.io.base import atomic_write, read_beams, write_beams
from test_cli import run, tank_beams


@pytest.fixture
def rec(tmp_path):
    p = tmp_path / "tank.npz"
    write_beams(p, tank_beams(1))
    return p


def one_error_line(err, name):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"sonarkit: error: {name}: "), err
    assert "Traceback" not in err


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".part"))


def test_out_an_existing_directory_is_refused(rec, tmp_path, capsys):
    out = tmp_path / "dir.npz"
    out.mkdir()
    code, _, err = run(["convert", str(rec), str(out)], capsys)
    assert code == 2
    one_error_line(err, out)
    assert "not a regular file" in err
    assert out.is_dir() and list(out.iterdir()) == [] and leftovers(tmp_path) == []


def test_out_a_fifo_is_refused_not_replaced(rec, tmp_path, capsys):
    out = tmp_path / "pipe"
    os.mkfifo(out)
    code, _, err = run(["convert", str(rec), str(out), "--to", "ping360"], capsys)
    assert code == 2
    one_error_line(err, out)
    assert "not a regular file" in err
    import stat

    assert stat.S_ISFIFO(os.lstat(out).st_mode)           # still the FIFO
    assert leftovers(tmp_path) == []


def test_missing_parent_folders_are_made(rec, tmp_path, capsys):
    out = tmp_path / "a" / "b" / "t.V4LOG"
    code, _, err = run(["convert", str(rec), str(out)], capsys)
    assert code == 0, err
    assert len(list(read_beams(out))) == 400


def test_parent_that_cannot_be_made_is_one_line(rec, tmp_path, capsys):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere" / "deeper")   # exists() is False
    out = tmp_path / "dangling" / "t.npz"
    code, _, err = run(["convert", str(rec), str(out)], capsys)
    assert code == 2
    one_error_line(err, out)
    assert not (tmp_path / "nowhere").exists()


def test_parent_that_is_a_file_is_one_line(rec, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    code, _, err = run(["convert", str(rec), str(tmp_path / "afile" / "t.npz")], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_write_failure_is_an_input_error_and_leaves_nothing(rec, tmp_path, capsys, monkeypatch):
    """An OSError while writing (a full disk, say) names OUT; the temporary file and the folders
    made for it are removed."""
    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    out = tmp_path / "new" / "t.npz"
    code, _, err = run(["convert", str(rec), str(out)], capsys)
    assert code == 2
    one_error_line(err, out)
    assert "No space left on device" in err
    assert not (tmp_path / "new").exists()


def test_atomic_write_refuses_non_regular_files_and_wraps_os_errors(tmp_path):
    os.mkfifo(tmp_path / "p")
    with pytest.raises(InputError, match="not a regular file"):
        with atomic_write(tmp_path / "p") as fh:
            fh.write(b"x")
    with pytest.raises(InputError, match="cannot write"):
        with atomic_write(tmp_path / "f") as fh:
            raise OSError(5, "Input/output error")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p"]
    with atomic_write(tmp_path / "f") as fh:                # a regular file is replaced as before
        fh.write(b"ok")
    assert (tmp_path / "f").read_bytes() == b"ok"


def test_real_ping360_sweeps_converted_to_seanet_keep_their_sweeps(tmp_path, capsys):
    """The Ping360 sector sample holds one beam of 2 samples over 3 mm, which SeaNet's RangeScale
    (0.1 m steps) cannot store: it is left out with one warning, and the SeaNet copy, whose
    sector the writer does not know, still gives the recording's two sweeps as scans."""
    from conftest import real_file
    from sonarkit.msis.scans import assemble_scans

    src = real_file("ping360", "sector-201-251grad.ping360.bin")
    out = tmp_path / "sweeps.v4log"
    code, _, err = run(["convert", str(src), str(out), "--to", "seanet"], capsys)
    assert code == 0, err
    warn = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "1 of 100 beams left out" in warn[0] and "RangeScale" in warn[0]
    orig = list(read_beams(src))
    back = list(read_beams(out))
    assert len(back) == 99
    # the same two sweeps (the first without the left-out beam), at the same bearings
    so, sb = list(assemble_scans(orig)), list(assemble_scans(back))
    assert [s.n_beams for s in so] == [51, 49] and [s.n_beams for s in sb] == [50, 49]
    import numpy as np
    assert np.allclose(np.cos(so[1].bearings), np.cos(sb[1].bearings), atol=2e-3)


def _features(path):
    from sonarkit.msis.pipeline import MsisParams, process_scan
    from sonarkit.msis.scans import assemble_scans

    out = []
    for scan in assemble_scans(read_beams(path)):
        f = process_scan(scan, MsisParams())
        out.append(([(round(w.x0, 6), round(w.y0, 6), w.n_points) for w in f.walls],
                    [(round(c.x, 6), round(c.y, 6)) for c in f.corners]))
    return out


def test_a_converted_recording_gives_the_same_walls_and_corners(tmp_path, capsys):
    """The .npz stores each beam's bins as a start and a length, so a converted recording's
    ranges differ from the original's by a float rounding: the chain's results must not (a wall's
    end points fell in and out of its own segment by it, and the tolerances scaled by it)."""
    from conftest import real_file

    src = real_file("tritech", "90degree_scan_target_moving_in.V4LOG")
    out = tmp_path / "c.npz"
    code, _, err = run(["convert", str(src), str(out)], capsys)
    assert code == 0, err
    a, b = _features(src), _features(out)
    assert a == b and sum(len(w) for w, _ in a) >= 5


@pytest.mark.parametrize("n_bins, range_m, tank", [(600, 10.0, (8.0, 6.0, 3.0, 2.5)), (1200, 2.0, (2.6, 2.2, 1.1, 1.0)),
                                                  (397, 7.3, (8.0, 6.0, 3.0, 2.5))])
def test_a_converted_simulated_recording_gives_the_same_walls_and_corners(tmp_path, capsys, n_bins, range_m, tank):
    W, H, sx, sy = tank
    src = tmp_path / "t.V4LOG"
    write_beams(src, tank_beams(1, n_bins=n_bins, range_m=range_m, W=W, H=H, sx=sx, sy=sy), format="seanet")
    out = tmp_path / "c.npz"
    code, _, err = run(["convert", str(src), str(out)], capsys)
    assert code == 0, err
    a, b = _features(src), _features(out)
    assert a == b and sum(len(w) for w, _ in a) >= 1


def test_a_beam_recording_named_like_an_fls_capture_is_still_converted(tmp_path, capsys):
    """The FLS check looks at the content, never the name: Ping360 bytes in a .raw file convert."""
    src = tmp_path / "p.raw"
    write_beams(src, tank_beams(1), format="ping360")
    code, out, err = run(["convert", str(src), str(tmp_path / "o.npz")], capsys)
    assert code == 0, err
    assert len(list(read_beams(tmp_path / "o.npz"))) == len(tank_beams(1))
