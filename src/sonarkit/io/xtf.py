"""Triton eXtended Triton Format (XTF) side-scan recordings: port and starboard pings with their
navigation, attitude and range.

The record layouts are pyxtf's (:mod:`pyxtf.xtf_ctypes`: ``XTFFileHeader``, ``XTFChanInfo``,
``XTFPacketStart``, ``XTFPingHeader``, ``XTFPingChanHeader``): they are turned into NumPy
structured dtypes at import, so every field name, offset and type is exactly pyxtf's. The walk
through the file is our own, for two reasons:

* **trust**: pyxtf reads what a packet's header says it holds (``NumBytesThisRecord`` up to
  4 GB, ``NumSamples`` up to 4 G samples) and loads a pickled ``.pyxtf_idx`` file when one lies
  beside the recording. Here nothing a header says drives an allocation or a read before it is
  checked against the bytes the file really has: a packet must fit in the file, its channel
  headers and samples in the packet (``NumSamples x bytes per sample <= bytes left``), sample
  types must be known, and no side file is ever read;
* **speed**: the file is memory-mapped, packets are framed by their 14-byte start, and the ping
  headers and samples of all pings are decoded in one vectorised step, several times faster than
  pyxtf's per-packet ``ctypes`` copies (``bench_waterfall`` in :mod:`sonarkit.sidescan.waterfall`
  measures both).

Failures
--------
An empty, short, random or non-XTF file raises :class:`~sonarkit.core.FormatError` (an
:class:`~sonarkit.core.InputError`) naming the file in one line. A truncated file, or one with a
corrupt region (a packet whose start or sizes do not check out: the reader resynchronises on the
next packet start ``0xFACE`` that checks out), returns the readable pings and gives one
:class:`~sonarkit.core.TruncatedDataWarning` (:func:`~sonarkit.io.base.warn_truncated`) naming the
byte offset of the first problem and how many pings were returned. No ping at all is an
:class:`InputError`.

Conventions of :class:`SidescanPings`
-------------------------------------
* samples are returned as the file stores them (native dtype: ``uint16`` in the sample) but in
  one order for both sides: **sample 0 is nearest the sonar**. XTF stores the port channel from
  far range to nadir (pyxtf's ``concatenate_channel`` aligns port pings on their *last* sample,
  and in the sample file the transmit pulse and the water column sit at the end of every port
  ping), so the port samples are reversed unless ``port_far_first=False``;
  :attr:`SidescanPings.port_far_first` records what was done, for mapping a file sample index
  (such as a ``.hits`` entry) back.
* sample ``k`` of a ping spans slant ranges ``range_start + [k, k+1] * dr`` with
  ``dr = (slant_range - range_start) / n_samples``; ``slant_range_m`` is the channel header's
  ``SlantRange`` (else ``SoundVelocity x (TimeDelay + TimeDuration)``), ``range_start_m`` is
  ``SoundVelocity x TimeDelay``. XTF's ``SoundVelocity`` is half the speed of sound (750 m/s for
  1500: range = SoundVelocity x two-way time) and is kept as stored.
* a field that cannot be right is NaN: a zero or negative altitude, a position (0, 0) (an empty
  navigation record, as the sample's first ping has), a latitude beyond 90 degrees, a heading
  outside [-360, 720] (others are wrapped to [0, 360)), a speed below zero or above 100 m/s, a
  time that is not a calendar date. Pings keep the file's order (pyxtf sorts by time and puts
  the last ping first).
"""

from __future__ import annotations

import ctypes
import math
from array import array
import mmap
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..core.errors import FormatError, InputError
from .base import warn_truncated

__all__ = ["SidescanPings", "read_xtf", "sniff", "XTF_FILE_FORMAT", "MAGIC", "SONAR"]

#: first byte of every XTF file
XTF_FILE_FORMAT = 0x7B
#: the first two bytes of every packet (little-endian 0xFACE)
MAGIC = 0xFACE
_MAGIC_BYTES = b"\xce\xfa"
#: packet type of sonar pings (side-scan and sub-bottom)
SONAR = 0
#: XTFChanInfo.TypeOfChannel
CHANNEL_PORT, CHANNEL_STBD = 1, 2
#: XTFFileHeader.NavUnits
NAV_METRES, NAV_DEGREES = 0, 3

