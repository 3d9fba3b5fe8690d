"""Blue Robotics Ping360 recordings: raw ping-protocol byte streams.

A Ping360 talks the Blue Robotics *ping protocol*. Every message is framed as::

    'B' 'R'  payload_length:u16  message_id:u16  src_device_id:u8  dst_device_id:u8
    payload[payload_length]  checksum:u16

all little-endian; ``checksum`` is the sum of every preceding byte of the message modulo 65536.
The echo data come in two messages (field layouts as in bluerobotics-ping's
``brping.definitions.payload_dict_ping360``):

* ``2300 device_data``: mode u8, gain_setting u8, angle u16, transmit_duration u16,
  sample_period u16, transmit_frequency u16, number_of_samples u16, data_length u16, data u8[]
  (14 fixed bytes);
* ``2301 auto_device_data``: the same up to transmit_frequency, then start_angle u16,
  stop_angle u16, num_steps u8, delay u8, number_of_samples u16, data_length u16, data u8[]
  (20 fixed bytes).

Like ``brping.PingParser``, the data are all payload bytes after the fixed part. Beams of
``auto_device_data`` carry ``start_angle``, ``stop_angle``, ``num_steps`` and ``delay`` in
``settings.extra``: the sector the head was told to sweep, from which scan assembly tells a
complete sweep from a partial one (:func:`sonarkit.msis.scans.device_sector`); plain
``device_data`` carries no limits. The writer writes ``device_data``, or ``auto_device_data``
with the limits it is given.

Framing
-------
bluerobotics-ping's :class:`brping.PingParser` is a byte-at-a-time state machine (a few
thousand messages per second in Python). :class:`PingFramer` frames the stream itself: the
file is read in chunks (a long recording is never in memory), a candidate start is found with
``bytes.find(b"BR")``, its length is read from the header and its checksum is checked with one
numpy reduction over the candidate's bytes (a view of the chunk, no copy). A candidate whose
checksum fails -- garbage, a corrupted message, a false ``BR`` inside a payload -- is dropped
and the search resumes at the *next byte* after its ``B``, so a damaged message never swallows
the good ones after it (``PingParser`` instead discards the whole claimed length). A valid
message is taken whole: the search resumes after it, never inside its payload. Measured on one
core: 1.5e5 beams/s or more for 1200-sample pings (PingParser: 2,300 to 4,700 messages/s).

Bytes not covered by a valid message are counted as skipped; the reader reports them in one
:class:`~sonarkit.core.TruncatedDataWarning` with the byte offset of the first bad region.

Geometry
--------
The Ping360 head angle is in gradians (0..399); angle 0 is the instrument's "ahead" mark and
the angle grows clockwise seen from above for a head mounted upright (ping-viewer's default
scan direction is clockwise with increasing angle, and its heading integration adds the
vehicle heading to the head angle). So ``bearing = angle * pi / 200`` (wrapped to
``[0, 2 pi)``); with ``inverted=True`` (head mounted upside down) the bearing is mirrored,
``bearing = -angle * pi / 200``. ``instrument_bearing_deg`` is always ``angle * 0.9``.

Ranges: sample ``i`` of a message covers ``sample_period * 25 ns`` of two-way travel time, i.e.
``res = sample_period * 25e-9 * sound_speed / 2`` metres; bin centres are ``(i + 0.5) * res``
(:func:`~sonarkit.core.bin_ranges` with ``range_m = n * res``).

Intensities: the Ping360 reports 8-bit values without a decibel calibration. The reader maps
them with ``db_per_count = 80 / 255`` (0..255 shown as 0..80 dB, the SeaNet convention used
elsewhere in sonarkit) unless told otherwise; treat the dB values as relative.

Raw streams carry no time stamps: ``Beam.time`` is NaN (the PingViewer log reader,
:mod:`sonarkit.io.pingviewer`, fills it in). Messages with no samples (replies to commands
with ``transmit = 0``) carry no echo and are skipped; other ping-protocol messages (device
information, protocol version, ...) are skipped silently.
"""

