"""``sonarkit sidescan match A B``: keypoints of two side-scan images matched (document C).

A and B are image files (8- or 16-bit PNG or TIFF, also JPEG / BMP; colour is made grey) or
waterfalls written by ``sonarkit sidescan waterfall`` (its output folder or its
``waterfall.json``: the ``waterfall.png`` beside it, and its nadir mask when one is there).
Writes ``DIR/match.json`` (``method``, ``keypoints_a``, ``keypoints_b``, ``matches``, ``inliers``,
``transform`` -- the 3x3 mapping pixel ``(x = column, y = row)`` of A to B, or ``null`` --,
``time_ms`` and its breakdown) and ``DIR/matches.png``. No transform found: ``"transform": null``,
a warning, exit 0.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path
from typing import Optional

import typer

from .common import InputError, Staged, check_choice, check_out_dir, echo
from .sidescan import sidescan_app

#: the methods and models (kept here so that ``--help`` imports nothing heavy; a test checks
#: they equal :data:`sonarkit.sidescan.features.METHODS` and :data:`sonarkit.sidescan.match.MODELS`)
METHOD_CHOICES = ("surf", "harris", "fast", "brisk", "freak", "suha", "suhasu", "orb", "sift", "akaze")
MODEL_CHOICES = ("similarity", "affine", "homography")
DEFAULT_METHOD = "suhasu"
DEFAULT_RATIO = 0.9

#: names a waterfall folder's image and nadir mask may have (tolerant: the waterfall command's
#: layout is its own)
_WATERFALL_IMAGES = ("waterfall.png", "waterfall.tif", "waterfall.tiff")
_MASK_KEYS = ("nadir_mask_png", "nadir_mask", "mask_png", "mask")
_MASK_FILES = ("nadir_mask.png", "waterfall_mask.png", "mask.png", "nadir.png")


def _read_image(path: Path):
    from ..io.image import read_image

    return read_image(path)


def _mask_from(path: Path, shape, what: str):
    import numpy as np

    m = _read_image(path)
    if m.shape != tuple(shape):
        raise InputError(f"{path}: the {what} mask is {m.shape[1]} x {m.shape[0]} pixels, its image "
                         f"{shape[1]} x {shape[0]}")
    return np.asarray(m) > 0


def _waterfall_json(path: Path) -> Optional[Path]:
    """The ``waterfall.json`` that ``path`` is or holds, else ``None``."""
    if path.is_dir():
        j = path / "waterfall.json"
        if j.is_file():
            return j
        raise InputError(f"{path}: a folder without waterfall.json (give an image file or a "
                         f"`sonarkit sidescan waterfall` output folder)")
    if path.suffix.lower() == ".json":
        return path
    return None


def read_input(path: Path, mask_path: Optional[Path] = None, what: str = "A"):
    """``(image, no-data mask or None, description)`` of one input: an image file or a waterfall
    (folder or ``waterfall.json``); ``mask_path`` overrides the waterfall's own mask. An image
    without a mask takes ``NAME_mask.png`` beside it, else its 0-valued regions (the waterfall's
    no-data value) as no data."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    j = _waterfall_json(path)
    mask_file = Path(mask_path) if mask_path is not None else None
    if j is None:
        img = _read_image(path)
        desc = path.name
        if mask_file is None:
            # a mask beside the image (NAME_mask.png, as the pair set writes them)
            side = path.with_name(path.stem + "_mask" + path.suffix)
            if side.is_file() and side != path:
                mask_file = side
    else:
        try:
            doc = json.loads(j.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputError(f"{j}: not a readable waterfall.json ({exc.__class__.__name__})") from None
        if not isinstance(doc, dict):
            raise InputError(f"{j}: not a waterfall.json (no JSON object)")
        folder = j.parent
        named = [doc.get(k) for k in ("image", "png", "waterfall_png")]
        cands = [folder / n for n in named if isinstance(n, str)] + [folder / n for n in _WATERFALL_IMAGES]
        img_file = next((c for c in cands if c.is_file()), None)
        if img_file is None:
            raise InputError(f"{j}: no waterfall.png beside it")
        img = _read_image(img_file)
        desc = f"{img_file.parent.name}/{img_file.name}"
        if mask_file is None:
            keyed = [doc.get(k) for k in _MASK_KEYS] + [(doc.get("geometry") or {}).get(k)
                                                         for k in _MASK_KEYS if isinstance(doc.get("geometry"), dict)]
            mcands = [folder / n for n in keyed if isinstance(n, str)] + [folder / n for n in _MASK_FILES]
            mask_file = next((c for c in mcands if c.is_file()), None)
    mask = _mask_from(mask_file, img.shape, what) if mask_file is not None else None
    if mask is None:
        mask = _zero_mask(img)
        if mask is not None:
            return img, mask, desc + " (0-valued pixels as no data, as waterfall.png writes them)"
    return img, mask, desc + (" (with its no-data mask)" if mask is not None else "")


def _zero_mask(img):
    """Without a mask: the image's 0-valued pixels as no data when they form a real region (the
    nadir strip of a ``waterfall.png`` is 0), else None."""
    import cv2
    import numpy as np

    z = (np.asarray(img) == 0).astype(np.uint8)
    if z.mean() < 0.002:
        return None
    z = cv2.morphologyEx(z, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)) > 0     # not lone black speckles
    return z if z.mean() >= 0.002 else None


