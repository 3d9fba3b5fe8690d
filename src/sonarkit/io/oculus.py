"""Blue Print Subsea Oculus multibeam sonars: ``SimplePingResult`` messages as a network capture
(or liboculus' raw ``.oculus``/``.raw`` log) holds them, one after another, little-endian and
byte-packed.

Layout (established from the Oculus SDK header ``Oculus.h`` as vendored by
apl-ocean-engineering/liboculus, ``thirdparty/Oculus/Oculus.h``, and liboculus'
``include/liboculus/SimplePingResult.h`` / ``GainData.h``; the version 2 structures from the later
SDK header, which names ``OculusSimpleFireMessage2`` / ``OculusSimplePingResult2``, and liboculus'
``SonarPlayer``, which picks them when ``msgVersion == 2``). Our own code, nothing copied.

``OculusMessageHeader`` (16 bytes)::

    u16 oculusId (0x4f53, the bytes "SO")   u16 srcDeviceId   u16 dstDeviceId
    u16 msgId (0x23 = SimplePingResult)     u16 msgVersion    u32 payloadSize   u16 spare

``OculusSimpleFireMessage`` (the header, then 37 bytes)::

    u8 masterMode (1 = low frequency, 2 = high)  u8 pingRate  u8 networkSpeed  u8 gammaCorrection
    u8 flags (bit 0 range in metres, bit 1 16-bit data, bit 2 gain sent, bit 3 simple return)
    f64 range  f64 gainPercent  f64 speedOfSound  f64 salinity

version 2 (``OculusSimpleFireMessage2``) appends ``u32 extFlags, u32 reserved0[2],
u32 beaconLocatorFrequency, u32 reserved1[5]`` (36 bytes).

``OculusSimplePingResult`` (v1, after the fire message)::

    u32 pingId  u32 status  f64 frequency  f64 temperature  f64 pressure  f64 speedOfSoundUsed
    u32 pingStartTime  u8 dataSize (0..3 = 8/16/24/32-bit)  f64 rangeResolution
    u16 nRanges  u16 nBeams  u32 imageOffset  u32 imageSize  u32 messageSize

``OculusSimplePingResult2`` (v2)::

    u32 pingId  u32 status  f64 frequency  f64 temperature  f64 pressure  f64 heading  f64 pitch
    f64 roll  f64 speedOfSoundUsed  f64 pingStartTime (s since power-up)  u8 dataSize
    f64 rangeResolution  u16 nRanges  u16 nBeams  u32 spare0..3  u32 imageOffset  u32 imageSize
    u32 messageSize

Right after these structures comes the bearing table, ``nBeams`` int16 in hundredths of a degree;
the image starts at ``imageOffset`` from the message's first byte: ``nRanges`` rows, one per
range line (nearest first), each ``nBeams`` samples of ``dataSize``; when the gain flag is set
every row starts with a 4-byte gain (liboculus reads it as a float32), so
``imageSize = nRanges * (nBeams * size + 4)``. ``messageSize`` is the message's total length.
(``payloadSize`` is ``messageSize`` less the 16-byte header, as in the sample capture; we trust
the image offsets and sizes, checked against the file, and look for the next "SO" marker after the
image.)

ViewPoint's own log files (``.oculus``) are read too (layouts from the SDK's ``RmLogger.h`` as
public Oculus driver repositories carry it, and the ``oculus-python`` package's v2 schema):

* **v1, a record file**: a 48-byte header (``u32 0x11223344, u32 header size, char[16] source,
  u16 version, u16 encryption, 4 pad, i64 key, f64 creation time``), then records, each a 40-byte
  header (``u32 0xAABBCCDD, u32 header size, u16 type (10: sonar), u16 version, 4 pad, f64 time
  (Unix s), u16 compression (0 none, 1 Qt qCompress), 2 pad, u32 original size, u32 payload size,
  4 pad``) and its payload, the message as the sonar sent it. Records are walked by their sizes
  (checked against the file); a damaged one is reported and the walk resumes at the next record
  marker; the frames take the record's time.
* **v2, an SQLite database** (``SQLite format 3``): the ``data`` table's rows of ``type`` 10, in
  ``entryId`` order, ``payload`` one message, ``timestamp`` ms since the epoch. It is read through
  ``sqlite3`` (read only): a ping's image spans the database's overflow pages, which a byte scan
  would read as one run of garbage.

Frames: ``polar`` is the image transposed (rows = beams, bearings ascending port to starboard:
the Oculus' negative bearings are to port, as ours); ranges are bin centres
``(i + 0.5) * rangeResolution``. The input picture is the stored image itself, one row per range
line, near range in row 0: geometry ``polar_range_rows`` with ``far_at_top = False`` (row index =
range index, as a viewer shows the raw array) and ``port_at_left`` true unless the bearing table
is descending. The per-row gains (when sent) are kept in ``extra["row_gain"]``; intensities are
the counts as sent (no gain compensation).

Robustness: the reader scans for the marker, so other messages or garbage between pings are
skipped; every size is checked against what is left of the file before anything is allocated.
A truncated or corrupt stretch yields the readable frames and one
:class:`~sonarkit.core.TruncatedDataWarning` naming the file and the byte offset; a file with no
readable SimplePingResult is a :class:`~sonarkit.core.FormatError`.
"""

