"""The ground model of document E (Sec. II.C, III.B, IV.B): a learned template fitted by Nelder-Mead.

"The image of the ground changes position and rotation relative to the vehicle. The ground is also
better represented in a Cartesian space image. [...] the template has five design parameters. It
can be translated in x and y, rotated, and scaled by width and height independently. The template
is scored on its fit using normalized cross-correlation [and] fitted to the image using
Nelder-Mead" (document E, Sec. II.C). In this module:

* :func:`learn_ground_template` -- the template is *learned* from annotated Cartesian frames, as the
  document's G_av ("created by averaging forty ground images together"): per frame the bounding
  box of the annotated ground, padded by a margin, is cropped (the pixels around the ground kept
  as they are: the water in front of the ground and the fan's border are what the fit sees),
  resized to a common grid and averaged. Beside the mean intensity the template keeps the share
  of frames in which each cell was ground (its ground mask is that share >= 0.5), its nominal size
  in **metres** (so one template serves any Cartesian resolution), a default centre and the top
  edge of its ground.
* :func:`ground_seeds` -- starting points: "Pixels not described with noise models were clustered
  by proximity. The center points of clusters larger than 300 pixels were used as the starting
  location for the ground template" (Sec. II.C).
* :func:`fit_ground` -- the 5-parameter fit, NCC maximised by Nelder-Mead from every seed ("the
  default template size was used for the initial scale. Six degrees was chosen as the initial
  rotation"), the best over seeds. Made fast (a few milliseconds a frame): the 5 x 5 Gaussian
  smoothed image is block-averaged by ``downsample``, and every evaluation samples the image into
  the template's own grid with one ``cv2.warpAffine`` (the inverse warp), so the template's mean
  and norm are computed once and the NCC is three dot products; seeds closer than a fraction of
  the template's width are merged and at most ``max_seeds`` used; iterations are capped.
* :func:`ground_mask_polar` / :func:`ground_top_edge` -- the fitted ground back in the polar frame
  (each polar cell looks up its Cartesian pixel) and its top edge, the nearest ground range per
  bearing, which obstacles' heights are measured against.
* :func:`ground_fit_score` / :func:`fit_class` -- the document's weighted score
  ``e = (Pixels_t + Pixels_a)(P_gnot + 1)`` and its classes (Sec. II.C, IV.B).

"Top" of the ground. The document's criterion is that "the top of the template ground and the
annotated ground align": the top is the ground's surface, the side facing the water the sonar
looks through, below which "any information [...] is caused by the acoustic ping penetrating the
medium". In our Cartesian images (forward up, apex at the bottom centre) the water lies between
the sonar and the ground's first echo, so the top of the ground is its **near** edge, per column
its lowest pixel in the picture, and "above" the ground means nearer the apex
(``water_side="near"``, the default). ``water_side="top"`` reads "above" literally as nearer the top
of the picture (the document's vertical-plane images, where the water is above the seabed).

Example
-------
>>> import numpy as np
>>> from sonarkit.fls.ground import ground_fit_score, fit_class
>>> a = np.zeros((10, 250), bool); a[:5, 25:225] = True        # annotated ground, 200 columns
>>> t = np.zeros_like(a); t[:6, 25:225] = True                 # template one row nearer
>>> e = ground_fit_score(t, a); e, fit_class(e)
(200.0, 'good')
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional, Sequence

import numpy as np

from ..core.jit import njit
from ..core.model import CartesianImage
from .background import floor_clipped_rows, order_stats, smooth

__all__ = ["GroundParams", "GroundTemplate", "GroundFit", "learn_ground_template", "ground_seeds", "nadir_line",
           "fit_ground", "ground_mask_polar", "ground_top_edge", "ground_fit_terms", "ground_fit_score",
           "fit_class", "FIT_CLASSES", "silhouette", "fitted_mask", "EdgeParams",
           "refine_ground_edge", "FrameStats"]

#: the document's classes of the weighted fit score (Sec. IV.B): (name, upper bound, bound included)
FIT_CLASSES = (("excellent", 200.0, False), ("good", 500.0, False), ("poor", 1000.0, True),
               ("unacceptable", math.inf, True))


@dataclass(frozen=True)
class GroundParams:
    """Settings of the ground fit; defaults are the document's where it gives them.

    min_cluster_px: a cluster of unexplained pixels seeds the fit when it is larger than this
        (300, document E, Sec. II.C).
    init_rotation_deg: starting rotation (6 degrees: "the sonar has a five degree tilt down and the
        vehicle tends to operate with a one degree down tilt", Sec. II.C). Positive is
        counter-clockwise in the picture.
    init_scale: starting width and height scales ((1, 1): "the default template size was used for
        the initial scale", Sec. II.C).
    threshold: the intensity threshold binarising an intensity image given to the fit score (59,
        "the average threshold for the background", Sec. II.C; 8-bit images).
    mask_level: a fitted pixel is ground where the warped template's ground share is at least this
        (0.5; ours, the document does not say how its fitted template was binarised beyond the
        threshold of 59, which is in its 8-bit units).
    downsample: the smoothed Cartesian image is block-averaged by this factor before the fit
        (ours, for speed); 0 chooses it so that one template cell is about one pixel.
    max_iter: Nelder-Mead iterations per seed (ours, for speed; the document records the number of
        iterations but gives no cap).
    max_seeds: at most this many seeds (the largest clusters, after merging) are considered (ours).
    n_starts: Nelder-Mead runs from this many of the starts, those of the highest NCC at their
        starting parameters (ours, for speed; the document fits from every seed).
    default_start: the template's default centre (its training frames' median) is a start beside
        the seeds (ours; it is the only start when there is no seed).
    merge_frac: seeds closer than this share of the template's nominal width are merged (ours).
    scale_bounds: the width and height scales are kept within these (ours).
    max_rotation_deg: the rotation is kept within +- this (ours).
    steps: the initial simplex's steps: x and y as shares of the template's nominal width and
        height, rotation in degrees, the two scales (ours).
    xatol, fatol: Nelder-Mead's tolerances, on parameters in units of ``steps`` and on the NCC.
    min_ncc: a fit whose NCC is below this is not accepted (empty mask; ours: the document always
        fits, but a frame can hold no ground).
    water_side: which side of the ground is its top (see the module docstring): "near" (the apex's
        side, our fans) or "top" (the top of the picture).
    mask_mode: how the fitted template becomes the ground mask (:func:`fitted_mask`):
        "beyond_edge" (everything beyond its top edge, the default) or "template" (its support).
    """

    min_cluster_px: int = 300
    init_rotation_deg: float = 6.0
    init_scale: tuple = (1.0, 1.0)
    threshold: float = 59.0
    mask_level: float = 0.5
    downsample: int = 0
    max_iter: int = 60
    max_seeds: int = 3
    n_starts: int = 2
    default_start: bool = True
    merge_frac: float = 0.25
    scale_bounds: tuple = (0.4, 2.5)
    max_rotation_deg: float = 30.0
    steps: tuple = (0.08, 0.08, 3.0, 0.08, 0.08)
    xatol: float = 0.05
    fatol: float = 1e-4
    min_ncc: float = 0.0
    water_side: str = "near"
    mask_mode: str = "beyond_edge"


def silhouette(mask: np.ndarray) -> np.ndarray:
    """A ground mask as an annotator outlines it (document E, Sec. III: the frames were annotated
    "by marking the silhouette of all objects"): per column, every pixel between the column's
    nearest and farthest ground pixels. Used on the masks templates are learned from (per-pixel
    labels of a textured bed are ragged) and available to evaluations."""
    m = np.asarray(mask, bool)
    if m.ndim != 2:
        h = m.shape[0]
        has = m.any(axis=0)
        first = np.argmax(m, axis=0)
        last = h - 1 - np.argmax(m[::-1], axis=0)
        r = np.arange(h)[:, None]
        return (r >= first[None, :]) & (r <= last[None, :]) & has[None, :]
    return _silhouette_nb(np.ascontiguousarray(m)).view(bool)


def _fill_outside(img: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``img`` with every pixel outside ``valid`` given the value of the nearest valid pixel of its
    row (rows without one: of the nearest row with one), so that the fan's border carries no
    contrast for the NCC."""
    h, w = img.shape
    if valid.all():
        return img
    cols = np.arange(w)
    left = np.maximum.accumulate(np.where(valid, cols[None, :], -1), axis=1)
    right = np.minimum.accumulate(np.where(valid, cols[None, :], w)[:, ::-1], axis=1)[:, ::-1]
    use_left = (left >= 0) & ((right >= w) | (cols[None, :] - left <= right - cols[None, :]))
    src = np.where(use_left, left, right)
    rows_ok = (src >= 0) & (src < w)
    out = np.take_along_axis(img, np.clip(src, 0, w - 1), axis=1)
    has = valid.any(axis=1)
    if not has.all():
        if not has.any():
            return np.zeros_like(img)
        idx = np.flatnonzero(has)
        near = idx[np.clip(np.searchsorted(idx, np.arange(h)), 0, len(idx) - 1)]
        prev = idx[np.clip(np.searchsorted(idx, np.arange(h)) - 1, 0, len(idx) - 1)]
        near = np.where(np.abs(prev - np.arange(h)) < np.abs(near - np.arange(h)), prev, near)
        out = np.where(has[:, None], out, out[near])
    return np.where(rows_ok | ~has[:, None], out, img).astype(np.float32, copy=False)


def _prepare(a: np.ndarray, valid: Optional[np.ndarray], smoothed: bool, f: int = 1):
    """The image the fit and the learning see: smoothed with the 5 x 5 Gaussian as a normalised
    convolution over the fan (``valid``; the zeros outside it do not darken its border), block-
    averaged by ``f`` and filled outside the fan (:func:`_fill_outside`). Returns (image, valid)."""
    a = np.ascontiguousarray(a, dtype=np.float32)
    v = (a != 0) if valid is None else np.asarray(valid, bool)
    vf = v.astype(np.float32)
    if smoothed:
        num, den = a * vf, vf
    else:
        num = smooth(a * vf)
        den = smooth(vf)
    if f > 1:
        num, den = _downsample(num, f), _downsample(den, f)
    img = num / np.maximum(den, 1e-3)
    vs = den >= 0.5
    return _fill_outside(img, vs), vs


def _water_at_bottom(water_side: str) -> bool:
    if water_side not in ("near", "top"):
        raise ValueError(f"water_side must be 'near' or 'top', not {water_side!r}")
    return water_side == "near"


@dataclass(frozen=True, eq=False)
class GroundTemplate:
    """A learned ground template (document E, Sec. II.C: G_av, the average of annotated grounds).

    intensity: (H, W) float32, the mean smoothed intensity of the cropped, resized training crops.
    ground: (H, W) float32, the share of training crops in which each cell is ground.
    width_m, height_m: the nominal size of the template's box in metres (the median over the
        training frames of the padded ground bounding box): scale 1 is this size.
    centre_xy_m: the default centre of the box, (x forward, y starboard), metres: where the fit
        starts when there is no seed.
    top_edge: (W,) per template column the top (water-side) edge of the template's ground, as a
        share of the template's height from its top row (NaN where the column holds no ground).
    ground_offset: (du, dv) the centroid of the template's ground relative to the box centre, as
        shares of width and height: a seed (a cluster's centroid) is put there.
    water_side: the side the top edge is on (see the module docstring).
    n_frames: how many annotated frames were averaged.
    """

    intensity: np.ndarray
    ground: np.ndarray
    width_m: float
    height_m: float
    centre_xy_m: tuple = (0.0, 0.0)
    top_edge: Optional[np.ndarray] = None
    ground_offset: tuple = (0.0, 0.0)
    water_side: str = "near"
    n_frames: int = 0

    def __post_init__(self):
        object.__setattr__(self, "intensity", np.ascontiguousarray(self.intensity, dtype=np.float32))
        object.__setattr__(self, "ground", np.ascontiguousarray(self.ground, dtype=np.float32))
        if self.intensity.ndim != 2 or self.intensity.shape != self.ground.shape:
            raise ValueError("GroundTemplate: intensity and ground must be 2-D arrays of one shape")
        if self.top_edge is None:
            object.__setattr__(self, "top_edge", _top_edge_share(self.ground >= 0.5, self.water_side))
        else:
            object.__setattr__(self, "top_edge", np.asarray(self.top_edge, dtype=float))

    @property
    def shape(self) -> tuple:
        return self.intensity.shape

    def to_dict(self) -> dict:
        """A JSON-serialisable dict (arrays as nested lists, intensities to 0.01, shares to
        0.001), for a model file."""
        te = [None if not np.isfinite(v) else round(float(v), 4) for v in self.top_edge]
        return {"kind": "ground_template", "shape": list(self.shape),
                "intensity": np.round(self.intensity.astype(float), 2).tolist(),
                "ground": np.round(self.ground.astype(float), 3).tolist(),
                "width_m": float(self.width_m), "height_m": float(self.height_m),
                "centre_xy_m": [float(v) for v in self.centre_xy_m], "top_edge": te,
                "ground_offset": [float(v) for v in self.ground_offset],
                "water_side": self.water_side, "n_frames": int(self.n_frames)}

    @classmethod
    def from_dict(cls, d: dict) -> "GroundTemplate":
        """The inverse of :meth:`to_dict`."""
        te = np.array([np.nan if v is None else v for v in d["top_edge"]], dtype=float) \
            if d.get("top_edge") is not None else None
        return cls(intensity=np.asarray(d["intensity"], dtype=np.float32),
                   ground=np.asarray(d["ground"], dtype=np.float32), width_m=float(d["width_m"]),
                   height_m=float(d["height_m"]), centre_xy_m=tuple(d.get("centre_xy_m", (0.0, 0.0))),
                   top_edge=te, ground_offset=tuple(d.get("ground_offset", (0.0, 0.0))),
                   water_side=d.get("water_side", "near"), n_frames=int(d.get("n_frames", 0)))


def _top_edge_share(mask: np.ndarray, water_side: str) -> np.ndarray:
    """Per column the top (water-side) edge of a boolean mask as a share of its height."""
    h = mask.shape[0]
    has = mask.any(axis=0)
    if _water_at_bottom(water_side):
        row = h - 1 - np.argmax(mask[::-1], axis=0)
        edge = (row + 1.0) / h
    else:
        edge = np.argmax(mask, axis=0) / h
    return np.where(has, edge, np.nan)


def _image_and_res(img, resolution):
    if isinstance(img, CartesianImage):
        return np.asarray(img.image), float(img.resolution), float(img.x_max), float(img.y_min)
    if resolution is None:
        raise ValueError("a bare array needs its resolution (metres a pixel): pass resolution=")
    a = np.asarray(img)
    return a, float(resolution), a.shape[0] * float(resolution), -a.shape[1] * float(resolution) / 2


def learn_ground_template(cart_images: Sequence, cart_masks: Sequence, shape: tuple = (48, 64),
                          margin: float = 0.15, smoothed: bool = False, resolution: Optional[float] = None,
                          water_side: str = "near", fill_masks: bool = True,
                          crop: str = "top_edge") -> GroundTemplate:
    """Learn a ground template from annotated Cartesian frames (document E, Sec. II.C: the template
    G_av "was created by averaging forty ground images together, ten images from each site").

    Per frame, the bounding box of the annotated ground is padded by ``margin`` times its size on
    every side and cropped (pixels beyond the image are 0, as outside the fan). The crop keeps the
    non-ground pixels as they are, since the water in front of the ground is the contrast the NCC
    fit locks on. Crop and mask are resized (area averaging) to ``shape`` (rows, cols) and averaged.
    The images are prepared as the fit prepares them: smoothed over the fan only, the pixels
    outside the fan (0, "an intensity of 0 only occurred in the border", Sec. III.A) filled from
    their row's nearest fan pixel, so that the fan's border is no feature of the template.

    Parameters
    ----------
    cart_images: the frames' Cartesian images (:class:`CartesianImage`, or arrays with
        ``resolution``), raw (smoothed here with the document's 5 x 5 Gaussian) or ``smoothed``.
    cart_masks: per frame a boolean ground mask of the image's shape (frames with an empty mask are
        skipped).
    shape: the template's grid, (rows, cols).
    margin: the padding of the bounding box, a share of its size on each side.
    resolution: metres a pixel of bare-array images.
    water_side: the side of the ground its top edge is on (see the module docstring).
    fill_masks: learn from the masks' :func:`silhouette` (per column from the nearest to the
        farthest ground pixel: an annotator's outline) rather than the masks as given.
    crop: "top_edge" (default): the box around the ground's top edge where it faces open water
        (columns whose pixel beyond the top, on the water side, is inside the fan and not ground:
        not the fan's border), padded by ``margin`` times its larger side; "bbox": the whole
        ground's bounding box padded by ``margin`` times each side (the document's cropping, which
        in a horizontal fan whose ground fills the fan is the whole fan, every frame alike, and
        averages the top edges away). A frame without such an edge falls back to "bbox".

    Returns the :class:`GroundTemplate`; its nominal size and default centre are the medians over the
    frames, in metres.
    """
    import cv2

    H, W = int(shape[0]), int(shape[1])
    acc_i = np.zeros((H, W), np.float64)
    acc_g = np.zeros((H, W), np.float64)
    sizes, centres = [], []
    n = 0
    for img, m in zip(cart_images, cart_masks):
        a, res, x_max, y_min = _image_and_res(img, resolution)
        m = np.asarray(m, bool)
        if m.shape != a.shape:
            raise ValueError(f"ground mask {m.shape} and image {a.shape} differ in shape")
        if not m.any():
            continue
        fan = a != 0
        a, _ = _prepare(a, fan, smoothed)
        if fill_masks:
            m = silhouette(m)
        box = _top_edge_box(m, fan, water_side) if crop == "top_edge" else None
        if box is None:
            rows = np.flatnonzero(m.any(axis=1))
            cols = np.flatnonzero(m.any(axis=0))
            box = (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1)
        r0, r1, c0, c1 = box
        pad = (margin * max(r1 - r0, c1 - c0),) * 2 if crop == "top_edge" else \
            (margin * (r1 - r0), margin * (c1 - c0))
        pr, pc = int(round(pad[0])), int(round(pad[1]))
        r0, r1, c0, c1 = r0 - pr, r1 + pr, c0 - pc, c1 + pc
        patch = _crop_zero(a, r0, r1, c0, c1)
        mcrop = _crop_zero(m.astype(np.float32), r0, r1, c0, c1)
        acc_i += cv2.resize(patch, (W, H), interpolation=cv2.INTER_AREA)
        acc_g += cv2.resize(mcrop, (W, H), interpolation=cv2.INTER_AREA)
        sizes.append(((c1 - c0) * res, (r1 - r0) * res))
        rc, cc = (r0 + r1) / 2 - 0.5, (c0 + c1) / 2 - 0.5
        centres.append((x_max - (rc + 0.5) * res, y_min + (cc + 0.5) * res))
        n += 1
    if n == 0:
        raise ValueError("no annotated ground to learn a template from")
    ground = (acc_g / n).astype(np.float32)
    gm = ground >= 0.5
    if gm.any():
        vv, uu = np.nonzero(gm)
        off = ((uu.mean() + 0.5) / W - 0.5, (vv.mean() + 0.5) / H - 0.5)
    else:
        off = (0.0, 0.0)
    w_m, h_m = np.median(np.array(sizes), axis=0)
    cx, cy = np.median(np.array(centres), axis=0)
    return GroundTemplate(intensity=(acc_i / n).astype(np.float32), ground=ground, width_m=float(w_m),
                          height_m=float(h_m), centre_xy_m=(float(cx), float(cy)), ground_offset=off,
                          water_side=water_side, n_frames=n)


def _top_edge_box(m: np.ndarray, fan: np.ndarray, water_side: str):
    """(r0, r1, c0, c1): the box of the columns' top-edge pixels that face open water (the pixel
    beyond on the water side is inside the fan and not ground), or None when fewer than 3."""
    h = m.shape[0]
    has = m.any(axis=0)
    if _water_at_bottom(water_side):
        top = h - 1 - np.argmax(m[::-1], axis=0)
        nxt = top + 1
    else:
        top = np.argmax(m, axis=0)
        nxt = top - 1
    cols = np.arange(m.shape[1])
    inside = has & (nxt >= 0) & (nxt < h)
    nx = np.clip(nxt, 0, h - 1)
    open_ = inside & fan[nx, cols] & ~m[nx, cols]
    c = np.flatnonzero(open_)
    if len(c) < 3:
        return None
    t = top[c]
    return int(t.min()), int(t.max()) + 1, int(c[0]), int(c[-1]) + 1


def _crop_zero(a: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    """``a[r0:r1, c0:c1]`` with zeros where the box leaves the array."""
    out = np.zeros((r1 - r0, c1 - c0), np.float32)
    sr0, sr1, sc0, sc1 = max(r0, 0), min(r1, a.shape[0]), max(c0, 0), min(c1, a.shape[1])
    if sr1 > sr0 and sc1 > sc0:
        out[sr0 - r0:sr1 - r0, sc0 - c0:sc1 - c0] = a[sr0:sr1, sc0:sc1]
    return out


def ground_seeds(unexplained_mask_cart: np.ndarray, min_pixels: int = 300, link_px: int = 0) -> np.ndarray:
    """Starting points of the ground fit (document E, Sec. II.C): "Pixels not described with noise
    models were clustered by proximity. The center points of clusters larger than 300 pixels were
    used as the starting location for the ground template."

    Parameters
    ----------
    unexplained_mask_cart: boolean Cartesian image, True where no noise model describes the pixel.
    min_pixels: a cluster is used when it holds more than this many pixels (300).
    link_px: pixels closer than this are one cluster (the mask is dilated by a disc of this radius
        for the labelling only; sizes and centroids count the original pixels). 0: 8-connected
        neighbours only.

    Returns an (n, 2) array of cluster centroids (col, row) in pixels, the largest cluster first.
    """
    import cv2

    m = np.asarray(unexplained_mask_cart)
    m = m.view(np.uint8) if m.dtype == bool and m.flags.c_contiguous else np.ascontiguousarray(m, dtype=np.uint8)
    if not m.any():
        return np.zeros((0, 2))
    lab_src = m
    if link_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * link_px + 1, 2 * link_px + 1))
        lab_src = cv2.dilate(m, k)
    if link_px <= 0:
        # the labels alone (the same labelling as connectedComponentsWithStats), the areas and the
        # centroids (OpenCV's: integer coordinate sums over the area, in double) in one compiled
        # pass: most of connectedComponentsWithStats' time is its per-pixel statistics
        n, labels = cv2.connectedComponents(m, connectivity=8)
        cnt_i, sx, sy = _label_sums_nb(labels, int(n))
        cnt = cnt_i.astype(float)
        keep = np.flatnonzero(cnt > min_pixels)
        keep = keep[keep > 0]
        keep = keep[np.argsort(-cnt[keep], kind="stable")]
        if not len(keep):
            return np.zeros((0, 2))
        return np.column_stack([sx[keep] / cnt[keep], sy[keep] / cnt[keep]])
    n, labels = cv2.connectedComponents(lab_src, connectivity=8)
    lab = labels[m.astype(bool)]
    rr, cc = np.nonzero(m)
    cnt = np.bincount(lab, minlength=n).astype(float)
    sr = np.bincount(lab, weights=rr, minlength=n)
    sc = np.bincount(lab, weights=cc, minlength=n)
    keep = np.flatnonzero(cnt > min_pixels)
    keep = keep[keep > 0]
    keep = keep[np.argsort(-cnt[keep], kind="stable")]
    return np.column_stack([sc[keep] / cnt[keep], sr[keep] / cnt[keep]]) if len(keep) else np.zeros((0, 2))