# sample types: XTFChanInfo.SampleFormat (X41) first, else BytesPerSample (as pyxtf decides)
_SAMPLE_FORMAT = {2: np.dtype("<u4"), 3: np.dtype("<u2"), 5: np.dtype("<f4"), 8: np.dtype("u1")}
_BYTES_PER_SAMPLE = {1: np.dtype("u1"), 2: np.dtype("<u2"), 4: np.dtype("<u4")}
_MAX_CHANNELS = 6 * 8              # channel infos the header can describe (eight 1024-byte blocks)
_RESYNC_SLACK = 1024               # after a corrupt region, a ping's bytes beyond its data (padding)


# --------------------------------------------------------------------------------------------
# pyxtf's ctypes structures as NumPy dtypes

def _dtype_of(ct) -> np.dtype:
    """The little-endian NumPy dtype of a ctypes type (structures, arrays, scalars)."""
    if isinstance(ct, type) and issubclass(ct, ctypes.Structure):
        names, formats, offsets = [], [], []
        for klass in reversed(ct.__mro__):            # inherited fields first (XTFPacketStart ...)
            for fname, ftype, *_ in klass.__dict__.get("_fields_", ()):
                names.append(fname)
                formats.append(_dtype_of(ftype))
                offsets.append(getattr(ct, fname).offset)
        return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                         "itemsize": ctypes.sizeof(ct)})
    if isinstance(ct, type) and issubclass(ct, ctypes.Array):
        if ct._type_ is ctypes.c_char:
            return np.dtype(f"S{ct._length_}")
        return np.dtype((_dtype_of(ct._type_), (ct._length_,)))
    return np.dtype(ct).newbyteorder("<")


def _layouts():
    import pyxtf

    d = {n: _dtype_of(getattr(pyxtf, n)) for n in
         ("XTFFileHeader", "XTFChanInfo", "XTFPacketStart", "XTFPingHeader", "XTFPingChanHeader")}
    assert d["XTFFileHeader"].itemsize == 1024 and d["XTFChanInfo"].itemsize == 128
    assert d["XTFPingHeader"].itemsize == 256 and d["XTFPingChanHeader"].itemsize == 64
    assert d["XTFPacketStart"].itemsize == 14
    return d


_DT = _layouts()
_FILE_HEADER = _DT["XTFFileHeader"]
_CHAN_INFO = _DT["XTFChanInfo"]
_PING = _DT["XTFPingHeader"]
_CHAN = _DT["XTFPingChanHeader"]
_PING_SIZE = _PING.itemsize                       # 256
_CHAN_SIZE = _CHAN.itemsize                       # 64
_START = struct.Struct("<HBBH4xI")                # magic, type, subchannel, channels, (reserved), bytes
_CHAN_NUMBER_OFF = _CHAN.fields["ChannelNumber"][1]
_CHAN_NSAMP_OFF = _CHAN.fields["NumSamples"][1]
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")


def sniff(head: bytes) -> bool:
    """Does a file starting with ``head`` look like XTF (format byte 0x7B, a sane channel count,
    and a packet start at byte 1024 when the head reaches it)?"""
    if len(head) < 1024 or head[0] != XTF_FILE_FORMAT:
        return False
    hdr = np.frombuffer(head, _FILE_HEADER, count=1)[0]
    n = _channel_count(hdr)
    if not 0 < n <= _MAX_CHANNELS:
        return False
    return len(head) < 1024 + 2 or any(head[o:o + 2] == _MAGIC_BYTES
                                       for o in range(1024, min(len(head), 1024 * 8), 1024))


# --------------------------------------------------------------------------------------------
# the result