from __future__ import annotations

import math
import mmap
import struct
import warnings
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

from ..core.errors import FormatError, InputError, TruncatedDataWarning
from ..core.fls import FLSFrame, InputGeometry

__all__ = ["OCULUS_ID", "MSG_SIMPLE_PING_RESULT", "read_oculus", "is_oculus", "sniff_oculus",
           "write_oculus"]

OCULUS_ID = 0x4F53
MARKER = b"SO"
MSG_SIMPLE_PING_RESULT = 0x23
MSG_IDS = {0x15, 0x22, 0x23, 0x55, 0x80, 0xFF, 0x01, 0x02, 0x03, 0x04}   # message types, loosely

_HEAD = struct.Struct("<HHHHHIH")                       # 16
_FIRE = struct.Struct("<BBBBBdddd")                     # 37
_FIRE2_EXT = struct.Struct("<IIII5I")                   # 36
_PING1 = struct.Struct("<IIddddIBdHHIII")               # 69
_PING2 = struct.Struct("<IIddddddddBdHH4IIII")          # 113
V1_SIZE = _HEAD.size + _FIRE.size + _PING1.size         # 122
V2_SIZE = _HEAD.size + _FIRE.size + _FIRE2_EXT.size + _PING2.size   # 202
_DATA_SIZES = {0: 1, 1: 2, 2: 3, 3: 4}
MAX_BEAMS = 2048
MAX_RANGES = 1 << 16
FLAG_GAIN = 0x04
# ViewPoint logs (the SDK's RmLogger): v1 a record file, v2 an SQLite database
LOG_MAGIC = 0x11223344
ITEM_MAGIC = 0xAABBCCDD
LOG_SONAR = 10                                           # a record of sonar messages
SQLITE_MAGIC = b"SQLite format 3\x00"
MAX_RECORD = 1 << 26                                     # a record's unpacked payload, at most
_LOG_HEAD = struct.Struct("<II16sHH4xqd")                # 48: magic, size, source, version, encryption, key, time
_ITEM_HEAD = struct.Struct("<IIHH4xdH2xII4x")            # 40: magic, size, type, version, time, compression,
#                                                          original size, payload size
_ITEM_MAGIC_BYTES = struct.pack("<I", ITEM_MAGIC)
_U32 = struct.Struct("<I")
_U32BE = struct.Struct(">I")
_U16BE = struct.Struct(">H")


def sniff_oculus(head: bytes) -> bool:
    """Does a file starting with ``head`` look like Oculus messages (a plausible header at 0)?"""
    if len(head) >= 4 and _U32.unpack_from(head, 0)[0] == LOG_MAGIC:
        return True                                    # a ViewPoint v1 log
    if len(head) < _HEAD.size or head[:2] != MARKER:
        return False
    _, _, _, msg_id, ver, payload, _ = _HEAD.unpack_from(head, 0)
    return msg_id in MSG_IDS and ver < 16 and payload < (1 << 28)


def is_oculus(path) -> bool:
    try:
        with open(path, "rb") as fh:
            return sniff_oculus(fh.read(64))
    except OSError:
        return False


class _Bad(Exception):
    """A candidate message that does not parse (message names the reason)."""


def _finite(x: float) -> Optional[float]:
    return float(x) if math.isfinite(x) else None


