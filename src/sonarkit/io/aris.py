"""Sound Metrics ARIS recordings (``.aris``): the frames of an ARIS Explorer 1200 / 1800 / 3000.

Layout (established from Sound Metrics' public ARIS file SDK, ``type-definitions/C/FileHeader.h``,
``FrameHeader.h`` and ``docs/understanding-aris-data.md``, and checked on the SDK's own
``sample.aris``, an ARIS 1200 with the telephoto lens; our own code, nothing copied),
little-endian:

* a 1024-byte file header: ``u32 version`` (0x05464444, the bytes "DDF" 5), ``u32 frame count``
  (not trusted: the frames are counted from the file's size), ...;
* frames, each a 1024-byte frame header and ``beams x samples`` uint8 samples, range-major (one
  row of ``beams`` samples per range sample, beam 0 the starboard-most). Fields read (offsets in
  the frame header):

  ====  =====  ==========================================================================
  +0    u32    frame index          +4    u64  frame time (microseconds since the epoch)
  +12   u32    version (0x05464444, checked on every frame)
  +224  f32    water temperature (C)
  +436  u32    ping mode (1-2: 48 beams, 3-5: 96, 6-8: 64, 9-12: 128)
  +444  u32    pulse width (us)     +452  u32  sample period (us)
  +460  f32    frame rate (1/s)     +464  f32  sound speed (m/s)
  +468  u32    samples per beam     +476  u32  sample start delay (us)
  +480  u32    telephoto lens (0/1) +484  u32  system type (0: 1800, 1: 3000, 2: 1200)
  +516  u32    samples reordered (1: the range-major layout above; 0: the sonar's own order,
               which this reader does not undo and refuses)
  ====  =====  ==========================================================================

Geometry: ranges from the timing, ``c / 2 (delay + n period)`` (the SDK's window-start and
-length floats assume 1450 m/s in the sample file); bearings from our own model of the lens'
beam centres: an odd quintic in the beam's centred index, fitted to the SDK's published beam
tables per system, beam count and lens (:data:`BEAM_MODELS`; within 0.003-0.063 degrees of them),
negated so that starboard is positive (our convention; ARIS' beam 0 is starboard-most). A
configuration the tables do not cover (a 3000 with the telephoto lens) spreads its beams evenly
over the nearest table's span, with a warning. ``polar`` rows run port to starboard; the input
picture is the stored array (``polar_range_rows``, near range in row 0, starboard at the left).

Robustness: the frame size is checked against the file before anything is allocated; a frame
whose version field is wrong is skipped (the frames are of one size, so the next starts where it
would), a cut-short last frame dropped, each with one :class:`~sonarkit.core.TruncatedDataWarning`;
a file that is not an ARIS recording is a :class:`~sonarkit.core.FormatError`.
"""

from __future__ import annotations

import math
import mmap
import struct
import warnings
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

from ..core.errors import FormatError, InputError, TruncatedDataWarning
from ..core.fls import FLSFrame, InputGeometry

__all__ = ["read_aris", "write_aris", "sniff_aris", "beam_angles_deg", "BEAM_MODELS", "ARIS_VERSION"]

ARIS_VERSION = 0x05464444
FILE_HEADER = 1024
FRAME_HEADER = 1024
MAX_BEAMS = 256
MAX_SAMPLES = 1 << 14
SYSTEMS = {0: "ARIS 1800", 1: "ARIS 3000", 2: "ARIS 1200"}
#: ping mode -> beams
PING_MODE_BEAMS = {1: 48, 2: 48, 3: 96, 4: 96, 5: 96, 6: 64, 7: 64, 8: 64, 9: 128, 10: 128, 11: 128, 12: 128}
#: (system type, beams, telephoto) -> coefficients (c0, c1, c3, c5) of the beam centre in degrees
#: (ARIS' sign: beam 0 negative, starboard) at u = (b - (N - 1) / 2) / ((N - 1) / 2): ours, fitted
#: to the SDK's beam-width tables (max deviation from them in the comment)
BEAM_MODELS = {
    (1, 128, False): (0.0, 15.10114, -0.55986, 0.20339),      # 0.063 deg
    (1, 64, False): (0.0, 15.08149, -0.50004, 0.15445),       # 0.063
    (0, 96, False): (0.0256, 16.32223, -3.26224, 0.75693),    # 0.042
    (0, 48, False): (0.0, 16.09012, -3.33076, 0.81952),       # 0.009 (the 1800 and 1200 tables agree)
    (2, 48, False): (0.0, 16.09012, -3.33076, 0.81952),       # 0.009
    (0, 96, True): (0.0, 7.59121, -0.12489, -0.04879),        # 0.003
    (0, 48, True): (0.0, 7.1003, -0.52332, 0.17011),          # 0.025
    (2, 48, True): (0.0, 7.1003, -0.52332, 0.17011),          # 0.025
}
_FH = struct.Struct("<II")                       # file header: version, frame count
_F = {"index": (0, "<I"), "time_us": (4, "<Q"), "version": (12, "<I"), "temperature_c": (224, "<f"),
      "ping_mode": (436, "<I"), "pulse_width_us": (444, "<I"), "sample_period_us": (452, "<I"),
      "frame_rate": (460, "<f"), "sound_speed": (464, "<f"), "samples": (468, "<I"),
      "start_delay_us": (476, "<I"), "telephoto": (480, "<I"), "system_type": (484, "<I"),
      "reordered": (516, "<I")}