from __future__ import annotations

import contextlib

import math
import struct
from pathlib import Path
from typing import Iterable, Iterator, Optional

import numpy as np

from ..core.errors import FormatError, InputError
from ..core.model import Beam, SensorSettings, bin_ranges
from .base import Format, atomic_write, read_head, register, warn_truncated

DEVICE_DATA = 2300
AUTO_DEVICE_DATA = 2301

#: default dB per count for Ping360 intensities (no calibration exists; relative dB only)
PING360_DB_PER_COUNT = 80.0 / 255.0
#: default transmit frequency of the writer (kHz), the Ping360's usual 750 kHz
DEFAULT_FREQUENCY_KHZ = 750
SAMPLE_PERIOD_S = 25e-9
#: the most stray bytes before a stream's first beam taken for a link's connection noise, not damage
#: (real PingViewer logs commonly hold one or two, e.g. a lone 0xFE record as the link opened)
CONNECT_NOISE_BYTES = 16

_HEADER = struct.Struct("<2sHHBB")
_DD = struct.Struct("<BBHHHHHH")            # 2300 fixed part (14 bytes)
_ADD = struct.Struct("<BBHHHHHHBBHH")       # 2301 fixed part (20 bytes)
_DD_FIELDS = ("mode", "gain_setting", "angle", "transmit_duration", "sample_period",
              "transmit_frequency", "number_of_samples", "data_length")
_ADD_FIELDS = ("mode", "gain_setting", "angle", "transmit_duration", "sample_period",
               "transmit_frequency", "start_angle", "stop_angle", "num_steps", "delay",
               "number_of_samples", "data_length")

_CHUNK = 1 << 18          # 256 KiB a read: bounded memory, still ~200k beams/s
_GRAD_TO_RAD = math.pi / 200.0
_TWO_PI = 2.0 * math.pi
# a PingViewer log (sonarkit.io.pingviewer) holds raw ping messages too; its QString header
# (UTF-16BE after a u32 length) tells it apart
_PINGVIEWER_MAGIC = "PingViewer sensor log file".encode("utf-16-be")


# --------------------------------------------------------------------------------------------
# framing


