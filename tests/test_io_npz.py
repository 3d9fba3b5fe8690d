import math
import os
from pathlib import Path

import numpy as np
import pytest

from sonarkit.core import Beam, SensorSettings, bin_ranges
from sonarkit.core.errors import FormatError, InputError, TruncatedDataWarning
from sonarkit.io.base import detect_format, read_beams, write_beams


def make_beams(n=30, n_bins=50, pose=True):
    rng = np.random.default_rng(0)
    st = SensorSettings(instrument="test", range_m=5.0, n_bins=n_bins, gain=0.4, step_deg=1.8, extra={"k": 1})
    r = bin_ranges(n_bins, 5.0)
    return [Beam(bearing=math.radians(i * 1.8 - 90), intensities=rng.integers(0, 255, n_bins, dtype=np.uint8),
                 ranges=r, time=10 + 0.1 * i, pose=np.array([i, 2, 0, 0, 0, 0.1]) if pose else None,
                 settings=st, instrument_bearing_deg=(i * 1.8 + 90) % 360) for i in range(n)]


def test_npz_round_trip(tmp_path):
    beams = make_beams()
    p = tmp_path / "a.npz"
    write_beams(p, beams)
    assert detect_format(p) == "npz"
    back = list(read_beams(p))
    assert len(back) == len(beams)
    for a, b in zip(beams, back):
        assert b.bearing == a.bearing and b.time == a.time
        np.testing.assert_array_equal(b.intensities, a.intensities)
        np.testing.assert_allclose(b.ranges, a.ranges)
        np.testing.assert_allclose(b.pose, a.pose)
        assert b.instrument_bearing_deg == pytest.approx(a.instrument_bearing_deg)
        assert b.settings.gain == 0.4 and b.settings.range_m == 5.0 and b.settings.extra == {"k": 1}


def test_npz_ragged_bins_and_no_poses(tmp_path):
    beams = make_beams(4, 50, pose=False) + make_beams(3, 20, pose=False)
    p = tmp_path / "b.npz"
    write_beams(p, beams)
    back = list(read_beams(p))
    assert [b.n_bins for b in back] == [50] * 4 + [20] * 3
    assert all(b.pose is None for b in back)


def test_npz_is_lazy(tmp_path):
    """The intensities are memory-mapped, not read when the file is opened: bytes changed in
    the file after the first beam show in later beams (an eager reader returns the old ones)."""
    beams = make_beams(20)
    p = tmp_path / "c.npz"
    write_beams(p, beams)
    it = read_beams(p)
    first = next(it)
    assert first.time == 10.0
    np.testing.assert_array_equal(first.intensities, beams[0].intensities)
    data = p.read_bytes()
    row = beams[15].intensities.tobytes()
    at = data.index(row)
    assert data.count(row) == 1
    with open(p, "r+b") as fh:
        fh.seek(at)
        fh.write(bytes(range(50)))
    with pytest.warns(TruncatedDataWarning, match="fails its CRC"):     # the file changed under the reader
        rest = list(it)
    assert len(rest) == 19
    np.testing.assert_array_equal(rest[14].intensities, np.arange(50))
    np.testing.assert_array_equal(rest[13].intensities, beams[14].intensities)


def _one_line_error(path, **kw):
    with pytest.raises(InputError) as exc:
        list(read_beams(path, format="npz", **kw))
    msg = str(exc.value)
    assert str(path) in msg and "\n" not in msg
    return msg


