"""Tritech SeaNet MSIS data (SeaKing, Micron, MiniKing): ``.V4LOG`` log files and raw packet streams.

Two containers hold the same ``mtHeadData`` scanlines:

* a **V4LOG** file written by Tritech's SeaNet Pro (header text ``"SeaNetV4 Log File V1"``), and
* a raw **packet stream** as the head sends it over its serial line or a UDP hub relays it
  (``@``-framed packets, one after the other, possibly with garbage between them).

:func:`read` yields one :class:`~sonarkit.core.Beam` per ``mtHeadData`` scanline, lazily; other
message types are skipped.  :func:`write` writes beams as either container.

The layout below was worked out from public readers of this protocol (the pySonar project that
recorded the sample log, the Rock and ROS Micron drivers) and checked byte for byte against the
sample log; the code is our own.

Packet stream (all words little-endian)
---------------------------------------
=======  ======  ==============================================================================
offset   size    field
=======  ======  ==============================================================================
0        1       ``'@'`` (0x40), start of packet
1        4       hex length, ASCII, upper-case hex digits (``"%04X"``)
5        2       binary length (uint16), must equal the hex length; the packet is
                 ``length + 6`` bytes long in total
7        1       tx node (the head: 2 on a single-head system)
8        1       rx node (255 = the surface / any)
9        1       byte count of a single-packet message (0 in an ``mtHeadData`` reply)
10       1       message type (2 = ``mtHeadData``; others are skipped)
11       1       message sequence bit set (0x80 = last packet)
12       1       tx node again
13       2       total byte count of device parameters + reply data (``31 + Dbytes``)
15       1       device type
16       1       head status (bit 4: 8-bit data are 0..255 = 0..80 dB; bit 7: message appended)
17       1       sweep code (0 scanning, 1 at left limit, 2 at right limit, 5 at centre)
18       2       HdCtrl bits: 0 adc8on (8-bit data, else 4-bit), 1 cont (continuous scan, else
                 sector), 2 scanright, 3 invert, 4 motoff, 5 txoff, 7 chan2, 8 raw, 9 hasmot,
                 10 applyoffs, 11 pingpong, 12 stareLLim, 13 ReplyASL, 14 ReplyThr, 15 IgnoreSensor
20       2       RangeScale: bits 0-13 = range x 10, bits 14-15 = units (0 m, 1 ft, 2 fathom,
                 3 yard)
22       4       TxN, transmitter constants (not used)
26       1       Gain, initial gain 0..210
27       2       Slope
29       1       ADSpan (display window width, 255 = 80 dB)
30       1       ADLow (display window bottom, 255 = 80 dB)
31       2       heading offset (1/16 gradian)
33       2       ADInterval, sampling interval of a bin, units of 640 ns
35       2       left limit (1/16 gradian)
37       2       right limit (1/16 gradian)
39       1       step size (1/16 gradian)
40       2       bearing (1/16 gradian, 6400 a turn)
42       2       Dbytes, number of data bytes that follow
44       Dbytes  the bins: one byte a bin (8-bit) or two 4-bit bins a byte
44+Db    1       0x0A, end of packet
=======  ======  ==============================================================================

V4LOG file
----------
An 80-byte header ``<32s I I I I I I I I d d``: the text ``"SeaNetV4 Log File V1"`` padded with
blanks to 31 bytes and 0x1A, version (16), offsets of the registry text (80), of the data
records, the number of records, the offsets of the config section (records of other message
types), the extra section, the index (uint32 offsets of every data record) and a check section,
then the open and close times.  Times are OLE automation dates (float64 days since 1899-12-30,
the logging PC's clock); :attr:`Beam.time` is that time as POSIX seconds (read as if UTC).

A data record is the packet above without its ``'@'``, hex and binary lengths, byte 9 and the
terminating 0x0A, behind a record length and a time stamp::

    0  uint16  record length (including these two bytes)
    2  float64 time (OLE automation date)
    10 ..      packet bytes 7, 8, 10, 11, 12, 13..(43 + Dbytes)

so the device parameters start at offset 17 and the bins at offset 46 of the record.

Intensities
-----------
8-bit data are returned as the head sends them: 0..255 = 0..80 dB, so ``db_per_count`` is
80/255 (a reader option).  4-bit data (two bins a byte, first bin in the high nibble; option
``nibble_order="low_first"`` for the other order) are already windowed by the head with
ADLow/ADSpan; they are expanded to 0..255 by multiplying by 17, ``db_per_count`` is then
``ADSpan_dB / 255`` and ``settings.db_offset`` (also ``extra["db_offset"]``) holds ADLow in dB.

Bearing convention
------------------
The head reports its bearing in 1/16 gradian, 0..6399 a turn; ``instrument_bearing_deg`` is that
value x 360/6400.  A SeaKing / Micron / MiniKing has its "ahead" mark at 3200 (180 deg): the
Rock Micron driver maps the bearing as ``pi - raw*2pi/6400`` in its counter-clockwise frame and
pySonar as ``raw*2pi/6400 + pi`` wrapped, with starboard at +90 deg, and in the sample log the
HdCtrl ``scanright`` bit is set exactly while the raw bearing grows -- so the raw bearing grows
clockwise seen from above, our own sense.  Hence, by default::

    bearing = wrap_pi(radians(instrument_bearing_deg - zero_offset_deg)),  zero_offset_deg = 180

and a forward sector 135..225 deg becomes -45..+45 deg.

The HdCtrl ``invert`` bit (bit 3) is SeaNet's "Invert" setting, which the head echoes in every
scanline. Tritech's manual (SeaKing & SeaPrince, 0374-SOM-00001 issue 08, Setup menu) says of it
"Swaps the display from left to right. Enable if mounted with Sonar boot down": SeaNet mirrors
the picture of those scanlines. The public drivers only send the bit to the head and keep the
raw bearing as it comes (Rock ``drivers-sonar_tritech``, ROS ``tritech_micron``); pySonar reads
the bit and mirrors only by a setting of its own. So by default (``inverted=None``) the reader
does what SeaNet shows: the bearing of a scanline whose invert bit is set is mirrored
(``bearing -> -bearing`` about the ahead mark), ``settings.extra["invert"]`` holds the bit and
``settings.extra["bearings_mirrored"]`` says whether the bearing was mirrored. ``inverted=True``
or ``False`` mirrors every scanline or none, whatever the bit says (a head mounted boot-down
whose SeaNet was not told, or a log whose bit is known to be wrong). Both real SeaNet samples
set the bit in every scanline: the sample's forward sector 135..225 deg (instrument) is
+45..-45 deg in our frame, its left limit (135 deg) on the starboard side.

Range, gain, step
-----------------
``range_m`` is the RangeScale in metres (feet, fathoms and yards converted), the bins are spread
evenly over 0..range (:func:`~sonarkit.core.bin_ranges`), ``gain`` is the Gain byte / 210 (the
head's 0..210 scale as a fraction), ``step_deg`` the step size in degrees.  The raw fields are
in ``settings.extra``.  ``mtHeadData`` has no frequency field (``frequency_hz`` is ``None``;
``extra["chan2"]`` tells which channel of a dual-frequency head was used).
"""

