"""Forward-looking sonar frames as image files (PNG, JPEG, TIFF, BMP; 8- or 16-bit or float),
polar or fan-shaped, with their geometry in a small sidecar JSON.

The image is read by :func:`sonarkit.io.image.read_image` (header checked before decoding,
colour to gray). Its geometry comes from the first sidecar found of:

1. ``FRAME.png.json`` beside the frame;
2. ``geometry.json`` in the frame's folder;
3. the sidecars shipped in the package (``sonarkit/data/fls/sidecars/``): ``FRAME.png.json`` by
   the file's name, then the glob patterns of its ``patterns.json`` (``{"patterns":
   [{"glob": "marine-debris-aris3k-*.png", "sidecar": "aris3k-watertank.json"}]}``), so that the
   published samples need no file written beside them.

A ``sidecar=`` argument (a path or a dict) overrides the search.

Sidecar keys (one JSON object; unknown keys are refused to catch typos, except ``note``,
``source``, ``sonar``, ``assumptions`` and keys starting with ``_``):

``layout`` (required)
    ``"polar"``: the picture is the polar image; ``"fan"``: a fan-shaped (Cartesian) picture.
``fov_deg``
    the field of view, degrees (0 < fov <= 360); required unless ``bearings_deg`` is given.
``range_min_m`` (default 0), ``range_max_m`` (required)
    the ranges of the image's near and far edges, metres.
``apex_px`` (fan, required)
    ``[col, row]`` of the fan's apex (the sonar), in pixel coordinates where pixel ``k`` spans
    ``[k, k+1)``; may lie outside the picture. Forward is up the picture.
``px_per_m`` (fan, optional)
    the picture's scale; by default the far arc touches the top edge: ``apex_row / range_max_m``.
``bearings_deg`` (polar, optional)
    the beam centres in picture order (column 0 first, or row 0 first with ``range_axis:
    "cols"``), degrees, positive to starboard, strictly monotonic; by default evenly spread over
    ``fov_deg`` (beam centres at ``-fov/2 + (i + 0.5) fov / n``).
``range_axis`` (polar, default ``"rows"``)
    ``"rows"``: one picture row per range bin, one column per beam; ``"cols"``: one row per beam
    and one column per range bin (near range at column 0).
``far_at_top`` (polar with ``range_axis "rows"``, default true)
    row 0 is the far end of the range axis.
``port_at_left`` (polar, default true)
    column 0 (row 0 with ``range_axis "cols"``) is the port-most beam; ignored when
    ``bearings_deg`` is given (its order says it).
``n_beams``, ``n_bins`` (fan, optional)
    the resampled polar frame's size. By default one bin per picture pixel along the range
    (``round((range_max - range_min) px_per_m)``) and one beam per pixel of the far arc
    (``ceil(fov * range_max * px_per_m)``), each clamped to [8, 4096].

A fan picture is resampled to the polar frame with ``cv2.remap`` (bilinear; cells outside the
picture are 0); its :class:`~sonarkit.core.fls.InputGeometry` is ``"fan"`` with the apex and the
scale, so results map back to the picture's pixels. A polar picture is transposed/flipped only.

Without any sidecar a frame still runs, in pixel units (``units "px"``): the picture is taken as
polar with range along the rows, far at the top, port at the left, ``ranges`` the pixel rows
from the bottom (``j + 0.5``) and nominal bearings evenly spread over
:data:`NOMINAL_FOV_DEG`; one :class:`NoGeometryWarning` names the file.

Every sidecar problem is a one-line :class:`~sonarkit.core.InputError` naming the sidecar file
and the field.
"""

from __future__ import annotations

import fnmatch
import json
import math
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator, Optional, Union

import numpy as np

from ..core.errors import InputError
from ..core.fls import FLSFrame, InputGeometry
from .image import read_image

__all__ = ["IMAGE_EXTENSIONS", "NOMINAL_FOV_DEG", "NoGeometryWarning", "ImageGeometry",
           "read_image_frame", "read_image_frames", "find_sidecar", "load_sidecar", "parse_sidecar",
           "SHIPPED_SIDECARS"]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
