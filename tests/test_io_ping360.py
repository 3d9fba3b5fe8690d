"""Ping360 raw ping-protocol streams and PingViewer sensor logs (sonarkit.io.ping360 / pingviewer)."""

from __future__ import annotations

import math
import re
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
from brping import PingMessage, PingParser, definitions  # a hard dependency (pyproject.toml)
from hypothesis import given, settings, strategies as st

from sonarkit.core import Beam, FormatError, SensorSettings, TruncatedDataWarning, bin_ranges
from sonarkit.io import base, ping360, pingviewer


DATA_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "ping360"
SAMPLE = DATA_DIR / "sector-201-251grad.ping360.bin"
DECODED = DATA_DIR / "test_ping_log.decoded"

DD_FIELDS = ("mode", "gain_setting", "angle", "transmit_duration", "sample_period",
             "transmit_frequency", "number_of_samples", "data_length")
ADD_FIELDS = ("mode", "gain_setting", "angle", "transmit_duration", "sample_period",
              "transmit_frequency", "start_angle", "stop_angle", "num_steps", "delay",
              "number_of_samples", "data_length")


@pytest.fixture(scope="module")
def sample_bytes() -> bytes:
    if not SAMPLE.exists():
        pytest.skip(f"real Ping360 sample not available at {SAMPLE}")
    return SAMPLE.read_bytes()


# ------------------------------------------------------------------------------------------
# helpers


def brping_messages(data: bytes) -> list[dict]:
    """Messages found by bluerobotics-ping's own byte-at-a-time parser."""
    parser = PingParser()
    out = []
    for b in data:
        if parser.parse_byte(b) == PingParser.NEW_MESSAGE:
            m = parser.rx_msg
            d = {"message_id": m.message_id, "src": m.src_device_id, "dst": m.dst_device_id}
            names = m.payload_dict[m.message_id]["field_names"]
            for name in names:
                v = getattr(m, name)
                d[name] = bytes(v) if isinstance(v, (bytes, bytearray)) else v
            out.append(d)
    return out


def framer_messages(data: bytes, chunk_size: int = 1 << 20) -> list[dict]:
    out = []
    for _off, mid, src, dst, payload in ping360.iter_messages(data, chunk_size=chunk_size):
        d = {"message_id": mid, "src": src, "dst": dst}
        fields = ping360.decode_payload(mid, payload)
        if fields is not None:
            d.update(fields)
        out.append(d)
    return out


def brping_device_data(angle, data, *, auto=False, **kw) -> bytes:
    """A message packed by bluerobotics-ping (independent of our encoder)."""
    m = PingMessage(definitions.PING360_AUTO_DEVICE_DATA if auto else definitions.PING360_DEVICE_DATA)
    fields = dict(mode=1, gain_setting=1, angle=angle, transmit_duration=20, sample_period=80,
                  transmit_frequency=740, number_of_samples=len(data), data_length=len(data))
    if auto:
        fields.update(start_angle=100, stop_angle=300, num_steps=2, delay=5)
    fields.update(kw)
    for k, v in fields.items():
        setattr(m, k, v)
    m.data = bytearray(data)
    m.src_device_id = 2
    m.dst_device_id = 0
    return bytes(m.pack_msg_data())


def read_all(path, **kw):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        beams = list(ping360.read(path, **kw))
    return beams, [x for x in w if issubclass(x.category, TruncatedDataWarning)]


def read_all_pv(path, **kw):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        beams = list(pingviewer.read(path, **kw))
    return beams, [x for x in w if issubclass(x.category, TruncatedDataWarning)]


