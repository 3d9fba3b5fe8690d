"""The reader pattern: one module per instrument format, all yielding :class:`~sonarkit.core.Beam`.

Every format module registers a :class:`Format` with

* ``read(path, **options) -> Iterator[Beam]`` -- lazy: beams are yielded as the file is read, so
  a long recording never has to fit in memory. A file that is not of the format raises
  :class:`~sonarkit.core.FormatError` naming the file; a truncated or partly corrupt file yields
  the readable beams and emits one :class:`~sonarkit.core.TruncatedDataWarning` naming the file
  and the byte offset.
* ``write(path, beams, **options)`` -- writes beams in that format (the simulator uses it so every
  reader is tested round trip). Writers write to a temporary file and rename it into place.
* ``sniff(head: bytes) -> bool`` -- does a file starting with these bytes look like this format.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional

from ..core.errors import FormatError, InputError, TruncatedDataWarning
from ..core.model import Beam


@dataclass(frozen=True)
class Format:
    name: str
    description: str
    extensions: tuple[str, ...]
    read: Callable[..., Iterator[Beam]]
    write: Optional[Callable[..., None]]
    sniff: Callable[[bytes], bool]


_REGISTRY: dict[str, Format] = {}


def register(fmt: Format) -> Format:
    _REGISTRY[fmt.name] = fmt
    return fmt


def _load_all() -> None:
    # importing the modules registers their formats
    from . import npz, ping360, seanet  # noqa: F401
    try:
        from . import pingviewer  # noqa: F401
    except ImportError:  # pragma: no cover - optional module
        pass


def formats() -> dict[str, Format]:
    _load_all()
    return dict(_REGISTRY)


def get_format(name: str) -> Format:
    fmts = formats()
    if name not in fmts:
        raise InputError(f"unknown format '{name}' (known: {', '.join(sorted(fmts))})")
    return fmts[name]


def open_recording(path, what: str = "a recording"):
    """``path`` opened for binary reading, with one-line errors for a missing, folder or
    unreadable one (``what`` names what a folder is not)."""
    path = Path(path)
    try:
        return path.open("rb")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not {what}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None


def read_head(path, n: int = 4096) -> bytes:
    """The first ``n`` bytes of a file, with one-line errors for a missing or unreadable one."""
    path = Path(path)
    with open_recording(path) as fh:
        try:
            return fh.read(n)
        except OSError as exc:
            raise InputError(f"{path}: cannot read ({exc.strerror})") from None


def detect_format(path) -> str:
    """Name of the format of ``path``, from its first bytes (then its extension)."""
    path = Path(path)
    head = read_head(path)
    if not head:
        raise FormatError(f"{path}: file is empty")
    fmts = formats()
    for f in fmts.values():
        if f.sniff(head):
            return f.name
    ext = path.name.lower()
    for f in fmts.values():
        if any(ext.endswith(e) for e in f.extensions):
            return f.name
    raise FormatError(f"{path}: not a recording sonarkit can read (formats: {', '.join(sorted(fmts))})")


def read_beams(path, format: Optional[str] = None, **options) -> Iterator[Beam]:
    """Lazily read the beams of ``path`` (format detected when not given)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    name = format or detect_format(path)
    return get_format(name).read(path, **options)


def write_beams(path, beams: Iterable[Beam], format: Optional[str] = None, **options) -> None:
    path = Path(path)
    name = format
    if name is None:
        for f in formats().values():
            if any(path.name.lower().endswith(e) for e in f.extensions):
                name = f.name
                break
    if name is None:
        raise InputError(f"{path}: cannot tell the format from the name; give format=")
    fmt = get_format(name)
    if fmt.write is None:
        raise InputError(f"format '{name}' cannot be written")
    try:
        fmt.write(path, beams, **options)
    except InputError:
        raise
    except OSError as exc:
        raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_write(path, mode: str = "wb"):
    """Open a temporary file beside ``path``; rename it onto ``path`` only when the block succeeds.

    ``path`` may be a new file or an existing regular file: anything else (a folder, a device, a
    FIFO) raises :class:`InputError` before anything is written, as does an :class:`OSError` of
    making the folder, the temporary file, writing or renaming it (the message names ``path``).
    On failure the temporary file and the folders made for it are removed."""
    path = Path(path)
    if path.exists() and not path.is_file():
        raise InputError(f"{path}: exists and is not a regular file (refusing to replace it)")
    created = [p for p in reversed([path.parent, *path.parent.parents]) if not p.exists()]
    tmp = None
    try:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        except OSError as exc:
            raise InputError(f"{path}: cannot write here ({exc.strerror or exc})") from None
        try:
            with os.fdopen(fd, mode) as fh:
                yield fh
            os.chmod(tmp, 0o666 & ~_umask())          # mkstemp makes 0600; give the usual mode
            os.replace(tmp, path)
            tmp = None
        except InputError:
            raise
        except OSError as exc:
            raise InputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    except BaseException:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        for p in reversed(created):                  # innermost first; only if left empty
            try:
                p.rmdir()
            except OSError:
                break
        raise


