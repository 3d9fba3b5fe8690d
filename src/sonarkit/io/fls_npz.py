"""sonarkit's open format for forward-looking sonar frames: an uncompressed ``.npz``
(``format = "sonarkit-fls"``) holding a stack of equally shaped polar frames, readable by any numpy.

Members: ``polar`` (F, n_beams, n_bins) float32, ``bearings`` (n_beams,) radians, ``ranges``
(n_bins,) metres, ``time_s`` (F,), ``meta`` (JSON: units, source, per-frame extras) and optional
per-frame arrays the writer was given (``labels`` (F, n_beams, n_bins) uint8 of a simulation's
ground truth, ...), which :func:`read_fls_npz_extras` returns.

Reading never unpickles, checks each member's size against the file's before loading it, and
refuses inconsistent shapes with one line naming the file. The small members are written first,
then the frames, then the extras: a cut-short file gives its whole frames (found from the
members' local headers) and one warning. Members of 64 MiB or more of a whole file are memory
mapped (copy on write: a frame may be changed in memory, never on disk), so a long recording is
not read into memory at once; their zip CRC is checked as the frames are read (a damaged member:
every frame, then one warning; a reader that stops early has not checked the rest). Smaller
members are read, and checked, whole. A mapped file must not be rewritten in place while it is
read (replacing it, as ``sonarkit sim fls`` does, is safe): the frames would change under the
reader, or the process would get SIGBUS.
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..core.errors import FormatError, InputError, TruncatedDataWarning
from ..core.fls import FLSFrame, InputGeometry
from .base import atomic_write, check_npz_archive, jsonable_extras

__all__ = ["MAGIC", "write_fls_npz", "read_fls_npz", "read_fls_npz_extras", "is_fls_npz"]

MAGIC = "sonarkit-fls"


def write_fls_npz(path, frames: Sequence[FLSFrame], extras: dict | None = None, meta: dict | None = None) -> None:
    """Write equally shaped ``frames`` (and per-frame ``extras`` arrays of leading size F) to
    ``path`` through a temporary file."""
    frames = list(frames)
    if not frames:
        raise InputError(f"{path}: no frames to write")
    f0 = frames[0]
    for f in frames:
        if f.polar.shape != f0.polar.shape:
            raise InputError(f"{path}: frames of different shapes cannot share one file")
    # (a frame's "path" is where this session read it from, not a property of the frame)
    m = {"units": f0.units, "source": f0.source,
         "frame_extra": [jsonable_extras({k: v for k, v in f.extra.items() if k != "path"}) for f in frames],
         **(meta or {})}
    # the small members first, then the frames, then the extras: a truncated file keeps its
    # geometry and its whole frames (read back from the members' local headers)
    arrays = {"format": np.array(MAGIC), "bearings": f0.bearings, "ranges": f0.ranges,
              "time_s": np.array([f.time_s for f in frames], dtype=float),
              "meta": np.array(json.dumps(m, default=str)),
              "polar": np.stack([f.polar for f in frames]).astype(np.float32)}
    for k, v in (extras or {}).items():
        v = np.asarray(v)
        if v.shape[:1] != (len(frames),):
            raise InputError(f"{path}: extra '{k}' needs one entry per frame")
        arrays["x_" + k] = v
    with atomic_write(path) as fh:
        np.savez(fh, **arrays)


_MEMBERS = frozenset({"format.npy", "bearings.npy", "ranges.npy", "time_s.npy", "meta.npy", "polar.npy"})


def is_fls_npz(path) -> bool:
    """Whether ``path`` is a ``sonarkit-fls`` archive (a cut-short one too: its first member, the
    format tag, found from its local header)."""
    try:
        with zipfile.ZipFile(path) as z:
            if "format.npy" not in z.namelist():
                return False
        with np.load(path, allow_pickle=False) as z:
            return str(z["format"]) == MAGIC
    except zipfile.BadZipFile:
        return _truncated_tag(Path(path))
    except Exception:
        return False


def _truncated_tag(path: Path) -> bool:
    from .npz import truncated_tag

    return truncated_tag(path, MAGIC, _MEMBERS)


def _read_truncated(path: Path) -> Iterator[FLSFrame]:
    """The whole frames of a cut-short ``sonarkit-fls`` archive (no central directory), from its
    members' local headers, then one warning; in a file of sonarkit before 2026-12-24's fifth
    session the geometry came after the frames: its whole frames in pixel units (nominal bearings,
    bin numbers), said in the warning."""
    from .npz import _from_local_headers, _small_array, cut_rows, read_rows

    size = path.stat().st_size
    with open(path, "rb") as fh:
        members, problem = _from_local_headers(fh, size, _MEMBERS)
        missing = [n for n in ("format.npy", "polar.npy") if n not in members]
        if missing:
            at = f" at byte {problem[0]}" if problem else ""
            raise FormatError(f"{path}: a damaged or truncated .npz archive{at}, before its member {missing[0]}: "
                              "no frame is readable")
        tag = _small_array(path, fh, members["format.npy"], "US")
        if tag.shape != () or str(tag[()]) != MAGIC:
            raise FormatError(f"{path}: not a sonarkit FLS file (no '{MAGIC}' marker)")
        # the geometry: written before the frames since the fifth session of 2026-12-24; a file of
        # an older sonarkit cut inside its frames has none, and its frames come in pixel units
        no_geometry = "bearings.npy" not in members or "ranges.npy" not in members
        bearings = None if no_geometry else _small_array(path, fh, members["bearings.npy"], "f").astype(float)
        ranges = None if no_geometry else _small_array(path, fh, members["ranges.npy"], "f").astype(float)
        t = _small_array(path, fh, members["time_s.npy"], "f") if "time_s.npy" in members else None
        meta = {}
        if "meta.npy" in members:
            mt = _small_array(path, fh, members["meta.npy"], "US")
            try:
                meta = json.loads(str(mt[()]))
            except (ValueError, IndexError):
                meta = {}
        m = members["polar.npy"]
        shape, fortran, dtype, hl, _, k = cut_rows(
            path, fh, m, 3, "f", "the frames (polar)",
            f"{path}: a truncated .npz archive, cut inside the frames' header at byte {m.start + m.avail}: "
            "no frame is readable")
        if no_geometry and min(shape[1:]) >= 1:
            from .fls_image import NOMINAL_FOV_DEG

            fov = math.radians(NOMINAL_FOV_DEG)
            bearings = -fov / 2 + (np.arange(shape[1]) + 0.5) * fov / shape[1]
            ranges = np.arange(shape[2]) + 0.5
        if fortran or bearings is None or shape[1:] != (len(bearings), len(ranges)):
            raise FormatError(f"{path}: polar {dtype} {shape} does not fit bearings "
                              f"{None if bearings is None else bearings.shape} and ranges "
                              f"{None if ranges is None else ranges.shape}")
        polar = read_rows(fh, m, hl, k, shape, dtype)
        k = len(polar)
    if not isinstance(meta, dict):
        meta = {}
    if no_geometry:
        meta = {**meta, "units": "px"}
    if t is None or t.shape != (shape[0],):
        t = np.full(shape[0], np.nan)
    yield from _frames(path, polar, bearings, ranges, t, meta)
    where = problem[0] if problem else size
    what = (f"file ends inside the frames ({k} of {shape[0]} whole)" if k < shape[0] else "file ends after the frames"
            ) + " (what is written after them, a simulation's labels and other per-frame extras, is lost)"
    px = ("; written by an older sonarkit, its geometry after the frames: the frames in pixel units "
          "(nominal bearings, bin numbers for ranges)") if no_geometry else ""
    warnings.warn(TruncatedDataWarning(f"{path}: {what} at byte {where}; {k} frame(s) read{px}"), stacklevel=2)


#: stored members at least this large are memory mapped; smaller ones are read (one open file a
#: mapping: a folder of many small files must not run out of file descriptors)
MAP_MIN_BYTES = 64 << 20


def _stored_header(path: Path, name: str):
    """Where the stored (uncompressed) member ``name`` of a whole archive keeps its data, read from
    its local header and .npy header without reading the data: ``(zip info, npy header bytes,
    data offset, shape, fortran, dtype)``. None when numpy should read the member (compressed, a
    name ``np.load`` could resolve otherwise, a local header that does not match); a damaged .npy
    header is a :class:`FormatError`."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if name not in names or names.count(name) > 1 or name[:-4] in names:
                return None
            info = z.getinfo(name)
    except (zipfile.BadZipFile, OSError, ValueError, RuntimeError):
        return None
    if info.compress_type != zipfile.ZIP_STORED:
        return None
    from .npz import _local_header, read_npy_header

    try:
        with open(path, "rb") as fh:
            loc = _local_header(fh, path.stat().st_size, info.header_offset)
            if loc is None or loc[0] != name:
                return None
            start = loc[6]
            fh.seek(start)
            shape, fortran, dtype = read_npy_header(fh)
            data = fh.tell()
            fh.seek(start)
            head = fh.read(data - start)
    except Exception as exc:               # numpy's header parser raises what its tokenizer meets
        raise FormatError(f"{path}: member {name} has a damaged header ({exc.__class__.__name__})") from None
    return info, head, data, tuple(shape), fortran, dtype