def _field(buf, base: int, name: str):
    off, fmt = _F[name]
    return struct.unpack_from(fmt, buf, base + off)[0]


def sniff_aris(head: bytes) -> bool:
    """Does a file starting with ``head`` look like an ARIS recording (its version at 0)?"""
    return len(head) >= 4 and struct.unpack_from("<I", head, 0)[0] == ARIS_VERSION


def beam_angles_deg(system_type: int, n_beams: int, telephoto: bool = False) -> tuple[np.ndarray, bool]:
    """``(angles, modelled)``: each beam's centre in degrees, ARIS' sign (beam 0 negative:
    starboard), from :data:`BEAM_MODELS`; ``modelled`` False when the configuration has no model and
    the beams are spread evenly over the nearest one's span (or +-14 degrees)."""
    key = (int(system_type), int(n_beams), bool(telephoto))
    u = (np.arange(n_beams) - (n_beams - 1) / 2) / max((n_beams - 1) / 2, 1)
    c = BEAM_MODELS.get(key)
    if c is not None:
        return c[0] + c[1] * u + c[2] * u ** 3 + c[3] * u ** 5, True
    near = [k for k in BEAM_MODELS if k[2] == bool(telephoto)] or list(BEAM_MODELS)
    k = min(near, key=lambda k: (k[0] != key[0], abs(k[1] - key[1])))
    span = sum(BEAM_MODELS[k][1:])                               # the model's edge, u = 1
    return span * u, False


def read_aris(path, **_options) -> Iterator[FLSFrame]:
    """The frames of an ARIS recording, in file order (see the module docstring)."""
    path = Path(path)
    from .base import open_recording

    with open_recording(path, "an ARIS recording") as fh:
        import os

        size = os.fstat(fh.fileno()).st_size
        if size < FILE_HEADER + FRAME_HEADER:
            raise FormatError(f"{path}: not an ARIS recording ({size} bytes: shorter than its two headers)")
        buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            yield from _frames(path, buf, size)
        finally:
            try:
                buf.close()
            except BufferError:
                pass


