"""The forward-looking sonar readers: Oculus captures, image files with sidecars, ROS bags, our
.npz, and the one entry point read_frames. Real samples skip when ../shared/data is absent."""

from __future__ import annotations

import json
import math
import shutil
import warnings

import numpy as np
import pytest

from conftest import read_all_quietly, real_file
from sonarkit.core.errors import FormatError, InputError, TruncatedDataWarning
from sonarkit.core.fls import FLSFrame, InputGeometry
from sonarkit.io.fls import FRAME_EXTENSIONS, detect, read_frames
from sonarkit.io.fls_image import (NoGeometryWarning, find_sidecar, parse_sidecar, read_image_frame,
                                   SHIPPED_SIDECARS)
from sonarkit.io.fls_npz import write_fls_npz
from sonarkit.io.oculus import read_oculus, write_oculus


def _frame(nb=24, nr=50, seed=0, dr=0.01):
    rng = np.random.default_rng(seed)
    polar = rng.integers(0, 250, size=(nb, nr)).astype(np.float32)
    bearings = np.deg2rad(np.linspace(-30, 30, nb))
    return FLSFrame(polar=polar, bearings=bearings, ranges=(np.arange(nr) + 0.5) * dr)


def _png(path, img):
    import cv2
    assert cv2.imwrite(str(path), img)
    return path


# ------------------------------------------------------------------------------------------------
# Oculus


def test_oculus_real_samples():
    one = list(read_oculus(real_file("oculus", "one_ping_8bit.raw")))
    three = list(read_oculus(real_file("oculus", "three_pings_8bit.raw")))
    assert len(one) == 1 and len(three) == 3
    f = three[0]
    assert f.polar.shape == (256, 703) and f.units == "m"
    assert np.rad2deg(f.bearings[[0, -1]]) == pytest.approx([-30, 30])
    assert f.range_max == pytest.approx(2.0, abs=0.01) and f.bin_length == pytest.approx(0.00284, abs=1e-5)
    assert [x.index for x in three] == [0, 1, 2] and [x.extra["ping_id"] for x in three] == [415323, 415324, 415325]
    assert f.extra["frequency_hz"] == pytest.approx(2.1e6, rel=0.01) and f.extra["gain_percent"] == 50
    assert f.geometry == InputGeometry("polar_range_rows", (703, 256), far_at_top=False, port_at_left=True)
    np.testing.assert_array_equal(one[0].polar, f.polar)
    assert f.source == "three_pings_8bit.raw"
    # the stored image: row = range line, column = beam
    raw = real_file("oculus", "one_ping_8bit.raw").read_bytes()
    img = np.frombuffer(raw, np.uint8, 703 * 256, 2048).reshape(703, 256)
    np.testing.assert_array_equal(one[0].polar.T, img)
    col, row = f.to_input_px(10, 20)
    assert (col, row) == (10.5, 20.5)


@pytest.mark.parametrize("version,bits,gain", [(1, 8, False), (1, 16, True), (2, 8, False), (2, 32, True)])
def test_oculus_round_trip(tmp_path, version, bits, gain):
    frames = [_frame(seed=i) for i in range(3)]
    p = tmp_path / "sim.oculus"
    write_oculus(p, frames, version=version, data_bits=bits, gain=gain, gap=b"junk SO bytes \x00" * 3)
    got = list(read_oculus(p))
    assert len(got) == 3
    for a, b in zip(frames, got):
        np.testing.assert_array_equal(a.polar, b.polar)
        np.testing.assert_allclose(b.bearings, a.bearings, atol=1e-4)
        np.testing.assert_allclose(b.ranges, a.ranges, atol=1e-9)
        assert b.extra["msg_version"] == version and b.extra["data_bits"] == bits
        assert ("row_gain" in b.extra) == gain
    if version == 2:
        assert got[1].time_s == 1.0


def test_oculus_garbage_between_and_before(tmp_path):
    frames = [_frame(seed=i) for i in range(2)]
    p = tmp_path / "a.raw"
    write_oculus(p, frames)
    blob = p.read_bytes()
    q = tmp_path / "b.raw"
    q.write_bytes(b"\x00garbage SO" * 20 + blob + b"SO\x01\x00status-like message" * 5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(read_oculus(q))) == 2


def _messages(raw: bytes) -> list:
    """The messages of a capture, cut at each SimplePingResult's messageSize."""
    out, off = [], 0
    while off < len(raw):
        n = int.from_bytes(raw[off + 10:off + 14], "little") + 16          # payloadSize + the header
        out.append(raw[off:off + n])
        off += n
    return out


@pytest.mark.parametrize("container,compress", [("log", False), ("log", True), ("sqlite", False), ("sqlite", True)])
def test_oculus_viewpoint_logs(tmp_path, container, compress):
    """ViewPoint's own .oculus logs: v1 record files and v2 SQLite databases. Before they were read,
    an SQLite log of 30 pings came out as 14 frames of garbage without a warning (a ping's image
    spans the database's overflow pages)."""
    frames = [_frame(nb=64, nr=900, seed=i) for i in range(12)]     # images over one 4 KiB page
    for i, f in enumerate(frames):
        f.time_s = 0.25 * i
    p = tmp_path / "log.oculus"
    write_oculus(p, frames, version=2, data_bits=16, container=container, compress=compress)
    head = p.read_bytes()[:16]
    assert head == b"SQLite format 3\x00" if container == "sqlite" else head[:4] == b"\x44\x33\x22\x11"
    got = read_all_quietly(read_frames, p)
    assert len(got) == 12
    for a, b in zip(frames, got):
        np.testing.assert_array_equal(a.polar, b.polar)
    assert [round(g.time_s - 1.7e9, 3) for g in got] == [0.25 * i for i in range(12)]   # the log's clock
    assert detect(p) == "oculus"


def test_oculus_viewpoint_log_of_the_real_pings(tmp_path):
    raw = real_file("oculus", "three_pings_8bit.raw").read_bytes()
    ref = list(read_oculus(real_file("oculus", "three_pings_8bit.raw")))
    msgs = _messages(raw)
    assert len(msgs) == 3 and b"".join(msgs) == raw
    import sqlite3
    import struct
    import zlib
    # a v1 log, each ping a record (the second qCompress-ed), as the SDK's logger writes them
    head = struct.pack("<II16sHH4xqd", 0x11223344, 48, b"Oculus", 1, 0, 0, 1.7e9)

    def rec(typ, body, t, comp=0, orig=None):
        return struct.pack("<IIHH4xdH2xII4x", 0xAABBCCDD, 40, typ, 0, t, comp,
                           len(body) if orig is None else orig, len(body)) + body
    body = [msgs[0], struct.pack(">I", len(msgs[1])) + zlib.compress(msgs[1]), msgs[2]]
    log = head + rec(500, b"view info", 1.7e9) + b"".join(
        rec(10, b, 1.7e9 + i, 1 if i == 1 else 0, len(msgs[i])) for i, b in enumerate(body))
    p = tmp_path / "real.oculus"
    p.write_bytes(log)
    got = list(read_oculus(p))
    assert len(got) == 3 and all(np.array_equal(a.polar, b.polar) for a, b in zip(ref, got))
    assert [g.time_s for g in got] == [1.7e9, 1.7e9 + 1, 1.7e9 + 2]
    # damage inside the first record's header: reported, the walk resumes at the next record
    bad = bytearray(log)
    r1 = 48 + 40 + len(b"view info")                                    # the first ping's record
    bad[r1 + 4:r1 + 8] = b"\xff\xff\xff\x7f"                                # its header size
    p.write_bytes(bytes(bad))
    with pytest.warns(TruncatedDataWarning, match=rf"real\.oculus.*at byte {r1};"):
        assert len(list(read_oculus(p))) == 2
    # the same pings in a v2 (SQLite) log
    q = tmp_path / "real2.oculus"
    con = sqlite3.connect(q)
    con.execute("CREATE TABLE data (entryId INTEGER PRIMARY KEY, timestamp INT, type INT, dataSourceId INT, "
                "length INT, payload BLOB)")
    for i, m in enumerate(msgs):
        con.execute("INSERT INTO data VALUES (?, ?, 10, 0, ?, ?)", (i + 1, 1_700_000_000_000 + 100 * i, len(m), m))
    con.commit()
    con.close()
    got = list(read_oculus(q))
    assert len(got) == 3 and all(np.array_equal(a.polar, b.polar) for a, b in zip(ref, got))
    assert got[2].time_s == pytest.approx(1.7e9 + 0.2)


def test_oculus_sqlite_damage_and_other_databases(tmp_path):
    import sqlite3

    p = tmp_path / "log.oculus"
    write_oculus(p, [_frame(seed=i) for i in range(3)], container="sqlite")
    con = sqlite3.connect(p)
    con.execute("UPDATE data SET payload = ? WHERE entryId = 3", (b"not a message at all",))
    con.commit()
    con.close()
    with pytest.warns(TruncatedDataWarning, match=r"log\.oculus.*data row 3"):
        assert len(list(read_oculus(p))) == 2
    other = tmp_path / "other.oculus"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE songs (title TEXT)")
    con.commit()
    con.close()
    with pytest.raises(FormatError, match=r"other\.oculus: an SQLite file without a ViewPoint 'data' table"):
        list(read_oculus(other))
    cut = tmp_path / "cut.oculus"
    cut.write_bytes(p.read_bytes()[:3000])
    with pytest.raises(InputError, match=r"cut\.oculus"):
        list(read_oculus(cut))