def message_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of consecutive messages of a clean stream, walking the lengths."""
    spans, i = [], 0
    while i < len(data):
        n = struct.unpack_from("<H", data, i + 2)[0]
        spans.append((i, i + 10 + n))
        i += 10 + n
    return spans


def synthetic_beams(n=12, n_bins=300, sample_period=120, sound_speed=1500.0, seed=0, step=3):
    rng = np.random.default_rng(seed)
    res = sample_period * 25e-9 * sound_speed / 2
    ranges = bin_ranges(n_bins, n_bins * res)
    beams = []
    for i in range(n):
        grad = (390 + i * step) % 400
        s = SensorSettings(instrument="ping360", frequency_hz=760e3, gain=2.0,
                           sound_speed=sound_speed,
                           extra={"mode": 1, "gain_setting": 2, "transmit_duration": 33})
        beams.append(Beam(bearing=grad * math.pi / 200,
                          intensities=rng.integers(0, 256, n_bins, dtype=np.uint8),
                          ranges=ranges, time=10.0 + 0.25 * i, settings=s))
    return beams


# ------------------------------------------------------------------------------------------
# the real sample


def test_real_sample_beams(sample_bytes):
    beams, w = read_all(SAMPLE)
    assert not w
    assert len(beams) == 100
    grads = [round(b.instrument_bearing_deg / 0.9) for b in beams]
    assert grads == list(range(201, 252)) + list(range(250, 201, -1))
    ib = np.array([b.instrument_bearing_deg for b in beams])
    assert ib.min() == pytest.approx(180.9) and ib.max() == pytest.approx(225.9)
    assert ib[0] == pytest.approx(180.9) and ib[50] == pytest.approx(225.9)
    # bearing: radians, clockwise, 0 = ahead
    np.testing.assert_allclose([b.bearing for b in beams], np.array(grads) * math.pi / 200)
    # 99 pings of 1200 samples; the angle-202 reply carries only 2 samples
    n_bins = [b.n_bins for b in beams]
    assert n_bins.count(1200) == 99 and n_bins[1] == 2
    res = 88 * 25e-9 * 1500 / 2
    b0 = beams[0]
    assert b0.intensities.dtype == np.uint8
    np.testing.assert_allclose(b0.ranges, (np.arange(1200) + 0.5) * res)
    assert b0.ranges is beams[2].ranges            # shared cached array
    assert math.isnan(b0.time)
    s = b0.settings
    assert s.instrument == "ping360" and s.n_bins == 1200
    assert s.range_m == pytest.approx(1200 * res) and s.range_m == pytest.approx(1.98)
    assert s.frequency_hz == 750e3 and s.gain == 0
    assert s.db_per_count == pytest.approx(80 / 255)
    assert s.extra["sample_period"] == 88 and s.extra["transmit_duration"] == 11
    assert s.extra["mode"] == 1 and s.extra["gain_setting"] == 0
    assert s.step_deg is None and beams[5].settings.step_deg == pytest.approx(0.9)
    # offsets are the byte offsets of the messages
    spans = message_spans(sample_bytes)
    assert [b.offset for b in beams] == [a for a, _ in spans]
    assert all(sample_bytes[b.offset:b.offset + 2] == b"BR" for b in beams)


def test_real_sample_matches_decoded_text(sample_bytes):
    if not DECODED.exists():
        pytest.skip(f"decoded text sample not available at {DECODED}")
    text = DECODED.read_bytes().decode("latin-1")
    angles = [int(a) for a in re.findall(r"\n  - angle: (\d+)", text)]
    datas = re.findall(r"\n  - data: \[([^\]]*)\]", text)
    periods = [int(a) for a in re.findall(r"\n  - sample_period: (\d+)", text)]
    beams = list(ping360.read(SAMPLE))
    assert len(angles) == len(datas) == len(beams) == 100
    assert [round(b.instrument_bearing_deg / 0.9) for b in beams] == angles
    assert all(b.settings.extra["sample_period"] == p for b, p in zip(beams, periods))
    for b, d in zip(beams, datas):
        vals = np.array([int(x.strip(" '"), 16) for x in d.split(",")], dtype=np.uint8)
        np.testing.assert_array_equal(b.intensities, vals)


def test_options_sound_speed_db_inverted(sample_bytes):
    b = next(ping360.read(SAMPLE, sound_speed=1450.0, db_per_count=0.5, inverted=True))
    res = 88 * 25e-9 * 1450 / 2
    np.testing.assert_allclose(b.ranges, (np.arange(1200) + 0.5) * res)
    assert b.settings.sound_speed == 1450.0 and b.settings.db_per_count == 0.5
    assert b.instrument_bearing_deg == pytest.approx(180.9)
    assert b.bearing == pytest.approx((400 - 201) * math.pi / 200)


def test_framer_equals_pingparser_on_sample(sample_bytes):
    ours = framer_messages(sample_bytes)
    theirs = brping_messages(sample_bytes)
    assert len(ours) == len(theirs) == 100
    assert ours == theirs


@pytest.mark.parametrize("chunk_size", [1, 7, 1000, 1224, 4096])
def test_chunk_boundaries_do_not_matter(sample_bytes, tmp_path, chunk_size):
    ref = list(ping360.read(SAMPLE))
    got = list(ping360.read(SAMPLE, chunk_size=chunk_size))
    assert [b.offset for b in got] == [b.offset for b in ref]
    assert all(np.array_equal(a.intensities, b.intensities) for a, b in zip(got, ref))


# ------------------------------------------------------------------------------------------
# corruption


def test_garbage_between_messages(sample_bytes, tmp_path):
    rng = np.random.default_rng(1)
    spans = message_spans(sample_bytes)
    parts, total_garbage, first_garbage = [], 0, None
    pos = 0
    for i, (a, b) in enumerate(spans):
        if i % 10 == 3 or i == 0:
            g = rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8)
            g[g == ord("B")] = 0x41            # no 'B': PingParser resynchronises too
            g = g.tobytes()
            if first_garbage is None:
                first_garbage = pos
            parts.append(g)
            pos += len(g)
            total_garbage += len(g)
        parts.append(sample_bytes[a:b])
        pos += b - a
    tail = b"\x01\x02garbage-at-the-end"
    parts.append(tail)
    total_garbage += len(tail)
    data = b"".join(parts)
    ours = framer_messages(data)
    assert ours == brping_messages(data)
    assert ours == framer_messages(sample_bytes)      # every good message still found
    p = tmp_path / "garbage.ping360.bin"
    p.write_bytes(data)
    beams, w = read_all(p)
    assert len(beams) == 100
    assert len(w) == 1
    msg = str(w[0].message)
    assert f"at byte {first_garbage}" in msg and f"{total_garbage} bytes skipped" in msg
    assert str(p) in msg


def test_corrupt_checksum_and_false_headers_resync(sample_bytes, tmp_path):
    spans = message_spans(sample_bytes)
    data = bytearray(sample_bytes)
    # corrupt one payload byte of message 10 (its checksum no longer matches)
    a10, b10 = spans[10]
    data[a10 + 100] ^= 0xFF
    # a false header claiming a long message, planted between messages 40 and 41
    cut = spans[41][0]
    fake = b"BR" + struct.pack("<HHBB", 5000, 2300, 2, 0) + b"\x00" * 20
    data = bytes(data[:cut]) + fake + bytes(data[cut:])
    ours = framer_messages(data)
    clean = framer_messages(sample_bytes)
    assert len(ours) == 99
    assert ours == clean[:10] + clean[11:]
    # PingParser loses the messages swallowed by the false 5000-byte header; we do not
    theirs = brping_messages(data)
    assert len(theirs) < len(ours)
    assert all(m in ours for m in theirs)
    p = tmp_path / "corrupt.ping360.bin"
    p.write_bytes(data)
    beams, w = read_all(p)
    assert len(beams) == 99
    assert len(w) == 1
    msg = str(w[0].message)
    assert f"at byte {a10}" in msg
    assert f"{(b10 - a10) + len(fake)} bytes skipped in 2 region(s)" in msg
    assert "10 beams were read before it" in msg


def test_truncated_file(sample_bytes, tmp_path):
    spans = message_spans(sample_bytes)
    last_a, last_b = spans[-1]
    p = tmp_path / "cut.ping360.bin"
    p.write_bytes(sample_bytes[:last_a + 600])
    beams, w = read_all(p)
    assert len(beams) == 99
    assert len(w) == 1
    assert f"at byte {last_a}" in str(w[0].message) and "600 bytes skipped" in str(w[0].message)
    # cut inside the 8-byte header of the last message
    p.write_bytes(sample_bytes[:last_a + 5])
    beams, w = read_all(p)
    assert len(beams) == 99 and len(w) == 1 and f"at byte {last_a}" in str(w[0].message)
    # exactly at a message boundary: no warning
    p.write_bytes(sample_bytes[:last_a])
    beams, w = read_all(p)
    assert len(beams) == 99 and not w


def test_not_a_ping_stream(tmp_path):
    rng = np.random.default_rng(5)
    rnd = rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes()
    assert next(ping360.PingFramer().frames([rnd]), None) is None
    cases = {"random.bin": rnd, "empty.bin": b"",
             "text.txt": ("The quick brown fox; BR is here but no message.\n" * 500).encode()}
    for name, content in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(FormatError, match=r"not a Ping360") as ei:
            ping360.read(p)
        assert str(p) in str(ei.value)
        assert not ping360.sniff(content[:4096])


def test_ping_stream_without_ping360_data(tmp_path):
    m = PingMessage(definitions.COMMON_PROTOCOL_VERSION)
    m.version_major, m.version_minor, m.version_patch, m.reserved = 1, 0, 0, 0
    raw = bytes(m.pack_msg_data()) * 5
    p = tmp_path / "common.ping360"
    p.write_bytes(raw)
    assert ping360.sniff(raw)                    # a valid ping stream ...
    with pytest.raises(FormatError, match="no device_data"):
        list(ping360.read(p))                    # ... but not of a Ping360


def test_missing_file(tmp_path):
    from sonarkit.core import InputError
    with pytest.raises(InputError, match="no such file"):
        ping360.read(tmp_path / "nope.ping360.bin")


# ------------------------------------------------------------------------------------------
# encoder / writer


def test_encoder_matches_brping_packing():
    data = bytes(range(256)) * 3
    ours = ping360.encode_device_data(123, data, mode=1, gain_setting=1, transmit_duration=20,
                                      sample_period=80, transmit_frequency=740)
    assert ours == brping_device_data(123, data)
    ours = ping360.encode_auto_device_data(55, data, start_angle=100, stop_angle=300, num_steps=2,
                                           delay=5, gain_setting=1, transmit_duration=20,
                                           sample_period=80, transmit_frequency=740)
    assert ours == brping_device_data(55, data, auto=True)


def test_write_read_round_trip(tmp_path):
    beams = synthetic_beams()
    p = tmp_path / "out.ping360.bin"
    ping360.write(p, beams)
    raw = p.read_bytes()
    # bluerobotics-ping decodes what we wrote
    theirs = brping_messages(raw)
    assert len(theirs) == len(beams)
    assert all(m["message_id"] == 2300 and m["src"] == 2 for m in theirs)
    assert [m["angle"] for m in theirs] == [(390 + 3 * i) % 400 for i in range(len(beams))]
    assert all(m["sample_period"] == 120 and m["transmit_frequency"] == 760 for m in theirs)
    assert all(m["gain_setting"] == 2 and m["transmit_duration"] == 33 for m in theirs)
    assert all(m["number_of_samples"] == m["data_length"] == 300 for m in theirs)
    back, w = read_all(p)
    assert not w and len(back) == len(beams)
    for a, b in zip(beams, back):
        assert b.bearing == pytest.approx(a.bearing)
        np.testing.assert_array_equal(a.intensities, b.intensities)
        np.testing.assert_allclose(a.ranges, b.ranges, rtol=1e-12)
        assert b.settings.frequency_hz == 760e3 and b.settings.gain == 2
        assert b.settings.step_deg == (None if b is back[0] else pytest.approx(2.7))
        assert b.instrument_bearing_deg == pytest.approx(math.degrees(a.bearing) % 360)
        assert math.isnan(b.time)        # raw streams have no time
    assert all(raw[b.offset:b.offset + 2] == b"BR" for b in back)


def test_writer_quantisation(tmp_path):
    # bearing 10.3 degrees -> 11.44 grad -> 11 grad; bin length 1 cm -> sample period 533.3 -> 533
    ranges = bin_ranges(50, 0.5)
    b = Beam(bearing=math.radians(10.3), intensities=np.linspace(0, 300, 50), ranges=ranges)
    neg = Beam(bearing=math.radians(-0.9), intensities=np.zeros(50, np.uint8), ranges=ranges)
    p = tmp_path / "q.ping360"
    ping360.write(p, [b, neg], sound_speed=1500.0)
    m = brping_messages(p.read_bytes())
    assert m[0]["angle"] == 11 and m[1]["angle"] == 399
    assert m[0]["sample_period"] == 533
    assert m[0]["transmit_frequency"] == 750           # default 750 kHz
    vals = np.frombuffer(m[0]["data"], np.uint8)
    np.testing.assert_array_equal(vals, np.clip(np.rint(np.linspace(0, 300, 50)), 0, 255))
    back = list(ping360.read(p))
    assert back[0].ranges[1] - back[0].ranges[0] == pytest.approx(533 * 25e-9 * 1500 / 2)
    assert back[1].bearing == pytest.approx(399 * math.pi / 200)


def test_write_inverted_round_trip(tmp_path):
    beams = synthetic_beams(n=5)
    p = tmp_path / "inv.ping360"
    ping360.write(p, beams, inverted=True)
    back = list(ping360.read(p, inverted=True))
    np.testing.assert_allclose([b.bearing for b in back], [b.bearing for b in beams])
    plain = list(ping360.read(p))
    np.testing.assert_allclose([b.bearing for b in plain], [(-b.bearing) % (2 * math.pi) for b in beams])


def test_atomic_write_leaves_no_file_on_error(tmp_path):
    p = tmp_path / "bad.ping360"
    bad = Beam(bearing=0.0, intensities=np.zeros(3, np.uint8), ranges=np.array([0.3, 0.2, 0.1]))
    with pytest.raises(ValueError):
        ping360.write(p, synthetic_beams(n=2) + [bad])
    assert not p.exists() and not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------------
# 2301 auto_device_data


def test_auto_device_data(tmp_path):
    rng = np.random.default_rng(3)
    datas = [rng.integers(0, 256, 400, dtype=np.uint8).tobytes() for _ in range(6)]
    raw = b"".join(brping_device_data(100 + 2 * i, d, auto=True) for i, d in enumerate(datas))
    raw += brping_device_data(250, datas[0])       # a device_data after them
    p = tmp_path / "auto.ping360.bin"
    p.write_bytes(raw)
    assert ping360.sniff(raw[:4096])
    assert framer_messages(raw) == brping_messages(raw)
    beams, w = read_all(p)
    assert not w and len(beams) == 7
    for i, b in enumerate(beams[:6]):
        assert b.instrument_bearing_deg == pytest.approx((100 + 2 * i) * 0.9)
        assert bytes(b.intensities) == datas[i]
        e = b.settings.extra
        assert (e["start_angle"], e["stop_angle"], e["num_steps"], e["delay"]) == (100, 300, 2, 5)
        assert e["message_id"] == 2301
        assert b.settings.step_deg == pytest.approx(1.8)
        assert b.settings.frequency_hz == 740e3 and b.settings.extra["sample_period"] == 80
        np.testing.assert_allclose(b.ranges, (np.arange(400) + 0.5) * 80 * 25e-9 * 1500 / 2)
    assert "start_angle" not in beams[6].settings.extra


# ------------------------------------------------------------------------------------------
# sniff / registry


def test_sniff_and_registry(sample_bytes, tmp_path):
    assert ping360.sniff(sample_bytes[:4096])
    assert ping360.sniff(sample_bytes[:300])            # start of a 1224-byte 2300 message
    assert ping360.sniff(b"\x00junk" + sample_bytes[:4096])
    assert not ping360.sniff(b"")
    assert not ping360.sniff(b"BR" + b"\x00" * 100)
    fmt = base._REGISTRY["ping360"]
    assert fmt.read is ping360.read and fmt.write is ping360.write and fmt.sniff is ping360.sniff
    assert ".ping360.bin" in fmt.extensions and ".ping360" in fmt.extensions
    pv = base._REGISTRY["pingviewer"]
    assert pv.extensions == (".bin",) and pv.read is pingviewer.read
    # a PingViewer log holds raw ping messages, but is not sniffed as a raw stream
    log = tmp_path / "log.bin"
    pingviewer.write(log, synthetic_beams(n=3))
    head = log.read_bytes()[:4096]
    assert pingviewer.sniff(head) and not ping360.sniff(head)
    assert not pingviewer.sniff(sample_bytes[:4096])


# ------------------------------------------------------------------------------------------
# PingViewer logs


def test_pingviewer_round_trip(tmp_path):
    beams = synthetic_beams(n=20)
    beams[4].time = math.nan                     # takes the previous beam's time
    p = tmp_path / "log.bin"
    pingviewer.write(p, beams, date="2022-03-07T11:50:10-03:00", os_name="Linux")
    hdr = pingviewer.read_header(p)
    assert hdr["header"] == "PingViewer sensor log file" and hdr["version"] == 1
    assert hdr["date"] == "2022-03-07T11:50:10-03:00" and hdr["os_name"] == "Linux"
    assert hdr["sensor_family"] == 1 and hdr["sensor_type"] == 2
    back, w = read_all_pv(p)
    assert not w and len(back) == 20
    raw = p.read_bytes()
    for i, (a, b) in enumerate(zip(beams, back)):
        want_t = beams[3].time if i == 4 else a.time
        assert b.time == pytest.approx(want_t, abs=5e-4)
        assert b.bearing == pytest.approx(a.bearing)
        np.testing.assert_array_equal(a.intensities, b.intensities)
        np.testing.assert_allclose(a.ranges, b.ranges, rtol=1e-12)
        assert raw[b.offset:b.offset + 2] == b"BR"
    # the layout, checked by hand: QString header, quint32 version, 5 QStrings, 2 qint32
    assert raw[:4] == struct.pack(">I", 52) and raw[4:56] == "PingViewer sensor log file".encode("utf-16-be")
    assert struct.unpack_from(">I", raw, 56)[0] == 1
    # first record: QString "00:00:10.000" then QByteArray holding one device_data message
    first = back[0].offset - 4 - 4 - 24
    assert struct.unpack_from(">I", raw, first)[0] == 24
    assert raw[first + 4:first + 28].decode("utf-16-be") == "00:00:10.000"
    assert struct.unpack_from(">I", raw, first + 28)[0] == 10 + 14 + 300


def test_pingviewer_of_real_messages(sample_bytes, tmp_path):
    """Records hand-built like PingViewer writes them, from the real messages; one message is
    split across two records and two messages share one record."""
    spans = message_spans(sample_bytes)
    msgs = [sample_bytes[a:b] for a, b in spans]
    recs = [msgs[0], msgs[1] + msgs[2], msgs[3][:500], msgs[3][500:]] + msgs[4:]
    out = [pingviewer.qstring("PingViewer sensor log file"), struct.pack(">I", 1)]
    out += [pingviewer.qstring(s) for s in ("36168c2", "2022-03-07T11:50:10-03:00", "",
                                            "Windows 10 Version 2009", "10")]
    out += [struct.pack(">ii", 1, 2)]
    times = []
    for i, r in enumerate(recs):
        t = 2.103 + 0.037 * i
        times.append(t)
        out.append(pingviewer.qstring(pingviewer.format_time(t)) + pingviewer.qbytearray(r))
    p = tmp_path / "real.bin"
    p.write_bytes(b"".join(out))
    assert pingviewer.sniff(p.read_bytes()[:4096])
    back, w = read_all_pv(p)
    assert not w and len(back) == 100
    ref = list(ping360.read(SAMPLE))
    assert all(np.array_equal(a.intensities, b.intensities) for a, b in zip(ref, back))
    assert back[0].time == pytest.approx(2.103)
    assert back[1].time == back[2].time == pytest.approx(times[1])
    assert back[3].time == pytest.approx(times[2])      # record holding its first byte
    assert back[4].time == pytest.approx(times[4])
    raw = p.read_bytes()
    assert all(raw[b.offset:b.offset + 2] == b"BR" for b in back)


def test_pingviewer_time_stamps_past_24_hours_keep_counting(tmp_path):
    """A record's stamp is the time since the log started as a QTime, which wraps at 24 h: a log
    that runs past it (23:59:59.7 -> 00:00:00.6) goes on to 86,400.6 s instead of jumping back a
    day (which scan assembly would take for backward time)."""
    beams = synthetic_beams(n=8)
    for i, b in enumerate(beams):
        b.time = 86397.0 + 0.9 * i                       # 23:59:57.000 .. 00:00:03.300
    p = tmp_path / "night.bin"
    pingviewer.write(p, beams)
    raw = p.read_bytes()
    assert "00:00:00.600".encode("utf-16-be") in raw      # written as the format holds it
    back, w = read_all_pv(p)
    assert not w and [round(b.time, 3) for b in back] == [round(86397.0 + 0.9 * i, 3) for i in range(8)]
    # a stamp a little before the one before it is no new day (a late record, a second early)
    beams[5].time = beams[4].time - 2.0
    pingviewer.write(p, beams)
    back, _ = read_all_pv(p)
    assert back[5].time == pytest.approx(beams[5].time, abs=1e-3) and back[6].time == pytest.approx(beams[6].time, abs=1e-3)


def test_pingviewer_one_damaged_stamp_moves_no_later_beam_by_a_day(tmp_path):
    """A damaged stamp that jumps ahead (00:01:42 read as 20:01:42) had been followed by a 'new
    day' on the next record, moving every later beam 86,400 s on; only a step back across midnight
    is the wrap. A stamp that is no time of day (hour 24 and over) is none."""
    beams = synthetic_beams(n=8)
    for i, b in enumerate(beams):
        b.time = 100.0 + i
    p = tmp_path / "log.bin"
    pingviewer.write(p, beams)
    raw = bytearray(p.read_bytes())
    k = raw.index(pingviewer.format_time(102.0).encode("utf-16-be"))
    raw[k:k + 4] = "20".encode("utf-16-be")
    p.write_bytes(bytes(raw))
    back, _ = read_all_pv(p)
    assert [round(b.time) for b in back] == [100, 101, 72102, 103, 104, 105, 106, 107]
    assert math.isnan(pingviewer.parse_time("24:00:01.000")) and math.isnan(pingviewer.parse_time("10:61:00.000"))
    assert pingviewer.parse_time("23:59:59.999") == pytest.approx(86399.999)


@pytest.mark.parametrize("times, damaged, want", [
    # a damaged stamp early in a log, its hour read as 22 (inside the wrap's window of the day's end)
    ([100, 101, 102, 103, 104, 105], {2: 79302}, [100, 101, 79302, 103, 104, 105]),
    # after the first midnight, one stamp's hour damaged back: no later beam moves
    ([86398, 86401, 126001, 136800, 136801, 136802, 136803, 136804], {5: 3602},
     [86398, 86401, 126001, 136800, 136801, 90002, 136803, 136804]),
    # a real wrap, then a late record and the night going on
    ([86398, 86399, 86400.5, 86399.5, 86401], {}, [86398, 86399, 86400.5, 86399.5, 86401]),
    # a wrap across a gap of three hours, and of thirteen (a step back of eleven hours by the clock)
    ([77399, 77400, 77401, 88200, 88201, 88202, 88203], {}, [77399, 77400, 77401, 88200, 88201, 88202, 88203]),
    ([72000, 72001, 72002, 118801, 118802, 118803, 118804], {}, [72000, 72001, 72002, 118801, 118802, 118803, 118804]),
    # after the wrap, a gap of fourteen hours within a day
    ([86397, 86402, 93600, 93601, 93602, 144000, 144001, 144002], {}, [86397, 86402, 93600, 93601, 93602, 144000,
                                                                         144001, 144002]),
    # two damaged stamps in a row that agree: no gap, nothing later moves
    ([36000, 36000.5, 36001, 36001.5, 36002, 36002.5, 36003], {2: 82801, 3: 82801.5},
     [36000, 36000.5, 82801, 82801.5, 36002, 36002.5, 36003]),
    # a minute damaged by seven: taken, then left at once
    ([36000, 36001, 36002, 36003, 36004], {2: 36420}, [36000, 36001, 36420, 36003, 36004]),
    # the log's first stamp damaged: the run after it wins (its first two stamps, not yet
    # confirmed, a day ahead)
    ([0.1, 0.2, 0.3, 0.4, 0.5], {0: 54000.1}, [54000.1, 86400.2, 86400.3, 0.4, 0.5]),
    # ... and when that run crosses midnight, it stays one run (only its confirming stamp had been
    # moved to the damaged stamp's day, and every later beam a day early)
    ([86398.5, 86399.0, 86399.5, 86400.0, 86400.5, 86401.0], {0: 43200.0},
     [43200.0, 86399.0, 86399.5, 86400.0, 86400.5, 86401.0]),
])
def test_pingviewer_log_clock_wraps_only_at_midnight_and_no_damaged_stamp_moves_the_rest(times, damaged, want):
    """The clock of the QTime stamps (:class:`pingviewer.LogClock`): the day's wrap, late records,
    gaps in the recording (across midnight too), damaged stamps (one, two in a row, the first)
    that move no later beam."""
    clock = pingviewer.LogClock()
    got = [clock.time(float(damaged.get(i, t) % 86400.0)) for i, t in enumerate(times)]
    assert got == pytest.approx([float(w) for w in want]), got


def test_pingviewer_truncated_and_corrupt(tmp_path):
    beams = synthetic_beams(n=10)
    p = tmp_path / "log.bin"
    pingviewer.write(p, beams)
    raw = p.read_bytes()
    offs = [b.offset for b in pingviewer.read(p)]
    rec_start = offs[-1] - 32          # the last record's time-stamp length field
    t = tmp_path / "cut.bin"
    t.write_bytes(raw[:offs[-1] + 100])
    back, w = read_all_pv(t)
    assert len(back) == 9 and len(w) == 1
    assert f"at byte {rec_start}" in str(w[0].message) and "9 beams were read before it" in str(w[0].message)
    # garbage in the middle of the record structure: resynchronised at the next record
    rec5 = offs[5] - 32
    c = tmp_path / "corrupt.bin"
    c.write_bytes(raw[:rec5] + b"\xff" * 77 + raw[rec5:])
    back, w = read_all_pv(c)
    assert len(back) == 10 and len(w) == 1
    assert f"at byte {rec5}" in str(w[0].message) and "77 bytes skipped" in str(w[0].message)
    assert "5 beams were read before it" in str(w[0].message)


def _persian_times(raw: bytes, rec_starts) -> bytes:
    """The log with each record's "hh:mm:ss.zzz" in Persian digits (U+06F0-06F9), as PingViewer
    writes it on a Windows machine set to Farsi (50 real logs of AmiraliQdi/Ping-Reader)."""
    b = bytearray(raw)
    for r in rec_starts:
        assert b[r:r + 4] == b"\x00\x00\x00\x18"
        for k in range(r + 4, r + 28, 2):
            if b[k] == 0 and 0x30 <= b[k + 1] <= 0x39:
                b[k], b[k + 1] = 0x06, 0xF0 + b[k + 1] - 0x30
    return bytes(b)


def test_pingviewer_locale_digits_are_read_and_resynchronised(tmp_path):
    beams = synthetic_beams(n=10)
    p = tmp_path / "log.bin"
    for i, b in enumerate(beams):
        b.time = 3725.25 + i                        # 01:02:05.250 on
    pingviewer.write(p, beams)
    ref = list(pingviewer.read(p))
    recs = [b.offset - 32 for b in ref]             # each record's time-stamp length field
    fa = tmp_path / "fa.bin"
    fa.write_bytes(_persian_times(p.read_bytes(), recs))
    assert "\u06f1:\u06f0\u06f2".encode("utf-16-be") in fa.read_bytes()      # 01:02:05.250 in Persian
    back, w = read_all_pv(fa)
    assert not w and [b.time for b in back] == [b.time for b in ref] and back[0].time == pytest.approx(3725.25)
    # garbage in the middle of the record structure: resynchronised at the next record, whose
    # time stamp has Persian digits (before, every record after the damage was lost)
    c = tmp_path / "corrupt.bin"
    raw = fa.read_bytes()
    c.write_bytes(raw[:recs[5]] + b"\xff" * 77 + raw[recs[5]:])
    back, w = read_all_pv(c)
    assert len(back) == 10 and len(w) == 1 and "77 bytes skipped" in str(w[0].message)
    # a record-like run whose "digits" are not digits is no record start
    assert not pingviewer._is_record_start(b"\x00\x00\x00\x18" + "ab:cd:ef.ghi".encode("utf-16-be"), 0)


def test_a_links_stray_bytes_before_the_first_beam_are_no_damage(sample_bytes, tmp_path):
    """Real PingViewer logs commonly hold a lone 0xFE record as the link opened: read without a
    warning; the same byte after the first beam, or more than a few bytes, still warn."""
    spans = message_spans(sample_bytes)
    msgs = [sample_bytes[a:b] for a, b in spans]

    def log(records, name):
        out = [pingviewer.qstring("PingViewer sensor log file"), struct.pack(">I", 1)]
        out += [pingviewer.qstring(s) for s in ("6ec938b", "2020-02-25", "v2.1.0", "Windows 7 SP 1 (6.1)", "7sp1")]
        out += [struct.pack(">ii", 1, 2)]
        out += [pingviewer.qstring(pingviewer.format_time(0.1 * i)) + pingviewer.qbytearray(r)
                for i, r in enumerate(records)]
        q = tmp_path / name
        q.write_bytes(b"".join(out))
        return q

    back, w = read_all_pv(log([b"\xfe"] + msgs, "noise_first.bin"))
    assert len(back) == 100 and not w
    back, w = read_all_pv(log(msgs[:1] + [b"\xfe\xfe"] + msgs[1:], "noise_after_one.bin"))
    assert len(back) == 100 and len(w) == 1 and "2 bytes skipped" in str(w[0].message)
    back, w = read_all_pv(log([b"\xfe" * 17] + msgs, "noise_long.bin"))
    assert len(back) == 100 and len(w) == 1 and "17 bytes skipped" in str(w[0].message)
    # the raw stream reader judges the same way
    for lead, warned in ((b"\xfe", False), (b"\xfe" * (ping360.CONNECT_NOISE_BYTES + 1), True)):
        r = tmp_path / f"lead{len(lead)}.ping360.bin"
        r.write_bytes(lead + sample_bytes)
        back, w = read_all(r)
        assert len(back) == 100 and bool(w) == warned


def test_pingviewer_not_a_log(tmp_path, sample_bytes):
    p = tmp_path / "x.bin"
    p.write_bytes(sample_bytes)
    with pytest.raises(FormatError, match="not a PingViewer"):
        pingviewer.read(p)
    p.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        pingviewer.read(p)
    log = tmp_path / "log.bin"
    pingviewer.write(log, [])
    with pytest.raises(FormatError, match="without a readable ping message"):
        list(pingviewer.read(log))
    with pytest.raises(FormatError, match="PingViewer sensor log"):
        ping360.read(log)


def test_time_strings():
    assert pingviewer.parse_time("00:00:02.103") == pytest.approx(2.103)
    assert pingviewer.parse_time("01:02:03.004") == pytest.approx(3723.004)
    assert math.isnan(pingviewer.parse_time("garbage"))
    assert pingviewer.format_time(3723.0044) == "01:02:03.004"
    assert pingviewer.format_time(86400 + 1.5) == "00:00:01.500"


# ------------------------------------------------------------------------------------------
# properties and speed


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 399), st.binary(min_size=1, max_size=64)), min_size=1, max_size=8),
       st.binary(max_size=40), st.integers(1, 50))
def test_framer_finds_messages_after_any_prefix(msgs, junk, chunk):
    junk = junk.replace(b"B", b"b")
    raw = b"".join(junk + ping360.encode_device_data(a, d) for a, d in msgs)
    got = framer_messages(raw, chunk_size=chunk)
    assert [(m["angle"], m["data"]) for m in got] == [(a, d) for a, d in msgs]
    assert got == brping_messages(raw)


def test_long_file_streams_across_chunks(sample_bytes, tmp_path):
    # speed is measured by `sonarkit bench msis`, not here; this checks the chunked reading
    p = tmp_path / "big.ping360.bin"
    p.write_bytes(sample_bytes * 100)
    beams = list(ping360.read(p))
    assert len(beams) == 10_000
    first = beams[:100]
    for k in (1, 37, 99):
        block = beams[100 * k: 100 * k + 100]
        assert all(np.array_equal(a.intensities, b.intensities) and a.bearing == b.bearing
                   for a, b in zip(first, block))

