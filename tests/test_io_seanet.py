"""Tests of the Tritech SeaNet reader/writer (sonarkit.io.seanet)."""

from __future__ import annotations

import math
import struct
import warnings
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sonarkit.core import Beam, FormatError, InputError, SensorSettings, TruncatedDataWarning, bin_ranges
from sonarkit.io import base, seanet

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "tritech"
SAMPLE = DATA / "90degree_scan_target_moving_in.V4LOG"
UNIT = 2 * math.pi / 6400          # one 1/16 gradian in radians


def sample_path() -> Path:
    if not SAMPLE.exists():
        pytest.skip(f"real SeaNet sample not available at {SAMPLE}")
    return SAMPLE


def synthetic_beams(n=40, n_bins=300, range_m=20.0, t0=1.6e9, seed=1):
    rng = np.random.default_rng(seed)
    ranges = bin_ranges(n_bins, range_m)
    st_ = SensorSettings(instrument="sim", range_m=range_m, n_bins=n_bins, step_deg=1.8)
    out = []
    # a sector sweep -60..+60 deg and back, 1.8 deg a step
    k = np.arange(n)
    tri = np.abs((k % 134) - 67) - 33.5
    for i in range(n):
        out.append(Beam(bearing=math.radians(tri[i] * 1.8), intensities=rng.integers(0, 256, n_bins).astype(np.uint8),
                        ranges=ranges, time=t0 + 0.05 * i, settings=st_))
    return out


def read_all(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error", TruncatedDataWarning)
        return list(seanet.read(path, **kw))


def assert_same_beams(a, b, *, times=True):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.intensities, y.intensities)
        assert x.bearing == y.bearing
        assert x.instrument_bearing_deg == y.instrument_bearing_deg
        assert x.settings.range_m == y.settings.range_m
        if times:
            assert (math.isnan(x.time) and math.isnan(y.time)) or x.time == y.time


# ------------------------------------------------------------------ the real sample

def test_real_sample_documented_facts():
    beams = read_all(sample_path())
    assert len(beams) == 468
    assert all(b.n_bins == 642 and b.intensities.dtype == np.uint8 for b in beams)
    assert all(b.settings.range_m == 10.0 and b.settings.n_bins == 642 for b in beams)
    assert all(b.settings.instrument == "tritech-seanet" for b in beams)
    assert beams[0].settings.step_deg == pytest.approx(3.6)
    assert beams[0].settings.extra["left_limit_deg"] == 135.0
    assert beams[0].settings.extra["right_limit_deg"] == 225.0
    assert beams[0].settings.db_per_count == pytest.approx(80 / 255)
    assert beams[0].settings.gain == pytest.approx(88 / 210)
    ib = np.array([b.instrument_bearing_deg for b in beams])
    # the head steps 3.6 deg from 187.2 deg, so it turns back one step inside the 135..225 limits
    assert ib.min() >= 135.0 - 3.6 - 1e-9 and ib.max() <= 225.0 + 1e-9
    assert ib.max() - ib.min() == pytest.approx(90.0)
    # back-and-forth sweep: the direction reverses at every limit, about every 25 beams
    d = np.diff(ib)
    moving = d[d != 0]
    reversals = int(np.count_nonzero(np.diff(np.sign(moving))))
    assert reversals >= 15
    assert set(np.round(np.abs(moving), 6)) == {3.6}
    # HdCtrl scanright is set exactly while the raw bearing grows (the bearing-sense evidence)
    for b0, b1 in zip(beams[:-1], beams[1:]):
        if b1.instrument_bearing_deg != b0.instrument_bearing_deg:
            assert b1.settings.extra["scanright"] == (b1.instrument_bearing_deg > b0.instrument_bearing_deg)
    # our convention: 180 deg is ahead, so the sector is about -45..+45 deg; every scanline has
    # HdCtrl invert set, and SeaNet mirrors such scanlines ("swaps the display left to right"),
    # so by default the bearing is mirrored: instrument 135 deg (left limit) is +45 deg here
    assert all(b.settings.extra["invert"] and b.settings.extra["bearings_mirrored"] for b in beams)
    ours = np.rad2deg([b.bearing for b in beams])
    np.testing.assert_allclose(ours, 180.0 - ib, atol=1e-9)
    # inverted=False overrides the bit: the raw mapping, instrument 135 deg is -45 deg
    plain = read_all(sample_path(), inverted=False)
    assert not any(b.settings.extra["bearings_mirrored"] for b in plain)
    np.testing.assert_allclose(np.rad2deg([b.bearing for b in plain]), ib - 180.0, atol=1e-9)
    # time stamps: 22 May 2005, about 0.094 s a beam, never going backwards
    t = np.array([b.time for b in beams])
    assert np.all(np.diff(t) > 0)
    assert 0.08 < np.median(np.diff(t)) < 0.11
    day = datetime.fromtimestamp(t[0], tz=timezone.utc)
    assert (day.year, day.month, day.day) == (2005, 5, 22)
    # byte offsets of the 688-byte records; one shared ranges array
    assert [b.offset for b in beams[:3]] == [61435, 61435 + 688, 61435 + 2 * 688]
    assert len({id(b.ranges) for b in beams}) == 1
    np.testing.assert_allclose(beams[0].ranges, bin_ranges(642, 10.0))