from __future__ import annotations

import contextlib

import math
import re
import struct
from array import array
from pathlib import Path
from typing import Iterable, Iterator, Optional

import numpy as np

from ..core.geometry import wrap_pi
from ..core.errors import FormatError, InputError
from ..core.model import DEFAULT_DB_PER_COUNT, Beam, SensorSettings, bin_ranges
from .base import Format, atomic_write, read_head, register, warn_truncated

__all__ = ["read", "write", "sniff", "HDCTRL", "MT_HEAD_DATA", "UNITS_PER_TURN"]

#: message type of a scanline
MT_HEAD_DATA = 2
#: bearing units (1/16 gradian) a turn
UNITS_PER_TURN = 6400
DEG_PER_UNIT = 360.0 / UNITS_PER_TURN

#: HdCtrl bit masks
HDCTRL = {
    "adc8on": 1 << 0, "cont": 1 << 1, "scanright": 1 << 2, "invert": 1 << 3, "motoff": 1 << 4,
    "txoff": 1 << 5, "spare": 1 << 6, "chan2": 1 << 7, "raw": 1 << 8, "hasmot": 1 << 9,
    "applyoffs": 1 << 10, "pingpong": 1 << 11, "starellim": 1 << 12, "replyasl": 1 << 13,
    "replythr": 1 << 14, "ignoresensor": 1 << 15,
}
_ADC8ON = HDCTRL["adc8on"]
_HS_80DB = 0x10          # head status bit 4: 8-bit data span 0..80 dB
_HS_APPENDED = 0x80      # head status bit 7: a message is appended after the data

_V4LOG_MAGIC = b"SeaNetV4 Log File"
_HEADER = struct.Struct("<32sIIIIIIIIdd")          # 80 bytes
_OLE_UNIX_EPOCH_DAYS = 25569.0                     # 1970-01-01 as an OLE automation date
_RANGE_UNITS = {0: ("m", 1.0), 1: ("ft", 0.3048), 2: ("fathom", 1.8288), 3: ("yd", 0.9144)}

# the 29 bytes of device parameters, from device type to Dbytes
_PARAM_FMT = "BBBHHIBHBBHHHHBHH"
_PARAMS = struct.Struct("<" + _PARAM_FMT)
# a V4LOG record up to its bins: length, time, tx, rx, type, seq, node, count, parameters
_V4REC = struct.Struct("<HdBBBBBH" + _PARAM_FMT)
_V4REC_FIXED = 17                                   # bytes before the device parameters
_V4REC_HEAD = _V4REC.size                           # 46, bytes before the bins
# a packet from its tx node up to its bins
_PKT = struct.Struct("<BBBBBBH" + _PARAM_FMT)       # offset 7 .. 43
_PKT_HEAD = 44                                      # bytes before the bins
_PKT_MIN = 14                                       # the smallest packet (no payload)

_HEX_DIGITS = b"0123456789ABCDEFabcdef"
_CHUNK = 1 << 16
_SNIFF_BYTES = 1 << 16

# 4-bit bins: byte -> two expanded values (0..15 x 17)
_NIB = np.arange(256, dtype=np.uint16)
_NIB_HIGH_FIRST = (np.stack([_NIB >> 4, _NIB & 15], axis=1) * 17).astype(np.uint8)
_NIB_LOW_FIRST = np.ascontiguousarray(_NIB_HIGH_FIRST[:, ::-1])
del _NIB


# --------------------------------------------------------------------------------------------
# time and bearing conversions

def ole_to_unix(days: float) -> float:
    """OLE automation date (days since 1899-12-30) to POSIX seconds; 0.0 (the null date) -> NaN."""
    if days == 0.0 or not math.isfinite(days):
        return math.nan
    return (days - _OLE_UNIX_EPOCH_DAYS) * 86400.0


def unix_to_ole(seconds: float) -> float:
    """POSIX seconds to an OLE automation date; NaN -> 0.0 (the null date)."""
    if seconds is None or not math.isfinite(seconds):
        return 0.0
    return seconds / 86400.0 + _OLE_UNIX_EPOCH_DAYS


def _bearing_table(zero_offset_deg: float, inverted: bool) -> list[float]:
    """Our bearing (radians, [-pi, pi)) of every raw bearing 0..6399."""
    deg = np.arange(UNITS_PER_TURN) * DEG_PER_UNIT - float(zero_offset_deg)
    if inverted:
        deg = -deg
    rad = wrap_pi(np.deg2rad(deg))
    return rad.tolist()


def to_raw_bearing(bearing: float, zero_offset_deg: float = 180.0, inverted: bool = False) -> int:
    """Our bearing (radians) to the head's 1/16-gradian bearing 0..6399."""
    deg = math.degrees(bearing)
    if inverted:
        deg = -deg
    return int(round((deg + zero_offset_deg) / DEG_PER_UNIT)) % UNITS_PER_TURN