def _member(path: Path, name: str):
    """A stored (uncompressed) member ``name`` (e.g. ``"polar.npy"``) of a whole archive, without
    numpy allocating from its header first: ``(array, (header bytes, zip CRC), crc_checked)``.
    Members of :data:`MAP_MIN_BYTES` or more are copy-on-write memory maps (their CRC is for the
    caller to check as it reads them), smaller ones are read and their CRC checked here
    (``crc_checked`` tells which). None when numpy should read it (see :func:`_stored_header`;
    also Fortran-ordered, object or empty dtypes); a header that does not fit its member or the
    file is a :class:`FormatError`."""
    got = _stored_header(path, name)
    if got is None:
        return None
    info, head, data, shape, fortran, dtype = got
    if fortran or dtype.hasobject or dtype.itemsize == 0 or not shape or 0 in shape:
        return None
    nbytes = math.prod(shape) * dtype.itemsize
    if len(head) + nbytes != info.compress_size or data + nbytes > path.stat().st_size:
        raise FormatError(f"{path}: member {name} holds {info.compress_size - len(head)} bytes, not the "
                          f"{nbytes} of its {shape} {dtype} header")
    if nbytes < MAP_MIN_BYTES:
        try:
            with open(path, "rb") as fh:
                fh.seek(data)
                raw = bytearray(fh.read(nbytes))
        except OSError as exc:
            raise FormatError(f"{path}: cannot read member {name} ({exc.strerror or exc})") from None
        ok = zlib.crc32(raw, zlib.crc32(head)) == info.CRC
        return np.frombuffer(raw, dtype=dtype).reshape(shape), (head, info.CRC), ok
    try:
        mm = np.memmap(path, dtype=dtype, mode="c", offset=data, shape=shape)
    except (OSError, ValueError):
        return None                        # a file system that does not map: numpy reads it
    return mm, (head, info.CRC), None


