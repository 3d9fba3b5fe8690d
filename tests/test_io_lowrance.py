"""The Lowrance SL2 reader (``sonarkit.io.lowrance``) on the real sample
(``../shared/data/real/lowrance/example.sl2``: 1308 frames of the primary, secondary and DownScan
channels; skipped, or failed under SONARKIT_REQUIRE_DATA=1, when absent), on damaged copies and on
files that are not SL2. sonarlight / pingverter, when importable, are only references."""

from __future__ import annotations

import struct
import time
import warnings

import numpy as np
import pytest

from conftest import fuzz_case, real_file, traces_fuzz_outcome
from sonarkit.core.errors import FormatError, InputError, TruncatedDataWarning
from sonarkit.io.lowrance import list_channels, mercator_to_lonlat, read_sl2

COUNTS = {"primary": 325, "secondary": 330, "downscan": 653}


@pytest.fixture(scope="module")
def sample():
    return real_file("lowrance", "example.sl2")


@pytest.fixture(scope="module")
def blob(sample):
    return sample.read_bytes()


def read_quiet(path, **kw):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            res = read_sl2(path, **kw)
        except InputError as exc:
            res = exc
    return res, [x for x in w if issubclass(x.category, TruncatedDataWarning)]


def test_channels_and_counts(sample):
    assert list_channels(sample) == COUNTS
    assert sum(COUNTS.values()) == 1308


@pytest.mark.parametrize("channel", list(COUNTS))
def test_channel_fields(sample, blob, channel):
    tr = read_sl2(sample, channel)
    assert tr.n_pings == COUNTS[channel] and tr.channel == channel
    assert tr.samples.dtype == np.uint8 and np.all(tr.n_samples == 1920)
    assert np.nanmin(tr.unit_depth_m) == pytest.approx(0.71, abs=0.005)
    assert np.nanmax(tr.unit_depth_m) == pytest.approx(1.41, abs=0.005)
    assert np.allclose(tr.range_start_m, 0.0)
    assert np.allclose(tr.sample_m * tr.n_samples, 13.3 * 0.3048, rtol=0.02)
    assert tr.nav_units == "degrees"
    assert np.all(np.isfinite(tr.x)) and 39 < np.median(tr.x) < 41 and 53 < np.median(tr.y) < 54
    assert np.all(np.diff(tr.time_s) >= 0) and 80 < tr.time_s[-1] < 95
    assert np.all((tr.heading_deg >= 0) & (tr.heading_deg < 360))
    o = int(tr.extra["byte_offset"][3])
    assert bytes(tr.trace(3)) == blob[o + 144:o + 144 + 1920]
    assert struct.unpack_from("<I", blob, o)[0] == o


def test_mercator():
    lon, lat = mercator_to_lonlat(0, 0)
    assert lon == 0 and abs(lat) < 1e-12
    assert mercator_to_lonlat(6356752.3142 * np.pi, 0)[0] == pytest.approx(180.0)


def test_unknown_channel_names_the_channels_present(sample):
    with pytest.raises(InputError, match="channels present: primary"):
        read_sl2(sample, "sidescan")


def test_agrees_with_sonarlight(sample):
    pytest.importorskip("sonarlight", reason="sonarlight not importable: agreement not checked")
    from sonarlight import Sonar

    s = Sonar(str(sample), clean=False)
    df = s.df
    for ch, code in (("primary", 0), ("secondary", 1), ("downscan", 2)):
        tr = read_sl2(sample, ch)
        d = df[df["survey_type"] == code]
        # sonarlight drops the log's last frame (its walk stops before the end)
        m = min(len(d), tr.n_pings)
        assert m >= tr.n_pings - 1
        assert np.allclose(d["water_depth"].to_numpy()[:m], tr.unit_depth_m[:m], atol=1e-6)
        assert np.allclose(d["longitude"].to_numpy()[:m], tr.x[:m]) and np.allclose(d["latitude"].to_numpy()[:m], tr.y[:m])
        for i in range(10):
            assert np.array_equal(d["frames"].iloc[i], tr.trace(i))


@pytest.mark.parametrize("content", [b"", b"\0" * 4096, b"garbage" * 1000, b"\x02\0\0\0\0\0\0\0" + bytes(range(256)) * 4])
def test_not_sl2_is_one_line_format_error(tmp_path, content):
    p = tmp_path / "x.sl2"
    p.write_bytes(content)
    with pytest.raises(FormatError) as ei:
        read_sl2(p)
    assert str(p) in str(ei.value) and "\n" not in str(ei.value)