# --------------------------------------------------------------------------------------------
# decoding

class _Decoder:
    """Turns the device parameters and bins of one scanline into a Beam (with shared caches)."""

    def __init__(self, container: str, zero_offset_deg: float, inverted: Optional[bool],
                 db_per_count: Optional[float], nibble_order: str, sound_speed: float):
        if nibble_order not in ("high_first", "low_first"):
            raise InputError(f"nibble_order must be 'high_first' or 'low_first', not {nibble_order!r}")
        if inverted not in (None, True, False):
            raise InputError(f"seanet.read: inverted must be None, True or False, not {inverted!r}")
        self.container = container
        self.inverted = inverted
        self.tables = {False: _bearing_table(zero_offset_deg, False),
                       True: _bearing_table(zero_offset_deg, True)}
        self.db_per_count = db_per_count
        self.nibbles = _NIB_HIGH_FIRST if nibble_order == "high_first" else _NIB_LOW_FIRST
        self.sound_speed = float(sound_speed)
        self._cache: dict[tuple, tuple] = {}

    def settings_for(self, key: tuple) -> tuple:
        """(settings, ranges, adc8on, bearing table) for a parameter tuple (cached)."""
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        (tx, dev, hs, sweep, hd, rs, txn, gain, slope, span, low, hoff, adint, ll, rl, step,
         dbytes) = key
        adc8 = bool(hd & _ADC8ON)
        mirrored = bool(hd & HDCTRL["invert"]) if self.inverted is None else self.inverted
        n_bins = dbytes if adc8 else 2 * dbytes
        unit_name, unit_m = _RANGE_UNITS[rs >> 14]
        range_m = (rs & 0x3FFF) / 10.0 * unit_m
        span_db = span * 80.0 / 255.0
        low_db = low * 80.0 / 255.0
        extra = {
            "container": self.container, "device_type": dev, "tx_node": tx, "head_status": hs,
            "sweep_code": sweep, "hdctrl": hd,
            **{name: bool(hd & bit) for name, bit in HDCTRL.items() if name in (
                "adc8on", "cont", "scanright", "invert", "chan2")},
            "bearings_mirrored": mirrored,
            "bits": 8 if adc8 else 4,
            "range_scale_raw": rs, "range_units": unit_name, "txn": txn,
            "gain_raw": gain, "slope": slope, "ad_span": span, "ad_low": low,
            "ad_span_db": span_db, "ad_low_db": low_db, "heading_offset_raw": hoff,
            "ad_interval_raw": adint, "ad_interval_s": adint * 640e-9,
            "left_limit_raw": ll, "right_limit_raw": rl,
            "left_limit_deg": ll * DEG_PER_UNIT, "right_limit_deg": rl * DEG_PER_UNIT,
            "step_raw": step, "dbytes": dbytes,
        }
        if adc8:
            dbpc = DEFAULT_DB_PER_COUNT if self.db_per_count is None else float(self.db_per_count)
        else:
            dbpc = span_db / 255.0 if self.db_per_count is None else float(self.db_per_count)
            extra["db_offset"] = low_db
            extra["expanded_from_4bit"] = True
        settings = SensorSettings(
            instrument="tritech-seanet", range_m=range_m, n_bins=n_bins, gain=gain / 210.0,
            db_offset=float(extra.get("db_offset", 0.0)),
            step_deg=step * DEG_PER_UNIT, frequency_hz=None, sound_speed=self.sound_speed,
            db_per_count=dbpc, max_value=255.0, extra=extra)
        ranges = bin_ranges(n_bins, range_m) if n_bins > 0 and range_m > 0 else np.zeros(n_bins)
        hit = (settings, ranges, adc8, self.tables[mirrored])
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = hit
        return hit

    def beam(self, key: tuple, bearing_raw: int, buf, data_off: int, t: float, offset: int) -> Beam:
        settings, ranges, adc8, table = self.settings_for(key)
        dbytes = key[-1]
        raw = np.frombuffer(buf, dtype=np.uint8, count=dbytes, offset=data_off)
        if adc8:
            intens = raw.copy()
        else:
            intens = self.nibbles[raw].reshape(-1)
        braw = bearing_raw % UNITS_PER_TURN
        return Beam(bearing=table[braw], intensities=intens, ranges=ranges, time=t,
                    settings=settings, instrument_bearing_deg=braw * DEG_PER_UNIT, offset=offset)


def _packet_at(buf, j: int, n: int):
    """Classify a candidate packet at ``buf[j] == '@'`` (``n = len(buf)``).

    Returns ``total`` (its length, complete and well framed), ``0`` (its header is valid but the
    packet runs past ``n``), ``-1`` (not a packet start: garbage), ``-2`` (fewer than 7 bytes
    left but what there is could start a packet) or ``-3`` (a valid header, hex and binary
    lengths agreeing, but no terminator where they say: a corrupt or spliced packet).
    """
    if n - j < 7:
        tail = bytes(buf[j + 1:j + 5])
        return -2 if not tail.translate(None, _HEX_DIGITS) else -1
    hexb = bytes(buf[j + 1:j + 5])
    if hexb.translate(None, _HEX_DIGITS):
        return -1
    length = int(hexb, 16)
    if length != buf[j + 5] | (buf[j + 6] << 8):
        return -1
    total = length + 6
    if total < _PKT_MIN:
        return -1
    if n - j < total:
        return 0
    if buf[j + total - 1] != 0x0A:
        return -3
    return total


def _head_data_fields(buf, j: int, total: int):
    """The fields of an mtHeadData packet at ``j`` (or None when it is not a well-formed one)."""
    if buf[j + 10] != MT_HEAD_DATA or total < _PKT_HEAD + 1 or buf[j + 12] != buf[j + 7]:
        return None
    f = _PKT.unpack_from(buf, j + 7)
    dbytes = f[-1]
    if _PKT_HEAD + dbytes + 1 > total:
        return None
    return f