def test_truncated_file_gives_its_complete_rows_and_one_warning(tmp_path):
    beams = make_beams(30)
    p = tmp_path / "t.npz"
    write_beams(p, beams)
    data = p.read_bytes()
    row0 = data.index(beams[0].intensities.tobytes())
    for keep_rows, extra in ((0, 0), (7, 0), (7, 23), (29, 49)):
        cut = row0 + keep_rows * 50 + extra
        q = tmp_path / f"cut{cut}.npz"
        q.write_bytes(data[:cut])
        with pytest.warns(TruncatedDataWarning) as rec:
            got = list(read_beams(q, format="npz"))
        assert len(rec) == 1
        msg = str(rec[0].message)
        assert msg.startswith(f"{q}: file ends inside member intensities.npy (row {keep_rows} of 30) "
                              f"at byte {cut}; {keep_rows} beams were read before it")
        assert len(got) == keep_rows
        for a, b in zip(beams, got):
            np.testing.assert_array_equal(a.intensities, b.intensities)
            assert a.time == b.time
    # cut inside the small members written before the intensities: a one-line error
    q = tmp_path / "early.npz"
    q.write_bytes(data[:row0 // 2])
    assert "no beam is readable" in _one_line_error(q)


def test_a_flipped_intensity_byte_fails_the_crc_with_one_warning(tmp_path):
    """The zip's CRC of the memory-mapped intensities is checked as the rows are read: a damaged
    byte gives every beam (the damaged one as stored) and one warning; a clean file none."""
    import warnings

    beams = make_beams(30)
    p = tmp_path / "c.npz"
    write_beams(p, beams)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(read_beams(p))) == 30
    data = bytearray(p.read_bytes())
    k = data.index(beams[12].intensities.tobytes()) + 7
    data[k] ^= 0x40
    q = tmp_path / "flip.npz"
    q.write_bytes(bytes(data))
    with pytest.warns(TruncatedDataWarning) as rec:
        got = list(read_beams(q))
    assert len(rec) == 1 and "fails its CRC" in str(rec[0].message) and "all 30 beams were returned" in str(rec[0].message)
    assert len(got) == 30 and got[12].intensities[7] == beams[12].intensities[7] ^ 0x40
    assert all(np.array_equal(a.intensities, b.intensities) for i, (a, b) in enumerate(zip(beams, got)) if i != 12)


def test_huge_header_shape_is_refused_before_any_allocation(tmp_path):
    import tracemalloc

    p = tmp_path / "h.npz"
    write_beams(p, make_beams(30))
    data = bytearray(p.read_bytes())
    for member in (b"intensities.npy", b"bearings.npy"):
        q = tmp_path / f"huge-{member.decode()}.npz"
        i = data.index(b"'shape': (30,", data.index(member))
        new = data[:i] + b"'shape': (4000000000," + data[i + 13:]
        j = new.index(b"\n", i)                  # keep the header length: eat padding spaces
        new = new[:j - 8] + new[j:]
        assert len(new) == len(data)
        q.write_bytes(bytes(new))
        tracemalloc.start()
        try:
            msg = _one_line_error(q)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 4 * len(data) + (1 << 20), peak
        assert member.decode() in msg


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero here")
def test_devices_and_pipes_are_refused(tmp_path):
    assert "not a regular file" in _one_line_error(Path("/dev/zero"))
    fifo = tmp_path / "fifo.npz"
    os.mkfifo(fifo)
    assert "not a regular file" in _one_line_error(fifo)       # refused before it is opened
    with pytest.raises(InputError, match="is a directory"):
        list(read_beams(tmp_path, format="npz"))


def test_corrupt_members_are_our_errors(tmp_path):
    beams = make_beams(10)
    p = tmp_path / "c.npz"
    write_beams(p, beams)
    data = p.read_bytes()
    # a flipped byte inside the bearings: the member's CRC tells
    i = data.index(b"bearings.npy") + 200
    q = tmp_path / "crc.npz"
    q.write_bytes(data[:i] + bytes([data[i] ^ 0x40]) + data[i + 1:])
    assert "CRC" in _one_line_error(q)
    # settings that are not JSON (the CRC recomputed, as a careless tool would write it)
    import io
    import zipfile
    z = zipfile.ZipFile(io.BytesIO(data))
    for name, payload, problem in (
            ("settings.npy", np.array("{not json"), "not valid JSON"),
            ("settings.npy", np.array('{"range_m": "far"}'), "range_m"),
            ("n_bins.npy", np.full(10, 10 ** 6, np.int32), "n_bins"),
            ("bearings.npy", np.zeros(4), "disagree"),
            ("bin_length.npy", np.full(10, np.nan), "bin_length"),
            ("version.npy", np.array(7), "version")):
        out = io.BytesIO()
        with zipfile.ZipFile(out, "w") as w:
            for info in z.infolist():
                if info.filename == name:
                    buf = io.BytesIO()
                    np.lib.format.write_array(buf, payload)
                    w.writestr(name, buf.getvalue())
                else:
                    w.writestr(info.filename, z.read(info.filename))
        q = tmp_path / f"bad-{name}.npz"
        q.write_bytes(out.getvalue())
        assert problem in _one_line_error(q)
    # pickled objects are never loaded
    q = tmp_path / "obj.npz"
    arrays = dict(np.load(p))
    arrays["bearings"] = np.array([object()] * 10, dtype=object)
    np.savez(q, **arrays)
    assert "bearings.npy" in _one_line_error(q)


def test_compressed_members_are_read_whole(tmp_path):
    beams = make_beams(12)
    p = tmp_path / "a.npz"
    write_beams(p, beams)
    q = tmp_path / "z.npz"
    np.savez_compressed(q, **dict(np.load(p)))
    got = list(read_beams(q))
    assert len(got) == 12
    for a, b in zip(beams, got):
        np.testing.assert_array_equal(a.intensities, b.intensities)


def test_bad_files(tmp_path):
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        list(read_beams(empty))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(FormatError, match="junk.npz"):
        list(read_beams(junk, format="npz"))
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(FormatError, match="not a sonarkit"):
        list(read_beams(other))
    with pytest.raises(InputError, match="no such file"):
        read_beams(tmp_path / "missing.npz")
    # a failed write leaves nothing half-written
    with pytest.raises(ValueError):
        write_beams(tmp_path / "none.npz", [])
    assert not any(tmp_path.glob("none.npz*")) and not any(tmp_path.glob(".none.npz*"))
