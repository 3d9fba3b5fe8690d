"""Blue Robotics PingViewer sensor logs (``.bin``).

Layout, established from ping-viewer's source (GitHub ``bluerobotics/ping-viewer``:
``src/link/logsensorstruct.h`` / ``logsensorstruct.cpp`` for the header, ``src/link/filelink.cpp``
for the records, ``src/link/sensorinfo.cpp`` for the sensor fields, ``src/link/abstractlink.cpp``
for the time format). The file is a Qt ``QDataStream`` (big-endian):

Header (``LogSensorStruct``)::

    QString  header      "PingViewer sensor log file"
    quint32  version     1
    QString  hash, date, tag, os name, os version      (PingViewer build information)
    qint32   sensor family   (0 unknown, 1 ping)
    qint32   sensor type     (ping device type: 1 Ping1D, 2 Ping360)

Records, one per chunk of data the link delivered, until the end of the file::

    QString    time   "hh:mm:ss.zzz", time since the log was started
    QByteArray data   the raw bytes received: ping-protocol messages

A ``QString`` is a quint32 byte count followed by UTF-16BE text (0xFFFFFFFF = null string); a
``QByteArray`` is a quint32 byte count and the bytes (0xFFFFFFFF = null). The decoded sample
next to the test data (``test_ping_log.decoded``) shows exactly these header fields, and its
time stamps with a NUL before every character (UTF-16BE read as bytes). The digits are the
recording machine's locale's: real logs from a Windows machine set to Farsi hold Persian digits
(U+06F0-06F9), which are read as well (``parse_time``, and the record search after damage).

The record data are concatenated and framed with :class:`sonarkit.io.ping360.PingFramer`, so a
message split across records is still found; each beam takes the time of the record holding
the first byte of its message, and ``Beam.offset`` is the file offset of that byte.
"""

from __future__ import annotations

import bisect
from array import array
import math
import re
import struct
from pathlib import Path
from typing import Iterable, Iterator, Optional

from ..core.errors import FormatError, InputError
from ..core.model import Beam
from .base import Format, atomic_write, register, warn_truncated
from .ping360 import (AUTO_DEVICE_DATA, DEVICE_DATA, PING360_DB_PER_COUNT, BeamDecoder, PingFramer,
                      beam_to_device_data)

MAGIC = "PingViewer sensor log file"
LOG_VERSION = 1
FAMILY_PING = 1
TYPE_PING360 = 2
_MAGIC_QSTRING = struct.pack(">I", 2 * len(MAGIC)) + MAGIC.encode("utf-16-be")
_U32 = struct.Struct(">I")
_I32 = struct.Struct(">i")
_NULL = 0xFFFFFFFF
_CHUNK = 1 << 20
_MAX_STRING = 1 << 16           # header strings longer than this mean a corrupt header
_MAX_RECORD = 1 << 24           # a record's data longer than this means corruption
# a record start: quint32 24 then "hh:mm:ss.zzz" in UTF-16BE, the digits the locale's: ASCII, or
# e.g. Persian (U+06F0-06F9) on a Windows machine set to Farsi, as real logs hold (each digit is
# checked with str.isdecimal, _is_record_start)
_RECORD_START = re.compile(
    rb"\x00\x00\x00\x18(?:..){2}\x00:(?:..){2}\x00:(?:..){2}\x00\.(?:..){3}", re.DOTALL)
_RECORD_START_LEN = 4 + 24


def _is_record_start(buf: bytes, p: int) -> bool:
    """Whether the ``_RECORD_START`` match at ``p`` holds decimal digits where the digits go."""
    try:
        t = buf[p + 4:p + _RECORD_START_LEN].decode("utf-16-be")
    except UnicodeDecodeError:
        return False
    return all(c.isdecimal() for i, c in enumerate(t) if i not in (2, 5, 8))


