"""A second forward-looking sonar simulator, written apart from :mod:`sonarkit.sim.fls`, for
cross-checks (``sonarkit eval fls-seabed``).

Our FLS chain was developed against one simulator; this one draws the same kind of scene with
its own physics so that the chain's ground and obstacle figures can be checked beyond it:

* **geometry**: a flat bed ``altitude`` below the sonar, rolled by ``roll``; the sonar pitched
  down by ``tilt`` with a Gaussian vertical beam (``vbeam`` at -3 dB). A cell at bearing ``b`` and
  slant range ``r`` looks down at ``d = asin(z / r)``, ``z`` the bed's depth below the sonar
  along that bearing (``altitude - r sin b tan roll``); the bed answers with the vertical beam's
  two-way gain at ``d - tilt``;
* **bed**: backscatter ``sin^2`` of the grazing angle (Lambert's law) times a log-normal texture of
  a random correlation length (0.5-4 m), a range gain making up part of the two-way spreading;
* **background**: the water column's noise, a smooth gain across the bearings;
* **obstacles**: boxes standing on the bed (1-4 m across, 0.4-2.5 m high), 6-20 dB over the bed
  around them, each casting its acoustic shadow (``L = H r / (z - H)``) on the bed behind it;
* **receiver**: Rayleigh or K-distributed speckle, a point-spread blur, linear or log display on
  8 bits.

Truth per cell: ``ground`` where the bed's noise-free amplitude stands 3 standard deviations of
the *smoothed* frame's speckle over the background's (5 x 5 Gaussian, as the chain and an
annotator's eye integrate; the speckle measured on a noise-only frame of the same receiver),
``obstacle`` (with the obstacle's id) where the box's echo is, ``background`` elsewhere in the fan;
per obstacle its ``contrast_sigma``, how far it stands out on the smoothed display, the 8-bit
clipping included (:func:`obstacle_contrast`). The frames are BlueView-like (95 degrees, 1024 beams x 461 bins) so that
the shipped model applies; the range is drawn from 40 to 90 m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.fls import LABELS, FLSFrame

__all__ = ["SeabedScene", "random_seabed", "render_seabed", "obstacle_contrast"]


@dataclass(frozen=True)
class SeabedScene:
    """One frame's scene (lengths in metres, angles in radians)."""

    range_max_m: float = 90.0
    n_beams: int = 1024
    n_bins: int = 461
    fov: float = math.radians(95.0)
    altitude_m: float = 5.0
    tilt: float = math.radians(8.0)
    roll: float = 0.0
    vbeam: float = math.radians(15.0)
    bed_db: float = 18.0               # the bed's echo over the background at its strongest
    texture_db: float = 3.0            # the bed texture's standard deviation
    texture_m: float = 2.0             # its correlation length
    tvg: float = 0.7                   # the share of the two-way spreading the receiver makes up
    bearing_gain_db: tuple = (0.0, 0.0, 0.0)
    speckle: str = "rayleigh"          # or "k"
    k_shape: float = 4.0
    psf_px: float = 1.0
    display: str = "linear"            # or "log"
    background_counts: float = 30.0
    obstacles: tuple = ()              # ((range, bearing, size, height, db), ...)


def random_seabed(rng: np.random.Generator) -> SeabedScene:
    """A random scene: altitude 2-12 m, tilt 3-12 degrees, roll -3..3, range 40-90 m, 0-4 boxes."""
    R = float(rng.uniform(40, 90))
    A = float(rng.uniform(2, 12))
    tilt = math.radians(float(rng.uniform(3, 12)))
    obs = []
    for _ in range(int(rng.integers(0, 5))):
        # on the bed where the vertical beam sees it: past the onset, short of the range's end
        r_on = A / math.sin(min(tilt + math.radians(7.5), math.radians(80)))
        r = float(rng.uniform(min(r_on + 3, 0.8 * R), 0.85 * R))
        b = float(rng.uniform(-0.42, 0.42) * math.radians(95))
        obs.append((r, b, float(rng.uniform(1.0, 4.0)), float(rng.uniform(0.4, min(2.5, 0.5 * A))),
                    float(rng.uniform(6, 20))))
    return SeabedScene(range_max_m=R, altitude_m=A, tilt=tilt, roll=math.radians(float(rng.uniform(-3, 3))),
                       vbeam=math.radians(float(rng.uniform(12, 20))), bed_db=float(rng.uniform(10, 25)),
                       texture_db=float(rng.uniform(1, 5)), texture_m=float(rng.uniform(0.5, 4)),
                       tvg=float(rng.uniform(0.5, 1.0)), bearing_gain_db=tuple(float(v) for v in rng.normal(0, 1.5, 3)),
                       speckle=str(rng.choice(["rayleigh", "k"])), k_shape=float(rng.uniform(2, 10)),
                       psf_px=float(rng.uniform(0.6, 1.5)), display=str(rng.choice(["linear", "log"])),
                       background_counts=float(rng.uniform(15, 45)), obstacles=tuple(obs))