#: the nominal field of view of a frame without geometry (degrees)
NOMINAL_FOV_DEG = 60.0
SHIPPED_SIDECARS = Path(__file__).resolve().parents[1] / "data" / "fls" / "sidecars"
_KEYS = {"layout", "fov_deg", "range_min_m", "range_max_m", "apex_px", "px_per_m", "bearings_deg",
         "range_axis", "far_at_top", "port_at_left", "n_beams", "n_bins"}
_FREE = {"note", "source", "sonar", "assumptions"}
MAX_SIDECAR_BYTES = 1 << 20


class NoGeometryWarning(UserWarning):
    """An FLS image without a sidecar: read in pixel units with nominal bearings."""


@dataclass(frozen=True)
class ImageGeometry:
    """A validated sidecar (see the module docstring); ``origin`` is where it was read from."""

    layout: str
    range_max_m: float
    range_min_m: float = 0.0
    fov_deg: Optional[float] = None
    apex_px: Optional[tuple] = None
    px_per_m: Optional[float] = None
    bearings_deg: Optional[tuple] = None
    range_axis: str = "rows"
    far_at_top: bool = True
    port_at_left: bool = True
    n_beams: Optional[int] = None
    n_bins: Optional[int] = None
    origin: str = ""


def _num(where: str, d: dict, key: str, lo: float = -math.inf, hi: float = math.inf,
         lo_open: bool = False, default=None, required: bool = False):
    if key not in d:
        if required:
            raise InputError(f"{where}: sidecar field '{key}' is missing")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{where}: sidecar field '{key}' must be a finite number, not {json.dumps(v)[:40]}")
    if v < lo or (lo_open and v == lo) or v > hi:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        raise InputError(f"{where}: sidecar field '{key}' = {v:g} is outside {rng}")
    return float(v)


def _bool(where: str, d: dict, key: str, default: bool) -> bool:
    if key not in d:
        return default
    if not isinstance(d[key], bool):
        raise InputError(f"{where}: sidecar field '{key}' must be true or false")
    return d[key]


def _int(where: str, d: dict, key: str):
    if key not in d:
        return None
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int) or not 2 <= v <= 4096:
        raise InputError(f"{where}: sidecar field '{key}' must be an integer from 2 to 4096")
    return v