def _find_record_start(buf: bytes, p: int):
    """The first record start at or after ``p`` (its offset), or None."""
    while True:
        m = _RECORD_START.search(buf, p)
        if m is None:
            return None
        if _is_record_start(buf, m.start()):
            return m.start()
        p = m.start() + 1


# --------------------------------------------------------------------------------------------
# QDataStream pieces


def qstring(s: Optional[str]) -> bytes:
    if s is None:
        return _U32.pack(_NULL)
    b = s.encode("utf-16-be")
    return _U32.pack(len(b)) + b


def qbytearray(b: Optional[bytes]) -> bytes:
    if b is None:
        return _U32.pack(_NULL)
    return _U32.pack(len(b)) + bytes(b)


#: :class:`LogClock`: a step between stamps taken as it comes (seconds; a log's records come many
#: times a second), and the stamps in a row that make a longer jump the clock's
_STEP_S = 600.0
_CONFIRM = 3


def parse_time(s: str) -> float:
    """Seconds of a ``hh:mm:ss.zzz`` time stamp (NaN when it is not one)."""
    try:
        h, m, sec = s.split(":")
        h, m, sec = int(h), int(m), float(sec)
    except (ValueError, AttributeError):
        return math.nan
    if not (0 <= h <= 23 and 0 <= m <= 59 and 0.0 <= sec < 60.0):
        return math.nan                     # (a QTime is a time of day: a damaged stamp)
    return h * 3600.0 + m * 60.0 + sec


class LogClock:
    """A log's time from its records' QTime stamps (the time since the log started, a time of day
    that wraps at 24 h; PingViewer keeps no date), stamp by stamp (ours). Each stamp ``t`` is one
    of the times ``t + k 86,400 s``:

    * a stamp within :data:`_STEP_S` of the last trusted time takes the nearest of them: the
      next record, a late one, the day's wrap at midnight (23:59:59 then 00:00:01), or a return
      from a damaged stamp;
    * a jump further than that takes the first of them on or after the last time (a recording's
      gap goes forward, across midnight too) but moves nothing yet: only :data:`_CONFIRM`
      stamps in a row that follow on from one another make it the clock's, so a damaged stamp,
      or two, moves no later beam;
    * when the last trusted time rests on fewer than :data:`_CONFIRM` stamps (the log's first,
      say) and such a run disagrees with it, the run is right and the one before was damaged:
      the run keeps that time's day.

    The stamps of a run not yet confirmed come back as taken (after a gap they are right; a
    damaged stamp is wrong whatever is done with it).
    """

    def __init__(self):
        self.last = None               # the last trusted time
        self.run = 0                   # the stamps in a row that the last trusted time rests on
        self.pending = []              # a jump's stamps not yet confirmed

    def time(self, t: float) -> float:
        if t != t:                     # (NaN: no time stamp)
            return t
        if self.last is None:
            self.last, self.run = t, 1
            return t
        base = math.floor(self.last / 86400.0) * 86400.0
        near = min((base + k * 86400.0 + t for k in (-1, 0, 1)), key=lambda a: abs(a - self.last))
        if abs(near - self.last) <= _STEP_S:
            self.last, self.pending = near, []
            self.run += 1
            return near
        ahead = base - 86400.0 + t
        while ahead < self.last:
            ahead += 86400.0
        if self.pending and 0.0 <= ahead - self.pending[-1] <= _STEP_S:
            self.pending.append(ahead)
        else:
            self.pending = [ahead]
        if len(self.pending) < _CONFIRM:
            return ahead
        if self.run >= _CONFIRM:
            got = ahead                # a gap in the recording
        else:
            # the time before was a damaged stamp: the run keeps that time's day, all of it by
            # the same shift as its first stamp (a run across midnight stays one run)
            p0 = self.pending[0]
            got = ahead - (p0 - (base + p0 % 86400.0))
        self.last, self.run, self.pending = got, len(self.pending), []
        return got