def regular_file(path, what: str, not_regular: str = "") -> "os.stat_result":
    """``os.stat`` of a file a reader opens, with the one-line errors every reader gives: missing,
    unreadable, a folder ("is a directory, not WHAT"), not a regular file (``not_regular`` says
    why it must be one). An empty file is the reader's to judge."""
    import stat as _stat

    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if _stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a directory, not {what}")
    if not _stat.S_ISREG(st.st_mode):
        raise FormatError(f"{path}: not a regular file" + (f" ({not_regular})" if not_regular else ""))
    return st


def read_regular(path, what: str) -> bytes:
    """The bytes of a file a reader parses whole, with the readers' one-line errors (see
    :func:`regular_file`; an empty file is a :class:`FormatError`)."""
    path = Path(path)
    st = regular_file(path, what)
    if st.st_size == 0:
        raise FormatError(f"{path}: file is empty")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None


def read_small_text(path, what: str, max_bytes: int) -> str:
    """The UTF-8 text of a small file sonarkit reads whole (``what``: "sidecar file", "model
    file"): one-line errors when it is missing ("no such WHAT"), a folder, not a regular file (a device or a FIFO reads
    without end), over ``max_bytes``, unreadable or not UTF-8. At most ``max_bytes`` + 1 bytes
    are ever read, so a file that grows while it is read is refused too."""
    import stat as _stat

    path = Path(path)
    try:
        st = os.stat(path)
        if _stat.S_ISDIR(st.st_mode):
            raise InputError(f"{path}: is a folder, not a {what}")
        if not _stat.S_ISREG(st.st_mode):
            raise InputError(f"{path}: not a regular file (a {what} must be one)")
        if st.st_size > max_bytes:
            raise InputError(f"{path}: a {what} of {st.st_size} bytes, larger than the {max_bytes} sonarkit reads")
        with path.open("rb") as fh:
            data = fh.read(max_bytes + 1)
    except FileNotFoundError:
        raise InputError(f"{path}: no such {what}") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if len(data) > max_bytes:
        raise InputError(f"{path}: a {what} larger than the {max_bytes} bytes sonarkit reads")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: the {what} is not UTF-8 text") from None


def warn_truncated(path, offset: int, what: str, n_ok: int, in_all: str = "", unit: str = "beams") -> None:
    """The one warning every reader gives for a truncated / corrupt file: where (byte offset),
    what, and how many beams (``unit``: pings, frames) were read before that point; ``in_all``:
    what a reader that resynchronises past corrupt regions found over the whole file (how many
    regions, bytes and beams), said after."""
    warnings.warn(TruncatedDataWarning(
        f"{path}: {what} at byte {offset}; {n_ok} {unit} were read before it" + (f"; {in_all}" if in_all else "")),
        stacklevel=3)


def jsonable_extras(d: Optional[dict], default: Optional[Callable] = None) -> dict:
    """The entries of a reader's ``extra`` dict that JSON can hold (arrays as lists; ``default``
    as :func:`json.dumps` takes it, for what else may be stringified); the others left out. The
    open formats write their frames' and traces' extras with it."""
    out = {}
    for k, v in (d or {}).items():
        try:
            v = v.tolist() if hasattr(v, "tolist") else v
            json.dumps(v, default=default)
            out[k] = v
        except (TypeError, ValueError):
            continue
    return out


def check_npz_archive(path, what: str, name: str) -> None:
    """``path`` must be a regular file holding a zip (.npz) archive whose members do not expand far
    beyond the file's size (a zip bomb); one-line errors: ``what`` (e.g. "a traces file") for a
    missing or irregular file, ``name`` (e.g. "sonarkit traces file") for one that is no archive."""
    import zipfile

    path = Path(path)
    st = regular_file(path, what)
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            if any(i.compress_type != zipfile.ZIP_STORED for i in infos) and \
                    sum(i.file_size for i in infos) > 64 * st.st_size + (1 << 20):
                raise FormatError(f"{path}: compressed members expand far beyond the file's size")
    except zipfile.BadZipFile:
        raise FormatError(f"{path}: not a {name} (not an .npz archive)") from None
    except RuntimeError as exc:                 # zipfile's for what it does not read: encryption,
        # unknown compression methods or zip versions (their error is a RuntimeError subclass)
        raise FormatError(f"{path}: a damaged or unsupported .npz archive ({exc})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
