"""sonarkit's own open beam format: an uncompressed NumPy ``.npz`` archive.

Any tool that reads ``.npz`` (NumPy, or a zip reader plus the ``.npy`` spec) reads it. Layout,
one array per member, ``N`` beams of at most ``B`` bins:

============================  ============  =================================================
member                        shape, dtype  meaning
============================  ============  =================================================
``format``                    () str        ``"sonarkit-beams"``
``version``                   () int        1
``intensities``               (N, B)        echo values as the instrument gave them (padded)
``n_bins``                    (N,) int32    valid bins of each beam
``range_start``               (N,) float64  range of the start of bin 0, metres
``bin_length``                (N,) float64  metres per bin
``bearings``                  (N,) float64  radians, sonarkit convention (0 ahead, clockwise)
``instrument_bearings_deg``   (N,) float64  the instrument's own bearing, degrees
``times``                     (N,) float64  seconds (NaN: unknown)
``poses``                     (N, 6)        x, y, z, roll, pitch, yaw (NaN row: unknown)
``gains``                     (N,) float64  gain per beam (NaN: unknown)
``settings``                  () str        JSON of :class:`~sonarkit.core.SensorSettings`
``metadata``                  () str        JSON, free-form
============================  ============  =================================================

Members are stored uncompressed, so the reader memory-maps ``intensities`` and yields beams
lazily: a recording larger than memory streams. The writer stores ``intensities`` last, so a
truncated file keeps every small member and its complete rows are still read.

What the reader trusts: nothing before it is checked. Each member's ``.npy`` header (shape,
dtype) is checked against the member's size and the file's size before anything is allocated;
the small members (everything but ``intensities``) are read whole and checked against their zip
CRC; only plain number / string dtypes are accepted (no pickles, no structured dtypes); the
settings JSON is checked field by field. A file without a readable central directory (cut off)
is read from its members' local headers. Only regular files are read (a device or a pipe is
refused: the archive is memory-mapped). Every failure is a one-line
:class:`~sonarkit.core.FormatError` naming the file; a truncated file gives its complete rows and
one :class:`~sonarkit.core.TruncatedDataWarning`. Deflated members (``np.savez_compressed``) are
read too, whole and bounded by deflate's largest ratio; the format itself never compresses.
"""

from __future__ import annotations

import io
import json
import math
import struct
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Optional

import numpy as np

from ..core.errors import FormatError, InputError, TruncatedDataWarning
from ..core.model import Beam, SensorSettings, bin_ranges, settings_dict
from .base import Format, atomic_write, regular_file, register, warn_truncated

MAGIC = "sonarkit-beams"
VERSION = 1

#: members every file has (the others are optional)
REQUIRED = ("format.npy", "intensities.npy", "bearings.npy", "times.npy", "n_bins.npy",
            "range_start.npy", "bin_length.npy")
_OPTIONAL = ("version.npy", "instrument_bearings_deg.npy", "poses.npy", "gains.npy", "settings.npy")
_OURS = frozenset(REQUIRED + _OPTIONAL)
_MAX_NPY_HEADER = 4096             # a longer .npy header means a corrupt member (ours: ~120 bytes)
_HEADER_CHARS = bytes(range(0x20, 0x7F)) + b"\n"   # what a .npy header dict is written in
_MAX_DEFLATE_RATIO = 1032          # the most deflate can compress
_LOCAL = struct.Struct("<4sHHHHHIIIHH")            # zip local file header, 30 bytes
_SIG_LOCAL = b"PK\x03\x04"
_SIG_END = (b"PK\x01\x02", b"PK\x05\x06", b"PK\x06\x06", b"PK\x06\x07")


def sniff(head: bytes) -> bool:
    """A zip archive whose first members are ours (``np.savez`` writes ``format.npy`` first)."""
    return head[:4] == b"PK\x03\x04" and (b"format.npy" in head[:200] or b"intensities.npy" in head)


# --------------------------------------------------------------------------------------------
# the zip container, validated against the file's size before anything is allocated

@dataclass
class _Member:
    name: str
    method: int          # 0 stored, 8 deflated
    start: int           # file offset of the member's bytes (its .npy file)
    csize: int           # stored bytes
    usize: int           # bytes of the .npy file
    crc: int
    avail: int           # stored bytes present in the file (< csize: cut off by the end)