def _parse(buf, off: int, size: int):
    """Parse the SimplePingResult starting at ``off``. Returns (fields, bearings_cdeg, image_off,
    n_ranges, n_beams, sample_size, gain, end) or raises :class:`_Bad` (with ``truncated``
    telling whether the file ended inside the message)."""
    left = size - off
    if left < _HEAD.size:
        raise _Bad("truncated header", True)
    oid, src, dst, msg_id, ver, payload, _ = _HEAD.unpack_from(buf, off)
    if oid != OCULUS_ID:
        raise _Bad("no marker", False)
    v2 = ver == 2
    fixed = V2_SIZE if v2 else V1_SIZE
    if left < fixed:
        raise _Bad("truncated ping header", True)
    p = off + _HEAD.size
    master, rate, netspeed, gamma, flags, rng, gain_pc, sos, salinity = _FIRE.unpack_from(buf, p)
    p += _FIRE.size
    f = {"msg_version": int(ver), "src_device_id": int(src), "dst_device_id": int(dst),
         "master_mode": int(master), "ping_rate": int(rate), "network_speed": int(netspeed),
         "gamma_correction": int(gamma), "flags": int(flags), "range_demand": _finite(rng),
         "gain_percent": _finite(gain_pc), "speed_of_sound_demand": _finite(sos),
         "salinity": _finite(salinity)}
    if v2:
        ext = _FIRE2_EXT.unpack_from(buf, p)
        p += _FIRE2_EXT.size
        f["ext_flags"] = int(ext[0])
        f["beacon_locator_frequency"] = int(ext[3])
        (ping_id, status, freq, temp, pres, heading, pitch, roll, sos_used, t_start, dsize, res,
         n_r, n_b, _s0, _s1, _s2, _s3, img_off, img_size, msg_size) = _PING2.unpack_from(buf, p)
        f.update(heading_deg=_finite(heading), pitch_deg=_finite(pitch), roll_deg=_finite(roll))
        f["ping_start_time_s"] = _finite(t_start)
    else:
        (ping_id, status, freq, temp, pres, sos_used, t_start, dsize, res, n_r, n_b, img_off,
         img_size, msg_size) = _PING1.unpack_from(buf, p)
        f["ping_start_time"] = int(t_start)
    f.update(ping_id=int(ping_id), status=int(status), frequency_hz=_finite(freq),
             temperature_c=_finite(temp), pressure_bar=_finite(pres),
             speed_of_sound=_finite(sos_used), range_resolution_m=_finite(res))
    if dsize not in _DATA_SIZES:
        raise _Bad(f"data size code {dsize}", False)
    s = _DATA_SIZES[dsize]
    if not (1 <= n_b <= MAX_BEAMS and 1 <= n_r <= MAX_RANGES):
        raise _Bad(f"{n_r} ranges x {n_b} beams", False)
    if not (math.isfinite(res) and 1e-6 < res < 10.0):
        raise _Bad(f"range resolution {res}", False)
    table_end = off + fixed + 2 * n_b
    if img_off < fixed + 2 * n_b or img_off > (1 << 28):
        raise _Bad(f"image offset {img_off}", False)
    plain = n_r * n_b * s
    with_gain = n_r * (n_b * s + 4)
    if img_size == plain and not (flags & FLAG_GAIN and img_size == with_gain):
        gain = False
    elif img_size == with_gain:
        gain = True
    else:
        raise _Bad(f"image size {img_size} for {n_r} x {n_b} samples of {s} bytes", False)
    end = off + img_off + img_size
    if table_end > size or end > size:
        raise _Bad("truncated image", True)
    bear = np.frombuffer(buf, dtype="<i2", count=n_b, offset=off + fixed).astype(float)
    f["gain_sent"] = gain
    f["data_bits"] = 8 * s
    f["message_size"] = int(msg_size)
    return f, bear, off + img_off, n_r, n_b, s, gain, end


def _image(buf, start: int, n_r: int, n_b: int, s: int, gain: bool):
    stride = n_b * s + (4 if gain else 0)
    raw = np.frombuffer(buf, dtype=np.uint8, count=n_r * stride, offset=start).reshape(n_r, stride)
    gains = None
    if gain:
        with np.errstate(invalid="ignore", over="ignore"):       # damaged gains may be NaN payloads
            gains = raw[:, :4].copy().view("<f4").reshape(n_r).astype(float)
        raw = raw[:, 4:]
    if s == 1:
        img = raw.astype(np.float32)
    elif s == 2:
        img = raw.copy().view("<u2").reshape(n_r, n_b).astype(np.float32)
    elif s == 4:
        img = raw.copy().view("<u4").reshape(n_r, n_b).astype(np.float32)
    else:                                             # 24-bit little-endian
        r3 = raw.reshape(n_r, n_b, 3).astype(np.uint32)
        img = (r3[..., 0] | (r3[..., 1] << 8) | (r3[..., 2] << 16)).astype(np.float32)
    return img, gains


