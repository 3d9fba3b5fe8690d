"""Lowrance ``.sl2`` and ``.sl3`` sonar logs: the primary, secondary and DownScan channels (and the
side-scan ones when a log has them) as :class:`~sonarkit.core.traces.EchoTraces`.

Layout (public: the SL2 descriptions by Herbert Oppmann / the OpenStreetMap wiki "Lowrance sonar
logs", as used by sonarlight and pingverter; the reading code here is our own), little-endian
----------------------------------------------------------------------------------------------
* file header, 8 bytes: format (u16: 1 slg, 2 sl2, 3 sl3; 2 and 3 are read here), version (u16),
  block size (u16), reserved (u16).
* SL2: then frames, each a 144-byte header and ``packet_size`` uint8 samples:

  ====  =====  ==========================================================================
  +0    u32    this frame's byte offset in the file (checked: it must equal where it is)
  +4    6 u32  offsets of the previous frame of each channel (primary, secondary, DownScan,
               left, right, composite side-scan)
  +28   u16    frame size (header + samples; the next frame starts here + frame size)
  +30   u16    previous frame's size
  +32   u16    channel type: 0 primary, 1 secondary, 2 DownScan, 3 left, 4 right, 5 side-scan
  +34   u16    packet size (samples)
  +36   u32    frame index
  +40   f32    upper limit (ft) -- range of sample 0
  +44   f32    lower limit (ft) -- range of the end of the last sample
  +53   u8     frequency code (0 200 kHz, 1 50, 2 83, 3 455, 4 800, 5 38, 6 28, 7 130-210,
               8 90-150, 9 40-60, 10 25-45 kHz; a band is given as its centre)
  +60   u32    time (unit clock, ms)
  +64   f32    water depth (ft): the unit's own depth
  +68   f32    keel depth (ft): the keel offset set on the unit
  +100  f32    GPS speed (knots)
  +104  f32    water temperature (C)
  +108  i32    easting, +112 i32 northing: Lowrance's spherical Mercator, R = 6356752.3142 m:
               lon = x / R, lat = 2 atan(exp(y / R)) - pi/2 (radians)
  +116  f32    water speed (knots), +120 f32 course over ground (rad), +124 f32 altitude (ft),
  +128  f32    heading (rad), +132 u16 flags
  +140  u32    time offset (ms since the log started)
  ====  =====  ==========================================================================

* SL3 (newer units; the layout as public SL3 readers such as sonarlight give it, checked on three
  real logs of an HDS unit, 2024): frames whose header is 168 bytes for the sonar channels (0, 2,
  5 in those logs) and 128 for others (7, 8): the header's length is the frame size less the
  packet size. Its fields:

  ====  =====  ==========================================================================
  +0    u32    this frame's byte offset in the file (checked as for SL2)
  +8    u16    frame size, +10 u16 previous frame's size
  +12   u16    channel type (as SL2's; 7, 8 and 9 also occur, read as ``channel_7`` ...)
  +16   u32    frame index
  +20   f32    upper limit (ft), +24 f32 lower limit (ft)
  +40   u32    unit time (the first frame: Unix seconds, then ms)
  +44   u32    packet size (samples)
  +48   f32    water depth (ft), +52 u16 frequency code (0 in the logs seen: not mapped)
  +84   f32    GPS speed (knots), +88 f32 water temperature (C)
  +92   i32    easting, +96 i32 northing (as SL2)
  +100  f32    water speed (knots), +104 f32 course over ground (rad), +108 f32 altitude (ft),
  +112  f32    heading (rad), +116 u16 flags
  +124  i32    time offset (ms since the log started; a few ms negative at the start)
  +128  6 u32  offsets of the previous frame of each channel (168-byte headers only)
  ====  =====  ==========================================================================

  An SL3 frame's frequency is not known (``frequency_khz`` NaN; the code is in
  ``extra["frequency_code"]``) nor its keel depth (NaN).

Conventions: lengths in metres (1 ft = 0.3048 m), ``sample_m = (lower - upper) / packet_size``,
``range_start_m = upper``; ``time_s`` from the time offset (SL2 +140, SL3 +124) relative to the
log's first frame; ``heading_deg`` is the course over ground (the GPS heading, always filled by the unit; the
compass heading at +128, 0 without a compass, is in ``extra["compass_heading_deg"]``); speed
in m/s from knots. Positions (0, 0) are NaN. Nothing in the frames gives a sound speed or the
transducer's depth below the surface: ``sound_speed`` stays the model default and the keel offset
is in ``extra["keel_depth_m"]``.

Every frame is checked before its samples are taken: it must sit where its own offset field
says, be at least a header long and fit in the bytes left, its packet must fit in the frame
and its channel be one of the six (SL3: one of 0-15, a header of 128 to 256 bytes). A frame
that does not check out starts a corrupt region: the reader resynchronises on the next offset
whose first four bytes hold that offset and whose frame checks out. A truncated or corrupt log returns the readable frames and gives one
:class:`TruncatedDataWarning`; a file that is empty, random or not an SL2 / SL3 log raises a
one-line :class:`FormatError` naming it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Union

import numpy as np

from ..core.errors import FormatError, InputError
from ..core.traces import EchoTraces
from .base import read_regular, warn_truncated

__all__ = ["read_sl2", "read_sl2_channels", "list_channels", "write_lowrance", "CHANNELS", "FREQUENCIES_KHZ",
           "FRAME_DTYPE", "SL3_DTYPE", "mercator_to_lonlat"]

FILE_HEADER = 8
FRAME_HEADER = 144
R_LOWRANCE = 6356752.3142
FT = 0.3048
KNOT = 0.514444
#: channel type -> name
CHANNELS = {0: "primary", 1: "secondary", 2: "downscan", 3: "sidescan_left", 4: "sidescan_right",
            5: "sidescan"}
#: frequency code -> kHz (a band by its centre)
FREQUENCIES_KHZ = {0: 200.0, 1: 50.0, 2: 83.0, 3: 455.0, 4: 800.0, 5: 38.0, 6: 28.0,
                   7: 170.0, 8: 120.0, 9: 50.0, 10: 35.0}

FRAME_DTYPE = np.dtype({
    "names": ["frame_offset", "prev_offsets", "frame_size", "prev_frame_size", "channel",
              "packet_size", "frame_index", "upper_ft", "lower_ft", "frequency", "unit_time_ms",
              "depth_ft", "keel_ft", "gps_speed_kn", "temperature_c", "easting", "northing",
              "water_speed_kn", "cog_rad", "altitude_ft", "heading_rad", "flags", "time_ms"],
    "formats": ["<u4", ("<u4", 6), "<u2", "<u2", "<u2", "<u2", "<u4", "<f4", "<f4", "u1", "<u4",
                "<f4", "<f4", "<f4", "<f4", "<i4", "<i4", "<f4", "<f4", "<f4", "<f4", "<u2", "<u4"],
    "offsets": [0, 4, 28, 30, 32, 34, 36, 40, 44, 53, 60, 64, 68, 100, 104, 108, 112, 116, 120,
                124, 128, 132, 140],
    "itemsize": FRAME_HEADER,
})


SL3_HEADER = 128            # the fields every SL3 frame header holds (168 with the previous offsets)
SL3_DTYPE = np.dtype({
    "names": ["frame_offset", "frame_size", "prev_frame_size", "channel", "frame_index", "upper_ft", "lower_ft",
              "unit_time_ms", "packet_size", "depth_ft", "frequency", "gps_speed_kn", "temperature_c", "easting",
              "northing", "water_speed_kn", "cog_rad", "altitude_ft", "heading_rad", "flags", "time_ms"],
    "formats": ["<u4", "<u2", "<u2", "<u2", "<u4", "<f4", "<f4", "<u4", "<u4", "<f4", "<u2", "<f4", "<f4", "<i4",
                "<i4", "<f4", "<f4", "<f4", "<f4", "<u2", "<i4"],
    "offsets": [0, 8, 10, 12, 16, 20, 24, 40, 44, 48, 52, 84, 88, 92, 96, 100, 104, 108, 112, 116, 124],
    "itemsize": SL3_HEADER,
})


@dataclass(frozen=True)
class _Layout:
    """Where a format's frame header keeps the fields the walk checks (offsets and widths in bytes)."""

    fmt: int
    name: str
    min_header: int
    max_header: int
    size_at: int
    channel_at: int
    channel_bytes: int
    packet_at: int
    packet_bytes: int
    max_channel: int
    dtype: np.dtype