def format_time(t: float) -> str:
    """``hh:mm:ss.zzz`` of ``t`` seconds (milliseconds rounded; wraps at 24 h like QTime)."""
    ms = int(math.floor(t * 1000.0 + 0.5)) % 86_400_000
    h, ms = divmod(ms, 3_600_000)
    m, ms = divmod(ms, 60_000)
    s, ms = divmod(ms, 1000)
    return f"{h:02d}:{m:02d}:{s:02d}.{ms:03d}"


def _read_header(path: Path, fh) -> tuple[dict, int]:
    """Header fields and the offset of the first record; FormatError when it is not a log."""
    head = fh.read(_CHUNK)
    if not head:
        raise FormatError(f"{path}: not a PingViewer sensor log (file is empty)")
    if not head.startswith(_MAGIC_QSTRING):
        raise FormatError(f"{path}: not a PingViewer sensor log (no 'PingViewer sensor log file' header)")
    pos = 0

    def need(k):
        if pos + k > len(head):
            raise FormatError(f"{path}: PingViewer sensor log header is truncated (at byte {pos})")

    def rd_string():
        nonlocal pos
        need(4)
        n = _U32.unpack_from(head, pos)[0]
        pos += 4
        if n == _NULL:
            return ""
        if n > _MAX_STRING or n % 2:
            raise FormatError(f"{path}: corrupt PingViewer sensor log header "
                              f"(string of {n} bytes at byte {pos - 4})")
        need(n)
        s = head[pos:pos + n].decode("utf-16-be", errors="replace")
        pos += n
        return s

    def rd_int(st):
        nonlocal pos
        need(4)
        v = st.unpack_from(head, pos)[0]
        pos += 4
        return v

    hdr = {"header": rd_string(), "version": rd_int(_U32)}
    for k in ("hash", "date", "tag", "os_name", "os_version"):
        hdr[k] = rd_string()
    hdr["sensor_family"] = rd_int(_I32)
    hdr["sensor_type"] = rd_int(_I32)
    if hdr["version"] < 1:
        raise FormatError(f"{path}: PingViewer sensor log with invalid version {hdr['version']}")
    return hdr, pos


def read_header(path) -> dict:
    """The header fields of a PingViewer sensor log (header, version, hash, date, tag, os_name,
    os_version, sensor_family, sensor_type)."""
    path = Path(path)
    with path.open("rb") as fh:
        return _read_header(path, fh)[0]


# --------------------------------------------------------------------------------------------
# reader


