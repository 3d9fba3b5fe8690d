"""``sonarkit fls train | classify | evaluate``: document E's acoustic image models on forward-looking
sonar frames (Oculus captures, polar / fan images with sidecars, ROS bags, our .npz)."""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import List, Optional

import typer

from .common import InputError, Staged, check_choice, check_out_dir, check_out_file, echo, progress_bar

fls_app = typer.Typer(no_args_is_help=True,
                      help="Forward-looking sonar (document E): background, interference, ground and obstacles.")


def _frames_of(inputs: List[Path], topic: Optional[str] = None, sidecar: Optional[Path] = None):
    """Every frame of every input (files or folders), lazily, with one-line errors. ``topic``: a ROS
    bag's topic; ``sidecar``: the geometry of every picture (and ROS bag Image topic) read."""
    from ..io.fls import read_frames

    opts = {}
    if topic is not None:
        from ..io.fls import detect

        def kind(p):
            try:
                return detect(Path(p))
            except InputError:
                return None                    # read_frames says what is wrong with it, below
        if all(kind(p) in ("npz", "oculus", "image") for p in inputs):
            warnings.warn(f"--topic {topic}: no input is a ROS bag; it changes nothing")
        opts["topic"] = topic
    if sidecar is not None:
        from ..io.fls_image import load_sidecar

        load_sidecar(sidecar)            # checked once: a bad sidecar is its own error, not every file's
        opts["sidecar"] = Path(sidecar)
    for p in inputs:
        p = Path(p)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        yield from read_frames(p, **opts)


def _labels_of(path: Path):
    """The ``labels`` extra of a sonarkit-fls .npz (None when it holds none or is no such file)."""
    from ..io.fls_npz import is_fls_npz, read_fls_npz_extras

    if path.is_file() and is_fls_npz(path):
        return read_fls_npz_extras(path).get("labels")
    return None


def run_train(inputs: List[Path], out: Path, say=echo) -> dict:
    """Train a model: annotated frames (a .npz with labels, e.g. ``sonarkit sim fls``) give every
    model; frames without labels give the background only (they must be object-free)."""
    from ..fls.background import fit_background
    from ..fls.model import FLSModel, save_model
    from ..fls.train import train_model

    if not inputs:
        raise InputError("give at least one frames file or folder")
    check_out_file(out)                 # before the training: a bad --out fails at once
    from ..io.fls import detect, frame_files

    frames, labels, unlabelled = [], [], []
    files = []                           # (file, its folder when it came from one)
    for p in inputs:
        p = Path(p)
        # a folder of frame files (e.g. `sonarkit sim fls`'s output) is its files, each with its own
        # labels; a ROS bag folder is one recording; an empty folder: read_frames' error
        if detect(p) == "folder" and frame_files(p):
            files += [(f, p) for f in frame_files(p)]
        else:
            files.append((p, None))
    seen, once = set(), []
    for p, folder in files:                 # a file given twice (or in a folder given too) trains once
        key = Path(p).resolve()
        if key in seen:
            warnings.warn(f"{p}: given more than once; read once")
            continue
        seen.add(key)
        once.append((p, folder))
    files = once
    skipped = {}
    for p, folder in files:
        try:
            fr = list(_frames_of([p]))
        except InputError as exc:
            if folder is None:
                raise
            skipped.setdefault(folder, []).append(str(exc))   # as classify does: the others are read
            continue
        lab = _labels_of(p)
        if lab is not None and len(lab) == len(fr):
            frames += fr
            labels += list(lab)
        else:
            unlabelled += fr
    n_files = Counter(folder for _, folder in files if folder is not None)
    for folder, errs in skipped.items():
        if len(errs) == n_files[folder]:           # as classify: a folder of nothing readable is an error
            raise InputError(f"{folder}: no readable frame file ({len(errs)} tried; the first: {errs[0]})")
    for folder, errs in skipped.items():
        warnings.warn(f"{folder}: {len(errs)} of {n_files[folder]} frame files skipped, unreadable (the first: "
                      f"{errs[0]})")
    if not frames and not unlabelled:
        raise InputError(f"{inputs[0]}: no frames")
    out = Path(out)
    if out.exists() and out.is_dir():
        raise InputError(f"{out}: is a folder; give the model's file name (e.g. model.json)")
    if _overwrites_input(out, [p for p, _ in files]):
        raise InputError(f"{out}: is one of the inputs or part of one (a bag's files, a sidecar); the model "
                         "would overwrite it (give --out another name)")
    t0 = time.perf_counter()
    if frames:
        shapes = {f.polar.shape for f in frames}
        if len(shapes) > 1:
            raise InputError(f"{inputs[0]}: annotated frames of several shapes {sorted(shapes)}; train one shape at a time")
        with progress_bar() as bar:
            task = bar.add_task("training", total=3 * len(frames))
            try:
                model = train_model(frames, labels, progress=lambda i, n: bar.update(task, completed=i))
            except ValueError as exc:            # what the annotations do not allow (no background pixel, ...)
                raise InputError(f"{inputs[0]}: cannot train on these frames: {exc}") from None
        if unlabelled:
            say(f"sonarkit: note: {len(unlabelled)} frames without labels left out (the annotated ones train every model)")
    else:
        shapes = {f.polar.shape for f in unlabelled}
        if len(shapes) > 1:
            raise InputError(f"{inputs[0]}: frames of several shapes {sorted(shapes)}; train one shape at a time")
        bg = fit_background(unlabelled)
        model = FLSModel(background=bg, trained_on={"n_frames": len(unlabelled), "background_only": True})
        warnings.warn(f"{inputs[0]}: no annotated frames: the model holds the background only (frames taken as "
                      "object-free); classify uses the shipped interference and ground templates")
    save_model(model, out)
    det = ", ".join(f"{k}: {v['score']}" for k, v in model.detectors.items()) or "none"
    say(f"{len(frames) or len(unlabelled)} frames -> {out} in {time.perf_counter() - t0:.1f} s (detectors: {det})")
    return model.to_dict()