def test_real_sample_rewritten_records_are_byte_identical(tmp_path):
    src = sample_path()
    beams = read_all(src)
    out = tmp_path / "copy.v4log"
    seanet.write(out, beams)
    a, b = src.read_bytes(), out.read_bytes()
    ha, hb = struct.unpack("<32sIIIIIIIIdd", a[:80]), struct.unpack("<32sIIIIIIIIdd", b[:80])
    assert hb[4] == ha[4] == 468
    ra, rb = a[ha[3]:ha[5]], b[hb[3]:hb[5]]
    assert ra == rb
    assert_same_beams(beams, read_all(out))


def test_real_sample_truncated_mid_record(tmp_path):
    data = sample_path().read_bytes()
    cut = 61435 + 688 * 100 + 300
    p = tmp_path / "cut.V4LOG"
    p.write_bytes(data[:cut])
    with pytest.warns(TruncatedDataWarning, match=rf"at byte {61435 + 688 * 100};.* 100 beams"):
        beams = list(seanet.read(p))
    assert len(beams) == 100


def test_real_sample_chunk_boundaries():
    p = sample_path()
    assert_same_beams(read_all(p), read_all(p, chunk_size=4096))


# ------------------------------------------------------------------ round trips

@pytest.mark.parametrize("kind", ["v4log", "stream"])
def test_round_trip_synthetic(tmp_path, kind):
    beams = synthetic_beams()
    p = tmp_path / f"sim.{kind}"
    seanet.write(p, beams, kind=kind)
    back = read_all(p)
    assert len(back) == len(beams)
    for b, r in zip(beams, back):
        np.testing.assert_array_equal(r.intensities, b.intensities)
        assert r.n_bins == 300 and r.settings.n_bins == 300
        assert r.settings.range_m == 20.0
        assert abs(math.remainder(r.bearing - b.bearing, 2 * math.pi)) <= UNIT / 2 + 1e-12
        assert r.settings.step_deg == pytest.approx(1.8)
        if kind == "v4log":
            assert r.time == pytest.approx(b.time, abs=1e-5)
        else:
            assert math.isnan(r.time)
    assert len({id(r.ranges) for r in back}) == 1
    np.testing.assert_allclose(back[0].ranges, beams[0].ranges)
    # rewriting what was read gives the same file again
    p2 = tmp_path / f"again.{kind}"
    seanet.write(p2, back, kind=kind)
    if kind == "stream":
        assert p2.read_bytes() == p.read_bytes()
    assert_same_beams(back, read_all(p2))


def test_written_v4log_header(tmp_path):
    beams = synthetic_beams(n=7)
    p = tmp_path / "h.v4log"
    seanet.write(p, beams)
    data = p.read_bytes()
    h = struct.unpack("<32sIIIIIIIIdd", data[:80])
    assert h[0].startswith(b"SeaNetV4 Log File V1") and h[0][31:] == b"\x1a"
    assert h[4] == 7
    idx = np.frombuffer(data[h[7]:h[8]], "<u4")
    assert list(idx) == [b.offset for b in read_all(p)]
    assert seanet.ole_to_unix(h[9]) == pytest.approx(beams[0].time, abs=1e-5)
    assert seanet.ole_to_unix(h[10]) == pytest.approx(beams[-1].time, abs=1e-5)


def test_stream_packet_framing(tmp_path):
    beams = synthetic_beams(n=3, n_bins=100)
    p = tmp_path / "s.seanet"
    seanet.write(p, beams, kind="stream")
    data = p.read_bytes()
    total = 45 + 100
    assert len(data) == 3 * total
    pkt = data[:total]
    assert pkt[0:1] == b"@" and pkt[-1:] == b"\n"
    assert int(pkt[1:5], 16) == struct.unpack_from("<H", pkt, 5)[0] == total - 6
    assert pkt[10] == 2 and pkt[7] == pkt[12]
    assert struct.unpack_from("<H", pkt, 13)[0] == 31 + 100
    assert struct.unpack_from("<H", pkt, 42)[0] == 100
    np.testing.assert_array_equal(np.frombuffer(pkt[44:-1], np.uint8), beams[0].intensities)