SL2_LAYOUT = _Layout(2, "SL2", FRAME_HEADER, 1 << 16, 28, 32, 2, 34, 2, 5, FRAME_DTYPE)  # (no bound on the header)
SL3_LAYOUT = _Layout(3, "SL3", SL3_HEADER, 256, 8, 12, 2, 44, 4, 15, SL3_DTYPE)


def _channel_name(code: int) -> str:
    return CHANNELS.get(int(code), f"channel_{int(code)}")


def mercator_to_lonlat(x, y):
    """Lowrance easting / northing -> (lon, lat) in degrees."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    return np.degrees(x / R_LOWRANCE), np.degrees(2.0 * np.arctan(np.exp(y / R_LOWRANCE)) - math.pi / 2)


def _frame_ok(buf: bytes, pos: int, end: int, lay: _Layout = SL2_LAYOUT) -> int:
    """Size of the frame at ``pos`` if it checks out, else 0 (-1: it would, but is cut short)."""
    if pos + lay.min_header > end:
        return -1 if pos + 4 <= end and int.from_bytes(buf[pos:pos + 4], "little") == pos else 0
    if int.from_bytes(buf[pos:pos + 4], "little") != pos:
        return 0
    size = buf[pos + lay.size_at] | (buf[pos + lay.size_at + 1] << 8)
    ch = int.from_bytes(buf[pos + lay.channel_at:pos + lay.channel_at + lay.channel_bytes], "little")
    packet = int.from_bytes(buf[pos + lay.packet_at:pos + lay.packet_at + lay.packet_bytes], "little")
    if size < lay.min_header or packet > size - lay.min_header or size - packet > lay.max_header \
            or ch > lay.max_channel:
        return 0
    if pos + size > end:
        return -1
    return size


def _resync(arr: np.ndarray, buf: bytes, start: int, end: int, lay: _Layout = SL2_LAYOUT) -> int:
    """The next position >= start whose u32 holds its own offset and whose frame checks out; -1."""
    n = end - start
    if n < 4:
        return -1
    cands = []
    for k in range(4):
        a0 = start + k
        m = (end - a0) // 4
        if m <= 0:
            continue
        v = np.frombuffer(buf, dtype="<u4", count=m, offset=a0)
        pos = a0 + 4 * np.arange(m, dtype=np.int64)
        hit = pos[v == pos]
        if len(hit):
            cands.append(hit)
    if not cands:
        return -1
    for p in np.sort(np.concatenate(cands)):
        if _frame_ok(buf, int(p), end, lay) > 0:
            return int(p)
    return -1


def _walk(buf: bytes, src: Path):
    end = len(buf)
    if end == 0:
        raise FormatError(f"{src}: file is empty")
    fmt = buf[0] | (buf[1] << 8) if end >= 2 else -1
    lay = SL3_LAYOUT if fmt == 3 else SL2_LAYOUT
    if end < FILE_HEADER + lay.min_header:
        raise FormatError(f"{src}: not a Lowrance SL2 / SL3 log ({end} bytes: shorter than a file and frame header)")
    if fmt not in (2, 3):
        what = {1: "an SLG log; SL2 and SL3 are read"}.get(fmt, f"format field {fmt}, not 2 or 3")
        raise FormatError(f"{src}: not a Lowrance SL2 / SL3 log ({what})")
    arr = np.frombuffer(buf, dtype=np.uint8)
    pos = FILE_HEADER
    problem = None
    if _frame_ok(buf, pos, end, lay) == 0:
        nxt = _resync(arr, buf, pos + 1, end, lay)
        if nxt < 0:
            raise FormatError(f"{src}: not a Lowrance {lay.name} log (no frame that checks out)")
        problem = (pos, "corrupt frame")
        pos = nxt
    offs: list[int] = []
    while pos < end:
        size = _frame_ok(buf, pos, end, lay)
        if size > 0:
            offs.append(pos)
            pos += size
            continue
        if size < 0:
            if problem is None:
                problem = (pos, "truncated frame")
            break
        if end - pos < lay.min_header:              # a tail too short for a frame header
            if problem is None:
                problem = (pos, f"{end - pos} trailing bytes, fewer than a frame header")
            break
        if problem is None:
            problem = (pos, "corrupt frame")
        nxt = _resync(arr, buf, pos + 1, end, lay)
        if nxt < 0:
            break
        pos = nxt
    if not offs:
        raise FormatError(f"{src}: not a Lowrance {lay.name} log (no complete frame)")
    return np.asarray(offs, dtype=np.int64), problem, lay


def _headers(path) -> tuple[Path, bytes, np.ndarray, np.ndarray, object, _Layout]:
    src = Path(path)
    buf = read_regular(src, "a Lowrance .sl2 / .sl3 log")
    offs, problem, lay = _walk(buf, src)
    arr = np.frombuffer(buf, dtype=np.uint8)
    hdr = arr[offs[:, None] + np.arange(lay.dtype.itemsize)].view(lay.dtype).reshape(-1)
    return src, buf, offs, hdr, problem, lay


def _channel_code(channel: Union[str, int], src: Path, present) -> int:
    if isinstance(channel, (int, np.integer)):
        code = int(channel)
    else:
        ch = str(channel).strip().lower().replace("-", "_").replace(" ", "_")
        alias = {v: k for k, v in CHANNELS.items()}
        alias.update({"down_scan": 2, "down": 2, "left": 3, "right": 4, "composite": 5})
        alias.update({_channel_name(c): int(c) for c in present})
        code = alias.get(ch, int(ch) if ch.isdigit() else -1)
    if code not in present:
        have = ", ".join(f"{_channel_name(c)} ({n})" for c, n in sorted(present.items()))
        raise InputError(f"{src}: no frames of channel '{channel}' (channels present: {have or 'none'})")
    return code


def list_channels(path) -> dict[str, int]:
    """Channel name -> number of frames in the log (only the channels present)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, _, _, hdr, _, _ = _headers(path)
    codes, counts = np.unique(hdr["channel"], return_counts=True)
    return {_channel_name(c): int(n) for c, n in zip(codes, counts)}