def sniff(head: bytes) -> bool:
    """Does ``head`` start a V4LOG file or hold a (possibly cut-off) mtHeadData packet?"""
    if head[:32].startswith(_V4LOG_MAGIC):
        return True
    return _first_packet(head, head_data_only=True) is not None


def _first_packet(buf: bytes, head_data_only: bool, allow_cut: bool = True) -> Optional[int]:
    """Offset of the first valid packet in ``buf``.

    With ``allow_cut`` a packet cut off by the end of ``buf`` counts when its header is valid
    and its tx node is repeated at byte 12.
    """
    n = len(buf)
    i = 0
    while True:
        j = buf.find(b"@", i)
        if j < 0:
            return None
        total = _packet_at(buf, j, n)
        if total > 0:
            if not head_data_only or _head_data_fields(buf, j, total) is not None:
                return j
        elif total == 0 and allow_cut and n - j >= 15 and buf[j + 12] == buf[j + 7]:
            if not head_data_only or buf[j + 10] == MT_HEAD_DATA:
                return j
        elif total == -3 and _recover_spliced(buf, j, n) is not None:
            return j                # a packet with NMEA sentences spliced inside (UDP hub log)
        i = j + 1


# --------------------------------------------------------------------------------------------
# reading

def read(path, *, zero_offset_deg: float = 180.0, inverted: Optional[bool] = None,
         db_per_count: Optional[float] = None, nibble_order: str = "high_first",
         sound_speed: float = 1500.0, kind: Optional[str] = None,
         chunk_size: int = _CHUNK) -> Iterator[Beam]:
    """Lazily read the mtHeadData scanlines of a V4LOG file or a raw packet stream.

    Parameters
    ----------
    zero_offset_deg : float
        Instrument bearing (degrees) that is straight ahead; 180 for a SeaKing / Micron / MiniKing.
    inverted : bool or None
        ``None`` (default): mirror the bearings of the scanlines whose HdCtrl ``invert`` bit is
        set, as SeaNet mirrors its display for them; ``True`` / ``False``: mirror every
        scanline / none, whatever the bit says (``settings.extra["bearings_mirrored"]`` tells
        what was done).
    db_per_count : float, optional
        dB of one count; default 80/255 for 8-bit data, ADSpan_dB/255 for expanded 4-bit data.
    nibble_order : {"high_first", "low_first"}
        Which nibble of a 4-bit data byte holds the first bin.
    sound_speed : float
        Put into the settings (m/s); the range comes from RangeScale, not from it.
    kind : {"v4log", "stream"}, optional
        Force the container instead of telling it from the first bytes.
    chunk_size : int
        Bytes read at a time.

    The file is checked when ``read`` is called (a file that is not SeaNet raises
    :class:`~sonarkit.core.FormatError` at once); beams are read as they are iterated.
    """
    path = Path(path)
    head = read_head(path, _SNIFF_BYTES)
    container = kind
    if container is None:
        if not head:
            raise FormatError(f"{path}: not a SeaNet recording (file is empty)")
        if head[:32].startswith(_V4LOG_MAGIC):
            container = "v4log"
        elif _first_packet(head, head_data_only=False,
                           allow_cut=len(head) == _SNIFF_BYTES) is not None:
            container = "stream"
        else:
            raise FormatError(f"{path}: not a SeaNet V4LOG file or Tritech mtHeadData packet stream")
    elif container not in ("v4log", "stream"):
        raise InputError(f"seanet.read: kind must be 'v4log' or 'stream', not {container!r}")
    elif container == "v4log" and not head[:32].startswith(_V4LOG_MAGIC):
        raise FormatError(f"{path}: not a SeaNet V4LOG file (no 'SeaNetV4 Log File' header)")
    dec = _Decoder(container, zero_offset_deg, inverted, db_per_count, nibble_order, sound_speed)
    chunk_size = max(int(chunk_size), 4096)
    if container == "v4log":
        return _read_v4log(path, dec, chunk_size)
    return _read_stream(path, dec, chunk_size)


def _read_v4log(path: Path, dec: _Decoder, chunk: int) -> Iterator[Beam]:
    with path.open("rb") as fh:
        fh.seek(0, 2)
        size = fh.tell()
        fh.seek(0)
        hdr = fh.read(_HEADER.size)
        if len(hdr) < _HEADER.size:
            warn_truncated(path, len(hdr), "file ends inside the V4LOG header", 0)
            return
        (_magic, _version, _reg_off, data_off, n_lines, cfg_off, _extra_off, _idx_off, _chk_off,
         _t_open, _t_close) = _HEADER.unpack(hdr)
        if data_off < _HEADER.size:
            raise FormatError(f"{path}: not a readable SeaNet V4LOG file (data offset {data_off} "
                              f"inside the header)")
        if data_off > size:
            warn_truncated(path, size, f"its header's data offset ({data_off}) lies past the file's end: "
                           "cut short before the first record, or a damaged header", 0)
            return
        # records end where the config section starts; a log whose header was never finished
        # (offsets 0) is read to the end of the file
        end = cfg_off if cfg_off >= data_off else size
        truncated_end = end > size
        end = min(end, size)

        unpack = _V4REC.unpack_from
        beam = dec.beam
        n_ok = 0
        n_rec = 0
        fh.seek(data_off)
        buf = b""
        base = data_off            # file offset of buf[0]
        p = 0
        skip = None                # the first corrupt record: [offset, length, beams before, regions, bytes]
        while True:
            avail = len(buf) - p
            if avail >= 15:
                length = buf[p] | (buf[p + 1] << 8)
                if length < 15 or buf[p + 14] != buf[p + 10]:
                    # too short to hold a message, or its tx node is not repeated where it should
                    # be: resynchronise on the next place where two records follow each other
                    if skip is None:
                        skip = [base + p, length, n_ok, 0, 0]
                    q = _v4_resync(buf, p + 1, end - base)
                    if q < 0:
                        pos = base + len(buf)
                        more = fh.read(min(chunk, end - pos)) if end > pos else b""
                        if not more:
                            skip[3] += 1
                            skip[4] += len(buf) - p
                            p = len(buf)
                            break
                        buf = buf[p:] + more               # search again with more of the file
                        base += p
                        p = 0
                        continue
                    skip[3] += 1
                    skip[4] += q - p
                    p = q
                    continue
            else:
                length = 15
            if length > avail:
                # need more bytes
                pos = base + len(buf)
                want = min(max(chunk, length), end - pos)
                more = fh.read(want) if want > 0 else b""
                if not more:
                    break
                buf = buf[p:] + more
                base += p
                p = 0
                continue
            n_rec += 1
            if buf[p + 12] == MT_HEAD_DATA and length >= _V4REC_HEAD:
                f = unpack(buf, p)
                dbytes = f[-1]
                if _V4REC_HEAD + dbytes <= length:
                    # key: tx node and the device parameters except the bearing
                    key = (f[2],) + f[8:23] + (dbytes,)
                    yield beam(key, f[23], buf, p + _V4REC_HEAD, ole_to_unix(f[1]), base + p)
                    n_ok += 1
            p += length
        tail = None
        if len(buf) - p > 0:
            tail = (base + p, "file ends inside a V4LOG record")
        elif truncated_end:
            tail = (size, f"file ends after {n_rec} of {n_lines} records" if n_lines else "file ends early")
        if skip is not None:              # one warning for the file, the end's trouble in it too
            warn_truncated(path, skip[0], f"corrupt V4LOG record (length {skip[1]})", skip[2],
                           f"in all {skip[3]} corrupt region(s), {skip[4]} bytes skipped, {n_ok} beams returned"
                           + (f"; {tail[1]} at byte {tail[0]}" if tail else ""))
        elif tail is not None:
            warn_truncated(path, tail[0], tail[1], n_ok)