class PingFramer:
    """Frame a ping-protocol byte stream given as an iterable of chunks.

    :meth:`frames` yields ``(pos, message_id, src, dst, buf, payload_offset, payload_length)``
    for every message whose checksum is valid, where ``pos`` is the stream position of its
    ``B`` (``base`` + bytes before it) and the payload is ``buf[payload_offset:
    payload_offset + payload_length]`` (``buf`` is only valid until the next item).

    After (or during) iteration, ``skipped`` is the number of bytes not covered by a valid
    message, ``bad_regions`` how many runs of them there were, ``first_bad`` the stream
    position of the first such byte (-1 when none) and ``n_messages`` the valid messages.
    """

    __slots__ = ("skipped", "bad_regions", "first_bad", "n_messages")

    def __init__(self):
        self.skipped = 0
        self.bad_regions = 0
        self.first_bad = -1
        self.n_messages = 0

    def connect_noise_only(self, n_beams_before_bad: Optional[int]) -> bool:
        """Whether the only bytes skipped are a few of line noise before the first beam (at most
        :data:`CONNECT_NOISE_BYTES` in one run: a serial link's stray bytes as the device was
        connected, which real PingViewer logs commonly hold): no damage to warn of."""
        return (self.bad_regions == 1 and 0 < self.skipped <= CONNECT_NOISE_BYTES
                and n_beams_before_bad == 0)

    def mark_bad(self, start: int, end: int) -> None:
        """Count ``[start, end)`` (stream positions) as a bad region."""
        if end <= start:
            return
        self.skipped += end - start
        self.bad_regions += 1
        if self.first_bad < 0 or start < self.first_bad:
            self.first_bad = start

    def frames(self, chunks: Iterable[bytes], base: int = 0):
        it = iter(chunks)
        buf = b""
        buf_start = base          # stream position of buf[0]
        good_end = base           # stream position just after the last valid message
        pos = 0                   # scan position in buf
        arr = np.zeros(0, dtype=np.uint8)
        eof = False
        find = bytes.find
        add = np.add.reduce
        u32 = np.uint32
        while True:
            if not eof:
                chunk = next(it, None)
                if chunk is None:
                    eof = True
                elif not chunk:
                    continue
                else:
                    buf = buf[pos:] + bytes(chunk)
                    buf_start += pos
                    pos = 0
                    arr = np.frombuffer(buf, dtype=np.uint8)
            n = len(buf)
            while True:
                p = find(buf, b"BR", pos)
                if p < 0:
                    # keep a trailing 'B': its 'R' may start the next chunk
                    pos = n - 1 if (not eof and n > pos and buf[n - 1] == 0x42) else n
                    break
                if p + 10 > n:
                    if eof:
                        pos = p + 1
                        continue
                    pos = p
                    break
                length = buf[p + 2] | (buf[p + 3] << 8)
                end = p + 10 + length
                if end > n:
                    if eof:          # cannot complete: truncated tail or a false 'BR'
                        pos = p + 1
                        continue
                    pos = p
                    break
                if (int(add(arr[p:end - 2], dtype=u32)) & 0xFFFF) == (buf[end - 2] | (buf[end - 1] << 8)):
                    sp = buf_start + p
                    if sp > good_end:
                        self.mark_bad(good_end, sp)
                    self.n_messages += 1
                    yield (sp, buf[p + 4] | (buf[p + 5] << 8), buf[p + 6], buf[p + 7], buf, p + 8, length)
                    good_end = buf_start + end
                    pos = end
                else:
                    pos = p + 1
            if eof:
                total = buf_start + n
                if total > good_end:
                    self.mark_bad(good_end, total)
                return


def _file_chunks(fh, chunk_size: int = _CHUNK) -> Iterator[bytes]:
    while True:
        b = fh.read(chunk_size)
        if not b:
            return
        yield b


def iter_messages(source, chunk_size: int = _CHUNK) -> Iterator[tuple[int, int, int, int, bytes]]:
    """Every valid ping-protocol message of ``source`` (a path or a bytes object).

    Yields ``(offset, message_id, src_device_id, dst_device_id, payload)``; corrupt bytes are
    skipped silently (use :class:`PingFramer` for the accounting).
    """
    fr = PingFramer()
    if isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        chunks = (data[i:i + chunk_size] for i in range(0, len(data), chunk_size))
        for pos, mid, src, dst, buf, off, ln in fr.frames(chunks):
            yield pos, mid, src, dst, buf[off:off + ln]
        return
    with open(source, "rb") as fh:
        for pos, mid, src, dst, buf, off, ln in fr.frames(_file_chunks(fh, chunk_size)):
            yield pos, mid, src, dst, buf[off:off + ln]


def decode_payload(message_id: int, payload: bytes) -> Optional[dict]:
    """The fields of a 2300/2301 payload as a dict (``data`` as bytes); None for other ids
    or a payload too short for its fixed part."""
    if message_id == DEVICE_DATA and len(payload) >= _DD.size:
        d = dict(zip(_DD_FIELDS, _DD.unpack_from(payload, 0)))
        d["data"] = bytes(payload[_DD.size:])
        return d
    if message_id == AUTO_DEVICE_DATA and len(payload) >= _ADD.size:
        d = dict(zip(_ADD_FIELDS, _ADD.unpack_from(payload, 0)))
        d["data"] = bytes(payload[_ADD.size:])
        return d
    return None


# --------------------------------------------------------------------------------------------
# decoding messages into beams (shared with the PingViewer reader)