def _zip64_sizes(extra: bytes, usize: int, csize: int) -> tuple[int, int]:
    """Sizes from a local header's zip64 extra field where the 32-bit fields say 0xFFFFFFFF."""
    p = 0
    while p + 4 <= len(extra):
        tag, ln = struct.unpack_from("<HH", extra, p)
        body = extra[p + 4:p + 4 + ln]
        if tag == 0x0001:
            q = 0
            if usize == 0xFFFFFFFF and q + 8 <= len(body):
                usize = struct.unpack_from("<Q", body, q)[0]
                q += 8
            if csize == 0xFFFFFFFF and q + 8 <= len(body):
                csize = struct.unpack_from("<Q", body, q)[0]
            break
        p += 4 + ln
    return usize, csize


def _local_header(fh, size: int, offset: int):
    """(name, method, flags, crc, csize, usize, data start) of the local header at ``offset``,
    or None when there is none (or it is cut off)."""
    if offset < 0 or offset + _LOCAL.size > size:
        return None
    fh.seek(offset)
    raw = fh.read(_LOCAL.size)
    if len(raw) < _LOCAL.size:
        return None
    sig, _ver, flags, method, _t, _d, crc, csize, usize, n_name, n_extra = _LOCAL.unpack(raw)
    if sig != _SIG_LOCAL or offset + _LOCAL.size + n_name + n_extra > size:
        return None
    rest = fh.read(n_name + n_extra)
    name = rest[:n_name].decode("utf-8" if flags & 0x800 else "cp437", errors="replace")
    usize, csize = _zip64_sizes(rest[n_name:], usize, csize)
    return name, method, flags, crc, csize, usize, offset + _LOCAL.size + n_name + n_extra


def _from_central_directory(fh, size: int) -> Optional[dict]:
    """Our members as the central directory lists them (None when it cannot be read)."""
    try:
        zf = zipfile.ZipFile(fh)
        infos = [i for i in zf.infolist() if i.filename in _OURS]
    except Exception:       # any failure of the zip module: fall back to the local headers
        return None
    members = {}
    for info in infos:
        loc = _local_header(fh, size, info.header_offset)
        if loc is None or loc[0] != info.filename:
            return None
        start = loc[6]
        members[info.filename] = _Member(info.filename, info.compress_type, start, info.compress_size,
                                         info.file_size, info.CRC, min(info.compress_size, size - start))
    return members


def _from_local_headers(fh, size: int, names: frozenset = _OURS) -> tuple[dict, Optional[tuple[int, str]]]:
    """Our members (``names``: the beam file's by default; the FLS frame file reuses this) found
    by walking the local headers from the start (a truncated archive has no central directory).
    Returns the members and (offset, what) of the first problem."""
    members: dict = {}
    p = 0
    while True:
        if p >= size:
            return members, (size, "file ends before the zip central directory")
        fh.seek(p)
        sig = fh.read(4)
        if sig in _SIG_END:
            return members, (p, "unreadable zip central directory")
        loc = _local_header(fh, size, p)
        if loc is None:
            if sig == _SIG_LOCAL and size - p < 1 << 16:
                return members, (p, "file ends inside a zip member header")
            return members, (p, "corrupt zip member header")
        name, method, flags, crc, csize, usize, start = loc
        if flags & 0x08 and csize == 0:
            return members, (p, f"zip member {_label(name, names)} without sizes (streamed archive)")
        avail = min(csize, size - start)
        if name in names and name not in members:
            members[name] = _Member(name, method, start, csize, usize, crc, avail)
        if avail < csize:
            return members, (size, f"file ends inside member {_label(name, names)}")
        p = start + csize + (16 if flags & 0x08 else 0)


def truncated_tag(path: Path, magic: str, names: frozenset) -> bool:
    """Whether a cut-short archive (no central directory) of our open formats starts with the
    ``format`` member ``magic`` (found from its local header; ``names`` the format's members)."""
    try:
        with open(path, "rb") as fh:
            members, _ = _from_local_headers(fh, Path(path).stat().st_size, names)
            if "format.npy" not in members:
                return False
            tag = _small_array(Path(path), fh, members["format.npy"], "US")
        return tag.shape == () and str(tag[()]) == magic
    except Exception:
        return False


def _label(name: str, names: frozenset = _OURS) -> str:
    """A member's name for a message: ours as it is, any other (maybe corrupt) one summarised."""
    return name if name in names else "of another name"