def test_nan_times_and_time_resolution(tmp_path):
    beams = synthetic_beams(n=4)
    beams[1].time = math.nan
    p = tmp_path / "t.v4log"
    seanet.write(p, beams)
    back = read_all(p)
    assert math.isnan(back[1].time)
    assert back[3].time == pytest.approx(beams[3].time, abs=1e-5)


# ------------------------------------------------------------------ bearing convention

def test_bearing_convention_defaults(tmp_path):
    rng = np.zeros(10, np.uint8)
    r = bin_ranges(10, 5.0)
    s = SensorSettings(range_m=5.0)
    beams = [Beam(bearing=math.radians(a), intensities=rng, ranges=r, settings=s) for a in (0.0, 30.0, -90.0, 179.0)]
    p = tmp_path / "b.v4log"
    seanet.write(p, beams)
    back = read_all(p)
    # ahead = 180 deg (3200) on the head, clockwise (starboard) = growing raw bearing
    assert [b.instrument_bearing_deg for b in back] == pytest.approx([180.0, 210.0, 90.0, 359.0], abs=360 / 6400 / 2)
    assert round(back[1].instrument_bearing_deg * 6400 / 360) == 3733   # 3200 + 30 deg of 1/16 gradian
    assert back[1].bearing == pytest.approx(math.radians(30.0), abs=UNIT / 2)
    assert back[2].bearing == pytest.approx(math.radians(-90.0), abs=UNIT / 2)


def test_bearing_options_inverted_and_zero_offset(tmp_path):
    beams = synthetic_beams(n=10)
    p = tmp_path / "inv.v4log"
    seanet.write(p, beams, inverted=True, zero_offset_deg=90.0)
    same = read_all(p, inverted=True, zero_offset_deg=90.0)
    for b, r in zip(beams, same):
        assert abs(math.remainder(r.bearing - b.bearing, 2 * math.pi)) <= UNIT / 2 + 1e-12
        # instrument bearing = zero - ours (mirrored)
        expect = (90.0 - math.degrees(b.bearing)) % 360.0
        assert abs(math.remainder(r.instrument_bearing_deg - expect, 360.0)) <= 360 / 6400 / 2 + 1e-9
    plain = read_all(p)
    for r_inv, r in zip(same, plain):
        assert r.instrument_bearing_deg == r_inv.instrument_bearing_deg
        assert math.remainder(r.bearing - math.radians(r.instrument_bearing_deg - 180.0), 2 * math.pi) == pytest.approx(0, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False),
       st.floats(min_value=0.0, max_value=359.0), st.booleans())
def test_bearing_quantisation_property(bearing, zero, inverted):
    raw = seanet.to_raw_bearing(bearing, zero, inverted)
    assert 0 <= raw < 6400
    back = seanet._bearing_table(zero, inverted)[raw]
    assert -math.pi <= back < math.pi
    assert abs(math.remainder(back - bearing, 2 * math.pi)) <= UNIT / 2 + 1e-9


# ------------------------------------------------------------------ packet streams

def _garbage_stream(packets):
    junk = [b"", b"\x00\xff\x13garbage", b"@", b"@12", b"@00G1\x01\x00", b"@0010\x11\x00xxxxxx",
            b"\n\n@@@@", bytes(range(256))]
    # an mtAlive packet (type 4, 22 bytes): a well-framed packet of another type
    alive = b"@0010\x10\x00\x02\xff\x0b\x04\x80\x02" + bytes(8) + b"\n"
    assert len(alive) == 22
    out = bytearray()
    offsets = []
    for i, pk in enumerate(packets):
        out += junk[i % len(junk)]
        if i % 3 == 1:
            out += alive
        offsets.append(len(out))
        out += pk
    out += b"trailing junk \x00\x01"
    return bytes(out), offsets