class BeamDecoder:
    """Turns 2300/2301 payloads into :class:`Beam` objects.

    Settings objects and range vectors are cached, so beams taken with the same settings share
    one :class:`SensorSettings` (and its ``extra`` dict) and one read-only ranges array.
    """

    def __init__(self, sound_speed: float = 1500.0, db_per_count: float = PING360_DB_PER_COUNT,
                 inverted: bool = False):
        self.sound_speed = float(sound_speed)
        if not self.sound_speed > 0:
            raise InputError(f"sound_speed must be positive (got {sound_speed})")
        self.db_per_count = float(db_per_count)
        self.inverted = bool(inverted)
        self._settings: dict = {}
        self._ranges: dict = {}
        self._prev_angle: Optional[int] = None

    def decode(self, message_id: int, buf, off: int, length: int, offset: int = -1,
               time: float = math.nan) -> Optional[Beam]:
        """Beam of one message (payload ``buf[off:off+length]``); None when it carries no
        samples. Raises ValueError for a 2300/2301 payload shorter than its fixed part."""
        if message_id == DEVICE_DATA:
            if length < 14:
                raise ValueError("device_data payload shorter than 14 bytes")
            mode, gain, angle, txd, sp, freq, _nsamp, _dlen = _DD.unpack_from(buf, off)
            n = length - 14
            data_off = off + 14
            auto = None
        elif message_id == AUTO_DEVICE_DATA:
            if length < 20:
                raise ValueError("auto_device_data payload shorter than 20 bytes")
            (mode, gain, angle, txd, sp, freq, start, stop, nsteps, delay,
             _nsamp, _dlen) = _ADD.unpack_from(buf, off)
            n = length - 20
            data_off = off + 20
            auto = (start, stop, nsteps, delay)
        else:
            return None
        prev = self._prev_angle
        self._prev_angle = angle
        if n <= 0:
            return None
        if auto is not None and auto[2]:
            step = auto[2]
        elif prev is None:
            step = 0
        else:
            d = (angle - prev) % 400
            step = min(d, 400 - d)
        key = (message_id, mode, gain, txd, sp, freq, n, step, auto)
        settings = self._settings.get(key)
        if settings is None:
            settings = self._make_settings(key)
        rkey = (n, sp)
        ranges = self._ranges.get(rkey)
        if ranges is None:
            res = sp * SAMPLE_PERIOD_S * self.sound_speed / 2.0
            ranges = self._ranges[rkey] = bin_ranges(n, n * res)
        a = -angle if self.inverted else angle
        return Beam(
            bearing=(a % 400) * _GRAD_TO_RAD,
            intensities=np.frombuffer(buf, dtype=np.uint8, count=n, offset=data_off).copy(),
            ranges=ranges,
            time=time,
            settings=settings,
            instrument_bearing_deg=angle * 0.9,
            offset=offset,
        )

    def _make_settings(self, key) -> SensorSettings:
        message_id, mode, gain, txd, sp, freq, n, step, auto = key
        extra = {"mode": mode, "transmit_duration": txd, "sample_period": sp, "gain_setting": gain,
                 "message_id": message_id}
        if auto is not None:
            extra.update(start_angle=auto[0], stop_angle=auto[1], num_steps=auto[2], delay=auto[3])
        res = sp * SAMPLE_PERIOD_S * self.sound_speed / 2.0
        s = SensorSettings(
            instrument="ping360",
            range_m=n * res,
            n_bins=n,
            gain=float(gain),
            step_deg=step * 0.9 if step else None,
            frequency_hz=freq * 1e3,
            sound_speed=self.sound_speed,
            db_per_count=self.db_per_count,
            max_value=255.0,
            extra=extra,
        )
        if len(self._settings) > 4096:
            self._settings.clear()
        self._settings[key] = s
        return s


# --------------------------------------------------------------------------------------------
# reader