@dataclass
class SidescanPings:
    """The side-scan pings of one XTF file (``P`` pings), both channels sample 0 nearest the sonar.

    ``port`` (P x Np) and ``starboard`` (P x Ns) hold the samples in the file's dtype; a ping with
    fewer samples than the longest is padded with zeros (``n_port`` / ``n_starboard`` say how many
    are real). Angles in degrees (as the file stores them; convert with
    :func:`numpy.deg2rad` for sonarkit's radian functions), lengths in metres, times in POSIX
    seconds. ``x`` / ``y`` are longitude / latitude (``nav_units == "degrees"``) or easting /
    northing (``"metres"``) of the sensor.
    """

    port: np.ndarray
    starboard: np.ndarray
    n_port: np.ndarray
    n_starboard: np.ndarray
    slant_range_m: np.ndarray             # (P,) port channel's range of the end of its last sample
    slant_range_starboard_m: np.ndarray   # (P,) the starboard channel's (usually the same)
    range_start_m: np.ndarray             # (P,) range of the start of sample 0 (TimeDelay)
    time_s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    nav_units: str
    heading_deg: np.ndarray
    altitude_m: np.ndarray
    speed_mps: np.ndarray
    pitch_deg: np.ndarray
    roll_deg: np.ndarray
    depth_m: np.ndarray
    sound_velocity: np.ndarray            # (P,) as XTF stores it: half the speed of sound, m/s
    frequency_khz: float
    ping_number: np.ndarray               # (P,) the file's PingNumber
    file_ping_index: np.ndarray           # (P,) index of the ping among the file's side-scan pings
    offsets: np.ndarray                   # (P,) byte offset of each ping's packet
    source: Path
    port_far_first: bool                  # the file's port samples run far -> near (reversed here)
    channels: tuple[int, int]             # (port, starboard) channel numbers of the file
    sonar_name: str = ""
    n_file_pings: int = 0                 # side-scan pings in the whole file
    metadata: dict = field(default_factory=dict)

    @property
    def n_pings(self) -> int:
        return int(self.port.shape[0])

    def __len__(self) -> int:
        return self.n_pings

    @property
    def lat(self) -> Optional[np.ndarray]:
        """Latitude in degrees, or None when the file's navigation is not in degrees."""
        return self.y if self.nav_units == "degrees" else None

    @property
    def lon(self) -> Optional[np.ndarray]:
        """Longitude in degrees, or None when the file's navigation is not in degrees."""
        return self.x if self.nav_units == "degrees" else None

    def sample_spacing_m(self, side: str = "port") -> np.ndarray:
        """Slant-range length of one sample, per ping (NaN where the range is unknown)."""
        if side == "port":
            r, n = self.slant_range_m, self.n_port
        else:
            r, n = self.slant_range_starboard_m, self.n_starboard
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, (r - self.range_start_m) / np.maximum(n, 1), np.nan)


# --------------------------------------------------------------------------------------------
# reading


def _channel_count(hdr) -> int:
    return int(hdr["NumberOfSonarChannels"]) + int(hdr["NumberOfBathymetryChannels"]) + \
        int(hdr["NumberOfSnippetChannels"]) + int(hdr["NumberOfForwardLookArrays"]) + \
        int(hdr["NumberOfEchoStrengthChannels"]) + int(hdr["NumberOfInterferometryChannels"])


def _open_map(path: Path):
    """(file object, mmap or bytes, size) of a regular file, with one-line errors."""
    from .base import regular_file

    st = regular_file(path, "an XTF file", "an XTF file is read memory-mapped")
    if st.st_size == 0:
        raise FormatError(f"{path}: not an XTF file (file is empty)")
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError) as exc:
        fh.close()
        raise InputError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    return fh, mm, len(mm)


def _header(path: Path, mm, size: int):
    """The file header, its channel infos and the offset of the first packet."""
    if size < 1024:
        raise FormatError(f"{path}: not an XTF file ({size} bytes, shorter than the 1024-byte file header)")
    if mm[0] != XTF_FILE_FORMAT:
        raise FormatError(f"{path}: not an XTF file (first byte 0x{mm[0]:02X}, XTF files start with 0x7B)")
    hdr = np.frombuffer(mm, _FILE_HEADER, count=1, offset=0)[0].copy()
    n_chan = _channel_count(hdr)
    if not 0 < n_chan <= _MAX_CHANNELS:
        raise FormatError(f"{path}: not a readable XTF file (its header declares {n_chan} channels)")
    # more than 6 channels: further 128-byte channel infos follow in 1024-byte blocks (8 a block)
    extra_blocks = max(0, math.ceil((n_chan - 6) / 8))
    first = 1024 * (1 + extra_blocks)
    if first > size:
        raise FormatError(f"{path}: not an XTF file (file ends inside its {first}-byte header)")
    infos = list(hdr["ChanInfo"])
    for b in range(extra_blocks):
        infos.extend(np.frombuffer(mm, _CHAN_INFO, count=8, offset=1024 * (1 + b)).copy())
    infos = infos[:max(n_chan, 6)]
    return hdr, infos, first, n_chan