def test_stream_resynchronises_after_garbage(tmp_path):
    beams = synthetic_beams(n=25, n_bins=64)
    clean = tmp_path / "clean.seanet"
    seanet.write(clean, beams, kind="stream")
    data = clean.read_bytes()
    size = 45 + 64
    packets = [data[i:i + size] for i in range(0, len(data), size)]
    dirty_bytes, offsets = _garbage_stream(packets)
    dirty = tmp_path / "dirty.seanet"
    dirty.write_bytes(b"\x17\x42 leading garbage " + dirty_bytes)
    a = read_all(clean)
    # what was skipped (garbage, not the well-framed mtAlive packets) is told in ONE warning
    alive = len([i for i in range(25) if i % 3 == 1]) * 22
    skipped = dirty.stat().st_size - len(data) - alive
    for chunk in (1 << 16, 4096):          # small chunks put packets across chunk boundaries
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            b = list(seanet.read(dirty, chunk_size=chunk))
        assert_same_beams(a, b)
        msgs = [str(w.message) for w in rec]
        assert len(msgs) == 1, msgs
        assert f"{skipped} bytes skipped in " in msgs[0] and "25 beams returned in all" in msgs[0]
        assert msgs[0].endswith("first skipped region at byte 0; 0 beams were read before it")
    lead = len(b"\x17\x42 leading garbage ")
    assert [x.offset for x in b] == [lead + o for o in offsets]
    assert seanet.sniff(dirty.read_bytes()[:4096])


def test_stream_truncated_mid_packet(tmp_path):
    beams = synthetic_beams(n=6, n_bins=200)
    p = tmp_path / "s.seanet"
    seanet.write(p, beams, kind="stream")
    data = p.read_bytes()
    size = 245
    cut = tmp_path / "cut.seanet"
    cut.write_bytes(data[:4 * size + 100])
    with pytest.warns(TruncatedDataWarning, match=rf"cut\.seanet: file ends inside a packet at byte {4 * size};"):
        got = list(seanet.read(cut))
    assert_same_beams(got, read_all(p)[:4])


def test_stream_truncated_warns_once(tmp_path):
    beams = synthetic_beams(n=3, n_bins=100)
    p = tmp_path / "s.seanet"
    seanet.write(p, beams, kind="stream")
    p.write_bytes(p.read_bytes()[:-10])
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        got = list(seanet.read(p))
    assert len(got) == 2
    assert len([w for w in rec if issubclass(w.category, TruncatedDataWarning)]) == 1


# ------------------------------------------------------------------ truncated / corrupt V4LOG

def test_v4log_truncated_mid_record(tmp_path):
    beams = synthetic_beams(n=10, n_bins=100)
    p = tmp_path / "a.v4log"
    seanet.write(p, beams)
    full = read_all(p)
    rec = 46 + 100
    off7 = full[7].offset
    assert full[8].offset - off7 == rec
    cut = tmp_path / "cut.v4log"
    cut.write_bytes(p.read_bytes()[:off7 + 50])
    with pytest.warns(TruncatedDataWarning, match=rf"at byte {off7}; 7 beams were read before it"):
        got = list(seanet.read(cut))
    assert_same_beams(got, full[:7])


def test_v4log_truncated_at_record_boundary(tmp_path):
    beams = synthetic_beams(n=10, n_bins=100)
    p = tmp_path / "a.v4log"
    seanet.write(p, beams)
    full = read_all(p)
    cut = tmp_path / "cut.v4log"
    cut.write_bytes(p.read_bytes()[:full[5].offset])
    with pytest.warns(TruncatedDataWarning, match=r"after 5 of 10 records"):
        got = list(seanet.read(cut))
    assert len(got) == 5


def test_v4log_corrupt_record_length(tmp_path):
    beams = synthetic_beams(n=6, n_bins=100)
    p = tmp_path / "a.v4log"
    seanet.write(p, beams)
    full = read_all(p)
    data = bytearray(p.read_bytes())
    struct.pack_into("<H", data, full[3].offset, 3)
    p.write_bytes(bytes(data))
    with pytest.warns(TruncatedDataWarning, match=rf"corrupt V4LOG record \(length 3\) at byte {full[3].offset}; "
                                                  rf"3 beams were read before it; in all 1 corrupt region.*5 beams returned"):
        got = list(seanet.read(p))
    # the reader resynchronises on the next two records that follow each other: only the
    # corrupt record is lost
    assert_same_beams(got, full[:3] + full[4:])


def test_v4log_skips_other_message_types(tmp_path):
    beams = synthetic_beams(n=4, n_bins=50)
    p = tmp_path / "a.v4log"
    seanet.write(p, beams)
    full = read_all(p)
    data = p.read_bytes()
    h = list(struct.unpack("<32sIIIIIIIIdd", data[:80]))
    # an mtVersionData-like record (type 1, 26 bytes) between the 2nd and 3rd scanline
    other = struct.pack("<Hd", 26, h[9]) + bytes([2, 255, 1, 0x80, 2]) + bytes(11)
    cut = full[2].offset
    end = h[5]
    new = bytearray(data[:cut] + other + data[cut:end])
    h[4] += 1
    h[5] = h[6] = h[7] = h[8] = len(new)
    new[:80] = struct.pack("<32sIIIIIIIIdd", *h)
    q = tmp_path / "b.v4log"
    q.write_bytes(bytes(new))
    got = read_all(q)
    assert_same_beams(got, full)
    assert got[2].offset == cut + 26