def read_sl2(path, channel: Union[str, int] = "primary") -> EchoTraces:
    """Read one channel of a Lowrance ``.sl2`` or ``.sl3`` log as :class:`EchoTraces`.

    ``channel``: ``primary``, ``secondary``, ``downscan`` (or ``sidescan_left``,
    ``sidescan_right``, ``sidescan`` when the log has them; an SL3's other channels as
    ``channel_7`` ...), or the channel type number."""
    src, buf, offs, hdr, problem, lay = _headers(path)
    codes, counts = np.unique(hdr["channel"], return_counts=True)
    present = {int(c): int(n) for c, n in zip(codes, counts)}
    code = _channel_code(channel, src, present)
    traces = _build(src, buf, offs, hdr, present, code, lay)
    _warn(src, offs, problem)
    return traces


def read_sl2_channels(path) -> dict[str, EchoTraces]:
    """Every channel of the log, from one pass over it: name -> :class:`EchoTraces`."""
    src, buf, offs, hdr, problem, lay = _headers(path)
    codes, counts = np.unique(hdr["channel"], return_counts=True)
    present = {int(c): int(n) for c, n in zip(codes, counts)}
    out = {_channel_name(c): _build(src, buf, offs, hdr, present, c, lay) for c in sorted(present)}
    _warn(src, offs, problem)
    return out