def parse_sidecar(d, where: str = "sidecar") -> ImageGeometry:
    """Validate a sidecar's JSON object; ``where`` (the file) names it in errors."""
    if not isinstance(d, dict):
        raise InputError(f"{where}: a sidecar must be a JSON object")
    unknown = sorted(k for k in d if k not in _KEYS and k not in _FREE and not str(k).startswith("_"))
    if unknown:
        raise InputError(f"{where}: unknown sidecar field '{unknown[0]}' (known: {', '.join(sorted(_KEYS))})")
    layout = d.get("layout")
    if layout not in ("polar", "fan"):
        raise InputError(f"{where}: sidecar field 'layout' must be \"polar\" or \"fan\", not "
                         f"{json.dumps(layout)[:40]}")
    r_max = _num(where, d, "range_max_m", 0.0, 1e5, lo_open=True, required=True)
    r_min = _num(where, d, "range_min_m", 0.0, 1e5, default=0.0)
    if r_min >= r_max:
        raise InputError(f"{where}: sidecar field 'range_min_m' ({r_min:g}) must be below range_max_m ({r_max:g})")
    bearings = None
    if "bearings_deg" in d:
        if layout != "polar":
            raise InputError(f"{where}: sidecar field 'bearings_deg' is for the polar layout only")
        b = d["bearings_deg"]
        if not isinstance(b, list) or len(b) < 2 or len(b) > 8192 or \
                not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in b):
            raise InputError(f"{where}: sidecar field 'bearings_deg' must be a list of at least 2 finite numbers")
        a = np.asarray(b, dtype=float)
        dd = np.diff(a)
        if not (np.all(dd > 0) or np.all(dd < 0)):
            raise InputError(f"{where}: sidecar field 'bearings_deg' must be strictly monotonic")
        if np.any(np.abs(a) > 180):
            raise InputError(f"{where}: sidecar field 'bearings_deg' has values beyond +-180 degrees")
        bearings = tuple(float(x) for x in a)
    fov = _num(where, d, "fov_deg", 0.0, 360.0, lo_open=True, required=bearings is None)
    apex = None
    ppm = None
    if layout == "fan":
        if "apex_px" not in d:
            raise InputError(f"{where}: sidecar field 'apex_px' is missing (required for a fan)")
        a = d["apex_px"]
        if not isinstance(a, list) or len(a) != 2 or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and abs(x) < 1e6
                for x in a):
            raise InputError(f"{where}: sidecar field 'apex_px' must be [col, row], two finite numbers")
        apex = (float(a[0]), float(a[1]))
        ppm = _num(where, d, "px_per_m", 0.0, 1e6, lo_open=True)
        if ppm is None and apex[1] <= 0:
            raise InputError(f"{where}: sidecar field 'px_per_m' is needed when the apex is not below the top edge")
        for k in ("range_axis", "far_at_top", "port_at_left"):
            if k in d:
                raise InputError(f"{where}: sidecar field '{k}' is for the polar layout only")
    else:
        for k in ("apex_px", "px_per_m", "n_beams", "n_bins"):
            if k in d:
                raise InputError(f"{where}: sidecar field '{k}' is for the fan layout only")
    axis = d.get("range_axis", "rows")
    if axis not in ("rows", "cols"):
        raise InputError(f"{where}: sidecar field 'range_axis' must be \"rows\" or \"cols\"")
    if axis == "cols" and "far_at_top" in d:
        raise InputError(f"{where}: sidecar field 'far_at_top' applies to range_axis \"rows\" only")
    return ImageGeometry(layout=layout, range_max_m=r_max, range_min_m=r_min, fov_deg=fov, apex_px=apex,
                         px_per_m=ppm, bearings_deg=bearings, range_axis=axis,
                         far_at_top=_bool(where, d, "far_at_top", True),
                         port_at_left=_bool(where, d, "port_at_left", True),
                         n_beams=_int(where, d, "n_beams"), n_bins=_int(where, d, "n_bins"), origin=where)


def load_sidecar(path) -> ImageGeometry:
    """Read and validate a sidecar file."""
    from .base import read_small_text

    path = Path(path)
    text = read_small_text(path, "sidecar file", MAX_SIDECAR_BYTES)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: sidecar is not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise InputError(f"{path}: sidecar is nested too deeply") from None
    return parse_sidecar(d, str(path))


FAN_TOL_DEG = 1.5
FAN_TOL_SHARE = 0.015


def _shipped(name: str) -> Optional[Path]:
    p = SHIPPED_SIDECARS / (name + ".json")
    if p.is_file():
        return p
    idx = SHIPPED_SIDECARS / "patterns.json"
    if idx.is_file():
        try:
            pats = json.loads(idx.read_text(encoding="utf-8")).get("patterns", [])
        except (OSError, ValueError, AttributeError):
            return None
        for e in pats:
            if isinstance(e, dict) and fnmatch.fnmatchcase(name, str(e.get("glob", ""))):
                q = SHIPPED_SIDECARS / str(e.get("sidecar", ""))
                if q.is_file() and q.parent == SHIPPED_SIDECARS:
                    return q
    return None


def find_sidecar(path) -> Optional[Path]:
    """The sidecar that applies to image ``path`` (beside it, its folder's ``geometry.json``, the
    shipped set by name), or None."""
    path = Path(path)
    for p in (path.with_name(path.name + ".json"), path.with_name("geometry.json")):
        if p.is_file():
            return p
    return _shipped(path.name)


def _clamp(n: float) -> int:
    return int(min(max(n, 8), 4096))