def _texture(rng, shape, corr_px: tuple, sd_db: float) -> np.ndarray:
    import cv2

    g = rng.standard_normal(shape).astype(np.float32)
    sy, sx = max(corr_px[0], 0.5), max(corr_px[1], 0.5)
    g = cv2.GaussianBlur(g, (0, 0), sigmaX=sx, sigmaY=sy, borderType=cv2.BORDER_REFLECT)
    g /= max(float(g.std()), 1e-6)
    return 10 ** (sd_db * g / 10)


def render_seabed(sc: SeabedScene, rng: np.random.Generator, index: int = 0):
    """``(frame, labels, ids, truth)``: an :class:`~sonarkit.core.fls.FLSFrame` (polar counts
    0..255), the per-cell labels (:data:`~sonarkit.core.fls.LABELS`), the obstacle ids (uint16, 0
    off every obstacle) and a truth dict in the layout :func:`sonarkit.eval.fls.evaluate_set` reads."""
    import cv2

    nb, nr = sc.n_beams, sc.n_bins
    b = (np.arange(nb) + 0.5) / nb * sc.fov - sc.fov / 2
    dr = sc.range_max_m / nr
    r = (np.arange(nr) + 0.5) * dr
    B, Rr = np.meshgrid(b, r, indexing="ij")
    z = sc.altitude_m - Rr * np.sin(B) * math.tan(sc.roll)             # the bed's depth along the cell
    valid_bed = z > 0.05
    d = np.arcsin(np.clip(z / Rr, -1.0, 1.0))                           # depression angle to the bed
    sig = sc.vbeam / (2 * math.sqrt(2 * math.log(2)))
    beam = np.exp(-((d - sc.tilt) ** 2) / (2 * sig ** 2)) ** 2          # two-way
    graze = np.clip(d, 0.0, math.pi / 2)
    spread = (Rr / 10.0) ** (-3.0 * (1 - sc.tvg))
    bed = np.where(valid_bed & (Rr > sc.altitude_m), beam * np.sin(graze) ** 2 / max(math.sin(sc.tilt) ** 2, 1e-3)
                   * spread, 0.0)
    # normalise: the bed's strongest echo bed_db over the background (mean 1)
    bed = bed / max(float(bed.max()), 1e-12) * 10 ** (sc.bed_db / 10)
    # texture on the bed, correlated over texture_m (in cells: across bearings at the mid range)
    corr = (sc.texture_m / max(r[nr // 2] * (sc.fov / nb), 1e-3), sc.texture_m / dr)
    bed = bed * _texture(rng, (nb, nr), corr, sc.texture_db)
    ids = np.zeros((nb, nr), np.uint16)
    obj = np.zeros((nb, nr))
    truth_obs = []
    for k, (ro, bo, size, height, odb) in enumerate(sc.obstacles, start=1):
        half = size / 2
        sel = (np.abs(Rr - ro) <= half) & (np.abs((B - bo) * Rr) <= half)
        if not sel.any():
            continue
        local = float(np.median(bed[sel]))
        obj[sel] = np.maximum(obj[sel], max(local, 1.0) * 10 ** (odb / 10))
        ids[sel] = k
        # the shadow on the bed behind it: L = H r / (z - H)
        zc = max(sc.altitude_m - ro * math.sin(bo) * math.tan(sc.roll), height + 0.1)
        L = height * (ro + half) / (zc - height)
        sh = (Rr > ro + half) & (Rr <= ro + half + L) & (np.abs((B - bo) * Rr) <= half * Rr / ro)
        bed[sh] *= 0.03
        truth_obs.append({"id": k, "kind": "box", "range_m": ro, "bearing_deg": math.degrees(bo), "size_m": size,
                          "height_m": height, "contrast_db": odb})
    gain = np.polynomial.polynomial.polyval(b / (sc.fov / 2), np.asarray(sc.bearing_gain_db))
    mean_power = (1.0 + bed + obj) * (10 ** (gain / 10))[:, None]

    def amplitude(mp, g=rng):
        if sc.speckle == "k":
            p = mp * g.gamma(sc.k_shape, 1.0 / sc.k_shape, (nb, nr)) * g.exponential(1.0, (nb, nr))
        else:
            p = mp * g.exponential(1.0, (nb, nr))
        a = np.sqrt(p).astype(np.float32)
        if sc.psf_px > 0:
            a = cv2.GaussianBlur(a, (0, 0), sigmaX=sc.psf_px, sigmaY=sc.psf_px, borderType=cv2.BORDER_REFLECT)
        return a

    a = amplitude(mean_power)
    # the speckle of the smoothed frame (5 x 5 Gaussian, as the chain and a viewer's eye integrate),
    # measured on a noise-only frame of the same receiver: what an annotator sees as ground
    quiet = cv2.GaussianBlur(amplitude(np.ones((nb, nr))), (5, 5), 0)
    cv_s = float(quiet.std() / max(float(quiet.mean()), 1e-9))

    def display(a):
        if sc.display == "log":
            c = sc.background_counts + 6.0 * 10 * np.log10(np.maximum(a, 1e-6) ** 2)
        else:
            c = sc.background_counts * a / 0.886
        return np.clip(np.rint(c), 1, 255).astype(np.float32)          # 0 is "no data"

    counts = display(a)
    labels = np.full((nb, nr), LABELS["background"], np.uint8)
    labels[np.sqrt(1.0 + bed) >= 1.0 + 3.0 * cv_s] = LABELS["ground"]   # 3 sigmas of the smoothed speckle
    labels[ids > 0] = LABELS["obstacle"]
    frame = FLSFrame(polar=counts, bearings=b, ranges=r, index=index, source="seabed")
    present = {int(v) for v in np.unique(ids) if v}
    contrast = obstacle_contrast(lambda g: cv2.GaussianBlur(display(amplitude(mean_power, g)), (5, 5), 0), ids,
                                 np.random.default_rng([index, 404, 17]))
    truth = {"index": index, "site": "seabed", "modem": False, "pulse": False,
             "altitude_m": sc.altitude_m, "tilt_deg": math.degrees(sc.tilt), "roll_deg": math.degrees(sc.roll),
             "display": sc.display, "speckle": sc.speckle, "cv_smoothed": cv_s,
             "obstacles": [dict(o, contrast_sigma=contrast.get(o["id"]), visible=o["id"] in present)
                           for o in truth_obs]}
    return frame, labels, ids, truth


def obstacle_contrast(draw, ids: np.ndarray, rng: np.random.Generator, n_draws: int = 6,
                      margin: tuple = (6, 12), peak_q: float = 90.0) -> dict:
    """Per obstacle id on ``ids``, how far its echo stands out from its surroundings on the frame
    as the chain sees it: ``draw(g)`` renders the scene's smoothed display (counts, clipped to
    8 bits) with the speckle drawn from ``g``; over ``n_draws`` renders (from ``rng``, apart from
    the frame's own draws), ``E`` the mean and ``S`` the spread per cell. The contrast is
    ``(a - L) / sqrt(S_s^2 + T^2)``: ``a`` the ``peak_q`` percentile of ``E`` over the obstacle's
    cells, ``L`` and ``T`` the median and robust sigma (1.4826 MAD) of ``E`` over the cells within
    ``margin`` (beams, bins) of its bounding box on no obstacle (its surroundings and their
    texture), ``S_s`` the median of ``S`` there (the speckle). The display's clipping is in it:
    a box as saturated as the bed around it stands out by nothing. An evaluation can filter on it
    (``sonarkit.eval.fls``: 3 sigmas), and report the unfiltered figure beside it."""
    out = {}
    if ids is None or not ids.any():
        return out
    stack = np.stack([draw(rng) for _ in range(max(2, int(n_draws)))])
    E = stack.mean(axis=0)
    S = stack.std(axis=0, ddof=1)
    nb, nr = ids.shape
    mb, mr = int(margin[0]), int(margin[1])
    for k in (int(v) for v in np.unique(ids) if v):
        rr, cc = np.nonzero(ids == k)
        i0, i1 = max(0, int(rr.min()) - mb), min(nb, int(rr.max()) + 1 + mb)
        j0, j1 = max(0, int(cc.min()) - mr), min(nr, int(cc.max()) + 1 + mr)
        sur = ids[i0:i1, j0:j1] == 0
        if not sur.any():
            continue
        v = E[i0:i1, j0:j1][sur]
        L = float(np.median(v))
        T = 1.4826 * float(np.median(np.abs(v - L)))
        Ss = float(np.median(S[i0:i1, j0:j1][sur]))
        den = math.sqrt(Ss * Ss + T * T)
        a = float(np.percentile(E[rr, cc], peak_q))
        out[k] = round(min((a - L) / max(den, 1e-6), 1e3), 2)        # (flat surroundings: at most 1000)
    return out