def read_oculus(path, **_options) -> Iterator[FLSFrame]:
    """The SimplePingResult frames (v1 and v2) of an Oculus capture, in file order.

    Other Oculus messages and bytes between messages are skipped. See the module docstring for
    the layout, the geometry and the error behaviour."""
    path = Path(path)
    from .base import open_recording

    with open_recording(path, "an Oculus recording") as fh:
        size = _fsize(fh)
        if size == 0:
            raise FormatError(f"{path}: not an Oculus recording (file is empty)")
        from .sqlite_pages import guess_page_size, header_ok

        magic = fh.read(len(SQLITE_MAGIC)) == SQLITE_MAGIC
        page = guess_page_size(path) if magic or not sniff_oculus(_head(fh)) else None
        head = _head(fh, 100)
        if magic and header_ok(head):
            hp = int.from_bytes(head[16:18], "big")
            odd = page is not None and (page != (65536 if hp == 1 else hp) or head[20] != 0)
            n = 0
            try:
                for f in _sqlite_frames(path):
                    n += 1
                    yield f
                return
            except FormatError:
                # a header SQLite accepts may still be wrong (a page size or reserved bytes
                # damaged into other valid values, unlike its pages): nothing readable, the pages
                # on their own
                if n or not odd:
                    raise
        # (a damaged header, its magic string too or only its page size or fractions: SQLite
        # refuses the file, and read as a byte stream its pings, split over pages, are garbage)
        if magic and page is None:
            raise FormatError(f"{path}: an SQLite file whose header is damaged, and no page size found in its pages")
        if page is not None:
            # a ViewPoint v2 log whose database header is damaged: SQLite's pages, not a stream
            yield from _damaged_sqlite_frames(path, page)
            return
        try:
            buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except (ValueError, OSError) as exc:
            raise InputError(f"{path}: cannot read ({exc})") from None
        try:
            yield from _frames(path, buf, size)
        finally:
            try:
                buf.close()
            except BufferError:                        # a frame still views the map
                pass


def _fsize(fh) -> int:
    import os
    return os.fstat(fh.fileno()).st_size


class _Acc:
    """What a read has met so far: frames yielded, whether a marker was seen, the first damage."""

    __slots__ = ("index", "seen_marker", "problem")

    def __init__(self):
        self.index = 0
        self.seen_marker = False
        self.problem: Optional[str] = None      # where the first damage is ("byte N", "data row N")

    def damaged(self, where: str) -> None:
        if self.problem is None:
            self.problem = where


def _frames(path: Path, buf, size: int) -> Iterator[FLSFrame]:
    """The frames of a file: a ViewPoint log (v1 record file) walked record by record, else the
    bytes scanned for messages."""
    acc = _Acc()
    if size >= _LOG_HEAD.size and _U32.unpack_from(buf, 0)[0] == LOG_MAGIC:
        yield from _log_frames(path, buf, size, acc)
    else:
        yield from _scan(path, buf, 0, size, acc)
    _finish(path, acc)


def _finish(path: Path, acc: _Acc) -> None:
    if acc.index == 0:
        if not acc.seen_marker:
            raise FormatError(f"{path}: not an Oculus recording (no 0x4f53 message marker)")
        if acc.problem is not None:
            raise FormatError(f"{path}: no readable Oculus SimplePingResult (damaged message at "
                              f"{acc.problem})")
        raise FormatError(f"{path}: not an Oculus recording (no SimplePingResult message)")
    if acc.problem is not None:
        warnings.warn(TruncatedDataWarning(
            f"{path}: truncated or corrupt Oculus message at {acc.problem}; {acc.index} frame(s) read"))