def _polar_frame(img: np.ndarray, g: ImageGeometry, name: str) -> FLSFrame:
    h, w = img.shape
    if g.range_axis == "rows":
        n_beams, n_bins = w, h
        polar = img.T                                  # (cols, rows): beam x picture row
        if g.far_at_top:
            polar = polar[:, ::-1]
    else:
        n_beams, n_bins = h, w
        polar = img
    port_at_left = g.port_at_left
    if g.bearings_deg is not None:
        if len(g.bearings_deg) != n_beams:
            raise InputError(f"{g.origin}: sidecar field 'bearings_deg' has {len(g.bearings_deg)} entries for "
                             f"the {n_beams} beams of {name}")
        b = np.deg2rad(np.asarray(g.bearings_deg))
        port_at_left = bool(b[-1] > b[0])
        bearings = b if port_at_left else b[::-1]
    else:
        fov = math.radians(g.fov_deg)
        bearings = -fov / 2 + (np.arange(n_beams) + 0.5) * fov / n_beams
    if not port_at_left:
        polar = polar[::-1, :]
    if g.range_axis == "cols" and not port_at_left:
        raise InputError(f"{g.origin}: range_axis \"cols\" needs the port-most beam in row 0 of {name}")
    dr = (g.range_max_m - g.range_min_m) / n_bins
    ranges = g.range_min_m + (np.arange(n_bins) + 0.5) * dr
    kind = "polar_range_rows" if g.range_axis == "rows" else "polar_beam_rows"
    geom = InputGeometry(kind, shape=(h, w), far_at_top=g.far_at_top, port_at_left=port_at_left)
    return FLSFrame(polar=np.ascontiguousarray(polar, dtype=np.float32), bearings=bearings, ranges=ranges,
                    source=name, units="m", geometry=geom, extra={"sidecar": g.origin})


def _px_per_m(g: ImageGeometry) -> float:
    """A fan's scale: the sidecar's, or the far arc touching the top edge (``apex_row / range_max_m``)."""
    return g.px_per_m if g.px_per_m is not None else g.apex_px[1] / g.range_max_m


