"""Image files (sonarkit.io.image): PNGs written through Python's file I/O and checked whole before
they are decoded."""

from __future__ import annotations

import os
import zlib

import numpy as np
import pytest

from sonarkit.core.errors import FormatError
from sonarkit.io.image import check_png, read_image, write_image


def _picture(h=60, w=80, seed=0):
    return (np.random.default_rng(seed).random((h, w)) * 255).astype(np.uint8)


def test_write_image_takes_a_name_that_is_not_utf8(tmp_path):
    """cv2.imwrite crashed the process (a segmentation fault, exit 139) on such a name."""
    if os.name != "posix":
        pytest.skip("file names are bytes on POSIX only")
    img = _picture()
    p = tmp_path / os.fsdecode(b"frame_\xff.png")
    write_image(p, img)
    assert os.fsencode(p.name) in os.listdir(os.fsencode(tmp_path))
    np.testing.assert_array_equal(read_image(p), img)
    write_image(tmp_path / "w.tif", img.astype(np.uint16) * 200)
    assert read_image(tmp_path / "w.tif").dtype == np.uint16


def test_damaged_pngs_are_one_line_of_ours_and_no_libpng_noise(tmp_path, capfd):
    img = _picture()
    p = tmp_path / "good.png"
    write_image(p, img)
    raw = p.read_bytes()
    check_png(p, raw)                                         # whole: no error
    cut = tmp_path / "cut.png"
    cut.write_bytes(raw[:len(raw) // 2])
    bad = bytearray(raw)
    bad[len(raw) // 2] ^= 0xFF                                # inside the IDAT chunk
    crc = tmp_path / "crc.png"
    crc.write_bytes(bytes(bad))
    with pytest.raises(FormatError, match=r"cut\.png: PNG cut short"):
        read_image(cut)
    with pytest.raises(FormatError, match=r"crc\.png: damaged PNG: the CRC of its 'IDAT' chunk"):
        read_image(crc)
    assert "libpng" not in capfd.readouterr().err
    # an ancillary chunk with a wrong CRC is skipped, as libpng skips it
    text = b"tEXt" + b"Comment\x00hello"
    chunk = len(text[4:]).to_bytes(4, "big") + text + ((zlib.crc32(text) ^ 1) & 0xFFFFFFFF).to_bytes(4, "big")
    anc = tmp_path / "anc.png"
    anc.write_bytes(raw[:33] + chunk + raw[33:])              # after the signature and IHDR
    np.testing.assert_array_equal(read_image(anc), img)


def test_fls_classify_into_a_folder_whose_name_is_not_utf8(tmp_path):
    """The label PNGs of ``fls classify`` (and the side-scan PNGs) go through write_image: a
    non-UTF-8 output name had crashed the process with no error line, leaving its staging folder;
    and the summary line naming the folder is written back as the bytes given, even where the
    locale's streams are strict (forced here), instead of a traceback after the work was done."""
    if os.name != "posix":
        pytest.skip("file names are bytes on POSIX only")
    import subprocess
    import sys

    frame = tmp_path / "f.png"
    write_image(frame, _picture(120, 160))
    out = os.path.join(os.fsencode(tmp_path), b"out_\xff")
    env = dict(os.environ, PYTHONIOENCODING="utf-8:strict")
    r = subprocess.run([sys.executable, "-m", "sonarkit.cli", "fls", "classify", os.fsencode(frame), "--out", out],
                       capture_output=True, env=env, timeout=120)
    assert r.returncode == 0 and b"Traceback" not in r.stderr, r.stderr[-400:]
    assert b"out_\xff" in r.stdout
    names = os.listdir(out)
    assert b"frames.json" in names and any(n.endswith(b".png") for n in names)
    assert not [n for n in os.listdir(os.fsencode(tmp_path)) if n.startswith(b".sonarkit")]