def _scan(path: Path, buf, start: int, size: int, acc: _Acc, time_s: Optional[float] = None,
          where: Optional[str] = None) -> Iterator[FLSFrame]:
    """The SimplePingResult frames in ``buf[start:size]``, found by their marker. ``time_s``: the
    frames' time (a log record's), else the ping's own start time; ``where``: the damage's place to
    report (a log's record), else the byte offset."""
    off = start
    last_end = -1
    while off < size:
        k = buf.find(MARKER, off, size)
        if k < 0:
            break
        acc.seen_marker = True
        off = k + 1
        if size - k < _HEAD.size:
            # the file ends inside a header: a ping's (its id says so, or it follows the last one)
            left = size - k
            if (left >= 8 and buf[k + 6:k + 8] == b"\x23\x00") or (left < 8 and k == last_end):
                acc.damaged(where or f"byte {k}")
            break
        _, _, _, msg_id, ver, _, _ = _HEAD.unpack_from(buf, k)
        if msg_id != MSG_SIMPLE_PING_RESULT or ver > 2:
            continue                                   # another message, or "SO" in other bytes
        try:
            f, bear, img_start, n_r, n_b, s, gain, end = _parse(buf, k, size)
        except (_Bad, struct.error):
            acc.damaged(where or f"byte {k}")
            continue
        img, gains = _image(buf, img_start, n_r, n_b, s, gain)
        bearings = np.deg2rad(bear / 100.0)
        port_at_left = True
        if n_b > 1 and np.all(np.diff(bearings) < 0):
            bearings = bearings[::-1]
            img = img[:, ::-1]
            port_at_left = False
        elif n_b > 1 and np.any(np.diff(bearings) <= 0):
            acc.damaged(where or f"byte {k}")          # a corrupt bearing table
            continue
        ranges = (np.arange(n_r) + 0.5) * f["range_resolution_m"]
        extra = dict(f)
        if gains is not None:
            extra["row_gain"] = gains.tolist()
        t = time_s if time_s is not None else f.get("ping_start_time_s")
        yield FLSFrame(polar=np.ascontiguousarray(img.T), bearings=bearings, ranges=ranges,
                       time_s=float(t) if t is not None else math.nan, index=acc.index, source=path.name,
                       units="m",
                       geometry=InputGeometry("polar_range_rows", shape=(n_r, n_b), far_at_top=False,
                                              port_at_left=port_at_left),
                       extra=extra)
        acc.index += 1
        off = last_end = end


def _payload(data, compression: int, original: int) -> Optional[bytes]:
    """A log record's payload as sent: as stored, or Qt's qCompress undone (``compression`` 1: a
    big-endian u32 of the original size, then a zlib stream), bounded by the original size the
    record states (at most :data:`MAX_RECORD` bytes); None when it does not unpack to that size."""
    import zlib

    if compression == 0:
        return bytes(data)
    if compression != 1 or len(data) < 4 or not 0 < original <= min(MAX_RECORD, 1032 * len(data)):
        return None                        # (deflate packs at most ~1032:1: the size is checked first)
    n = _U32BE.unpack_from(data, 0)[0]
    if n != original:
        return None
    d = zlib.decompressobj()
    try:
        out = d.decompress(bytes(data[4:]), original + 1)
    except zlib.error:
        return None
    return out if len(out) == original else None


def _log_frames(path: Path, buf, size: int, acc: _Acc) -> Iterator[FLSFrame]:
    """A ViewPoint / Oculus SDK log (v1 ``.oculus``, the SDK's ``RmLogger``): the 48-byte file
    header, then records, each a 40-byte header and its payload; the sonar's records (type 10)
    hold the messages as the sonar sent them, time-stamped by the logger (Unix seconds). A damaged
    record is reported and the walk goes on at the next record marker."""
    acc.seen_marker = True                 # a log of ours: what is missing is said as damage
    hsize = _U32.unpack_from(buf, 4)[0]
    off = hsize if _LOG_HEAD.size <= hsize <= min(size, 4096) else _LOG_HEAD.size
    if off != hsize:
        acc.damaged("byte 4 (the log's header size)")
    while off < size:
        if size - off < _ITEM_HEAD.size:
            acc.damaged(f"byte {off}")
            break
        magic, ih, typ, ver, t, comp, original, psize = _ITEM_HEAD.unpack_from(buf, off)
        p0 = off + ih
        if magic != ITEM_MAGIC or not _ITEM_HEAD.size <= ih <= 1024 or psize > size - min(p0, size):
            acc.damaged(f"byte {off}")
            intact_head = magic == ITEM_MAGIC and _ITEM_HEAD.size <= ih <= 1024 and p0 <= size
            k = buf.find(_ITEM_MAGIC_BYTES, p0 if intact_head else off + 1)
            if intact_head and typ == LOG_SONAR:
                # a record whose size is damaged, or that the end of the file cuts short: its
                # complete messages up to the next record marker (or the end) still count
                yield from _scan(path, buf, p0, size if k < 0 else k, acc, _finite_time(t), f"byte {off}")
            if k < 0:
                break
            off = k
            continue
        if typ == LOG_SONAR:
            if comp == 0:
                yield from _scan(path, buf, p0, p0 + psize, acc, _finite_time(t), f"byte {off}")
            else:
                data = _payload(memoryview(buf)[p0:p0 + psize], comp, original)
                if data is None:
                    acc.damaged(f"byte {off} (a compressed record that does not unpack)")
                else:
                    yield from _scan(path, data, 0, len(data), acc, _finite_time(t), f"byte {off}")
        off = p0 + psize