def _check_ping_stream(path: Path, what: str = "Ping360 ping-protocol stream") -> None:
    """Raise FormatError unless the first chunk (256 KiB) of ``path`` holds a valid ping message."""
    head = read_head(path, _CHUNK)
    if not head:
        raise FormatError(f"{path}: not a {what} (file is empty)")
    if head[4:4 + len(_PINGVIEWER_MAGIC)] == _PINGVIEWER_MAGIC:
        raise FormatError(f"{path}: not a {what} (it is a PingViewer sensor log; use format 'pingviewer')")
    if next(PingFramer().frames([head]), None) is None:
        raise FormatError(f"{path}: not a {what} (no valid 'BR' message in the first {len(head)} bytes)")


def read(path, sound_speed: float = 1500.0, db_per_count: float = PING360_DB_PER_COUNT,
         inverted: bool = False, chunk_size: int = _CHUNK) -> Iterator[Beam]:
    """Lazily read the beams of a raw Ping360 ping-protocol stream.

    Parameters
    ----------
    sound_speed : float
        m/s, converts the sample period into a range (default 1500).
    db_per_count : float
        Recorded in the beams' settings (default 80/255: the Ping360 has no dB calibration).
    inverted : bool
        The head was mounted upside down: mirror the bearings.
    chunk_size : int
        Bytes read at a time.

    Raises FormatError (naming the file) when the file is empty or its first MiB holds no valid
    ping message; yields the readable beams of a corrupt or truncated file, then warns once.
    """
    path = Path(path)
    _check_ping_stream(path)
    decoder = BeamDecoder(sound_speed, db_per_count, inverted)
    return _read(path, decoder, int(chunk_size))


def _read(path: Path, decoder: BeamDecoder, chunk_size: int, chunks: Optional[Iterable[bytes]] = None
          ) -> Iterator[Beam]:
    """Beams of a file, or of ``chunks`` (any iterable of bytes, e.g. a live socket; ``path`` then
    only names the source in messages). A file without a beam raises FormatError; a stream
    without one simply ends (the caller says what arrived, see ``sonarkit msis live``)."""
    framer = PingFramer()
    n_ok = 0
    n_before_bad = None
    decode = decoder.decode
    with (contextlib.nullcontext(None) if chunks is not None else path.open("rb")) as fh:
        for pos, mid, _src, _dst, buf, off, ln in framer.frames(chunks if chunks is not None
                                                                  else _file_chunks(fh, chunk_size)):
            if n_before_bad is None and framer.first_bad >= 0:
                n_before_bad = n_ok
            if mid != DEVICE_DATA and mid != AUTO_DEVICE_DATA:
                continue
            try:
                beam = decode(mid, buf, off, ln, pos)
            except ValueError:
                framer.mark_bad(pos, pos + 10 + ln)
                if n_before_bad is None:
                    n_before_bad = n_ok
                continue
            if beam is not None:
                n_ok += 1
                yield beam
    if n_ok == 0 and chunks is None:
        raise FormatError(f"{path}: not a Ping360 recording (ping-protocol messages, but no "
                          f"device_data (2300) / auto_device_data (2301) with samples)")
    if framer.skipped and not framer.connect_noise_only(n_before_bad):
        if n_before_bad is None:
            n_before_bad = n_ok
        warn_truncated(path, framer.first_bad,
                       f"corrupt or truncated data ({framer.skipped} bytes skipped in "
                       f"{framer.bad_regions} region(s), {n_ok} beams returned in all); first bad region",
                       n_before_bad)


# --------------------------------------------------------------------------------------------
# encoding / writer


def encode_message(message_id: int, payload: bytes, src_device_id: int = 2, dst_device_id: int = 0) -> bytes:
    """One framed ping-protocol message."""
    payload = bytes(payload)
    if len(payload) > 0xFFFF:
        raise ValueError(f"ping payload too long ({len(payload)} > 65535 bytes)")
    head = _HEADER.pack(b"BR", len(payload), message_id, src_device_id, dst_device_id)
    body = head + payload
    ck = int(np.frombuffer(body, dtype=np.uint8).sum(dtype=np.uint64)) & 0xFFFF
    return body + struct.pack("<H", ck)


