"""Humminbird sonar recordings (``Rnnnnn.DAT`` + ``Rnnnnn/B00N.SON`` + ``B00N.IDX``): the
down-looking beams as :class:`~sonarkit.core.traces.EchoTraces`.

Layout (public sources: PyHum's ``docs/data_formats.rst`` and PING-Mapper's
``docs/BinaryStructure.md``, by D. Buscombe and C. Bodine; the reading code here is our own)
--------------------------------------------------------------------------------------------
* ``.DAT`` (64 bytes on the 9xx / 11xx / Helix units, big-endian): byte 0 ``0xC1``, byte 1 the
  water type (0 fresh, 1 deep salt, 2 shallow salt), +20 the recording's Unix start time, +24 /
  +28 the start easting / northing, +32 the recording name (10 ASCII bytes), +44 the number of
  records, +48 the recording's length in ms. Other lengths (Solix 96/100, ONIX text) are read
  for what is certain (byte 0, the water type) or not at all: the ``.DAT`` is optional.
* ``.SON``: one file per beam (``B000`` down-looking low frequency, ``B001`` down-looking high
  frequency (200 kHz), ``B002`` / ``B003`` side-scan port / starboard, ``B004`` down-looking
  "mega"). Every ping is a header then ``n`` uint8 samples. The header starts with
  ``C0 DE AB 21`` and is a run of *tagged* values: a tag byte ``0x40-0x7F`` is followed by one
  byte, a tag byte ``0x80-0xBF`` by four (big-endian); ``A0 nnnn`` (the sample count) then ``21``
  close it. Tags read here: ``80`` record number, ``81`` ms since the start, ``82`` / ``83``
  easting / northing, ``84`` a GPS flag (2 bytes) then the heading in 0.1 degree (2 bytes),
  ``85`` a GPS flag then the speed (2 + 2 bytes), ``87`` the unit's depth, ``50`` the beam
  number, ``92`` the frequency in Hz, ``95`` (see below), ``A0`` the sample count. The header is
  parsed by its tags (so 67-, 72- and 152-byte headers all read) and the file's layout is then
  checked ping by ping: every ping must start with the magic, carry the same tags at the same
  places and end in ``21``, and its samples must fit in the bytes left before they are read.
* ``.IDX``: (ms since start, byte offset of the ping in the ``.SON``) as two big-endian uint32 per
  ping. It is checked against the ``.SON`` (size a multiple of 8, offsets increasing and inside
  the ``.SON``, agreeing with the pings found); the ``.SON`` itself is what the pings are read
  from, so a stale or damaged ``.IDX`` cannot send a read astray (``extra["idx"]`` says what the
  check found).

Units and what is assumed
-------------------------
* depth (tag 87) and speed (tag 85, low half) are in tenths (decimetres, dm/s: PING-Mapper's
  processing divides both by 10; the sample's depths, 1.0-6.6 m, confirm it for depth), heading
  (tag 84, low half) in tenths of a degree, time (tag 81) in ms, frequency (tag 92) in Hz.
* position: Humminbird's easting / northing are a Mercator on the International 1924 sphere
  (R = 6378388 m) with a latitude correction; as in PyHum / PING-Mapper
  ``lon = e / R`` and ``lat = atan(tan(atan(exp(n / R)) * 2 - pi/2) * 1.0067642927)`` (radians).
  x / y are lon / lat in degrees (``nav_units="degrees"``); (0, 0) is NaN.
* sample spacing: **not documented**. Tag ``95`` holds 26 on every ping of the sample, and 26 m
  over its 1495 samples (17.4 mm a sample) places the unit's own depth on the leading edge of
  the first bottom echo (checked by the tests on the pings where the unit is self-consistent).
  We therefore read tag 95 as the ping's range in metres and use ``sample_m = range / n``; with
  no tag 95 (or a value outside 0.5-1000) ``sample_m`` is NaN and ``extra["sample_m_source"]``
  says so.
* no transducer depth or sound speed is recorded (``transducer_depth_m=0``, ``sound_speed`` the
  model default 1500 m/s; the water type is in ``extra``).

Failures: a missing / unreadable file is an :class:`InputError`, one that is not a Humminbird
``.SON`` (empty, random, another format) a :class:`FormatError`, both one line naming the file.
A truncated ``.SON`` or one with a corrupt region (the reader resynchronises on the next
``C0 DE AB 21`` whose header checks out) returns the readable pings with one
:class:`TruncatedDataWarning`.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.errors import FormatError, InputError
from ..core.traces import EchoTraces
from .base import read_regular, regular_file, warn_truncated

__all__ = ["read_humminbird", "list_beams", "find_recording", "MAGIC", "BEAMS",
           "hum_to_lonlat"]

MAGIC = b"\xc0\xde\xab\x21"
END = 0x21
#: beam number (tag 50, and the N of B00N.SON) -> our channel name stem
BEAMS = {0: "down_low", 1: "down_high", 2: "side_port", 3: "side_starboard", 4: "down_mega"}
DOWN_BEAMS = (1, 0, 4)          # "down": the high (200 kHz) beam first, then the others
R_HUM = 6378388.0
MAX_HEADER = 512                # longest header we accept (known: 67, 72, 152 bytes)
MAX_SAMPLES = 1 << 20           # samples in one ping, at most


def hum_to_lonlat(e, n):
    """Humminbird easting / northing -> (lon, lat) in degrees (PyHum's / PING-Mapper's formula)."""
    e = np.asarray(e, dtype=float)
    n = np.asarray(n, dtype=float)
    lon = np.degrees(e / R_HUM)
    lat = np.degrees(np.arctan(np.tan(np.arctan(np.exp(n / R_HUM)) * 2.0 - math.pi / 2) * 1.0067642927))
    return lon, lat


# ------------------------------------------------------------------------------------------------
# finding the files


def _son_files(folder: Path) -> dict[int, Path]:
    out = {}
    if folder.is_dir():
        for p in folder.iterdir():
            nm = p.name.upper()
            if len(nm) == 8 and nm.startswith("B00") and nm.endswith(".SON") and nm[3].isdigit() and p.is_file():
                out[int(nm[3])] = p
    return out


def find_recording(path) -> tuple[Optional[Path], dict[int, Path]]:
    """The ``.DAT`` (or None) and the ``{beam: .SON}`` of the recording ``path`` names: the ``.DAT``,
    one ``.SON`` or the recording's folder (or its name without ``.DAT``)."""
    path = Path(path)
    dat: Optional[Path] = None
    if path.suffix.upper() == ".SON":
        regular_file(path, "a Humminbird .SON file")
        folder = path.parent
        sons = _son_files(folder) or {}
        for cand in (folder.with_suffix(".DAT"), folder.with_suffix(".dat")):
            if cand.is_file():
                dat = cand
        if dat is None:
            dats = sorted(p for p in folder.glob("*") if p.suffix.upper() == ".DAT" and p.is_file())
            dat = dats[0] if len(dats) == 1 else None
        nm = path.name.upper()
        if nm.startswith("B00") and nm[3:4].isdigit():
            sons[int(nm[3])] = path
        else:                                        # an odd name: read this file as given
            sons = {-1: path}
        return dat, sons
    if path.suffix.upper() == ".DAT":
        regular_file(path, "a Humminbird .DAT file")
        dat = path
        for folder in (path.with_suffix(""), path.parent):
            sons = _son_files(folder)
            if sons:
                return dat, sons
        raise InputError(f"{path}: no B00N.SON beside this .DAT (looked in {path.with_suffix('')} and {path.parent})")
    if path.is_dir():
        sons = _son_files(path)
        if sons:
            for cand in (path.with_suffix(".DAT"), path.with_suffix(".dat")):
                if cand.is_file():
                    dat = cand
            if dat is None:
                dats = sorted(p for p in path.iterdir() if p.suffix.upper() == ".DAT" and p.is_file())
                dat = dats[0] if len(dats) == 1 else None
            return dat, sons
        raise InputError(f"{path}: no Humminbird B00N.SON file in this folder")
    for cand in (path.with_suffix(".DAT"), path.with_suffix(".dat")):
        if cand.is_file():
            return find_recording(cand)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    regular_file(path, "a Humminbird recording")
    raise FormatError(f"{path}: not a Humminbird recording (give the .DAT, a B00N.SON or the recording folder)")