def _finite_time(t: float) -> Optional[float]:
    return float(t) if math.isfinite(t) and 0 <= t < 1e11 else None


def _sqlite_frames(path: Path) -> Iterator[FLSFrame]:
    """A ViewPoint v2 log (``.oculus``, an SQLite database): the ``data`` table's rows of type 10,
    each one message as the sonar sent it (``payload``, possibly qCompress-ed) and its time
    (``timestamp``, ms since the Unix epoch), in ``entryId`` order. Read only, through Python's
    ``sqlite3`` (the database's pages are no byte stream to scan: a ping's image spans overflow
    pages that need not be in order)."""
    try:
        import sqlite3
    except ImportError:
        raise FormatError(f"{path}: a ViewPoint SQLite log, and this Python has no sqlite3 module") from None
    acc = _Acc()
    acc.seen_marker = True
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True)
    except sqlite3.Error as exc:
        raise FormatError(f"{path}: cannot open the ViewPoint SQLite log ({exc})") from None
    con.text_factory = lambda b: b.decode("utf-8", "replace")       # a damaged page's text is no error
    from .sqlite_pages import cut_short

    short = cut_short(path)
    if short:
        acc.damaged(short)
    last = None
    try:
        try:
            # (a database cut short says it has more pages than the file holds, and SQLite then
            # refuses it whole: not checking the schema's own page count reads what is there)
            con.execute("PRAGMA trusted_schema=OFF")       # (the file's schema runs no function of ours)
            con.execute("PRAGMA writable_schema=ON")
            info = [(str(r[1]), str(r[2]), int(r[5])) for r in con.execute("PRAGMA table_info(data)")]
            cols = {c[0] for c in info}
            if not {"timestamp", "type", "payload"} <= cols:
                raise FormatError(f"{path}: an SQLite file without a ViewPoint 'data' table "
                                  f"(timestamp, type, payload)")
            if short:
                # its b-tree's inner pages may lie past the cut: the rows from the leaf pages
                rows = _page_rows(path, info, acc)
            else:
                key = "entryId" if "entryId" in cols else "rowid"
                rows = con.execute(f"SELECT {key}, timestamp, type, payload FROM data ORDER BY {key}")
            for row in rows:
                rid, ts, typ, payload = row
                where = f"data row {rid}"
                if not isinstance(typ, int) or isinstance(typ, bool) or not isinstance(rid, int) or \
                        (last is not None and rid <= last):
                    acc.damaged(where + " (no record type or entry number: a damaged page)")
                    continue
                last = rid
                yield from _sqlite_row(path, acc, where, ts, typ, payload)
        except (sqlite3.Error, ValueError) as exc:           # (ValueError: a damaged schema's text)
            if "info" not in locals() or short:
                raise FormatError(f"{path}: damaged ViewPoint SQLite log ({exc.__class__.__name__}: "
                                  f"{' '.join(str(exc).split())[:100]})") from None
            # a damaged b-tree page: the rest of the rows from the leaf pages
            acc.damaged(f"a damaged database page ({exc.__class__.__name__})")
            for rid, ts, typ, payload in _page_rows(path, info, acc):
                if isinstance(rid, int) and (last is None or rid > last) and isinstance(typ, int):
                    yield from _sqlite_row(path, acc, f"data row {rid}", ts, typ, payload)
    finally:
        con.close()
    _finish(path, acc)


def _head(fh, n: int = 64) -> bytes:
    fh.seek(0)
    return fh.read(n)


def _damaged_sqlite_frames(path: Path, page: int) -> Iterator[FLSFrame]:
    """The frames of a ViewPoint v2 log whose SQLite header is damaged (SQLite refuses it, and read
    as a byte stream its pings, split over the pages, came out as garbage): its ``data`` table's
    schema and rows from its pages at the guessed ``page`` size."""
    from .sqlite_pages import schema_from_pages

    info = schema_from_pages(path, "data", page)
    if info is None or not {"timestamp", "type", "payload"} <= {c[0] for c in info}:
        raise FormatError(f"{path}: an SQLite database whose header is damaged, without a readable ViewPoint "
                          f"'data' table")
    acc = _Acc()
    acc.seen_marker = True
    acc.damaged(f"byte 0 (the database header damaged: read from its {page}-byte pages)")
    last = None
    for rid, ts, typ, payload in _page_rows(path, info, acc, page_size=page):
        if isinstance(rid, int) and isinstance(typ, int) and (last is None or rid > last):
            last = rid
            yield from _sqlite_row(path, acc, f"data row {rid}", ts, typ, payload)
    _finish(path, acc)