# ------------------------------------------------------------------ not SeaNet

@pytest.mark.parametrize("content", [
    b"",
    np.random.default_rng(5).integers(0, 256, 100_000).astype(np.uint8).tobytes(),
    b"time;ip;port;data\n2017.11.02 09:00:03.1;10.0.0.1;4002;40 30 30\n" * 50,
    b"SeaNet is a nice program\n",
])
def test_not_seanet_raises_format_error(tmp_path, content):
    p = tmp_path / "x.v4log"
    p.write_bytes(content)
    with pytest.raises(FormatError) as exc:
        seanet.read(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: not a SeaNet") and "\n" not in msg
    assert not seanet.sniff(content[:4096])


def test_missing_file_is_input_error(tmp_path):
    from sonarkit.core import InputError
    with pytest.raises(InputError, match="no such file"):
        seanet.read(tmp_path / "nope.v4log")


# ------------------------------------------------------------------ 4-bit data

def test_four_bit_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    beams = synthetic_beams(n=8, n_bins=120)
    for b in beams:
        b.intensities = (rng.integers(0, 16, 120) * 17).astype(np.uint8)
    for kind in ("v4log", "stream"):
        p = tmp_path / f"nib.{kind}"
        seanet.write(p, beams, kind=kind, bits=4)
        back = read_all(p)
        assert len(back) == 8
        for b, r in zip(beams, back):
            np.testing.assert_array_equal(r.intensities, b.intensities)
            assert r.settings.n_bins == 120 and r.settings.extra["bits"] == 4
            assert r.settings.extra["dbytes"] == 60
            assert r.settings.extra["adc8on"] is False


def test_four_bit_nibble_order(tmp_path):
    beams = synthetic_beams(n=1, n_bins=4)
    beams[0].intensities = np.array([17, 255, 0, 34], np.uint8)
    p = tmp_path / "n.seanet"
    seanet.write(p, beams, kind="stream", bits=4)
    pkt = p.read_bytes()
    assert pkt[44:46] == bytes([0x1F, 0x02])       # first bin in the high nibble
    assert struct.unpack_from("<H", pkt, 18)[0] & 1 == 0
    np.testing.assert_array_equal(read_all(p)[0].intensities, [17, 255, 0, 34])
    np.testing.assert_array_equal(read_all(p, nibble_order="low_first")[0].intensities, [255, 17, 34, 0])
    # dB scale of expanded 4-bit data follows the ADSpan window
    s = read_all(p)[0].settings
    assert s.db_per_count == pytest.approx(s.extra["ad_span_db"] / 255)


# ------------------------------------------------------------------ registry, sniff, laziness

def test_registered_and_sniffed(tmp_path):
    fmt = base._REGISTRY["seanet"]
    assert fmt.read is seanet.read and fmt.write is seanet.write
    assert ".v4log" in fmt.extensions
    beams = synthetic_beams(n=3)
    p = tmp_path / "a.v4log"
    q = tmp_path / "a.seanet"
    seanet.write(p, beams)
    seanet.write(q, beams, kind="stream")
    assert seanet.sniff(p.read_bytes()[:4096])
    assert seanet.sniff(q.read_bytes()[:4096])
    assert seanet.sniff(b"junk" + q.read_bytes()[:300])      # cut-off packet in the head
    assert not seanet.sniff(b"BR\x00\x00" + bytes(100))
    assert base.detect_format(p) == "seanet"      # every format module exists: no excuse
    assert base.detect_format(q) == "seanet"


@pytest.mark.parametrize("kind", ["stream", "v4log"])
def test_read_is_lazy(tmp_path, kind):
    """After the first beam only the first chunk may have been read: bytes changed in the file
    afterwards, far beyond that chunk, must show in the later beams (an eager reader, which read
    the whole file before yielding, would return the old bytes)."""
    beams = synthetic_beams(n=200, n_bins=50)
    p = tmp_path / f"a.{kind}"
    seanet.write(p, beams, kind=kind)
    offsets = [b.offset for b in read_all(p)]
    it = seanet.read(p, chunk_size=4096)
    first = next(it)
    np.testing.assert_array_equal(first.intensities, beams[0].intensities)
    assert first.offset == offsets[0]
    k = 150                                   # beam 150 lies well beyond the first 4 KiB
    assert offsets[k] > 3 * 4096
    bins_at = offsets[k] + (44 if kind == "stream" else 46)
    with open(p, "r+b") as fh:
        fh.seek(bins_at)
        fh.write(bytes(range(50)))
    rest = list(it)
    assert len(rest) == 199
    np.testing.assert_array_equal(rest[k - 1].intensities, np.arange(50))
    np.testing.assert_array_equal(rest[k - 2].intensities, beams[k - 1].intensities)


# ------------------------------------------------------------------ spliced UDP captures, invert bit

def _nmea(body: bytes) -> bytes:
    cs = 0
    for c in body:
        cs ^= c
    return b"$" + body + b"*%02X\r\n" % cs


def _spliced_capture(packets, rng, bad_checksum=False, clean_first=False):
    """Packets cut into datagrams at random points with position sentences between the
    datagrams and between packets, as a UDP hub logs two streams into one file."""
    out = bytearray()
    n_inside = 0
    for i, pk in enumerate(packets):
        if clean_first and i == 0:
            out += pk
            continue
        if i % 4 == 0:
            out += _nmea(b"GPGGA,120000.%02d,6325.1,N,01023.2,E,1,08,0.9,%d.0,M,,M,," % (i % 100, i))
        cuts = sorted(rng.choice(np.arange(8, len(pk) - 1), size=int(rng.integers(1, 4)), replace=False))
        prev = 0
        for c in cuts:
            out += pk[prev:c]
            s = _nmea(b"GPHDT,%d.5,T" % (i * 7 % 360))
            if bad_checksum:
                s = s[:-4] + (b"00" if s[-4:-2] != b"00" else b"11") + b"\r\n"
            out += s
            n_inside += 1
            prev = c
        out += pk[prev:]
    return bytes(out), n_inside


def test_spliced_sentences_inside_packets_are_recovered(tmp_path):
    beams = synthetic_beams(n=40, n_bins=300)
    clean = tmp_path / "clean.seanet"
    seanet.write(clean, beams, kind="stream")
    data = clean.read_bytes()
    size = 45 + 300
    packets = [data[i:i + size] for i in range(0, len(data), size)]
    mixed, n_inside = _spliced_capture(packets, np.random.default_rng(5))
    p = tmp_path / "hub.seanet"
    p.write_bytes(mixed)
    for chunk in (1 << 16, 4096):
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            got = list(seanet.read(p, chunk_size=chunk))
        assert_same_beams(read_all(clean), got, times=False)
        msgs = [str(w.message) for w in rec]
        assert len(msgs) == 1, msgs
        assert "40 packet(s) recovered by taking out" in msgs[0]
        assert "40 beams returned in all" in msgs[0]


def test_spliced_sentences_with_bad_checksums_are_not_trusted(tmp_path):
    beams = synthetic_beams(n=12, n_bins=300)
    clean = tmp_path / "clean.seanet"
    seanet.write(clean, beams, kind="stream")
    data = clean.read_bytes()
    size = 45 + 300
    packets = [data[i:i + size] for i in range(0, len(data), size)]
    mixed, _ = _spliced_capture(packets, np.random.default_rng(6), bad_checksum=True, clean_first=True)
    p = tmp_path / "bad.seanet"
    p.write_bytes(mixed)
    with pytest.warns(TruncatedDataWarning, match=r"11 corrupt packet\(s\) dropped.*1 beams returned in all"):
        got = list(seanet.read(p))
    assert_same_beams(read_all(clean)[:1], got, times=False)
    # with every packet spliced by sentences that fail their checksum it is not a SeaNet stream
    mixed, _ = _spliced_capture(packets, np.random.default_rng(6), bad_checksum=True)
    p.write_bytes(mixed)
    with pytest.raises(FormatError, match="not a SeaNet"):
        seanet.read(p)


def test_a_spliced_packet_framed_by_chance_is_still_recovered(tmp_path):
    """A sentence spliced into a packet whose byte at the declared end happens to be a line feed:
    the packet looks framed, but the whole sentence inside gives it away and it is taken out (it
    came back with the sentence in its bins, the rest shifted: 6 of 325 spliced real packets)."""
    beams = synthetic_beams(n=3, n_bins=100)
    clean = tmp_path / "c.seanet"
    seanet.write(clean, beams, kind="stream")
    data = bytearray(clean.read_bytes())
    size = 145
    s = _nmea(b"GPHDT,12.5,T")
    pk = bytearray(data[size:2 * size])
    pk[size - 1 - len(s)] = 0x0A                 # the bin that the sentence pushes to the declared end
    data[size:2 * size] = pk
    clean.write_bytes(bytes(data))
    spliced = bytes(pk[:60]) + s + bytes(pk[60:])
    assert spliced[size - 1] == 0x0A                                   # framed by chance
    p = tmp_path / "s.seanet"
    p.write_bytes(bytes(data[:size]) + spliced + bytes(data[2 * size:]))
    with pytest.warns(TruncatedDataWarning, match=r"1 packet\(s\) recovered by taking out 18 bytes"):
        got = list(seanet.read(p))
    assert_same_beams(read_all(clean), got, times=False)


def test_a_whole_sentence_in_good_bins_is_left_alone(tmp_path):
    """Bins that happen to spell a valid NMEA sentence in a well-framed packet, with the next
    packet's byte where a recovery would end being a line feed: the packet is kept as framed
    (the next packet follows it), and no recovery mixes the two (a review's case)."""
    beams = synthetic_beams(n=4, n_bins=100)
    for b in beams:
        b.intensities[:] = np.clip(b.intensities, 11, 255)
    s = _nmea(b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,")
    beams[1].intensities[20:20 + len(s)] = np.frombuffer(s, np.uint8)
    beams[2].intensities[len(s) - 1 - seanet._PKT_HEAD] = 10
    p = tmp_path / "b.seanet"
    seanet.write(p, beams, kind="stream")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = list(seanet.read(p))
    assert len(got) == 4 and all(np.array_equal(a.intensities, b.intensities) for a, b in zip(beams, got))


@pytest.mark.parametrize("cut, after", [(-1, b""), (60, b"\x00\x00"), (60, b"$GPZDA,1*00\r\n"), (-1, b"$GPHD")])
def test_spliced_packet_before_its_terminator_or_followed_by_garbage_is_recovered(tmp_path, cut, after):
    """A sentence spliced just before a packet's final line feed, and a spliced packet followed by
    garbage (two NULs, a sentence with a bad checksum, a cut-off one) rather than the next packet:
    recovered (a second review's cases)."""
    beams = synthetic_beams(n=4, n_bins=100)
    for b in beams:
        b.intensities[:] = np.clip(b.intensities, 11, 255)
    clean = tmp_path / "c.seanet"
    seanet.write(clean, beams, kind="stream")
    data = clean.read_bytes()
    size = 145
    pk = data[size:2 * size]
    k = len(pk) - 1 if cut < 0 else cut
    spliced = pk[:k] + _nmea(b"GPHDT,12.5,T") + pk[k:] + after
    p = tmp_path / "s.seanet"
    p.write_bytes(data[:size] + spliced + data[2 * size:])
    for chunk in (1 << 16, 64, 150, 333):
        with pytest.warns(TruncatedDataWarning, match=r"1 packet\(s\) recovered"):
            got = list(seanet.read(p, chunk_size=chunk))
        assert_same_beams(read_all(clean), got, times=False)


@pytest.mark.parametrize("after", [b"x" * 65 + b"\n" + b"x" * 134, b"\x00" * 10, b"$GPGGA,1,2,3,4*00" + b"x" * 47 + b"\r\n"])
def test_a_good_packet_spelling_a_sentence_followed_by_garbage_is_kept(tmp_path, after):
    """A well-framed packet whose bins spell a valid sentence, followed by garbage rather than the
    next packet: kept as framed, not re-read without the 'sentence' (a third review's cases)."""
    beams = synthetic_beams(n=4, n_bins=100)
    for b in beams:
        b.intensities[:] = np.clip(b.intensities, 11, 255)
    s = _nmea(b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,")
    beams[1].intensities[20:20 + len(s)] = np.frombuffer(s, np.uint8)
    if len(after) < len(s):           # a re-reading without the 'sentence' would end on a line feed
        beams[2].intensities[len(s) - 1 - len(after) - seanet._PKT_HEAD] = 10
    clean = tmp_path / "c.seanet"
    seanet.write(clean, beams, kind="stream")
    data = clean.read_bytes()
    size = 145
    p = tmp_path / "g.seanet"
    p.write_bytes(data[:2 * size] + after + data[2 * size:])
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        got = list(seanet.read(p))
    assert_same_beams(read_all(clean), got, times=False)


def test_spliced_packet_missing_a_byte_is_dropped(tmp_path):
    beams = synthetic_beams(n=3, n_bins=100)
    clean = tmp_path / "c.seanet"
    seanet.write(clean, beams, kind="stream")
    data = clean.read_bytes()
    size = 145
    pk = data[size:2 * size]
    broken = pk[:60] + _nmea(b"GPHDT,12.5,T") + pk[61:]        # sentence in, one bin lost
    p = tmp_path / "b.seanet"
    p.write_bytes(data[:size] + broken + data[2 * size:])
    with pytest.warns(TruncatedDataWarning, match=r"1 corrupt packet\(s\) dropped"):
        got = list(seanet.read(p))
    assert_same_beams([b for i, b in enumerate(read_all(clean)) if i != 1], got, times=False)


def test_invert_bit_mirrors_by_default_and_the_option_overrides(tmp_path):
    beams = synthetic_beams(n=10)
    for b in beams:
        b.settings = b.settings.replace(instrument="tritech-seanet", extra={
            "hdctrl": seanet.HDCTRL["adc8on"] | seanet.HDCTRL["invert"] | seanet.HDCTRL["cont"]})
    p = tmp_path / "inv.v4log"
    seanet.write(p, beams)                      # inverted=None: mirrored by the beams' bit
    raw = np.array([b.instrument_bearing_deg for b in read_all(p, inverted=False)])
    expect_raw = (180.0 - np.rad2deg([b.bearing for b in beams])) % 360.0
    assert np.all(np.abs((raw - expect_raw + 180) % 360 - 180) <= 360 / 6400 / 2 + 1e-9)
    back = read_all(p)
    for b, r in zip(beams, back):
        assert r.settings.extra["invert"] is True and r.settings.extra["bearings_mirrored"] is True
        assert abs(math.remainder(r.bearing - b.bearing, 2 * math.pi)) <= UNIT / 2 + 1e-12
    forced = read_all(p, inverted=True)
    assert [r.bearing for r in forced] == [r.bearing for r in back]
    plain = read_all(p, inverted=False)
    for r, q in zip(back, plain):
        assert q.settings.extra["bearings_mirrored"] is False
        assert math.remainder(q.bearing + r.bearing, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    # written back as read: the same bytes
    p2 = tmp_path / "again.v4log"
    seanet.write(p2, back)
    assert p2.read_bytes()[80:] == p.read_bytes()[80:]
    with pytest.raises(InputError, match="inverted"):
        seanet.read(p, inverted="yes")


def test_float_intensities_are_clipped(tmp_path):
    r = bin_ranges(4, 2.0)
    b = Beam(bearing=0.0, intensities=np.array([-5.0, 10.4, 254.6, 999.0]), ranges=r,
             settings=SensorSettings(range_m=2.0))
    p = tmp_path / "f.v4log"
    seanet.write(p, [b])
    np.testing.assert_array_equal(read_all(p)[0].intensities, [0, 10, 255, 255])


def test_v4log_misframed_record_resynchronises_with_warning(tmp_path):
    beams = synthetic_beams(n=6, n_bins=100)
    p = tmp_path / "a.v4log"
    seanet.write(p, beams)
    full = read_all(p)
    data = bytearray(p.read_bytes())
    struct.pack_into("<H", data, full[3].offset, 146 + 54)      # claims 54 bytes too many
    p.write_bytes(bytes(data))
    with pytest.warns(TruncatedDataWarning, match=rf"corrupt V4LOG record .* at byte {full[3].offset + 200}"):
        got = list(seanet.read(p))
    # record 3 swallowed the head of record 4; the reader picks up again at record 5
    assert_same_beams(got, full[:4] + full[5:])


def test_v4log_resynchronises_past_garbage_in_the_real_sample(tmp_path):
    """200 bytes of garbage written over the middle of the real V4LOG sample: the records they
    hit are lost, every other beam is read back, and one warning says what was skipped."""
    from conftest import real_file

    src = real_file("tritech", "90degree_scan_target_moving_in.V4LOG")
    full = list(seanet.read(src))
    data = bytearray(src.read_bytes())
    k = len(full) // 2
    at = full[k].offset + 5
    data[at:at + 200] = np.random.default_rng(3).integers(0, 256, 200, dtype=np.uint8).tobytes()
    p = tmp_path / "garbled.v4log"
    p.write_bytes(bytes(data))
    with pytest.warns(TruncatedDataWarning, match=r"corrupt V4LOG record") as rec:
        got = list(seanet.read(p))
    assert len([w for w in rec if issubclass(w.category, TruncatedDataWarning)]) == 1
    hit = [b for b in full if b.offset < at + 200 and b.offset + 31 + 15 + len(b.intensities) > at]
    assert 1 <= len(hit) <= 2
    kept = [b for b in full if all(b is not h for h in hit)]
    assert len(got) == len(kept)
    assert_same_beams(got, kept)
