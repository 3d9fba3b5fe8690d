"""sonarkit's open format for single-beam echo traces: an uncompressed ``.npz`` of
:class:`~sonarkit.core.traces.EchoTraces` fields (``format = "sonarkit-traces"``), written by
``sonarkit sim echo`` and readable by any numpy.

Reading never unpickles (``allow_pickle=False``), checks every member's shape against the file's
size before loading it, and refuses members whose per-ping length disagrees with the sample
matrix, with one line naming the file.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..core.errors import FormatError, InputError
from ..core.traces import EchoTraces
from .base import atomic_write, check_npz_archive, jsonable_extras

__all__ = ["write_traces", "read_traces", "MAGIC"]

MAGIC = "sonarkit-traces"
_VEC = ("n_samples", "sample_m", "range_start_m", "time_s", "unit_depth_m", "x", "y", "heading_deg", "speed_mps",
        "frequency_khz", "angle_rad")


def write_traces(path, tr: EchoTraces, metadata: dict | None = None) -> None:
    """Write ``tr`` to ``path`` (temporary file, then rename)."""
    extra = jsonable_extras(tr.extra, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    meta = {**extra, "nav_units": tr.nav_units, "transducer_depth_m": tr.transducer_depth_m,
            "sound_speed": tr.sound_speed, "channel": tr.channel, "source": tr.source, **(metadata or {})}
    arrays = {"format": np.array(MAGIC), "meta": np.array(json.dumps(meta, default=str))}
    for k in _VEC:
        arrays[k] = np.asarray(getattr(tr, k))
    arrays["samples"] = tr.samples       # last: a file cut short keeps the per-ping fields and whole pings
    with atomic_write(path) as fh:
        np.savez(fh, **arrays)


def read_traces(path) -> EchoTraces:
    """Read a traces ``.npz`` (one-line :class:`InputError` on anything else). A file cut short
    (its zip directory, at the end, lost) gives its whole pings and one
    :class:`~sonarkit.core.TruncatedDataWarning`: the per-ping fields are written before the
    samples (since 2026-12-25; a cut-short file written before is refused)."""
    path = Path(path)
    if path.is_file():
        from .fls_npz import has_zip_directory

        if not has_zip_directory(path) and _truncated_tag(path):
            return _read_truncated(path)
    check_npz_archive(path, "a traces file", "sonarkit traces file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files or str(z["format"]) != MAGIC:
                raise FormatError(f"{path}: not a sonarkit traces file (no '{MAGIC}' marker)")
            samples = z["samples"]
            if samples.ndim != 2:
                raise FormatError(f"{path}: samples must be 2-D (pings x samples)")
            P = samples.shape[0]
            vec = {}
            for k in _VEC:
                if k in z.files:
                    a = z[k]
                    if a.shape != (P,):
                        raise FormatError(f"{path}: {k} has shape {a.shape}, not ({P},)")
                    vec[k] = a
            meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (ValueError, KeyError, json.JSONDecodeError, zipfile.BadZipFile, EOFError, OSError, RuntimeError,
            TypeError, OverflowError, MemoryError) as exc:
        # (OSError: a member's offset the archive's damage sends before the file's start;
        # RuntimeError: zipfile's unsupported compression method among them)
        raise FormatError(f"{path}: a damaged sonarkit traces file ({exc.__class__.__name__})") from None
    return _traces(path, samples, vec, meta)


_MEMBERS = frozenset({"format.npy", "meta.npy", "samples.npy"} | {f"{k}.npy" for k in _VEC})


def _truncated_tag(path: Path) -> bool:
    from .npz import truncated_tag

    return truncated_tag(path, MAGIC, _MEMBERS)


def _read_truncated(path: Path) -> EchoTraces:
    """The whole pings of a cut-short traces file, from its members' local headers (the per-ping
    fields all whole), and one warning."""
    import warnings

    from ..core.errors import TruncatedDataWarning
    from .npz import _from_local_headers, _small_array, cut_rows, read_rows

    size = path.stat().st_size
    with open(path, "rb") as fh:
        members, problem = _from_local_headers(fh, size, _MEMBERS)
        if "samples.npy" not in members:
            at = f" at byte {problem[0]}" if problem else ""
            raise FormatError(f"{path}: a truncated sonarkit traces file{at}, before its samples (or written "
                              "before 2026-12-25, its per-ping fields after them): no ping is readable")
        meta = {}
        if "meta.npy" in members:
            try:
                meta = json.loads(str(_small_array(path, fh, members["meta.npy"], "US")[()]))
            except (ValueError, IndexError):
                meta = {}
        # every per-ping field lies before the samples since 2026-12-25 (the writer writes them all):
        # one missing is a file written before, whose fields after the samples went with the cut
        # (some of them had come back as defaults: every range 0, every position NaN)
        if any(f"{k}.npy" not in members for k in _VEC):
            raise FormatError(f"{path}: a truncated sonarkit traces file written before 2026-12-25 (its per-ping "
                              "fields after the samples, lost with the cut): no ping is readable")
        vec = {k: _small_array(path, fh, members[f"{k}.npy"], "fiub") for k in _VEC}
        m = members["samples.npy"]
        shape, fortran, dtype, hl, _, k = cut_rows(
            path, fh, m, 2, "fiu", "samples",
            f"{path}: a truncated sonarkit traces file, cut inside the samples' header: no ping is readable")
        if fortran:
            raise FormatError(f"{path}: samples {dtype} {shape} are not a (row-major) pings x samples matrix")
        samples = read_rows(fh, m, hl, k, shape, dtype)
        k = len(samples)
    for key, a in vec.items():
        if a.shape != (shape[0],):
            raise FormatError(f"{path}: {key} has shape {a.shape}, not ({shape[0]},)")
        vec[key] = a[:k]
    if not isinstance(meta, dict):
        meta = {}
    if k == 0:
        raise FormatError(f"{path}: a truncated sonarkit traces file, cut before its first whole ping")
    what = f"inside the samples ({k} of {shape[0]} pings whole)" if k < shape[0] else \
        "after the samples (its zip directory lost)"
    warnings.warn(TruncatedDataWarning(f"{path}: file ends {what} at byte {size}; {k} ping(s) read"), stacklevel=3)
    return _traces(path, samples, vec, meta)


def _traces(path: Path, samples, vec: dict, meta: dict) -> EchoTraces:
    n = vec.get("n_samples")
    if n is not None and ((n < 0).any() or (n > samples.shape[1]).any()):
        raise FormatError(f"{path}: n_samples exceed the sample matrix's {samples.shape[1]} columns")
    return EchoTraces(samples, vec.get("n_samples"), vec.get("sample_m", np.nan), vec.get("range_start_m"),
                      vec.get("time_s"), vec.get("unit_depth_m"), vec.get("x"), vec.get("y"),
                      str(meta.get("nav_units", "")), vec.get("heading_deg"), vec.get("speed_mps"),
                      vec.get("frequency_khz"), vec.get("angle_rad"), float(meta.get("transducer_depth_m", 0.0)),
                      float(meta.get("sound_speed", 1500.0)), str(meta.get("channel", "")), str(path),
                      {k: v for k, v in meta.items() if k not in ("nav_units", "transducer_depth_m", "sound_speed",
                                                                  "channel", "source")})