def _fan_frame(img: np.ndarray, g: ImageGeometry, name: str, n_beams=None, n_bins=None) -> FLSFrame:
    import cv2

    h, w = img.shape
    ac, ar = g.apex_px
    ppm = _px_per_m(g)
    fov = math.radians(g.fov_deg)
    nb = int(n_beams or g.n_beams or _clamp(math.ceil(fov * g.range_max_m * ppm)))
    nr = int(n_bins or g.n_bins or _clamp(round((g.range_max_m - g.range_min_m) * ppm)))
    bearings = -fov / 2 + (np.arange(nb) + 0.5) * fov / nb
    dr = (g.range_max_m - g.range_min_m) / nr
    ranges = g.range_min_m + (np.arange(nr) + 0.5) * dr
    rr = ranges[None, :] * ppm
    # picture coordinates (pixel k spans [k, k+1)) minus 0.5: remap samples at pixel centres
    map_x = (ac + rr * np.sin(bearings)[:, None] - 0.5).astype(np.float32)
    map_y = (ar - rr * np.cos(bearings)[:, None] - 0.5).astype(np.float32)
    src = img if img.dtype in (np.uint8, np.uint16, np.float32) else img.astype(np.float32)
    polar = cv2.remap(np.ascontiguousarray(src), map_x, map_y, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    geom = InputGeometry("fan", shape=(h, w), apex_px=(ac, ar), px_per_m=float(ppm))
    return FLSFrame(polar=polar.astype(np.float32), bearings=bearings, ranges=ranges, source=name, units="m",
                    geometry=geom, extra={"sidecar": g.origin})


def _pixel_frame(img: np.ndarray, name: str) -> FLSFrame:
    h, w = img.shape
    polar = img.T[:, ::-1]
    fov = math.radians(NOMINAL_FOV_DEG)
    bearings = -fov / 2 + (np.arange(w) + 0.5) * fov / w
    return FLSFrame(polar=np.ascontiguousarray(polar, dtype=np.float32), bearings=bearings,
                    ranges=np.arange(h) + 0.5, source=name, units="px",
                    geometry=InputGeometry("polar_range_rows", shape=(h, w), far_at_top=True, port_at_left=True),
                    extra={"sidecar": None})


def image_to_frame(img: np.ndarray, geometry: Optional[ImageGeometry], name: str,
                   n_beams: Optional[int] = None, n_bins: Optional[int] = None) -> FLSFrame:
    """An FLS frame of a 2-D picture array with the given geometry (None: pixel units, no warning)."""
    img = np.asarray(img)
    if img.ndim != 2 or min(img.shape) < 2:
        raise InputError(f"{name}: an FLS picture must be 2-D and at least 2 x 2, not {img.shape}")
    if geometry is None:
        return _pixel_frame(img, name)
    if geometry.layout == "fan":
        return _fan_frame(img, geometry, name, n_beams, n_bins)
    return _polar_frame(img, geometry, name)


class FanMismatchWarning(UserWarning):
    """A fan picture's own fan differs from its sidecar's."""


def _fan_check(img: np.ndarray, g: ImageGeometry, name: str, shared: bool, warn: bool) -> ImageGeometry:
    """A fan sidecar checked against the fan measured on the picture (:func:`measure_fan`). When
    they differ (field of view by more than ``FAN_TOL_DEG``, or apex by more than ``FAN_TOL_SHARE``
    of the far arc's radius) and the sidecar is a shared one (the shipped set's pattern: one
    geometry for a whole data set, of which a frame may have another range window), the measured
    fan is used, its range scaled to the sidecar's ``range_max_m``; a sidecar of this very picture
    (or of its folder) is kept. Either way a :class:`FanMismatchWarning` names the file."""
    if g.layout != "fan" or g.apex_px is None or g.fov_deg is None:
        return g
    f = measure_fan(img)
    if f is None:
        return g
    r_far = g.range_max_m * _px_per_m(g)
    d_apex = math.hypot(f["apex_px"][0] - g.apex_px[0], f["apex_px"][1] - g.apex_px[1])
    if abs(f["fov_deg"] - g.fov_deg) <= FAN_TOL_DEG and d_apex <= FAN_TOL_SHARE * r_far:
        return g
    what = (f"{name}: its fan ({f['fov_deg']:.1f} degrees, apex at ({f['apex_px'][0]:.0f}, {f['apex_px'][1]:.0f}) px) "
            f"differs from the sidecar's ({g.fov_deg:g} degrees, apex at ({g.apex_px[0]:.0f}, {g.apex_px[1]:.0f}) px)")
    if not shared:
        if warn:
            warnings.warn(FanMismatchWarning(what + f"; the sidecar {g.origin} is kept"), stacklevel=3)
        return g
    ppm_m = f["r_far_px"] / g.range_max_m
    r_min = max(0.0, min(f["r_near_px"] / ppm_m, 0.95 * g.range_max_m))
    if warn:
        warnings.warn(FanMismatchWarning(what + f"; the measured fan is used, range {r_min:.2f}-{g.range_max_m:g} m "
                                                f"(range_max_m from {g.origin})"), stacklevel=3)
    return replace(g, fov_deg=round(f["fov_deg"], 3), apex_px=(round(f["apex_px"][0], 2), round(f["apex_px"][1], 2)),
                   px_per_m=ppm_m, range_min_m=r_min, n_beams=None, n_bins=None,
                   origin=f"{g.origin} + the fan measured on {name}")


def read_image_frame(path, sidecar: Union[None, str, Path, dict] = None, n_beams: Optional[int] = None,
                     n_bins: Optional[int] = None, warn: bool = True) -> FLSFrame:
    """The FLS frame of one image file (geometry from ``sidecar`` or :func:`find_sidecar`; a fan
    checked against the picture's own, see :func:`_fan_check`)."""
    path = Path(path)
    shared = False
    if isinstance(sidecar, dict):
        g = parse_sidecar(sidecar, f"{path.name} (sidecar given)")
    elif sidecar is not None:
        g = load_sidecar(sidecar)
    else:
        sc = find_sidecar(path)
        g = load_sidecar(sc) if sc is not None else None
        shared = sc is not None and sc.parent == SHIPPED_SIDECARS and sc.name != path.name + ".json"
    img = read_image(path)
    if g is None and warn:
        warnings.warn(NoGeometryWarning(
            f"{path}: no sidecar geometry ({path.name}.json or geometry.json); read in pixel units "
            f"with a nominal {NOMINAL_FOV_DEG:g} degree fan"), stacklevel=2)
    if g is not None and g.layout == "fan" and np.asarray(img).ndim == 2:
        g = _fan_check(np.asarray(img), g, path.name, shared, warn)
    return image_to_frame(img, g, path.name, n_beams, n_bins)


def read_image_frames(path, **options) -> Iterator[FLSFrame]:
    """:func:`read_image_frame` as an iterator of its one frame (index 0), for :mod:`sonarkit.io.fls`."""
    yield read_image_frame(path, **options)


def measure_fan(img: np.ndarray) -> Optional[dict]:
    """The fan of a fan-shaped picture measured from the picture itself (ours): its two straight
    sides (per row the first and last non-zero column of the largest lit region, each fitted by a
    line, twice, without the rows over 2.5 robust sigmas off), their meeting point (the apex), the
    angle between them (the field of view) and the far and near arcs' radii in pixels (the fifth
    farthest lit pixel from the apex, and the fifth nearest within 1 degree of the beam axis). Returns ``{"apex_px": (col, row), "fov_deg", "r_far_px", "r_near_px"}``
    or None when the picture holds no such fan (no sides, or sides that do not meet below it)."""
    import cv2

    a = np.asarray(img)
    if a.ndim != 2 or min(a.shape) < 16:
        return None
    lit = (a > 0).astype(np.uint8)
    lit = cv2.morphologyEx(lit, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(lit, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    m = lab == k
    rows = np.flatnonzero(m.any(axis=1))
    if len(rows) < 16:
        return None
    left = np.argmax(m[rows], axis=1).astype(float)
    right = (m.shape[1] - 1 - np.argmax(m[rows][:, ::-1], axis=1)).astype(float) + 1.0
    lo, hi = rows[0], rows[-1]
    span = hi - lo

    def line(cols, sel):
        y, x = rows[sel].astype(float) + 0.5, cols[sel]
        keep = np.ones(len(y), bool)
        coef = None
        for _ in range(2):
            A = np.column_stack([y[keep], np.ones(keep.sum())])
            coef, *_ = np.linalg.lstsq(A, x[keep], rcond=None)
            e = np.abs(x - (coef[0] * y + coef[1]))
            keep = e <= max(2.5 * 1.4826 * np.median(e), 1.0)
            if keep.sum() < 8:
                return None
        # a side is straight: few rows off it, none far (a window reaching the far arc is not)
        if keep.mean() < 0.9 or float(np.max(e[keep])) > 2.0:
            return None
        return coef

    # the sides: the per-row extremes above the near arc and below the far arc's corners, which a
    # wide fan reaches low down; the tallest window of rows that both sides fit straight
    cl = cr = None
    bottom = hi - 0.15 * span
    for f in (0.7, 0.55, 0.4, 0.25, 0.15):
        sel = (rows >= bottom - f * span) & (rows <= bottom)
        if sel.sum() < 8:
            continue
        cl, cr = line(left, sel), line(right, sel)
        if cl is not None and cr is not None:
            break
    if cl is None or cr is None or abs(cl[0] - cr[0]) < 1e-6:
        return None
    ar = (cr[1] - cl[1]) / (cl[0] - cr[0])                       # where the sides meet
    ac = cl[0] * ar + cl[1]
    if ar < hi - 0.5 * span:                                     # the apex must be below the fan's middle
        return None
    th_l = math.atan2(cl[0] * (lo - ar), ar - lo)                # the sides' bearings, + to starboard
    th_r = math.atan2(cr[0] * (lo - ar), ar - lo)
    fov = math.degrees(th_r - th_l)
    if not 1.0 < fov < 179.0:
        return None
    yy, xx = np.nonzero(m)
    d = np.hypot(xx + 0.5 - ac, yy + 0.5 - ar)
    bearing = np.degrees(np.arctan2(xx + 0.5 - ac, ar - (yy + 0.5)))
    axis = np.abs(bearing - math.degrees(th_l + th_r) / 2) < 1.0
    far = np.partition(d, len(d) - 5)[len(d) - 5]                # the 5th farthest lit pixel
    dn = d[axis] if axis.sum() >= 10 else d
    r_far, r_near = float(far), float(np.partition(dn, 4)[4])    # the 5th nearest on the axis
    return {"apex_px": (float(ac), float(ar)), "fov_deg": float(fov), "r_far_px": r_far, "r_near_px": r_near,
            "axis_deg": float(math.degrees(th_l + th_r) / 2)}