def _v4_record_ok(buf: bytes, q: int, stop: int) -> int:
    """The length of a plausible V4LOG record at ``buf[q]`` (its length field at least 15 and
    ending by ``stop``, its time an OLE date of the years 1900-9999 or 0, its tx node repeated
    where the message header repeats it), else 0."""
    if q + 15 > len(buf):
        return 0
    length = buf[q] | (buf[q + 1] << 8)
    if length < 15 or q + length > stop or buf[q + 14] != buf[q + 10]:
        return 0
    t = struct.unpack_from("<d", buf, q + 2)[0]      # an OLE date: 0, or 1900..9999
    if not (t == 0.0 or 1.0 <= t <= 2958465.0):
        return 0
    return length


def _v4_resync(buf: bytes, start: int, stop: int) -> int:
    """The first offset from ``start`` where a plausible record is followed by another (or ends
    exactly at ``stop``, the end of the records), -1 if none in ``buf``."""
    for q in range(start, len(buf) - 14):
        n1 = _v4_record_ok(buf, q, stop)
        if not n1:
            continue
        if q + n1 == stop or _v4_record_ok(buf, q + n1, stop):
            return q
        if q + n1 + 15 > len(buf):
            return -1                      # the next record is not loaded yet: load more first
    return -1


def _read_stream(path: Path, dec: _Decoder, chunk: int, fh=None) -> Iterator[Beam]:
    """Beams of a packet-stream file, or of ``fh`` (anything with ``read(n)`` returning the bytes
    available, b"" at the end: a live socket or serial port; ``path`` then only names it).

    Bytes between packets are skipped and packets whose frame is wrong are dropped; a packet
    with NMEA sentences spliced inside it (a UDP hub logging two streams) is recovered when
    taking out whole, checksum-valid sentences leaves an exactly framed mtHeadData packet. What
    was skipped is reported in one warning at the end."""
    beam = dec.beam
    st = _SkipStats()
    with (contextlib.nullcontext(fh) if fh is not None else path.open("rb")) as fh:
        buf = b""
        base = 0                   # file offset of buf[0]
        i = 0
        eof = False
        n_ok = 0
        trunc_at = -1              # first packet cut off by the end of the file
        good_end = 0               # file offset just after the last packet accepted
        while True:
            n = len(buf)
            j = buf.find(b"@", i)
            status = _packet_at(buf, j, n) if j >= 0 else None
            # framed, but with a whole NMEA sentence inside: spliced, its terminator where the
            # length says by chance (the byte there happened to be a line feed)
            holds = status is not None and status > 0 and _holds_sentence(buf, j, status)
            need_more = status is None or status in (0, -2) or (
                (status == -3 or holds) and n - j < _declared_total(buf, j) + _MAX_SPLICE)
            if need_more and not eof:
                keep = j if j >= 0 else n
                more = fh.read(chunk)
                if not more:
                    eof = True
                    i = keep
                    continue
                buf = buf[keep:] + more
                base += keep
                i = 0
                continue
            if status is None:
                break
            suspect = holds and not _next_is_packet(buf, j + status, n)
            if status == -3 or suspect:
                # a framed packet is re-read only when the next packet follows the re-reading: its
                # bins might spell a sentence (never seen, but possible) and garbage follow it
                got = _recover_spliced(buf, j, n, must_be_followed=suspect)
                if got is not None:
                    pkt, consumed, removed = got
                    f = _head_data_fields(pkt, 0, len(pkt))
                    st.region(good_end, base + j, n_ok)
                    st.note(base + j, n_ok)
                    key = (f[0],) + f[7:22] + (f[-1],)
                    yield beam(key, f[22], pkt, _PKT_HEAD, math.nan, base + j)
                    n_ok += 1
                    st.recovered += 1
                    st.removed += removed
                    good_end = base + j + consumed
                    trunc_at = -1
                    i = j + consumed
                    continue
                if status == -3:
                    st.corrupt += 1
                    st.note(base + j, n_ok)
            if status < 0 or status == 0:
                if status in (0, -2) and trunc_at < 0:
                    trunc_at = base + j
                i = j + 1
                continue
            total = status
            f = _head_data_fields(buf, j, total)
            st.region(good_end, base + j, n_ok)
            if f is not None:
                key = (f[0],) + f[7:22] + (f[-1],)
                yield beam(key, f[22], buf, j + _PKT_HEAD, math.nan, base + j)
                n_ok += 1
            elif buf[j + 10] == MT_HEAD_DATA:
                st.corrupt += 1     # framed, but its fields do not hold together: skipped
                st.note(base + j, n_ok)
            good_end = base + j + total
            trunc_at = -1          # a later complete packet: the earlier "cut-off" one was garbage
            i = j + total
        end = base + len(buf)
        st.region(good_end, trunc_at if trunc_at >= 0 else end, n_ok)
        if st.any():
            warn_truncated(path, st.first, st.describe(trunc_at, n_ok), st.before)
        elif trunc_at >= 0:
            warn_truncated(path, trunc_at, "file ends inside a packet", n_ok)