def read_dat(path: Path) -> dict:
    """What is certain in a ``.DAT``; {} when it is not one we know (it is optional)."""
    try:
        st = regular_file(path, "a Humminbird .DAT file")
        if st.st_size > 1 << 16:
            return {}
        b = path.read_bytes()
    except (InputError, OSError):
        return {}
    out: dict = {"dat_bytes": len(b)}
    if len(b) >= 2 and b[0] in (0xC1, 0xC3):
        codes = {0: "fresh", 1: "deep salt", 2: "shallow salt"} if b[0] == 0xC1 else {1: "fresh", 2: "shallow salt", 3: "deep salt"}
        out["water_type"] = codes.get(b[1], "unknown")
    if len(b) == 64 and b[0] == 0xC1:
        unix, e, n = struct.unpack_from(">Iii", b, 20)
        name = b[32:42].split(b"\0")[0].decode("ascii", "replace")
        nrec, length_ms = struct.unpack_from(">II", b, 44)
        out.update(unix_time=unix, start_easting=e, start_northing=n, recording=name,
                   dat_records=nrec, dat_length_ms=length_ms)
    return out


def list_beams(path) -> dict[str, Path]:
    """Channel name -> ``.SON`` of the recording ``path`` names (names as in :data:`BEAMS`)."""
    _, sons = find_recording(path)
    return {BEAMS.get(k, f"beam{k}"): p for k, p in sorted(sons.items())}