def _polar_shape(path: Path):
    """The frames' shape from the ``polar`` member's .npy header (None: numpy must read it)."""
    got = _stored_header(path, "polar.npy")
    return None if got is None else got[3]


def _get(z, path: Path, key: str):
    """``z[key]`` of an open archive, after its .npy header's size is checked against the member's
    uncompressed size (numpy would allocate what the header says first)."""
    from .npz import read_npy_header

    name = key + ".npy"
    try:
        info = z.zip.getinfo(name)
        with z.zip.open(name) as fh:
            shape, _, dtype = read_npy_header(fh)
    except (KeyError, zipfile.BadZipFile, EOFError, RuntimeError) as exc:
        raise FormatError(f"{path}: a damaged sonarkit FLS file ({exc.__class__.__name__})") from None
    except Exception as exc:               # numpy's header parser raises what its tokenizer meets
        raise FormatError(f"{path}: member {name} has a damaged header ({exc.__class__.__name__})") from None
    if not dtype.hasobject and math.prod(shape) * dtype.itemsize > info.file_size:
        raise FormatError(f"{path}: member {name} holds {info.file_size} bytes, less than its {tuple(shape)} "
                          f"{dtype} header says")
    return z[key]


def _raw(a: np.ndarray) -> memoryview:
    """A C-contiguous array's bytes as they lie in the file (any dtype)."""
    return memoryview(a.reshape(-1).view(np.uint8))


def _crc_ok(arr: np.ndarray, check: tuple) -> bool:
    """Whether a mapped member's bytes (after its header's) give the zip CRC, read 16 MiB at a time."""
    head, crc = check
    c = zlib.crc32(head)
    raw = _raw(arr)
    for k in range(0, len(raw), 16 << 20):
        c = zlib.crc32(raw[k:k + (16 << 20)], c)
    return c == crc


def _load(path: Path):
    check_npz_archive(path, "an FLS frames file", "sonarkit FLS file")
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(f"{path}: a damaged sonarkit FLS file ({exc.__class__.__name__})") from None
    return z


