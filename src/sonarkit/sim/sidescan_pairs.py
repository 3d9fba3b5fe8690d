"""Image pairs with known transforms for document C's matching study.

Document C (Table 3-1) matches side-scan images of one area from two survey days: pairs that
differ by rotation, scale, brightness, sediment (mud, sand, stones), clutter, little overlap, a
featureless pair and an image against itself (its data set 14). We build two kinds of pairs, each
with the true 3x3 transform of pixel ``(x = column, y = row, 1)`` of A to B:

* **real crops** (:func:`real_crop_pairs`): two ``crop`` windows of a real waterfall, B warped by
  a rotation (``rot_deg``), a scale (``scale``) and a shift that sets the overlap (``overlap``),
  then given a brightness offset, a gamma, multiplicative speckle (gamma-distributed, ``looks``)
  and a Gaussian blur; the waterfall's no-data (nadir) mask is carried into both. A share of the
  pairs (``single_effect``) changes one thing only, as the document's table does;
* **simulated passes** (:func:`sim_pass_pairs`): two straight passes of
  :mod:`sonarkit.sim.sidescan` over one seabed, with different headings (up to 20 degrees),
  offsets and altitudes (rocks cast different shadows from each pass), each gain-normalised
  across track as a waterfall is;
* a **featureless** pair (two passes over flat mud) and a **self** pair (an image against itself).

:func:`write_pairs` writes ``NAME_a.png``, ``NAME_b.png``, ``NAME_a_mask.png``, ``NAME_b_mask.png``
(255 = no data) and ``NAME.json`` (``{"a", "b", "mask_a", "mask_b", "transform", "overlap",
"kind", "effects"}``) per pair, and ``pairs.json`` listing them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

__all__ = ["Pair", "PairParams", "HARD", "real_crop_pairs", "sim_pass_pairs", "special_pairs", "write_pairs", "to_u8",
           "PAIR_FORMAT"]

PAIR_FORMAT = "sonarkit-sidescan-pair/1"


@dataclass
class Pair:
    name: str
    img_a: np.ndarray          # uint8
    img_b: np.ndarray
    mask_a: np.ndarray         # bool, True = no data
    mask_b: np.ndarray
    transform: np.ndarray      # 3x3, A pixel -> B pixel
    kind: str
    overlap: float
    effects: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PairParams:
    """Sizes and effect ranges of the pair set (document C, Table 3-1, and the issue's checks).

    crop: (width, height) of each image, the document's 732 x 299. rot_deg: rotation range (abs,
    degrees); scale: scale range; overlap: the target share of A seen by B; brightness: offset
    range (8-bit levels); gamma: range; looks: speckle looks range (fewer = stronger); blur: the
    Gaussian sigma range (px); single_effect: share of real pairs changing one thing only;
    sim_looks: the simulated passes' speckle looks (a waterfall's along-track averaging).
    """

    crop: tuple = (732, 299)
    n_real: int = 24
    n_sim: int = 12
    rot_deg: tuple = (0.0, 20.0)
    scale: tuple = (0.85, 1.2)
    overlap: tuple = (0.3, 0.95)
    brightness: tuple = (-30.0, 30.0)
    gamma: tuple = (0.7, 1.4)
    looks: tuple = (3.0, 12.0)
    blur: tuple = (0.0, 1.5)
    single_effect: float = 0.4
    sim_looks: tuple = (3.0, 8.0)


#: a harsher set for robustness checks: every effect at once, stronger speckle, blur and gamma
HARD = PairParams(n_real=40, n_sim=12, brightness=(-40.0, 40.0), gamma=(0.6, 1.6), looks=(1.5, 6.0), blur=(0.5, 2.0),
                  single_effect=0.0)


def to_u8(img: np.ndarray, mask: Optional[np.ndarray] = None, lo_q: float = 1.0, hi_q: float = 99.5) -> np.ndarray:
    """A float image to uint8 by a percentile stretch over its valid pixels (no data = 0)."""
    a = np.asarray(img, dtype=np.float64)
    valid = np.isfinite(a) if mask is None else (~mask & np.isfinite(a))
    if not valid.any():
        return np.zeros(a.shape, np.uint8)
    lo, hi = np.percentile(a[valid], [lo_q, hi_q])
    out = np.clip((a - lo) / max(hi - lo, 1e-12) * 255.0, 0, 255)
    out[~valid] = 0
    return out.astype(np.uint8)


def _photometric(img: np.ndarray, mask: np.ndarray, rng, eff: dict) -> np.ndarray:
    import cv2

    a = img.astype(np.float64) / 255.0
    if eff.get("gamma", 1.0) != 1.0:
        a = a ** eff["gamma"]
    if eff.get("looks"):
        a = a * rng.gamma(eff["looks"], 1.0 / eff["looks"], a.shape)
    a = a * 255.0 + eff.get("brightness", 0.0)
    if eff.get("blur", 0.0) > 0.05:
        a = cv2.GaussianBlur(a, (0, 0), eff["blur"])
    out = np.clip(a, 0, 255).astype(np.uint8)
    out[mask] = 0
    return out


def _similarity_about(cx, cy, rot_deg, scale, dx, dy) -> np.ndarray:
    c, s = math.cos(math.radians(rot_deg)) * scale, math.sin(math.radians(rot_deg)) * scale
    return np.array([[c, -s, cx - c * cx + s * cy + dx], [s, c, cy - s * cx - c * cy + dy], [0, 0, 1.0]])


def real_crop_pairs(base: np.ndarray, base_mask: np.ndarray, rng, params: PairParams = PairParams(),
                    n: Optional[int] = None, prefix: str = "real") -> list[Pair]:
    """Pairs of crops of a real waterfall (uint8 ``base``, no-data ``base_mask``)."""
    import cv2

    from .sidescan import overlap as overlap_of

    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    W, H = params.crop
    bh, bw = base.shape
    if bh < H or bw < W:
        raise ValueError(f"the base image ({bw} x {bh}) is smaller than a crop ({W} x {H})")
    n = params.n_real if n is None else n
    out = []
    valid_u8 = (~base_mask).astype(np.uint8) * 255
    tries = 0
    while len(out) < n and tries < 50 * max(n, 1):
        tries += 1
        ax = int(rng.integers(0, bw - W + 1))
        ay = int(rng.integers(0, bh - H + 1))
        if (~base_mask[ay:ay + H, ax:ax + W]).mean() < 0.6:
            continue
        single = rng.random() < params.single_effect
        which = str(rng.choice(["rotation", "scale", "brightness", "gamma", "speckle", "blur", "overlap"])) if single else "all"
        rot = float(rng.uniform(*params.rot_deg)) * float(rng.choice([-1, 1])) if which in ("rotation", "all") else 0.0
        sc = float(rng.uniform(*params.scale)) if which in ("scale", "all") else 1.0
        want = float(rng.uniform(*params.overlap)) if which in ("overlap", "all") else float(rng.uniform(0.8, 0.98))
        # a shift that leaves about ``want`` of the crop overlapping (along the long axis mostly)
        frac = 1.0 - want
        ang = rng.uniform(0, 2 * math.pi)
        dx, dy = frac * W * math.cos(ang), frac * H * math.sin(ang) * 0.5
        cx, cy = ax + W / 2.0, ay + H / 2.0
        M = _similarity_about(cx, cy, rot, sc, dx, dy)          # base -> warped base
        T_a = np.array([[1, 0, ax], [0, 1, ay], [0, 0, 1.0]])
        T_b = np.array([[1, 0, -ax], [0, 1, -ay], [0, 0, 1.0]])
        Hab = T_b @ M @ T_a
        # B(x, y) = base(M^-1 (x + ax, y + ay))
        Minv = np.linalg.inv(T_b @ M)
        warped = cv2.warpAffine(base, Minv[:2], (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP * 0,
                                borderValue=0) if False else cv2.warpAffine(base, (T_b @ M)[:2], (W, H),
                                                                            flags=cv2.INTER_LINEAR, borderValue=0)
        wvalid = cv2.warpAffine(valid_u8, (T_b @ M)[:2], (W, H), flags=cv2.INTER_NEAREST, borderValue=0) > 0
        mask_a = base_mask[ay:ay + H, ax:ax + W].copy()
        mask_b = ~wvalid
        ov = overlap_of(Hab, mask_a, mask_b)
        if ov < 0.25:
            continue
        eff = {"rotation_deg": rot, "scale": sc, "shift_px": [dx, dy], "which": which}
        if which in ("brightness", "all"):
            eff["brightness"] = float(rng.uniform(*params.brightness))
        if which in ("gamma", "all"):
            eff["gamma"] = float(rng.uniform(*params.gamma))
        if which in ("speckle", "all"):
            eff["looks"] = float(rng.uniform(*params.looks))
        if which in ("blur", "all"):
            eff["blur"] = float(rng.uniform(*params.blur))
        img_a = base[ay:ay + H, ax:ax + W].copy()
        img_b = _photometric(warped, mask_b, rng, eff)
        out.append(Pair(f"{prefix}{len(out):02d}", img_a, img_b, mask_a, mask_b, Hab, f"real-{which}", ov,
                        {**eff, "crop_a": [ax, ay]}))
    return out


def _waterfall_like(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """A rendered pass as ``sonarkit sidescan waterfall`` would give it: across-track gain
    normalised (the grazing law and beam pattern divided out), on a log scale."""
    from ..sidescan.waterfall import normalise_gain

    return np.log1p(normalise_gain(img, mask) * 4.0)


def sim_pass_pairs(rng, params: PairParams = PairParams(), n: Optional[int] = None, prefix: str = "sim",
                   per_seabed: int = 4) -> list[Pair]:
    """Pairs of simulated passes over random seabeds (:mod:`sonarkit.sim.sidescan`)."""
    from .sidescan import PassParams, SeabedParams, make_seabed, overlap, pass_transform, render_pass

    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    W, H = params.crop
    n = params.n_sim if n is None else n
    px = 0.1
    swath = (W - 1) / 2 * px
    length = H * px
    out = []
    seabed = None
    while len(out) < n:
        if seabed is None or len(out) % per_seabed == 0:
            fr = rng.dirichlet([2.0, 2.0, 1.0])
            seabed = make_seabed(rng, SeabedParams(size_m=(110.0, 110.0), fractions=tuple(fr),
                                                   n_rocks=int(rng.integers(20, 90))))
        h0 = float(rng.uniform(0, 360))
        start = np.array([rng.uniform(35, 75), rng.uniform(35, 75)])
        pa = PassParams(start=tuple(start), heading_deg=h0, altitude_m=float(rng.uniform(5, 9)), length_m=length,
                        swath_m=swath, pixel_m=px, looks=float(rng.uniform(*params.sim_looks)))
        dh = float(rng.uniform(-20, 20))
        off = rng.uniform(-0.35, 0.35, 2) * np.array([length, swath])
        ha = math.radians(h0)
        u = np.array([math.cos(ha), math.sin(ha)])
        v = np.array([-math.sin(ha), math.cos(ha)])
        pb = PassParams(start=tuple(start + off[0] * u + off[1] * v), heading_deg=h0 + dh,
                        altitude_m=float(rng.uniform(5, 9)), length_m=length, swath_m=swath, pixel_m=px,
                        looks=float(rng.uniform(*params.sim_looks)))
        a, ma = render_pass(seabed, pa, rng)
        b, mb = render_pass(seabed, pb, rng)
        a, ma, b, mb = a[:, :W], ma[:, :W], b[:, :W], mb[:, :W]     # the document's 732 columns
        Hab = pass_transform(pa, pb)
        ov = overlap(Hab, ma, mb)
        if ov < 0.25:
            continue
        a, b = _waterfall_like(a, ma), _waterfall_like(b, mb)
        out.append(Pair(f"{prefix}{len(out):02d}", to_u8(a, ma), to_u8(b, mb), ma, mb, Hab, "sim-pass", ov,
                        {"heading_change_deg": dh, "offset_m": off.tolist(), "altitude_m": [pa.altitude_m, pb.altitude_m]}))
    return out


def special_pairs(rng, base: Optional[np.ndarray] = None, base_mask: Optional[np.ndarray] = None,
                  params: PairParams = PairParams()) -> list[Pair]:
    """The featureless pair (two passes over flat mud) and the self pair (document C's data set
    14: an image against itself; a crop of the real waterfall when given, else a simulated pass)."""
    from .sidescan import PassParams, SeabedParams, make_seabed, overlap, pass_transform, render_pass

    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    W, H = params.crop
    px = 0.1
    swath, length = (W - 1) / 2 * px, H * px
    flat = make_seabed(rng, SeabedParams(size_m=(90.0, 90.0)), featureless=True)
    pa = PassParams(start=(30.0, 30.0), heading_deg=30.0, length_m=length, swath_m=swath, pixel_m=px)
    pb = PassParams(start=(32.0, 31.0), heading_deg=38.0, length_m=length, swath_m=swath, pixel_m=px)
    a, ma = render_pass(flat, pa, rng)
    b, mb = render_pass(flat, pb, rng)
    a, ma, b, mb = a[:, :W], ma[:, :W], b[:, :W], mb[:, :W]
    Hf = pass_transform(pa, pb)
    out = [Pair("featureless", to_u8(a, ma), to_u8(b, mb), ma, mb, Hf, "featureless", overlap(Hf, ma, mb), {})]
    if base is not None and base.shape[0] >= H and base.shape[1] >= W:
        y0 = (base.shape[0] - H) // 2
        x0 = (base.shape[1] - W) // 2
        img = base[y0:y0 + H, x0:x0 + W].copy()
        m = base_mask[y0:y0 + H, x0:x0 + W].copy()
    else:
        sb = make_seabed(rng, SeabedParams(size_m=(90.0, 90.0)))
        f, m = render_pass(sb, pa, rng)
        f, m = f[:, :W], m[:, :W]
        img = to_u8(f, m)
    out.append(Pair("self", img, img.copy(), m, m.copy(), np.eye(3), "self", 1.0, {}))
    return out


def write_pairs(out: Path, pairs: list[Pair], progress: Optional[Callable[[int], None]] = None) -> list[Path]:
    """Write the pairs (see the module docstring); returns the JSON files written."""
    from ..io.image import write_image

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    index = []
    for p in pairs:
        names = {k: f"{p.name}_{k}.png" for k in ("a", "b", "a_mask", "b_mask")}
        for k, img in (("a", p.img_a), ("b", p.img_b), ("a_mask", p.mask_a.astype(np.uint8) * 255),
                       ("b_mask", p.mask_b.astype(np.uint8) * 255)):
            write_image(out / names[k], img)
        doc = {"format": PAIR_FORMAT, "name": p.name, "a": names["a"], "b": names["b"], "mask_a": names["a_mask"],
               "mask_b": names["b_mask"], "transform": np.asarray(p.transform).tolist(), "overlap": p.overlap,
               "kind": p.kind, "effects": p.effects,
               "convention": "transform maps homogeneous pixel (x = column, y = row, 1) of a to b"}
        f = out / f"{p.name}.json"
        f.write_text(json.dumps(doc, indent=1))
        files.append(f)
        index.append({"name": p.name, "kind": p.kind, "overlap": p.overlap, "json": f.name})
        if progress is not None:
            progress(1)
    (out / "pairs.json").write_text(json.dumps({"format": PAIR_FORMAT, "pairs": index}, indent=1))
    return files