class _SkipStats:
    """What the stream reader skipped: garbage regions, corrupt packets, recovered packets."""

    def __init__(self):
        self.first = -1            # file offset of the first skipped region
        self.bytes = 0
        self.regions = 0
        self.corrupt = 0           # packet starts with a valid header whose frame was wrong
        self.recovered = 0         # packets recovered by taking spliced sentences out
        self.removed = 0           # bytes of spliced sentences taken out of them
        self.before = 0            # beams returned before ``first``

    def note(self, offset: int, n_ok: int) -> None:
        if self.first < 0 or offset < self.first:
            self.first = offset
            self.before = n_ok

    def region(self, a: int, b: int, n_ok: int) -> None:
        if b > a:
            self.note(a, n_ok)
            self.bytes += b - a
            self.regions += 1

    def any(self) -> bool:
        return self.regions > 0 or self.recovered > 0 or self.corrupt > 0

    def describe(self, trunc_at: int, n_ok: int) -> str:
        parts = []
        if self.regions:
            parts.append(f"{self.bytes} bytes skipped in {self.regions} region(s)")
        if self.corrupt:
            parts.append(f"{self.corrupt} corrupt packet(s) dropped")
        if self.recovered:
            parts.append(f"{self.recovered} packet(s) recovered by taking out {self.removed} bytes "
                         f"of spliced NMEA sentences")
        if trunc_at >= 0:
            parts.append(f"file ends inside a packet at byte {trunc_at}")
        return (f"garbage or corrupt packets in the stream ({'; '.join(parts)}; {n_ok} beams "
                f"returned in all); first skipped region")


_MAX_SPLICE = 1024                 # bytes of spliced sentences looked for inside one packet
_NMEA = re.compile(rb"[$!][A-Z][A-Z0-9]{1,5},[\x20-\x7e]{0,90}?\*([0-9A-Fa-f]{2})\r?\n")
_NMEA_END = re.compile(rb"\*[0-9A-Fa-f]{2}\r?\n")
_LINE = re.compile(rb"[$!][A-Z][\x20-\x7e]{1,120}?\r?\n")


def _declared_total(buf, j: int) -> int:
    return int(bytes(buf[j + 1:j + 5]), 16) + 6


def _nmea_ok(m) -> bool:
    body = m.group(0)
    star = body.rindex(b"*")
    cs = 0
    for c in body[1:star]:
        cs ^= c
    return cs == int(m.group(1), 16)


def _next_is_packet(buf, k: int, n: int) -> bool:
    """Whether a packet's header starts at ``buf[k]`` once any sentence-like lines there are
    skipped (a UDP hub logs sentences between packets too; their checksum is not asked), or the
    data end there (in a sentence cut off by the end of the data too: it cannot be told)."""
    while k < n:
        # any sentence-like line (a bad checksum too): what a hub logs between packets
        m = _LINE.match(buf, k)
        if m is None:
            if buf[k] in b"$!" and buf.find(b"\n", k, n) < 0:
                return True
            break
        k = m.end()
    if k >= n:
        return True
    return buf[k] == 0x40 and _packet_at(buf, k, n) != -1


def _holds_sentence(buf, j: int, total: int) -> bool:
    """Whether the packet ``buf[j:j + total]`` holds a whole NMEA sentence with a valid checksum
    in its body (a spliced one: bins cannot plausibly spell one)."""
    if _NMEA_END.search(buf, j + 7, j + total) is None:     # the cheap test first: no sentence's end
        return False
    m = _NMEA.search(buf, j + 7, j + total)
    while m is not None:
        if _nmea_ok(m):
            return True
        m = _NMEA.search(buf, m.start() + 1, j + total)
    return False


def _recover_spliced(buf, j: int, n: int, must_be_followed: bool = False):
    """The packet at ``j`` with spliced NMEA sentences taken out, or None.

    ``_packet_at`` found a valid header (hex and binary lengths agree) but no terminator where
    the length says, or a framed packet holds a whole sentence and no packet follows it. Whole
    sentences with a valid NMEA checksum are taken out of the packet body one by one (up to 8,
    within ``_MAX_SPLICE`` bytes); a candidate must then be exactly framed: terminator at its
    declared end, an mtHeadData whose tx node is repeated, whose byte count is ``31 + Dbytes``
    and whose bins end just before the terminator. The first candidate the next packet follows
    (:func:`_next_is_packet`) is taken; failing that the first framed one, unless
    ``must_be_followed`` (a framed packet re-read). Returns (packet bytes, bytes consumed from
    ``buf``, bytes taken out).
    """
    total = _declared_total(buf, j)
    if total < _PKT_HEAD + 1:
        return None
    limit = min(n, j + total + _MAX_SPLICE)
    window = bytes(buf[j:limit])
    pieces = []
    p = 7                           # never inside the '@', hex and binary lengths
    removed = 0
    fallback = None
    for _ in range(8):
        m = _NMEA.search(window, p)
        # a sentence may start anywhere up to the terminator's place (spliced just before it)
        if m is None or m.start() - removed > total - 1 or not _nmea_ok(m):
            break
        pieces.append(window[p:m.start()])
        removed += m.end() - m.start()
        p = m.end()
        have = sum(len(x) for x in pieces)
        if 7 + have >= total:
            break
        rest = total - 7 - have
        if p + rest > len(window):
            break
        pkt = window[:7] + b"".join(pieces) + window[p:p + rest]
        if pkt[-1] != 0x0A or _packet_at(pkt, 0, len(pkt)) != total:
            continue
        f = _head_data_fields(pkt, 0, total)
        if f is None or _PKT_HEAD + f[-1] + 1 != total or f[6] != 31 + f[-1]:
            continue
        # a candidate the next packet follows (after any sentences between packets) is taken at
        # once; one framed by chance (a line feed where its declared end falls) is taken only
        # when no later one is (garbage may follow a packet in a stream)
        if _next_is_packet(buf, j + p + rest, n):
            return pkt, p + rest, removed
        if fallback is None and not must_be_followed:
            fallback = (pkt, p + rest, removed)
    return fallback