def _frames(path: Path, buf, size: int) -> Iterator[FLSFrame]:
    if _FH.unpack_from(buf, 0)[0] != ARIS_VERSION:
        raise FormatError(f"{path}: not an ARIS recording (no ARIS version 0x05464444 at byte 0)")
    f0 = FILE_HEADER
    if _field(buf, f0, "version") != ARIS_VERSION:
        raise FormatError(f"{path}: not a readable ARIS recording (the first frame's header has no ARIS version)")
    n_b = PING_MODE_BEAMS.get(int(_field(buf, f0, "ping_mode")))
    n_s = int(_field(buf, f0, "samples"))
    if n_b is None:
        raise FormatError(f"{path}: ARIS ping mode {_field(buf, f0, 'ping_mode')} (known: 1-12)")
    if not 1 <= n_s <= MAX_SAMPLES:
        raise FormatError(f"{path}: ARIS frame of {n_s} samples a beam (at most {MAX_SAMPLES})")
    if _field(buf, f0, "reordered") == 0:
        raise FormatError(f"{path}: ARIS samples in the sonar's own order (not reordered): not read")
    frame_size = FRAME_HEADER + n_b * n_s
    n_frames = (size - FILE_HEADER) // frame_size
    if n_frames == 0:
        raise FormatError(f"{path}: ARIS recording cut short inside its first frame")
    system, tele = int(_field(buf, f0, "system_type")), bool(_field(buf, f0, "telephoto"))
    angles, modelled = beam_angles_deg(system, n_b, tele)
    if not modelled:
        warnings.warn(f"{path}: no beam model for {SYSTEMS.get(system, system)} with {n_b} beams"
                      f"{' and the telephoto lens' if tele else ''}: the beams are spread evenly")
    bearings = np.deg2rad(-angles[::-1])                  # ours: port first, starboard positive
    problem: Optional[str] = None
    index = 0
    for k in range(n_frames):
        base = FILE_HEADER + k * frame_size
        if _field(buf, base, "version") != ARIS_VERSION or int(_field(buf, base, "samples")) != n_s \
                or PING_MODE_BEAMS.get(int(_field(buf, base, "ping_mode"))) != n_b:
            problem = problem or f"a damaged frame header at byte {base}"
            continue
        c = float(_field(buf, base, "sound_speed"))
        period = float(_field(buf, base, "sample_period_us"))
        delay = float(_field(buf, base, "start_delay_us"))
        if not (1300.0 < c < 1700.0 and 0 < period < 1e4 and 0 <= delay < 1e6):
            problem = problem or f"a frame of implausible timing at byte {base}"
            continue
        ranges = 0.5 * c * (delay + period * np.arange(n_s)) * 1e-6
        img = np.frombuffer(buf, np.uint8, n_b * n_s, base + FRAME_HEADER).reshape(n_s, n_b)
        t = _field(buf, base, "time_us")
        extra = {"system": SYSTEMS.get(system, str(system)), "telephoto": tele, "beam_model": modelled,
                 "frame_index": int(_field(buf, base, "index")), "sound_speed": c,
                 "sample_period_us": period, "start_delay_us": delay,
                 "pulse_width_us": int(_field(buf, base, "pulse_width_us")),
                 "frame_rate": float(_field(buf, base, "frame_rate")),
                 "temperature_c": float(_field(buf, base, "temperature_c"))}
        yield FLSFrame(polar=np.ascontiguousarray(img.T[::-1], dtype=np.float32), bearings=bearings.copy(),
                       ranges=ranges, time_s=float(t) * 1e-6 if 0 < t < 1e17 else math.nan, index=index,
                       source=path.name, units="m",
                       geometry=InputGeometry("polar_range_rows", shape=(n_s, n_b), far_at_top=False,
                                              port_at_left=False),
                       extra=extra)
        index += 1
    rest = size - FILE_HEADER - n_frames * frame_size
    if rest:
        problem = problem or f"a frame cut short at byte {FILE_HEADER + n_frames * frame_size} ({rest} bytes)"
    if index == 0:
        raise FormatError(f"{path}: no readable ARIS frame ({problem})")
    if problem is not None:
        warnings.warn(TruncatedDataWarning(f"{path}: truncated or corrupt ARIS recording: {problem}; "
                                           f"{index} frame(s) read"))


def write_aris(path, frames: Sequence[FLSFrame], system_type: int = 1, telephoto: bool = False,
               sound_speed: float = 1480.0, t0_s: float = 1.7e9) -> None:
    """Write ``frames`` (uint8 counts, equally spaced ranges, beams as :func:`beam_angles_deg`
    gives them for the configuration, port first) as an ARIS recording (for tests and simulated
    data; the header fields the reader ignores are left at 0)."""
    from .base import atomic_write

    modes = {48: 1, 96: 3, 64: 6, 128: 9}
    out = bytearray(FILE_HEADER)
    struct.pack_into("<II", out, 0, ARIS_VERSION, len(frames))
    for i, fr in enumerate(frames):
        n_b, n_s = fr.polar.shape
        if n_b not in modes:
            raise InputError(f"{path}: an ARIS frame has 48, 64, 96 or 128 beams, not {n_b}")
        dr = float(fr.ranges[1] - fr.ranges[0]) if n_s > 1 else 0.01
        period = 2.0 * dr / sound_speed * 1e6
        delay = 2.0 * float(fr.ranges[0]) / sound_speed * 1e6
        h = bytearray(FRAME_HEADER)
        vals = {"index": i, "time_us": int(round((t0_s + (fr.time_s if math.isfinite(fr.time_s) else i)) * 1e6)),
                "version": ARIS_VERSION, "temperature_c": 12.0, "ping_mode": modes[n_b], "pulse_width_us": 10,
                "sample_period_us": int(round(period)), "frame_rate": 10.0, "sound_speed": sound_speed,
                "samples": n_s, "start_delay_us": int(round(delay)), "telephoto": int(bool(telephoto)),
                "system_type": int(system_type), "reordered": 1}
        for k, v in vals.items():
            off, fmt = _F[k]
            struct.pack_into(fmt, h, off, v)
        # (samples, beams), the starboard-most beam first
        data = np.clip(np.rint(np.asarray(fr.polar)[::-1].T), 0, 255).astype(np.uint8)
        out += h + data.tobytes()
    with atomic_write(path) as fh:
        fh.write(bytes(out))