# ------------------------------------------------------------------------------------------------
# parsing a .SON


def _layout(buf: bytes, o: int, end: int):
    """Parse the tagged header at ``o``: ((tag, value offset from o, size) ..., header length) or
    None when it is not a header that checks out."""
    if buf[o:o + 4] != MAGIC:
        return None
    p = o + 4
    lim = min(end, o + MAX_HEADER)
    fields = []
    while p < lim:
        t = buf[p]
        if t == END:
            if fields and fields[-1][0] == 0xA0:
                return tuple(fields), p + 1 - o
            return None
        if 0x40 <= t < 0x80:
            size = 1
        elif 0x80 <= t < 0xC0:
            size = 4
        else:
            return None
        if p + 1 + size > lim:
            return None
        fields.append((t, p + 1 - o, size))
        p += 1 + size
    return None


def _matches(buf: bytes, o: int, layout, hlen: int, end: int) -> int:
    """Samples of the ping at ``o`` if it has the file's layout and its samples fit, else -1."""
    if o + hlen > end or buf[o:o + 4] != MAGIC or buf[o + hlen - 1] != END:
        return -1
    for t, off, _ in layout:
        if buf[o + off - 1] != t:
            return -1
    n = int.from_bytes(buf[o + hlen - 5:o + hlen - 1], "big")
    if n > MAX_SAMPLES:
        return -1
    return n