@dataclass
class GroundFit:
    """The fitted ground of one Cartesian frame (document E, Sec. II.C: "the final location of the
    center of the template, final rotation, width scale, height scale and number of iterations
    were then recorded").

    x, y: the template box's centre, (col, row) pixels of the full-resolution Cartesian image;
    rotation_deg (counter-clockwise in the picture), scale_x, scale_y (of the template's nominal
    size); ncc: the normalised cross-correlation reached; n_iter: Nelder-Mead iterations of the
    winning start, n_fev: NCC evaluations over all starts; seed: the index of the winning start
    (-1: the template's default centre); accepted: ncc >= min_ncc; mask: boolean, the Cartesian
    image's shape, True where the warped template's ground share is >= mask_level (inside the
    fan, when the image's zero border tells); resolution, x_max, y_min: the Cartesian image's frame
    (:class:`CartesianImage`), for the way back to polar.
    """

    x: float
    y: float
    rotation_deg: float
    scale_x: float
    scale_y: float
    ncc: float
    n_iter: int
    n_fev: int
    seed: int
    accepted: bool
    mask: np.ndarray = field(repr=False)
    resolution: float = 1.0
    x_max: float = 0.0
    y_min: float = 0.0
    polar_mask: Optional[np.ndarray] = field(default=None, repr=False)
    edge_m: Optional[np.ndarray] = field(default=None, repr=False)

    @property
    def params(self) -> tuple:
        """(x, y, rotation_deg, scale_x, scale_y)."""
        return (self.x, self.y, self.rotation_deg, self.scale_x, self.scale_y)

    @property
    def centre_xy_m(self) -> tuple:
        """The template box's centre in metres (x forward, y starboard)."""
        return (self.x_max - (self.y + 0.5) * self.resolution, self.y_min + (self.x + 0.5) * self.resolution)

    def to_dict(self) -> dict:
        """The fit's parameters as plain numbers (no mask)."""
        return {"x_px": float(self.x), "y_px": float(self.y), "rotation_deg": float(self.rotation_deg),
                "scale_x": float(self.scale_x), "scale_y": float(self.scale_y), "ncc": float(self.ncc),
                "n_iter": int(self.n_iter), "n_fev": int(self.n_fev), "accepted": bool(self.accepted)}


def _affine(p, tshape, w_px: float, h_px: float, k: float = 1.0) -> np.ndarray:
    """2 x 3 affine from template cell (u = col, v = row) to pixel (col, row) of an image ``k``
    times the full resolution, for parameters ``p = (x, y, rot_deg, sx, sy)`` (full-resolution
    pixels; the rotation counter-clockwise in the picture, as ``cv2.getRotationMatrix2D``). Pixel
    centres are at integer coordinates at every resolution."""
    H, W = tshape
    x, y, rot, sx, sy = (float(v) for v in p)
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
    du, dv = w_px * sx / W, h_px * sy / H
    a00, a01, a10, a11 = c * du, s * dv, -s * du, c * dv
    u0, v0 = 0.5 - W / 2, 0.5 - H / 2
    tx, ty = x + a00 * u0 + a01 * v0, y + a10 * u0 + a11 * v0
    h = 0.5 * k - 0.5
    return np.array([[k * a00, k * a01, k * tx + h], [k * a10, k * a11, k * ty + h]])