def _sample_dtype(path: Path, info, ch: int) -> np.dtype:
    fmt, bps = int(info["SampleFormat"]), int(info["BytesPerSample"])
    dt = _SAMPLE_FORMAT.get(fmt)
    if dt is None:
        dt = _BYTES_PER_SAMPLE.get(bps)
        if dt is None:
            raise FormatError(f"{path}: channel {ch} has {bps} bytes per sample and sample format {fmt}, "
                              f"neither of which XTF defines")
    elif bps not in (0, dt.itemsize):
        raise FormatError(f"{path}: channel {ch} declares sample format {fmt} ({dt.itemsize} bytes) but "
                          f"{bps} bytes per sample")
    return dt


_START_DT = np.dtype({"names": ["magic", "type", "nch", "nbytes"], "formats": ["<u2", "u1", "<u2", "<u4"],
                      "offsets": [0, 2, 4, 10], "itemsize": 14})
_RUN_CHUNK = 64


@dataclass
class _Frames:
    """Every packet the framing pass accepted, and the problems it met."""
    offsets: np.ndarray
    types: np.ndarray
    nch: np.ndarray
    nbytes: np.ndarray
    problems: list                       # [(offset, what)], in file order


@dataclass
class _Channels:
    """Where the port and starboard channels of each sonar packet are (-1: not found)."""
    ok: np.ndarray                       # the packet's channel headers and samples fit in it
    hdr_p: np.ndarray
    dat_p: np.ndarray
    n_p: np.ndarray
    hdr_s: np.ndarray
    dat_s: np.ndarray
    n_s: np.ndarray
    used: np.ndarray                     # bytes of headers and samples


def _u16(buf: np.ndarray, off: np.ndarray) -> np.ndarray:
    return buf[off].astype(np.int64) | (buf[off + 1].astype(np.int64) << 8)


def _u32(buf: np.ndarray, off: np.ndarray) -> np.ndarray:
    return _u16(buf, off) | (_u16(buf, off + 2) << 16)


class _Decoder:
    """The sizes of the channels of sonar packets, checked against each packet's length before
    anything is read or allocated; vectorised over packets (one step per channel position)."""

    def __init__(self, infos, chans, dtypes, legacy_n):
        self.chans = chans
        n = len(infos)
        self.n_infos = n
        # bytes per sample of every channel number the header describes (0: unknown)
        self.isz = np.zeros(n, dtype=np.int64)
        for k in range(n):
            if k in dtypes:
                self.isz[k] = dtypes[k].itemsize
            else:
                self.isz[k] = int(infos[k]["BytesPerSample"]) if int(infos[k]["BytesPerSample"]) in _BYTES_PER_SAMPLE else 0
        self.legacy = np.zeros(n, dtype=np.int64)
        for k, v in legacy_n.items():
            self.legacy[k] = v

    def __call__(self, buf: np.ndarray, S: np.ndarray, nch: np.ndarray, nb: np.ndarray) -> _Channels:
        P = len(S)
        end = S + nb
        ok = (nb >= _PING_SIZE) & (nch <= self.n_infos)
        cur = S + _PING_SIZE
        neg = lambda: np.full(P, -1, dtype=np.int64)
        hp, dp, np_, hs, ds, ns_ = neg(), neg(), neg(), neg(), neg(), neg()
        cp, cs = self.chans
        for c in range(int(nch.max()) if P else 0):
            act = np.flatnonzero(ok & (c < nch))
            if len(act) == 0:
                break
            hc = cur[act]
            fits = hc + _CHAN_SIZE <= end[act]
            ok[act[~fits]] = False
            act, hc = act[fits], hc[fits]
            cnum = _u16(buf, hc + _CHAN_NUMBER_OFF)
            ns = _u32(buf, hc + _CHAN_NSAMP_OFF)
            known = cnum < self.n_infos
            cn = np.where(known, cnum, 0)
            # the channel these samples belong to: its ChannelNumber when that is our port or
            # starboard channel and the packet has not had it yet; a number the header does not
            # describe, or one repeated (writers that number every channel 0), takes XTF's order
            # at the first two positions (0 port, 1 starboard); another known channel (a
            # sub-bottom one) is stepped over
            had_p, had_s = hp[act] >= 0, hs[act] >= 0
            is_p = known & (cn == cp) & ~had_p
            is_s = known & (cn == cs) & ~had_s & ~is_p
            if c < 2:
                dup = known & (((cn == cp) & had_p) | ((cn == cs) & had_s))
                free = ~had_p if c == 0 else ~had_s
                fallback = (~known | dup) & free & ~is_p & ~is_s
                if c == 0:
                    is_p |= fallback
                else:
                    is_s |= fallback
            key = np.where(is_p, cp, np.where(is_s, cs, np.where(known, cn, -1)))
            isz = np.where(key >= 0, self.isz[np.maximum(key, 0)], 0)
            ns = np.where((ns == 0) & (key >= 0), self.legacy[np.maximum(key, 0)], ns)
            data = hc + _CHAN_SIZE
            stop = data + ns * isz
            # NumSamples x bytes <= bytes left; a port / starboard channel without samples
            # (no count, and none in the header either) is a damaged ping
            good = (isz > 0) & (stop <= end[act]) & ~((is_p | is_s) & (ns == 0))
            ok[act[~good]] = False
            for sel, H, D, N in ((is_p & good, hp, dp, np_), (is_s & good, hs, ds, ns_)):
                idx = act[sel]
                H[idx], D[idx], N[idx] = hc[sel], data[sel], ns[sel]
            cur[act[good]] = stop[good]
        return _Channels(ok, hp, dp, np_, hs, ds, ns_, cur - S)