def read_fls_npz(path) -> Iterator[FLSFrame]:
    """The frames of a ``sonarkit-fls`` file (of a cut-short one, its whole frames and one
    :class:`~sonarkit.core.TruncatedDataWarning`)."""
    path = Path(path)
    if path.is_file() and not has_zip_directory(path) and _truncated_tag(path):
        yield from _read_truncated(path)
        return
    z = _load(path)
    check = None
    try:
        if "format" not in z.files or str(_get(z, path, "format")) != MAGIC:
            raise FormatError(f"{path}: not a sonarkit FLS file (no '{MAGIC}' marker)")
        got = _member(path, "polar.npy") if "polar" in z.files else None
        polar, check, checked = got if got is not None else (_get(z, path, "polar"), None, True)
        bearings = _get(z, path, "bearings").astype(float)
        ranges = _get(z, path, "ranges").astype(float)
        if polar.ndim != 3 or bearings.shape != polar.shape[1:2] or ranges.shape != polar.shape[2:3]:
            raise FormatError(f"{path}: polar {polar.shape}, bearings {bearings.shape} and ranges "
                              f"{ranges.shape} do not agree")
        F = polar.shape[0]
        t = _get(z, path, "time_s") if "time_s" in z.files else np.full(F, np.nan)
        if t.shape != (F,):
            raise FormatError(f"{path}: time_s has shape {t.shape}, not ({F},)")
        meta = json.loads(str(_get(z, path, "meta"))) if "meta" in z.files else {}
        if not isinstance(meta, dict):
            raise FormatError(f"{path}: meta is not a JSON object")
    except (ValueError, KeyError, json.JSONDecodeError, zipfile.BadZipFile, EOFError, RuntimeError) as exc:
        z.close()
        raise FormatError(f"{path}: a damaged sonarkit FLS file ({exc.__class__.__name__})") from None
    z.close()
    if checked is True:
        yield from _frames(path, polar, bearings, ranges, t, meta)
        return
    damaged = TruncatedDataWarning(f"{path}: the frames fail their zip CRC (the file is damaged); "
                                   f"{polar.shape[0]} frame(s) read as they are")
    if checked is False:                   # read and checked whole: said before the first frame
        warnings.warn(damaged, stacklevel=2)
        yield from _frames(path, polar, bearings, ranges, t, meta)
        return
    # a mapped member: its CRC over the frames as they are read (a reader that stops early has not
    # read the rest, nor checked it)
    head, crc = check
    c = zlib.crc32(head)
    for i, f in enumerate(_frames(path, polar, bearings, ranges, t, meta)):
        c = zlib.crc32(_raw(polar[i]), c)
        yield f
    if c != crc:
        warnings.warn(damaged, stacklevel=2)


def has_zip_directory(path: Path) -> bool:
    """Whether the zip archive ``path`` has its central directory (a cut-short one has not)."""
    try:
        with zipfile.ZipFile(path):
            return True
    except (zipfile.BadZipFile, OSError, ValueError):
        return False
    except RuntimeError as exc:                 # zipfile's for what it does not read (see check_npz_archive)
        raise FormatError(f"{path}: a damaged or unsupported .npz archive ({exc})") from None


def _frames(path: Path, polar, bearings, ranges, t, meta) -> Iterator[FLSFrame]:
    """The frames; a frame holding non-finite samples (NaN: no echo; or a damaged file's bytes,
    which the CRC warning reports) gets them as 0."""
    if len(bearings) > 1 and np.any(np.diff(bearings) <= 0):
        raise FormatError(f"{path}: bearings are not strictly ascending")
    fx = meta.get("frame_extra") if isinstance(meta.get("frame_extra"), list) else []
    units = str(meta.get("units", "m"))
    for i in range(polar.shape[0]):
        extra = fx[i] if i < len(fx) and isinstance(fx[i], dict) else {}
        a = polar[i]
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            a = np.where(np.isfinite(a), a, 0).astype(a.dtype)
        yield FLSFrame(polar=a, bearings=bearings, ranges=ranges, time_s=float(t[i]), index=i,
                       source=path.name, units=units,
                       geometry=InputGeometry("polar_beam_rows", polar.shape[1:]), extra=extra)


def read_fls_npz_extras(path) -> dict:
    """The per-frame extra arrays (``labels``, ...) and the meta of a ``sonarkit-fls`` file (of a
    cut-short one none: they are written after the frames)."""
    path = Path(path)
    if path.is_file() and not has_zip_directory(path) and _truncated_tag(path):
        return {"meta": {}}
    z = _load(path)
    try:
        if "polar" in z.files:
            got = _polar_shape(path)
            F = (got if got is not None else _get(z, path, "polar").shape)[0]
        else:
            F = 0
        out = {}
        for k in z.files:
            if k.startswith("x_"):
                got = _member(path, k + ".npy")
                a = got[0] if got is not None else _get(z, path, k)
                if a.shape[:1] != (F,):
                    raise FormatError(f"{path}: {k[2:]} has {a.shape[:1]} entries for {F} frames")
                if got is not None and not (got[2] if got[2] is not None else _crc_ok(a, got[1])):
                    warnings.warn(TruncatedDataWarning(f"{path}: its {k[2:]} fail their zip CRC (the file is "
                                                       "damaged); read as they are"), stacklevel=2)
                out[k[2:]] = a
        out["meta"] = json.loads(str(_get(z, path, "meta"))) if "meta" in z.files else {}
    except (ValueError, KeyError, json.JSONDecodeError, zipfile.BadZipFile, EOFError, RuntimeError) as exc:
        raise FormatError(f"{path}: a damaged sonarkit FLS file ({exc.__class__.__name__})") from None
    finally:
        z.close()
    return out