class _Records:
    """Iterates the records of a log lazily, keeping the stream <-> file mapping."""

    def __init__(self, fh, start: int, chunk_size: int):
        self.fh = fh
        self.chunk_size = chunk_size
        self.file_pos = start            # file offset of buf[0]
        self.stream_pos = 0              # stream position of the next record's data
        # per record: stream start, file offset of its data, time
        self.seg_stream: list[int] = []
        self.seg_file: list[int] = []
        self.seg_time: list[float] = []
        self.bad: list[tuple[int, int]] = []     # container-level bad regions (file offsets)
        self.truncated_at = -1                   # file offset of a record cut short by the end

    def locate(self, stream_pos: int) -> tuple[int, float]:
        i = bisect.bisect_right(self.seg_stream, stream_pos) - 1
        if i < 0:
            return -1, math.nan
        return self.seg_file[i] + (stream_pos - self.seg_stream[i]), self.seg_time[i]

    def prune(self, keep_from_stream: int) -> None:
        if len(self.seg_stream) < 8192:
            return
        i = max(bisect.bisect_right(self.seg_stream, keep_from_stream) - 2, 0)
        if i:
            del self.seg_stream[:i], self.seg_file[:i], self.seg_time[:i]

    def _mark(self, a: int, b: int) -> None:
        """A container-level bad region, file offsets (merged with an adjacent previous one)."""
        if self.bad and self.bad[-1][1] == a:
            self.bad[-1] = (self.bad[-1][0], b)
        else:
            self.bad.append((a, b))

    def pieces(self) -> Iterator[bytes]:
        """Stream pieces: the data of the records in each chunk of the file, concatenated.

        A record whose lengths are implausible starts a bad region that ends at the next
        record start (``quint32 24`` + a UTF-16BE ``hh:mm:ss.zzz``).
        """
        buf = b""
        eof = False
        resync = False
        while True:
            if not eof:
                more = self.fh.read(self.chunk_size)
                if more:
                    buf = buf + more
                else:
                    eof = True
            parts: list[bytes] = []
            p = 0
            n = len(buf)
            while p < n:
                if resync:
                    m = _find_record_start(buf, p)
                    if m is None:
                        keep = n if eof else max(p, n - (_RECORD_START_LEN - 1))
                        self._mark(self.file_pos + p, self.file_pos + keep)
                        p = keep
                        break
                    self._mark(self.file_pos + p, self.file_pos + m)
                    p = m
                    resync = False
                if p + 4 > n:
                    break
                tlen = _U32.unpack_from(buf, p)[0]
                if tlen == _NULL or tlen == 0 or tlen > 256 or tlen % 2:
                    resync = True
                    self._mark(self.file_pos + p, self.file_pos + p + 1)
                    p += 1
                    continue
                dpos = p + 4 + tlen
                if dpos + 4 > n:
                    break
                dlen = _U32.unpack_from(buf, dpos)[0]
                if dlen == _NULL:
                    dlen = 0
                if dlen > _MAX_RECORD:
                    resync = True
                    self._mark(self.file_pos + p, self.file_pos + p + 1)
                    p += 1
                    continue
                end = dpos + 4 + dlen
                t = parse_time(buf[p + 4:dpos].decode("utf-16-be", errors="replace"))
                if end > n:
                    if eof:
                        # the last record is cut short: keep what arrived of its data (its
                        # complete messages are still read) and report the record
                        self.truncated_at = self.file_pos + p
                        self._add(parts, buf, dpos + 4, n, t)
                        p = n
                    break
                self._add(parts, buf, dpos + 4, end, t)
                p = end
            if eof and p < n:       # a few bytes, too short for a record
                self.truncated_at = self.file_pos + p if self.truncated_at < 0 else self.truncated_at
                self._mark(self.file_pos + p, self.file_pos + n)
                p = n
            if parts:
                yield b"".join(parts)
            self.file_pos += p
            buf = buf[p:]
            if eof:
                return

    def _add(self, parts, buf, a, b, t):
        if b <= a:
            return
        self.seg_stream.append(self.stream_pos)
        self.seg_file.append(self.file_pos + a)
        self.seg_time.append(t)
        parts.append(buf[a:b])
        self.stream_pos += b - a


