"""The pulse and modem interference models of document E (Sec. II.B.1-2, III.A.1-2, IV.A.1-2).

Two acoustic artifacts are described before the ground and the obstacles are looked for:

* **pulse noise** (Sec. II.B.1): "a digital pattern confined to a small band of approximately 75
  pixels in width at a certain distance in the polar space", seen "on the top (top-pulse) and
  bottom (bottom-pulse) third of the image". Detected by template matching (the highest NCC, the
  lowest SAD) of a top and a bottom template, or by the highest mean / median of a 75 x 400 window
  shifted along range across the top and the bottom; then "the pixels within the area of the
  up-pulse and bottom-pulse template at the detected distance were set as being caused by pulse
  noise".
* **modem noise** (Sec. II.B.2): small rectangles in a 60 degree sloping pattern over most of the
  image. Detected by a template (NCC, SAD) on the bottom 20 % of the image or by the mean / median
  of its top and bottom parts; then, per bearing ``a``, ``P_mn(a, r) = 1 if t_bg(a) < I(a, r) <
  t_mn(a)``, ``t_bg`` three standard deviations above the background mean and ``t_mn`` "the mean of
  the brightest pixels for each angle" of annotated modem-only images.

Layout: our polar frames have a **row per bearing** (port to starboard) and a **column per range
bin** (near to far), as the document's 1024 x 461 polar image (:mod:`sonarkit.core.fls`). So the
document's "top" / "bottom" of the image are our **first / last rows** (port-most / starboard-most
bearings), its pulse "band ... at a certain distance" is a band of range **columns**, and its
"75 x 400 pixel area ... shifted horizontally" is 75 columns x 400 rows slid along range. The
sizes scale with the frame: 400 of 1024 rows, 75 of 461 columns.

Everything here works on frames already smoothed with the document's 5 x 5 Gaussian
(:func:`sonarkit.fls.background.smooth`; Sec. III.A: "Before each experiment every image was
smoothed with a 5x5 Gaussian filter"); the learning functions smooth their training frames
themselves unless told they are smoothed.

Speed (ours: the document's MATLAB took up to a minute a frame): template matching runs on the
search region downsampled by :attr:`PulseParams.downsample` / :attr:`ModemParams.downsample`
(``cv2.resize`` with ``INTER_AREA``); NCC is ``cv2.matchTemplate(TM_CCOEFF_NORMED)``; SAD (which
OpenCV does not offer: ``TM_SQDIFF`` is the sum of *squared* differences) is computed on the same
downsampled region with a strided coarse search (every ``sad_stride``-th offset) refined at every
offset around the coarse minimum; sliding means come from cumulative column sums; sliding medians
from cumulative per-column histograms (:func:`_window_medians`, exact to a histogram bin).

Beyond the document (ours): :func:`learn_modem_spectrum` / :func:`modem_spectral_score`, a
phase-invariant modem detector (the learned difference of normalised power spectra of modem and
modem-free top / bottom parts): on our simulator, whose modem pattern varies in phase, period and
slope, the document's spatial templates and raw statistics detect few modem frames.

Templates are **learned from annotated frames** (label images with the codes of
:data:`sonarkit.core.fls.LABELS`): :func:`learn_pulse_templates`, :func:`learn_modem_template`,
:func:`learn_modem_levels`; they serialise to JSON dicts (:class:`InterferenceModel`).

Decisions are ``score >= threshold`` (NCC, statistics) or ``score <= threshold`` (SAD); the
thresholds are calibrated on simulated frames by ROC (:func:`roc`, :func:`threshold_at_fpr`).

Example
-------
>>> import numpy as np
>>> rng = np.random.default_rng(1)
>>> img = rng.normal(40, 3, (256, 120)).astype(np.float32)
>>> pattern = np.tile(np.r_[np.full(4, 90.0), np.full(4, 50.0)], 8)[None, :] * np.ones((40, 1))
>>> img[200:240, 30:94] = pattern
>>> m = ncc_score(img, pattern.astype(np.float32), rows=(128, 256), downsample=2)
>>> (m.row, m.col), m.score > 0.9
((200, 30), True)
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import NamedTuple, Optional, Sequence

import numpy as np

from ..core.fls import LABELS
from ..core.jit import njit

__all__ = [
    "PulseParams", "ModemParams", "Template", "PulseTemplates", "ModemLevels", "InterferenceModel",
    "Match", "learn_pulse_templates", "learn_modem_template", "learn_modem_levels", "learn_modem_spectrum", "modem_spectral_score",
    "ncc_score", "sad_score", "pulse_stat_scores", "modem_stat_scores", "pulse_scores", "modem_scores",
    "Pyramid", "interference_scores", "pulse_boxes", "pulse_mask", "modem_mask", "roc", "threshold_at_fpr", "decide", "part_rows", "score_info",
    "modem_peak_score", "modem_tile_score", "DestripeParams", "modem_pattern", "pattern_mask", "pulse_band_scores", "pulse_band_boxes", "pulse_marks", "pulse_code_scores",
]

MODEM = LABELS["modem"]
PULSE = LABELS["pulse"]
#: the document's polar image: 1024 bearings (rows) x 461 range bins (columns), Sec. I.A.3
DOC_SHAPE = (1024, 461)


# ----------------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PulseParams:
    """Pulse-noise model, document E, Sec. II.B.1 and III.A.1 (defaults are the document's unless
    marked "ours"; sizes are for the document's 1024 x 461 polar image and scale with the frame).

    part_rows: rows of the "top" (the first ones) and "bottom" (the last ones) parts searched, 400
        of 1024: the height of the document's 75 x 400 statistics window, which the text also calls
        "the top and bottom third" (400 rather than 341 rows so that the window fits its part).
    window_cols: width (range bins) of the statistics window, 75 ("approximately 75 pixels in
        width"); its height is ``part_rows``.
    context_cols: range bins of context kept on each side of the annotated band in a learned
        template (ours: a template of the band alone would not see that the band is brighter than
        its surroundings); the marked area excludes them.
    downsample: template matching on the region downsampled by this factor (ours, for speed).
    sad_coarse, sad_stride: SAD is searched exhaustively (every ``sad_stride``-th offset) on the
        region reduced ``sad_coarse`` times more, then at every offset around that minimum at the
        ``downsample`` scale (ours, for speed; 1, 1: exhaustive).
    median_bins: histogram bins of the sliding median (ours).
    min_pixels: an annotated part with fewer pulse pixels is not used for learning (ours).
    """

    part_rows: int = 400
    window_cols: int = 75
    context_cols: int = 16
    downsample: int = 4
    sad_coarse: int = 4
    sad_stride: int = 1
    median_bins: int = 128
    min_pixels: int = 200

    def __post_init__(self):
        if self.part_rows < 1 or self.window_cols < 1 or self.context_cols < 0 or self.downsample < 1 \
                or self.sad_stride < 1 or self.sad_coarse < 1 or self.median_bins < 4 or self.min_pixels < 1:
            raise ValueError("PulseParams: sizes must be positive")

    def rows_for(self, n_beams: int) -> int:
        return int(min(n_beams, max(1, round(self.part_rows * n_beams / DOC_SHAPE[0]))))

    def cols_for(self, n_bins: int) -> int:
        return int(min(n_bins, max(1, round(self.window_cols * n_bins / DOC_SHAPE[1]))))


@dataclass(frozen=True)
class ModemParams:
    """Modem-noise model, document E, Sec. II.B.2 and III.A.2 (defaults are the document's unless
    marked "ours").

    search_frac: the template is matched on the bottom 20 % of the rows (Sec. III.A.2: "applied to
        the bottom 20% of each image").
    stat_frac: the statistics are the mean and median of the top and bottom 20 % of the rows
        together (Sec. II.B.2 says "top 20% and bottom 20%", Sec. III.A.2 "top and bottom third":
        we follow II.B.2, the model's description, and the template's 20 %).
    template_shape: (rows, cols) of a learned modem template at the document's frame size (ours:
        the document crops its templates by hand; it must fit the 205-row search band).
    downsample: template matching on the region downsampled by this factor (ours, for speed; the
        pattern's small rectangles survive a factor 2).
    sad_coarse, sad_stride: the SAD search (as :class:`PulseParams`).
    align_shift: learned crops are aligned to the first one by NCC within +- this many pixels
        before averaging (ours: the pattern's phase differs from frame to frame).
    n_sigma: the lower limit of a modem pixel, ``n_sigma`` standard deviations above the bearing's
        background mean (3, "three standard deviations above the mean of the background model").
    brightest_fraction: the modem level of a bearing is the mean of this brightest fraction of that
        bearing's modem pixels in an image, averaged over the images ("the mean of the brightest
        pixels for each angle": the document does not say how many; ours).
    median_bins: histogram bins of the median statistic (ours).
    min_pixels: an annotated frame with fewer modem pixels is not used for learning (ours).
    spectral_frac, spectral_min_cover: the phase-invariant spectral detector (ours,
        :func:`learn_modem_spectrum`) looks at the top and the bottom ``spectral_frac`` of the rows;
        in learning, a part is a modem example when at least ``spectral_min_cover`` of it is labelled
        modem, a background example when none of it is.
    """

    search_frac: float = 0.2
    stat_frac: float = 0.2
    template_shape: tuple = (96, 128)
    downsample: int = 2
    sad_coarse: int = 4
    sad_stride: int = 1
    align_shift: int = 16
    n_sigma: float = 3.0
    brightest_fraction: float = 0.1
    median_bins: int = 128
    min_pixels: int = 200
    spectral_frac: float = 0.3
    spectral_min_cover: float = 0.2

    def __post_init__(self):
        if not (0 < self.spectral_frac <= 0.5 and 0 <= self.spectral_min_cover <= 1):
            raise ValueError("ModemParams: 0 < spectral_frac <= 0.5, 0 <= spectral_min_cover <= 1")
        if not (0 < self.search_frac <= 1 and 0 < self.stat_frac <= 0.5):
            raise ValueError("ModemParams: 0 < search_frac <= 1, 0 < stat_frac <= 0.5")
        if len(self.template_shape) != 2 or min(self.template_shape) < 2 or self.downsample < 1 \
                or self.sad_stride < 1 or self.sad_coarse < 1 or self.align_shift < 0 or not 0 < self.brightest_fraction <= 1:
            raise ValueError("ModemParams: bad template_shape, downsample, sad_stride, align_shift or "
                             "brightest_fraction")

    def template_for(self, shape) -> tuple:
        nb, nr = shape
        band = max(2, int(round(self.search_frac * nb)))
        h = int(min(band, max(2, round(self.template_shape[0] * nb / DOC_SHAPE[0]))))
        w = int(min(nr, max(2, round(self.template_shape[1] * nr / DOC_SHAPE[1]))))
        return h, w


# ----------------------------------------------------------------------------------------------
# learned models and their JSON form
# ----------------------------------------------------------------------------------------------

def _arr_to_json(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a, dtype="<f4")
    return {"shape": list(a.shape), "dtype": "float32le", "b64": base64.b64encode(a.tobytes()).decode("ascii")}


def _arr_from_json(d) -> np.ndarray:
    if isinstance(d, dict):
        shape = tuple(int(s) for s in d["shape"])
        raw = base64.b64decode(d["b64"])
        a = np.frombuffer(raw, dtype="<f4")
        if a.size != int(np.prod(shape)):
            raise ValueError("interference model: array data do not match its shape")
        a = a.reshape(shape).astype(np.float32)
    else:
        a = np.asarray(d, dtype=np.float32)
    if not np.all(np.isfinite(a)):
        raise ValueError("interference model: non-finite values")
    return a


@dataclass(frozen=True, eq=False)
class Template:
    """A learned template: ``image`` (rows = bearings, cols = range bins, smoothed intensities) at
    the frame shape ``frame_shape`` it was learned at; ``margin_cols`` context columns on each side
    (not part of the marked area); ``row0`` the mean first row of the annotated sub-images;
    ``n_samples`` how many sub-images were averaged."""

    image: np.ndarray
    frame_shape: tuple
    margin_cols: int = 0
    row0: float = 0.0
    n_samples: int = 0

    def __post_init__(self):
        img = np.ascontiguousarray(self.image, dtype=np.float32)
        if img.ndim != 2 or min(img.shape) < 1:
            raise ValueError("Template.image must be a non-empty 2-D array")
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "frame_shape", tuple(int(s) for s in self.frame_shape))

    def for_shape(self, shape) -> "Template":
        """The template rescaled to a frame of another shape (rows, cols)."""
        shape = tuple(int(s) for s in shape)
        if shape == self.frame_shape:
            return self
        import cv2

        fy, fx = shape[0] / self.frame_shape[0], shape[1] / self.frame_shape[1]
        h, w = max(1, round(self.image.shape[0] * fy)), max(1, round(self.image.shape[1] * fx))
        img = cv2.resize(self.image, (w, h), interpolation=cv2.INTER_AREA if fx * fy < 1 else cv2.INTER_LINEAR)
        return Template(img, shape, int(round(self.margin_cols * fx)), self.row0 * fy, self.n_samples)

    def to_dict(self) -> dict:
        return {"image": _arr_to_json(self.image), "frame_shape": list(self.frame_shape),
                "margin_cols": int(self.margin_cols), "row0": float(self.row0), "n_samples": int(self.n_samples)}

    @classmethod
    def from_dict(cls, d: dict) -> "Template":
        return cls(_arr_from_json(d["image"]), tuple(d["frame_shape"]), int(d.get("margin_cols", 0)),
                   float(d.get("row0", 0.0)), int(d.get("n_samples", 0)))


@dataclass(frozen=True, eq=False)
class PulseTemplates:
    """The top-pulse and bottom-pulse templates (document E, Sec. II.B.1: "determined separately
    as the average of all annotated pulse sub-images"); either may be None when no annotated frame
    showed that part."""

    top: Optional[Template]
    bottom: Optional[Template]

    def to_dict(self) -> dict:
        return {"top": self.top.to_dict() if self.top else None,
                "bottom": self.bottom.to_dict() if self.bottom else None}

    @classmethod
    def from_dict(cls, d: dict) -> "PulseTemplates":
        return cls(Template.from_dict(d["top"]) if d.get("top") else None,
                   Template.from_dict(d["bottom"]) if d.get("bottom") else None)


@dataclass(frozen=True, eq=False)
class ModemLevels:
    """The per-bearing modem level ``t_mn`` (document E, Sec. II.B.2), ``levels`` (n_beams,)
    learned on ``n_frames`` frames."""

    levels: np.ndarray
    n_frames: int = 0

    def __post_init__(self):
        lv = np.asarray(self.levels, dtype=float)
        if lv.ndim != 1 or len(lv) < 1 or not np.all(np.isfinite(lv)):
            raise ValueError("ModemLevels.levels must be a finite 1-D array")
        object.__setattr__(self, "levels", lv)

    def for_beams(self, n_beams: int) -> np.ndarray:
        """The levels at ``n_beams`` evenly spread bearings over the same fan (linear)."""
        if n_beams == len(self.levels):
            return self.levels
        src = np.linspace(0, 1, len(self.levels))
        return np.interp(np.linspace(0, 1, n_beams), src, self.levels)

    def to_dict(self) -> dict:
        return {"levels": np.round(self.levels, 4).tolist(), "n_frames": int(self.n_frames)}

    @classmethod
    def from_dict(cls, d: dict) -> "ModemLevels":
        return cls(np.asarray(d["levels"], dtype=float), int(d.get("n_frames", 0)))


@dataclass(frozen=True, eq=False)
class InterferenceModel:
    """Everything the interference models learn, as shipped in a model file."""

    pulse: Optional[PulseTemplates] = None
    modem: Optional[Template] = None
    modem_levels: Optional[ModemLevels] = None
    modem_spectrum: Optional[Template] = None
    pulse_params: PulseParams = field(default_factory=PulseParams)
    modem_params: ModemParams = field(default_factory=ModemParams)

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return {"pulse": self.pulse.to_dict() if self.pulse else None,
                "modem": self.modem.to_dict() if self.modem else None,
                "modem_levels": self.modem_levels.to_dict() if self.modem_levels else None,
                "modem_spectrum": self.modem_spectrum.to_dict() if self.modem_spectrum else None,
                "pulse_params": asdict(self.pulse_params),
                "modem_params": {k: (list(v) if isinstance(v, tuple) else v)
                                 for k, v in asdict(self.modem_params).items()}}

    @classmethod
    def from_dict(cls, d: dict) -> "InterferenceModel":
        mp = dict(d.get("modem_params") or {})
        if "template_shape" in mp:
            mp["template_shape"] = tuple(mp["template_shape"])
        return cls(PulseTemplates.from_dict(d["pulse"]) if d.get("pulse") else None,
                   Template.from_dict(d["modem"]) if d.get("modem") else None,
                   ModemLevels.from_dict(d["modem_levels"]) if d.get("modem_levels") else None,
                   Template.from_dict(d["modem_spectrum"]) if d.get("modem_spectrum") else None,
                   PulseParams(**(d.get("pulse_params") or {})), ModemParams(**mp))


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------

class _Images:
    """Frames as float32 images (smoothed on the way when ``smooth``), read one at a time on
    each access: the learners below pass over a training set without holding all of it."""

    def __init__(self, frames, smooth: bool):
        self.frames = [frames] if isinstance(frames, np.ndarray) and frames.ndim == 2 else frames
        self.smooth = smooth

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, k):
        f = self.frames[k]
        im = np.asarray(getattr(f, "polar", f), dtype=np.float32)
        if self.smooth:
            from .background import smooth

            im = smooth(im)
        return im

    def __iter__(self):
        return (self[k] for k in range(len(self)))


def _prepare(frames, labels, smoothed: bool):
    """The learners' frames (lazy, see :class:`_Images`) and label images, checked to pair up."""
    if not (hasattr(frames, "__len__") and hasattr(frames, "__getitem__")):
        frames = list(frames)                  # an iterator: read once, as the learners always did
    if not (hasattr(labels, "__len__") and hasattr(labels, "__getitem__")):
        labels = list(labels)
    imgs = _Images(frames, not smoothed)
    labs = labels if not (isinstance(labels, np.ndarray) and labels.ndim == 2) else [labels]
    if len(imgs) != len(labs):
        raise ValueError(f"{len(imgs)} frames but {len(labs)} label images")
    shape_of = getattr(imgs.frames, "frame_shape", None)        # a lazy sequence's, without computing it
    for k in range(len(imgs)):
        if callable(shape_of):
            shp = shape_of(k)
        else:
            f = imgs.frames[k]
            shp = np.shape(getattr(f, "polar", f))
        if shp != np.shape(labs[k]):
            raise ValueError("a label image must have its frame's shape")
    return imgs, _Labels(labs)


class _Labels:
    """Label images as arrays, one at a time on each access."""

    def __init__(self, labs):
        self.labs = labs

    def __len__(self):
        return len(self.labs)

    def __getitem__(self, k):
        return np.asarray(self.labs[k])

    def __iter__(self):
        return (self[k] for k in range(len(self)))


def part_rows(n_beams: int, part: str, n_rows: int) -> tuple:
    """Rows ``(r0, r1)`` of the ``"top"`` (first ``n_rows`` rows: the port-most bearings) or
    ``"bottom"`` (last ``n_rows``) part of a frame ``n_beams`` rows high."""
    n_rows = int(min(max(n_rows, 1), n_beams))
    if part == "top":
        return 0, n_rows
    if part == "bottom":
        return n_beams - n_rows, n_beams
    raise ValueError(f"part must be 'top' or 'bottom', not {part!r}")


def _mu_sigma(background, n_beams: int):
    """(mu, sigma) per bearing from a BackgroundModel, a dict or a (mu, sigma) pair."""
    if isinstance(background, dict):
        mu, sigma = background["mu"], background["sigma"]
    elif isinstance(background, (tuple, list)) and len(background) == 2:
        mu, sigma = background
    else:
        mu, sigma = background.mu, background.sigma
    mu = np.asarray(mu, dtype=np.float32).reshape(-1)
    sigma = np.asarray(sigma, dtype=np.float32).reshape(-1)
    if mu.shape != (n_beams,) or sigma.shape != (n_beams,):
        raise ValueError(f"background: need {n_beams} bearings, got {mu.shape[0]}")
    return mu, sigma


def _down(img: np.ndarray, f: int) -> np.ndarray:
    """``img`` reduced ``f`` times along both axes with ``cv2.resize`` INTER_AREA (block means),
    sizes ``floor(n / f)``: the last rows / columns short of a whole block are dropped, which keeps
    OpenCV on its fast integer-factor path (a power of two is taken as successive halvings: about
    0.04 ms for a 1024 x 461 frame to /4 against 0.4 ms for the fractional path)."""
    img = np.ascontiguousarray(img, dtype=np.float32)
    if f == 1:
        return img
    import cv2

    h, w = img.shape
    if h < f or w < f:
        return cv2.resize(img, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
    if f & (f - 1) == 0:
        while f > 1:
            h, w = img.shape
            if h < 2 or w < 2:
                break
            img = cv2.resize(img[: h - h % 2, : w - w % 2], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
            f //= 2
        return img
    return cv2.resize(img[: h - h % f, : w - w % f], (w // f, h // f), interpolation=cv2.INTER_AREA)


class Match(NamedTuple):
    """A detector's result: ``score`` and where (the template's top-left ``row``, ``col`` in the
    full frame; -1 for the statistics)."""

    score: float
    row: int
    col: int


def _ncc_small(region: np.ndarray, tmpl: np.ndarray) -> tuple:
    import cv2

    if region.shape[0] < tmpl.shape[0] or region.shape[1] < tmpl.shape[1]:
        return -1.0, (0, 0)
    res = cv2.matchTemplate(region, tmpl, cv2.TM_CCOEFF_NORMED)
    res = np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0)
    _, mx, _, loc = cv2.minMaxLoc(res)
    return float(mx), (int(loc[1]), int(loc[0]))


def _sad_exhaustive(region, tmpl, rows=None, cols=None, stride: int = 1) -> tuple:
    """Sum of absolute differences of ``tmpl`` at the offsets ``rows = (lo, hi)`` x ``cols`` of
    ``region`` (every ``stride``-th; None: all), vectorised over a sliding-window view in chunks of
    a few million elements. Returns (lowest sum, (row, col))."""
    from numpy.lib.stride_tricks import sliding_window_view

    th, tw = tmpl.shape
    H, W = region.shape[0] - th + 1, region.shape[1] - tw + 1
    if H < 1 or W < 1:
        return math.inf, (0, 0)
    r_lo, r_hi = (0, H) if rows is None else (max(0, int(rows[0])), min(H, int(rows[1])))
    c_lo, c_hi = (0, W) if cols is None else (max(0, int(cols[0])), min(W, int(cols[1])))
    if r_hi <= r_lo or c_hi <= c_lo:
        return math.inf, (0, 0)
    sub = region[r_lo:r_hi + th - 1, c_lo:c_hi + tw - 1]
    win = sliding_window_view(sub, (th, tw))[::stride, ::stride]
    per = max(1, 4_000_000 // max(1, win.shape[1] * th * tw))
    best, where = math.inf, (0, 0)
    for i in range(0, win.shape[0], per):
        d = np.abs(win[i:i + per] - tmpl).sum(axis=(2, 3))
        k = int(np.argmin(d))
        if d.flat[k] < best:
            ii, jj = np.unravel_index(k, d.shape)
            best, where = float(d.flat[k]), (r_lo + (i + int(ii)) * stride, c_lo + int(jj) * stride)
    return best, where


def _sad_small(region: np.ndarray, tmpl: np.ndarray, coarse: int = 1, stride: int = 1) -> tuple:
    """The lowest SAD per pixel of ``tmpl`` over ``region`` and where (coarse to fine): region and
    template are halved until reduced ``coarse`` times (or the template would get under 4 pixels a
    side); the smallest pair is searched exhaustively (every ``stride``-th offset, then around the
    best one at every offset); at each finer scale the offset is doubled and refined within +-2.
    ``coarse = stride = 1`` is the exhaustive search. Returns (score, (row, col))."""
    th, tw = tmpl.shape
    if region.shape[0] < th or region.shape[1] < tw:
        return math.inf, (0, 0)
    pairs = [(region, tmpl)]
    k = 1
    while k < coarse and min(pairs[-1][1].shape) >= 8:
        r_, t_ = pairs[-1]
        pairs.append((_down(r_, 2), _down(t_, 2)))
        k *= 2
    rc, tc = pairs[-1]
    best, (r, c) = _sad_exhaustive(rc, tc, stride=stride)
    if stride > 1:
        best, (r, c) = _sad_exhaustive(rc, tc, (r - stride + 1, r + stride), (c - stride + 1, c + stride))
    for rg, tp in reversed(pairs[:-1]):
        r, c = 2 * r, 2 * c
        best, (r, c) = _sad_exhaustive(rg, tp, (r - 2, r + 3), (c - 2, c + 3))
    return best / tmpl.size, (r, c)


class Pyramid:
    """A smoothed frame and its reductions (``cv2.resize`` INTER_AREA; factors that are powers of
    two each from the previous one), computed once when first asked for and shared by the
    detectors of one frame."""

    def __init__(self, image: np.ndarray):
        self._lv = {1: np.ascontiguousarray(image, dtype=np.float32)}

    @property
    def image(self) -> np.ndarray:
        return self._lv[1]

    def level(self, f: int) -> np.ndarray:
        f = int(f)
        if f not in self._lv:
            if f > 1 and f & (f - 1) == 0:
                self._lv[f] = _down(self.level(f // 2), 2)
            else:
                self._lv[f] = _down(self._lv[1], f)
        return self._lv[f]

    def rows(self, f: int, r0: int, r1: int) -> tuple:
        """Rows ``r0 .. r1`` (full-scale) of level ``f`` and the full-scale first row."""
        lv = self.level(f)
        a, b = int(r0) // f, min(lv.shape[0], -(-int(r1) // f))
        return lv[a:b], a * f


def _region(img: np.ndarray, rows, f: int):
    """The rows ``rows = (r0, r1)`` of ``img`` (r0 floored to a multiple of ``f``) downsampled
    ``f`` times, and that first row."""
    r0, r1 = (0, img.shape[0]) if rows is None else (int(rows[0]), int(rows[1]))
    r0 = max(0, r0 - r0 % f)
    return _down(img[r0:r1], f), r0


def _tmpl_array(template) -> np.ndarray:
    t = template.image if isinstance(template, Template) else template
    return np.ascontiguousarray(t, dtype=np.float32)


def ncc_score(image: np.ndarray, template, rows: Optional[tuple] = None, downsample: int = 1) -> Match:
    """The highest normalised cross-correlation of ``template`` over the rows ``rows = (r0, r1)``
    of ``image`` (all columns), document E, Sec. II.B.1 (Ref. 9: the mean-removed NCC,
    ``cv2.TM_CCOEFF_NORMED``).

    image: a smoothed polar frame (rows = bearings); template: a :class:`Template` or a 2-D array
    at the frame's scale; rows: the search region (None: the whole frame); downsample: both image
    region and template reduced this many times first (``cv2.INTER_AREA``). Returns the
    :class:`Match` (score in [-1, 1]; -1 when the template does not fit the region)."""
    small, r0 = _region(np.asarray(image, dtype=np.float32), rows, downsample)
    s, (r, c) = _ncc_small(small, _down(_tmpl_array(template), downsample))
    return Match(s, r0 + r * downsample, c * downsample)


def sad_score(image: np.ndarray, template, rows: Optional[tuple] = None, downsample: int = 1,
              coarse: int = 1, stride: int = 1) -> Match:
    """The lowest sum of absolute differences of ``template`` over the rows ``rows`` of ``image``,
    divided by the template's pixel count (document E, Sec. II.B.1: "the lowest score from the SAD
    test"). Lower = better match; ``inf`` when the template does not fit the region.

    OpenCV has no SAD (``TM_SQDIFF`` is the squared difference), so it is computed here: on the
    region and template reduced ``downsample`` times, first exhaustively (every ``stride``-th
    offset) on both reduced ``coarse`` times more, then at every offset within ``coarse * stride``
    of that minimum (coarse = stride = 1: exhaustive at the ``downsample`` scale)."""
    small, r0 = _region(np.asarray(image, dtype=np.float32), rows, downsample)
    s, (r, c) = _sad_small(small, _down(_tmpl_array(template), downsample), coarse, stride)
    return Match(s, r0 + r * downsample, c * downsample)


def _window_medians(part: np.ndarray, w: int, bins: int) -> np.ndarray:
    """Median of every ``part[:, c:c + w]`` window (c = 0 .. ncols - w), from per-column histograms
    cumulated along range: exact to one of ``bins`` bins between the part's min and max, linear
    within the bin."""
    lo, hi = float(part.min()), float(part.max())
    n_r, n_c = part.shape
    w = max(1, min(w, n_c))
    if hi <= lo:
        return np.full(n_c - w + 1, lo)
    scale = bins / (hi - lo)
    q = np.minimum(((part - lo) * scale).astype(np.int32), bins - 1)
    hist = np.bincount((q + (np.arange(n_c, dtype=np.int32) * bins)[None, :]).ravel(),
                       minlength=n_c * bins).reshape(n_c, bins)
    c = np.vstack([np.zeros((1, bins), dtype=np.int64), np.cumsum(hist, axis=0)])
    win = c[w:] - c[:-w]                                           # (n_windows, bins)
    cum = np.cumsum(win, axis=1)
    half = n_r * w / 2.0
    k = np.argmax(cum >= half, axis=1)
    idx = np.arange(len(k))
    before = np.where(k > 0, cum[idx, np.maximum(k - 1, 0)], 0)
    frac = (half - before) / np.maximum(win[idx, k], 1)
    return lo + (k + frac) / scale


def _median(values: np.ndarray, bins: int) -> float:
    """The median of ``values`` from a ``bins``-bin histogram between their min and max (linear
    within the bin)."""
    v = values.ravel()
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        return lo
    scale = bins / (hi - lo)
    cum = np.cumsum(np.bincount(np.minimum(((v - lo) * scale).astype(np.int32), bins - 1), minlength=bins))
    half = v.size / 2.0
    k = int(np.argmax(cum >= half))
    before = cum[k - 1] if k else 0
    return lo + (k + (half - before) / max(cum[k] - before, 1)) / scale


def pulse_stat_scores(image, params: PulseParams = PulseParams(), median_downsample: int = 4) -> dict:
    """The document's four pulse statistics (Sec. II.B.1): the highest mean and the highest median
    of a window ``window_cols`` range bins wide and ``part_rows`` bearings high slid along range a
    bin at a time, over the top and over the bottom part. Returns ``{"top_mean", "top_median",
    "bottom_mean", "bottom_median"}`` and the columns of the maxima (``*_col``).

    image: a smoothed frame or its :class:`Pyramid`. The means are exact (cumulative column sums at
    full scale); the medians are those of the part reduced ``median_downsample`` times (INTER_AREA:
    means of blocks) from cumulative histograms of ``params.median_bins`` bins
    (:func:`_window_medians`), an approximation of the document's median."""
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    img = pyr.image
    nb, nr = img.shape
    h, w = params.rows_for(nb), params.cols_for(nr)
    f = int(median_downsample)
    out = {}
    for part in ("top", "bottom"):
        r0, r1 = part_rows(nb, part, h)
        cs = np.concatenate([[0.0], np.cumsum(img[r0:r1].sum(axis=0), dtype=np.float64)])
        means = (cs[w:] - cs[:-w]) / (w * (r1 - r0))
        out[f"{part}_mean"] = float(means.max())
        out[f"{part}_mean_col"] = int(np.argmax(means))
        small, _ = pyr.rows(f, r0, r1)
        meds = _window_medians(small, int(round(w / f)), params.median_bins)
        out[f"{part}_median"] = float(meds.max())
        out[f"{part}_median_col"] = int(np.argmax(meds)) * f
    return out


def modem_stat_scores(image, params: ModemParams = ModemParams(), median_downsample: int = 4) -> dict:
    """The document's modem statistics (Sec. II.B.2): the mean and the median intensity of the top
    and the bottom ``stat_frac`` of the rows taken together (``{"mean", "median"}``; also
    ``top_mean``, ``bottom_mean``). image: a smoothed frame or its :class:`Pyramid`; the median is
    that of the parts reduced ``median_downsample`` times, from a histogram
    (:func:`_window_medians`)."""
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    img = pyr.image
    nb = img.shape[0]
    n = max(1, int(round(params.stat_frac * nb)))
    tm, bm = float(img[:n].mean()), float(img[nb - n:].mean())
    f = int(median_downsample)
    both = np.vstack([pyr.rows(f, 0, n)[0], pyr.rows(f, nb - n, nb)[0]])
    return {"mean": (tm + bm) / 2, "median": _median(both, params.median_bins), "top_mean": tm, "bottom_mean": bm}


# ----------------------------------------------------------------------------------------------
# ours, beyond the document: detectors resting on what defines each artifact (no learned weights)
# ----------------------------------------------------------------------------------------------

def modem_peak_score(image, params: "ModemParams" = None, top: int = 16, axis_bins: int = 2) -> float:
    """Ours: how *periodic* the frame is, the share of its oriented spectral power in its ``top``
    strongest frequencies. The modem pattern is a periodic grid of rectangles in sloping stripes
    (Sec. II.B.2): whatever its phase, period, slope or level, its power concentrates in a few
    spectral peaks, while speckle, ground and objects spread theirs. The frame (reduced
    ``params.downsample`` times) has its per-bearing and per-range means removed, a Hann window,
    ``cv2.dft``; the frequencies within ``axis_bins`` of either axis are left out (range and bearing
    profiles, the pulse's range-aligned code, the gain's bearing profile). A ratio of powers, so
    gain, brightness and an affine display do not matter. Higher = more modem-like, in [0, 1]."""
    params = params or ModemParams()
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    k = int(axis_bins)
    spec = _oriented_spectrum(pyr, params.downsample)
    if spec is None or min(spec[0].shape) < 2 * k + 4:
        return float("nan")
    a, x, inner = spec
    h, w = a.shape
    # The spectrum of a real image is conjugate-symmetric: the power at (u, v) is that at
    # (-u, -v), and the axis bands left out are symmetric too. So the half spectrum of the real
    # DFT (OpenCV's packed CCS output, a quarter of the complex one's cost) tells everything:
    # columns 1 .. (w - 1) // 2 hold each power twice over the full spectrum, the Nyquist column
    # (w even; computed from the alternating column sum) once; column 0 is always left out.
    nv = (w - 1) // 2
    inner = inner.copy()                                                  # |F(u, v)|^2, v = 1..nv
    inner[:k + 1] = 0
    inner[h - k:] = 0
    inner[:, :k] = 0                                                      # v <= k
    if w - k <= nv:
        inner[:, max(w - k - 1, 0):] = 0                                  # v >= w - k
    iv = inner.ravel()
    pn = np.zeros(0, np.float32)
    if w % 2 == 0 and k < w // 2 < w - k:
        sign = np.where(np.arange(w) % 2 == 0, 1.0, -1.0)
        ny = np.fft.fft(x.astype(np.float64) @ sign)                      # F(u, w / 2)
        pn = (ny.real ** 2 + ny.imag ** 2).astype(np.float32)
        pn[:k + 1] = 0
        pn[h - k:] = 0
    tot = 2.0 * float(iv.sum()) + float(pn.sum())
    if tot <= 0:
        return 0.0
    n = min(int(top), 2 * iv.size + pn.size)
    ti = iv if iv.size <= n else np.partition(iv, -n)[-n:]
    tn = pn if pn.size <= n else np.partition(pn, -n)[-n:]
    return float(np.partition(np.concatenate([ti, ti, tn]), -n)[-n:].sum() / tot)



def modem_tile_score(image, params: "ModemParams" = None, tiles: Optional[tuple] = None, min_cycles: float = 1.0,
                     level_db: float = 10.0, n_ref: int = 16) -> float:
    """Ours: the *share of the frame* carrying its periodic peak, the water column included (a
    modem pattern covers 60-95 % of the frame; a periodic ground texture, or a frame's large-scale
    structure, only part of it). The peak frequency is the strongest of the frame's spectrum
    (reduced ``params.downsample`` times, per-bearing and per-range means removed, Hann window:
    :func:`modem_peak_score`'s) among the frequencies a tile can resolve: at least ``min_cycles``
    cycles a tile along both axes. Each of ``tiles`` (bearings x ranges) tiles, its own mean
    removed and windowed, gives its power at exactly that frequency and at ``n_ref`` frequencies
    of the same radius at other orientations (a direct DFT, two small matrix products); the tile
    carries the peak when its power there is ``level_db`` above the median of those. The score is
    the fraction of tiles that do: a count, so thresholds fall between its levels. A ratio of
    powers: gain, an affine display and the noise level do not matter. Higher = more modem-like,
    in [0, 1]. ``tiles`` None: (8, 4) on a frame of the document's size, fewer on a smaller one,
    so that a tile keeps at least 64 x 56 pixels of the reduced frame (a tile must hold a cycle of
    the pattern: 8 tiles across 256 beams could not, and the score missed most modem frames of
    such a sonar)."""
    params = params or ModemParams()
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    spec = _oriented_spectrum(pyr, params.downsample)
    if spec is None:
        return float("nan")
    a, _, inner = spec
    h, w = a.shape
    if tiles is None:
        ty, tx = max(2, min(8, h // 64)), max(2, min(4, w // 56))
    else:
        ty, tx = (int(t) for t in tiles)
    th, tw = h // ty, w // tx
    if th < 8 or tw < 8:
        return float("nan")
    # the peak among tile-resolvable frequencies: inner[u, v - 1] is |F(u, v)|^2, v = 1 .. (w - 1) // 2
    uu = np.abs(np.fft.fftfreq(h) * h)
    vv = np.arange(1, inner.shape[1] + 1)
    ok_u, ok_v = uu >= min_cycles * ty, vv >= min_cycles * tx
    if not ok_u.any() or not ok_v.any():
        return float("nan")
    sub = np.where(ok_u[:, None] & ok_v[None, :], inner, -1.0)
    iu, iv = np.unravel_index(int(np.argmax(sub)), sub.shape)
    if sub[iu, iv] <= 0:
        return 0.0
    fu, fv = np.fft.fftfreq(h)[iu], (iv + 1) / w                          # cycles a pixel
    r, ang = math.hypot(fu, fv), math.atan2(fu, fv)
    refs = ang + np.pi * np.arange(1, n_ref + 1) / (n_ref + 1)             # other orientations
    F = np.r_[[[fu, fv]], np.c_[r * np.sin(refs), r * np.cos(refs)]]
    T = a[:th * ty, :tw * tx].reshape(ty, th, tx, tw)
    T = T - T.mean(axis=(1, 3), keepdims=True)
    T = T * _hann((th, tw))[None, :, None, :]
    ex = np.exp(-2j * np.pi * np.outer(np.arange(tw), F[:, 1])).astype(np.complex64)
    ey = np.exp(-2j * np.pi * np.outer(np.arange(th), F[:, 0])).astype(np.complex64)
    C = T.astype(np.complex64) @ ex                                        # (ty, th, tx, m)
    X = np.einsum("rycj,yj->rcj", C, ey)
    p = X.real ** 2 + X.imag ** 2
    ref = np.median(p[..., 1:], axis=-1)
    return float(np.mean(p[..., 0] > ref * 10.0 ** (level_db / 10.0)))


def _oriented_spectrum(pyr: "Pyramid", f: int):
    """The level-``f`` frame with its per-bearing and per-range means removed and the half power
    spectrum of it Hann-windowed (``|F(u, v)|^2`` for ``v = 1 .. (w - 1) // 2``, from ``cv2.dft``'s
    packed output), computed once a :class:`Pyramid` and shared by the modem detectors; None for a
    frame too small."""
    key = ("oriented", int(f))
    if key in pyr._lv:
        return pyr._lv[key]
    import cv2

    a = pyr.level(f)
    a = a - a.mean(axis=1, keepdims=True)
    a = a - a.mean(axis=0, keepdims=True)
    h, w = a.shape
    out = None
    if h >= 8 and w >= 8:
        x = np.ascontiguousarray(a * _hann((h, w)), dtype=np.float32)
        P = cv2.dft(x)
        nv = (w - 1) // 2
        out = (a, x, P[:, 1:1 + 2 * nv:2] ** 2 + P[:, 2:2 + 2 * nv:2] ** 2)
    pyr._lv[key] = out
    return out


@njit(cache=True)
def _block_means(img, n, blk):
    """Means (float64) of the ``n`` blocks of ``blk`` rows of ``img``, column by column (the
    sequential sums of ``img.reshape(n, blk, -1).mean(axis=1, dtype=float64)``)."""
    nr = img.shape[1]
    B = np.zeros((n, nr), np.float64)
    for b in range(n):
        for i in range(b * blk, (b + 1) * blk):
            for j in range(nr):
                B[b, j] += img[i, j]
        for j in range(nr):
            B[b, j] /= blk
    return B


@njit(cache=True)
def _col_medians(B, a, b):
    """``np.median(B[a:b], axis=0)``."""
    nr = B.shape[1]
    out = np.empty(nr, np.float64)
    for j in range(nr):
        out[j] = np.median(B[a:b, j].copy())
    return out


@njit(cache=True)
def _row_mad(Z):
    """Per row the median absolute deviation from the row's median (``np.median``'s values)."""
    n = Z.shape[0]
    out = np.empty(n, np.float64)
    for b in range(n):
        med = np.median(Z[b])
        out[b] = np.median(np.abs(Z[b] - med))
    return out


@njit(cache=True)
def _band_widths(c, nr, fl, widths):
    """:func:`_band_contrast`'s loop over band widths on the cumulative sums ``c`` (n, nr + 1):
    ``Z`` (NaN where unset) and ``W``."""
    n = c.shape[0]
    Z = np.full((n, nr), np.nan)
    W = np.zeros(nr, np.int64)
    for w in widths:
        for j in range(fl // 2, nr - w - fl // 2 + 1):
            lo = max(j - fl, 0)
            hi = min(j + w + fl, nr)
            nbet = 0
            for b in range(n):
                mw = (c[b, j + w] - c[b, j]) / w
                left = (c[b, j] - c[b, lo]) / (j - lo)
                right = (c[b, hi] - c[b, j + w]) / (hi - j - w)
                con = mw - max(left, right)
                if not (con <= Z[b, j]):                          # NaN (unset) or higher
                    Z[b, j] = con
                    nbet += 1
            if nbet * 2 >= n:
                W[j] = w
    return Z, W


def _band_contrast(image: np.ndarray, params: "PulseParams", block: int = 16):
    """Per block of ``block`` bearings, the best contrast of a range band against both flanks, in
    robust units of that block: ``(Z (n_blocks, n_bins), widths (n_bins,), n_blocks)`` with ``Z[b, c]``
    the highest, over band widths 55-95 bins (scaled), of (mean of the band starting at ``c``) minus
    (the brighter of its two 20-bin flanks), after each column's median over the middle third of
    the blocks is subtracted (ground and background vary by range alike on every bearing); a
    block's contrasts are divided by their median absolute deviation over range."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    nb, nr = img.shape
    blk = max(1, min(block, nb // 6))
    n = nb // blk
    B = _block_means(img, n, blk)
    R = B - _col_medians(B, n // 3, max(n // 3 + 1, 2 * n // 3))
    c = np.concatenate([np.zeros((n, 1)), np.cumsum(R, axis=1)], axis=1)
    fl = max(2, int(round(20 * nr / DOC_SHAPE[1])))
    widths = np.array([max(3, int(round(w0 * nr / DOC_SHAPE[1]))) for w0 in (55, 70, 85, 95)], np.int64)
    Z, W = _band_widths(c, nr, fl, widths)
    fin = np.isfinite(Z)
    cols = fin.all(axis=0)
    if cols.any() and np.array_equal(cols, fin.any(axis=0)):
        # the unset (NaN) bins are the same on every block: plain medians over the set ones (the
        # same values as np.nanmedian, without its slow masked-array path)
        sd = 1.4826 * _row_mad(np.ascontiguousarray(Z[:, cols]))[:, None] + 1e-6
    else:
        med = np.nanmedian(Z, axis=1, keepdims=True)
        sd = 1.4826 * np.nanmedian(np.abs(Z - med), axis=1, keepdims=True) + 1e-6
    Z = np.where(np.isfinite(Z), Z / sd, -1e9)
    return Z, W, blk


def _col_percentiles(Z: np.ndarray, ks, quantile: float) -> np.ndarray:
    """Row ``i``: ``np.percentile(Z[:ks[i]], quantile, axis=0)`` (method "linear", a scalar
    ``quantile``, float64 ``Z`` without NaN, ``ks`` ascending) with NumPy's own index, weight and
    interpolation arithmetic, the order statistics of each column from one compiled insertion
    sort of its first ``max(ks)`` values (the columns are short: NumPy's partition per column and
    per ``k`` is slow)."""
    Z = np.asarray(Z, dtype=np.float64)
    ks = [int(k) for k in ks]
    if (Z.ndim != 2 or not ks or min(ks) < 1 or max(ks) > Z.shape[0] or ks != sorted(ks)
            or np.isnan(Z[:max(ks)]).any()):
        return np.stack([np.percentile(Z[:k], quantile, axis=0) for k in ks])
    q = float(np.true_divide(quantile, 100))
    prev, nxt, gam = [], [], []
    for n in ks:
        virt = (n - 1) * q                                   # NumPy's virtual index ("linear")
        if virt >= n - 1:                                    # NumPy: both the last (the maximum)
            p = x = n - 1
            g = virt - (-1)
        elif virt < 0:
            p = x = 0
            g = virt
        else:
            p = int(math.floor(virt))
            x = p + 1
            g = virt - p
        prev.append(p)
        nxt.append(x)
        gam.append(float(g))
    return _col_percentiles_nb(Z, np.array(ks, np.int64), np.array(prev, np.int64), np.array(nxt, np.int64),
                               np.array(gam, np.float64))


@njit(cache=True)
def _col_percentiles_nb(Z, ks, prev, nxt, ts):
    """Per ``q`` and column of ``Z[:ks[q]]``: its ``prev[q]``-th and ``nxt[q]``-th smallest values
    ``a``, ``b`` and NumPy's ``_lerp``: ``a + (b - a) t``, or ``b - (b - a)(1 - t)`` for ``t >= 0.5``."""
    nr = Z.shape[1]
    nq = len(ks)
    out = np.empty((nq, nr), np.float64)
    buf = np.empty(ks[nq - 1], np.float64)
    for j in range(nr):
        i = 0
        for q in range(nq):
            while i < ks[q]:                     # insert row i into the sorted prefix
                v = Z[i, j]
                p = i
                while p > 0 and buf[p - 1] > v:
                    buf[p] = buf[p - 1]
                    p -= 1
                buf[p] = v
                i += 1
            a = buf[prev[q]]
            b = buf[nxt[q]]
            d = b - a
            t = ts[q]
            if t >= 0.5:
                out[q, j] = b - d * (1 - t)
            else:
                out[q, j] = a + d * t
    return out


def pulse_band_scores(image, params: "PulseParams" = None, quantile: float = 25.0) -> dict:
    """Ours: the pulse as what defines it, a band of range bins elevated over its neighbours on
    the bearings at the top (bottom) edge of the frame and not in the middle ones, at the same
    range on every bearing it covers. From :func:`_band_contrast`, for the first (last) third, two
    thirds and all of the top (bottom) part's blocks, the ``quantile``-th percentile over those
    blocks of each band's contrast (a band seen on every block of the part, not one bright
    object), its highest over range. Returns ``{"band_top", "band_bottom"}`` as :class:`Match`
    (``row``: the first row of the part, ``col``: the band's first bin) and ``band_*_rows`` /
    ``band_*_width`` (the rows covered and the band's width, for marking)."""
    params = params or PulseParams()
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    img = pyr.image
    nb, nr = img.shape
    Z, W, blk = _band_contrast(img, params)
    n = Z.shape[0]
    k3 = max(1, int(round(params.rows_for(nb) / blk)) if params.rows_for(nb) < nb else n // 3)
    k3 = min(k3, max(1, n // 3))
    out = {}
    for part, Zp in (("top", Z), ("bottom", Z[::-1])):
        best, where, rows = -math.inf, 0, blk
        ks = sorted({max(1, k3 // 3), max(1, 2 * k3 // 3), k3})
        qs = _col_percentiles(Zp, ks, quantile)          # per k: np.percentile(Zp[:k], quantile, axis=0)
        for k, q in zip(ks, qs):
            j = int(np.argmax(q))
            if q[j] > best:
                best, where, rows = float(q[j]), j, k * blk
        # the rows marked: the blocks from the edge on which the band stands out (half the score)
        on = Zp[:, where] > 0.5 * best
        ext = int(np.argmin(on)) if not on.all() else n
        rows = max(rows, min(n // 2, ext) * blk) if best > 0 else rows
        r0 = 0 if part == "top" else nb - rows
        out[f"band_{part}"] = Match(best, r0, where)
        out[f"band_{part}_rows"] = rows
        out[f"band_{part}_width"] = int(W[where]) if W[where] else params.cols_for(nr)
    return out



@njit(cache=True)
def _sliding_medians(x, w):
    """``np.median`` of every window of ``w`` consecutive values of ``x`` (len(x) - w + 1 values),
    exactly: a sorted copy of the window updated by one removal and one insertion a step."""
    n = x.shape[0] - w + 1
    out = np.empty(max(n, 0), np.float64)
    if n <= 0:
        return out
    s = np.sort(x[:w].astype(np.float64))
    h = w // 2
    for j in range(n):
        out[j] = s[h] if w % 2 == 1 else 0.5 * (s[h - 1] + s[h])
        if j + 1 >= n:
            break
        old, new = x[j], x[j + w]
        i = np.searchsorted(s, old)                     # the old value's place (any equal copy)
        if new >= old:                                  # shift left while the next is below new
            while i + 1 < w and s[i + 1] < new:
                s[i] = s[i + 1]
                i += 1
        else:
            while i > 0 and s[i - 1] > new:
                s[i] = s[i - 1]
                i -= 1
        s[i] = new
    return out


@njit(cache=True)
def _code_coherence_nb(a, hp, k2s):
    """:func:`_code_coherence`'s kernel: ``a`` the part's rows already taken every second one,
    ``k2s`` the cumulative row counts per depth; ``(len(k2s), n_bins)`` float64 coherences."""
    m, nr = a.shape
    out = np.empty((k2s.shape[0], nr), np.float64)
    S = np.zeros(nr, np.float64)
    S2 = np.zeros(nr, np.float64)
    H = np.empty(nr, np.float64)
    inv = 1.0 / (2 * hp + 1)
    r = 0
    for d in range(k2s.shape[0]):
        while r < k2s[d]:
            acc = 0.0                                   # window sum over j - hp .. j + hp, clamped
            for i in range(-hp, hp + 1):
                acc += a[r, min(max(i, 0), nr - 1)]
            tot = 0.0
            for j in range(nr):
                H[j] = a[r, j] - acc * inv
                tot += abs(H[j])
                acc += a[r, min(j + hp + 1, nr - 1)] - a[r, max(j - hp, 0)]
            sc = 1.0 / (tot / nr + 1e-6)
            for j in range(nr):
                h = H[j] * sc
                S[j] += h
                S2[j] += h * h
            r += 1
        k2 = k2s[d]
        E = S2 / k2
        E = E + 0.05 * np.median(E) + 1e-9
        for j in range(nr):
            M = S[j] / k2
            out[d, j] = M * M / E[j]
    return out


def _code_coherence(part: np.ndarray, hp: int, depths) -> list:
    """Per depth ``k`` (rows from the part's edge), per range bin the *coherence* of the rows'
    range high-pass: ``mean_i(H)^2 / mean_i(H^2)`` over the first ``k`` rows (every second one: the
    frames are smoothed), ``H`` each row minus its centred ``2 hp + 1``-bin moving mean (the edge
    values repeated), divided by its mean absolute value (gain, display). 1 where every row
    carries the same fine range pattern, about 1 / (the independent rows) for speckle."""
    a = np.ascontiguousarray(part[::2], dtype=np.float32)
    k2s, prev = [], 0
    for k in depths:
        prev = min(a.shape[0], max(prev + 1, (k + 1) // 2))
        k2s.append(prev)
    return list(_code_coherence_nb(a, int(hp), np.asarray(k2s, np.int64)))


def pulse_code_scores(image, params: "PulseParams" = None, hp_bins: int = 6, exclude_bins: Optional[tuple] = None) -> dict:
    """Ours: the pulse as a *digital code* (Sec. II.B.1: "a digital pattern confined to a small band
    ... at a certain distance"): the same stepwise, bit-scale pattern along range on every bearing
    it covers, from the top (bottom) edge of the frame, within a band of 55-95 bins (scaled), and
    not beside it. It need not be brighter than the speckle: what shows is that the rows' fine
    range structure (:func:`_code_coherence`) agrees. For the first third, two thirds and all of
    the top (bottom) third of the rows, per band width, the median coherence inside the band minus
    the higher median of its two 20-bin flanks (a ground onset or a lone object edge is one step,
    not a band of them); the highest over range, depth and width. A coherence, so the gain and an
    affine display do not matter. ``exclude_bins`` (``(bin0, bin1)``, optional; ours, issue 9): range
    bins that hold no evidence of a code, their coherence set to 0 (the seabed's nadir line,
    :func:`~sonarkit.fls.ground.nadir_line`: one range on every bearing, the same fine structure on
    every row). Returns ``{"code_top", "code_bottom"}`` as :class:`Match` and ``code_*_rows`` /
    ``code_*_width`` for marking.

    Also ``prom_top`` / ``prom_bottom`` (ours, issue 9, the seventeenth session): the code score
    less the part's best band elsewhere along range (the highest over every depth and width of the
    bands that leave a band's width free on each side of the best one; 0 when none is positive), as
    a :class:`Match` at the code's place. A code is one band at one range; a textured bed whose
    patches span tens of bearings (a bed seen at short range) is coherent at many ranges, and its
    highest band is only the tail of many."""
    params = params or PulseParams()
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    img = pyr.image
    nb, nr = img.shape
    third = max(4, nb // 3)
    depths = sorted({max(4, third // 3), max(4, 2 * third // 3), third})
    fl = max(2, int(round(20 * nr / DOC_SHAPE[1])))
    widths = sorted({max(3, int(round(w0 * nr / DOC_SHAPE[1]))) for w0 in (55, 70, 85, 95)})
    out = {}
    for part in ("top", "bottom"):
        a = img[:third] if part == "top" else img[nb - third:][::-1]
        best, where, rows, width = -math.inf, 0, depths[0], widths[0]
        profiles = []                                          # (first pair-bin, half width, con)
        for k, C in zip(depths, _code_coherence(a, hp_bins, depths)):
            if exclude_bins is not None:
                C[max(0, int(exclude_bins[0])):max(0, int(exclude_bins[1]))] = 0.0
            C = 0.5 * (C[0:nr - 1:2] + C[1:nr:2])              # pairs of bins (for speed)
            n2 = C.shape[0]
            f2 = max(1, fl // 2)
            F = _sliding_medians(C, f2)
            for w in widths:
                w2 = max(2, w // 2)
                if w2 + 2 * f2 > n2:
                    continue
                mw = _sliding_medians(C, w2)
                j = np.arange(f2, n2 - w2 - f2 + 1)
                con = mw[j] - np.maximum(F[j - f2], F[j + w2])
                profiles.append((j, w2, con))
                i = int(np.argmax(con))
                if con[i] > best:
                    best, where, rows, width = float(con[i]), 2 * int(j[i]), int(k), 2 * w2
        r0 = 0 if part == "top" else nb - rows
        out[f"code_{part}"] = Match(best if math.isfinite(best) else float("nan"), r0, where)
        out[f"code_{part}_rows"] = rows
        out[f"code_{part}_width"] = width
        out[f"prom_{part}"] = Match(best - _best_elsewhere(profiles, where // 2, width // 2)
                                    if math.isfinite(best) else float("nan"), r0, where)
    return out


def _best_elsewhere(profiles, jb: int, wb: int) -> float:
    """The highest band contrast of ``profiles`` (``(first pair-bin, half width, contrast)`` per
    depth and width) among the bands ending more than ``wb`` pair-bins before ``jb`` or starting
    more than ``2 wb`` after it (a band's width free on each side of the best band, ``jb`` ..
    ``jb + wb``); 0 when there is none or none is positive."""
    top = 0.0
    for j, w2, con in profiles:
        m = (j + w2 < jb - wb) | (j > jb + 2 * wb)
        if m.any():
            top = max(top, float(con[m].max()))
    return top


def pulse_band_boxes(scores: dict, top_hit: bool, bottom_hit: bool, shape, prefix: Optional[str] = None) -> list:
    """The areas marked as pulse noise from :func:`pulse_band_scores` or :func:`pulse_code_scores`
    (ours): per part that fired, its rows and the detected band of the scores named ``prefix``
    (``"band"`` or ``"code"``; None: the code's where ``scores`` hold them, else the band's);
    ``[(r0, r1, c0, c1)]``."""
    nb, nr = shape
    boxes = []
    for part, hit in (("top", top_hit), ("bottom", bottom_hit)):
        pre = prefix or ("code" if scores.get(f"code_{part}") is not None else "band")
        m = scores.get(f"{pre}_{part}")
        if not hit or m is None:
            continue
        rows = int(scores.get(f"{pre}_{part}_rows", 0))
        w = int(scores.get(f"{pre}_{part}_width", 0))
        r0, r1 = (0, rows) if part == "top" else (nb - rows, nb)
        boxes.append((max(0, r0), min(nb, r1), max(0, m.col), min(nr, m.col + w)))
    return boxes


def pulse_marks(scores: dict, detectors: dict, top_hit: bool, bottom_hit: bool, shape,
                templates: Optional["PulseTemplates"] = None) -> list:
    """The areas marked as pulse noise, each part by the method of its own detector (ours, issue 9):
    ``detectors`` the model's ``{"pulse_top": {"score": ...}, "pulse_bottom": ...}``. A part whose
    score is a band score is marked where that score put its band (``band_*`` by
    :func:`pulse_band_scores`, ``code_*`` and ``prom_*`` by :func:`pulse_code_scores`); a part
    detected by a template or the statistics at the best template match (``ncc_*`` else ``sad_*``
    of ``scores``, :func:`pulse_boxes`, which marks a part that did not fire with its template at
    the detected distance too, as the document does; a part a band score marked is not marked
    again). A model may choose a different method for each part (``fls train`` chooses per part);
    marking both by one part's method put the other's band at a position no detector had found.
    ``[(r0, r1, c0, c1)]``."""
    boxes, by_template, by_band = [], {"top": False, "bottom": False}, []
    for part, hit in (("top", top_hit), ("bottom", bottom_hit)):
        key = (detectors.get(f"pulse_{part}") or {}).get("score") if hit else None
        if key is None:
            continue
        method = score_info(key)[0]
        if method in ("band", "code"):                 # the prefix of the scores that placed the band
            boxes += pulse_band_boxes(scores, part == "top", part == "bottom", shape, prefix=method)
            by_band.append(part)
        else:
            by_template[part] = True
    if templates is not None and (by_template["top"] or by_template["bottom"]):
        m_top = scores.get("ncc_top") or scores.get("sad_top")
        m_bot = scores.get("ncc_bottom") or scores.get("sad_bottom")
        boxes += pulse_boxes(templates, m_top, m_bot, by_template["top"], by_template["bottom"], shape,
                             skip=tuple(by_band))
    return boxes


# ----------------------------------------------------------------------------------------------
# per-frame detector bundles
# ----------------------------------------------------------------------------------------------

def _match_both(pyr: "Pyramid", f: int, r0: int, r1: int, t: np.ndarray, coarse: int, stride: int,
                which=("ncc", "sad")) -> dict:
    small, a = pyr.rows(f, r0, r1)
    ts = _down(t, f)
    out = {}
    if "ncc" in which:
        s, (r, c) = _ncc_small(small, ts)
        out["ncc"] = Match(s, a + r * f, c * f)
    if "sad" in which:
        s, (r, c) = _sad_small(small, ts, coarse, stride)
        out["sad"] = Match(s, a + r * f, c * f)
    return out


def pulse_scores(image, templates: PulseTemplates, params: PulseParams = PulseParams(),
                 methods=("ncc", "sad", "stats", "band"), exclude_bins: Optional[tuple] = None) -> dict:
    """The pulse detectors of one smoothed frame (document E, Sec. III.A.1): ``ncc_top``,
    ``ncc_bottom``, ``sad_top``, ``sad_bottom`` (:class:`Match`; None without that template) and
    the four statistics of :func:`pulse_stat_scores` (floats), those of ``methods``.

    image: the smoothed frame or its :class:`Pyramid` (shared with the modem detectors). The
    templates are matched over the first / last ``part_rows`` rows (at least the template's
    height), all range bins, at the scale reduced ``params.downsample`` times. ``methods``
    ``"band"`` adds :func:`pulse_band_scores` and :func:`pulse_code_scores` (``band_*``,
    ``code_*``, ``prom_*``), ``"code"`` the latter alone (the chain asks only for what its
    detectors name: the band scores are 2-3 ms of a frame). ``exclude_bins``: passed to
    :func:`pulse_code_scores`."""
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    nb = pyr.image.shape[0]
    out = {}
    tm = tuple(m for m in methods if m in ("ncc", "sad"))
    for part, tmpl in (("top", templates.top if templates else None),
                       ("bottom", templates.bottom if templates else None)):
        for m in tm:
            out[f"{m}_{part}"] = None
        if tmpl is None or not tm:
            continue
        t = tmpl.for_shape(pyr.image.shape).image
        r0, r1 = part_rows(nb, part, max(params.rows_for(nb), t.shape[0]))
        for m, v in _match_both(pyr, params.downsample, r0, r1, t, params.sad_coarse, params.sad_stride,
                                tm).items():
            out[f"{m}_{part}"] = v
    if "stats" in methods:
        out.update(pulse_stat_scores(pyr, params))
    if "band" in methods:
        out.update(pulse_band_scores(pyr, params))
    if "band" in methods or "code" in methods:
        out.update(pulse_code_scores(pyr, params, exclude_bins=exclude_bins))
    return out


def modem_scores(image, template: Optional[Template], params: ModemParams = ModemParams(),
                 methods=("ncc", "sad", "stats", "peak", "tile")) -> dict:
    """The modem detectors of one smoothed frame (document E, Sec. III.A.2): ``ncc`` and ``sad``
    (:class:`Match` of the template over the bottom ``search_frac`` of the rows, at the scale
    reduced ``params.downsample`` times; None without a template) and ``mean`` and ``median``
    (:func:`modem_stat_scores`), those of ``methods``. image: the smoothed frame or its
    :class:`Pyramid`."""
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    nb = pyr.image.shape[0]
    tm = tuple(m for m in methods if m in ("ncc", "sad"))
    out = {m: None for m in tm}
    if template is not None and tm:
        t = template.for_shape(pyr.image.shape).image
        r0, r1 = part_rows(nb, "bottom", max(int(round(params.search_frac * nb)), t.shape[0]))
        out.update(_match_both(pyr, params.downsample, r0, r1, t, params.sad_coarse, params.sad_stride, tm))
    if "stats" in methods:
        out.update(modem_stat_scores(pyr, params))
    if "peak" in methods:
        out["peak"] = modem_peak_score(pyr, params)
    if "tile" in methods:
        out["tile"] = modem_tile_score(pyr, params)
    return out


#: the score keys :func:`pulse_scores` and :func:`modem_scores` (with ``modem_spectral_score``)
#: compute: a model's detector must name one of them (a name outside them is never computed, and
#: a detector on a NaN score never fires)
PULSE_SCORES = frozenset(f"{m}_{part}" for part in ("top", "bottom") for m in ("ncc", "sad", "band", "code", "prom")) \
    | frozenset(f"{part}_{st}" for part in ("top", "bottom") for st in ("mean", "median"))
MODEM_SCORES = frozenset(("ncc", "sad", "mean", "median", "top_mean", "bottom_mean", "peak", "tile", "spectral"))


def score_info(name: str):
    """``(method, greater)`` of a score key of :func:`interference_scores`: the ``methods`` entry
    that computes it (``ncc``, ``sad``, ``stats``, ``band``, ``code`` for the code's scores and
    its prominence, ``spectral``, ``peak``, ``tile``) and whether a frame fires when the
    score is >= its threshold (True) or <= (False, SAD); ``(None, None)`` for keys that are no
    score (the statistics' positions, ``*_col``)."""
    parts = name.split("_")
    if parts[-1] in ("col", "rows", "width"):
        return None, None
    if "band" in parts:
        return "band", True
    if "code" in parts or "prom" in parts:
        return "code", True
    if "peak" in parts:
        return "peak", True
    if "tile" in parts:
        return "tile", True
    if "sad" in parts:
        return "sad", False
    if "ncc" in parts:
        return "ncc", True
    if "mean" in parts or "median" in parts:
        return "stats", True
    if "spectral" in parts:
        return "spectral", True
    return None, None


def interference_scores(image, model: "InterferenceModel", pulse_methods=("ncc", "sad", "stats", "band"),
                        modem_methods=("ncc", "sad", "stats", "spectral", "peak", "tile"),
                        exclude_bins: Optional[tuple] = None) -> dict:
    """Every pulse and modem score of one smoothed frame, one :class:`Pyramid` shared:
    ``{"pulse": pulse_scores(...), "modem": modem_scores(...)}`` (``exclude_bins``: see
    :func:`pulse_code_scores`)."""
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    out = {"pulse": pulse_scores(pyr, model.pulse, model.pulse_params, pulse_methods, exclude_bins),
           "modem": modem_scores(pyr, model.modem, model.modem_params, modem_methods)}
    if model.modem_spectrum is not None and "spectral" in modem_methods:
        out["modem"]["spectral"] = modem_spectral_score(pyr, model.modem_spectrum, model.modem_params)
    return out


# ----------------------------------------------------------------------------------------------
# marking
# ----------------------------------------------------------------------------------------------

def pulse_boxes(templates: PulseTemplates, top: Optional[Match], bottom: Optional[Match],
                top_hit: bool, bottom_hit: bool, shape, skip: tuple = ()) -> list:
    """The areas marked as pulse noise, ``[(r0, r1, c0, c1)]`` (document E, Sec. II.B.1: "the pixels
    within the area of the up-pulse and bottom-pulse template at the detected distance").

    A part whose detector fired is marked at its own match; when only one part fired, the other
    part's template is marked at its own best rows but at the *detected distance* (the columns of
    the part that fired: the band is one range band across the fan). The templates' context
    columns are not marked. ``shape``: the frame's (rows, cols). ``skip``: parts not to mark here
    (ours: a part another method has marked, :func:`pulse_marks`)."""
    nb, nr = shape
    parts = {"top": (templates.top, top, top_hit), "bottom": (templates.bottom, bottom, bottom_hit)}
    fired = [p for p, (t, m, hit) in parts.items() if hit and t is not None and m is not None]
    if not fired:
        return []
    boxes = []
    for p, (t, m, hit) in parts.items():
        if t is None or m is None or p in skip:
            continue
        t = t.for_shape(shape)
        th, tw = t.image.shape
        if p in fired:
            band_c0 = m.col + t.margin_cols
        else:
            src_t = parts[fired[0]][0].for_shape(shape)
            band_c0 = parts[fired[0]][1].col + src_t.margin_cols
        c0, c1 = band_c0, band_c0 + tw - 2 * t.margin_cols
        r0, r1 = m.row, m.row + th
        boxes.append((max(0, r0), min(nb, r1), max(0, c0), min(nr, c1)))
    return boxes


def pulse_mask(shape, boxes) -> np.ndarray:
    """Boolean (rows, cols) mask, True inside the ``boxes`` of :func:`pulse_boxes`."""
    m = np.zeros(shape, dtype=bool)
    for r0, r1, c0, c1 in boxes:
        m[r0:r1, c0:c1] = True
    return m


def modem_mask(image: np.ndarray, background, levels, n_sigma: float = 3.0) -> np.ndarray:
    """The modem pixels of a frame found to hold modem noise (document E, Sec. II.B.2)::

        P_mn(a, r) = 1  if t_bg(a) < I(a, r) < t_mn(a),  else 0,   t_bg(a) = mu_a + n_sigma sigma_a

    image: smoothed polar frame; background: per-bearing ``mu``, ``sigma`` (a
    :class:`~sonarkit.fls.background.BackgroundModel`, a dict or a pair of arrays); levels: the
    per-bearing ``t_mn`` (:class:`ModemLevels` or an array). Returns a boolean mask."""
    img = np.asarray(image, dtype=np.float32)
    nb = img.shape[0]
    mu, sigma = _mu_sigma(background, nb)
    t_mn = levels.for_beams(nb) if isinstance(levels, ModemLevels) else np.asarray(levels, dtype=float)
    if t_mn.shape != (nb,):
        raise ValueError(f"modem levels: need {nb} bearings")
    t_bg = (mu + n_sigma * sigma)[:, None]
    return (img > t_bg) & (img < t_mn.astype(np.float32)[:, None])


#: the median of the log of an exponential variable less its mean log (ln ln 2 + Euler's gamma)
_LOG_MEDIAN_OFFSET = math.log(math.log(2.0)) + 0.5772156649015329


@dataclass(frozen=True)
class DestripeParams:
    """The modem pattern's removal (ours, issue 9; :func:`modem_pattern`). The document marks every
    pixel between the background's 3 sigma and the modem level as modem noise (Sec. II.B.2), and so
    hides whatever lies under the pattern: the ground and the obstacles. The pattern is periodic
    (rectangles in sloping stripes), so its power sits in a few spectral peaks; they are taken out
    of the frame's spectrum (a notch filter, as periodic noise is removed from images).

    peak_factor: a frequency belongs to the pattern when its power is this many times the level of
        the frequencies beside it along range (ours; against 10, on the modem frames of
        development seeds 40-47 with this function's first version: more obstacles found under
        the pattern on four seeds, fewer on two, and fewer of speckle's chance peaks). That level is
        their mean log power plus 0.21 (``ln ln 2`` plus Euler's gamma): the median of exponential
        (speckle) powers, quick to compute, less robust than a median where the pattern's own
        harmonics fall inside the window.
    peak_window: that window, in range frequencies (ours: along range only, so that the
        broadband range structure every bearing shares, a pulse code or an edge, is no peak).
    grow: the peaks widened by this many frequencies each way (the pattern's finite extent
        spreads them; ours).
    axis_bins: frequencies within this many of either axis are never the pattern's (the range and
        bearing profiles: the ground's onset, the gain; ours).
    fit_px: the pattern's local amplitude is fitted over windows of this many pixels (about two
        periods: the pattern covers part of the frame and its strength varies; ours).
    max_gain: the local amplitude's upper bound, in units of the frame's global pattern (ours).
    min_corr, full_corr: the pattern counts where it explains the frame's local detail: its
        correlation with the detail over three ``fit_px`` windows, none below ``min_corr``, all
        from ``full_corr`` on, linearly between (ours; 0.1 / 0.2 let speckle's chance agreement
        through away from the pattern on a few of 41 drawn test scenes; on the development seeds'
        modem frames 135 of 469 obstacles found with it, 130 with these; 132 after the fit maps
        moved to the coarse grid).
    floor_quantile: the pattern adds light on its cells and none between them, so its zero is its
        floor: this quantile of the periodic part over the frame (one level, as the periodic part
        is the same everywhere; the cells between are 30-70 % of the area; ours). A floor measured
        per block instead (tried) was lifted where a block straddles the pattern's edge and left
        the cells there to be taken for objects.
    """

    peak_factor: float = 20.0
    peak_window: int = 31
    grow: int = 1
    axis_bins: int = 2
    fit_px: int = 41
    max_gain: float = 2.0
    min_corr: float = 0.15
    full_corr: float = 0.25
    floor_quantile: float = 0.2

    def __post_init__(self):
        if not (self.peak_factor > 1 and self.peak_window >= 3 and self.grow >= 0 and self.axis_bins >= 0
                and self.fit_px >= 3 and self.max_gain > 0 and 0 <= self.min_corr < self.full_corr <= 1
                and 0 <= self.floor_quantile <= 1):
            raise ValueError("DestripeParams: peak_factor > 1, peak_window >= 3, grow >= 0, axis_bins >= 0, "
                             "fit_px >= 3, max_gain > 0, 0 <= min_corr < full_corr <= 1, 0 <= floor_quantile <= 1")


def modem_pattern(image: np.ndarray, params: DestripeParams = DestripeParams()) -> np.ndarray:
    """Ours (issue 9): the periodic modem pattern of a smoothed polar frame, as an image of the
    frame's shape to subtract from it (``image - modem_pattern(image)`` shows the ground and the
    objects under the pattern). The frame's spectrum (its mean removed) keeps only its peaks (see
    :class:`DestripeParams`), away from both axes; the inverse transform is the global pattern
    ``P``; its local amplitude ``g`` is the least-squares fit of ``P`` to the frame's local detail
    over ``fit_px`` windows where the pattern is (weighted by its presence ``w``: ``P``'s
    correlation with the detail over three windows, ``min_corr`` / ``full_corr``), clipped to
    ``[0, max_gain]``; its edge is blurred over about half a window each way. The pattern adds
    light on its cells and none between, so its zero is the floor of ``P`` (``floor_quantile``).
    Returns ``g w (P - floor)`` (float32): about 40 % of a pattern's mean on drawn test scenes (the
    peaks miss the cells' sharp edges), the rest of its variation down to what the cells' own
    levels leave (:class:`~sonarkit.fls.pipeline.ClassifyParams` ``modem_margin`` takes more).
    Speckle, objects and range profiles have no peak ``peak_factor`` times their neighbours: on a
    frame without the pattern it is about zero (the chain only calls it on frames its modem
    detector found). 6-8 ms on a 1024 x 461 frame (one core of this machine).

    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> r, c = np.mgrid[0:256, 0:128]
    >>> stripes = 40.0 * (np.mod(r - 1.7 * c, 24) < 12)
    >>> img = (rng.normal(50, 3, (256, 128)) + stripes).astype(np.float32)
    >>> clean = img - modem_pattern(img)
    >>> float(np.std(img[:, 20:100])) > 15, float(np.std(clean[:, 20:100])) < 8
    (True, True)
    """
    import cv2
    from scipy import fft as sfft

    p = params
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    if h < 2 * p.axis_bins + 4 or w < 2 * p.axis_bins + 4:
        return np.zeros((h, w), np.float32)
    fin = np.isfinite(img)
    if not fin.all():
        img = np.where(fin, img, np.float32(img[fin].mean() if fin.any() else 0.0))
    # (mirrored out to the transform's next fast sizes, 461 bins being prime: the pattern runs on
    # over the frame's far edge instead of stopping at a wall of zeros)
    n1, n2 = sfft.next_fast_len(h, real=True), sfft.next_fast_len(w, real=True)
    x = img - np.float32(img.mean())
    if (n1, n2) != (h, w):
        x = np.pad(x, ((0, n1 - h), (0, n2 - w)), mode="symmetric")
    F = sfft.rfft2(x, workers=1)
    L = np.log(F.real ** 2 + F.imag ** 2 + np.float32(1e-12))
    # the level beside each frequency along range: the mean log power over the window (mirrored),
    # plus 0.21, the median's offset from it for speckle (exponential powers: ln ln 2 + Euler's gamma)
    hw = int(p.peak_window) // 2
    bgl = cv2.blur(np.pad(L, ((0, 0), (hw, hw)), mode="reflect"), (2 * hw + 1, 1))[:, hw:hw + L.shape[1]]
    hot = L > bgl + np.float32(math.log(p.peak_factor) + _LOG_MEDIAN_OFFSET)
    u = np.minimum(np.arange(n1), n1 - np.arange(n1))
    off = (u > p.axis_bins)[:, None] & (np.arange(F.shape[1]) > p.axis_bins)[None, :]
    hot &= off
    if p.grow > 0:
        gk = 2 * int(p.grow) + 1
        hot = cv2.dilate(hot.view(np.uint8), np.ones((gk, gk), np.uint8)).view(bool) & off
    if not hot.any():
        return np.zeros((h, w), np.float32)
    P = np.ascontiguousarray(sfft.irfft2(np.where(hot, F, 0), s=(n1, n2), workers=1)[:h, :w], dtype=np.float32)

    # window means as smooth maps: on a grid of 4 x 4 block means (the windows are 41 and 123
    # pixels wide), brought back to the frame's pixels bilinearly only where needed
    f = 4 if min(h, w) >= 16 * 4 else 1
    hs, ws = max(1, h // f), max(1, w // f)

    def down(x):
        return x if f == 1 else cv2.resize(x, (ws, hs), interpolation=cv2.INTER_AREA)

    def up(x):
        return x if f == 1 else cv2.resize(x, (w, h), interpolation=cv2.INTER_LINEAR)

    def mean(x, n):                                                # x on the grid
        m = max(1, int(round(n / f))) | 1                          # odd: centred
        return cv2.blur(x, (m, m), borderType=cv2.BORDER_REPLICATE)

    k = int(p.fit_px)
    detail = img - up(mean(down(img), k))
    dP, PP, dd = down(detail * P), down(P * P), down(detail * detail)
    # the pattern is where it explains the frame's local detail (their correlation over three
    # windows): elsewhere the global pattern's chance agreement with texture is no modem
    K = 3 * k
    r = mean(dP, K) / np.sqrt((mean(PP, K) + 1e-12) * (mean(dd, K) + 1e-12))
    there = np.clip((r - p.min_corr) / (p.full_corr - p.min_corr), 0.0, 1.0).astype(np.float32)
    # its amplitude fitted over the window where it is (weighted by that presence: a window across
    # the pattern's edge would otherwise fit it too faint inside)
    g = np.clip(mean(dP * there, k) / (mean(PP * there, k) + 1e-12), 0.0, p.max_gain)
    gw = up((g * there).astype(np.float32))
    # the pattern adds light on its cells and none between them: its floor (the cells between,
    # where the periodic part is lowest; one level over the frame, as the periodic part is) is its
    # zero, so that its mean comes out with it
    floor = np.float32(np.quantile(P, p.floor_quantile))
    return (gw * (P - floor)).astype(np.float32)


def pattern_mask(pattern: np.ndarray, background, n_sigma: float = 3.0) -> np.ndarray:
    """Ours (issue 9): the modem's pixels as :func:`modem_pattern` finds them, the cells where the
    pattern adds more than ``n_sigma`` of the bearing's background standard deviation (in the
    background test's units: a :class:`~sonarkit.fls.background.BackgroundModel` with a range
    profile divides by it). Boolean mask."""
    pat = np.asarray(pattern, dtype=np.float32)
    nb, nr = pat.shape
    if hasattr(background, "test_arrays"):
        prof, _, sg = background.test_arrays(nr)
        if prof is not None:
            pat = pat / prof[None, :]
        sg = np.asarray(sg, dtype=np.float32).reshape(-1)
    else:
        sg = _mu_sigma(background, nb)[1]
    if sg.shape != (nb,):
        raise ValueError(f"background: need {nb} bearings")
    return pat > (float(n_sigma) * sg)[:, None]


# ----------------------------------------------------------------------------------------------
# learning from annotated frames
# ----------------------------------------------------------------------------------------------

def _resize_to(img: np.ndarray, h: int, w: int) -> np.ndarray:
    if img.shape == (h, w):
        return img
    import cv2

    shrink = img.shape[0] * img.shape[1] > h * w
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def learn_pulse_templates(frames_polar, labels, params: PulseParams = PulseParams(),
                          smoothed: bool = False) -> PulseTemplates:
    """The top-pulse and bottom-pulse templates from annotated frames (document E, Sec. II.B.1:
    "The template sizes for the top-pulse noise and bottom-pulse noise templates were determined
    separately as the average of all annotated pulse sub-images").

    frames_polar: polar frames (2-D arrays or :class:`~sonarkit.core.fls.FLSFrame`), all one shape;
    labels: their label images (``LABELS["pulse"]`` marks pulse pixels); params: the part sizes;
    smoothed: the frames are already smoothed (else the 5 x 5 Gaussian is applied).

    Per frame and part (the first / last ``part_rows`` rows), the pulse pixels' bounding box,
    widened by ``context_cols`` on each side, is a sub-image. The template's size is the mean size
    of the sub-images (their mean band width plus the context); each sub-image is resized to it and
    they are averaged. A part no frame shows gets None."""
    imgs, labs = _prepare(frames_polar, labels, smoothed)
    out = {}
    for part in ("top", "bottom"):
        crops, sizes, row0s, shape = [], [], [], None
        for im, lab in zip(imgs, labs):
            nb, nr = im.shape
            shape = im.shape
            r0, r1 = part_rows(nb, part, params.rows_for(nb))
            m = lab[r0:r1] == PULSE
            if m.sum() < params.min_pixels:
                continue
            rr = np.nonzero(m.any(axis=1))[0]
            cc = np.nonzero(m.any(axis=0))[0]
            a, b = r0 + rr[0], r0 + rr[-1] + 1
            ctx = int(round(params.context_cols * nr / DOC_SHAPE[1]))
            c, d = cc[0], cc[-1] + 1
            sizes.append((b - a, d - c))
            crops.append((im, a, b, c, d, ctx))
            row0s.append(a)
        if not crops:
            out[part] = None
            continue
        h = int(round(np.mean([s[0] for s in sizes])))
        wb = int(round(np.mean([s[1] for s in sizes])))
        ctx = crops[0][5]
        acc = np.zeros((h, wb + 2 * ctx), dtype=np.float64)
        for im, a, b, c, d, _ in crops:
            # the band resized to the mean band size, each context strip to (h, ctx)
            pieces = [_resize_to(np.ascontiguousarray(_edge_cols(im, a, b, c - ctx, c)), h, ctx)] if ctx else []
            pieces.append(_resize_to(np.ascontiguousarray(im[a:b, c:d]), h, wb))
            if ctx:
                pieces.append(_resize_to(np.ascontiguousarray(_edge_cols(im, a, b, d, d + ctx)), h, ctx))
            acc += np.hstack(pieces)
        out[part] = Template((acc / len(crops)).astype(np.float32), shape, ctx, float(np.mean(row0s)), len(crops))
    return PulseTemplates(out["top"], out["bottom"])


def _edge_cols(im, a, b, c0, c1):
    """Columns c0..c1 of rows a..b, edge-replicated beyond the frame."""
    nr = im.shape[1]
    cols = np.clip(np.arange(c0, c1), 0, nr - 1)
    return im[a:b][:, cols]


def learn_modem_template(frames_polar, labels, params: ModemParams = ModemParams(),
                         smoothed: bool = False) -> Template:
    """A modem template from annotated frames (document E, Sec. II.B.2: templates "cropped
    directly from randomly sampled images" of each site, and their average).

    In each frame with modem pixels, the crop of ``params.template_for(shape)`` pixels is taken,
    inside the bottom ``search_frac`` of the rows, where the window holds the most modem-labelled
    pixels; every crop after the first is shifted (within ``align_shift``) to its best NCC with the
    first one (the pattern's phase differs between frames), and the crops are averaged."""
    import cv2

    imgs, labs = _prepare(frames_polar, labels, smoothed)
    ref, acc, n, shape, row0s = None, None, 0, None, []
    for im, lab in zip(imgs, labs):
        nb, nr = im.shape
        shape = im.shape
        h, w = params.template_for(im.shape)
        band0 = nb - max(h, int(round(params.search_frac * nb)))
        m = (lab[band0:] == MODEM).astype(np.float32)
        if m.sum() < params.min_pixels:
            continue
        # modem pixels in every h x w window whose top-left is (i, j): a box filter, anchored
        dens = cv2.boxFilter(m, -1, (w, h), anchor=(0, 0), normalize=False, borderType=cv2.BORDER_CONSTANT)
        dens = dens[: m.shape[0] - h + 1, : m.shape[1] - w + 1]
        i, j = np.unravel_index(int(np.argmax(dens)), dens.shape)
        r, c = band0 + int(i), int(j)
        if ref is None:
            ref = im[r:r + h, c:c + w].astype(np.float32)
            crop = ref
        else:
            s = params.align_shift
            ra, rb = max(0, r - s), min(nb, r + h + s)
            ca, cb = max(0, c - s), min(nr, c + w + s)
            big = np.ascontiguousarray(im[ra:rb, ca:cb])
            _, (dr, dc) = _ncc_small(big, ref)
            crop = big[dr:dr + h, dc:dc + w]
            r = ra + dr
        acc = crop.astype(np.float64) if acc is None else acc + crop
        row0s.append(r)
        n += 1
    if n == 0:
        raise ValueError("no annotated modem frame to learn a modem template from")
    return Template((acc / n).astype(np.float32), shape, 0, float(np.mean(row0s)), n)


@lru_cache(maxsize=8)
def _hann(shape) -> np.ndarray:
    return np.outer(np.hanning(shape[0]), np.hanning(shape[1])).astype(np.float32)


def _band_spectrum(band: np.ndarray) -> np.ndarray:
    """The normalised power spectrum of one image part: row and column means removed (the range
    profile of ground and background, the bearing profile of the gain), a Hann window, ``rfft2``,
    the zero-frequency row and column cleared, the total scaled to 1 (so gain does not matter)."""
    b = band.astype(np.float32)
    b = b - b.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=0, keepdims=True)
    p = np.abs(np.fft.rfft2(b * _hann(b.shape))) ** 2
    p[0, :] = 0
    p[:, 0] = 0
    return (p / max(float(p.sum()), 1e-12)).astype(np.float32)


def _spectral_parts(pyr: "Pyramid", params: "ModemParams"):
    nb = pyr.image.shape[0]
    f = params.downsample
    n = max(2 * f, int(round(params.spectral_frac * nb)))
    n -= n % f
    return [pyr.rows(f, 0, n)[0], pyr.rows(f, nb - n, nb)[0]], n


def learn_modem_spectrum(frames_polar, labels, params: ModemParams = ModemParams(),
                         smoothed: bool = False) -> Template:
    """Ours, beyond the document: a *phase-invariant* modem template. The document's spatial
    templates fail when the pattern's phase, period and slope vary between frames (as in our
    simulator); its power spectrum does not depend on the phase. From annotated frames, the mean
    normalised power spectrum (:func:`_band_spectrum`) of the top / bottom ``spectral_frac`` parts
    covered by modem (at least ``spectral_min_cover`` of their pixels) minus that of the parts
    with no modem pixel; returned as a :class:`Template` whose ``image`` is that spectral weight
    (``frame_shape`` the frames', ``n_samples`` the modem parts used). Score:
    :func:`modem_spectral_score`."""
    imgs, labs = _prepare(frames_polar, labels, smoothed)
    pos, neg, shape = [], [], None
    for im, lab in zip(imgs, labs):
        shape = im.shape
        parts, n = _spectral_parts(Pyramid(im), params)
        for band, lb in zip(parts, (lab[:n], lab[im.shape[0] - n:])):
            cover = float((lb == MODEM).mean())
            if cover >= params.spectral_min_cover:
                pos.append(_band_spectrum(band))
            elif cover == 0:
                neg.append(_band_spectrum(band))
    if not pos or not neg:
        raise ValueError("learn_modem_spectrum needs parts with and without modem noise")
    w = np.mean(pos, axis=0) - np.mean(neg, axis=0)
    return Template(w.astype(np.float32), shape, 0, 0.0, len(pos))


def modem_spectral_score(image, spectrum: Template, params: ModemParams = ModemParams()) -> float:
    """Ours: the higher, over the top and bottom ``spectral_frac`` parts, of the dot product of the
    part's normalised power spectrum with the learned weight of :func:`learn_modem_spectrum`
    (higher = more modem-like). image: a smoothed frame or its :class:`Pyramid` of the shape the
    weight was learned at (other shapes: NaN)."""
    pyr = image if isinstance(image, Pyramid) else Pyramid(image)
    parts, _ = _spectral_parts(pyr, params)
    best = -math.inf
    for band in parts:
        p = _band_spectrum(band)
        if p.shape != spectrum.image.shape:
            return float("nan")
        best = max(best, float((p * spectrum.image).sum()))
    return best


def learn_modem_levels(frames_polar, labels, background, params: ModemParams = ModemParams(),
                       smoothed: bool = False) -> ModemLevels:
    """The per-bearing modem level ``t_mn`` (document E, Sec. II.B.2: "the mean of the brightest
    pixels for each angle of a set of 20 annotated images only containing modem noise").

    Per frame and bearing, the modem-labelled pixels above ``t_bg = mu + n_sigma sigma`` of the
    ``background`` are sorted and the mean of their brightest ``brightest_fraction`` taken; the
    level is that mean averaged over the frames. Bearings no frame has modem pixels at are
    interpolated from their neighbours."""
    imgs, labs = _prepare(frames_polar, labels, smoothed)
    if not imgs:
        raise ValueError("no frames to learn modem levels from")
    nb = imgs[0].shape[0]
    mu, sigma = _mu_sigma(background, nb)
    t_bg = mu + params.n_sigma * sigma
    total = np.zeros(nb)
    count = np.zeros(nb)
    n_used = 0
    for im, lab in zip(imgs, labs):
        if im.shape[0] != nb:
            raise ValueError("modem-level frames must share one beam count")
        sel = (lab == MODEM) & (im > t_bg[:, None])
        if sel.sum() < params.min_pixels:
            continue
        n_used += 1
        vals = np.where(sel, im, -np.inf)
        k = sel.sum(axis=1)
        srt = -np.sort(-vals, axis=1)                                 # descending per bearing
        for b in np.nonzero(k)[0]:
            top = max(1, int(math.ceil(params.brightest_fraction * k[b])))
            total[b] += srt[b, :top].mean()
            count[b] += 1
    ok = count > 0
    if not ok.any():
        raise ValueError("no annotated modem pixels above the background to learn modem levels from")
    lv = np.interp(np.arange(nb), np.nonzero(ok)[0], total[ok] / count[ok])
    return ModemLevels(lv, n_used)


# ----------------------------------------------------------------------------------------------
# ROC
# ----------------------------------------------------------------------------------------------

def roc(scores, truth, greater: bool = True):
    """Receiver operating characteristic of a frame-level detector.

    scores: one score per frame; truth: True where the frame holds the interference; greater: the
    decision is ``score >= threshold`` (NCC, statistics) or, when False, ``score <= threshold``
    (SAD). NaN scores never fire. Returns ``(fpr, tpr, thresholds)``, one entry per distinct score
    plus a first one (threshold +-inf: nothing fires), fpr and tpr non-decreasing."""
    s = np.asarray(scores, dtype=float).reshape(-1)
    t = np.asarray(truth, dtype=bool).reshape(-1)
    if s.shape != t.shape:
        raise ValueError("roc: one truth value per score")
    o = s if greater else -s
    o = np.where(np.isnan(o), -np.inf, o)
    order = np.argsort(-o, kind="mergesort")
    so, to = o[order], t[order]
    last = np.r_[np.nonzero(np.diff(so))[0], len(so) - 1] if len(so) else np.array([], int)
    tp = np.cumsum(to)[last]
    fp = np.cumsum(~to)[last]
    P, N = max(int(t.sum()), 1), max(int((~t).sum()), 1)
    thr = np.r_[np.inf, so[last]]
    return np.r_[0.0, fp / N], np.r_[0.0, tp / P], (thr if greater else -thr)


def threshold_at_fpr(scores, truth, max_fpr: float, greater: bool = True):
    """The threshold detecting the most positives with a false-positive rate at most ``max_fpr``
    on these frames: ``(threshold, tpr, fpr)``. Of the thresholds that detect that many, the
    highest (the budget is not spent on negatives that detect nothing more: when the classes are
    apart, the threshold sits in the gap between the lowest positive needed and the next score
    below it, not at the negatives' edge), halfway between the last score admitted and the next
    one (a margin on both sides); with none admissible, just beyond the highest score."""
    fpr, tpr, thr = roc(scores, truth, greater)
    ok = np.nonzero(fpr <= max_fpr + 1e-12)[0]
    k = int(ok[np.argmax(tpr[ok] >= tpr[ok[-1]])])                 # the first reaching the best rate
    o = thr if greater else -thr                                   # oriented: higher fires
    if k == 0:
        top = o[1] if len(o) > 1 else 0.0
        th = top + max(abs(top) * 1e-6, 1e-9)
    elif k + 1 < len(o) and np.isfinite(o[k + 1]):
        th = (o[k] + o[k + 1]) / 2
    else:
        th = o[k] - max(abs(o[k]) * 1e-6, 1e-9)
    return (float(th) if greater else float(-th)), float(tpr[k]), float(fpr[k])


def decide(score, threshold: float, greater: bool = True) -> bool:
    """A frame-level decision: ``score >= threshold`` (or ``<=`` when not ``greater``); a
    :class:`Match` is read by its score; None or NaN never fires."""
    if score is None:
        return False
    s = float(score.score if isinstance(score, Match) else score)
    if math.isnan(s):
        return False
    return s >= threshold if greater else s <= threshold
