"""The data model of forward-looking multibeam sonar frames (document E).

One ping of a forward-looking sonar (BlueView, Oculus, ARIS, Gemini) is a fan of beams fired at
once. Every FLS reader returns :class:`FLSFrame`: the frame in **polar** form, one row per beam
(bearings ascending, port to starboard, in the :mod:`sonarkit.core.geometry` convention: bearing 0
straight ahead, positive to starboard, radians), one column per range bin (near to far). This is
the layout of the source document's polar images (a row per angle: "a histogram was created for
every angle", Sec. III.A) and the one its background, pulse and modem models work in; the ground
model works in the Cartesian image of :func:`fan_to_cartesian`.

A frame remembers how its polar cells sit in the picture it was read from
(:class:`InputGeometry`), so that results (obstacle boxes) can be reported in the input image's own
pixels whatever the layout was.

Units: metres, radians inside. A frame without known geometry (an image with no sidecar) has
``units == "px"``: its "ranges" are pixel rows and its bearings an evenly spread nominal fan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional

import numpy as np

from .model import CartesianImage

__all__ = ["InputGeometry", "FLSFrame", "fan_to_cartesian", "cartesian_tables"]


@dataclass(frozen=True)
class InputGeometry:
    """Where polar cell (beam ``i``, bin ``j``) lies in the input picture.

    ``kind``:

    * ``"polar_beam_rows"``: the input is polar with one row per beam and one column per bin
      (our own layout; the identity);
    * ``"polar_range_rows"``: the input is polar with one row per range bin and one column per
      beam (Oculus, Gemini and most viewers); ``far_at_top`` says whether row 0 is the far end,
      ``port_at_left`` whether column 0 is the port-most beam;
    * ``"fan"``: the input is a fan-shaped (Cartesian) picture with the fan's apex at pixel
      ``apex_px = (col, row)``, forward up the picture, ``px_per_m`` pixels a metre.

    ``shape`` is the input picture's ``(rows, cols)``.
    """

    kind: str = "polar_beam_rows"
    shape: tuple = (0, 0)
    far_at_top: bool = True
    port_at_left: bool = True
    apex_px: tuple = (0.0, 0.0)
    px_per_m: float = 1.0

    def to_input_px(self, frame: "FLSFrame", beam_idx, bin_idx):
        """Input-picture ``(col, row)`` (float pixel coordinates, centres at .5 offsets removed:
        pixel ``k`` spans ``[k, k+1)``) of fractional polar cells ``(beam_idx, bin_idx)``."""
        bi = np.asarray(beam_idx, dtype=float)
        ri = np.asarray(bin_idx, dtype=float)
        nb, nr = frame.polar.shape
        if self.kind == "polar_beam_rows":
            return ri + 0.5, bi + 0.5
        if self.kind == "polar_range_rows":
            col = bi if self.port_at_left else (nb - 1 - bi)
            row = (nr - 1 - ri) if self.far_at_top else ri
            return col + 0.5, row + 0.5
        if self.kind == "fan":
            b = np.interp(bi, np.arange(nb), frame.bearings)
            r = np.interp(ri, np.arange(nr), frame.ranges)
            return (self.apex_px[0] + r * np.sin(b) * self.px_per_m,
                    self.apex_px[1] - r * np.cos(b) * self.px_per_m)
        raise ValueError(f"unknown input geometry {self.kind!r}")


@dataclass
class FLSFrame:
    """One forward-looking sonar frame.

    ``polar`` (n_beams, n_bins) float32 intensities (the instrument's counts, 0 where no data);
    ``bearings`` (n_beams,) radians ascending; ``ranges`` (n_bins,) the bin centres, metres (pixel
    rows when ``units == "px"``); ``time_s`` NaN when unknown; ``index`` the frame's position in
    its source; ``source`` the file's name; ``geometry`` how the cells map to the input picture;
    ``extra``: instrument fields kept as read (gain, frequency, sound speed, ...).
    """

    polar: np.ndarray
    bearings: np.ndarray
    ranges: np.ndarray
    time_s: float = math.nan
    index: int = 0
    source: str = ""
    units: str = "m"
    geometry: InputGeometry = field(default_factory=InputGeometry)
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.polar = np.asarray(self.polar, dtype=np.float32)
        self.bearings = np.asarray(self.bearings, dtype=float)
        self.ranges = np.asarray(self.ranges, dtype=float)
        if self.polar.ndim != 2:
            raise ValueError("FLSFrame.polar must be 2-D (beams x range bins)")
        nb, nr = self.polar.shape
        if self.bearings.shape != (nb,):
            raise ValueError(f"FLSFrame: {len(self.bearings)} bearings for {nb} beams")
        if self.ranges.shape != (nr,):
            raise ValueError(f"FLSFrame: {len(self.ranges)} ranges for {nr} bins")
        if nb > 1 and np.any(np.diff(self.bearings) <= 0):
            raise ValueError("FLSFrame: bearings must be strictly ascending (port to starboard)")
        if self.geometry.shape == (0, 0):
            self.geometry = InputGeometry(kind=self.geometry.kind, shape=(nb, nr))

    @property
    def n_beams(self) -> int:
        return int(self.polar.shape[0])

    @property
    def n_bins(self) -> int:
        return int(self.polar.shape[1])

    @property
    def bin_length(self) -> float:
        return float(self.ranges[1] - self.ranges[0]) if self.n_bins > 1 else 1.0

    @property
    def fov(self) -> float:
        """Field of view, radians (beam centre to beam centre plus one beam step)."""
        if self.n_beams < 2:
            return 0.0
        return float(self.bearings[-1] - self.bearings[0]) * self.n_beams / (self.n_beams - 1)

    @property
    def range_max(self) -> float:
        return float(self.ranges[-1] + self.bin_length / 2)

    @property
    def range_min(self) -> float:
        return float(self.ranges[0] - self.bin_length / 2)

    def with_polar(self, polar: np.ndarray) -> "FLSFrame":
        """The same frame with other polar intensities (same shape)."""
        return FLSFrame(polar=polar, bearings=self.bearings, ranges=self.ranges, time_s=self.time_s,
                        index=self.index, source=self.source, units=self.units,
                        geometry=self.geometry, extra=dict(self.extra))

    def to_input_px(self, beam_idx, bin_idx):
        return self.geometry.to_input_px(self, beam_idx, bin_idx)


@lru_cache(maxsize=16)
def cartesian_tables(bearing_key: bytes, r0: float, dr: float, n_bins: int, height_px: int):
    """cv2.remap tables from a fan's Cartesian raster to its polar image (rows = beams).

    The raster covers ``x`` (forward) from 0 to the far range, ``height_px`` rows, forward up,
    and ``y`` (starboard) across the fan; square pixels. Returns ``map_col`` (bin index),
    ``map_row`` (beam index), -1 outside the fan, and the :class:`CartesianImage` frame fields
    ``(resolution, x_max, y_min)``.
    """
    bearings = np.frombuffer(bearing_key, dtype=float)
    nb = len(bearings)
    r_max = r0 + dr * n_bins
    res = r_max / height_px
    step = float(np.median(np.diff(bearings))) if nb > 1 else 0.0
    b_lo, b_hi = bearings[0] - step / 2, bearings[-1] + step / 2
    y_extent = max(abs(r_max * math.sin(min(max(abs(b_lo), abs(b_hi)), math.pi / 2))), res)
    if max(abs(b_lo), abs(b_hi)) > math.pi / 2:
        y_extent = r_max
    n_cols = int(math.ceil(2 * y_extent / res))
    y_min = -n_cols * res / 2
    rows, cols = np.mgrid[0:height_px, 0:n_cols].astype(np.float64)
    x = r_max - (rows + 0.5) * res
    y = y_min + (cols + 0.5) * res
    r = np.hypot(x, y)
    b = np.arctan2(y, x)
    frac = np.interp(b, bearings, np.arange(nb, dtype=float), left=np.nan, right=np.nan) if nb > 1 \
        else np.zeros_like(b)
    frac = np.where(np.isnan(frac) & (b >= b_lo) & (b < bearings[0]), 0.0, frac)
    frac = np.where(np.isnan(frac) & (b <= b_hi) & (b > bearings[-1]), nb - 1.0, frac)
    map_col = ((r - r0) / dr - 0.5).astype(np.float32)
    outside = np.isnan(frac) | (r > r_max) | (r < r0)
    map_row = np.where(outside, -1, frac).astype(np.float32)
    map_col[outside] = -1
    return map_col, map_row, (float(res), float(r_max), float(y_min))


def fan_to_cartesian(frame: FLSFrame, polar: Optional[np.ndarray] = None, height_px: int = 333,
                     interpolation: str = "linear") -> CartesianImage:
    """The frame (or ``polar``, an array of the frame's shape: a score or label image) as a
    top-down Cartesian raster ``height_px`` rows high: forward up, starboard right, the apex at
    the bottom centre. The default height is the BlueView's Cartesian image (document E, Sec. I:
    462 x 333). Pixels outside the fan are 0. Tables are cached per geometry."""
    import cv2

    src = frame.polar if polar is None else polar
    geom = (np.ascontiguousarray(frame.bearings, dtype=float).tobytes(), frame.range_min, frame.bin_length,
            frame.n_bins, int(height_px))                  # the tables' cache key
    map_col, map_row, (res, x_max, y_min) = cartesian_tables(*geom)
    interp = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}[interpolation]
    s = np.ascontiguousarray(src)
    if s.dtype not in (np.float32, np.uint8, np.uint16, np.int16):
        s = s.astype(np.float32)
    if interp == cv2.INTER_NEAREST and s.ndim == 2 and s.shape == frame.polar.shape and s.size < 1 << 24:
        # nearest: a gather through the cached table of each pixel's polar cell (cv2.remap's own
        # choice, found once by remapping the cells' indices), no per-frame remap
        idx = _nearest_index(*geom)
        flat = np.empty(s.size + 1, s.dtype)
        flat[:-1] = s.ravel()
        flat[-1] = 0
        out = flat[idx]
    elif interp == cv2.INTER_LINEAR:
        # the tables in cv2's fixed-point form, converted once (cv2.remap converts float tables to
        # it block by block on every call: the same output)
        m1, m2 = _fixed_tables(*geom)
        out = cv2.remap(s, m1, m2, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    else:
        out = cv2.remap(s, map_col, map_row, interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return CartesianImage(image=out, resolution=res, x_max=x_max, y_min=y_min)


@lru_cache(maxsize=16)
def _fixed_tables(bearing_key: bytes, r0: float, dr: float, n_bins: int, height_px: int):
    """:func:`cartesian_tables`' maps as ``cv2.convertMaps`` gives them for a bilinear remap
    (CV_16SC2 cells and their interpolation-table indices), read-only."""
    import cv2

    map_col, map_row, _ = cartesian_tables(bearing_key, r0, dr, n_bins, height_px)
    m1, m2 = cv2.convertMaps(map_col, map_row, cv2.CV_16SC2)
    m1.setflags(write=False)
    m2.setflags(write=False)
    return m1, m2


@lru_cache(maxsize=16)
def _nearest_index(bearing_key: bytes, r0: float, dr: float, n_bins: int, height_px: int) -> np.ndarray:
    """For every Cartesian pixel the flat index of the polar cell ``cv2.remap(..., INTER_NEAREST)``
    takes (``n_beams * n_bins``: outside, the border's 0): the remap of the cells' own indices
    (float32, exact below 2**24)."""
    import cv2

    map_col, map_row, _ = cartesian_tables(bearing_key, r0, dr, n_bins, height_px)
    nb = len(np.frombuffer(bearing_key, dtype=float))
    cells = np.arange(nb * n_bins, dtype=np.float32).reshape(nb, n_bins)
    got = cv2.remap(cells, map_col, map_row, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1)
    idx = np.where(got < 0, nb * n_bins, got).astype(np.intp)
    idx.setflags(write=False)
    return idx


# Per-pixel classes of a classified frame (and of a simulation's ground truth). Colours follow the
# source document's Figure 31 (green background, red ground, blue pulse noise, black unknown
# object); it shows no modem colour, so modem is yellow, and cells outside the fan are grey.
LABELS = {"none": 0, "background": 1, "modem": 2, "pulse": 3, "ground": 4, "obstacle": 5}
LABEL_COLOURS = {0: (128, 128, 128), 1: (0, 170, 0), 2: (230, 200, 0), 3: (0, 60, 230), 4: (220, 0, 0),
                 5: (0, 0, 0)}
__all__ += ["LABELS", "LABEL_COLOURS"]