def read_npy_header(fh, max_header_size: int = _MAX_NPY_HEADER) -> tuple:
    """``(shape, fortran, dtype)`` of the .npy header at ``fh``'s position, by numpy's parser
    (versions 1 to 3; it raises what its tokenizer meets on a damaged header, ValueError for
    another version)."""
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(fh, max_header_size=max_header_size)
    if version in ((2, 0), (3, 0)):
        return np.lib.format.read_array_header_2_0(fh, max_header_size=max_header_size)
    raise ValueError(f"npy version {version}")


def _npy_header(path: Path, m: _Member, head: bytes):
    """(shape, fortran, dtype, header length) of the .npy bytes ``head`` (the member's start)."""
    # cheap checks first: numpy's parser spends time and memory on a long garbage header
    if len(head) < 10 or head[:6] != b"\x93NUMPY" or head[6] not in (1, 2, 3):
        raise FormatError(f"{path}: corrupt .npy header in member {m.name}")
    hl_bytes = 2 if head[6] == 1 else 4
    hlen = int.from_bytes(head[8:8 + hl_bytes], "little")
    text = head[8 + hl_bytes:8 + hl_bytes + hlen]
    if hlen > _MAX_NPY_HEADER or len(text) < hlen or not text.startswith(b"{") or \
            not text.endswith(b"\n") or text.translate(None, _HEADER_CHARS):
        raise FormatError(f"{path}: corrupt .npy header in member {m.name}")
    bio = io.BytesIO(head)
    try:
        shape, fortran, dtype = read_npy_header(bio)
    except Exception:       # numpy's header parser raises many kinds: all mean a corrupt header
        raise FormatError(f"{path}: corrupt .npy header in member {m.name}") from None
    if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None or \
            dtype.itemsize == 0 or any(d < 0 for d in shape):
        raise FormatError(f"{path}: member {m.name} holds {dtype} {tuple(shape)}, not a plain array")
    return tuple(int(d) for d in shape), bool(fortran), dtype, bio.tell()


def _inflate(path: Path, fh, m: _Member) -> bytes:
    """The .npy bytes of a deflated member, bounded by its declared size and CRC-checked."""
    if m.avail < m.csize:
        raise FormatError(f"{path}: file ends inside compressed member {m.name}")
    if m.usize > _MAX_DEFLATE_RATIO * m.csize + 1024:
        raise FormatError(f"{path}: member {m.name} claims {m.usize} bytes from {m.csize} compressed")
    fh.seek(m.start)
    try:
        out = zlib.decompressobj(-15).decompress(fh.read(m.csize), m.usize)
    except zlib.error:
        raise FormatError(f"{path}: corrupt compressed member {m.name}") from None
    if len(out) != m.usize or zlib.crc32(out) != m.crc:
        raise FormatError(f"{path}: corrupt compressed member {m.name} (size or CRC differs)")
    return out


def _small_array(path: Path, fh, m: _Member, kinds: str) -> np.ndarray:
    """A whole member read into memory (its size is checked against the file's first)."""
    if m.method == zipfile.ZIP_STORED:
        if m.avail < m.csize:
            raise FormatError(f"{path}: truncated at byte {m.start + m.avail} inside member {m.name}; "
                              f"no beam is readable")
        fh.seek(m.start)
        raw = fh.read(m.csize)
        if zlib.crc32(raw) != m.crc:
            raise FormatError(f"{path}: member {m.name} is corrupt (CRC differs)")
    elif m.method == zipfile.ZIP_DEFLATED:
        raw = _inflate(path, fh, m)
    else:
        raise FormatError(f"{path}: member {m.name} uses zip compression method {m.method}")
    shape, fortran, dtype, hl = _npy_header(path, m, raw[:_MAX_NPY_HEADER + 16])
    count = math.prod(shape)
    if dtype.kind not in kinds:
        raise FormatError(f"{path}: member {m.name} has dtype {dtype}, expected kind {kinds!r}")
    if hl + count * dtype.itemsize > len(raw):
        raise FormatError(f"{path}: member {m.name} is shorter than its {shape} {dtype} header says")
    arr = np.frombuffer(raw, dtype=dtype, count=count, offset=hl)
    return arr.reshape(shape, order="F" if fortran else "C").copy()