def test_missing_and_folder(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_sl2(tmp_path / "none.sl2")
    with pytest.raises(InputError, match="is a directory"):
        read_sl2(tmp_path)


def test_truncated_gives_readable_frames_and_one_warning(tmp_path, blob, sample):
    full = read_sl2(sample, "downscan")
    o = int(full.extra["byte_offset"][400])
    p = tmp_path / "cut.sl2"
    p.write_bytes(blob[:o + 700])
    res, tw = read_quiet(p, channel="downscan")
    assert res.n_pings == 400 and len(tw) == 1 and "truncated" in str(tw[0].message)
    assert np.array_equal(res.samples, full.samples[:400])


def test_corrupt_region_resynchronises(tmp_path, blob, sample):
    b = bytearray(blob)
    b[100000:110000] = bytes(10000)
    p = tmp_path / "z.sl2"
    p.write_bytes(bytes(b))
    res, tw = read_quiet(p, channel="primary")
    assert len(tw) == 1 and "corrupt" in str(tw[0].message)
    assert COUNTS["primary"] - 5 <= res.n_pings < COUNTS["primary"]


FUZZ_N = 300


def test_fuzz_gives_frames_a_warning_or_our_error(tmp_path, blob):
    f = tmp_path / "fuzz.sl2"
    problems, outcomes = [], {}
    t0 = time.perf_counter()
    for i in range(FUZZ_N):
        f.write_bytes(fuzz_case(blob, np.random.default_rng([8802, i]), header_bytes=8 + 2 * 144))
        res, tw = read_quiet(f, channel=["primary", "secondary", "downscan"][i % 3])
        out, problem = traces_fuzz_outcome(res, tw, f)
        if problem:
            problems.append(f"{i}: {problem}")
        outcomes[out] = outcomes.get(out, 0) + 1
    dt = time.perf_counter() - t0
    assert not problems, problems[:5]
    assert dt < 15, dt
    assert outcomes.get("warned", 0) > FUZZ_N // 3


def test_all_channels_in_one_pass(sample):
    from sonarkit.io.lowrance import read_sl2_channels

    allc = read_sl2_channels(sample)
    assert {k: v.n_pings for k, v in allc.items()} == COUNTS
    assert np.array_equal(allc["downscan"].samples, read_sl2(sample, "downscan").samples)


def test_bench_reports_rows(tmp_path):
    from sonarkit.eval.bench_echo_readers import bench_readers

    res = bench_readers(tmp_path, repeats=1)             # no samples here: rows marked skipped
    assert all("skipped" in r for r in res["humminbird"] + res["lowrance"])


# ------------------------------------------------------------------------------------------------ SL3


def _sim_channels(P=40, seed=3):
    """Simulated channels of a survey: primary (a bed at a known depth), DownScan, the composite
    side-scan and an SL3-only channel 7; positions, course, speed and the unit's depth."""
    from sonarkit.core.traces import EchoTraces

    rng = np.random.default_rng(seed)
    t = 0.2 * np.arange(P)
    depth = 6.0 + 1.5 * np.sin(np.arange(P) / 9.0)
    lon, lat = 147.3376 + 1e-5 * np.arange(P), -42.8859 + 2e-5 * np.arange(P)
    out = []
    for name, n, dr, r0 in (("primary", 600, 0.02, 0.0), ("downscan", 400, 0.03, 0.0),
                            ("sidescan", 500, 0.06, -15.0), ("channel_7", 300, 0.04, 0.0)):
        r = r0 + (np.arange(n) + 0.5) * dr
        s = rng.normal(60, 8, (P, n))
        s += 120 * (np.abs(r)[None, :] >= depth[:, None])
        out.append(EchoTraces(np.clip(s, 0, 255).astype(np.uint8), np.full(P, n), np.full(P, dr), np.full(P, r0),
                              t + 0.01 * len(out), depth, lon, lat, "degrees", np.full(P, 35.0), np.full(P, 1.2),
                              None, None, 0.0, 1500.0, name))
    return out, depth


@pytest.mark.parametrize("fmt", [2, 3])
def test_sl2_and_sl3_written_and_read_back(tmp_path, fmt):
    from sonarkit.io.lowrance import read_sl2_channels, write_lowrance

    chans, depth = _sim_channels()
    if fmt == 2:
        chans = chans[:3]                               # SL2 knows channels 0-5 only
    p = tmp_path / f"sim.sl{fmt}"
    write_lowrance(p, chans, fmt=fmt)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = read_sl2_channels(p)
    assert set(back) == {c.channel for c in chans}
    for c in chans:
        b = back[c.channel]
        assert b.extra["log_format"] == f"SL{fmt}" and b.n_pings == c.n_pings
        assert np.array_equal(b.samples, c.samples)
        np.testing.assert_allclose(b.range_start_m, c.range_start_m, atol=1e-5)
        np.testing.assert_allclose(b.sample_m, c.sample_m, rtol=1e-5)
        np.testing.assert_allclose(b.unit_depth_m, depth, atol=1e-5)
        np.testing.assert_allclose(b.x, c.x, atol=2e-6)
        np.testing.assert_allclose(b.y, c.y, atol=2e-6)
        np.testing.assert_allclose(b.heading_deg, 35.0, atol=1e-4)
        np.testing.assert_allclose(b.time_s, c.time_s - chans[0].time_s[0], atol=1e-3)
    if fmt == 3:
        raw = p.read_bytes()
        sizes = {int.from_bytes(raw[o + 12:o + 14], "little"):
                 int.from_bytes(raw[o + 8:o + 10], "little") - int.from_bytes(raw[o + 44:o + 48], "little")
                 for o in back["primary"].extra["byte_offset"].tolist() + back["channel_7"].extra["byte_offset"].tolist()}
        assert sizes == {0: 168, 7: 128}                # both header lengths, as real SL3 logs hold
        assert np.isnan(back["primary"].frequency_khz).all()
        assert read_sl2(p, "channel_7").n_pings == 40 and read_sl2(p, 7).n_pings == 40


def test_sl3_truncated_corrupt_and_fuzzed(tmp_path):
    from sonarkit.io.lowrance import read_sl2_channels, write_lowrance

    chans, _ = _sim_channels(P=60)
    p = tmp_path / "sim.sl3"
    write_lowrance(p, chans, fmt=3)
    blob = p.read_bytes()
    full = read_sl2(p)
    o = int(full.extra["byte_offset"][30])
    cut = tmp_path / "cut.sl3"
    cut.write_bytes(blob[:o + 300])
    res, tw = read_quiet(cut)
    assert res.n_pings == 30 and len(tw) == 1 and "truncated" in str(tw[0].message)
    assert np.array_equal(res.samples, full.samples[:30])
    b = bytearray(blob)
    b[o - 2000:o + 500] = bytes(2500)
    z = tmp_path / "z.sl3"
    z.write_bytes(bytes(b))
    res, tw = read_quiet(z)
    assert len(tw) == 1 and "corrupt" in str(tw[0].message) and 55 <= res.n_pings < 60
    f = tmp_path / "fuzz.sl3"
    problems, outcomes = [], {}
    for i in range(150):
        f.write_bytes(fuzz_case(blob, np.random.default_rng([8803, i]), header_bytes=8 + 2 * 168))
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            try:
                got = read_sl2_channels(f)
                res = got[next(iter(got))]
            except InputError as exc:
                res = exc
        out, problem = traces_fuzz_outcome(res, [x for x in w if issubclass(x.category, TruncatedDataWarning)], f)
        if problem:
            problems.append(f"{i}: {problem}")
        outcomes[out] = outcomes.get(out, 0) + 1
    assert not problems, problems[:5]
    assert outcomes.get("warned", 0) > 30, outcomes


def test_a_few_trailing_bytes_are_said_as_such(tmp_path):
    from sonarkit.io.lowrance import write_lowrance

    chans, _ = _sim_channels(P=5)
    p = tmp_path / "tail.sl2"
    write_lowrance(p, chans[:1], fmt=2)
    p.write_bytes(p.read_bytes() + b"\x00\x01")
    res, tw = read_quiet(p)
    assert res.n_pings == 5 and len(tw) == 1
    assert "2 trailing bytes, fewer than a frame header" in str(tw[0].message)
    assert "5 frames were read before it" in str(tw[0].message)


def test_an_slg_log_is_named_in_the_error(tmp_path):
    p = tmp_path / "old.slg"
    p.write_bytes(b"\x01\x00\x00\x00\x00\x00\x00\x00" + bytes(400))
    with pytest.raises(FormatError, match=r"old\.slg: not a Lowrance SL2 / SL3 log \(an SLG log"):
        read_sl2(p)