def read(path, sound_speed: float = 1500.0, db_per_count: float = PING360_DB_PER_COUNT,
         inverted: bool = False, chunk_size: int = _CHUNK) -> Iterator[Beam]:
    """Lazily read the Ping360 beams of a PingViewer sensor log.

    Options as for :func:`sonarkit.io.ping360.read`. ``Beam.time`` is the record time stamp in
    seconds; the stamps wrap at 24 h (a ``QTime``), so a stamp half a day or more before the one
    before it counts from the next day (a log over 24 h long keeps its clock going).
    The header is available from :func:`read_header`.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            _read_header(path, fh)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a recording") from None
    decoder = BeamDecoder(sound_speed, db_per_count, inverted)
    return _read(path, decoder, int(chunk_size))


def _read(path: Path, decoder: BeamDecoder, chunk_size: int) -> Iterator[Beam]:
    framer = PingFramer()
    n_ok = 0
    n_messages = 0
    first_bad_file = -1          # file offset of the first bad stream region
    offsets = array("q")         # file offsets of the beams returned (for the warning)
    clock = LogClock()
    with path.open("rb") as fh:
        _, start = _read_header(path, fh)
        fh.seek(start)
        recs = _Records(fh, start, chunk_size)
        for pos, mid, _src, _dst, buf, off, ln in framer.frames(recs.pieces()):
            n_messages += 1
            if first_bad_file < 0 and framer.first_bad >= 0:
                first_bad_file = recs.locate(framer.first_bad)[0]
            if mid != DEVICE_DATA and mid != AUTO_DEVICE_DATA:
                continue
            foff, t = recs.locate(pos)
            t = clock.time(t)
            try:
                beam = decoder.decode(mid, buf, off, ln, foff, t)
            except ValueError:
                framer.mark_bad(pos, pos + 10 + ln)
                if first_bad_file < 0:
                    first_bad_file = foff
                continue
            recs.prune(pos)
            if beam is not None:
                n_ok += 1
                offsets.append(foff)
                yield beam
        if first_bad_file < 0 and framer.first_bad >= 0:
            first_bad_file = recs.locate(framer.first_bad)[0]
            if first_bad_file < 0:
                first_bad_file = start
    if n_ok == 0:
        if n_messages == 0:
            raise FormatError(f"{path}: PingViewer sensor log without a readable ping message")
        raise FormatError(f"{path}: PingViewer sensor log without Ping360 device_data / auto_device_data")
    bad_offsets = [a for a, _ in recs.bad]
    if first_bad_file >= 0 and not (not recs.bad and recs.truncated_at < 0 and framer.connect_noise_only(
            bisect.bisect_left(offsets, first_bad_file))):
        bad_offsets.append(first_bad_file)     # (a link's few stray bytes before the first beam: no damage)
    if recs.truncated_at >= 0:
        bad_offsets.append(recs.truncated_at)
    if bad_offsets:
        first = min(bad_offsets)
        skipped = framer.skipped + sum(b - a for a, b in recs.bad)
        what = (f"corrupt or truncated log ({skipped} bytes skipped in "
                f"{framer.bad_regions + len(recs.bad)} region(s), {n_ok} beams returned in all); "
                f"first bad region")
        warn_truncated(path, first, what, bisect.bisect_left(offsets, first))


# --------------------------------------------------------------------------------------------
# writer


def write(path, beams: Iterable[Beam], sound_speed: Optional[float] = None,
          transmit_frequency_khz: Optional[float] = None, inverted: bool = False,
          hash: str = "sonarkit", date: str = "", tag: str = "", os_name: str = "",
          os_version: str = "") -> None:
    """Write beams as a PingViewer sensor log: one record (time stamp, ``device_data``
    message) per beam, written atomically.

    Each beam is encoded by :func:`sonarkit.io.ping360.beam_to_device_data` (same quantisation
    and options as the raw-stream writer). The record time is the beam time rounded to the
    millisecond, modulo 24 h (a ``QTime``); a beam without a time takes the previous beam's
    (0 for the first). The build-information strings of the header can be given.
    """
    last_t = 0.0
    with atomic_write(path) as fh:
        fh.write(qstring(MAGIC) + _U32.pack(LOG_VERSION))
        for s in (hash, date, tag, os_name, os_version):
            fh.write(qstring(s))
        fh.write(_I32.pack(FAMILY_PING) + _I32.pack(TYPE_PING360))
        for beam in beams:
            t = beam.time
            if t is None or not math.isfinite(t):
                t = last_t
            last_t = t
            msg = beam_to_device_data(beam, sound_speed, transmit_frequency_khz, inverted)
            fh.write(qstring(format_time(t)) + qbytearray(msg))


def sniff(head: bytes) -> bool:
    return bytes(head[:len(_MAGIC_QSTRING)]) == _MAGIC_QSTRING


FORMAT = register(Format(
    name="pingviewer",
    description="Blue Robotics PingViewer sensor log (Qt QDataStream records of raw ping messages)",
    extensions=(".bin",),
    read=read,
    write=write,
    sniff=sniff,
))
