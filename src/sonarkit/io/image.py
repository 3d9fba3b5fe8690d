"""Waterfall images as input: 8- and 16-bit PNG and TIFF (also JPEG and BMP), read as grayscale.

:func:`read_image` returns the image in its own sample type (``uint8`` or ``uint16``; a
floating-point TIFF as ``float32``), colour converted to gray with OpenCV's luminance weights
(an alpha channel is dropped). The image's dimensions are read from its header and checked
before it is decoded: OpenCV would allocate whatever a header declares, so a file larger than
:data:`MAX_FILE_BYTES` or declaring more than :data:`MAX_PIXELS` pixels is refused, as is any file
that is not one of these formats. Every failure is a one-line
:class:`~sonarkit.core.InputError` naming the file.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.errors import FormatError, InputError

__all__ = ["read_image", "write_image", "image_header", "check_png", "MAX_FILE_BYTES", "MAX_PIXELS"]

#: files larger than this are refused (512 MiB)
MAX_FILE_BYTES = 512 << 20
#: images with more pixels than this are refused (2^28: 16384 x 16384)
MAX_PIXELS = 1 << 28
_HEAD = 1 << 16


def _png(head: bytes):
    if len(head) < 26 or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return "PNG", w, h


def _tiff(head: bytes, fh):
    bo = "<" if head[:2] == b"II" else ">"
    magic = struct.unpack(bo + "H", head[2:4])[0]
    size = os.fstat(fh.fileno()).st_size
    try:
        if magic == 42:
            off = struct.unpack(bo + "I", head[4:8])[0]
            cnt_fmt, ent, voff = "H", 12, 8
        elif magic == 43:                                  # BigTIFF
            off = struct.unpack(bo + "Q", head[8:16])[0]
            cnt_fmt, ent, voff = "Q", 20, 12
        else:
            return None
        if not 8 <= off < size:
            return None
        fh.seek(off)
        cs = struct.calcsize(cnt_fmt)
        raw = fh.read(cs)
        if len(raw) < cs:
            return None
        n = struct.unpack(bo + cnt_fmt, raw)[0]
        if n == 0 or n > 4096:
            return None
        entries = fh.read(n * ent)
        if len(entries) < n * ent:
            return None
        dims = {}
        for i in range(n):
            e = entries[i * ent:(i + 1) * ent]
            tag, typ = struct.unpack(bo + "HH", e[:4])
            if tag not in (256, 257):
                continue
            vbytes = e[voff:]
            if typ == 3:                                   # SHORT
                v = struct.unpack(bo + "H", vbytes[:2])[0]
            elif typ in (4, 16):                           # LONG, LONG8
                v = struct.unpack(bo + ("I" if typ == 4 else "Q"), vbytes[:4 if typ == 4 else 8])[0]
            else:
                return None
            dims[tag] = v
        if 256 not in dims or 257 not in dims:
            return None
        return "TIFF", dims[256], dims[257]
    except struct.error:
        return None


def _jpeg(fh):
    fh.seek(2)
    for _ in range(10000):
        b = fh.read(1)
        while b == b"\xff":
            b = fh.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue
        raw = fh.read(2)
        if len(raw) < 2:
            return None
        ln = struct.unpack(">H", raw)[0]
        if ln < 2:
            return None
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            sof = fh.read(5)
            if len(sof) < 5:
                return None
            h, w = struct.unpack(">HH", sof[1:5])
            return "JPEG", w, h
        fh.seek(ln - 2, 1)
        b = fh.read(1)
        if b != b"\xff":
            return None
        fh.seek(-1, 1)
    return None


def _bmp(head: bytes):
    if len(head) < 26:
        return None
    w, h = struct.unpack("<ii", head[18:26])
    return "BMP", w, abs(h)


def image_header(path) -> tuple[str, int, int]:
    """(format, width, height) from the file's header, without decoding it.

    Raises :class:`InputError` when the file is missing, not a regular file, too large, or not a
    PNG, TIFF, JPEG or BMP image with sane dimensions."""
    from .base import regular_file

    path = Path(path)
    st = regular_file(path, "an image")
    if st.st_size == 0:
        raise FormatError(f"{path}: not an image (file is empty)")
    if st.st_size > MAX_FILE_BYTES:
        raise InputError(f"{path}: image file of {st.st_size / (1 << 20):.0f} MiB is larger than the "
                         f"{MAX_FILE_BYTES >> 20} MiB sonarkit reads")
    try:
        with open(path, "rb") as fh:
            head = fh.read(_HEAD)
            info: Optional[tuple] = None
            if head[:8] == b"\x89PNG\r\n\x1a\n":
                info = _png(head)
            elif head[:4] in (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"):
                info = _tiff(head, fh)
            elif head[:3] == b"\xff\xd8\xff":
                info = _jpeg(fh)
            elif head[:2] == b"BM":
                info = _bmp(head)
            else:
                raise FormatError(f"{path}: not a PNG, TIFF, JPEG or BMP image")
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if info is None:
        raise FormatError(f"{path}: corrupt image header")
    fmt, w, h = info
    if w <= 0 or h <= 0:
        raise FormatError(f"{path}: {fmt} header declares a {w} x {h} image")
    if w * h > MAX_PIXELS:
        raise InputError(f"{path}: {fmt} image of {w} x {h} pixels is larger than the {MAX_PIXELS} pixels "
                         f"sonarkit reads")
    return fmt, int(w), int(h)


def check_png(path, raw) -> None:
    """A :class:`~sonarkit.core.FormatError` naming ``path`` unless the PNG bytes ``raw`` are whole:
    every chunk inside the file, the critical ones (``IHDR``, ``PLTE``, ``IDAT``, ``IEND``) with
    their CRC right, up to ``IEND``. (libpng, under OpenCV, prints its
    own "libpng error" line for a cut-short or damaged PNG before the decoder fails; checked here
    first, a damaged PNG is one line of ours.)"""
    import zlib

    b = memoryview(raw).cast("B")
    n, i = len(b), 8
    while True:
        if i + 12 > n:
            raise FormatError(f"{path}: PNG cut short at byte {n} (no IEND chunk)")
        length = int.from_bytes(b[i:i + 4], "big")
        if length > n - i - 12:
            raise FormatError(f"{path}: PNG cut short or damaged: a chunk of {length} bytes at byte {i} "
                              f"with {n - i - 12} left")
        kind = bytes(b[i + 4:i + 8])
        crc = int.from_bytes(b[i + 8 + length:i + 12 + length], "big")
        if kind[:1].isupper() and zlib.crc32(b[i + 4:i + 8 + length]) != crc:
            # (a critical chunk's: libpng, too, only skips an ancillary chunk with a bad CRC)
            raise FormatError(f"{path}: damaged PNG: the CRC of its {kind.decode('latin-1', 'replace')!r} chunk "
                              f"at byte {i} is wrong")
        if kind == b"IEND":
            return
        i += 12 + length


def write_image(path, img: np.ndarray) -> None:
    """Write ``img`` as the format of ``path``'s suffix (``.png``, ``.tif``, ...), atomically.
    The bytes are made by OpenCV (``cv2.imencode``) and written by Python: ``cv2.imwrite`` crashes
    the process on a path that is not valid UTF-8. A failure is an :class:`InputError` naming
    ``path``."""
    import cv2

    from .base import atomic_write

    path = Path(path)
    try:
        ok, buf = cv2.imencode(path.suffix or ".png", np.ascontiguousarray(img))
    except cv2.error as exc:
        raise InputError(f"{path}: cannot encode the image ({' '.join(str(exc).split())[:120]})") from None
    if not ok:
        raise InputError(f"{path}: cannot encode the image as {path.suffix or '.png'}")
    with atomic_write(path) as fh:
        fh.write(buf.tobytes())


def read_image(path) -> np.ndarray:
    """A waterfall image as a 2-D grayscale array in its own sample type (``uint8``, ``uint16``;
    ``float32`` for a floating-point TIFF). Colour images are converted to gray."""
    import cv2

    path = Path(path)
    fmt, w, h = image_header(path)
    try:
        raw = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if fmt == "PNG":
        check_png(path, raw)
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)   # no WARN lines of its own
    try:
        img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        img = None
    finally:
        cv2.utils.logging.setLogLevel(level)
    if img is None or img.size == 0:
        raise FormatError(f"{path}: {fmt} image could not be decoded (corrupt or unsupported)")
    if img.ndim == 3:
        c = img.shape[2]
        if c == 1 or c == 2:                     # gray, gray + alpha
            img = img[:, :, 0]
        elif c in (3, 4):
            try:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if c == 3 else cv2.COLOR_BGRA2GRAY)
            except cv2.error:
                img = img[:, :, :3].astype(np.float32) @ np.array([0.114, 0.587, 0.299], dtype=np.float32)
        else:
            raise FormatError(f"{path}: {fmt} image with {c} channels")
    elif img.ndim != 2:
        raise FormatError(f"{path}: {fmt} image of {img.ndim} dimensions")
    if img.dtype in (np.uint8, np.uint16):
        return np.ascontiguousarray(img)
    if img.dtype.kind == "f":
        return np.ascontiguousarray(img, dtype=np.float32)
    raise FormatError(f"{path}: {fmt} image of {img.dtype} samples (sonarkit reads 8- and 16-bit and float images)")