def _describe_transform(T, model: str) -> str:
    import numpy as np

    if T is None:
        return "no transform"
    a, b = T[0, 0], T[1, 0]
    if model == "similarity":
        return (f"rotation {math.degrees(math.atan2(b, a)):.2f} deg, scale {math.hypot(a, b):.3f}, "
                f"shift ({T[0, 2]:.1f}, {T[1, 2]:.1f}) px")
    sv = np.linalg.svd(T[:2, :2] / T[2, 2], compute_uv=False)
    return f"{model}, scales {sv.min():.3f}-{sv.max():.3f}, shift ({T[0, 2] / T[2, 2]:.1f}, {T[1, 2] / T[2, 2]:.1f}) px"


def _warm_up(method: str) -> None:
    """Load the method's libraries (mahotas, the compiled SURF kernel, OpenCV's objects) on a
    tiny image, so that ``time_ms`` measures the matching and not the imports."""
    import numpy as np

    from ..sidescan.features import detect_and_describe

    rng = np.random.default_rng(0)
    detect_and_describe((rng.random((96, 96)) * 255).astype(np.uint8), method)


def run_match(a: Path, b: Path, out: Path, method: str = DEFAULT_METHOD, model: str = "similarity",
              ratio: float = DEFAULT_RATIO, cross_check: bool = False, threshold: float = 3.0, prep: bool = True,
              max_keypoints: int = 1000, mask_a: Optional[Path] = None, mask_b: Optional[Path] = None,
              say=echo) -> dict:
    """Match ``a`` against ``b`` into ``out`` (staged): match.json and matches.png."""
    check_choice("--method", method, METHOD_CHOICES)
    check_choice("--model", model, MODEL_CHOICES)
    if not (0.0 < ratio <= 1.0):
        raise InputError(f"--ratio must lie in (0, 1], not {ratio}")
    if not (threshold > 0 and math.isfinite(threshold)):
        raise InputError(f"--threshold must be a positive number of pixels, not {threshold}")
    if max_keypoints < 1:
        raise InputError(f"--max-keypoints must be at least 1, not {max_keypoints}")
    if cross_check and ratio != DEFAULT_RATIO:
        warnings.warn(f"--ratio {ratio:g}: not used with --cross-check (mutual nearest neighbours instead of the "
                      "ratio test)")
    check_out_dir(out)
    img_a, ma, da = read_input(a, mask_a, "A")
    img_b, mb, db = read_input(b, mask_b, "B")

    from ..msis.report import write_json
    from ..sidescan.features import FeatureParams
    from ..sidescan.match import MatchParams, match_images, plot_matches
    from ..sidescan.prep import NO_PREP, PrepParams

    _warm_up(method)
    params = MatchParams(strategy="cross" if cross_check else "ratio", ratio=ratio, model=model, threshold_px=threshold)
    pp = PrepParams() if prep else NO_PREP
    t0 = time.perf_counter()
    try:
        res = match_images(img_a, img_b, method, params, mask_a=ma, mask_b=mb, prep=pp,
                           features=FeatureParams(max_keypoints=max_keypoints))
    except ValueError as exc:                  # e.g. a too small image
        raise InputError(f"{a} vs {b}: {exc}") from None
    doc = {"a": str(a), "b": str(b), **res.to_dict(),
           "settings": {"strategy": params.strategy, "ratio": params.ratio if params.strategy == "ratio" else None,
                        "threshold_px": params.threshold_px, "prep": bool(prep), "max_keypoints": int(max_keypoints),
                        "mask_a": ma is not None, "mask_b": mb is not None}}
    with Staged(out, replace=()) as stage:
        write_json(stage / "match.json", doc)
        plot_matches(stage / "matches.png", img_a, img_b, res)
    if res.transform is None:
        warnings.warn(f"{a} vs {b}: no transform found ({res.message}); match.json has \"transform\": null")
    say(f"{da} vs {db}: {method}, {res.keypoints_a} / {res.keypoints_b} keypoints, {res.n_matches} matches, "
        f"{res.n_inliers} inliers, {_describe_transform(res.transform, model)} in {res.time_ms:.0f} ms "
        f"({1000 * (time.perf_counter() - t0):.0f} ms with preparation and plot) -> {Path(out)}/match.json, matches.png")
    return doc


@sidescan_app.command("match")
def sidescan_match(
    a: Path = typer.Argument(..., help="image A: a PNG / TIFF waterfall, or a `sidescan waterfall` folder or waterfall.json"),
    b: Path = typer.Argument(..., help="image B, as A"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    method: str = typer.Option(DEFAULT_METHOD, "--method", help="detector/descriptor: " + ", ".join(METHOD_CHOICES)),
    model: str = typer.Option("similarity", "--model", help="transform of the geometric check: similarity, affine or homography"),
    ratio: float = typer.Option(DEFAULT_RATIO, "--ratio",
                                help="the ratio test: nearest < RATIO x second nearest (Lowe: 0.8)"),
    cross_check: bool = typer.Option(False, "--cross-check", help="mutual nearest neighbours instead of the ratio test"),
    threshold: float = typer.Option(3.0, "--threshold", help="MSAC inlier threshold, pixels"),
    no_prep: bool = typer.Option(False, "--no-prep", help="skip document C's preparation (resize, Wiener, stretch, morphology)"),
    max_keypoints: int = typer.Option(1000, "--max-keypoints", help="keypoints kept per image (document C: up to about 1000)"),
    mask_a: Optional[Path] = typer.Option(None, "--mask-a", help="no-data mask of A (PNG, non-zero = no data)"),
    mask_b: Optional[Path] = typer.Option(None, "--mask-b", help="no-data mask of B"),
):
    """Keypoints of A and B matched and verified (MSAC): match.json with the transform of A to B, and matches.png."""
    run_match(a, b, out, method=method, model=model, ratio=ratio, cross_check=cross_check, threshold=threshold,
              prep=not no_prep, max_keypoints=max_keypoints, mask_a=mask_a, mask_b=mask_b)