def _warn(src, offs, problem) -> None:
    if problem is not None:
        off, what = problem
        warn_truncated(src, off, f"{what} (returned {len(offs)} frames of all channels in all)",
                       int(np.searchsorted(offs, off)), unit="frames")


def _build(src, buf, offs, hdr, present, code, lay: _Layout = SL2_LAYOUT) -> EchoTraces:
    t0 = float(hdr["time_ms"][0])
    sel = np.flatnonzero(hdr["channel"] == code)
    h = hdr[sel]
    o = offs[sel]
    P = len(sel)
    n = h["packet_size"].astype(np.int64)
    width = int(n.max()) if P else 0
    # the samples follow the header: 144 bytes (SL2), the frame less its packet (SL3)
    first = o + (FRAME_HEADER if lay.fmt == 2 else h["frame_size"].astype(np.int64) - n)
    arr = np.frombuffer(buf, dtype=np.uint8)
    if P and np.all(n == width):
        samples = arr[first[:, None] + np.arange(width)]
    else:
        samples = np.zeros((P, width), dtype=np.uint8)
        for i in range(P):
            s = int(first[i])
            samples[i, :n[i]] = arr[s:s + int(n[i])]

    with np.errstate(invalid="ignore", over="ignore"):
        upper = h["upper_ft"].astype(float) * FT
        lower = h["lower_ft"].astype(float) * FT
        ok = np.isfinite(upper) & np.isfinite(lower) & (lower > upper) & (n > 0) & (np.abs(lower) < 1e5)
        sample_m = np.where(ok, (lower - upper) / np.maximum(n, 1), math.nan)
        range_start = np.where(ok, upper, math.nan)
        depth = h["depth_ft"].astype(float) * FT
        depth = np.where(np.isfinite(depth) & (depth > 0) & (depth < 1e5), depth, math.nan)
        lon, lat = mercator_to_lonlat(h["easting"], h["northing"])
        bad = ((h["easting"] == 0) & (h["northing"] == 0)) | ~np.isfinite(lat)
        x = np.where(bad, math.nan, lon)
        y = np.where(bad, math.nan, lat)
        cog = np.degrees(h["cog_rad"].astype(float))
        cog = np.where(np.isfinite(cog) & (np.abs(cog) <= 720), np.mod(cog, 360.0), math.nan)
        comp = np.degrees(h["heading_rad"].astype(float))
        comp = np.where(np.isfinite(comp) & (np.abs(comp) <= 720), np.mod(comp, 360.0), math.nan)
        speed = h["gps_speed_kn"].astype(float) * KNOT
        speed = np.where(np.isfinite(speed) & (speed >= 0) & (speed < 100), speed, math.nan)
        keel = h["keel_ft"].astype(float) * FT if lay.fmt == 2 else np.full(P, math.nan)
        keel = np.where(np.isfinite(keel) & (np.abs(keel) < 100), keel, math.nan)
    if lay.fmt == 2:
        freq = np.array([FREQUENCIES_KHZ.get(int(c), math.nan) for c in h["frequency"]]) if P else np.zeros(0)
    else:
        freq = np.full(P, math.nan)                    # (no known frequency field in SL3)
    time_s = (h["time_ms"].astype(float) - t0) / 1000.0

    extra = {
        "frame_index": h["frame_index"].astype(np.int64),
        "byte_offset": o,
        "frequency_code": h["frequency"].astype(np.int64),
        "compass_heading_deg": comp,
        "keel_depth_m": keel,
        "water_temperature_c": h["temperature_c"].astype(float),
        "altitude_m": h["altitude_ft"].astype(float) * FT,
        "water_speed_mps": h["water_speed_kn"].astype(float) * KNOT,
        "easting": h["easting"].astype(np.int64),
        "northing": h["northing"].astype(np.int64),
        "flags": h["flags"].astype(np.int64),
        "unit_time_ms": h["unit_time_ms"].astype(np.int64),
        "channels": {_channel_name(c): k for c, k in present.items()},
        "sample_m_source": "(lower limit - upper limit) / packet size",
        "log_format": lay.name,
    }
    return EchoTraces(samples, n, sample_m, range_start, time_s, depth, x, y, "degrees",
                      cog, speed, freq, None, 0.0, 1500.0, _channel_name(code), str(src), extra)