def test_oculus_viewpoint_logs_cut_short_or_damaged_keep_what_is_readable(tmp_path):
    import sqlite3
    import struct

    frames = [_frame(nb=64, nr=900, seed=i) for i in range(6)]
    for i, f in enumerate(frames):
        f.time_s = float(i)
    p = tmp_path / "six.oculus"
    write_oculus(p, frames, container="sqlite")
    blob = p.read_bytes()
    # cut inside the database (SQLite refuses a file shorter than its pages: what is there is read)
    for cut, most in ((int(0.8 * len(blob)), 5), (len(blob) - 1000, 6)):
        q = tmp_path / f"cut{cut}.oculus"
        q.write_bytes(blob[:cut])
        with pytest.warns(TruncatedDataWarning, match=r"cut\d+\.oculus.*cut short"):
            got = list(read_oculus(q))
        assert 1 <= len(got) <= most
        for a, b in zip(frames, got):
            np.testing.assert_array_equal(a.polar, b.polar)
    # a row without a usable type (a zero-filled page) and an absurd time stamp
    con = sqlite3.connect(p)
    con.execute("UPDATE data SET type = 'x' WHERE entryId = 3")              # (a NULL, as a zeroed page gives)
    con.execute("UPDATE data SET timestamp = ? WHERE entryId = 4", (-5,))
    con.commit()
    con.close()
    with pytest.warns(TruncatedDataWarning, match=r"data row 3"):
        got = list(read_oculus(p))
    # (entry 1 is the log's view-info row: entries 3 and 4 are the second and third pings)
    assert len(got) == 5 and math.isnan(got[1].time_s) and got[2].time_s == pytest.approx(1.7e9 + 3)
    # a v1 log whose second ping's payload size is damaged: its frame is kept up to the next
    # record, and the walk goes on there with the later records' own times
    v1 = tmp_path / "v1.oculus"
    write_oculus(v1, frames[:4], container="log")
    raw = bytearray(v1.read_bytes())
    rec = [i for i in range(len(raw) - 4) if raw[i:i + 4] == struct.pack("<I", 0xAABBCCDD)]
    assert len(rec) == 5                                  # the view-info record, then the four pings
    struct.pack_into("<I", raw, rec[2] + 32, 0xFFFFFFF0)
    v1.write_bytes(bytes(raw))
    with pytest.warns(TruncatedDataWarning, match=rf"v1\.oculus.*at byte {rec[2]};"):
        got = list(read_oculus(v1))
    assert [round(g.time_s - 1.7e9, 3) for g in got] == [0.0, 1.0, 2.0, 3.0]


@pytest.mark.parametrize("compress", [False, True])
def test_oculus_sqlite_log_cut_short_reads_the_rows_its_leaf_pages_hold(tmp_path, compress):
    """SQLite refuses a database cut short, or reads only the rows its surviving b-tree pages
    reach (6 pings cut at 99 % gave 4); the rows are read from the leaf pages instead: every ping
    whose message lies before the cut, but for the last leaf's (here 20 pings of 57 KB)."""
    frames = [_frame(nb=64, nr=900, seed=i) for i in range(20)]
    p = tmp_path / "twenty.oculus"
    write_oculus(p, frames, container="sqlite", compress=compress)
    blob = p.read_bytes()
    for cut in (0.5, 0.7, 0.9, 0.98):
        q = tmp_path / "cut.oculus"
        q.write_bytes(blob[:int(cut * len(blob))])
        with pytest.warns(TruncatedDataWarning, match=r"cut\.oculus.*cut short"):
            got = list(read_oculus(q))
        assert int(cut * 20) - 1 <= len(got) <= int(cut * 20), (cut, len(got))
        for a, b in zip(frames, got):
            np.testing.assert_array_equal(a.polar, b.polar)


def test_oculus_sqlite_log_cut_short_is_read_a_ping_at_a_time(tmp_path):
    """The rows of a cut-short log are read from its pages as they are taken: every payload had
    been held at once (a 31 MB log cut short peaked at 1.3 times its size; a log of gigabytes
    would not fit). Peak traced memory while its pings are read one by one: under a third of it."""
    import tracemalloc

    frames = [_frame(nb=256, nr=2000, seed=i % 3) for i in range(60)]
    p = tmp_path / "big.oculus"
    write_oculus(p, frames, container="sqlite")
    q = tmp_path / "cut.oculus"
    q.write_bytes(p.read_bytes()[:-5000])
    size = q.stat().st_size
    tracemalloc.start()
    try:
        n = 0
        with pytest.warns(TruncatedDataWarning, match="cut short"):
            for f in read_oculus(q):
                n += 1
                del f
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert n >= 58 and peak < size / 3, (n, peak, size)


def test_oculus_sqlite_log_with_its_header_zeroed_is_read_from_its_pages(tmp_path):
    """The first 100 bytes zeroed: no longer SQLite to sqlite3, the log had been scanned as a byte
    stream and its pings, split over the pages, came out as 4 garbage frames of 6 (1-5 % of their
    pixels right). The page size is found from the pages themselves and the schema from page 1."""
    from sonarkit.io.sqlite_pages import guess_page_size

    frames = [_frame(nb=64, nr=900, seed=i) for i in range(6)]
    p = tmp_path / "z.oculus"
    write_oculus(p, frames, container="sqlite")
    b = bytearray(p.read_bytes())
    b[:100] = bytes(100)
    p.write_bytes(bytes(b))
    assert guess_page_size(p) == 4096
    with pytest.warns(TruncatedDataWarning, match=r"z\.oculus.*database header damaged"):
        got = list(read_oculus(p))
    assert len(got) == 6
    for a, g in zip(frames, got):
        np.testing.assert_array_equal(a.polar, g.polar)
    # never taken for pages: a capture with zero gaps, a v1 log, zeros
    for name, kw in (("raw.oculus", {"gap": bytes(300)}), ("v1.oculus", {"container": "log"})):
        q = tmp_path / name
        write_oculus(q, frames, **kw)
        assert guess_page_size(q) is None and len(read_all_quietly(read_oculus, q)) == 6
    z = tmp_path / "zeros.oculus"
    z.write_bytes(bytes(100) + b"\x0d" + bytes(100_000))
    assert guess_page_size(z) is None


@pytest.mark.parametrize("offset, value", [(16, b"\x00\x03"), (16, b"\x20\x00"), (20, b"\x40"), (21, b"\x41")],
                         ids=["page-size-invalid", "page-size-valid-but-wrong", "reserved-bytes", "payload-fraction"])
def test_oculus_sqlite_log_with_a_damaged_header_field_is_read_from_its_pages(tmp_path, offset, value):
    """The magic string intact but a header field damaged: SQLite refuses the file ("not a
    database") or, when the field is still a valid value, misreads it into no frame at all; the
    pages' own page size reads every ping."""
    frames = [_frame(nb=64, nr=900, seed=i) for i in range(6)]
    p = tmp_path / "h.oculus"
    write_oculus(p, frames, container="sqlite")
    b = bytearray(p.read_bytes())
    b[offset:offset + len(value)] = value
    p.write_bytes(bytes(b))
    with pytest.warns(TruncatedDataWarning, match=r"h\.oculus.*database header damaged"):
        got = list(read_oculus(p))
    assert len(got) == 6
    for a, g in zip(frames, got):
        np.testing.assert_array_equal(a.polar, g.polar)


@pytest.mark.parametrize("change", ["replace(sql, 'INTEGER PRIMARY KEY', 'INTEGER PRIMARY KEY AUTOINCREMENT')",
                                    "substr(sql, 1, length(sql) - 1) || ', UNIQUE (timestamp, type))'"],
                         ids=["autoincrement", "unique"])
def test_a_damaged_headers_schema_may_hold_what_a_plain_create_table_makes_beside_it(tmp_path, change):
    """AUTOINCREMENT (SQLite's sqlite_sequence table) and UNIQUE (an automatic index): a plain
    CREATE TABLE makes them, and the schema's authorizer lets them through (it had refused the log)."""
    import sqlite3

    frames = [_frame(nb=64, nr=900, seed=i) for i in range(4)]
    p = tmp_path / "a.oculus"
    write_oculus(p, frames, container="sqlite")
    con = sqlite3.connect(p)
    con.execute("PRAGMA writable_schema=ON")
    con.execute(f"UPDATE sqlite_master SET sql = {change} WHERE name = 'data'")
    con.commit()
    con.close()
    b = bytearray(p.read_bytes())
    b[:100] = bytes(100)
    p.write_bytes(bytes(b))
    with pytest.warns(TruncatedDataWarning, match="database header damaged"):
        got = list(read_oculus(p))
    assert len(got) == 4 and np.array_equal(got[3].polar, frames[3].polar)