def _walk(buf: bytes, src: Path):
    """Ping offsets and sample counts of one .SON; (offsets, counts, layout, hlen, problem)."""
    end = len(buf)
    o = buf.find(MAGIC)
    first_problem = None
    if o > 0:
        first_problem = (max(o, 0), "unexpected bytes before the first ping")
    lay = None
    while o >= 0:
        lay = _layout(buf, o, end)
        if lay is not None:
            break
        if first_problem is None:
            first_problem = (o, "a ping header that does not check out")
        o = buf.find(MAGIC, o + 1)
    if lay is None:
        raise FormatError(f"{src}: not a Humminbird .SON file (no ping header C0 DE AB 21 that checks out)")
    layout, hlen = lay
    offs: list[int] = []
    counts: list[int] = []
    while o < end:
        n = _matches(buf, o, layout, hlen, end)
        if n >= 0 and o + hlen + n <= end:
            offs.append(o)
            counts.append(n)
            o += hlen + n
            continue
        if first_problem is None:
            if n >= 0 or o + hlen > end:
                first_problem = (o, "truncated ping")
            else:
                first_problem = (o, "corrupt ping")
        nxt = buf.find(MAGIC, o + 1)
        if nxt < 0:
            break
        o = nxt
    return np.asarray(offs, dtype=np.int64), np.asarray(counts, dtype=np.int64), layout, hlen, first_problem


def _check_idx(idx_path: Optional[Path], son_size: int, offs: np.ndarray) -> str:
    if idx_path is None or not idx_path.is_file():
        return "absent"
    try:
        size = idx_path.stat().st_size
        if size % 8:
            return f"size {size} is not a multiple of 8"
        if size // 8 > son_size // 8 + 1:
            return f"{size // 8} entries: more than the .SON could hold"
        a = np.fromfile(idx_path, dtype=">u4").reshape(-1, 2)
    except (OSError, ValueError):
        return "unreadable"
    io = a[:, 1].astype(np.int64)
    if len(io) and (np.any(np.diff(io) <= 0) or io[-1] >= son_size):
        return "offsets not increasing or beyond the .SON"
    if len(io) != len(offs) or not np.array_equal(io, offs):
        return f"disagrees with the .SON ({len(io)} entries, {len(offs)} pings found)"
    return "ok"


def _field(hdr: np.ndarray, layout, tag: int, half: Optional[int] = None, signed: bool = False):
    for t, off, size in layout:
        if t == tag:
            cols = hdr[:, off:off + size].astype(np.int64)
            if size == 1:
                return cols[:, 0]
            v = (cols[:, 0] << 24) | (cols[:, 1] << 16) | (cols[:, 2] << 8) | cols[:, 3]
            if half == 0:
                return v >> 16
            if half == 1:
                return v & 0xFFFF
            if signed:
                v = np.where(v >= 1 << 31, v - (1 << 32), v)
            return v
    return None


def _pick_channel(sons: dict[int, Path], channel, src: Path) -> tuple[int, Path]:
    ch = str(channel).strip().lower() if channel is not None else "down"
    if -1 in sons:
        return -1, sons[-1]
    if ch == "down":
        for b in DOWN_BEAMS:
            if b in sons:
                return b, sons[b]
        raise InputError(f"{src}: no down-looking beam (B000/B001/B004.SON) in this recording "
                         f"(found: {', '.join(BEAMS.get(k, str(k)) for k in sorted(sons))})")
    names = {v: k for k, v in BEAMS.items()}
    names.update({f"b00{k}": k for k in range(10)})
    names.update({"down_200khz": 1, "high": 1, "low": 0, "mega": 4, "port": 2, "starboard": 3})
    b = names.get(ch)
    if b is None and ch.isdigit():
        b = int(ch)
    if b is None or b not in sons:
        raise InputError(f"{src}: no channel '{channel}' in this recording "
                         f"(found: {', '.join(BEAMS.get(k, str(k)) for k in sorted(sons))}; or 'down')")
    return b, sons[b]


