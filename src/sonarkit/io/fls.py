"""One entry point for forward-looking sonar input: :func:`read_frames`.

What a path is, in this order:

* a folder: a ROS 2 bag (it holds ``metadata.yaml``), else a folder of frame files read in name
  order (images, Oculus captures, our ``.npz``; not recursive);
* ``sonarkit-fls`` ``.npz`` (:func:`sonarkit.io.fls_npz.is_fls_npz`): :mod:`sonarkit.io.fls_npz`;
* a file starting with an Oculus message marker (0x4f53, "SO", with a plausible header), or named
  ``.oculus`` / ``.raw``: :mod:`sonarkit.io.oculus` (which scans for the marker, so a capture
  starting with other bytes is read too);
* a Sound Metrics ARIS recording (its version 0x05464444 at byte 0, or named ``.aris``):
  :mod:`sonarkit.io.aris`;
* an image (``.png .jpg .jpeg .tif .tiff .bmp``): :mod:`sonarkit.io.fls_image`;
* a ROS bag (``.bag``, or ``.db3`` / ``.mcap`` in a bag folder): :mod:`sonarkit.io.fls_rosbag`.

Every frame's ``source`` is its input file's name and ``index`` its position within that file.
Options go to the reader that takes them (``sidecar``, ``n_beams``, ``n_bins`` for images;
``topic`` and ``sidecar`` for bags); unknown options are an :class:`~sonarkit.core.InputError`.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterator

from ..core.errors import FormatError, InputError
from ..core.fls import FLSFrame
from .fls_image import IMAGE_EXTENSIONS

__all__ = ["FRAME_EXTENSIONS", "OCULUS_EXTENSIONS", "ARIS_EXTENSIONS", "BAG_EXTENSIONS", "read_frames", "frame_files", "detect"]

OCULUS_EXTENSIONS = (".oculus", ".raw")
ARIS_EXTENSIONS = (".aris",)
BAG_EXTENSIONS = (".bag", ".db3", ".mcap")
NPZ_EXTENSIONS = (".npz",)
#: the file name endings read_frames takes (images, Oculus captures, our .npz, ROS bags)
FRAME_EXTENSIONS = IMAGE_EXTENSIONS + OCULUS_EXTENSIONS + ARIS_EXTENSIONS + NPZ_EXTENSIONS + BAG_EXTENSIONS
_OPTIONS = {"image": {"sidecar", "n_beams", "n_bins", "warn"}, "rosbag": {"topic", "sidecar"},
            "oculus": set(), "aris": set(), "npz": set()}
_ALL = set().union(*_OPTIONS.values())


def detect(path) -> str:
    """``"oculus"``, ``"aris"``, ``"npz"``, ``"image"``, ``"rosbag"`` or ``"folder"`` for ``path``."""
    from .aris import sniff_aris
    from .fls_npz import has_zip_directory, is_fls_npz
    from .fls_rosbag import is_rosbag
    from .oculus import sniff_oculus

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.is_dir():
        return "rosbag" if is_rosbag(p) else "folder"
    if not p.is_file():
        raise InputError(f"{p}: not a regular file")
    ext = p.suffix.lower()
    try:
        with p.open("rb") as fh:
            head = fh.read(64)
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from None
    if head[:4] == b"PK\x03\x04" and is_fls_npz(p):
        return "npz"
    if sniff_oculus(head) or ext in OCULUS_EXTENSIONS:
        return "oculus"
    if sniff_aris(head) or ext in ARIS_EXTENSIONS:
        return "aris"
    if ext in IMAGE_EXTENSIONS:
        return "image"
    if is_rosbag(p):
        return "rosbag"
    if head[:4] == b"PK\x03\x04" and not has_zip_directory(p):
        raise FormatError(f"{p}: a damaged or truncated .npz archive (its zip directory, at the end, is missing: "
                          "cut short?)")
    if ext in NPZ_EXTENSIONS:
        raise FormatError(f"{p}: not a sonarkit FLS file (no 'sonarkit-fls' marker)")
    raise FormatError(f"{p}: not an FLS recording sonarkit reads (Oculus capture, ARIS, image, .npz, ROS bag)")


def frame_files(folder) -> list[Path]:
    """The frame files of a folder (:data:`FRAME_EXTENSIONS`, sidecars excluded), sorted by name."""
    folder = Path(folder)
    try:
        entries = list(folder.iterdir())
    except OSError as exc:
        raise InputError(f"{folder}: cannot list ({exc.strerror})") from None
    return sorted((p for p in entries if p.is_file() and p.suffix.lower() in FRAME_EXTENSIONS),
                  key=lambda p: p.name)


def _check_options(kind: str, options: dict, path: Path) -> dict:
    bad = sorted(set(options) - _ALL)
    if bad:
        raise InputError(f"{path}: unknown FLS reader option '{bad[0]}' (known: {', '.join(sorted(_ALL))})")
    for k in ("n_beams", "n_bins"):
        v = options.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= 4096):
            raise InputError(f"{path}: option {k} must be an integer from 2 to 4096")
    return {k: v for k, v in options.items() if k in _OPTIONS[kind]}


def _read_one(path: Path, kind: str, options: dict) -> Iterator[FLSFrame]:
    """The frames of one file of format ``kind``, each with the file it was read from in
    ``extra["path"]`` (two recordings of the same name in different folders are told apart by it;
    the .npz writer leaves it out)."""
    for fr in _read_kind(path, kind, options):
        fr.extra["path"] = str(path)
        yield fr


def _read_kind(path: Path, kind: str, options: dict) -> Iterator[FLSFrame]:
    opts = _check_options(kind, options, path)
    if kind == "oculus":
        from .oculus import read_oculus
        yield from read_oculus(path)
    elif kind == "aris":
        from .aris import read_aris
        yield from read_aris(path)
    elif kind == "npz":
        from .fls_npz import read_fls_npz
        yield from read_fls_npz(path)
    elif kind == "image":
        from .fls_image import read_image_frames
        yield from read_image_frames(path, **opts)
    else:
        from .fls_rosbag import read_rosbag_frames
        yield from read_rosbag_frames(path, **opts)


def read_frames(path, **options) -> Iterator[FLSFrame]:
    """The FLS frames of a file or a folder (see the module docstring), lazily."""
    p = Path(path)
    kind = detect(p)
    if kind != "folder":
        yield from _read_one(p, kind, options)
        return
    files = frame_files(p)
    if not files:
        raise InputError(f"{p}: no FLS frame files ({', '.join(FRAME_EXTENSIONS)}) in the folder")
    # one unreadable file in a folder (a damaged picture, a stray file) does not stop the others:
    # they are read and the skipped ones named in one warning; none readable is an error
    skipped = []
    n_read = 0
    for f in files:
        try:
            for fr in _read_one(f, detect(f), options):
                n_read += 1
                yield fr
        except InputError as exc:
            skipped.append((f, str(exc)))
    if skipped and not n_read:
        raise InputError(f"{p}: no readable frame file ({len(skipped)} tried; the first: {skipped[0][1]})")
    if skipped:
        warnings.warn(f"{p}: {len(skipped)} of {len(files)} frame files skipped, unreadable (the first: "
                      f"{skipped[0][1]})")