# --------------------------------------------------------------------------------------------
# writing

_REGISTRY_TEXT = b"REGEDIT4\r\n\r\n"


class _Encoder:
    """Builds the device parameters and bins of one Beam."""

    def __init__(self, zero_offset_deg: float, inverted: Optional[bool], bits: int,
                 sector_deg: Optional[tuple], sound_speed: Optional[float]):
        if bits not in (4, 8):
            raise InputError(f"bits must be 8 or 4, not {bits!r}")
        self.zero = float(zero_offset_deg)
        self.inverted = None if inverted is None else bool(inverted)
        self.bits = bits
        self.sector = None
        if sector_deg is not None:
            lo, hi = sector_deg
            self.sector = (int(round(lo / DEG_PER_UNIT)) % UNITS_PER_TURN,
                           int(round(hi / DEG_PER_UNIT)) % UNITS_PER_TURN)
        self.sound_speed = sound_speed
        self.prev_raw: Optional[int] = None

    def encode(self, b: Beam) -> tuple[int, bytes, bytes]:
        """(tx node, 29 parameter bytes, data bytes) of a beam."""
        s = b.settings
        ex = s.extra if s.instrument == "tritech-seanet" else {}
        inten = np.asarray(b.intensities)
        n_bins = int(inten.shape[0])
        if n_bins == 0:
            raise InputError("seanet.write: a beam has no bins")
        if inten.dtype != np.uint8:
            inten = np.clip(np.rint(inten.astype(np.float64)), 0, 255).astype(np.uint8)
        # range
        range_m = s.range_m
        if range_m is None or not range_m > 0:
            r = np.asarray(b.ranges, dtype=float)
            range_m = float(r[-1] + (r[-1] - r[-2]) / 2) if len(r) > 1 else float(2 * r[0])
        rs = int(round(range_m * 10.0))
        if not 1 <= rs <= 0x3FFF:
            raise _Unfit(f"range {range_m:.4g} m does not fit SeaNet's RangeScale (0.1..1638.3 m)")
        # bearing
        if b.bearing is not None and math.isfinite(b.bearing):
            mirrored = self.inverted
            if mirrored is None:            # as the reader: follow the beam's HdCtrl invert bit
                mirrored = bool(int(ex.get("hdctrl", 0)) & HDCTRL["invert"])
            braw = to_raw_bearing(b.bearing, self.zero, mirrored)
        elif math.isfinite(b.instrument_bearing_deg):
            braw = int(round(b.instrument_bearing_deg / DEG_PER_UNIT)) % UNITS_PER_TURN
        else:
            raise InputError("seanet.write: a beam has no bearing")
        # step and scan direction
        prev = self.prev_raw
        self.prev_raw = braw
        delta = None if prev is None else ((braw - prev + UNITS_PER_TURN // 2) % UNITS_PER_TURN
                                           - UNITS_PER_TURN // 2)
        if "step_raw" in ex:
            step = int(ex["step_raw"])
        elif s.step_deg:
            step = int(round(s.step_deg / DEG_PER_UNIT))
        elif delta:
            step = abs(delta)
        else:
            step = 32
        step = min(max(step, 1), 255)
        # HdCtrl
        if "hdctrl" in ex:
            hd = int(ex["hdctrl"])
        else:
            hd = HDCTRL["raw"] | HDCTRL["hasmot"] | HDCTRL["replyasl"]
            # continuous only when the beam says so (the simulator's ``sector_deg`` None): a
            # beam of another format whose sector is unknown (a Ping360 device_data sweep) is not
            # declared a full turn, or its one sweep would read back as a partial turn
            if self.sector is None and "sector_deg" in (s.extra or {}) and s.extra["sector_deg"] is None:
                hd |= HDCTRL["cont"]
            if delta is None or delta >= 0:
                hd |= HDCTRL["scanright"]
        hd = (hd | _ADC8ON) if self.bits == 8 else (hd & ~_ADC8ON)
        hs = int(ex.get("head_status", _HS_80DB)) & ~_HS_APPENDED
        hs = (hs | _HS_80DB) if self.bits == 8 else (hs & ~_HS_80DB)
        # gain
        if "gain_raw" in ex:
            gain = int(ex["gain_raw"])
        elif s.gain is not None and 0.0 <= s.gain <= 1.0:
            gain = int(round(s.gain * 210))
        else:
            gain = 84
        # limits
        if self.sector is not None:
            ll, rl = self.sector
        elif "left_limit_raw" in ex:
            ll, rl = int(ex["left_limit_raw"]), int(ex["right_limit_raw"])
        else:
            ll, rl = 0, UNITS_PER_TURN - 1
        # ADInterval
        if "ad_interval_raw" in ex and s.n_bins == n_bins:
            adint = int(ex["ad_interval_raw"])
        else:
            c = self.sound_speed or s.sound_speed or 1500.0
            adint = int(round(2.0 * range_m / n_bins / c / 640e-9))
        adint = min(max(adint, 1), 0xFFFF)
        # bins
        if self.bits == 8:
            data = inten.tobytes()
        else:
            if n_bins % 2:
                raise InputError("seanet.write: 4-bit data need an even number of bins")
            v = np.minimum((inten.astype(np.uint16) + 8) // 17, 15).astype(np.uint8)
            data = ((v[0::2] << 4) | v[1::2]).astype(np.uint8).tobytes()
        dbytes = len(data)
        params = _PARAMS.pack(
            int(ex.get("device_type", 2)) & 0xFF, hs & 0xFF, int(ex.get("sweep_code", 0)) & 0xFF,
            hd & 0xFFFF, rs, int(ex.get("txn", 0)) & 0xFFFFFFFF, min(max(gain, 0), 255),
            int(ex.get("slope", 0)) & 0xFFFF, int(ex.get("ad_span", 255)) & 0xFF,
            int(ex.get("ad_low", 0)) & 0xFF, int(ex.get("heading_offset_raw", 0)) & 0xFFFF,
            adint, ll & 0xFFFF, rl & 0xFFFF, step, braw, dbytes)
        return int(ex.get("tx_node", 2)) & 0xFF, params, data


def _packet(tx: int, params: bytes, data: bytes) -> bytes:
    dbytes = len(data)
    length = _PKT_HEAD + dbytes + 1 - 6
    if length > 0xFFFF:
        raise InputError(f"seanet.write: {dbytes} data bytes do not fit one packet")
    head = b"@%04X" % length + struct.pack("<HBBBBBBH", length, tx, 255, 0, MT_HEAD_DATA, 0x80, tx,
                                           31 + dbytes)
    return head + params + data + b"\n"


class _Unfit(InputError):
    """A beam SeaNet cannot store (:func:`write` leaves it out with one warning)."""


def _encodable(enc: "_Encoder", beams: Iterable[Beam], out: dict) -> Iterator[tuple[Beam, tuple]]:
    """The beams ``enc`` can encode, with their encoding; the others are counted in ``out``."""
    for b in beams:
        out["n"] += 1
        try:
            yield b, enc.encode(b)
        except _Unfit as exc:
            out["left"] += 1
            out.setdefault("why", str(exc))


def _warn_left_out(out: dict) -> None:
    import warnings

    from ..core.errors import BeamsLeftOutWarning

    if out["left"] and out["left"] == out["n"]:
        raise InputError(f"seanet.write: no beam can be stored: {out['why']}")
    if out["left"]:
        warnings.warn(BeamsLeftOutWarning(f"seanet.write: {out['left']} of {out['n']} beams left out: "
                                          f"{out['why']}"), stacklevel=3)


def write(path, beams: Iterable[Beam], *, kind: str = "v4log", zero_offset_deg: float = 180.0,
          inverted: Optional[bool] = None, bits: int = 8, sector_deg: Optional[tuple] = None,
          sound_speed: Optional[float] = None) -> None:
    """Write beams as a SeaNet V4LOG file (``kind="v4log"``) or a raw packet stream (``"stream"``).

    Bearings are converted with the same ``zero_offset_deg`` / ``inverted`` as :func:`read` and
    quantised to 1/16 gradian (``inverted=None``: mirrored exactly when the beam's HdCtrl, kept
    from a SeaNet file in ``settings.extra["hdctrl"]``, has the invert bit, so that a file read
    and written back is unchanged; the bit itself is written as it was); the range is stored in units of 0.1 m; V4LOG times are OLE dates
    (float64, well under a microsecond), a stream has no times.  ``bits=4`` packs two bins a byte
    (values are rounded to multiples of 17; an even bin count is needed).  ``sector_deg`` gives
    the left/right limits in instrument degrees; without it the limits of beams read from SeaNet
    are kept, else the whole circle is declared, continuous (HdCtrl ``cont``) only for beams whose
    ``settings.extra["sector_deg"]`` is None (the simulator's full turns).  Fields that beams read from SeaNet
    carry in ``settings.extra`` (gain, ADSpan/ADLow, HdCtrl, ...) are written back.

    SeaNet's own V4LOG registry/config sections are not reproduced (a minimal registry text is
    written) and no check byte is written.
    """
    if kind not in ("v4log", "stream"):
        raise InputError(f"seanet.write: kind must be 'v4log' or 'stream', not {kind!r}")
    enc = _Encoder(zero_offset_deg, inverted, bits, sector_deg, sound_speed)
    path = Path(path)
    with atomic_write(path, "wb") as fh:
        left = {"n": 0, "left": 0}
        if kind == "stream":
            for b, (tx, params, data) in _encodable(enc, beams, left):
                fh.write(_packet(tx, params, data))
            _warn_left_out(left)
            return
        fh.write(b"\0" * _HEADER.size)
        fh.write(_REGISTRY_TEXT)
        data_off = fh.tell()
        offsets = array("L")
        t_first = t_last = 0.0
        pos = data_off
        rec_head = struct.Struct("<HdBBBBBH")
        for b, (tx, params, data) in _encodable(enc, beams, left):
            length = _V4REC_HEAD + len(data)
            if length > 0xFFFF:
                raise InputError(f"seanet.write: {len(data)} data bytes do not fit a V4LOG record")
            t = unix_to_ole(b.time)
            if t != 0.0:
                if t_first == 0.0:
                    t_first = t
                t_last = t
            if pos > 0xFFFFFFFF:
                raise InputError("seanet.write: V4LOG files are limited to 4 GiB")
            offsets.append(pos)
            fh.write(rec_head.pack(length, t, tx, 255, MT_HEAD_DATA, 0x80, tx, 31 + len(data)))
            fh.write(params)
            fh.write(data)
            pos += length
        _warn_left_out(left)
        end = pos
        idx = np.asarray(offsets, dtype="<u4").tobytes()
        fh.write(idx)
        check = end + len(idx)
        magic = b"SeaNetV4 Log File V1".ljust(31) + b"\x1a"
        fh.seek(0)
        fh.write(_HEADER.pack(magic, 16, _HEADER.size, data_off, len(offsets), end, end, end, check,
                              t_first, t_last))


register(Format(
    name="seanet",
    description="Tritech SeaNet MSIS (SeaKing/Micron/MiniKing): V4LOG logs and raw mtHeadData "
                "packet streams",
    extensions=(".v4log", ".seanet"),
    read=read,
    write=write,
    sniff=sniff,
))