def encode_device_data(angle: int, data: bytes, *, mode: int = 1, gain_setting: int = 0,
                       transmit_duration: int = 11, sample_period: int = 88,
                       transmit_frequency: int = DEFAULT_FREQUENCY_KHZ,
                       number_of_samples: Optional[int] = None,
                       src_device_id: int = 2, dst_device_id: int = 0) -> bytes:
    """A framed ``2300 device_data`` message."""
    data = bytes(data)
    ns = len(data) if number_of_samples is None else number_of_samples
    payload = _DD.pack(mode, gain_setting, angle, transmit_duration, sample_period,
                       transmit_frequency, ns, len(data)) + data
    return encode_message(DEVICE_DATA, payload, src_device_id, dst_device_id)


def encode_auto_device_data(angle: int, data: bytes, *, start_angle: int = 0, stop_angle: int = 399,
                            num_steps: int = 1, delay: int = 0, mode: int = 1, gain_setting: int = 0,
                            transmit_duration: int = 11, sample_period: int = 88,
                            transmit_frequency: int = DEFAULT_FREQUENCY_KHZ,
                            number_of_samples: Optional[int] = None,
                            src_device_id: int = 2, dst_device_id: int = 0) -> bytes:
    """A framed ``2301 auto_device_data`` message."""
    data = bytes(data)
    ns = len(data) if number_of_samples is None else number_of_samples
    payload = _ADD.pack(mode, gain_setting, angle, transmit_duration, sample_period,
                        transmit_frequency, start_angle, stop_angle, num_steps, delay,
                        ns, len(data)) + data
    return encode_message(AUTO_DEVICE_DATA, payload, src_device_id, dst_device_id)


def _round_half_up(x: float) -> int:
    return int(math.floor(x + 0.5))


def beam_to_device_data(beam: Beam, sound_speed: Optional[float] = None,
                        transmit_frequency_khz: Optional[float] = None, inverted: bool = False,
                        src_device_id: int = 2, dst_device_id: int = 0,
                        auto_sector: Optional[tuple[int, int]] = None) -> bytes:
    """Encode one beam as a ``device_data`` message (see :func:`write` for the quantisation),
    or as ``auto_device_data`` with the sector limits ``auto_sector = (start_angle,
    stop_angle)`` in gradians."""
    s = beam.settings
    ss = float(sound_speed if sound_speed is not None else (s.sound_speed or 1500.0))
    b = -beam.bearing if inverted else beam.bearing
    angle = _round_half_up(math.degrees(b) / 0.9) % 400
    x = np.asarray(beam.intensities)
    if x.dtype == np.uint8:
        data = x.tobytes()
    else:
        data = np.clip(np.rint(np.nan_to_num(x.astype(float))), 0, 255).astype(np.uint8).tobytes()
    n = len(data)
    if n == 0:
        raise ValueError("a Ping360 beam needs at least one sample")
    if n > 0xFFFF - 14:
        raise ValueError(f"too many samples for one device_data message ({n})")
    r = np.asarray(beam.ranges, dtype=float)
    if len(r) != n:
        raise ValueError(f"beam has {n} intensities but {len(r)} ranges")
    bin_len = (r[-1] - r[0]) / (n - 1) if n > 1 else 2.0 * r[0]
    if not bin_len > 0:
        raise ValueError("beam ranges must increase")
    sp = min(max(_round_half_up(2.0 * bin_len / (ss * SAMPLE_PERIOD_S)), 1), 0xFFFF)
    extra = s.extra or {}
    if transmit_frequency_khz is not None:
        freq = _round_half_up(transmit_frequency_khz)
    elif s.frequency_hz:
        freq = _round_half_up(s.frequency_hz / 1e3)
    else:
        freq = DEFAULT_FREQUENCY_KHZ
    gain = extra.get("gain_setting", s.gain if s.gain is not None else 0)
    range_m = n * sp * SAMPLE_PERIOD_S * ss / 2.0
    txd = extra.get("transmit_duration")
    if txd is None:   # a heuristic: longer pulses for longer ranges, 5..500 us
        txd = min(max(_round_half_up(8000.0 * range_m / ss), 5), 500)
    common = dict(mode=int(extra.get("mode", 1)) & 0xFF, gain_setting=int(gain) & 0xFF,
                  transmit_duration=int(txd) & 0xFFFF, sample_period=sp,
                  transmit_frequency=freq & 0xFFFF, src_device_id=src_device_id,
                  dst_device_id=dst_device_id)
    if auto_sector is None:
        return encode_device_data(angle, data, **common)
    start, stop = (int(v) for v in auto_sector)
    if not (0 <= start < 400 and 0 <= stop < 400):
        raise ValueError(f"auto_sector angles must be gradians in 0..399, not {auto_sector}")
    steps = extra.get("num_steps") or (_round_half_up(s.step_deg / 0.9) if s.step_deg else 1)
    return encode_auto_device_data(angle, data, start_angle=start, stop_angle=stop,
                                   num_steps=min(max(int(steps), 1), 255),
                                   delay=int(extra.get("delay", 0)) & 0xFF, **common)