def read_humminbird(path, channel: str = "down") -> EchoTraces:
    """Read one beam of a Humminbird recording as :class:`EchoTraces`.

    ``path``: the ``.DAT``, a ``B00N.SON`` or the recording's folder (or its name). ``channel``:
    ``"down"`` (the 200 kHz beam ``B001``, else the first down-looking one), or a name of
    :data:`BEAMS` (``down_high``, ``down_low``, ``down_mega``, ``side_port``, ``side_starboard``),
    or ``B00N``. When ``path`` is a ``.SON`` with another name, that file is read.
    The channel is named ``down_200khz`` etc. from the beam and the frequency its headers give."""
    src = Path(path)
    dat, sons = find_recording(src)
    beam, son = _pick_channel(sons, channel, src)
    buf = read_regular(son, "a Humminbird .SON file")
    offs, counts, layout, hlen, problem = _walk(buf, son)
    if len(offs) == 0:
        raise FormatError(f"{son}: no complete Humminbird ping in the file")
    P = len(offs)
    arr = np.frombuffer(buf, dtype=np.uint8)
    hdr = arr[offs[:, None] + np.arange(hlen)]
    width = int(counts.max())
    samples = np.zeros((P, width), dtype=np.uint8)
    starts = offs + hlen
    for i in range(P):
        s = int(starts[i])
        c = int(counts[i])
        samples[i, :c] = arr[s:s + c]

    time_ms = _field(hdr, layout, 0x81)
    e = _field(hdr, layout, 0x82, signed=True)
    n = _field(hdr, layout, 0x83, signed=True)
    heading = _field(hdr, layout, 0x84, half=1)
    speed = _field(hdr, layout, 0x85, half=1)
    depth = _field(hdr, layout, 0x87)
    freq = _field(hdr, layout, 0x92)
    beam_no = _field(hdr, layout, 0x50)
    rng95 = _field(hdr, layout, 0x95)
    record = _field(hdr, layout, 0x80)

    nan = np.full(P, math.nan)
    time_s = time_ms / 1000.0 if time_ms is not None else nan
    unit_depth = np.where(depth > 0, depth / 10.0, math.nan) if depth is not None else nan
    heading_deg = np.where(heading <= 3600, heading / 10.0, math.nan) if heading is not None else nan
    speed_mps = speed / 10.0 if speed is not None else nan
    freq_khz = np.where(freq > 0, freq / 1000.0, math.nan) if freq is not None else nan
    if e is not None and n is not None:
        lon, lat = hum_to_lonlat(e, n)
        bad = ((e == 0) & (n == 0)) | ~np.isfinite(lat) | (np.abs(lat) > 90)
        x = np.where(bad, math.nan, lon)
        y = np.where(bad, math.nan, lat)
        nav_units = "degrees"
    else:
        x = y = nan
        nav_units = ""
    if rng95 is not None:
        ok = (rng95 >= 0.5) & (rng95 <= 1000) & (counts > 0)
        sample_m = np.where(ok, rng95 / np.maximum(counts, 1), math.nan)
        sm_src = "tag 95 read as the ping's range in metres, divided by the ping's sample count"
    else:
        sample_m = nan
        sm_src = "unknown: no tag 95 in the headers"

    if beam < 0 and beam_no is not None:
        beam = int(np.bincount(np.clip(beam_no, 0, 255)).argmax())
    stem = BEAMS.get(beam, f"beam{beam}")
    fk = np.nanmedian(freq_khz) if np.isfinite(freq_khz).any() else math.nan
    if stem.startswith("down") and math.isfinite(fk):
        name = f"down_{fk:g}khz"
    else:
        name = stem

    idx_status = _check_idx(son.with_suffix(".IDX") if son.with_suffix(".IDX").is_file() else son.with_suffix(".idx"),
                            len(buf), offs)
    extra = dict(read_dat(dat)) if dat is not None else {}
    extra.update(beam=beam, beam_name=stem, son=str(son), dat=str(dat) if dat else "", idx=idx_status,
                 header_bytes=hlen, sample_m_source=sm_src, byte_offset=offs,
                 record=record if record is not None else np.arange(P),
                 tags=[hex(t) for t, _, _ in layout])
    traces = EchoTraces(samples, counts, sample_m, 0.0, time_s, unit_depth, x, y, nav_units,
                        heading_deg, speed_mps, freq_khz, None, 0.0, 1500.0, name, str(son), extra)
    if problem is not None:
        off, what = problem
        warn_truncated(son, off, f"{what} (returned {P} pings in all)", int(np.searchsorted(offs, off)),
                       unit="pings")
    return traces