def _label_rgb(labels):
    import numpy as np

    from ..core.fls import LABEL_COLOURS

    lut = np.zeros((256, 3), np.uint8)
    for k, c in LABEL_COLOURS.items():
        lut[k] = c
    return lut[labels]


def _save_frame_png(path: Path, frame, labels) -> None:
    """The frame and its classes (``labels``, a polar label image; document E, Fig. 31 colours)
    side by side, fan view when the frame has metric geometry, polar otherwise."""
    import numpy as np

    from ..core.fls import LABELS, fan_to_cartesian
    from ..io.image import write_image

    if frame.units == "m":
        img = fan_to_cartesian(frame).image
        lab = fan_to_cartesian(frame, labels, interpolation="nearest").image.astype(np.uint8)
        lab[img == 0] = LABELS["none"]
    else:
        img, lab = frame.polar, labels
    lo, hi = np.percentile(img[img > 0], [1, 99.5]) if (img > 0).any() else (0.0, 1.0)
    g = np.clip((img - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    left = np.repeat(g[:, :, None], 3, axis=2)
    sep = np.full((left.shape[0], 4, 3), 255, np.uint8)
    rgb = np.concatenate([left, sep, _label_rgb(lab)], axis=1)
    write_image(path, rgb[:, :, ::-1])


def _overwrites_input(out: Path, inputs: list) -> bool:
    """Whether writing ``out`` would replace something reading ``inputs`` reads: an input file, an
    existing file inside an input folder (a ROS 2 bag's, a simulated set's) or in the folder of a
    bag's storage file (its metadata), or an input picture's sidecar (``FRAME.png.json``, the
    folder's ``geometry.json``; refused even before it exists: the next read would take the model
    for the picture's geometry)."""
    o = out.resolve()
    for p in inputs:
        p = Path(p).resolve()
        if p.is_dir():
            if out.exists() and p in o.parents:
                return True
            continue
        if o == p or o in (p.with_name(p.name + ".json"), p.parent / "geometry.json"):
            return True
        if out.exists() and p.suffix.lower() in (".db3", ".mcap") and o.parent == p.parent:
            return True
    return False


def _source_names(paths: list) -> dict:
    """Each input file's name for ``frames.json``'s ``source``: its file name, or, when files of
    the same name come from different folders, the shortest end of its path that no other one
    shares (``a/frames.npz``, ``b/frames.npz``)."""
    uniq = list(dict.fromkeys(paths))                      # (resolved paths: one file, one name)
    parts = {p: Path(p).parts for p in uniq}
    by_name = {}
    for p in uniq:
        by_name.setdefault(parts[p][-1], []).append(p)
    out = {}
    for name, same in by_name.items():
        for p in same:
            k = 1
            while k < len(parts[p]) and any(parts[q][-k:] == parts[p][-k:] for q in same if q != p):
                k += 1
            out[p] = Path(*parts[p][-k:]).as_posix()
    return out


def _out_among_inputs(out: Path, inputs: list) -> Optional[str]:
    """Why ``out`` may not take ``fls classify``'s label PNGs (None: it may): it is an input
    folder or lies inside one (a folder of pictures, a ROS 2 bag's, a simulated set's), or it is
    the folder holding an input file (a picture beside which the PNGs would be read as frames)."""
    o = Path(out).resolve()
    for p in inputs:
        q = Path(p).resolve()
        if q.is_dir():
            if o == q:
                return "is also an input folder"
            if q in o.parents:
                return f"lies inside the input folder {p}"
        elif o == q.parent:
            return f"is the folder holding the input {p}"
    return None


def _off_picture(box: dict, frame) -> bool:
    """Whether an annotated box lies wholly outside its frame's input picture (unknown size: no)."""
    rows, cols = (tuple(frame.geometry.shape) + (0, 0))[:2] if frame.geometry is not None else (0, 0)
    if not (rows > 0 and cols > 0):
        return False
    x, y, w, h = (float(box[k]) for k in ("x", "y", "w", "h"))
    return x >= cols or y >= rows or x + w <= 0 or y + h <= 0


def _score_boxes(frame, result, boxes: list) -> dict:
    """Which annotated boxes the frame's obstacles hit (an obstacle's pixels, in the input picture,
    inside a box) and how many obstacles fall outside every box."""
    import numpy as np

    hit = [False] * len(boxes)
    outside = 0
    for k, o in enumerate(result.obstacles):
        rr, cc = np.nonzero(result.obstacle_labels == k + 1)
        col, row = frame.to_input_px(rr, cc)
        col, row = np.asarray(col), np.asarray(row)
        inside_any = False
        for j, b in enumerate(boxes):
            x, y, w, h = (float(b[key]) for key in ("x", "y", "w", "h"))
            if np.any((col >= x) & (col < x + w) & (row >= y) & (row < y + h)):
                hit[j] = True
                inside_any = True
        outside += not inside_any
    return {"boxes": [{"name": b.get("name", str(j)), "hit": hit[j]} for j, b in enumerate(boxes)],
            "found": int(sum(hit)), "n_boxes": len(boxes), "obstacles_outside": int(outside)}


def run_classify(inputs: List[Path], out: Path, model_path: Optional[Path] = None, boxes: Optional[Path] = None,
                 images: bool = True, say=echo, obstacles: str = "evidence", whole_objects: bool = False,
                 modem_mask: str = "pattern", topic: Optional[str] = None, sidecar: Optional[Path] = None) -> dict:
    """Classify every frame of ``inputs``; ``out/frames.json`` and a label PNG per frame.
    ``obstacles``: the obstacle detector (``ObstacleParams.detector``: old | evidence);
    ``whole_objects``: kept for old command lines: the evidence detector now measures every
    obstacle at both scales (``ObstacleParams.detect_coarse``), which is what the flag's growth
    (``grow_coarse``) did, so it changes nothing and says so; ``modem_mask``: pattern (the
    modem's periodic pattern taken out, ``ClassifyParams.modem_destripe``) | document (its pixels
    between the background's 3 sigma and the modem level); ``topic``, ``sidecar``: see
    :func:`_frames_of`."""
    import dataclasses

    from ..fls.model import default_model, load_model
    from ..fls.obstacles import ObstacleParams
    from ..fls.pipeline import ClassifyParams, background_params_for, classify_frame, frame_background, model_applies

    check_choice("--obstacles", obstacles, ["old", "evidence"])
    check_choice("--modem-mask", modem_mask, ["pattern", "document"])
    if whole_objects:
        warnings.warn("--whole-objects: the evidence detector measures every obstacle at both scales by default "
                      "since 2026-12-24 (wide objects whole); the flag changes nothing")
    cparams = dataclasses.replace(ClassifyParams(), obstacles=ObstacleParams(detector=obstacles),
                                  modem_destripe=modem_mask == "pattern")

    if not inputs:
        raise InputError("give at least one recording, image or folder")
    check_out_dir(out)                  # before any input is read: a bad --out fails at once
    clash = _out_among_inputs(out, inputs)
    if clash is not None:
        raise InputError(f"{out}: {clash}; its label PNGs would be read as frames by the next run there: give "
                         "--out another folder")
    model = load_model(model_path) if model_path is not None else default_model()
    box_frames = None
    if boxes is not None:
        from ..io.boxes import read_boxes

        box_frames = read_boxes(boxes)         # our JSON or a folder of XML annotations
    frames = list(_frames_of(inputs, topic=topic, sidecar=sidecar))
    if not frames:
        raise InputError(f"{inputs[0]}: no frames")
    tiny = [f for f in frames if min(f.polar.shape) < 2]
    if tiny:                        # a damaged message's 1-beam or 1-range ping: no image to classify
        frames = [f for f in frames if min(f.polar.shape) >= 2]
        warnings.warn(f"{tiny[0].source}: {len(tiny)} frame(s) of fewer than 2 beams or 2 ranges left out "
                      f"(the first {tiny[0].polar.shape[0]} x {tiny[0].polar.shape[1]})")
        if not frames:
            raise InputError(f"{tiny[0].source}: no frame of at least 2 beams and 2 ranges")
    # without a model background, or for frames of another sonar than the model's (its background
    # is that sonar's): one per recording and geometry, from its own frames (robust)
    applies = [bool(model_applies(model, f, cparams)) for f in frames]
    # a recording is its file: two of the same name in different folders are two recordings,
    # named in frames.json by as much of their paths as tells them apart
    paths = [str(Path(f.extra.get("path", f.source)).resolve()) for f in frames]
    names = _source_names(paths)
    bgs = {}
    groups = {}
    for f, path, ok in zip(frames, paths, applies):
        if model.background is None or not ok:
            groups.setdefault((path, f.polar.shape), []).append(f)
    for key, fs in groups.items():
        step = max(1, len(fs) // 20)
        bp = background_params_for(model, fs[0], cparams)
        try:
            bgs[key] = frame_background(fs[::step], bp)
        except ValueError:
            try:                                    # the sampled frames were blank: all of them
                bgs[key] = frame_background(fs, bp)
            except ValueError:
                raise InputError(f"{names[key[0]]}: no echo in any frame (every pixel 0 or invalid): "
                                 "nothing to classify") from None
    # the learned templates and detectors belong to the sonar they were learned on: say so, once a
    # recording and geometry, when a frame is outside it (only the background and obstacles run)
    outside = {}
    trained = model.trained_on or {}
    for f, path, ok in zip(frames, paths, applies):
        if not ok and f.units == "m":            # a pixel-unit frame has had its own warning
            g = outside.setdefault((round(math.degrees(f.fov)), round(f.range_max, 2), f.units), [])
            if path not in g:
                g.append(path)               # (the path as given: as the readers' own warnings name it)
    for (fov, rmax, units), sources in outside.items():
        more = f" and {len(sources) - 1} other input(s)" if len(sources) > 1 else ""
        warnings.warn(f"{sources[0]}{more}: frames of {fov} degrees to {rmax:g} {units} are outside the model's sonar "
                      f"({trained.get('fov_deg', float('nan')):.0f} degrees to {trained.get('range_max_m', float('nan')):g} "
                      f"m): interference and ground are not modelled, only the background (from the recording's own "
                      f"frames) and obstacles; train a model on frames of this sonar (sonarkit fls train)")
    rows = []
    t_all = []
    box_rows = []
    off_picture = []                # (frame, box) wholly outside its picture: a wrong file or size
    with Staged(out, replace=("frame_*.png",)) as stage, progress_bar() as bar:
        task = bar.add_task("classifying", total=len(frames))
        for n, f in enumerate(frames):
            t0 = time.perf_counter()
            res = classify_frame(f, model, cparams, background=bgs.get((paths[n], f.polar.shape)))
            t_all.append(time.perf_counter() - t0)
            row = {"index": int(f.index), "source": names[paths[n]], "modem": bool(res.modem), "pulse": bool(res.pulse),
                   "ground_fit_score": None if math.isnan(res.ground_fit_score) else round(res.ground_fit_score, 1),
                   "ground_class": res.ground_class, "ground": res.ground,
                   "obstacles": [{"range_m": round(o["range_m"], 3), "bearing_deg": round(o["bearing_deg"], 2),
                                  "area_m2": round(o["area_m2"], 4), "size_m": round(o["size_m"], 3),
                                  "height_m": None if math.isnan(o["height_m"]) else round(o["height_m"], 3)}
                                 for o in res.obstacles],
                   "obstacles_px": [o["px"] for o in res.obstacles], "units": f.units,
                   "model_applies": applies[n],
                   "ms": round(1000 * t_all[-1], 2)}
            if box_frames is not None:
                bx = box_frames.get(f.source)
                if bx is not None:
                    row["boxes"] = _score_boxes(f, res, bx)
                    box_rows.append(row["boxes"])
                    off_picture += [(f.source, j) for j, b in enumerate(bx) if _off_picture(b, f)]
            rows.append(row)
            if images:
                stem = Path(f.source).stem.replace(".", "_") or "frame"
                _save_frame_png(stage / f"frame_{n:04d}_{stem}_{f.index:04d}.png", f, res.labels)
            bar.update(task, completed=n + 1)
        doc = {"frames": rows, "model": str(model_path) if model_path else "shipped",
               "background": "model" if model.background is not None else "estimated from the input frames"}
        if off_picture:
            warnings.warn(f"{boxes}: {len(off_picture)} box(es) lie wholly outside their picture and count as "
                          f"missed (the first: box {off_picture[0][1]} of {off_picture[0][0]})")
        if box_frames is not None and not box_rows:
            warnings.warn(f"{boxes}: none of its {len(box_frames)} frame name(s) is an input frame's "
                          f"(the first input: {rows[0]['source'] if rows else inputs[0]}); no box was scored")
        if box_rows:
            by_class = {}
            for b in (b for r in box_rows for b in r["boxes"]):
                c = by_class.setdefault(b["name"], {"boxes": 0, "found": 0})
                c["boxes"] += 1
                c["found"] += bool(b["hit"])
            doc["boxes_summary"] = {"frames": len(box_rows), "boxes": sum(b["n_boxes"] for b in box_rows),
                                    "found": sum(b["found"] for b in box_rows),
                                    "obstacles_outside_per_frame": sum(b["obstacles_outside"] for b in box_rows) / len(box_rows),
                                    "by_class": dict(sorted(by_class.items()))}
        from ..core.jsonsafe import jsonable

        (stage / "frames.json").write_text(json.dumps(jsonable(doc), indent=1, allow_nan=False))
    import numpy as np

    n_obs = sum(len(r["obstacles"]) for r in rows)
    extra = ""
    if box_rows:
        s = doc["boxes_summary"]
        extra = f"; boxes found {s['found']}/{s['boxes']}, {s['obstacles_outside_per_frame']:.2f} obstacles outside a box a frame"
    say(f"{len(rows)} frames -> {Path(out)}/frames.json{' (+ label PNGs)' if images else ''}: "
        f"{sum(r['modem'] for r in rows)} modem, "
        f"{sum(r['pulse'] for r in rows)} pulse, {n_obs} obstacles; median {1000 * float(np.median(t_all)):.1f} ms a frame"
        + extra)
    return doc


def run_evaluate(data: Path, out: Path, model_path: Optional[Path] = None, say=echo) -> dict:
    """Classify a simulated set and score it against its truth (``summary.json``, ROC plots, table)."""
    from ..eval.fls import evaluate_set, load_sim_set, outside_model_note, write_outputs
    from ..fls.model import default_model, load_model

    if Path(out).exists() and Path(data).is_dir() and any(
            (Path(data) / sub).is_dir() and os.path.samefile(out, Path(data) / sub) for sub in (".", "background")):
        raise InputError(f"{out}: is a frames folder of the simulated set; its ROC plots would be read as frames "
                         "by `fls classify` of it: give --out another folder")
    ss = load_sim_set(data)
    model = load_model(model_path) if model_path is not None else default_model()
    with Staged(out, replace=("roc_*.png",)) as stage:            # a bad --out fails before the work
        with progress_bar() as bar:
            task = bar.add_task("evaluating", total=len(ss.frames))
            res = evaluate_set(ss, model, progress=lambda i, n: bar.update(task, completed=i))
        write_outputs(res, stage)
    s = res["summary"]
    n_out = s["details"].get("frames_outside_model", 0)
    if n_out:
        warnings.warn(f"{data}: {outside_model_note(n_out, s['n_frames'])}")


    def v(x):                                     # a share of no frames: "-"
        return "-" if x is None or not math.isfinite(x) else f"{x:.3f}"
    say(f"{s['n_frames']} frames: modem {v(s['modem']['detection'])} at {v(s['modem']['false_positive'])} FP, "
        f"pulse {v(s['pulse']['detection'])} at {v(s['pulse']['false_positive'])} FP, background "
        f"{v(s['background_explained'])}, ground good/excellent {v(s['ground_good_or_excellent'])} "
        f"({s['details'].get('ground_outline', 'labels')} outline), obstacles "
        f"recall {v(s['obstacle_recall'])} precision {v(s['obstacle_precision'])} -> {Path(out)}/summary.json, summary.md")
    return s


@fls_app.command("train")
def fls_train(
    frames: List[Path] = typer.Argument(..., help="annotated frames (.npz with labels, e.g. `sonarkit sim fls`), "
                                                  "or object-free frames for a background-only model"),
    out: Path = typer.Option(..., "--out", help="the model JSON to write"),
):
    """Background statistics, interference and ground templates, and detector thresholds (ROC) from annotated frames."""
    run_train(frames, out)


@fls_app.command("classify")
def fls_classify(
    inputs: List[Path] = typer.Argument(..., help="recordings (Oculus, .npz, ROS bag), image files or folders"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    model: Optional[Path] = typer.Option(None, "--model", help="a model from `sonarkit fls train` (default: the "
                                                                "shipped templates, background from the input)"),
    boxes: Optional[Path] = typer.Option(None, "--boxes", help="annotated boxes: a JSON file ({\"frames\": {NAME: "
                                                                "[{x,y,w,h}]}}) or a folder of XML annotations "
                                                                "(Pascal VOC, or x y w h as the marine-debris "
                                                                "data sets): which boxes our obstacles hit"),
    images: bool = typer.Option(True, "--images/--no-images", help="write a label PNG per frame"),
    obstacles: str = typer.Option("evidence", "--obstacles", help="obstacle detector: evidence (default: "
                                                                  "clusters by peak or shadow, fewer false obstacles) | "
                                                                  "old (cells over a local level, ~4 ms faster)"),
    whole_objects: bool = typer.Option(False, "--whole-objects", help="changes nothing: wide objects are found "
                                                                      "whole at two scales by default (kept for old "
                                                                      "command lines)"),
    modem_mask: str = typer.Option("pattern", "--modem-mask", help="in a modem frame: pattern (default: the "
                                                                   "modem's periodic pattern taken out, so that "
                                                                   "obstacles under it are seen; ~8 ms) | document "
                                                                   "(its pixels between the background's 3 sigma "
                                                                   "and the modem level, hiding what lies under)"),
    topic: Optional[str] = typer.Option(None, "--topic", help="the ROS bag topic to read (when a bag holds several)"),
    sidecar: Optional[Path] = typer.Option(None, "--sidecar", help="geometry JSON for every picture and ROS bag "
                                                                   "Image topic read (default: FRAME.png.json, "
                                                                   "BAG.json or the folder's geometry.json)"),
):
    """Per frame: background, modem, pulse, ground and obstacles; frames.json and a label PNG (document E's Fig. 31 colours)."""
    run_classify(inputs, out, model_path=model, boxes=boxes, images=images, obstacles=obstacles,
                 whole_objects=whole_objects, modem_mask=modem_mask, topic=topic, sidecar=sidecar)


@fls_app.command("evaluate")
def fls_evaluate(
    data: Path = typer.Argument(..., help="a `sonarkit sim fls` folder (frames.npz + truth.json)"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    model: Optional[Path] = typer.Option(None, "--model", help="a model from `sonarkit fls train` (default: shipped)"),
):
    """Against the simulated truth: modem / pulse detection and ROC, background explained, ground fit classes, obstacles."""
    run_evaluate(data, out, model_path=model)