@pytest.mark.parametrize("sql", ["VACUUM INTO '{out}'", "ATTACH DATABASE '{out}' AS x",
                                 "CREATE TABLE data AS WITH RECURSIVE c(i) AS (SELECT 1 UNION ALL SELECT i + 1 FROM c) "
                                 "SELECT i AS timestamp, i AS type, i AS payload FROM c",
                                 "CREATE TABLE data (timestamp INT, type INT, payload BLOB); VACUUM INTO '{out}'"],
                         ids=["vacuum-into", "attach", "recursive-select", "two-statements"])
def test_a_damaged_headers_schema_text_runs_no_statement_but_a_plain_create_table(tmp_path, sql):
    """The schema of a log whose header is damaged is the file's own text: it had been run as it
    was, so a crafted file could write files (VACUUM INTO, ATTACH) or loop forever. Only a plain
    CREATE TABLE of the table runs now; anything else leaves the schema unread (one error line)."""
    import sqlite3

    out = tmp_path / "written.db"
    frames = [_frame(nb=64, nr=900, seed=i) for i in range(3)]
    p = tmp_path / "evil.oculus"
    write_oculus(p, frames, container="sqlite")
    con = sqlite3.connect(p)
    con.execute("PRAGMA writable_schema=ON")
    con.execute("UPDATE sqlite_master SET sql = ? WHERE name = 'data'", (sql.format(out=out),))
    con.commit()
    con.close()
    b = bytearray(p.read_bytes())
    b[:100] = bytes(100)
    p.write_bytes(bytes(b))
    with pytest.raises(FormatError, match=r"evil\.oculus: .*header is damaged, without a readable ViewPoint 'data'"):
        list(read_oculus(p))
    assert not out.exists()


def test_sqlite_pages_read_every_row_of_a_table_of_many_small_rows(tmp_path):
    """A table of 30,000 small rows (other topics' messages, a few bytes each in the file) and
    five large ones after them: every row comes back, and the rows' bookkeeping stays within a few
    times the file (a budget that charged every small cell 128 bytes had dropped the later rows,
    without a word: 18,496 of 100,005). Stale copies of updated rows are no damage when a whole
    copy is found."""
    import os
    import sqlite3
    import tracemalloc

    from sonarkit.io.sqlite_pages import read_table_pages

    p = tmp_path / "many.db"
    con = sqlite3.connect(p)
    con.execute("PRAGMA secure_delete=OFF")
    con.execute("CREATE TABLE t (a INTEGER, b BLOB)")
    con.executemany("INSERT INTO t VALUES (?, NULL)", ((i,) for i in range(30_000)))
    con.executemany("INSERT INTO t VALUES (?, ?)", ((-k, os.urandom(3000)) for k in range(1, 6)))
    con.execute("UPDATE t SET b = ? WHERE a = -3", (os.urandom(50),))          # (an old copy left)
    con.commit()
    con.close()
    size = p.stat().st_size
    tracemalloc.start()
    try:
        got = read_table_pages(p, 2, lambda v: isinstance(v[0], int), 1 << 20, lazy=True)
        n = big = 0
        for _, v in got.rows:
            n += 1
            big += isinstance(v[1], bytes) and v[0] < 0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert n == 30_005 and big == 5 and got.incomplete == 0
    assert peak < 12 * size, (peak, size)


@pytest.mark.parametrize("page_size", [1024, 4096])
def test_sqlite_pages_of_a_database_with_updates_and_deletes_are_sqlites_rows(tmp_path, page_size):
    """Updates and deletes leave old copies of rows on freed pages: one's broken overflow chain had
    claimed the pages of a live row's chain (the live row lost), another's chain, reused, had come
    back as a row with garbage in it. The freelist's pages are left out now: every row and value as
    sqlite3 reads them."""
    import random
    import sqlite3

    from sonarkit.io.sqlite_pages import read_table_pages

    rng = random.Random(page_size)
    db = tmp_path / "upd.db"
    con = sqlite3.connect(db)
    con.execute(f"PRAGMA page_size={page_size}")
    con.execute("PRAGMA secure_delete=OFF")
    con.execute("CREATE TABLE t (a INTEGER, b BLOB, c TEXT)")
    n = 0
    for step in range(8):
        for _ in range(60):
            con.execute("INSERT INTO t VALUES (?, ?, ?)", (n, rng.randbytes(rng.choice([0, 5, 300, 1500, 5000, 20000])),
                                                          "x" * rng.randint(0, 20)))
            n += 1
        for _ in range(25):
            con.execute("UPDATE t SET b = ? WHERE a = ?", (rng.randbytes(rng.choice([3, 300, 3000, 30000])),
                                                         rng.randrange(n)))
        for _ in range(15):
            con.execute("DELETE FROM t WHERE a = ?", (rng.randrange(n),))
        con.commit()
    want = [(r[0], list(r[1:])) for r in con.execute("SELECT rowid, a, b, c FROM t ORDER BY rowid")]
    con.close()
    got = read_table_pages(db, 3, lambda v: isinstance(v[0], int), 1 << 30)
    assert got.rows == want and got.incomplete == 0


def test_sqlite_freelist_read_as_far_as_it_goes_and_held_as_a_byte_a_page(tmp_path):
    """The freelist's trunk chain: a trunk past the cut ends it with what was read (the whole
    list had been dropped); page numbers past the file are no matter and take no memory (a crafted
    list of 16,382 numbers a trunk had taken 16 times the file); a trunk met twice or a page
    number under 2 is damage: nothing is taken for free."""
    import struct

    from sonarkit.io.sqlite_pages import _freelist

    ps = 1024

    def db(trunks, total, n_pages=0):
        head = bytearray(ps)
        head[:16] = b"SQLite format 3\x00"
        struct.pack_into(">II", head, 32, trunks[0][0] if trunks else 0, total)
        pages = {1: bytes(head)}
        for k, (no, listed) in enumerate(trunks):
            b = bytearray(ps)
            nxt = trunks[k + 1][0] if k + 1 < len(trunks) else 0
            struct.pack_into(f">II{len(listed)}I", b, 0, nxt, len(listed), *listed)
            pages[no] = bytes(b)
        n = max(max(pages), n_pages)
        return bytes(head[:100]), b"".join(pages.get(i, bytes(ps)) for i in range(1, n + 1))

    head, blob = db([(2, [3, 4]), (6, [7]), (9, [8])], 7)
    p = tmp_path / "f.db"
    p.write_bytes(blob[:7 * ps])                                  # the third trunk (page 9) past the cut
    with p.open("rb") as fh:
        free = _freelist(fh, 7 * ps, ps, head)
    assert [i for i, v in enumerate(free) if v] == [2, 3, 4, 6, 7]
    head, blob = db([(2, [3, 10 ** 9, 5])], 4, n_pages=6)         # a number past the file: left out
    p.write_bytes(blob)
    with p.open("rb") as fh:
        free = _freelist(fh, len(blob), ps, head)
    assert len(free) == len(blob) // ps + 1 and [i for i, v in enumerate(free) if v] == [2, 3, 5]
    head, blob = db([(2, [3])], 9, n_pages=4)
    blob = bytearray(blob)
    struct.pack_into(">I", blob, ps, 2)                           # the trunk's next trunk: itself
    cyclic = bytes(blob)
    for head, blob in ((head, cyclic), db([(2, [1, 3])], 9, n_pages=4)):   # a loop; page 1 listed
        p.write_bytes(blob)
        with p.open("rb") as fh:
            assert not any(_freelist(fh, len(blob), ps, head))


def test_sqlite_pages_overlapping_cells_of_a_crafted_page_cost_little(tmp_path):
    """Leaf pages whose 21,800 cell pointers point one byte apart, every one of them a valid cell
    of the table's column count: the cells overlap, which no real page's do, and the later ones are
    left out, so the memory stays a few times the file (24 times before)."""
    import struct
    import tracemalloc

    from sonarkit.io.sqlite_pages import read_table_pages

    ps, n_pages, n = 65536, 4, 21800

    def leaf(first):
        h = 100 if first else 0
        b = bytearray([3]) * ps
        b[h] = 0x0D
        struct.pack_into(">HHHB", b, h + 1, 0, n, 0, 0)
        start = h + 8 + 2 * n
        for c in range(n):
            struct.pack_into(">H", b, h + 8 + 2 * c, start + c)
        if first:
            b[:100] = b"SQLite format 3\x00" + struct.pack(">HBBBBBBII", 1, 1, 1, 0, 64, 32, 32, 0, n_pages) + bytes(68)
        return bytes(b)

    p = tmp_path / "craft.db"
    p.write_bytes(b"".join(leaf(k == 0) for k in range(n_pages)))
    tracemalloc.start()
    try:
        got = read_table_pages(p, 2, lambda v: True, 1 << 30, lazy=True)
        rows = sum(1 for _ in got.rows)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert rows < n * n_pages // 4 and peak < 8 * p.stat().st_size, (rows, peak)