def _frame(mm, size: int, first: int, check_sonar) -> _Frames:
    """Frame the packets from ``first``: each must start with 0xFACE and fit in the file.

    Runs of packets of one length (a side-scan file is mostly that) are checked vectorised,
    in growing chunks. A packet that does not check out starts a search for the next 0xFACE; the
    first packet found after it must also pass ``check_sonar`` (when it is a sonar ping) and hold
    no more than a little padding, so that a 0xFACE inside sample data is not taken for a packet.
    """
    offs, types, nchs, nbs = (array("q") for _ in range(4))      # 8 bytes a packet, however many
    problems = []
    p = first
    strict = False
    prev_len = -1
    cut = None              # a packet running past the end: truncation, unless a packet follows it
    while p < size:
        if p + _START.size > size:
            if not strict:
                problems.append((p, "file ends inside a packet header"))
            break
        magic, ptype, _sub, nch, nb = _START.unpack_from(mm, p)
        ok = magic == MAGIC and nb >= _START.size
        overrun = ok and p + nb > size
        if overrun:
            ok = False
        if ok and strict:
            if ptype == SONAR:
                ok = check_sonar(p, nch, nb)
            else:
                ok = nb <= 1 << 24
        if not ok:
            if not strict:
                if overrun:
                    cut = len(problems)
                    problems.append((p, f"file ends inside a packet ({nb} bytes declared, {size - p} left)"))
                else:
                    problems.append((p, "corrupt packet"))
            nxt = mm.find(_MAGIC_BYTES, p + 1)
            if nxt < 0:
                break
            p, strict, prev_len = nxt, True, -1
            continue
        if cut is not None:         # a good packet after the overrun: that size was corrupt
            q, _what = problems[cut]
            problems[cut] = (q, "corrupt packet (its size runs past the end of the file)")
            cut = None
        strict = False
        offs.append(p)
        types.append(ptype)
        nchs.append(nch)
        nbs.append(nb)
        L = nb
        p += L
        if L != prev_len:
            prev_len = L
            continue
        # a run of packets of this length: check them in chunks, vectorised
        chunk = _RUN_CHUNK
        while p + L <= size:
            k = min(chunk, (size - p) // L)
            v = np.ndarray((k,), dtype=_START_DT, buffer=mm, offset=p, strides=(L,))
            good = (v["magic"] == MAGIC) & (v["nbytes"] == L)
            n_good = int(np.argmin(good)) if not good.all() else k
            if n_good:
                offs.frombytes((p + L * np.arange(n_good, dtype=np.int64)).tobytes())
                types.frombytes(v["type"][:n_good].astype(np.int64).tobytes())
                nchs.frombytes(v["nch"][:n_good].astype(np.int64).tobytes())
                nbs.frombytes(np.full(n_good, L, dtype=np.int64).tobytes())
            del v
            p += n_good * L
            if n_good < k:
                break
            chunk *= 2
    cat = lambda a: np.frombuffer(a, dtype=np.int64).copy() if len(a) else np.zeros(0, dtype=np.int64)
    return _Frames(cat(offs), cat(types), cat(nchs), cat(nbs), problems)


def _gather(mm, offsets: Sequence[int], nbytes: int) -> bytes:
    """The ``nbytes`` bytes at each offset, concatenated (all checked to lie in the file)."""
    return b"".join([mm[o:o + nbytes] for o in offsets])


def _records(mm, offsets: np.ndarray, dt: np.dtype) -> np.ndarray:
    """One record of ``dt`` at each offset (a strided copy when the offsets are evenly spaced)."""
    P = len(offsets)
    if P == 0:
        return np.zeros(0, dtype=dt)
    step = int(offsets[1] - offsets[0]) if P > 1 else dt.itemsize
    if step >= dt.itemsize and (P == 1 or np.all(np.diff(offsets) == step)):
        v = np.ndarray((P,), dtype=dt, buffer=mm, offset=int(offsets[0]), strides=(step,))
        out = v.copy()
        del v
        return out
    return np.frombuffer(_gather(mm, offsets.tolist(), dt.itemsize), dtype=dt).copy()


def _samples(mm, data_off: np.ndarray, ns: np.ndarray, dt: np.dtype, reverse: bool) -> np.ndarray:
    """The (P, max n) samples of one channel, zero-padded, reversed along the ping if asked."""
    P = len(data_off)
    n_max = int(ns.max()) if P else 0
    native = dt.newbyteorder("=")
    if P and int(ns.min()) == n_max:
        step = int(data_off[1] - data_off[0]) if P > 1 else n_max * dt.itemsize
        if step >= n_max * dt.itemsize and (P == 1 or np.all(np.diff(data_off) == step)):
            v = np.ndarray((P, n_max), dtype=dt, buffer=mm, offset=int(data_off[0]),
                           strides=(step, dt.itemsize))
            out = np.array(v[:, ::-1] if reverse else v, dtype=native, order="C")
            del v
            return out
        raw = _gather(mm, data_off.tolist(), n_max * dt.itemsize)
        arr = np.frombuffer(raw, dtype=dt).reshape(P, n_max)
        return np.array(arr[:, ::-1] if reverse else arr, dtype=native, order="C")
    out = np.zeros((P, n_max), dtype=native)
    for i, (o, n) in enumerate(zip(data_off.tolist(), ns.tolist())):
        row = np.frombuffer(mm[o:o + n * dt.itemsize], dtype=dt)
        out[i, :n] = row[::-1] if reverse else row
    return out


def _times(h) -> np.ndarray:
    """POSIX seconds of the ping headers' calendar fields (NaN when they are not a date)."""
    Y = h["Year"].astype(np.int64)
    M = h["Month"].astype(np.int64)
    D = h["Day"].astype(np.int64)
    hh = h["Hour"].astype(np.int64)
    mi = h["Minute"].astype(np.int64)
    ss = h["Second"].astype(np.int64)
    hs = h["HSeconds"].astype(np.int64)
    ok = (Y >= 1970) & (Y <= 2200) & (M >= 1) & (M <= 12) & (D >= 1) & (hh < 24) & (mi < 60) & \
        (ss <= 60) & (hs < 100)
    Yc = np.where(ok, Y, 1970)
    Mc = np.where(ok, M, 1)
    months = (Yc - 1970) * 12 + (Mc - 1)
    start = months.astype("datetime64[M]").astype("datetime64[D]").astype(np.int64)
    nxt = (months + 1).astype("datetime64[M]").astype("datetime64[D]").astype(np.int64)
    ok &= D <= nxt - start
    days = start + D - 1
    t = days * 86400.0 + hh * 3600.0 + mi * 60.0 + ss + hs / 100.0
    return np.where(ok, t, np.nan)


def _clean(a, lo: float, hi: float, zero_missing: bool = False) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    bad = ~np.isfinite(a) | (a < lo) | (a > hi)
    if zero_missing:
        bad |= a <= 0
    return np.where(bad, np.nan, a)


def _choose_channels(path, infos, n_sonar: int, channels) -> tuple[int, int]:
    if channels is not None:
        cp, cs = (int(c) for c in channels)
        for c in (cp, cs):
            if not 0 <= c < len(infos):
                raise InputError(f"{path}: no channel {c} (the file describes {len(infos)})")
        return cp, cs
    types = [int(i["TypeOfChannel"]) for i in infos]
    # pyxtf's sonar channels: the port / starboard infos among the first NumberOfSonarChannels
    sonar = [k for k, t in enumerate(types) if t in (CHANNEL_PORT, CHANNEL_STBD)][:max(n_sonar, 0)]
    ports = [k for k in sonar if types[k] == CHANNEL_PORT]
    stbds = [k for k in sonar if types[k] == CHANNEL_STBD]
    if ports and stbds:
        return ports[0], stbds[0]
    if n_sonar >= 2:                  # channel types not filled in: XTF's order, 0 port, 1 starboard
        return 0, 1
    raise FormatError(f"{path}: no side-scan port and starboard channels in the XTF header "
                      f"({n_sonar} sonar channels)")


def read_xtf(path, pings: Optional[slice] = None, channels: Optional[Sequence[int]] = None,
             port_far_first: bool = True) -> SidescanPings:
    """Read the side-scan pings of an XTF file.

    ``pings`` selects pings by their index among the file's side-scan pings (a slice; the whole
    file is framed either way, only the selected pings are decoded). ``channels`` gives the
    (port, starboard) channel numbers (default: the first port and starboard channels of the
    header). ``port_far_first`` says the file stores port samples far to near (XTF's order),
    so they are reversed to put sample 0 at the sonar; give False for a writer that does not.

    Raises :class:`~sonarkit.core.InputError` (one line, naming the file) for anything that is
    not a readable XTF side-scan file; warns once (``TruncatedDataWarning``) and returns the
    readable pings for a truncated or partly corrupt one. See the module docstring.
    """
    path = Path(path)
    fh, mm, size = _open_map(path)
    try:
        return _read(path, mm, size, pings, channels, port_far_first)
    finally:
        try:
            mm.close()
        except BufferError:           # a view still refers to it: closed when released
            pass
        fh.close()


def _read(path, mm, size, pings, channels, port_far_first) -> SidescanPings:
    hdr, infos, first, n_chan = _header(path, mm, size)
    n_sonar = int(hdr["NumberOfSonarChannels"])
    cp, cs = _choose_channels(path, infos, n_sonar, channels)
    dtypes = {}
    legacy = {}
    for k in range(len(infos)):
        if int(infos[k]["TypeOfChannel"]) in (CHANNEL_PORT, CHANNEL_STBD) or k in (cp, cs):
            try:
                dtypes[k] = _sample_dtype(path, infos[k], k)
            except FormatError:
                if k in (cp, cs):
                    raise
                continue
            legacy[k] = int(infos[k]["Reserved"])      # the sample count of files before NumSamples
    buf = np.frombuffer(mm, dtype=np.uint8)
    decode = _Decoder(infos, (cp, cs), dtypes, legacy)

    def check_sonar(p, nch, nb) -> bool:              # the strict test after a corrupt region
        one = decode(buf, np.array([p]), np.array([nch]), np.array([nb]))
        return bool(one.ok[0]) and nb - int(one.used[0]) <= _RESYNC_SLACK

    frames = _frame(mm, size, first, check_sonar)
    sonar = frames.types == SONAR
    S, nchS, nbS = frames.offsets[sonar], frames.nch[sonar], frames.nbytes[sonar]
    ch = decode(buf, S, nchS, nbS)
    del buf
    problems = list(frames.problems)
    bad = np.flatnonzero(~ch.ok)
    if len(bad):
        problems.append((int(S[bad[0]]), "corrupt side-scan ping"))
    n_problems = len(frames.problems) + len(bad)
    keep = ch.ok & (ch.hdr_p >= 0) & (ch.hdr_s >= 0)
    n_without = int(np.count_nonzero(ch.ok & ~keep))
    idx_all = np.flatnonzero(keep)
    n_all = len(idx_all)
    problem = min(problems) if problems else None
    n_other = int(np.count_nonzero(~sonar))
    if n_all == 0:
        if problem is not None:
            raise FormatError(f"{path}: no readable side-scan ping ({problem[1]} at byte {problem[0]})")
        if len(frames.offsets) == 0:
            raise FormatError(f"{path}: no side-scan pings (no packet after the file header)")
        more = f", {n_other} packets of other types" if n_other else ""
        raise FormatError(f"{path}: no side-scan pings with channels {cp} and {cs}{more}")
    sel = np.arange(n_all)
    if pings is not None:
        sel = sel[pings]
        if len(sel) == 0:
            raise InputError(f"{path}: the ping selection {pings.start}:{pings.stop} holds none of its {n_all} pings")
    j = idx_all[sel]
    pkt = S[j]
    h = _records(mm, pkt, _PING)
    chp = _records(mm, ch.hdr_p[j], _CHAN)
    chs = _records(mm, ch.hdr_s[j], _CHAN)
    npo, nst = ch.n_p[j], ch.n_s[j]
    port = _samples(mm, ch.dat_p[j], npo, dtypes[cp], reverse=port_far_first)
    stbd = _samples(mm, ch.dat_s[j], nst, dtypes[cs], reverse=False)

    sv = _clean(h["SoundVelocity"], 100.0, 1e4)
    sv_c = np.where(np.isfinite(sv), sv, 750.0)
    delay = _clean(chp["TimeDelay"], 0.0, 60.0)
    r0 = np.where(np.isfinite(delay), delay * sv_c, 0.0)

    def slant(ch):
        r = _clean(ch["SlantRange"], 0.0, 1e5, zero_missing=True)
        dur = _clean(ch["TimeDuration"], 0.0, 60.0, zero_missing=True)
        alt = sv_c * (np.nan_to_num(delay) + dur)
        r = np.where(np.isfinite(r), r, alt)
        return np.where(r > r0, r, np.nan)

    units = int(hdr["NavUnits"])
    x = np.asarray(h["SensorXcoordinate"], dtype=float)
    y = np.asarray(h["SensorYcoordinate"], dtype=float)
    empty = (x == 0) & (y == 0)
    if units == NAV_DEGREES:
        nav = "degrees"
        bad = empty | ~(np.abs(y) <= 90) | ~(np.abs(x) <= 360)
    else:
        nav = "metres" if units == NAV_METRES else f"unknown ({units})"
        bad = empty | ~np.isfinite(x) | ~np.isfinite(y) | (np.abs(x) > 1e8) | (np.abs(y) > 1e8)
    x = np.where(bad, np.nan, x)
    y = np.where(bad, np.nan, y)
    heading = _clean(h["SensorHeading"], -360.0, 720.0)
    heading = np.where(np.isfinite(heading), np.mod(heading, 360.0), np.nan)
    heading = np.where(empty & (heading == 0), np.nan, heading)
    freq = float(infos[cp]["Frequency"])
    if not (math.isfinite(freq) and freq > 0):
        f = np.asarray(chp["Frequency"], dtype=float)
        freq = float(np.median(f)) if len(f) and np.median(f) > 0 else math.nan

    if problem is not None:
        off, what = problem
        before = int(np.count_nonzero(S[idx_all] < off))
        if n_problems > 1:
            what += f" (and {n_problems - 1} more problems)"
        if n_all > before:
            what += f"; read past it: {n_all} pings in all"
        warn_truncated(path, off, what, before, unit="pings")

    name = bytes(hdr["SonarName"]).split(b"\0")[0].decode("latin-1", "replace").strip()
    return SidescanPings(
        port=port, starboard=stbd,
        n_port=np.asarray(npo, dtype=np.int64), n_starboard=np.asarray(nst, dtype=np.int64),
        slant_range_m=slant(chp), slant_range_starboard_m=slant(chs), range_start_m=r0,
        time_s=_times(h), x=x, y=y, nav_units=nav, heading_deg=heading,
        altitude_m=_clean(h["SensorPrimaryAltitude"], 0.0, 1.2e4, zero_missing=True),
        speed_mps=_clean(h["SensorSpeed"], 0.0, 100.0),
        pitch_deg=_clean(h["SensorPitch"], -90.0, 90.0), roll_deg=_clean(h["SensorRoll"], -180.0, 180.0),
        depth_m=_clean(h["SensorDepth"], -100.0, 1.2e4),
        sound_velocity=sv, frequency_khz=freq,
        ping_number=np.asarray(h["PingNumber"], dtype=np.int64),
        file_ping_index=sel.astype(np.int64), offsets=np.asarray(pkt, dtype=np.int64),
        source=path, port_far_first=bool(port_far_first), channels=(cp, cs), sonar_name=name,
        n_file_pings=n_all,
        metadata={"recording_program": bytes(hdr["RecordingProgramName"]).split(b"\0")[0].decode("latin-1"),
                  "nav_units_code": units, "channel_count": n_chan,
                  "other_packets": n_other, "sonar_packets_without_channels": n_without},
    )