def stored_rows(path: Path, fh, m: _Member, ndim: int, kinds: str, what: str) -> tuple:
    """The .npy header of the stored (uncompressed) member ``m`` and how many whole slices along
    its first axis lie before the file's end (all of them when it is whole; none of a column-major
    array cut short): ``(shape, fortran, dtype, header_length, header_bytes, rows)``. ``ndim`` and
    ``kinds`` (dtype kinds) are what the member must be, ``what`` names it in the error; the header's
    size is checked against the member's, so no header drives a read past what the file holds.
    Shared by the beam, FLS frame and traces readers."""
    if m.method != zipfile.ZIP_STORED:
        raise FormatError(f"{path}: member {m.name} uses zip compression method {m.method}")
    fh.seek(m.start)
    head = fh.read(min(m.avail, _MAX_NPY_HEADER + 16))
    shape, fortran, dtype, hl = _npy_header(path, m, head)
    if len(shape) != ndim or dtype.kind not in kinds:
        raise FormatError(f"{path}: {what} are {dtype} {shape}, not a {ndim}-D number array")
    row = math.prod(shape[1:]) * dtype.itemsize
    need = shape[0] * row
    if hl + need > m.csize:
        raise FormatError(f"{path}: member {m.name} is shorter than its {shape} {dtype} header says")
    have = max(m.avail - hl, 0)
    if have >= need:
        rows = shape[0]
    elif fortran:
        rows = 0                                   # column-major: no whole row before the end
    else:
        rows = have // row if row else shape[0]
    return shape, fortran, dtype, hl, head, rows


def cut_rows(path: Path, fh, m: _Member, ndim: int, kinds: str, what: str, cut_message: str) -> tuple:
    """:func:`stored_rows` of a member of a cut-short archive: a header the file's end cuts off
    is ``cut_message`` (a one-line :class:`FormatError`), any other fault the header's own."""
    try:
        return stored_rows(path, fh, m, ndim, kinds, what)
    except FormatError:
        if m.avail >= min(m.csize, 4096):
            raise
        raise FormatError(cut_message) from None


def read_rows(fh, m: _Member, header_length: int, rows: int, shape: tuple, dtype) -> np.ndarray:
    """The first ``rows`` whole slices along the first axis of the stored, row-major member ``m``
    (its header ``header_length`` bytes long), read into a new writable array; none when a slice
    holds no bytes."""
    row = math.prod(shape[1:]) * dtype.itemsize
    rows = rows if row else 0
    buf = bytearray(rows * row)
    fh.seek(m.start + header_length)
    fh.readinto(buf)
    return np.frombuffer(buf, dtype=dtype).reshape((rows,) + tuple(shape[1:]))


def _intensities(path: Path, fh, m: _Member, size: int):
    """The intensities member: memory-mapped when stored (rows cut off by the end of the file
    are left out), read whole when compressed. Returns (array, complete rows, full rows)."""
    if m.method == zipfile.ZIP_DEFLATED:
        arr = _small_array(path, fh, m, "biuf")
        if arr.ndim != 2:
            raise FormatError(f"{path}: sonarkit .npz intensities are not 2-D")
        return arr, arr.shape[0], arr.shape[0], None                       # (inflating checked its CRC)
    shape, fortran, dtype, hl, head, rows = stored_rows(path, fh, m, 2, "biuf", "sonarkit .npz intensities")
    n, nb = shape
    need = n * nb * dtype.itemsize
    row = nb * dtype.itemsize
    if rows == 0 or row == 0:
        return np.zeros((rows, nb), dtype=dtype), rows, n, None
    mm = np.memmap(path, dtype=dtype, mode="r", offset=m.start + hl,
                   shape=(rows, nb) if rows < n else (n, nb), order="F" if fortran else "C")
    # the member's CRC, checked as its rows are read (a whole, C-ordered member only: a truncated
    # one has no CRC to hold to, a column-major one is not read row by row)
    crc = (zlib.crc32(head[:hl]), m.crc, m.start) if rows == n and not fortran and hl + need == m.csize else None
    return mm, rows, n, crc


_SETTINGS_NUMBERS = ("range_m", "gain", "step_deg", "frequency_hz", "beam_width_deg")
_SETTINGS_REQUIRED_NUMBERS = ("sound_speed", "db_per_count", "db_offset", "max_value")