def test_sqlite_pages_each_overflow_page_serves_one_row(tmp_path):
    """Cells of many leaf pages that all point into one overflow chain (a crafted or badly damaged
    file): one row at most takes the chain, the rest are incomplete, so the work and the memory
    stay those of the file (the chain had been walked again for every cell: 800 MB for 400 KB)."""
    import sqlite3
    import struct

    from sonarkit.io.sqlite_pages import read_table_pages

    def varint(v):
        out = [v & 0x7F]
        v >>= 7
        while v:
            out.append(0x80 | (v & 0x7F))
            v >>= 7
        return bytes(reversed(out))

    p = tmp_path / "alias.db"
    con = sqlite3.connect(p)
    con.execute("PRAGMA page_size=512")
    con.execute("CREATE TABLE t (a INT, b BLOB)")
    con.commit()
    con.close()
    b = bytearray(p.read_bytes())
    base, n_leaf, n_chain = len(b) // 512, 30, 30
    m_min = ((512 - 12) * 32 // 255) - 23
    size = m_min + 508 * n_chain                          # the local part, then the whole chain
    head = bytes([1]) + varint(12 + 2 * (size - 5))        # serial types: an int8, a blob
    body = bytes([1 + len(head)]) + head + bytes([7])      # header length, types, the int's value
    local = (body + bytes(m_min))[:m_min]
    first, rid = base + n_leaf + 1, 1
    for _ in range(n_leaf):
        leaf = bytearray(512)
        leaf[0] = 0x0D
        cells, off = [], 512
        while True:
            cell = varint(size) + varint(rid) + local + struct.pack(">I", first)
            if off - len(cell) < 8 + 2 * (len(cells) + 1):
                break
            off -= len(cell)
            leaf[off:off + len(cell)] = cell
            cells.append(off)
            rid += 1
        struct.pack_into(">HH", leaf, 3, len(cells), off)
        for c, o in enumerate(cells):
            struct.pack_into(">H", leaf, 8 + 2 * c, o)
        b += leaf
    for k in range(n_chain):
        ov = bytearray(512)
        struct.pack_into(">I", ov, 0, first + k + 1 if k < n_chain - 1 else 0)
        b += ov
    p.write_bytes(bytes(b))
    got = read_table_pages(p, 2, lambda v: True, 1 << 26)
    assert got.pages >= n_leaf and len(got.rows) <= 1 and got.incomplete >= rid - 2 > 100


def test_oculus_truncated_and_not_oculus(tmp_path):
    p = tmp_path / "t.raw"
    write_oculus(p, [_frame(seed=i) for i in range(3)])
    blob = p.read_bytes()
    p.write_bytes(blob[:-100])
    with pytest.warns(TruncatedDataWarning, match=r"t\.raw.*byte \d+"):
        assert len(list(read_oculus(p))) == 2
    q = tmp_path / "n.raw"
    q.write_bytes(b"hello world" * 100)
    with pytest.raises(FormatError, match=r"n\.raw: not an Oculus"):
        list(read_oculus(q))
    q.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        list(read_oculus(q))
    # a header declaring a huge image in a tiny file: refused, nothing allocated
    h = bytearray(blob[:2000])
    h[122 - 12:122 - 8] = (1 << 31).to_bytes(4, "little")
    q.write_bytes(bytes(h))
    with pytest.raises(FormatError, match="n.raw"):
        list(read_oculus(q))


# ------------------------------------------------------------------------------------------------
# images and sidecars


def test_polar_image_with_sidecar_round_trip(tmp_path):
    img = (np.arange(40 * 30) % 200).astype(np.uint8).reshape(40, 30)     # 40 range rows, 30 beams
    p = _png(tmp_path / "f.png", img)
    (tmp_path / "f.png.json").write_text(json.dumps(
        {"layout": "polar", "fov_deg": 60, "range_min_m": 1, "range_max_m": 5}))
    f = read_image_frame(p)
    assert f.polar.shape == (30, 40) and f.units == "m"
    np.testing.assert_array_equal(f.polar, img.T[:, ::-1])                # far at top by default
    assert f.range_min == pytest.approx(1) and f.range_max == pytest.approx(5)
    assert math.degrees(f.fov) == pytest.approx(60)
    col, row = f.to_input_px(3, 0)                                        # nearest bin -> bottom row
    assert (col, row) == (3.5, 39.5)


def test_polar_image_bearings_and_axes(tmp_path):
    img = np.arange(6 * 5, dtype=np.uint16).reshape(6, 5) * 1000         # 16-bit
    p = _png(tmp_path / "g.png", img)
    b = [20, 10, 0, -10, -20]                                             # starboard first
    f = read_image_frame(p, sidecar={"layout": "polar", "range_max_m": 3, "bearings_deg": b,
                                     "far_at_top": False})
    assert np.rad2deg(f.bearings).tolist() == pytest.approx([-20, -10, 0, 10, 20])
    np.testing.assert_array_equal(f.polar, img.T[::-1, :])
    assert not f.geometry.port_at_left and not f.geometry.far_at_top
    g = read_image_frame(p, sidecar={"layout": "polar", "range_max_m": 3, "fov_deg": 40, "range_axis": "cols"})
    np.testing.assert_array_equal(g.polar, img)
    assert g.geometry.kind == "polar_beam_rows"


def test_fan_image_resampled(tmp_path):
    # a synthetic fan: bright ring at 3 m, apex at the bottom centre, 20 px a metre
    h, w, ppm = 120, 161, 20.0
    rows, cols = np.mgrid[0:h, 0:w] + 0.5
    x, y = 80.5 - cols, 118.0 - rows
    r = np.hypot(x, y) / ppm
    b = np.degrees(np.arctan2(-x, y))
    img = np.where((np.abs(b) < 30) & (r > 0.5) & (r < 5.5), 60, 0).astype(np.uint8)
    img[(np.abs(r - 3.0) < 0.1) & (np.abs(b) < 30)] = 250
    p = _png(tmp_path / "fan.png", img)
    (tmp_path / "geometry.json").write_text(json.dumps(
        {"layout": "fan", "fov_deg": 60, "range_min_m": 0.5, "range_max_m": 5.5, "apex_px": [80.5, 118.0],
         "px_per_m": ppm}))
    f = read_image_frame(p)
    assert f.geometry.kind == "fan" and f.units == "m"
    assert f.n_bins == 100 and f.n_beams == math.ceil(math.radians(60) * 5.5 * ppm)
    peak = f.ranges[np.argmax(f.polar[:, 10:-10].mean(axis=0)) + 10]
    assert peak == pytest.approx(3.0, abs=0.06)
    assert (f.polar[2:-2, 5:-5] > 0).mean() > 0.97                          # the fan fills the polar frame
    # cells map back onto the picture: the ring's cells land on the ring's pixels
    j = int(np.argmin(np.abs(f.ranges - 3.0)))
    c, rr = f.to_input_px(np.arange(f.n_beams), np.full(f.n_beams, j))
    assert np.all(img[rr.astype(int), c.astype(int)][3:-3] >= 60)
    g = read_image_frame(p, n_beams=32, n_bins=64)
    assert g.polar.shape == (32, 64)


def test_no_sidecar_warns_and_reads_pixels(tmp_path):
    img = np.full((20, 10), 7, np.uint8)
    p = _png(tmp_path / "lonely.png", img)
    with pytest.warns(NoGeometryWarning, match="lonely.png"):
        f = read_image_frame(p)
    assert f.units == "px" and f.polar.shape == (10, 20)
    assert f.ranges[0] == 0.5 and f.geometry.far_at_top


@pytest.mark.parametrize("sidecar,field", [
    ({"layout": "square", "fov_deg": 30, "range_max_m": 2}, "layout"),
    ({"layout": "polar", "range_max_m": 2}, "fov_deg"),
    ({"layout": "polar", "fov_deg": 30}, "range_max_m"),
    ({"layout": "polar", "fov_deg": -3, "range_max_m": 2}, "fov_deg"),
    ({"layout": "polar", "fov_deg": 30, "range_max_m": 2, "range_min_m": 3}, "range_min_m"),
    ({"layout": "fan", "fov_deg": 30, "range_max_m": 2}, "apex_px"),
    ({"layout": "fan", "fov_deg": 30, "range_max_m": 2, "apex_px": [1]}, "apex_px"),
    ({"layout": "polar", "fov_deg": 30, "range_max_m": 2, "bearings_deg": [1, 1, 2]}, "bearings_deg"),
    ({"layout": "polar", "fov_deg": 30, "range_max_m": "far"}, "range_max_m"),
    ({"layout": "polar", "fov_deg": 30, "range_max_m": 2, "fov": 3}, "fov"),
    ({"layout": "polar", "fov_deg": 30, "range_max_m": 2, "far_at_top": "yes"}, "far_at_top"),
    ({"layout": "polar", "fov_deg": 30, "range_max_m": 2, "apex_px": [1, 2]}, "apex_px"),
])
def test_sidecar_validation(tmp_path, sidecar, field):
    p = _png(tmp_path / "x.png", np.zeros((8, 8), np.uint8))
    s = tmp_path / "x.png.json"
    s.write_text(json.dumps(sidecar))
    with pytest.raises(InputError) as e:
        read_image_frame(p)
    msg = str(e.value)
    assert "\n" not in msg and "x.png.json" in msg and f"'{field}'" in msg


def test_sidecar_bad_json_and_bearing_count(tmp_path):
    p = _png(tmp_path / "y.png", np.zeros((8, 6), np.uint8))
    s = tmp_path / "y.png.json"
    s.write_text("{not json")
    with pytest.raises(InputError, match=r"y\.png\.json: sidecar is not valid JSON"):
        read_image_frame(p)
    s.write_text(json.dumps({"layout": "polar", "range_max_m": 1, "bearings_deg": [1, 2, 3]}))
    with pytest.raises(InputError, match=r"y\.png\.json.*'bearings_deg' has 3 entries for the 6 beams"):
        read_image_frame(p)


def test_shipped_sidecars_are_valid_and_found():
    files = sorted(SHIPPED_SIDECARS.glob("*.json"))
    assert len(files) >= 4
    for f in files:
        if f.name != "patterns.json":
            parse_sidecar(json.loads(f.read_text()), f.name)
    assert find_sidecar("/nowhere/marine-debris-aris3k-1001.png").name == "aris3k-watertank.json"
    assert find_sidecar("/nowhere/marine-debris-aris3k-1022.png").name == "aris3k-watertank-24deg.json"
    assert find_sidecar("/nowhere/marine-debris-aris3k-77.png").name == "aris3k-watertank.json"
    assert find_sidecar("/nowhere/gemini-polar.png").name == "gemini-720is-2m.json"
    assert find_sidecar("/nowhere/other.png") is None


def test_real_aris_and_gemini_frames():
    for n in ("1001", "1009", "1022"):
        p = real_file("aris", f"marine-debris-aris3k-{n}.png")
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            f = next(read_frames(p))
        assert f.geometry.kind == "fan" and f.geometry.shape == (480, 320) and f.units == "m"
        assert f.range_max == pytest.approx(5.0)
        assert (f.polar > 0).mean() > 0.98                                   # the fan fills the frame
    g = next(read_frames(real_file("gemini", "gemini-polar.png")))
    assert g.polar.shape == (1024, 808) and g.geometry.kind == "polar_range_rows"
    assert math.degrees(g.fov) == pytest.approx(120) and g.range_max == pytest.approx(2.0)


# ------------------------------------------------------------------------------------------------
# the entry point


def test_read_frames_detects_and_walks_folders(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    img = np.full((12, 9), 5, np.uint8)
    for n in ("b.png", "a.png"):
        _png(d / n, img)
    (d / "geometry.json").write_text(json.dumps({"layout": "polar", "fov_deg": 45, "range_max_m": 4}))
    write_oculus(d / "c.oculus", [_frame(seed=1), _frame(seed=2)])
    write_fls_npz(d / "d.npz", [_frame(seed=3)])
    frames = list(read_frames(d))
    assert [(f.source, f.index) for f in frames] == [("a.png", 0), ("b.png", 0), ("c.oculus", 0),
                                                       ("c.oculus", 1), ("d.npz", 0)]
    assert detect(d / "c.oculus") == "oculus" and detect(d / "d.npz") == "npz" and detect(d / "a.png") == "image"
    assert ".png" in FRAME_EXTENSIONS and ".raw" in FRAME_EXTENSIONS and ".bag" in FRAME_EXTENSIONS
    # an Oculus capture under any name is found by its marker
    shutil.copy(d / "c.oculus", tmp_path / "capture.bin")
    assert len(list(read_frames(tmp_path / "capture.bin"))) == 2
    (tmp_path / "text.txt").write_text("hello")
    with pytest.raises(FormatError, match="text.txt"):
        list(read_frames(tmp_path / "text.txt"))
    with pytest.raises(InputError, match="no such"):
        list(read_frames(tmp_path / "missing.png"))
    with pytest.raises(InputError, match="unknown FLS reader option 'bogus'"):
        list(read_frames(d / "a.png", bogus=1))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no FLS frame files"):
        list(read_frames(empty))
    # a cut-short archive that is no FLS file is named as such, not as another format's file
    from sonarkit.io.base import write_beams
    from test_io_npz import make_beams

    write_beams(tmp_path / "beams.npz", make_beams(20))
    data = (tmp_path / "beams.npz").read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[:len(data) // 2])
    with pytest.raises(FormatError, match="cut.npz: a damaged or truncated .npz archive"):
        list(read_frames(tmp_path / "cut.npz"))


def test_a_cut_short_fls_npz_gives_its_whole_frames_and_one_warning(tmp_path):
    frames = [_frame(seed=s) for s in range(5)]
    p = tmp_path / "f.npz"
    write_fls_npz(p, frames, extras={"labels": np.zeros((5,) + frames[0].polar.shape, np.uint8)})
    data = p.read_bytes()
    fb = frames[0].polar.size * 4
    start = data.index(np.asarray(frames[0].polar, np.float32).tobytes())
    for keep, extra in ((0, 10), (2, 0), (3, 17), (5, 0)):
        q = tmp_path / f"cut{keep}_{extra}.npz"
        q.write_bytes(data[:start + keep * fb + extra])
        with pytest.warns(TruncatedDataWarning) as rec:
            got = list(read_frames(q))
        assert len(rec) == 1 and f"{keep} frame(s) read" in str(rec[0].message)
        assert "labels and other per-frame extras, is lost" in str(rec[0].message)     # (fls train: none)
        assert len(got) == keep and all(np.array_equal(a.polar, b.polar) for a, b in zip(frames, got))
        assert all(np.allclose(g.bearings, frames[0].bearings) for g in got)
    # cut before the geometry: nothing is readable, one line
    for cut, msg in ((200, "damaged or truncated .npz archive"), (start - 40, "no frame is readable")):
        q = tmp_path / f"early{cut}.npz"
        q.write_bytes(data[:cut])
        with pytest.raises(FormatError, match=msg):
            list(read_frames(q))


def test_non_finite_samples_of_an_fls_npz_read_as_no_echo(tmp_path):
    """NaN (no echo) or a damaged file's bytes: 0, so that no numpy warning naming no file leaks
    out of the chain and one frame's garbage does not reach the others' background."""
    frames = [_frame(seed=s) for s in range(3)]
    frames[1].polar[2, 5:9] = np.nan
    frames[1].polar[3, 0] = np.inf
    p = tmp_path / "nan.npz"
    write_fls_npz(p, frames)
    got = read_all_quietly(read_frames, p)
    assert np.isfinite(got[1].polar).all() and got[1].polar[2, 5] == 0 and got[1].polar[3, 0] == 0
    np.testing.assert_array_equal(got[1].polar[4], frames[1].polar[4])
    np.testing.assert_array_equal(got[0].polar, frames[0].polar)


@pytest.mark.parametrize("mapped", [True, False])
def test_an_fls_npz_is_read_or_memory_mapped_and_its_crc_checked(tmp_path, monkeypatch, mapped):
    import itertools
    import warnings

    from sonarkit.io import fls_npz
    from sonarkit.io.fls_npz import read_fls_npz, read_fls_npz_extras

    monkeypatch.setattr(fls_npz, "MAP_MIN_BYTES", 0 if mapped else 1 << 40)
    frames = [_frame(seed=s) for s in range(4)]
    labels = np.arange(4 * 24 * 50).reshape(4, 24, 50).astype(np.uint8)
    extras = {"labels": labels, "source_file": np.array(["ping_9.raw", "p_10.raw", "x", "ping_1000.raw"]),
              "stamp": np.arange(4).astype("M8[s]"), "big_endian": np.arange(4, dtype=">f8")}
    p = tmp_path / "f.npz"
    write_fls_npz(p, frames, extras=extras)
    data = p.read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # an intact file: no warning
        got = list(read_fls_npz(p))
        ex = read_fls_npz_extras(p)
    assert all(isinstance(g.polar.base, np.memmap) for g in got) == mapped
    assert all(np.array_equal(a.polar, b.polar) for a, b in zip(frames, got))
    for k, v in extras.items():
        np.testing.assert_array_equal(ex[k], v)
    got[1].polar[3, 4] = -1.0                                # copy on write: the file keeps its bytes
    assert p.read_bytes() == data and list(read_fls_npz(p))[1].polar[3, 4] == frames[1].polar[3, 4]
    # a flipped byte inside the frames: every frame and one warning naming the CRC
    k = data.index(np.asarray(frames[2].polar, np.float32).tobytes()) + 101
    bad = bytearray(data)
    bad[k] ^= 0x10
    q = tmp_path / "bad.npz"
    q.write_bytes(bytes(bad))
    with pytest.warns(TruncatedDataWarning, match="bad.npz: the frames fail their zip CRC") as rec:
        got = list(read_fls_npz(q))
    assert len(rec) == 1 and len(got) == 4
    assert np.array_equal(got[0].polar, frames[0].polar) and not np.array_equal(got[2].polar, frames[2].polar)
    if not mapped:                                           # read whole: said before the first frame
        with pytest.warns(TruncatedDataWarning, match="zip CRC"):
            list(itertools.islice(read_fls_npz(q), 1))
    # a flipped byte inside the labels: the extras come back, with one warning
    k = data.index(labels.tobytes()) + 777
    bad = bytearray(data)
    bad[k] ^= 0x01
    q.write_bytes(bytes(bad))
    with pytest.warns(TruncatedDataWarning, match="its labels fail their zip CRC"):
        ex = read_fls_npz_extras(q)
    assert ex["labels"].shape == labels.shape and int((ex["labels"] != labels).sum()) == 1


def test_an_fls_npz_member_header_larger_than_its_member_is_one_error(tmp_path):
    p = tmp_path / "f.npz"
    write_fls_npz(p, [_frame(seed=s) for s in range(3)])
    data = bytearray(p.read_bytes())
    k = data.index(b"'shape': (3, 24, 50)")
    data[k:k + 20] = b"'shape': (9, 24, 50)"                # the header claims 9 frames in a member of 3
    q = tmp_path / "big.npz"
    q.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="big.npz: member polar.npy holds 14400 bytes, not the 43200"):
        list(read_frames(q))


def test_a_cut_short_fls_npz_of_the_old_layout_gives_its_frames_in_pixel_units(tmp_path):
    import json as _json

    frames = [_frame(seed=s) for s in range(4)]
    p = tmp_path / "old.npz"
    # sonarkit's layout before the fifth session of 2026-12-24: the frames before the geometry
    np.savez(p, format=np.array("sonarkit-fls"), polar=np.stack([f.polar for f in frames]).astype(np.float32),
             bearings=frames[0].bearings, ranges=frames[0].ranges, time_s=np.zeros(4),
             meta=np.array(_json.dumps({"units": "m"})))
    data = p.read_bytes()
    fb = frames[0].polar.size * 4
    start = data.index(np.asarray(frames[0].polar, np.float32).tobytes())
    q = tmp_path / "cut.npz"
    q.write_bytes(data[:start + 3 * fb + 11])
    with pytest.warns(TruncatedDataWarning, match="3 frame\\(s\\) read; written by an older sonarkit") as rec:
        got = list(read_frames(q))
    assert len(rec) == 1 and len(got) == 3
    assert all(g.units == "px" and np.array_equal(g.polar, f.polar) for g, f in zip(got, frames))
    assert np.all(np.diff(got[0].bearings) > 0) and got[0].ranges[0] == 0.5


@pytest.mark.parametrize("victim", ["bearings", "time_s", "polar"])
@pytest.mark.parametrize("deflated", [False, True])
def test_an_fls_npz_header_claiming_more_than_its_member_is_one_error_before_any_allocation(tmp_path, victim,
                                                                                           deflated):
    import io
    import zipfile

    def npy(arr, shape, fortran):
        b = io.BytesIO()
        np.lib.format.write_array_header_1_0(b, {"descr": np.lib.format.dtype_to_descr(arr.dtype),
                                                 "fortran_order": fortran, "shape": shape})
        return b.getvalue() + arr.tobytes()

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED if deflated else zipfile.ZIP_STORED) as z:
        for name, arr in (("format", np.array("sonarkit-fls")), ("bearings", np.linspace(-1, 1, 8)),
                          ("ranges", np.arange(20.0)), ("time_s", np.zeros(2)), ("polar", np.zeros((2, 8, 20), np.float32))):
            huge = name == victim
            shape = ((10 ** 12,) if arr.ndim == 1 else (10 ** 9, 8, 20)) if huge else arr.shape
            z.writestr(name + ".npy", npy(arr, shape, huge and arr.ndim == 3))    # Fortran order: numpy reads it
    q = tmp_path / "huge.npz"
    q.write_bytes(buf.getvalue())
    with pytest.raises(FormatError, match=f"huge.npz: member {victim}.npy holds"):
        list(read_frames(q))


def test_an_fls_npz_zipfile_cannot_read_is_one_error(tmp_path):
    import struct

    p = tmp_path / "f.npz"
    write_fls_npz(p, [_frame(seed=s) for s in range(2)])
    data = bytearray(p.read_bytes())
    cd = data.index(b"PK\x01\x02")                          # the first central directory entry
    bad = bytearray(data)
    struct.pack_into("<H", bad, cd + 6, 144)               # "version needed to extract": 14.4
    (tmp_path / "v.npz").write_bytes(bytes(bad))
    bad = bytearray(data)
    for k in range(len(bad) - 3):                          # every member marked encrypted
        if bad[k:k + 4] in (b"PK\x01\x02", b"PK\x03\x04"):
            off = k + (8 if bad[k + 2] == 1 else 6)
            struct.pack_into("<H", bad, off, struct.unpack_from("<H", bad, off)[0] | 1)
    (tmp_path / "e.npz").write_bytes(bytes(bad))
    for name in ("v.npz", "e.npz"):
        with pytest.raises(FormatError, match=name):
            list(read_frames(tmp_path / name))


def test_read_frames_oculus_sample():
    frames = list(read_frames(real_file("oculus", "three_pings_8bit.raw")))
    assert len(frames) == 3 and frames[2].index == 2


# ------------------------------------------------------------------------------------------------
# ROS bags


def _sonar_msg(ts, nb=16, nr=40, seed=0, descending=False):
    c = ts.types
    rng = np.random.default_rng(seed)
    b = np.linspace(-0.5, 0.5, nb)
    if descending:
        b = b[::-1]
    img = rng.integers(0, 250, (nr, nb)).astype(np.uint8)
    msg = c["marine_acoustic_msgs/msg/ProjectedSonarImage"](
        header=c["std_msgs/msg/Header"](stamp=c["builtin_interfaces/msg/Time"](sec=10 + seed, nanosec=0),
                                        frame_id="sonar"),
        ping_info=c["marine_acoustic_msgs/msg/PingInfo"](frequency=1.2e6, sound_speed=1500.0,
                                                         tx_beamwidths=np.zeros(0, np.float32),
                                                         rx_beamwidths=np.zeros(0, np.float32)),
        beam_directions=[c["geometry_msgs/msg/Vector3"](x=0.0, y=float(np.sin(a)), z=float(np.cos(a))) for a in b],
        ranges=(0.05 + 0.1 * np.arange(nr)).astype(np.float32),
        image=c["marine_acoustic_msgs/msg/SonarImageData"](is_bigendian=False, dtype=0, beam_count=nb,
                                                           data=img.ravel()))
    return msg, img


def write_sonar_bag(path, n=3, ros1=False, image_topic=False, compression=None, chunk_bytes=None):
    """A bag of ``n`` ProjectedSonarImage messages (and an Image topic); ROS 1 only:
    ``compression`` "bz2" / "lz4" and ``chunk_bytes`` (a chunk closed past that size)."""
    from sonarkit.io.fls_rosbag import sonar_typestore

    ts = sonar_typestore()
    t = "marine_acoustic_msgs/msg/ProjectedSonarImage"
    imgs = []
    if ros1:
        from rosbags.rosbag1 import Writer
        w = Writer(path)
        if compression:
            w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
        if chunk_bytes:
            w.chunk_threshold = chunk_bytes
    else:
        from rosbags.rosbag2 import Writer
        w = Writer(path, version=9)
    with w:
        conn = w.add_connection("/sonar", t, typestore=ts)
        if image_topic:
            iconn = w.add_connection("/camera", "sensor_msgs/msg/Image", typestore=ts)
        for i in range(n):
            msg, img = _sonar_msg(ts, seed=i, descending=i == 1)
            imgs.append(img)
            w.write(conn, 1000 + i, ts.serialize_ros1(msg, t) if ros1 else ts.serialize_cdr(msg, t))
            if image_topic:
                c = ts.types
                im = c["sensor_msgs/msg/Image"](header=msg.header, height=12, width=8, encoding="mono8",
                                                is_bigendian=0, step=8, data=np.full(96, i, np.uint8))
                w.write(iconn, 1000 + i, ts.serialize_ros1(im, "sensor_msgs/msg/Image") if ros1 else
                        ts.serialize_cdr(im, "sensor_msgs/msg/Image"))
    return imgs


@pytest.mark.parametrize("ros1", [False, True])
def test_rosbag_projected_sonar_image(tmp_path, ros1):
    pytest.importorskip("rosbags")
    path = tmp_path / ("s.bag" if ros1 else "s_bag")
    imgs = write_sonar_bag(path, ros1=ros1, image_topic=True)
    frames = list(read_frames(path))
    assert len(frames) == 3 and [f.index for f in frames] == [0, 1, 2]
    for i, (f, img) in enumerate(zip(frames, imgs)):
        assert f.polar.shape == (16, 40) and np.all(np.diff(f.bearings) > 0)
        np.testing.assert_array_equal(f.polar, img.T if i != 1 else img.T[::-1])
        assert f.geometry.port_at_left == (i != 1) and not f.geometry.far_at_top
        assert f.time_s == 10 + i and f.extra["frequency_hz"] == pytest.approx(1.2e6)
    np.testing.assert_allclose(frames[0].ranges[:2], [0.05, 0.15], atol=1e-6)
    # the image topic on request: no sidecar -> pixel units, one warning
    with pytest.warns(NoGeometryWarning):
        im = list(read_frames(path, topic="/camera"))
    assert len(im) == 3 and im[0].units == "px" and im[0].polar.shape == (8, 12)
    im = list(read_frames(path, topic="/camera", sidecar={"layout": "polar", "fov_deg": 30, "range_max_m": 2}))
    assert im[2].units == "m" and im[2].polar.max() == 2


def _expected(imgs):
    return [img.T if i != 1 else img.T[::-1] for i, img in enumerate(imgs)]


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_ros1_bag_cut_short_gives_its_readable_messages_and_one_warning(tmp_path, compression):
    """A ROS 1 bag's index is written last: cut anywhere, the messages of the whole chunks before
    the cut (and of an uncompressed chunk's whole records) come back, in order, with one warning."""
    pytest.importorskip("rosbags")
    path = tmp_path / "s.bag"
    want = _expected(write_sonar_bag(path, n=8, ros1=True, image_topic=True, compression=compression,
                                     chunk_bytes=2500))
    data = path.read_bytes()
    counts = []
    for cut in np.linspace(0.3, 0.97, 12):
        p = tmp_path / "cut.bag"
        p.write_bytes(data[:int(cut * len(data))])
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            try:
                frames = list(read_frames(p))
            except FormatError:                 # nothing readable yet: the first connection cut
                frames = None
        if frames is None:
            assert not counts, f"a cut at {cut:.2f} refused after earlier cuts read frames"
            continue
        trunc = [x for x in w if issubclass(x.category, TruncatedDataWarning)]
        assert len(trunc) == 1 and "index cannot be read" in str(trunc[0].message) and "cut.bag" in str(trunc[0].message)
        assert len(frames) <= 8 and [f.index for f in frames] == list(range(len(frames)))
        for f, img in zip(frames, want):
            np.testing.assert_array_equal(f.polar, img)
        counts.append(len(frames))
    assert counts == sorted(counts) and counts[-1] >= 6 and len(set(counts)) >= 3
    # two passes over the records (the connections, then the messages): each undoes every
    # chunk, and the connections had been walked twice
    from sonarkit.io import rosbag1_scan

    walks = []
    real = rosbag1_scan.ScannedBag._walk

    def counted(self, messages):
        walks.append(messages)
        return real(self, messages)

    p.write_bytes(data[:int(0.9 * len(data))])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rosbag1_scan.ScannedBag._walk = counted
        try:
            assert len(list(read_frames(p))) >= 1
        finally:
            rosbag1_scan.ScannedBag._walk = real
    assert walks == [False, True], walks
    # rosbag record's unclosed file: its header says "no index" and the index is not there
    import struct
    hl = struct.unpack_from("<I", data, 13)[0]
    head = data[17:17 + hl]
    k = head.index(b"index_pos=") + len(b"index_pos=")
    index_pos = struct.unpack_from("<Q", head, k)[0]
    active = bytearray(data[:index_pos])
    struct.pack_into("<Q", active, 17 + k, 0)
    p = tmp_path / "run_2026-12-25.bag.active"
    p.write_bytes(bytes(active))
    assert detect(p) == "rosbag"
    with pytest.warns(TruncatedDataWarning, match="8 message"):
        frames = list(read_frames(p))
    assert len(frames) == 8 and frames[3].time_s == 13
    np.testing.assert_array_equal(frames[7].polar, want[7])


def _bag_record(fields, data):
    import struct

    h = b"".join(struct.pack("<I", len(k.encode()) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields)
    return struct.pack("<I", len(h)) + h + struct.pack("<I", len(data)) + data


def test_ros1_record_scanner_stops_at_what_is_not_the_formats_and_bounds_its_chunks(tmp_path):
    """A small bag whose bz2 chunk undoes to a megabyte of zeros (records of no op) stops there
    (it had walked them 8 bytes at a time, minutes for a 1 GiB chunk); an lz4 chunk whose stated
    size is 4 GiB is undone a piece at a time, and its messages read."""
    pytest.importorskip("rosbags")
    import bz2
    import struct

    conn = b"".join(struct.pack("<I", len(k) + 1 + len(v)) + k + b"=" + v for k, v in
                    ((b"topic", b"/sonar"), (b"type", b"sensor_msgs/Image"), (b"md5sum", b"0" * 32),
                     (b"message_definition", b"")))
    bag = b"#ROSBAG V2.0\n" + _bag_record([("op", b"\x03"), ("index_pos", bytes(8))], b" " * 100)
    bag += _bag_record([("op", b"\x07"), ("conn", bytes(4)), ("topic", b"/sonar")], conn)
    bag += _bag_record([("op", b"\x05"), ("compression", b"bz2"), ("size", struct.pack("<I", 1 << 20))],
                       bz2.compress(bytes(1 << 20)))
    p = tmp_path / "zeros.bag"
    p.write_bytes(bag)
    with pytest.warns(TruncatedDataWarning, match=r"zeros\.bag.*0 message.*no message or connection"):
        assert list(read_frames(p)) == []
    q = tmp_path / "lz4.bag"
    want = _expected(write_sonar_bag(q, n=6, ros1=True, compression="lz4", chunk_bytes=2500))
    b = bytearray(q.read_bytes()[:int(0.8 * q.stat().st_size)])
    k = b.index(b"size=") + 5                             # the first chunk's uncompressed size
    b[k:k + 4] = struct.pack("<I", 0xFFFFFFFF)
    q.write_bytes(bytes(b))
    with pytest.warns(TruncatedDataWarning, match="index cannot be read"):
        frames = list(read_frames(q))
    assert len(frames) >= 3
    for f, img in zip(frames, want):
        np.testing.assert_array_equal(f.polar, img)


@pytest.mark.parametrize("compression,says", [(None, "1 message(s) that cannot be decoded left out"),
                                               ("bz2", "could not read to its end")])
def test_ros1_bag_with_a_damaged_chunk_reads_on_past_it(tmp_path, compression, says):
    """Its index intact, a chunk zeroed in its middle: the reading had stopped there (2 of 8
    frames came back). Uncompressed, the damaged message is left out and the next ones read; bz2,
    the chunk does not decompress and rosbags stops: the records after it are read on. One
    warning either way."""
    pytest.importorskip("rosbags")
    p = tmp_path / "d.bag"
    want = _expected(write_sonar_bag(p, n=8, ros1=True, compression=compression, chunk_bytes=2500))
    data = bytearray(p.read_bytes())
    chunks = [i for i in range(len(data) - 4) if data[i:i + 4] == b"op=\x05"]
    assert len(chunks) >= 3
    data[chunks[1] + 200:chunks[1] + 500] = bytes(300)
    p.write_bytes(bytes(data))
    with pytest.warns(TruncatedDataWarning) as rec:
        frames = list(read_frames(p))
    msgs = [str(r.message) for r in rec if issubclass(r.category, TruncatedDataWarning)]
    assert len(msgs) == 1 and says in msgs[0], msgs
    got = [next(j for j, im in enumerate(want) if np.array_equal(f.polar, im)) for f in frames]
    assert got == sorted(got) and len(set(got)) == len(got) and got[0] == 0 and got[-1] == 7
    assert len(got) >= 5 and [f.index for f in frames] == list(range(len(frames)))
    if compression == "bz2":
        # the warning counts the messages read from the records only, not those rosbags gave
        # before it stopped (it had said 6 of 6)
        import re

        n = int(re.search(r"(\d+) message\(s\) on /\S+ read from its records", msgs[0]).group(1))
        assert 1 <= n < len(frames), msgs[0]


def test_ros2_bag_of_compressed_messages_cut_short_is_one_line_not_every_message_dropped(tmp_path):
    """rosbag2's per-message compression (``compression_mode: MESSAGE`` in metadata.yaml): the
    database's pages hold the compressed bytes, which had all been dropped as undecodable, with a
    warning; now one error line says why the cut-short bag is not read. Its metadata's mode empty,
    the same bag reads from its pages."""
    pytest.importorskip("rosbags")
    from sonarkit.io.fls_rosbag import _compression

    d = tmp_path / "zbag"
    write_sonar_bag(d, n=4, ros1=False)
    db = next(d.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:-4096])
    assert _compression(d) == ""
    with pytest.warns(TruncatedDataWarning):
        assert len(list(read_frames(d))) >= 1
    meta = d / "metadata.yaml"
    meta.write_text(meta.read_text().replace("compression_format: ''", "compression_format: zstd")
                    .replace("compression_mode: ''", "compression_mode: MESSAGE"))
    assert _compression(d) == "zstd, message"
    with pytest.raises(FormatError, match=r"zbag: a ROS 2 bag whose database is cut short .* compressed \(zstd, message\)"):
        list(read_frames(d))
    # not cut short but refused by rosbags (a newer metadata version): rosbags' own reason, not
    # a guess at damage
    whole = tmp_path / "whole"
    write_sonar_bag(whole, n=2, ros1=False)
    wm = whole / "metadata.yaml"
    wm.write_text(wm.read_text().replace("compression_format: ''", "compression_format: zstd")
                  .replace("compression_mode: ''", "compression_mode: MESSAGE").replace("version: 9", "version: 99"))
    with pytest.raises(FormatError, match=r"whole: not a readable ROS bag .*version 99"):
        list(read_frames(whole))


def test_ros2_bag_with_its_database_cut_short_gives_whole_messages_and_one_warning(tmp_path):
    """SQLite fills what a cut took with zeros (200 bytes short: a frame came back with zeroed
    pixels, no warning) or refuses the database (a page short: 'malformed'); the messages are read
    from the leaf pages instead, each one whole."""
    pytest.importorskip("rosbags")
    import shutil

    src = tmp_path / "full_bag"
    want = _expected(write_sonar_bag(src, n=8, ros1=False, image_topic=True))
    db = next(src.glob("*.db3"))
    data = db.read_bytes()
    counts = []
    for cut in (200, 4096, 10000):
        d = tmp_path / f"cut{cut}"
        shutil.copytree(src, d)
        (d / db.name).write_bytes(data[:len(data) - cut])
        with pytest.warns(TruncatedDataWarning, match=r"cut\d+: a ROS 2 bag whose database is cut short") as rec:
            frames = list(read_frames(d))
        assert sum(issubclass(r.category, TruncatedDataWarning) for r in rec) == 1
        assert [f.index for f in frames] == list(range(len(frames)))
        for f, img in zip(frames, want):
            np.testing.assert_array_equal(f.polar, img)
        counts.append(len(frames))
    assert counts == sorted(counts, reverse=True) and counts[0] >= 6 and counts[-1] >= 1
    assert len(list(read_frames(src))) == 8                # the whole bag: rosbags, as before


def test_rosbag_not_a_bag_and_missing_package(tmp_path, monkeypatch):
    pytest.importorskip("rosbags")
    p = tmp_path / "junk.bag"
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 100)
    with pytest.raises(FormatError, match="junk.bag"):
        list(read_frames(p))
    import builtins
    real_import = builtins.__import__

    def no_rosbags(name, *a, **k):
        if name.startswith("rosbags"):
            raise ImportError(name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_rosbags)
    with pytest.raises(InputError, match=r"pip install 'sonarkit\[ros\]'"):
        list(read_frames(p))