def _sqlite_row(path: Path, acc: "_Acc", where: str, ts, typ: int, payload) -> Iterator[FLSFrame]:
    """The frame (if any) of one ``data`` row of a ViewPoint v2 log."""
    if typ != LOG_SONAR:
        return
    if not isinstance(payload, bytes):
        acc.damaged(where)
        return
    data = payload if payload[:2] == MARKER else _qcompressed(payload)
    if data is None:
        acc.damaged(where + " (a payload that is no Oculus message)")
        return
    t = _finite_time(ts / 1000.0) if isinstance(ts, (int, float)) and not isinstance(ts, bool) else None
    yield from _scan(path, data, 0, len(data), acc, t, where)


def _page_rows(path: Path, info, acc: "_Acc", page_size: Optional[int] = None) -> Iterator[tuple]:
    """``(entry, timestamp, type, payload)`` of the ``data`` rows read from the database's leaf
    pages (:mod:`sonarkit.io.sqlite_pages`), in entry order; rows whose payload runs past the
    file's end are reported as damage."""
    from .sqlite_pages import read_columns

    found = read_columns(path, info, ("timestamp", "type", "payload"),
                         lambda w: isinstance(w[1], int) and isinstance(w[2], bytes), MAX_RECORD + 16, page_size)
    if found is None:
        return
    if found.incomplete:
        what = f"{found.incomplete} row(s) whose payload runs past the file's end or is damaged"
        acc.problem = what if acc.problem is None else f"{acc.problem}; {what}"
    for rid, (ts, typ, payload) in found.rows:
        yield rid, ts, typ, payload


def _qcompressed(data: bytes) -> Optional[bytes]:
    """A qCompress-ed payload undone (the size it states, at most :data:`MAX_RECORD`), or None."""
    if len(data) < 4:
        return None
    return _payload(data, 1, _U32BE.unpack_from(data, 0)[0])


# ------------------------------------------------------------------------------------------------
# the writer (simulation and tests): v1 or v2 messages with our own field values