def _settings(path: Path, text: str) -> SensorSettings:
    """The SensorSettings of the ``settings`` member's JSON, checked field by field."""
    try:
        d = json.loads(text)
    except (ValueError, RecursionError):
        raise FormatError(f"{path}: sonarkit .npz settings are not valid JSON") from None
    if not isinstance(d, dict):
        raise FormatError(f"{path}: sonarkit .npz settings are not a JSON object")
    extra = d.pop("extra", None) or {}
    kw = {k: v for k, v in d.items() if k in SensorSettings.__dataclass_fields__}

    def num(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    bad = [k for k in _SETTINGS_NUMBERS if kw.get(k) is not None and not num(kw[k])]
    bad += [k for k in _SETTINGS_REQUIRED_NUMBERS if k in kw and not (num(kw[k]) and math.isfinite(kw[k]))]
    if "n_bins" in kw and kw["n_bins"] is not None and not (isinstance(kw["n_bins"], int)
                                                          and not isinstance(kw["n_bins"], bool)):
        bad.append("n_bins")
    if "instrument" in kw and not isinstance(kw["instrument"], str):
        bad.append("instrument")
    if not isinstance(extra, dict):
        bad.append("extra")
    if bad:
        raise FormatError(f"{path}: sonarkit .npz settings field {bad[0]} has a wrong type")
    return SensorSettings(**kw, extra=extra)


# --------------------------------------------------------------------------------------------
# reading

def read(path, **_ignored) -> Iterator[Beam]:
    """The beams of a sonarkit ``.npz`` file, lazily (``intensities`` is memory-mapped).

    The file is checked when ``read`` is called: every member's header is checked against the
    file's size before anything is allocated, the small members against their CRC, and a wrong
    or inconsistent file raises :class:`~sonarkit.core.FormatError` naming it at once; the
    intensities' CRC is checked as their rows are read (a mismatch: every beam returned, then one
    :class:`~sonarkit.core.TruncatedDataWarning`). A
    truncated file (no central directory) is read from its members' local headers: the complete
    rows of ``intensities`` are returned and one :class:`~sonarkit.core.TruncatedDataWarning`
    names the byte offset. Only regular files are read (the archive is memory-mapped).
    """
    return _beams(*_open(Path(path)))


def _open(path: Path):
    st = regular_file(path, "a recording", "a sonarkit .npz archive is memory-mapped: give a file, not a device "
                                          "or a pipe")
    size = st.st_size
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    with fh:
        problem = None
        members = _from_central_directory(fh, size)
        if members is None:
            members, problem = _from_local_headers(fh, size)
            if not members:
                raise FormatError(f"{path}: not a sonarkit .npz beam file (not a readable zip archive)")
        missing = [n for n in REQUIRED if n not in members]
        if missing:
            if problem is not None:
                raise FormatError(f"{path}: {problem[1]} at byte {problem[0]}, before its member "
                                  f"{missing[0]}; no beam is readable")
            raise FormatError(f"{path}: not a sonarkit .npz beam file (lacks {missing[0]})")

        def small(name, kinds="biuf"):
            return _small_array(path, fh, members[name], kinds) if name in members else None

        tag = small("format.npy", "US")
        if tag.shape != () or str(tag[()]) != MAGIC:
            raise FormatError(f"{path}: not a sonarkit .npz beam file (format tag differs)")
        version = small("version.npy", "iu")
        if version is not None and (version.shape != () or int(version) != VERSION):
            raise FormatError(f"{path}: sonarkit .npz version {version.tolist()} is not supported "
                              f"(this sonarkit reads version {VERSION})")
        bearings = small("bearings.npy")
        times = small("times.npy")
        n_bins = small("n_bins.npy", "iu")
        r0 = small("range_start.npy")
        dr = small("bin_length.npy")
        ib = small("instrument_bearings_deg.npy")
        poses = small("poses.npy")
        gains = small("gains.npy")
        stext = small("settings.npy", "US")
        if stext is not None and stext.shape != ():
            raise FormatError(f"{path}: sonarkit .npz settings member is not one string")
        base_settings = _settings(path, str(stext[()])) if stext is not None else SensorSettings()
        intens, rows, n_rows, crc = _intensities(path, fh, members["intensities.npy"], size)
    if rows < n_rows and problem is None:
        problem = (size, "file ends inside member intensities.npy")
    n = len(bearings) if bearings.ndim == 1 else -1
    if ib is None and n >= 0:
        ib = np.rad2deg(bearings)
    if n < 0 or any(a.ndim != 1 or len(a) != n for a in (times, n_bins, r0, dr, ib)) or n_rows != n or \
            (poses is not None and poses.shape != (n, 6)) or \
            (gains is not None and (gains.ndim != 1 or len(gains) != n)):
        raise FormatError(f"{path}: sonarkit .npz arrays disagree in length")
    if n and (n_bins.min() < 1 or n_bins.max() > intens.shape[1]):
        raise FormatError(f"{path}: sonarkit .npz n_bins does not fit the stored intensities")
    if n and not (np.isfinite(r0).all() and np.isfinite(dr).all() and (dr > 0).all()):
        raise FormatError(f"{path}: sonarkit .npz range_start / bin_length are not finite and positive")
    return path, base_settings, bearings, times, n_bins, r0, dr, ib, poses, gains, intens, rows, problem, crc


def _beams(path, base_settings, bearings, times, n_bins, r0, dr, ib, poses, gains, intens, rows,
           problem, crc=None) -> Iterator[Beam]:
    cache_settings = {}
    running = crc[0] if crc is not None else 0
    rows_view = intens.view(np.ndarray) if crc is not None else intens      # (a memmap's row slices are slow)
    for i in range(rows):
        if crc is not None:
            running = zlib.crc32(rows_view[i], running)
        nb = int(n_bins[i])
        g = None if gains is None or math.isnan(gains[i]) else float(gains[i])
        s = cache_settings.get(g)
        if s is None:
            s = base_settings.replace(gain=g) if g is not None else base_settings
            cache_settings[g] = s
        pose = None
        if poses is not None and not np.isnan(poses[i]).any():
            pose = np.array(poses[i], dtype=float)
        yield Beam(
            bearing=float(bearings[i]),
            intensities=np.array(intens[i, :nb]),
            ranges=bin_ranges(nb, float(r0[i]) + nb * float(dr[i]), float(r0[i])),
            time=float(times[i]),
            pose=pose,
            settings=s,
            instrument_bearing_deg=float(ib[i]),
            offset=i,
        )
    if problem is not None:
        offset, what = problem
        if rows < len(bearings):
            what += f" (row {rows} of {len(bearings)})"
        warn_truncated(path, offset, what, rows)
    elif crc is not None and running != crc[1]:
        warnings.warn(TruncatedDataWarning(
            f"{path}: member intensities.npy (from byte {crc[2]}) fails its CRC: some intensity bytes are "
            f"damaged; all {rows} beams were returned"), stacklevel=2)


def write(path, beams: Iterable[Beam], metadata: dict | None = None, **_ignored) -> None:
    """Write beams to a sonarkit ``.npz`` file (temporary file, then rename)."""
    beams = list(beams)
    if not beams:
        raise ValueError("no beams to write")
    n = len(beams)
    B = max(b.n_bins for b in beams)
    dtype = np.result_type(*[b.intensities.dtype for b in beams])
    intens = np.zeros((n, B), dtype=dtype)
    n_bins = np.zeros(n, dtype=np.int32)
    r0 = np.zeros(n)
    dr = np.zeros(n)
    poses = np.full((n, 6), np.nan)
    gains = np.full(n, np.nan)
    for i, b in enumerate(beams):
        nb = b.n_bins
        intens[i, :nb] = b.intensities
        n_bins[i] = nb
        step = float(b.ranges[1] - b.ranges[0]) if nb > 1 else float(2 * b.ranges[0])
        dr[i] = step
        r0[i] = float(b.ranges[0]) - step / 2
        if b.pose is not None:
            poses[i] = np.asarray(b.pose, dtype=float)[:6]
        if b.settings.gain is not None:
            gains[i] = b.settings.gain
    sd = settings_dict(beams[0].settings)
    arrays = dict(
        format=np.array(MAGIC), version=np.array(VERSION), n_bins=n_bins,
        range_start=r0, bin_length=dr,
        bearings=np.array([b.bearing for b in beams], dtype=float),
        instrument_bearings_deg=np.array([b.instrument_bearing_deg for b in beams], dtype=float),
        times=np.array([b.time for b in beams], dtype=float), poses=poses, gains=gains,
        settings=np.array(json.dumps(sd, default=float)), metadata=np.array(json.dumps(metadata or {}, default=str)),
        intensities=intens,            # last: a truncated file keeps every small member
    )
    with atomic_write(path) as fh:
        np.savez(fh, **arrays)


FORMAT = register(Format(
    name="npz", description="sonarkit's own beam archive (uncompressed .npz, memory-mapped)",
    extensions=(".npz",), read=read, write=write, sniff=sniff))