def _fan_picture(h=480, w=320, apex=(160.0, 600.0), fov_deg=30.0, r_far=570.0, r_near=140.0, seed=0):
    """A fan-shaped picture: speckle 1..255 inside the fan, 0 outside."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    dx, dy = xx + 0.5 - apex[0], apex[1] - (yy + 0.5)
    d = np.hypot(dx, dy)
    b = np.degrees(np.arctan2(dx, dy))
    inside = (d >= r_near) & (d <= r_far) & (np.abs(b) <= fov_deg / 2)
    img = np.where(inside, rng.integers(1, 256, (h, w)), 0).astype(np.uint8)
    return img


def test_measure_fan_recovers_a_drawn_fan():
    from sonarkit.io.fls_image import measure_fan

    for apex, fov, rf, rn in (((160.0, 600.0), 30.0, 570.0, 140.0), ((160.0, 748.0), 24.4, 720.0, 290.0),
                              ((512.0, 820.0), 120.0, 800.0, 40.0)):
        w = 320 if fov < 90 else 1024
        h = 480 if fov < 90 else 820
        f = measure_fan(_fan_picture(h, w, apex, fov, rf, rn))
        assert f is not None, fov
        assert abs(f["fov_deg"] - fov) < 0.5, (fov, f)
        assert math.hypot(f["apex_px"][0] - apex[0], f["apex_px"][1] - apex[1]) < 0.01 * rf, (fov, f)
        assert abs(f["r_far_px"] - rf) < 0.01 * rf and abs(f["r_near_px"] - rn) < 0.02 * rf + 2, (fov, f)
    rng = np.random.default_rng(1)
    assert measure_fan(rng.integers(1, 256, (200, 300)).astype(np.uint8)) is None     # a full rectangle
    assert measure_fan(np.zeros((50, 50), np.uint8)) is None


def test_a_shared_sidecar_gives_way_to_the_pictures_own_fan(tmp_path, monkeypatch):
    """A shipped pattern sidecar (one geometry for a data set) on a frame with another range
    window: the measured fan is used, with a warning; a sidecar of the picture itself is kept."""
    import sonarkit.io.fls_image as fi

    shipped = tmp_path / "shipped"
    shipped.mkdir()
    (shipped / "set.json").write_text(json.dumps({"layout": "fan", "fov_deg": 30.0, "range_min_m": 1.2,
                                                  "range_max_m": 5.0, "apex_px": [160.0, 600.0],
                                                  "px_per_m": 114.0}))
    (shipped / "patterns.json").write_text(json.dumps({"patterns": [{"glob": "tank-*.png", "sidecar": "set.json"}]}))
    monkeypatch.setattr(fi, "SHIPPED_SIDECARS", shipped)
    same = tmp_path / "tank-1.png"
    other = tmp_path / "tank-2.png"
    _png(same, _fan_picture(apex=(160.0, 600.0), fov_deg=30.0, r_far=570.0, r_near=137.0))
    _png(other, _fan_picture(apex=(160.0, 748.0), fov_deg=24.4, r_far=720.0, r_near=290.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        f1 = read_image_frame(same)                       # agrees: no warning
    assert math.isclose(math.degrees(f1.fov), 30.0, rel_tol=1e-6)
    with pytest.warns(fi.FanMismatchWarning, match="tank-2.png.*measured fan is used"):
        f2 = read_image_frame(other)
    assert abs(math.degrees(f2.fov) - 24.4) < 0.5 and abs(f2.range_max - 5.0) < 1e-6
    assert abs(f2.geometry.apex_px[1] - 748.0) < 5
    # the picture's own sidecar is kept, with the warning
    (tmp_path / "tank-2.png.json").write_text(json.dumps({"layout": "fan", "fov_deg": 30.0, "range_max_m": 5.0,
                                                          "apex_px": [160.0, 600.0], "px_per_m": 114.0}))
    with pytest.warns(fi.FanMismatchWarning, match="is kept"):
        f3 = read_image_frame(other)
    assert math.isclose(math.degrees(f3.fov), 30.0, rel_tol=1e-6)


def test_real_aris_fans_agree_with_their_sidecars():
    from sonarkit.io.fls_image import FanMismatchWarning, measure_fan

    folder = real_file("aris", "boxes.json").parent
    for p in sorted(folder.glob("*.png")):
        with warnings.catch_warnings():
            warnings.simplefilter("error", FanMismatchWarning)
            read_image_frame(p)
    import cv2
    f = measure_fan(cv2.imread(str(folder / "marine-debris-aris3k-1022.png"), cv2.IMREAD_GRAYSCALE))
    assert abs(f["fov_deg"] - 24.4) < 0.5 and abs(f["apex_px"][1] - 748.2) < 5


def test_rosbag_image_topic_geometry_from_a_sidecar_beside_the_bag(tmp_path):
    """An Image topic's geometry as a picture's: BAG.json beside the bag, else the folder's
    geometry.json (ProjectedSonarImage topics carry their own)."""
    pytest.importorskip("rosbags")
    path = tmp_path / "s.bag"
    write_sonar_bag(path, ros1=True, image_topic=True)
    (tmp_path / "geometry.json").write_text(json.dumps({"layout": "polar", "fov_deg": 20, "range_max_m": 3}))
    im = list(read_frames(path, topic="/camera"))
    assert im[0].units == "m" and math.degrees(im[0].fov) == pytest.approx(20, abs=2)
    (tmp_path / "s.bag.json").write_text(json.dumps({"layout": "polar", "fov_deg": 40, "range_max_m": 3}))
    im = list(read_frames(path, topic="/camera"))
    assert math.degrees(im[0].fov) == pytest.approx(40, abs=3)
    son = list(read_frames(path, topic="/sonar"))                      # its own geometry
    assert son[0].polar.shape == (16, 40) and son[0].ranges[0] == pytest.approx(0.05, abs=1e-6)


def test_rosbag_sonar_topic_ignores_a_sidecar_meant_for_pictures(tmp_path):
    """A ProjectedSonarImage topic carries its own geometry: an unrelated (even invalid)
    geometry.json beside the bag, meant for the folder's pictures, is not read for it."""
    pytest.importorskip("rosbags")
    path = tmp_path / "s.bag"
    write_sonar_bag(path, ros1=True)
    (tmp_path / "geometry.json").write_text(json.dumps({"layout": "neither"}))
    assert len(list(read_frames(path))) == 3
    write_sonar_bag(tmp_path / "i.bag", ros1=True, image_topic=True)
    with pytest.raises(InputError, match="layout"):                  # but the Image topic needs it
        list(read_frames(tmp_path / "i.bag", topic="/camera"))