def write_oculus(path, frames: Sequence[FLSFrame], version: int = 1, data_bits: int = 8,
                 gain: bool = False, frequency_hz: float = 2.1e6, sound_speed: float = 1500.0,
                 gap: bytes = b"", container: str = "messages", compress: bool = False,
                 t0: float = 1.7e9) -> None:
    """Write ``frames`` (metres, equally spaced ranges starting at half a bin) as Oculus
    SimplePingResult messages (``version`` 1 or 2, 8/16/32-bit samples, optional per-row gains
    of 1.0). Intensities are clipped to the sample type. ``container``: ``"messages"`` one after
    another with ``gap`` bytes between them (a network capture); ``"log"`` a ViewPoint v1 log
    (a record a message, qCompress-ed when ``compress``, after a view-info record); ``"sqlite"``
    a ViewPoint v2 log. The logs' times are ``t0`` plus each frame's ``time_s`` (its index when
    not finite), Unix seconds."""
    from .base import atomic_write

    if version not in (1, 2) or data_bits not in (8, 16, 32):
        raise InputError(f"{path}: cannot write Oculus version {version}, {data_bits}-bit")
    if container not in ("messages", "log", "sqlite"):
        raise InputError(f"{path}: container must be 'messages', 'log' or 'sqlite', not {container!r}")
    code = {8: 0, 16: 1, 32: 3}[data_bits]
    s = data_bits // 8
    dtype = {8: np.uint8, 16: "<u2", 32: "<u4"}[data_bits]
    msgs = []
    for i, fr in enumerate(frames):
        n_b, n_r = fr.polar.shape
        fixed = V2_SIZE if version == 2 else V1_SIZE
        img_off = fixed + 2 * n_b
        img_off += (-img_off) % 16
        img_size = n_r * (n_b * s + (4 if gain else 0))
        msg_size = img_off + img_size
        flags = 0x01 | 0x08 | (0x02 if data_bits == 16 else 0) | (FLAG_GAIN if gain else 0)
        res = fr.bin_length
        m = bytearray()
        m += _HEAD.pack(OCULUS_ID, 0x1ED4, 0, MSG_SIMPLE_PING_RESULT, version, msg_size - _HEAD.size, 0)
        m += _FIRE.pack(2, 0, 0xFF, 0x7F, flags, float(fr.range_max), 50.0, sound_speed, 0.0)
        if version == 2:
            m += _FIRE2_EXT.pack(0, 0, 0, 0, 0, 0, 0, 0, 0)
            t = fr.time_s if math.isfinite(fr.time_s) else float(i)
            m += _PING2.pack(i, 0, frequency_hz, 10.0, 1.0, 0.0, 0.0, 0.0, sound_speed, t, code, res,
                             n_r, n_b, 0, 0, 0, 0, img_off, img_size, msg_size)
        else:
            m += _PING1.pack(i, 0, frequency_hz, 10.0, 1.0, sound_speed, 1000 * i, code, res, n_r, n_b,
                             img_off, img_size, msg_size)
        cdeg = np.round(np.rad2deg(fr.bearings) * 100).astype("<i2")
        m += cdeg.tobytes()
        m += bytes(img_off - len(m))
        top = float(np.iinfo(np.dtype(dtype)).max)
        rows = np.ascontiguousarray(np.clip(np.rint(fr.polar.T), 0, top).astype(dtype))
        if gain:
            g = np.full((n_r, 1), 1.0, dtype="<f4").view(np.uint8).reshape(n_r, 4)
            rows = np.concatenate([g, rows.view(np.uint8).reshape(n_r, n_b * s)], axis=1)
        m += rows.tobytes()
        msgs.append(bytes(m))
    times = [t0 + (fr.time_s if math.isfinite(fr.time_s) else float(i)) for i, fr in enumerate(frames)]
    if container == "sqlite":
        _write_sqlite_log(Path(path), msgs, times, compress)
        return
    if container == "messages":
        out = b"".join(m + gap for m in msgs)
    else:
        import zlib

        recs = [_LOG_HEAD.pack(LOG_MAGIC, _LOG_HEAD.size, b"Oculus", 1, 0, 0, t0),
                _record(500, 1, t0, bytes(range(64)))]              # a view-info record: skipped
        for m, t in zip(msgs, times):
            body = _U32BE.pack(len(m)) + zlib.compress(m) if compress else m
            recs.append(_record(LOG_SONAR, version, t, body, 1 if compress else 0, len(m)))
        out = b"".join(recs)
    with atomic_write(path) as fh:
        fh.write(out)


def _record(typ: int, ver: int, t: float, body: bytes, compression: int = 0, original: Optional[int] = None):
    return _ITEM_HEAD.pack(ITEM_MAGIC, _ITEM_HEAD.size, typ, ver, t, compression,
                           len(body) if original is None else original, len(body)) + body


def _write_sqlite_log(path: Path, msgs, times, compress: bool) -> None:
    """A ViewPoint v2 log of ``msgs`` (the schema the ``oculus-python`` package documents), written
    beside ``path`` and renamed into place."""
    import os
    import sqlite3
    import zlib

    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.unlink(missing_ok=True)
    try:
        con = sqlite3.connect(tmp)
        try:
            con.execute("CREATE TABLE metadata (key TEXT NOT NULL, value ANY NOT NULL)")
            con.execute("CREATE TABLE dataSources (dataSourceId INT PRIMARY KEY, dataSourceType INT NOT NULL, "
                        "dataSourceName TEXT NOT NULL)")
            con.execute("CREATE TABLE data (entryId INTEGER PRIMARY KEY, timestamp INT NOT NULL, type INT NOT NULL, "
                        "dataSourceId INT, length INT NOT NULL, payload BLOB NOT NULL)")
            con.executemany("INSERT INTO metadata VALUES (?, ?)", [("logVersion", 1),
                                                                   ("compressionLevel", 1 if compress else 0)])
            con.execute("INSERT INTO dataSources VALUES (0, 0, 'Oculus')")
            con.execute("INSERT INTO data (timestamp, type, dataSourceId, length, payload) VALUES (?, 500, 0, 4, ?)",
                        (int(times[0] * 1000) if times else 0, b"view"))
            for m, t in zip(msgs, times):
                body = _U32BE.pack(len(m)) + zlib.compress(m) if compress else m
                con.execute("INSERT INTO data (timestamp, type, dataSourceId, length, payload) VALUES (?, ?, 0, ?, ?)",
                            (int(round(t * 1000)), LOG_SONAR, len(m), body))
            con.commit()
        finally:
            con.close()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