def _downsample(img: np.ndarray, f: int) -> np.ndarray:
    import cv2

    if f <= 1:
        return img
    h, w = (img.shape[0] // f) * f, (img.shape[1] // f) * f
    return cv2.resize(img[:h, :w], (w // f, h // f), interpolation=cv2.INTER_AREA)


def fit_ground(cart_image, template: GroundTemplate, seeds: Optional[np.ndarray] = None,
               params: GroundParams = GroundParams(), smoothed: bool = False,
               resolution: Optional[float] = None, valid: Optional[np.ndarray] = None) -> GroundFit:
    """Fit the ground template to a Cartesian frame (document E, Sec. II.C): five parameters (x, y
    translation, rotation, width and height scale), Nelder-Mead maximising the NCC, started at each
    seed with the default scale and 6 degrees of rotation; the best fit over the seeds.

    Parameters
    ----------
    cart_image: the frame's Cartesian image (:class:`CartesianImage`, or an array with
        ``resolution``): raw (smoothed here with the 5 x 5 Gaussian) or ``smoothed``.
    template: a :class:`GroundTemplate`.
    seeds: (n, 2) starting centres (col, row), e.g. :func:`ground_seeds`'s cluster centroids: the
        template's ground centroid is put on each. None or empty: the template's default centre.
        Seeds closer than ``params.merge_frac`` of the template's width are merged (their mean), and
        the first ``params.max_seeds`` used.
    params: :class:`GroundParams`.
    valid: boolean Cartesian mask of the fan (the mask is cut to it); None: the raw image's
        non-zero pixels ("an intensity of 0 only occurred in the border of the image", Sec. III.A),
        or every pixel when the image given is ``smoothed``.

    Returns a :class:`GroundFit`.
    """
    a, res, x_max, y_min = _image_and_res(cart_image, resolution)
    valid = (np.asarray(a) != 0) if valid is None else np.asarray(valid, bool)
    H, W = template.shape
    w_px, h_px = template.width_m / res, template.height_m / res
    f = int(params.downsample) if params.downsample > 0 else \
        max(1, int(round(min(w_px * params.init_scale[0] / W, h_px * params.init_scale[1] / H))))
    small, _ = _prepare(a, valid, smoothed, f)
    small = np.ascontiguousarray(small, dtype=np.float32)
    k = 1.0 / f
    t = template.intensity.ravel().astype(np.float64)
    tz = t - t.mean()
    tn = float(np.sqrt(tz @ tz))
    lo_s, hi_s = params.scale_bounds
    tz32 = tz.astype(np.float32)

    steps = np.array([params.steps[0] * w_px, params.steps[1] * h_px, params.steps[2],
                      params.steps[3], params.steps[4]], dtype=float)
    lim = np.array([float(params.max_rotation_deg), float(lo_s), float(hi_s)])
    mr = float(params.max_rotation_deg)

    def clip(p):
        x, y, r, a, b = (float(v) for v in p)
        return (x, y, min(max(r, -mr), mr), min(max(a, lo_s), hi_s), min(max(b, lo_s), hi_s))

    # starts: the template's ground centroid on each seed
    sx0, sy0 = params.init_scale
    rot0 = params.init_rotation_deg
    cx, cy = template.centre_xy_m
    starts = [(-1, np.array([(cy - y_min) / res - 0.5, (x_max - cx) / res - 0.5, rot0, sx0, sy0]))]
    seeds = np.zeros((0, 2)) if seeds is None else np.asarray(seeds, dtype=float).reshape(-1, 2)
    if len(seeds):
        merged = []
        rad = params.merge_frac * w_px
        for s in seeds:
            for g in merged:
                if math.hypot(*(s - np.mean(g, axis=0))) < rad:
                    g.append(s)
                    break
            else:
                merged.append([s])
        centres = [np.mean(g, axis=0) for g in merged][:max(1, params.max_seeds)]
        goff = _affine((0.0, 0.0, rot0, sx0, sy0), (H, W), w_px, h_px)[:, :2] @ \
            np.array([template.ground_offset[0] * W, template.ground_offset[1] * H])
        starts = [(i, np.array([c[0] - goff[0], c[1] - goff[1], rot0, sx0, sy0]))
                  for i, c in enumerate(centres)] + (starts if params.default_start else [])

    # every start's NCC first; Nelder-Mead from the best n_starts of them (compiled: the NCC is the
    # inverse warp's bilinear samples summed on the fly, the Nelder-Mead scipy's step for step)
    n_fev = len(starts)
    m_buf = np.empty((2, 3))
    args = (tz32, tn, H, W, float(w_px), float(h_px), float(k), lim)
    scored = sorted(((_ncc_at(small, np.asarray(p0, float), *args, m_buf), i, idx, p0)
                     for i, (idx, p0) in enumerate(starts)), key=lambda s: (-s[0], s[1]))
    best = None
    for v0, _, idx, p0 in scored[:max(1, int(params.n_starts))]:
        p0 = np.asarray(p0, float)
        fun, pz, nit, nfev = _nelder_mead(small, p0, steps, *args, int(params.max_iter),
                                          int(2 * params.max_iter + 10), float(params.xatol),
                                          float(params.fatol))
        n_fev += int(nfev)
        val = -float(fun)
        if v0 > val:                                  # Nelder-Mead never returns worse than its start
            val, pz = v0, np.zeros(5)
        if best is None or val > best[0]:
            best = (val, np.array(clip(p0 + pz * steps)), int(nit), idx)

    val, p, nit, idx = best
    accepted = bool(val >= params.min_ncc)
    mask = fitted_mask(template, p, valid.shape, res, params.mask_mode, params.mask_level, params.water_side) \
        if accepted else np.zeros(valid.shape, bool)
    mask &= valid
    return GroundFit(x=float(p[0]), y=float(p[1]), rotation_deg=float(p[2]), scale_x=float(p[3]),
                     scale_y=float(p[4]), ncc=val, n_iter=nit, n_fev=n_fev, seed=idx, accepted=accepted,
                     mask=mask, resolution=res, x_max=x_max, y_min=y_min)


def fitted_mask(template: GroundTemplate, p, shape: tuple, resolution: float, mode: str = "beyond_edge",
                level: float = 0.5, water_side: str = "near") -> np.ndarray:
    """The ground mask of a template placed with parameters ``p = (x, y, rotation_deg, scale_x,
    scale_y)`` in a Cartesian image of ``shape`` and ``resolution``.

    ``mode="template"``: the warped template's ground share >= ``level`` (its support).
    ``mode="beyond_edge"``: everything beyond the warped template's top edge, per column (the edge
    held at its end rows past the template's first and last columns). The document only asks that
    the tops align: "as long as the template describes the entire ground it can be oversized"
    (Sec. II.C); in a horizontal fan the ground runs from its top edge to the far range and to the
    fan's sides, which a template's box cannot follow once shifted, so this is the default.
    """
    import cv2

    H, W = template.shape
    ih, iw = shape
    m = _affine(p, (H, W), template.width_m / resolution, template.height_m / resolution, 1.0)
    if mode == "template":
        warped = cv2.warpAffine(template.ground, m, (iw, ih), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return warped >= level
    if mode != "beyond_edge":
        raise ValueError(f"mask mode must be 'beyond_edge' or 'template', not {mode!r}")
    te = np.asarray(template.top_edge, dtype=float)
    ok = np.isfinite(te)
    if not ok.any():
        return np.zeros(shape, bool)
    u = np.flatnonzero(ok).astype(float)
    v = te[ok] * H - 0.5                    # the edge between cells, in cell-centre coordinates
    cols = m[0, 0] * u + m[0, 1] * v + m[0, 2]
    rows = m[1, 0] * u + m[1, 1] * v + m[1, 2]
    order = np.argsort(cols, kind="stable")
    edge = np.interp(np.arange(iw, dtype=float), cols[order], rows[order])
    r = np.arange(ih, dtype=float)[:, None]
    return (r < edge[None, :]) if _water_at_bottom(water_side) else (r > edge[None, :])


@lru_cache(maxsize=16)
def _polar_lookup(bearing_key: bytes, range_key: bytes, res: float, x_max: float, y_min: float,
                  shape: tuple) -> np.ndarray:
    """For every polar cell (beam, bin) the flat index of its Cartesian pixel, -1 outside."""
    b = np.frombuffer(bearing_key, dtype=float)
    r = np.frombuffer(range_key, dtype=float)
    x = r[None, :] * np.cos(b)[:, None]
    y = r[None, :] * np.sin(b)[:, None]
    row = np.floor((x_max - x) / res).astype(np.int64)
    col = np.floor((y - y_min) / res).astype(np.int64)
    inside = (row >= 0) & (row < shape[0]) & (col >= 0) & (col < shape[1])
    idx = np.where(inside, row * shape[1] + col, -1)
    idx.setflags(write=False)
    return idx


def ground_mask_polar(fit, frame) -> np.ndarray:
    """The fitted ground (a :class:`GroundFit`, or a boolean Cartesian mask with the fit's frame
    given by ``fit``) in the polar frame: each polar cell (beam, bin) takes the value of the
    Cartesian pixel its centre falls in (the inverse of the Cartesian mapping; document E, Sec.
    II.C fits the ground in the Cartesian image, the other models work in polar).

    Parameters
    ----------
    fit: a :class:`GroundFit`.
    frame: the :class:`~sonarkit.core.fls.FLSFrame` the Cartesian image was made from.

    Returns a boolean (n_beams, n_bins) array.
    """
    pm = getattr(fit, "polar_mask", None)
    if pm is not None and pm.shape == frame.polar.shape:
        return np.asarray(pm, bool)
    mask = np.asarray(fit.mask, bool)
    idx = _polar_lookup(np.ascontiguousarray(frame.bearings, dtype=float).tobytes(),
                        np.ascontiguousarray(frame.ranges, dtype=float).tobytes(), float(fit.resolution),
                        float(fit.x_max), float(fit.y_min), tuple(mask.shape))
    flat = mask.ravel()
    return np.where(idx >= 0, flat[np.maximum(idx, 0)], False)


def ground_top_edge(fit_or_polar_mask, frame) -> np.ndarray:
    """The ground's top edge: per bearing the nearest range of the fitted ground (metres, or the
    frame's units), NaN where the bearing holds no ground. Obstacles' heights are measured against
    it (document E, Sec. II.C: "the top of the template ground and the annotated ground align").

    Parameters
    ----------
    fit_or_polar_mask: a :class:`GroundFit` or a boolean polar ground mask (n_beams, n_bins).
    frame: the :class:`~sonarkit.core.fls.FLSFrame`.
    """
    pm = ground_mask_polar(fit_or_polar_mask, frame) if isinstance(fit_or_polar_mask, GroundFit) \
        else np.asarray(fit_or_polar_mask, bool)
    has = pm.any(axis=1)
    first = np.argmax(pm, axis=1)
    return np.where(has, np.asarray(frame.ranges, dtype=float)[first], np.nan)


def _binary(m, threshold: float) -> np.ndarray:
    m = np.asarray(m)
    return m if m.dtype == bool else m > threshold


def ground_fit_terms(template_mask: np.ndarray, annotated_mask: np.ndarray, threshold: float = 59.0,
                     water_side: str = "near") -> dict:
    """The terms of the document's weighted ground-fit score (document E, Sec. II.C):
    ``e = (Pixels_t + Pixels_a)(P_gnot + 1)``.

    "To create the score a binary image was created of the fitted template and annotated ground. An
    intensity threshold of 59 was used because that was the average threshold for the background.
    The number of ground template pixels above the annotated ground (Pixels_t) and the number of
    annotated ground pixels above the ground template (Pixels_a) were summed together. [...] That
    score was then multiplied by the percent of annotated ground not covered by the ground template
    plus one (P_gnot)."

    Per column of the Cartesian image, the top of a mask is its pixel farthest to the water side
    (``water_side="near"``: the lowest in the picture, nearest the apex; "top": the highest).
    Pixels_t counts template pixels beyond the annotated top towards the water, in columns holding
    annotated ground (an oversized template is not penalised: "as long as the template describes
    the entire ground it can be oversized in the horizontal and vertical scale"); Pixels_a counts
    annotated pixels beyond the template's top towards the water, and all the annotated pixels of
    columns the template misses. P_gnot is the share (0 to 1) of annotated pixels outside the
    template, so "if the template and the annotated ground did not intersect at all, then the
    first two scores were summed and multiplied by two". When there is no annotated ground at all,
    e is the number of template pixels (every claimed pixel is wrong; 0 if none).

    Parameters
    ----------
    template_mask, annotated_mask: boolean masks of one shape, or intensity images binarised as
        ``> threshold`` (the document's 59, its average background threshold in 8-bit units).
    threshold: see above.
    water_side: "near" or "top".

    Returns {"pixels_t", "pixels_a", "p_gnot", "e"}.
    """
    t = _binary(template_mask, threshold)
    g = _binary(annotated_mask, threshold)
    if t.shape != g.shape:
        raise ValueError(f"template mask {t.shape} and annotated mask {g.shape} differ in shape")
    if not _water_at_bottom(water_side):
        t, g = t[::-1], g[::-1]
    n_a = int(np.count_nonzero(g))
    if n_a == 0:
        n_t = float(np.count_nonzero(t))
        return {"pixels_t": n_t, "pixels_a": 0.0, "p_gnot": 0.0, "e": n_t}
    pixels_t, pixels_a, n_not = _fit_terms_nb(np.ascontiguousarray(t).view(np.uint8),
                                              np.ascontiguousarray(g).view(np.uint8))
    p_gnot = float(n_not) / n_a
    e = (pixels_t + pixels_a) * (p_gnot + 1.0)
    return {"pixels_t": float(pixels_t), "pixels_a": float(pixels_a), "p_gnot": p_gnot, "e": float(e)}


@njit(cache=True)
def _fit_terms_nb(t, g):
    """Per column the tops (largest rows) of the two masks, and the counts of
    :func:`ground_fit_terms`: template pixels below the annotated top (columns with annotated
    ground), annotated pixels below the template's top, annotated pixels outside the template."""
    h, w = t.shape
    top_t = np.full(w, -1)
    top_a = np.full(w, -1)
    for r in range(h):
        for c in range(w):
            if t[r, c]:
                top_t[c] = r
            if g[r, c]:
                top_a[c] = r
    pt = 0
    pa = 0
    nn = 0
    for r in range(h):
        for c in range(w):
            if t[r, c] and top_a[c] >= 0 and r > top_a[c]:
                pt += 1
            if g[r, c]:
                if r > top_t[c]:
                    pa += 1
                if not t[r, c]:
                    nn += 1
    return pt, pa, nn


def ground_fit_score(template_mask: np.ndarray, annotated_mask: np.ndarray, threshold: float = 59.0,
                     water_side: str = "near") -> float:
    """The document's weighted ground-fit score ``e = (Pixels_t + Pixels_a)(P_gnot + 1)`` (document E,
    Sec. II.C, III.B); see :func:`ground_fit_terms` for the terms and parameters. "To get a score of
    200 the annotated ground must be completely described by the ground template and the tops of the
    ground can be shifted one row of pixels in the vertical direction" (Sec. IV.B)."""
    return ground_fit_terms(template_mask, annotated_mask, threshold, water_side)["e"]


def fit_class(e: float) -> str:
    """The class of a ground-fit score (document E, Sec. IV.B): "A score less than 200 was
    considered an excellent fit [...] Scores less than 500 were considered a good fit, scores between
    500 and 1000 were poor and any score greater than 1000 was an unacceptable fit"."""
    e = float(e)
    if math.isnan(e):
        return "unacceptable"
    for name, bound, inclusive in FIT_CLASSES:
        if e < bound or (inclusive and e <= bound):
            return name
    return "unacceptable"


# --------------------------------------------------------------------------- beyond the document
@dataclass(frozen=True)
class EdgeParams:
    """Settings of :func:`refine_ground_edge` (all ours: the document stops at the template fit).

    k_sigma: the ground's onset on a bearing is where the smoothed intensity rises above the
        background's ``mu + k_sigma * sigma_raw`` (sigma_raw: the spread of the *unsmoothed* pixels,
        measured on the frame's background pixels: 3, the document's 3-sigma rule, which is what
        the annotation of a pixel as "not background" means) and stays there.
    run_m, run_frac: "stays": at least ``run_frac`` of the bins over the next ``run_m`` metres are
        above the level too.
    window_m: (nearer, farther) the search window around the template's edge per bearing, metres;
        None (or a template fit that was not accepted): the whole range.
    range_profile: correct the background's level along range (a near-range ring, a time-varied
        gain): per range bin a low quantile over bearings of the smoothed intensity over ``mu``.
    model_profile: (ours, issue 9) where the background model carries its own range profile
        (learned on object-free frames, :class:`~sonarkit.fls.background.BackgroundModel`
        ``profile``), the level's profile is the lower of the frame's and the model's: a bed that
        lies under every bearing from the near range on (a low sonar over a rocky bed) lifts the
        frame's low quantile with it, and the bed was taken for the ring-down; the model knows the
        ring-down from frames without a bed. Only a model learned on object-free frames (``method``
        "histogram") lends its profile: a frame's own robust estimate cuts a strong ring-down off at
        its mode's 6 sigma, and that ring-down read as ground. A frame brighter than the model's
        frames (another gain) scales the model's profile up by their ratio over its first 2 % of
        bins (the ring-down, before most beds), so that it is not all ground. Seeds 40-47, ground
        good or excellent against the visible ground, off -> on (before the anchoring): 95.8 / 99.5
        / 97.4 / 100.0 / 93.9 / 99.5 / 97.4 / 88.7 -> 96.4 / 99.5 / 97.9 / 99.5 / 97.0 / 99.5 / 96.9 /
        95.9 %; with the anchoring seeds 44 / 47 95.9 / 94.9 %; the second simulator 81 / 87 % (80 /
        87 % before the anchoring).
    log_sigma_quantile, floor_share: (ours, issue 9, fifteenth session of 2026-12-25) on a log
        display the onset level's floor is ``k_sigma`` times the ``log_sigma_quantile`` percentile
        of the background's per-bearing sigmas (25; the median before), taken over the bearings
        that are not clipped at the display's floor (:func:`~sonarkit.fls.background.floor_clipped_rows`:
        ``floor_share`` of their cells at or under the frame's floor,
        :func:`~sonarkit.fls.background.display_floor`; the median of all of them when fewer than
        a quarter are left). A log display's speckle is additive, one spread
        on every bearing, but two faults pull the per-bearing estimate apart: a bearing whose
        water is clipped at the floor reads a squeezed spread (the second simulator's dark frames:
        0.5-0.7 counts against the water's 4), and a bearing that is mostly bed (a sonar 2-6 m
        over it: the water 14-30 % of the bearing) takes the bed's mode for the water's and an
        inflated one (3 sigma of 32-56 counts, where the offset that best separates the truth's
        ground from its water is 10-25 counts on every log frame of a seed). On the second
        simulator, ground good or excellent, seeds 1-5 (100 frames each): 83 / 87 / 84 / 81 / 79 ->
        87 / 86 / 89 / 85 / 82 %, unacceptable 23 -> 20 frames of 500; the 25th percentile of all
        bearings (floor-clipped ones kept) 85 / 84 / 87 / 83 / 82 % with 14 frames newly
        unacceptable; our simulator's seeds 60-63 and the obstacles unchanged. With the
        floor-clipped frames' water spread that followed
        (:func:`~sonarkit.fls.background.floor_water_spread`) 90 / 86 / 89 / 86 / 83 %, 12
        unacceptable; that spread with the median here instead, 86 / 87 / 84 / 82 / 80 %. A linear display
        (``mu (1 + k cv)``) is unchanged: its spread grows with the level.
    model: "flatbed": a robust fit of the flat bed's onset ``1 / r_on(b) = c1 cos b + c2 sin b +
        c3`` (a tilted, rolled sonar over a flat bed; ``h / sin(d0 + roll sin b)`` to first order),
        plus the measured residual's running median over ``median_bearings`` bearings, kept within
        ``max_dev_m``; "median": the measured onsets' running median only.
    min_share: fewer bearings than this share with an onset: the frame holds no ground (empty mask).
    max_rel_resid: the flat bed is rejected (no ground) when the robust spread of the onsets around
        it exceeds this share of the median onset and "median" model is not used either.
    background_floor: the onset level is at least the background model's own ``mu + k_sigma
        sigma`` (the smoothed frames' per-bearing spread, median over bearings; in a log display
        ``mu + k_sigma sigma``, in a linear one ``mu (1 + k_sigma sigma / mu)``): a pixel the
        document's background test calls background is no ground onset. The speckle's raw spread
        is measured from the raw pixels around the smoothed ones, which holds for independent
        cells but falls short where a sonar's speckle is correlated over neighbouring cells (its
        beam and pulse oversample the image): at a 1.3-cell point spread it gave a cv of 0.05 for
        0.15, the level fell inside the background's spread and a quarter of the water rose
        above it (issue 9: the simulated 60 degree, 30 m sonar, ground good or excellent 48 ->
        67 % with the floor; 86.3 -> 90.2 % on average over the 90 m seeds 24-27, seed 28
        unchanged). It applies to the onset edge's levels ``"auto"`` and ``"cv"``; ``level="sigma"``
        and ``mask="pixels"`` are unfloored.
    ring_share, ring_max_m, ring_merge: a ring (:func:`_rings`) is a run of range bins where at least
        ``ring_share`` of the bearings are above the level, shorter than ``ring_max_m``, with dark
        water after it: two runs are one band unless the share falls below ``ring_merge`` x
        ``ring_share`` between them (a patchy bed lit from the first bins is not a train of rings).
    ring_fallback: (ours, issue 9) the onsets are sought past the rings (``ring_gap_m`` after the
        last); when fewer than ``min_share`` of the bearings then have one (and the nadir rule has
        not supplied them), they are sought again from the first bin (the first run, as the nadir
        rule takes the first band: a ring before too little bed to measure is the bed's own near
        edge), instead of the ground being the ring alone. It also fires when a "ring" was found in
        the last bins of the range, past which nothing can be measured. On 1,600 simulated frames
        (seeds 56-63, eighth session of 2026-12-24) it changed 3 frames' ground: two from
        unacceptable to excellent (seeds 56 and 58), one unacceptable still (seed 57, e 163,040 ->
        1,254, the far-range "ring").
    nadir, nadir_share, nadir_beams, nadir_frac, nadir_all_share, nadir_max_m, nadir_max_frac,
        nadir_seen_all, nadir_rise_bins: the seabed's nadir echo (:func:`_nadir_ring`): the vertical beam's side lobes
        meet the bed straight below the sonar at the range of its altitude on every bearing, a band
        before the bed proper; where it is seen, the ground starts there. The band: the first run of
        bins where ``nadir_share`` of the bearings rise above the level, thinner than
        ``max(nadir_max_m, nadir_max_frac x its range)`` and ending before the last bin (ours, issue 9: the band
        spans the ranges from the altitude out to where the side lobes fade, so it widens with the
        altitude: at 7.6 m a 3.1 m band was taken for the bed and its ground lost); seen on a bearing
        when ``nadir_frac`` of its cells rise, averaged over ``nadir_beams`` bearings, or on every
        bearing when ``nadir_all_share`` of the bearings rise in one of its bins, or (ours, issue 9)
        when ``nadir_seen_all`` of the bearings see it: the bed below the sonar lies under every
        bearing, the side lobes' echo only varies in strength with the bearing (seen on blocks of
        bearings, the ground's edge jumped between the band and the bed proper, which no annotator
        draws; 0.3, not less: a band on a fifth of the bearings stays theirs). Both on the simulated
        seeds 40-43 (``sonarkit fls evaluate``: frames whose visible ground covers 300 Cartesian
        pixels, against its outline): ground good or excellent 91.1 / 98.5 / 88.2 / 96.0 -> 91.7 /
        99.0 / 91.8 / 97.0 % of 192 / 198 / 195 / 199 frames (against the per-pixel labels' outline,
        same frames, 90.6 / 98.5 / 76.9 / 91.0 -> 91.1 / 99.0 / 76.4 / 90.5 %); the second
        simulator's (:mod:`sonarkit.sim.seabed`) 81 / 87 % unchanged. A band in the first bins is
        the transducer's ring-down and skipped, unless (ours, issue 9) the share of bearings above
        the level rises over its first ``nadir_rise_bins`` bins from under half its peak: a
        ring-down is strongest at the first bin and decays, an echo rises (a sonar flying 1.3 m
        over the bed with a 1.1 m first range sees its nadir echo there); on the same seeds 91.7 /
        99.0 / 91.8 / 97.0 -> 92.7 / 99.0 / 93.3 / 99.0 % (labels' outline 91.1 / 99.0 / 76.4 /
        90.5 -> 91.7 / 99.0 / 77.9 / 91.5 %; 1 bin the same, 3 bins 98.0 % on seed 43), the second
        simulator unchanged. ``nadir_max_m`` 5 m (ours, issue 9; 3 m before): low over the bed the
        side lobes light it from about the altitude outwards, fading before the main beam's onset
        (``h / sin(tilt + 7.5 deg)``, about 4.3 h at a 6 degree tilt): a sonar 2 m up saw a 3.5 m
        band from 1.6 m on (nearer than the altitude: the 5 x 5 smoothing), which the 3 m limit
        took for the bed proper, and the patchy bed behind it gave the ground's edge a jump on
        every block of bearings; seeds 40-43 92.7 / 99.0 / 93.3 / 99.0 -> 95.8 / 99.5 / 93.3 / 100.0 %
        (labels' outline 91.7 / 99.0 / 77.9 / 91.5 -> 94.8 / 99.5 / 77.9 / 92.5 %; 4 m: 95.3 % on
        seed 40, the rest as 5 m; 6 m as 5 m; 8 m: 92.3 % on seed 42, the rest as 5 m), the second
        simulator unchanged (81 / 87 %). With the 5 m floor the fraction rule matters only for
        bands over 5 m starting beyond 10 m (seeds 40-43 score the same without it). The limit is
        not scaled with the sonar's range (the band's width follows the altitude and the side
        lobes, not the range setting); a steeply tilted short-range sonar whose main beam lights
        the bed over less than 5 m before it fades can have that bed taken for the band (its edge
        then starts at the nearest onset on every bearing): set ``nadir_max_m`` lower there. The
        transducer's ring-down is counted from the first bin with valid cells (a sonar that blanks
        its first bins). ``ring_max_m`` stays 3 m: a 3-5 m nadir band counts as ground, not as a
        ring (no change measured in the obstacles).
    nadir_block_k: (ours, issue 9; 0: off) the nadir echo is also sought on blocks of
        ``nadir_beams`` bearings (:func:`_nadir_blocks`): a block's mean over the background's level
        by more than this many of the background's smoothed sigmas. The echo lies at one range on
        every bearing, so the mean over 31 bearings shows a faint one that single cells (tested
        against ``k_sigma`` of the raw speckle) show on 4-14 % of the bearings, under
        ``nadir_share``: the ground an annotator draws from that ring started at the bed proper,
        or on a few blocks of bearings at the ring. Seeds 40-43, ground good or excellent against
        the visible ground: 95.8 / 99.5 / 93.3 / 100.0 -> 95.8 / 99.5 / 97.4 / 100.0 % (each frame's
        own background 89.1 / 94.4 / 90.3 / 92.5 -> 89.1 / 94.4 / 94.4 / 94.0 %); k 3: 95.3 / 95.4 % on
        seeds 40 / 42, 5: s43 99.5 %, 6: 96.4 / 97.4 / 99.0 %, 8: s42 94.9 %; 1.5 finds the side
        lobes' faint bed behind the ring too (93.8 / 85.6 % on seeds 40 / 42). The second simulator
        (no side-lobe floor) unchanged, 81 / 87 %.
    """

    k_sigma: float = 3.0
    run_m: float = 1.0
    run_frac: float = 0.7
    window_m: Optional[tuple] = None
    range_profile: bool = True
    model: str = "median"
    median_bearings: int = 61
    max_dev_m: float = 3.0
    min_share: float = 0.2
    max_rel_resid: float = 0.25
    iterations: int = 6
    level: str = "auto"
    k_log: float = 1.47
    profile_open_bins: int = 0
    open_bearings: int = 11
    open_main: bool = False
    background_floor: bool = True
    ring_share: float = 0.35
    ring_max_m: float = 3.0
    ring_merge: float = 0.5
    ring_gap_m: float = 0.5
    ring_fallback: bool = True
    silhouette: bool = True
    mask: str = "edge"
    pixel_beams: int = 15
    nadir: bool = True
    nadir_share: float = 0.1
    nadir_beams: int = 31
    nadir_frac: float = 0.15
    nadir_all_share: float = 0.25
    nadir_max_m: float = 5.0
    nadir_max_frac: float = 0.5
    nadir_seen_all: float = 0.3
    nadir_rise_bins: int = 2
    nadir_block_k: float = 4.0
    model_profile: bool = True
    log_sigma_quantile: float = 25.0
    floor_share: float = 0.1

    def __post_init__(self):
        if not 0.0 <= float(self.log_sigma_quantile) <= 100.0:
            raise ValueError(f"EdgeParams.log_sigma_quantile must lie in 0..100, not {self.log_sigma_quantile!r}")
        if not float(self.floor_share) >= 0.0:
            raise ValueError(f"EdgeParams.floor_share must be 0 or more, not {self.floor_share!r}")


def _raw_sigma_factor(raw, s, mu, sg, step: int = 8) -> float:
    """The spread of the unsmoothed background pixels over the smoothed ones' sigma (one number a
    frame; the 5 x 5 Gaussian cuts speckle's spread by about 4, the sonar's own blur by less)."""
    r = raw[::step].astype(np.float32)
    ss = s[::step]
    m = mu[::step, None].astype(np.float32)
    g = sg[::step, None].astype(np.float32)
    sel = (r > 0) & (np.abs(ss - m) < 3 * g)
    n = sel.sum(axis=1)
    ok = n > 20
    if not ok.any():
        return 1.0
    w = sel.astype(np.float32)
    s1 = (r * w).sum(axis=1)
    s2 = (r * r * w).sum(axis=1)
    var = s2[ok] / n[ok] - (s1[ok] / n[ok]) ** 2
    f = np.sqrt(np.maximum(var, 0)) / g[ok, 0]
    return float(np.clip(np.median(f), 1.0, 10.0))


class FrameStats:
    """One frame's range profile (:func:`_range_profile`), display type (:func:`_display_is_log`) and
    nadir blocks (:func:`_nadir_blocks`), each computed once and shared by the steps that read them
    (ours, for speed: the pulse's nadir line and the ground's edge read the same ones). Built on the frame's smoothed and raw polar images
    and keyed on those very arrays (``is``: they must not be changed in place while it is used):
    asked about other images it computes afresh and keeps nothing; answers for other backgrounds
    (``mu``, ``sigma``, compared by value) or parameters are kept beside the first. A result never
    depends on whether the cache was given."""

    def __init__(self, smoothed: np.ndarray, raw: np.ndarray):
        self.smoothed = smoothed
        self.raw = raw
        self._log = None
        self._floor = {}                  # share -> floor_clipped_rows
        self._prof = []                   # (open_bins, mu, sigma, profile)
        self._blocks = []                 # (key, mu, sigma, profile, blocks)

    def _mine(self, s, raw) -> bool:
        return s is self.smoothed and raw is self.raw

    def display_is_log(self, raw, s) -> bool:
        if not self._mine(s, raw):
            return _display_is_log(raw, s)
        if self._log is None:
            self._log = _display_is_log(raw, s)
        return self._log

    def floor_rows(self, raw, share: float) -> np.ndarray:
        """:func:`~sonarkit.fls.background.floor_clipped_rows` ``(raw, share)`` (shared: not to
        be written to)."""
        if raw is not self.raw:
            return floor_clipped_rows(raw, share)
        key = float(share)
        if key not in self._floor:
            self._floor[key] = floor_clipped_rows(raw, share)
        return self._floor[key]

    def range_profile(self, s, raw, mu, valid, sg, open_bins: int) -> np.ndarray:
        """:func:`_range_profile` ``(s, mu, valid, sg, open_bins=open_bins)``, ``valid`` being
        ``raw > 0`` (the answer is shared: not to be written to)."""
        if not self._mine(s, raw):
            return _range_profile(s, mu, valid, sg, open_bins=open_bins)
        for ob, m, g, prof in self._prof:
            if ob == open_bins and np.array_equal(m, mu) and np.array_equal(g, sg):
                return prof
        prof = _range_profile(s, mu, valid, sg, open_bins=open_bins)
        self._prof.append((open_bins, np.array(mu, copy=True), np.array(sg, copy=True), prof))
        return prof

    def nadir_blocks(self, s, raw, valid, mu, sg, prof, log: bool, p: "EdgeParams") -> np.ndarray:
        """:func:`_nadir_blocks` ``(s, valid, mu, sg, prof, log, p)``, ``valid`` being ``raw > 0``
        (the answer is shared: not to be written to)."""
        if not self._mine(s, raw):
            return _nadir_blocks(s, valid, mu, sg, prof, log, p)
        key = (bool(log), int(p.nadir_beams), float(p.nadir_block_k))
        for k, m, g, pr, blk in self._blocks:
            if k == key and np.array_equal(pr, prof) and np.array_equal(m, mu) and np.array_equal(g, sg):
                return blk
        blk = _nadir_blocks(s, valid, mu, sg, prof, log, p)
        self._blocks.append((key, np.array(mu, copy=True), np.array(sg, copy=True), np.array(prof, copy=True), blk))
        return blk


def _profile_and_log(s, raw, valid, mu, sg, p, stats: Optional["FrameStats"], need_log: bool = True):
    """The range profile (ones when ``p.range_profile`` is off) and whether the display is
    logarithmic (False when not ``need_log``), through ``stats`` when given."""
    nr = s.shape[1]
    if not p.range_profile:
        prof = np.ones(nr, np.float32)
    elif stats is not None:
        prof = stats.range_profile(s, raw, mu, valid, sg, p.profile_open_bins)
    else:
        prof = _range_profile(s, mu, valid, sg, open_bins=p.profile_open_bins)
    if not need_log:
        return prof, False
    return prof, (stats.display_is_log(raw, s) if stats is not None else _display_is_log(raw, s))


def _range_profile(s, mu, valid, sg, q: float = 20.0, step: int = 4, open_bins: int = 0) -> np.ndarray:
    """Per range bin the background's level over ``mu``: the ``q``-th percentile over bearings of
    ``s / mu`` lifted by that percentile's offset of a Gaussian, smoothed along range, then held
    non-increasing beyond its minimum's near side (farther bins are ground on most bearings)."""
    from scipy.ndimage import median_filter, uniform_filter1d

    n_sub = (s.shape[0] + step - 1) // step
    k = int(q / 100.0 * (n_sub - 1))
    # per range bin the k-th smallest of s / mu over every step-th bearing (inf outside the fan):
    # (the ratios formed and transposed in one compiled pass, the selection along contiguous rows)
    ratio_t = _ratio_t_nb(np.ascontiguousarray(s, dtype=np.float32),
                          np.maximum(np.asarray(mu, dtype=np.float32), np.float32(1e-3)),
                          np.ascontiguousarray(valid, dtype=bool), int(step))
    p = np.partition(ratio_t, k, axis=1)[:, k].astype(float)
    p[~np.isfinite(p)] = np.nan
    z = {10.0: 1.2816, 20.0: 0.8416, 25.0: 0.6745, 30.0: 0.5244}.get(float(q), 0.8416)
    p = p + z * float(np.median(sg / np.maximum(mu, 1e-3)))
    if not np.isfinite(p).any():
        return np.ones(s.shape[1], np.float32)
    idx = np.flatnonzero(np.isfinite(p))
    p = np.interp(np.arange(len(p)), idx, p[idx])
    p = uniform_filter1d(median_filter(p, 9, mode="nearest"), 5, mode="nearest")
    if open_bins > 1:
        # a bright band over most bearings but narrower than ``open_bins`` (the nadir's side-lobe
        # ring, the surface's) is ground, not the background's range profile: opened away; the
        # first half window keeps its own values (the transducer's ring-down starts there)
        from scipy.ndimage import grey_opening
        po = grey_opening(p, size=int(open_bins), mode="nearest")
        h = int(open_bins) // 2
        po[:h] = p[:h]
        p = po
    p = np.minimum.accumulate(p)
    return np.maximum(p, 0.3).astype(np.float32)


def _running_nanmedian(x: np.ndarray, w: int) -> np.ndarray:
    """Running median over ``w`` neighbours ignoring NaN (NaN where the window holds none): per
    index the window ``x[i - w // 2 : i - w // 2 + w]`` (cut at the ends), exact (compiled: a sorted
    window kept by insertion and removal)."""
    return _running_nanmedian_nb(np.ascontiguousarray(x, dtype=np.float64), int(w))


@njit(cache=True)
def _running_nanmedian_nb(x, w):
    n = len(x)
    h = w // 2
    out = np.full(n, np.nan)
    win = np.empty(max(w, 1))
    cnt = 0
    lo, hi = 0, 0                    # the window holds the finite values of x[lo:hi]
    for i in range(n):
        a, b = max(0, i - h), min(n, i - h + w)
        while hi < b:                # insert x[hi]
            v = x[hi]
            hi += 1
            if v == v:
                j = cnt
                while j > 0 and win[j - 1] > v:
                    win[j] = win[j - 1]
                    j -= 1
                win[j] = v
                cnt += 1
        while lo < a:                # remove x[lo]
            v = x[lo]
            lo += 1
            if v == v:
                j = 0
                while win[j] != v:
                    j += 1
                for q in range(j, cnt - 1):
                    win[q] = win[q + 1]
                cnt -= 1
        if cnt > 0:
            out[i] = win[cnt // 2] if cnt % 2 == 1 else 0.5 * (win[cnt // 2 - 1] + win[cnt // 2])
    return out


def _fit_flatbed(b: np.ndarray, r: np.ndarray, iterations: int = 6):
    """Robust fit of ``1 / r_on(b) = c1 cos b + c2 sin b + c3`` (Tukey's biweight on the range
    residuals). Returns (coefficients, robust spread of the range residuals, inlier weights)."""
    ok = np.isfinite(r) & (r > 0)
    X = np.column_stack([np.cos(b), np.sin(b), np.ones_like(b)])
    w = ok.astype(float)
    y = np.where(ok, 1.0 / np.where(ok, r, 1.0), 0.0)
    c = np.zeros(3)
    spread = math.inf
    for _ in range(max(1, iterations)):
        ww = np.where(ok, w * np.where(ok, r, 0.0) ** 4, 0.0)   # a residual dr is dr / r^2 in 1 / r
        if (ww > 0).sum() < 4:
            return None, math.inf, w
        A = X * ww[:, None]
        try:
            c = np.linalg.solve(X.T @ A + 1e-12 * np.eye(3), A.T @ y)
        except np.linalg.LinAlgError:
            return None, math.inf, w
        inv = X @ c
        pred = np.where(inv > 1e-9, 1.0 / np.maximum(inv, 1e-9), np.inf)
        res = np.where(ok, r - pred, np.nan)
        med = np.nanmedian(np.abs(res[ok]))
        spread = 1.4826 * med if np.isfinite(med) else math.inf
        cc = 4.685 * max(spread, 0.15)
        u = np.where(ok, res / cc, 1e9)
        w = np.where(np.abs(u) < 1, (1 - u ** 2) ** 2, 0.0)
    return c, spread, w


def _local_cv(raw, s, mu_loc, step: int = 8, subsampled: bool = False) -> float:
    """The speckle's coefficient of variation, from the unsmoothed pixels around the smoothed
    ones on background-like pixels (smoothed level within 40 % of the local background's):
    ``E[(raw - s)^2] = (1 - 2 k0 + sum k^2) sigma_raw^2`` for the 5 x 5 Gaussian (0.81)."""
    r = raw[::step].astype(np.float32)
    ss = s[::step]
    m = mu_loc if subsampled else mu_loc[::step]      # subsampled: already every step-th row
    sel = (r > 0) & (ss > 0.6 * m) & (ss < 1.4 * m)
    if sel.sum() < 100:
        return 0.3
    d = ((r - ss) / np.maximum(ss, 1e-3))[sel]
    return float(np.clip(math.sqrt(float(np.mean(d * d)) / 0.81), 0.02, 2.0))


def _display_is_log(raw, s, step: int = 4, split: float = 0.4) -> bool:
    """Whether the frame's intensities are log-compressed (dB): speckle is multiplicative, so in a
    linear display the pixels' spread about their local mean grows in proportion to the mean
    (elasticity ~1), while a log display turns it into an additive spread of a fixed size
    (elasticity ~0). The elasticity is measured between the darker and the brighter pixels."""
    if raw.ndim == 2 and s.ndim == 2 and raw.shape == s.shape and s.dtype == np.float32:
        # the selection of the subsampled pixels in one compiled pass (the same values, in order)
        d, v = _log_pixels_nb(np.ascontiguousarray(raw, dtype=np.float32), np.ascontiguousarray(s), int(step))
        if len(v) < 400:
            return False
    else:
        r = raw[::step, ::step].astype(np.float32)
        ss = s[::step, ::step]
        ok = (r > 1) & (ss > 2) & (r < 254)
        if ok.sum() < 400:
            return False
        d = (r - ss)[ok]
        v = ss[ok]
    q = _percentiles_1d(v, (10, 40, 75, 97))                # np.percentile(v, [10, 40, 75, 97])
    a = (v > q[0]) & (v < q[1])
    b = (v > q[2]) & (v < q[3])
    if a.sum() < 50 or b.sum() < 50:
        return False
    m1, m2 = float(v[a].mean()), float(v[b].mean())
    if m2 < 1.08 * m1:
        return False
    s1, s2 = math.sqrt(float(np.mean(d[a] ** 2))), math.sqrt(float(np.mean(d[b] ** 2)))
    if s1 <= 0 or s2 <= 0:
        return False
    return math.log(s2 / s1) / math.log(m2 / m1) < split


def _percentiles_1d(v: np.ndarray, qs) -> np.ndarray:
    """``np.percentile(v, list(qs))`` (method "linear") of a 1-D float32 array without NaN, with
    NumPy's own index, weight and interpolation arithmetic; the order statistics from a compiled
    selection (a histogram of the values, then only the bins holding a wanted rank sorted)
    instead of NumPy's partition around every index."""
    v = np.ascontiguousarray(v)
    n = v.size
    if v.ndim != 1 or v.dtype != np.float32 or n < 2 or not np.isfinite(v).all():
        return np.percentile(v, list(qs))
    quant = np.true_divide(np.asarray(list(qs)), 100)
    virt = (n - 1) * quant                                   # NumPy's virtual index ("linear")
    prev = np.floor(virt)
    nxt = prev + 1
    above = virt >= n - 1
    prev[above] = -1
    nxt[above] = -1
    below = virt < 0
    prev[below] = 0
    nxt[below] = 0
    prev = prev.astype(np.intp)
    nxt = nxt.astype(np.intp)
    gamma = np.asanyarray(virt - prev, dtype=virt.dtype)
    ranks = np.concatenate([np.where(prev < 0, n + prev, prev), np.where(nxt < 0, n + nxt, nxt)]).astype(np.int64)
    vals = order_stats(v, ranks)
    a = vals[:len(quant)]
    b = vals[len(quant):]
    # NumPy's _lerp on the float32 neighbours and the float64 weights
    diff_b_a = b - a
    out = np.add(a, diff_b_a * gamma)
    np.subtract(b, diff_b_a * (1 - gamma), out=out, where=gamma >= 0.5, casting="unsafe", dtype=type(out.dtype))
    return out


def _local_sd(raw, s, mu_loc, step: int = 8, subsampled: bool = False) -> float:
    """The speckle's spread in display units (a log display: additive), from the unsmoothed pixels
    around the smoothed ones on background-like pixels, as :func:`_local_cv`."""
    r = raw[::step].astype(np.float32)
    ss = s[::step]
    m = mu_loc if subsampled else mu_loc[::step]      # subsampled: already every step-th row
    sel = (r > 0) & (np.abs(ss - m) < 0.2 * m)
    if sel.sum() < 100:
        return 0.1 * float(np.median(m))
    d = (r - ss)[sel]
    return float(math.sqrt(float(np.mean(d * d)) / 0.81))


def _onsets(s, raw, valid, mu, sg, ranges, p: EdgeParams, lo_bin=None, hi_bin=None, start_bin=None,
            above=None):
    """Per bearing the first bin where ``s`` rises above the onset level and stays (-1: none)."""
    nb, nr = s.shape
    dr = float(ranges[1] - ranges[0]) if nr > 1 else 1.0
    if above is None:
        above, f = _above(s, raw, valid, mu, sg, p)
    else:
        f = math.nan
    L = max(2, int(round(p.run_m / dr)))
    _ = L
    return _first_run(above, dr, p, lo_bin, hi_bin, start_bin), f


def _above(s, raw, valid, mu, sg, p, info=None, model_prof=None, stats=None):
    """The cells above the onset level (see :class:`EdgeParams`) and the level's spread factor;
    ``info`` (a dict, optional) receives the range profile (``"prof"``) and whether the display is
    logarithmic (``"log"``); ``stats`` (a :class:`FrameStats`, optional) shares the frame's profile
    and display type."""
    nb, nr = s.shape
    prof, is_log = _profile_and_log(s, raw, valid, mu, sg, p, stats, need_log=p.level == "auto")
    if model_prof is not None and p.range_profile:
        # the model's shape at the frame's gain when the frame is brighter: scaled up by the frame's
        # profile over the model's in the first 2 % of the bins (the ring-down, before most beds;
        # a frame brighter than the model's frames is not all ground); never scaled down (a darker
        # frame's own profile is the lower one anyway)
        mp = np.asarray(model_prof, dtype=np.float32)
        n0 = max(3, int(round(0.02 * nr)))
        g = float(np.median(prof[:n0] / mp[:n0]))
        prof = np.minimum(prof, (max(1.0, g) * mp if np.isfinite(g) else mp).astype(np.float32))
    if info is not None:
        info["prof"] = prof
        info["log"] = False
    # the local level mu[:, None] * prof[None, :] is only read on every 8th bearing by the spread
    # estimates (_local_sd, _local_cv subsample by 8): only those rows are formed, the full level is
    # compared on the fly (compiled, the same float32 products and sums)
    mu32 = np.ascontiguousarray(mu, dtype=np.float32)
    prof32 = np.ascontiguousarray(prof, dtype=np.float32)
    step = 8
    mu_sub = mu32[::step, None] * prof32[None, :]
    s32 = np.ascontiguousarray(s, dtype=np.float32)
    v8 = np.ascontiguousarray(valid, dtype=bool)
    if p.level == "auto" and is_log:
        if info is not None:
            info["log"] = True
        sd = _local_sd(raw, s, mu_sub, step, subsampled=True)
        c = p.k_log * sd
        if p.background_floor:
            c = max(c, p.k_sigma * _log_floor_sigma(raw, sg, p, stats))
        above = _above_nb(s32, mu32, prof32, v8, np.float32(c), 0).view(bool)
        f = sd
    elif p.level in ("cv", "auto"):
        cv = _local_cv(raw, s, mu_sub, step, subsampled=True)
        c = 1 + p.k_sigma * cv
        if p.background_floor:
            c = max(c, 1 + p.k_sigma * float(np.median(sg / np.maximum(mu, 1e-3))))
        above = _above_nb(s32, mu32, prof32, v8, np.float32(c), 1).view(bool)
        f = cv
    else:
        f = _raw_sigma_factor(raw, s, mu, sg)
        lvl = (mu + p.k_sigma * f * sg).astype(np.float32)[:, None] * prof[None, :]
        above = s > lvl
        above &= valid
    return above, f



def _log_floor_sigma(raw, sg, p: "EdgeParams", stats=None) -> float:
    """The background's sigma that floors a log display's onset level (see :class:`EdgeParams`
    ``log_sigma_quantile``): the ``log_sigma_quantile`` percentile of the per-bearing sigmas ``sg``
    over the bearings not clipped at the display's floor (:func:`floor_clipped_rows` at
    ``floor_share``), or the median of all of them when fewer than a quarter are left."""
    sg = np.asarray(sg, dtype=np.float64)
    fl = stats.floor_rows(raw, p.floor_share) if stats is not None else floor_clipped_rows(raw, p.floor_share)
    keep = sg[~fl] if fl.shape == sg.shape else sg
    if len(keep) < max(1.0, 0.25 * len(sg)):
        return float(np.median(sg))
    return float(np.percentile(keep, p.log_sigma_quantile))


def _open_bearings(above, n):
    """``above`` opened across bearings by a line of ``n`` beams: only what spans that many
    neighbouring bearings at one range survives (a ring, a bed; not speckle)."""
    import cv2

    if n <= 1:
        return above
    k = np.ones((int(n), 1), np.uint8)
    return cv2.morphologyEx(above.view(np.uint8), cv2.MORPH_OPEN, k).view(bool)


def _first_run(above, dr, p: EdgeParams, lo_bin=None, hi_bin=None, start_bin=None):
    """Per bearing the first bin of ``above`` followed by at least ``run_frac`` above bins over
    ``run_m`` metres (-1: none), not before ``start_bin`` and within ``[lo_bin, hi_bin]``."""
    nb, nr = above.shape
    L = max(2, int(round(p.run_m / dr)))
    need = max(1, int(math.ceil(p.run_frac * L)))
    start = 0 if start_bin is None else max(0, int(start_bin))
    if lo_bin is None:
        lo = np.zeros(nb, np.int64)
        hi = np.full(nb, nr - 1, np.int64)
    else:
        lo = np.ascontiguousarray(lo_bin, dtype=np.int64)
        hi = np.ascontiguousarray(hi_bin, dtype=np.int64)
    return _first_run_nb(np.ascontiguousarray(above, dtype=bool), L, need, start, lo, hi)


def _rings(opened, dr, p: EdgeParams):
    """Thin arcs across most bearings before the bed proper (the nadir return at the altitude's
    range, the surface's in shallow water): runs of range bins where at least ``ring_share`` of
    the bearings are above the level, shorter than ``ring_max_m``, before the first longer run;
    runs not separated by dark water (a share under ``ring_merge`` x ``ring_share``) are one run.
    Returns a list of (bin0, bin1)."""
    # opened.mean(axis=0): the column counts (exact integers) over the rows, as NumPy's mean
    frac = _col_count_nb(np.ascontiguousarray(opened, dtype=bool)).astype(np.float64) / opened.shape[0]
    on = frac >= p.ring_share
    dark = frac < p.ring_merge * p.ring_share
    out = []
    nr = len(frac)
    j = 0
    while j < nr:
        if not on[j]:
            j += 1
            continue
        k = j
        while True:
            while k < nr and on[k]:
                k += 1
            # the next run is the same band unless dark water separates them
            q = k
            while q < nr and not on[q] and not dark[q]:
                q += 1
            if q < nr and on[q]:
                k = q
                continue
            break
        if (k - j) * dr > p.ring_max_m or k >= nr:
            break
        out.append((j, k))
        j = k
    return out


def _rising_edge(share: np.ndarray, n: int) -> bool:
    """Does the share of bearings above the level rise from the first bin over at least ``n`` bins,
    from under half its peak (an echo's rising edge), rather than start at its highest and decay (a
    transducer's ring-down)? ``n`` 0: never."""
    if n <= 0 or len(share) < 2:
        return False
    k = 0
    while k + 1 < len(share) and share[k + 1] >= share[k]:
        k += 1
    return k >= n and share[0] < 0.5 * share[k]


def _nadir_blocks(s, valid, mu, sg, prof, log: bool, p: EdgeParams) -> np.ndarray:
    """The nadir echo's cells seen on blocks of bearings (ours, issue 9): per block of
    ``nadir_beams`` neighbouring bearings and range bin, the block's mean smoothed intensity over
    the background's level (``mu`` times the range profile ``prof``) by more than ``nadir_block_k``
    of the background's own (smoothed) spread, ``sigma``: in a linear display the block's mean
    ratio over ``1 + k median(sigma / mu)``, in a log one its mean excess over ``k median(sigma)``.
    The nadir echo lies at one range on every bearing, so averaging across bearings shows an echo
    a single cell's test (``k_sigma`` of the *raw* speckle) misses; a block's mean of the smoothed
    frame has about a third of a cell's spread over 31 bearings. A block counts where at least half
    its cells are valid. Every bearing of a block gets its block's answer (a bool array of ``s``'s
    shape); a frame of fewer bearings than one block gets none (its one block's mean is no test of
    "every bearing")."""
    nb, nr = s.shape
    B = max(1, int(p.nadir_beams))
    if nb < B:                  # one block over every bearing: one noisy bin would be "every bearing"
        return np.zeros((nb, nr), bool)
    nblk = max(1, nb // B)
    edges = np.linspace(0, nb, nblk + 1).astype(np.int64)
    mu32 = np.maximum(np.asarray(mu, dtype=np.float32), np.float32(1e-3))
    sg64 = np.asarray(sg, dtype=np.float64)
    k = float(p.nadir_block_k)
    thr = k * float(np.median(sg64)) if log else 1.0 + k * float(np.median(sg64 / mu32))
    return _nadir_blocks_nb(np.ascontiguousarray(s, dtype=np.float32), np.ascontiguousarray(valid, dtype=bool),
                            mu32, np.ascontiguousarray(prof, dtype=np.float32), edges, bool(log),
                            float(thr)).view(bool)


@njit(cache=True)
def _nadir_blocks_nb(s, valid, mu, prof, edges, log, thr):
    """:func:`_nadir_blocks`' kernel: per block ``edges[b]:edges[b + 1]`` of rows and per column
    the mean of ``s / (mu prof)`` (``s - mu prof`` when ``log``) over the valid cells over ``thr``,
    with at least half the block's cells valid; the answer on every valid cell of the block."""
    nb, nr = s.shape
    out = np.zeros((nb, nr), np.bool_)
    acc = np.empty(nr, np.float64)
    cnt = np.empty(nr, np.int64)
    for b in range(edges.shape[0] - 1):
        i0, i1 = edges[b], edges[b + 1]
        acc[:] = 0.0
        cnt[:] = 0
        for i in range(i0, i1):
            m = mu[i]
            for j in range(nr):
                if valid[i, j]:
                    lv = m * prof[j]
                    acc[j] += (s[i, j] - lv) if log else s[i, j] / lv
                    cnt[j] += 1
        for j in range(nr):
            if 2 * cnt[j] >= i1 - i0 and acc[j] / cnt[j] > thr:
                for i in range(i0, i1):
                    out[i, j] = valid[i, j]
    return out


def nadir_line(smoothed: np.ndarray, raw: np.ndarray, background, ranges, params: EdgeParams = EdgeParams(),
               share: float = 0.9, dark: float = 0.2, margin: int = 3,
               stats: Optional[FrameStats] = None) -> Optional[tuple]:
    """The seabed's nadir line as an interference detector must know it (ours, issue 9): the first
    run of range bins where at least ``share`` of the bearings' blocks (:func:`_nadir_blocks`, with
    ``params.nadir_block_k`` and ``nadir_beams``) stand over the background, thinner than
    ``params.nadir_max_m``, with the water dark (a share under ``dark``) within 3 bins before it (or
    at the first bin). The side lobes' echo of the bed below the sonar is one range on every
    bearing, a fine range structure every row shares, which the pulse's code score
    (:func:`~sonarkit.fls.interference.pulse_code_scores`) would take for a digital pattern.

    smoothed, raw: the frame's smoothed and raw polar images (n_beams, n_bins); background: ``mu``
    and ``sigma`` per bearing (carried to the frame's bearings); ranges: the bins' centres.
    stats: optional, a :class:`FrameStats` of the frame (its profile and display type shared with
    :func:`refine_ground_edge`; the same answer).
    Returns ``(bin0, bin1)`` widened by ``margin`` bins each side (the smoothing's reach), or None
    (no such line, ``share`` 0 or ``nadir_block_k`` 0)."""
    if share <= 0 or params.nadir_block_k <= 0:
        return None
    s = np.asarray(smoothed, dtype=np.float32)
    raw = np.asarray(raw)
    nb, nr = s.shape
    valid = raw > 0
    mu = np.asarray(background.mu, dtype=np.float32)
    sg = np.maximum(np.asarray(background.sigma, dtype=np.float32), 1e-3)
    if mu.shape[0] != nb or nr < 2 or nb < int(params.nadir_beams):
        return None
    dr = float(ranges[1] - ranges[0])
    if not dr > 0:
        return None
    prof, is_log = _profile_and_log(s, raw, valid, mu, sg, params, stats)
    blk = stats.nadir_blocks(s, raw, valid, mu, sg, prof, is_log, params) if stats is not None else \
        _nadir_blocks(s, valid, mu, sg, prof, is_log, params)
    n_lit, n_valid = _col_counts_nb(np.ascontiguousarray(blk, dtype=bool), np.ascontiguousarray(valid, dtype=bool))
    frac = n_lit / np.maximum(n_valid, 1)                   # of the valid bearings (a blanked fan edge)
    width = max(1, int(math.floor(params.nadir_max_m / dr)))
    step = np.diff(np.concatenate([[0], (frac >= share).astype(np.int8), [0]]))
    for j, k in zip(np.flatnonzero(step == 1), np.flatnonzero(step == -1)):     # runs [j, k) lit
        if k - j <= width and (j == 0 or float(frac[max(0, j - 3):j].min()) < dark):
            return max(0, int(j) - int(margin)), min(nr, int(k) + int(margin))
    return None


def _nadir_ring(above, valid, dr, p: EdgeParams, r0: float = 0.0, blocks=None):
    """The seabed's nadir echo: the first thin band of ranges (shorter than ``max(nadir_max_m,
    nadir_max_frac x`` its range``)``, ``r0`` the near edge of the first bin, and ending before the
    last bin: dark water after it) where at least ``nadir_share`` of the
    bearings rise above the level (the water before it is dark on every bearing, so a share far
    above the level's false-alarm rate is an echo), and per bearing whether the band is seen there:
    the share of its cells above the level, averaged over ``nadir_beams`` neighbouring bearings (the
    ring's strength varies slowly with bearing, speckle does not), at least ``nadir_frac``; on every
    bearing when ``nadir_seen_all`` of them see it (or ``nadir_all_share`` rise in one bin). A band
    in the first bins is the transducer's ring-down and skipped, unless it rises
    (:func:`_rising_edge`, ``nadir_rise_bins``). ``blocks`` (optional, :func:`_nadir_blocks`): cells
    seen on their block of bearings, which count as above for the band and where it is seen, not
    for the one-bin rule (``nadir_all_share``: single cells' evidence; a block half over a ring on a
    fifth of the bearings would carry it over). Returns
    (bin0, bin1, seen per bearing) or None (no band, or the band runs on into the bed: the onset
    finds it)."""
    import cv2

    valid = np.ascontiguousarray(valid, dtype=bool)
    nc, nv = _col_counts_nb(np.ascontiguousarray(above, dtype=bool), valid)
    share_cells = nc / np.maximum(nv, 1)                # single cells' evidence (the one-bin rule)
    if blocks is not None:
        above = above | blocks
        share = _col_counts_nb(np.ascontiguousarray(above, dtype=bool), valid)[0] / np.maximum(nv, 1)
    else:
        share = share_cells
    on = np.flatnonzero(share >= p.nadir_share)
    if len(on) == 0:
        return None
    j0 = int(on[0])
    first = int(np.argmax(nv > 0)) if (nv > 0).any() else 0       # the first bin with valid cells
    if j0 - first < max(2, int(round(p.ring_gap_m / dr))) and not _rising_edge(share[first:], p.nadir_rise_bins):
        # a band from the first bins: the transducer's ring-down, not the bed; the nadir echo is
        # the next band (before, the search stopped here and the nadir ring was never adopted)
        k = j0
        while k < len(share) and share[k] >= p.nadir_share:
            k += 1
        on = on[on >= k]
        if len(on) == 0:
            return None
        j0 = int(on[0])
    j1 = j0
    nr = len(share)
    peak = 0.0
    while j1 < nr and share[j1] >= max(0.5 * p.nadir_share, 0.5 * peak):
        peak = max(peak, float(share[j1]))
        j1 += 1
    if j1 >= nr or (j1 - j0) * dr > max(p.nadir_max_m, p.nadir_max_frac * (r0 + j0 * dr)):
        return None                         # no thin band: the bed itself (the onset finds it)
    band = (_row_counts_nb(np.ascontiguousarray(above, dtype=bool), j0, j1) / float(j1 - j0)).astype(np.float32)
    sm = cv2.blur(band[:, None], (1, max(1, int(p.nadir_beams))), borderType=cv2.BORDER_REFLECT)[:, 0]
    if float(share_cells[j0:j1].max()) >= p.nadir_all_share:    # a ring across the swath
        return j0, j1, np.ones(len(sm), bool)
    seen = sm >= p.nadir_frac
    if p.nadir_seen_all > 0 and float(seen.mean()) >= p.nadir_seen_all:
        return j0, j1, np.ones(len(sm), bool)                   # the bed below is under every bearing
    return j0, j1, seen


def _model_profile(background, nr: int):
    """The background model's own range profile relative to its per-bearing ``mu`` (``profile``
    times the median of ``mu_p / mu``), when it has one of ``nr`` bins and was learned on
    object-free frames (``method`` "histogram": a frame's own robust estimate cuts a strong
    ring-down off at its mode's 6 sigma and would call it ground); else None."""
    prof = getattr(background, "profile", None)
    mu_p = getattr(background, "mu_p", None)
    if prof is None or mu_p is None or len(prof) != nr or getattr(background, "method", "histogram") != "histogram":
        return None
    c = float(np.median(np.asarray(mu_p, float) / np.maximum(np.asarray(background.mu, float), 1e-3)))
    p = c * np.asarray(prof, float)
    if not (np.isfinite(c) and c > 0 and np.isfinite(p).all() and (p > 0).all()):
        return None
    return p.astype(np.float32)


def refine_ground_edge(fit: "GroundFit", frame, smoothed_polar: np.ndarray, background,
                       params: EdgeParams = EdgeParams(), cart_valid: Optional[np.ndarray] = None,
                       stats: Optional[FrameStats] = None) -> "GroundFit":
    """Beyond the document: the ground's top edge found per bearing in the polar frame and
    regularised across bearings, the mask everything beyond it.

    Per bearing the onset is the first range where the smoothed intensity rises above the
    background's ``mu + k sigma_raw`` (with the background's level along range) and stays above
    (:class:`EdgeParams`), searched around the template's edge (``window_m``) or over the whole
    range; the onsets are then fitted robustly by the flat bed's ``1 / r_on(b) = c1 cos b + c2 sin
    b + c3`` (tilt, roll and altitude; :func:`_fit_flatbed`) and the measured residual's running
    median is added back (relief, a rolled or sloping bed), or only their running median is used
    (``model="median"``). Too few onsets: no ground (an empty mask, ``accepted=False``).

    Parameters
    ----------
    fit: the template stage's :class:`GroundFit` (:func:`fit_ground`); its mask's shape and frame
        are the Cartesian image's the refined mask is drawn in.
    frame: the :class:`~sonarkit.core.fls.FLSFrame` (its raw ``polar`` gives the unsmoothed spread).
    smoothed_polar: the frame's 5 x 5 Gaussian smoothed polar image (n_beams, n_bins).
    background: a background model (``mu``, ``sigma`` per bearing, e.g.
        :class:`~sonarkit.fls.background.BackgroundModel`, carried to the frame's bearings).
    params: :class:`EdgeParams`.
    cart_valid: optional, the fan in the Cartesian image (boolean, the fit's mask's shape: the
        frame's valid polar cells remapped "nearest", as the pipeline has it); None: remapped here.
    stats: optional, a :class:`FrameStats` of the frame (its range profile and display type shared
    with :func:`nadir_line`; the same answer).

    Returns a new :class:`GroundFit`: the template's parameters, ``mask`` the refined Cartesian
    ground, ``polar_mask`` the refined polar ground (:func:`ground_mask_polar` returns it), and
    ``edge_m`` the refined onset range per bearing (NaN: none).
    """
    from dataclasses import replace

    from ..core.fls import fan_to_cartesian

    s = np.asarray(smoothed_polar, dtype=np.float32)
    raw = np.asarray(frame.polar)
    nb, nr = s.shape
    valid = raw > 0
    bgm = background.for_bearings(frame.bearings, frame.ranges) if hasattr(background, "for_bearings") else background
    mu = np.asarray(bgm.mu, dtype=np.float32)
    sg = np.maximum(np.asarray(bgm.sigma, dtype=np.float32), 1e-3)
    ranges = np.asarray(frame.ranges, dtype=float)
    b = np.asarray(frame.bearings, dtype=float)
    dr = float(ranges[1] - ranges[0]) if nr > 1 else 1.0
    lo = hi = None
    if params.window_m is not None and fit.accepted and fit.mask.any():
        pm = ground_mask_polar(fit, frame)
        has = pm.any(axis=1)
        if has.sum() > 0.2 * nb:
            t = np.argmax(pm, axis=1).astype(float)
            t = np.where(has, t, np.nan)
            t = np.interp(np.arange(nb), np.flatnonzero(has), t[has])
            lo = np.maximum(0, t - params.window_m[0] / dr).astype(int)
            hi = np.minimum(nr - 1, t + params.window_m[1] / dr).astype(int)
    if params.mask == "pixels":
        return _pixel_ground(fit, frame, s, raw, valid, mu, sg, params, stats)
    if params.mask != "edge":
        raise ValueError(f"EdgeParams.mask must be 'edge' or 'pixels', not {params.mask!r}")
    info = {}
    above, _ = _above(s, raw, valid, mu, sg, params, info, _model_profile(bgm, nr) if params.model_profile else None,
                      stats)
    opened = _open_bearings(above, params.open_bearings)
    rings = _rings(opened, dr, params) if params.ring_share < 1 else []
    start = rings[-1][1] + max(1, int(round(params.ring_gap_m / dr))) if rings else None
    nad = None
    if params.nadir:
        if params.nadir_block_k <= 0:
            blocks = None
        elif stats is not None:
            blocks = stats.nadir_blocks(s, raw, valid, mu, sg, info["prof"], info["log"], params)
        else:
            blocks = _nadir_blocks(s, valid, mu, sg, info["prof"], info["log"], params)
        nad = _nadir_ring(above, valid, dr, params, float(ranges[0]) - dr / 2, blocks)

    def onsets(start_bin):
        f0 = _first_run(opened if params.open_main else above, dr, params, lo, hi, start_bin)
        if nad is not None:
            j0, _, seen = nad
            f0 = np.where(seen, np.where(f0 >= 0, np.minimum(f0, j0), j0), f0)
        m0 = np.where(f0 >= 0, ranges[np.maximum(f0, 0)] - dr / 2, np.nan)
        return m0, float(np.isfinite(m0).mean())

    meas, share = onsets(start)
    if share < params.min_share and start is not None and params.ring_fallback:
        # past the rings too little bed rises to be the ground: the ring was the bed's own (nadir) edge
        meas2, share2 = onsets(None)
        if share2 >= params.min_share:
            meas, share = meas2, share2
    edge = np.full(nb, np.nan)
    if share >= params.min_share:
        edge = _regularise(b, meas, params, float(ranges[-1] + dr / 2))
    bins = np.where(np.isfinite(edge), np.ceil((edge - (ranges[0] - dr / 2)) / dr - 0.5), nr).astype(np.int64)
    ring_on = np.zeros(nr, bool)
    for j0, j1 in rings:
        ring_on[j0:j1] = True
    # (.view(bool): numba's bool dtype is an equal but distinct object, which np.asarray(, bool) would re-view)
    polar_mask = _beyond_nb(bins, ring_on, np.ascontiguousarray(valid, dtype=bool)).view(bool)
    shape = tuple(np.asarray(fit.mask).shape)
    if polar_mask.any():
        cm = fan_to_cartesian(frame, polar_mask.view(np.uint8), shape[0], "nearest").image
        cmask = np.zeros(shape, bool)
        h, w = min(shape[0], cm.shape[0]), min(shape[1], cm.shape[1])
        cmask[:h, :w] = cm[:h, :w] > 0
        if params.silhouette:
            if cart_valid is not None and np.shape(cart_valid) == shape:
                fan = np.asarray(cart_valid, bool)[:h, :w]
            else:
                fan = fan_to_cartesian(frame, valid.view(np.uint8), shape[0], "nearest").image[:h, :w] > 0
            cmask[:h, :w] = silhouette(cmask[:h, :w]) & fan
    else:
        cmask = np.zeros(shape, bool)
    return replace(fit, mask=cmask, accepted=bool(cmask.any()), polar_mask=polar_mask, edge_m=edge)


def _regularise(b, meas, p: EdgeParams, r_max: float) -> np.ndarray:
    ok = np.isfinite(meas)
    if p.model == "median":
        return _running_nanmedian(meas, p.median_bearings)
    if p.model != "flatbed":
        raise ValueError(f"edge model must be 'flatbed' or 'median', not {p.model!r}")
    c, spread, w = _fit_flatbed(b, meas, p.iterations)
    if c is None:
        return _running_nanmedian(meas, p.median_bearings)
    inv = np.column_stack([np.cos(b), np.sin(b), np.ones_like(b)]) @ c
    model = np.where(inv > 1.0 / (4 * r_max), 1.0 / np.maximum(inv, 1e-12), np.inf)
    res = np.where(ok & np.isfinite(model), meas - model, np.nan)
    sm = _running_nanmedian(res, p.median_bearings)
    sm = np.clip(np.where(np.isfinite(sm), sm, 0.0), -p.max_dev_m, p.max_dev_m)
    edge = model + sm
    return np.where(np.isfinite(edge) & (edge < r_max), edge, np.nan)


def _pixel_ground(fit, frame, s, raw, valid, mu, sg, p: EdgeParams, stats=None):
    """``mask="pixels"``: the ground as the pixels whose echo rises above the background's level
    (:func:`_above`'s level: ``mu (1 + k cv)``, or ``mu + k_log sd`` in a log display), the level
    estimated from the raw image averaged over ``pixel_beams`` neighbouring bearings only (a thin
    range band, the nadir's side-lobe ring or the surface's, keeps its height; the bed's texture
    varies slowly across bearings), opened across ``open_bearings`` beams (speckle out), then its
    Cartesian silhouette (per column from its nearest to its farthest pixel)."""
    import cv2
    from dataclasses import replace

    from ..core.fls import fan_to_cartesian

    nb, nr = s.shape
    prof, is_log = _profile_and_log(s, raw, valid, mu, sg, p, stats, need_log=p.level == "auto")
    mu_loc = mu[:, None] * prof[None, :]
    if p.level == "auto" and is_log:
        lvl = mu_loc + np.float32(p.k_log * _local_sd(raw, s, mu_loc))
    else:
        lvl = mu_loc * np.float32(1 + p.k_sigma * _local_cv(raw, s, mu_loc))
    rb = cv2.blur(np.ascontiguousarray(raw, dtype=np.float32), (1, max(1, int(p.pixel_beams))),
                  borderType=cv2.BORDER_REFLECT)
    a = _open_bearings((rb > lvl) & valid, p.open_bearings)
    shape = tuple(np.asarray(fit.mask).shape)
    cmask = np.zeros(shape, bool)
    if a.any():
        cm = fan_to_cartesian(frame, a.view(np.uint8), shape[0], "nearest").image
        fan = fan_to_cartesian(frame, valid.view(np.uint8), shape[0], "nearest").image
        h, w = min(shape[0], cm.shape[0]), min(shape[1], cm.shape[1])
        cmask[:h, :w] = silhouette(cm[:h, :w] > 0) & (fan[:h, :w] > 0)
    ranges = np.asarray(frame.ranges, dtype=float)
    has = a.any(axis=1)
    edge = np.where(has, ranges[np.argmax(a, axis=1)] - (ranges[1] - ranges[0]) / 2, np.nan)
    return replace(fit, mask=cmask, accepted=bool(cmask.any()), polar_mask=a, edge_m=edge)


# --------------------------------------------------------------------------- compiled kernels
@njit(cache=True)
def _label_sums_nb(labels, n):
    """Per label of ``labels`` (0 .. n - 1): its pixel count and the sums of its pixels' column and
    row indices (as integers: ``connectedComponentsWithStats``' area and centroid sums)."""
    h, w = labels.shape
    cnt = np.zeros(n, np.int64)
    sx = np.zeros(n, np.int64)
    sy = np.zeros(n, np.int64)
    for i in range(h):
        for j in range(w):
            k = labels[i, j]
            cnt[k] += 1
            sx[k] += j
            sy[k] += i
    return cnt, sx.astype(np.float64), sy.astype(np.float64)


@njit(cache=True)
def _ratio_t_nb(s, mu, valid, step):
    """``(s[::step] / mu[::step, None])`` where ``valid[::step]``, inf elsewhere, transposed (range
    bins as rows, contiguous), float32 as numpy's."""
    nb, nr = s.shape
    n = (nb + step - 1) // step
    buf = np.empty((nr, n), np.float32)
    inf = np.float32(np.inf)
    q = 0
    for i in range(0, nb, step):
        m = mu[i]
        for j in range(nr):
            buf[j, q] = s[i, j] / m if valid[i, j] else inf
        q += 1
    return buf


@njit(cache=True)
def _log_pixels_nb(raw, s, step):
    """``(r - ss)[ok]`` and ``ss[ok]`` of :func:`_display_is_log` (``r``, ``ss``: every ``step``-th
    row and column; ``ok``: ``1 < r < 254`` and ``ss > 2``), row-major order, float32."""
    nb, nr = s.shape
    n = ((nb + step - 1) // step) * ((nr + step - 1) // step)
    d = np.empty(n, np.float32)
    v = np.empty(n, np.float32)
    m = 0
    for i in range(0, nb, step):
        for j in range(0, nr, step):
            r = raw[i, j]
            x = s[i, j]
            if r > 1 and x > 2 and r < 254:
                d[m] = r - x
                v[m] = x
                m += 1
    return d[:m], v[:m]


@njit(cache=True)
def _above_nb(s, mu, prof, valid, c, mode):
    """``s > mu[:, None] * prof[None, :] + c`` (mode 0) or ``... * c`` (mode 1), within ``valid``."""
    nb, nr = s.shape
    out = np.empty((nb, nr), np.bool_)
    for i in range(nb):
        m = mu[i]
        for j in range(nr):
            lv = m * prof[j]
            if mode == 0:
                lv = lv + c
            else:
                lv = lv * c
            out[i, j] = valid[i, j] and s[i, j] > lv
    return out


@njit(cache=True)
def _first_run_nb(above, L, need, start, lo, hi):
    """Per row the first j >= start within [lo, hi] where ``above[j]`` and at least ``need`` of
    ``above[j:j + L]`` are set (-1: none)."""
    nb, nr = above.shape
    out = np.full(nb, -1, np.int64)
    for i in range(nb):
        cnt = 0
        for j in range(min(L, nr)):
            cnt += above[i, j]
        for j in range(nr):
            if j > 0:
                cnt -= above[i, j - 1]
                if j + L - 1 < nr:
                    cnt += above[i, j + L - 1]
            if above[i, j] and cnt >= need and j >= start and j >= lo[i] and j <= hi[i]:
                out[i] = j
                break
    return out


@njit(cache=True)
def _col_counts_nb(a, v):
    nb, nr = a.shape
    na = np.zeros(nr, np.int64)
    nv = np.zeros(nr, np.int64)
    for i in range(nb):
        for j in range(nr):
            na[j] += a[i, j]
            nv[j] += v[i, j]
    return na, nv


@njit(cache=True)
def _col_count_nb(a):
    nb, nr = a.shape
    na = np.zeros(nr, np.int64)
    for i in range(nb):
        for j in range(nr):
            na[j] += a[i, j]
    return na


@njit(cache=True)
def _row_counts_nb(a, j0, j1):
    nb = a.shape[0]
    out = np.zeros(nb, np.int64)
    for i in range(nb):
        c = 0
        for j in range(j0, j1):
            c += a[i, j]
        out[i] = c
    return out


@njit(cache=True)
def _silhouette_nb(m):
    h, w = m.shape
    first = np.full(w, h, np.int64)
    last = np.full(w, -1, np.int64)
    for r in range(h):
        for c in range(w):
            if m[r, c]:
                if first[c] == h:
                    first[c] = r
                last[c] = r
    out = np.zeros((h, w), np.bool_)
    for c in range(w):
        for r in range(first[c], last[c] + 1):
            out[r, c] = True
    return out


@njit(cache=True)
def _beyond_nb(bins, ring_on, valid):
    nb, nr = valid.shape
    out = np.empty((nb, nr), np.bool_)
    for i in range(nb):
        b = bins[i]
        for j in range(nr):
            out[i, j] = valid[i, j] and (j >= b or ring_on[j])
    return out


@njit(cache=True)
def _affine_nb(x, y, rot, sx, sy, H, W, w_px, h_px, k, m):
    """:func:`_affine` into ``m`` (2 x 3), compiled."""
    c, s = math.cos(math.radians(rot)), math.sin(math.radians(rot))
    du, dv = w_px * sx / W, h_px * sy / H
    a00, a01, a10, a11 = c * du, s * dv, -s * du, c * dv
    u0, v0 = 0.5 - W / 2, 0.5 - H / 2
    tx, ty = x + a00 * u0 + a01 * v0, y + a10 * u0 + a11 * v0
    hh = 0.5 * k - 0.5
    m[0, 0] = k * a00
    m[0, 1] = k * a01
    m[0, 2] = k * tx + hh
    m[1, 0] = k * a10
    m[1, 1] = k * a11
    m[1, 2] = k * ty + hh


@njit(cache=True)
def _warp_ncc(img, m, tz, tn, H, W):
    """The NCC of the template (zero-mean ``tz``, norm ``tn``) with ``img`` sampled into the
    template's grid through the inverse map ``m``: ``cv2.warpAffine(..., INTER_LINEAR |
    WARP_INVERSE_MAP, BORDER_CONSTANT 0)`` reproduced (its fixed-point coordinates: 10 bits, rounded
    to 1/32 of a pixel, bilinear weights of those), without building the patch."""
    ih, iw = img.shape
    s1 = 0.0
    s2 = 0.0
    st = 0.0
    ax = np.empty(W, np.int64)
    ay = np.empty(W, np.int64)
    for u in range(W):
        ax[u] = int(np.rint(m[0, 0] * u * 1024.0))
        ay[u] = int(np.rint(m[1, 0] * u * 1024.0))
    for v in range(H):
        bx = int(np.rint((m[0, 1] * v + m[0, 2]) * 1024.0)) + 16
        by = int(np.rint((m[1, 1] * v + m[1, 2]) * 1024.0)) + 16
        row = v * W
        for u in range(W):
            X = (ax[u] + bx) >> 5
            Y = (ay[u] + by) >> 5
            sx = X >> 5
            sy = Y >> 5
            if sx >= 0 and sy >= 0 and sx + 1 < iw and sy + 1 < ih:
                p00 = img[sy, sx]
                p01 = img[sy, sx + 1]
                p10 = img[sy + 1, sx]
                p11 = img[sy + 1, sx + 1]
            elif sx >= iw or sx + 1 < 0 or sy >= ih or sy + 1 < 0:
                continue
            else:
                p00 = img[sy, sx] if (sx >= 0 and sy >= 0) else np.float32(0.0)
                p01 = img[sy, sx + 1] if (sx + 1 < iw and sy >= 0) else np.float32(0.0)
                p10 = img[sy + 1, sx] if (sx >= 0 and sy + 1 < ih) else np.float32(0.0)
                p11 = img[sy + 1, sx + 1] if (sx + 1 < iw and sy + 1 < ih) else np.float32(0.0)
            fx = (X & 31) * (1.0 / 32.0)
            fy = (Y & 31) * (1.0 / 32.0)
            val = np.float32((1 - fy) * ((1 - fx) * p00 + fx * p01) + fy * ((1 - fx) * p10 + fx * p11))
            s1 += val
            s2 += val * val
            st += tz[row + u] * val
    n = H * W
    var = s2 - s1 * s1 / n
    if var <= 1e-9 or tn == 0:
        return 0.0
    return st / (tn * math.sqrt(var))


@njit(cache=True)
def _ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m):
    """The NCC at parameters ``p`` clipped (rotation to +-lim[0], scales to [lim[1], lim[2]])."""
    r = min(max(p[2], -lim[0]), lim[0])
    a = min(max(p[3], lim[1]), lim[2])
    b = min(max(p[4], lim[1]), lim[2])
    _affine_nb(p[0], p[1], r, a, b, H, W, w_px, h_px, k, m)
    return _warp_ncc(img, m, tz, tn, H, W)


@njit(cache=True)
def _sort_simplex(sim, fsim):
    """Stable insertion sort of the simplex by its values (numpy's argsort of 6 values)."""
    n = len(fsim)
    for i in range(1, n):
        f = fsim[i]
        row = sim[i].copy()
        j = i - 1
        while j >= 0 and fsim[j] > f:
            fsim[j + 1] = fsim[j]
            sim[j + 1] = sim[j]
            j -= 1
        fsim[j + 1] = f
        sim[j + 1] = row


@njit(cache=True)
def _nelder_mead(img, p0, steps, tz, tn, H, W, w_px, h_px, k, lim, maxiter, maxfev, xatol, fatol):
    """scipy's Nelder-Mead (``minimize(method="Nelder-Mead")`` with the unit initial simplex
    ``[0, e_1, ..., e_5]``, its maxiter / maxfev / xatol / fatol stopping) of ``-NCC(p0 + z steps)``,
    step for step. Returns (best -NCC, best z, iterations, evaluations)."""
    N = 5
    m = np.empty((2, 3))
    sim = np.zeros((N + 1, N))
    for i in range(N):
        sim[i + 1, i] = 1.0
    fsim = np.full(N + 1, np.inf)
    p = np.empty(N)
    nfev = 0
    for j in range(N + 1):
        if nfev >= maxfev:
            break
        nfev += 1
        p[:] = p0 + sim[j] * steps
        fsim[j] = -_ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m)
    _sort_simplex(sim, fsim)
    it = 1
    while nfev < maxfev and it < maxiter:
        dx = 0.0
        for j in range(1, N + 1):
            for i in range(N):
                dx = max(dx, abs(sim[j, i] - sim[0, i]))
        df = 0.0
        for j in range(1, N + 1):
            df = max(df, abs(fsim[0] - fsim[j]))
        if dx <= xatol and df <= fatol:
            break
        xbar = np.zeros(N)
        for j in range(N):
            xbar += sim[j]
        xbar /= N
        xr = 2.0 * xbar - sim[-1]
        nfev += 1
        p[:] = p0 + xr * steps
        fxr = -_ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m)
        stop = False
        if fxr < fsim[0]:
            xe = 3.0 * xbar - 2.0 * sim[-1]
            if nfev >= maxfev:
                stop = True
            else:
                nfev += 1
                p[:] = p0 + xe * steps
                fxe = -_ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m)
                if fxe < fxr:
                    sim[-1] = xe
                    fsim[-1] = fxe
                else:
                    sim[-1] = xr
                    fsim[-1] = fxr
        elif fxr < fsim[-2]:
            sim[-1] = xr
            fsim[-1] = fxr
        else:
            shrink = False
            if fxr < fsim[-1]:
                xc = 1.5 * xbar - 0.5 * sim[-1]
                if nfev >= maxfev:
                    stop = True
                else:
                    nfev += 1
                    p[:] = p0 + xc * steps
                    fxc = -_ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m)
                    if fxc <= fxr:
                        sim[-1] = xc
                        fsim[-1] = fxc
                    else:
                        shrink = True
            else:
                xcc = 0.5 * xbar + 0.5 * sim[-1]
                if nfev >= maxfev:
                    stop = True
                else:
                    nfev += 1
                    p[:] = p0 + xcc * steps
                    fxcc = -_ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m)
                    if fxcc < fsim[-1]:
                        sim[-1] = xcc
                        fsim[-1] = fxcc
                    else:
                        shrink = True
            if shrink:
                for j in range(1, N + 1):
                    sim[j] = sim[0] + 0.5 * (sim[j] - sim[0])
                    if nfev >= maxfev:
                        stop = True
                        break
                    nfev += 1
                    p[:] = p0 + sim[j] * steps
                    fsim[j] = -_ncc_at(img, p, tz, tn, H, W, w_px, h_px, k, lim, m)
        if not stop:
            it += 1
        _sort_simplex(sim, fsim)
        if stop:
            break
    return fsim.min(), sim[0].copy(), it, nfev