def write(path, beams: Iterable[Beam], sound_speed: Optional[float] = None,
          transmit_frequency_khz: Optional[float] = None, inverted: bool = False,
          src_device_id: int = 2, dst_device_id: int = 0,
          auto_sector: Optional[tuple[int, int]] = None) -> None:
    """Write beams as a raw stream of ``2300 device_data`` messages (atomically), or of
    ``2301 auto_device_data`` messages that declare the sector ``auto_sector = (start_angle,
    stop_angle)`` in gradians (``num_steps`` from ``settings.extra`` or the beams' step).

    Quantisation: the bearing is rounded to a whole gradian (0.9 degrees) in 0..399; the range
    resolution becomes an integer ``sample_period`` in 25 ns steps,
    ``round(2 * bin_length / (sound_speed * 25 ns))`` (1.875 cm of range per step at 1500 m/s,
    so the relative range error is at most ``0.5 / sample_period``, 0.6 % at the minimum of 80);
    non-uint8 intensities are rounded and clipped to 0..255. ``sound_speed`` defaults to each
    beam's ``settings.sound_speed``; the transmit frequency to the settings' ``frequency_hz``
    or 750 kHz; mode, gain_setting and transmit_duration come from ``settings.extra`` when
    present (else 1, ``settings.gain`` or 0, and a range-based default). Time stamps cannot be
    stored in a raw stream (use the PingViewer log writer).
    """
    with atomic_write(path) as fh:
        for beam in beams:
            fh.write(beam_to_device_data(beam, sound_speed, transmit_frequency_khz, inverted,
                                         src_device_id, dst_device_id, auto_sector))


# --------------------------------------------------------------------------------------------
# sniff / registration


def sniff(head: bytes) -> bool:
    """True when ``head`` holds a checksum-valid ping message (or starts with a plausible
    2300/2301 header whose message is longer than ``head``); False for PingViewer logs."""
    head = bytes(head)
    if len(head) < 10 or head[4:4 + len(_PINGVIEWER_MAGIC)] == _PINGVIEWER_MAGIC:
        return False
    if next(PingFramer().frames([head]), None) is not None:
        return True
    if head[:2] == b"BR":
        _, length, mid, _, _ = _HEADER.unpack_from(head, 0)
        if mid == DEVICE_DATA and length >= 14 and 10 + length > len(head) >= 22:
            return struct.unpack_from("<H", head, 20)[0] == length - 14
        if mid == AUTO_DEVICE_DATA and length >= 20 and 10 + length > len(head) >= 28:
            return struct.unpack_from("<H", head, 26)[0] == length - 20
    return False


FORMAT = register(Format(
    name="ping360",
    description="Blue Robotics Ping360 raw ping-protocol stream (device_data 2300 / auto_device_data 2301)",
    extensions=(".ping360.bin", ".ping360"),
    read=read,
    write=write,
    sniff=sniff,
))