def _lonlat_to_mercator(lon_deg, lat_deg):
    """(lon, lat) in degrees -> Lowrance easting / northing (the inverse of :func:`mercator_to_lonlat`)."""
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    return lon * R_LOWRANCE, R_LOWRANCE * np.log(np.tan(math.pi / 4 + lat / 2))


def write_lowrance(path, channels, fmt: int = 3, unix_time_s: float = 1.7e9) -> None:
    """Write :class:`EchoTraces` (one per channel; its ``channel`` name or ``channel_N`` gives the
    channel type) as a Lowrance log, ``fmt`` 2 (SL2) or 3 (SL3, the sonar channels 0-5 with
    168-byte headers, others with 128), the pings of all channels in time order. Ranges in feet
    from ``range_start_m`` and ``sample_m``; positions (degrees) as Lowrance's Mercator; the
    unit's depth, course (``heading_deg``) and speed as the fields the reader takes them from.
    For tests and simulated data: the fields the reader ignores are left at 0."""
    from .base import atomic_write

    if fmt not in (2, 3):
        raise InputError(f"{path}: Lowrance format {fmt}: 2 (SL2) or 3 (SL3)")
    codes = {v: k for k, v in CHANNELS.items()}
    rows = []
    for tr in channels:
        name = str(tr.channel)
        code = codes.get(name, int(name[8:]) if name.startswith("channel_") and name[8:].isdigit() else -1)
        if not 0 <= code <= (5 if fmt == 2 else 15):
            raise InputError(f"{path}: channel {name!r} has no Lowrance {'SL2' if fmt == 2 else 'SL3'} type")
        for i in range(tr.n_pings):
            rows.append((float(tr.time_s[i]), code, i, tr))
    rows.sort(key=lambda r: (r[0], r[1]))
    out = bytearray(_file_header(fmt))
    prev = 0
    counts: dict = {}
    for t, code, i, tr in rows:
        n = int(tr.n_samples[i])
        hl = FRAME_HEADER if fmt == 2 else (168 if code <= 5 else SL3_HEADER)
        size = hl + n
        h = np.zeros(1, dtype=FRAME_DTYPE if fmt == 2 else SL3_DTYPE)
        pos = len(out)
        r0 = float(tr.range_start_m[i]) if np.isfinite(tr.range_start_m[i]) else 0.0
        x, y = (_lonlat_to_mercator(tr.x[i], tr.y[i]) if np.isfinite(tr.x[i]) and np.isfinite(tr.y[i])
                else (0.0, 0.0))
        vals = {"frame_offset": pos, "frame_size": size, "prev_frame_size": prev, "channel": code,
                "packet_size": n, "frame_index": counts.get(code, 0), "upper_ft": r0 / FT,
                "lower_ft": (r0 + float(tr.sample_m[i]) * n) / FT,
                "depth_ft": float(tr.unit_depth_m[i]) / FT if np.isfinite(tr.unit_depth_m[i]) else 0.0,
                "gps_speed_kn": (float(tr.speed_mps[i]) / KNOT if tr.speed_mps is not None
                                 and np.isfinite(tr.speed_mps[i]) else 0.0),
                "easting": int(round(float(x))), "northing": int(round(float(y))),
                "cog_rad": (math.radians(float(tr.heading_deg[i])) if tr.heading_deg is not None
                            and np.isfinite(tr.heading_deg[i]) else 0.0),
                "time_ms": int(round(1000 * t)), "unit_time_ms": int(round(1000 * t))}
        for k, v in vals.items():
            h[k] = v
        counts[code] = counts.get(code, 0) + 1
        head = h.tobytes()
        out += head + bytes(hl - len(head)) + np.clip(tr.samples[i, :n], 0, 255).astype(np.uint8).tobytes()
        prev = size
    with atomic_write(path) as fh:
        fh.write(bytes(out))


def _file_header(fmt: int) -> bytes:
    """The 8-byte file header: format, version, block size, 0."""
    return np.array([fmt, 1 if fmt == 2 else 2, 3200, 0], dtype="<u2").tobytes()
