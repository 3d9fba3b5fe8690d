"""``sonarkit demo``: the simulator and the MSIS chain (and the real samples when present) in a
small report of PNGs and JSON."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer

from .common import InputError, Staged, echo, plot_name, progress_bar

#: the real samples the demo runs, under the data folder's ``real/``
SAMPLES = [("seanet", ("tritech", "90degree_scan_target_moving_in.V4LOG")),
           ("ping360", ("ping360", "sector-201-251grad.ping360.bin"))]


def default_data_dirs() -> list[Path]:
    """Where the demo looks for the shared data folder when ``--data`` is not given: beside the
    current folder (``./../shared/data``), then beside the source tree this package runs from
    (a clone's ``../shared/data``)."""
    here = Path(__file__).resolve()
    cands = [Path.cwd() / ".." / "shared" / "data"]
    if len(here.parents) > 4:
        cands.append(here.parents[4] / "shared" / "data")     # src/sonarkit/cli/demo.py -> clone/..
    out = []
    for c in cands:
        c = c.resolve()
        if c not in out:
            out.append(c)
    return out


def find_data(data: Optional[Path]) -> tuple[Optional[Path], list[Path]]:
    """The data folder to use (``None``: none found) and the folders tried."""
    if data is not None:
        if not Path(data).is_dir():
            raise InputError(f"{data}: no such folder of real samples (--data)")
        return Path(data), [Path(data)]
    tried = default_data_dirs()
    for c in tried:
        if c.is_dir():
            return c, tried
    return None, tried


def run_demo(out: Path, data: Optional[Path] = None, seed: int = 0, progress: Callable = progress_bar,
             say: Callable = echo) -> dict:
    """Simulated recording -> corners with and without motion compensation, and the real samples.
    Writes ``out/summary.json``, ``out/sim/`` (recording, truth, a PNG per scan) and one folder per
    real sample (``msis corners`` output). Returns the summary."""
    import numpy as np

    from ..eval.msis import ideal_echo, match_corners, truth_corners_for_scan
    from ..io.base import read_beams, write_beams
    from ..msis.pipeline import MsisParams, process_scan
    from ..msis.report import plot_scan, write_json
    from ..msis.scans import assemble_scans
    from ..sim import msis as sim
    from .msis import run_corners

    data_dir, tried = find_data(data)
    summary: dict = {"simulated": [], "real": {}, "data": str(data_dir) if data_dir else None}
    rows = []
    with Staged(out, replace=()) as stage:
        env, params, start = sim.random_scenario(seed, drift=True)
        rec = sim.simulate_scans(env, params, 2, np.random.default_rng(seed), start_pose=start)
        sim_dir = stage / "sim"
        sim_dir.mkdir()
        write_beams(sim_dir / "sim.npz", rec.beams, format="npz")
        sim.write_truth(sim_dir / "truth.json", rec.truth)
        for scan in assemble_scans(read_beams(sim_dir / "sim.npz")):
            k = scan.metadata["index"]
            # which corners are detectable (both walls echo above 22 dB without noise)
            truth = truth_corners_for_scan(rec.truth, k, frame="middle",
                                           ideal=ideal_echo(env, params, start, scan_index=k))
            for comp in (True, False):
                f = process_scan(scan, MsisParams(compensate=comp), None)
                m = match_corners(f.corners, truth)
                rows.append({"scan": f.index, "compensated": comp, "true": m["n_true"], "found": m["n_hit"],
                             "false": m["n_false"]})
                if comp:
                    plot_scan(sim_dir / plot_name(f.index), scan, f, title=f"simulated scan {f.index} (compensated)",
                              truth_xy=np.array([[c["x"], c["y"]] for c in truth if c["eligible"]])
                              if truth else None)
        summary["simulated"] = rows
        summary["segmentation"] = _segmentation_demo(stage / "segment", seed)
        real = None
        if data_dir is not None:
            real = data_dir / "real" if (data_dir / "real").is_dir() else data_dir
        for fmt, parts in SAMPLES:
            path = real.joinpath(*parts) if real is not None else None
            if path is None or not path.exists():
                where = path if path is not None else " or ".join(str(t) for t in tried)
                summary["real"][fmt] = f"absent (looked for {where})"
                continue
            # the run writes into the staging folder; its message names where the files will be
            d = run_corners(input=path, out=stage / fmt, format=fmt, plots=4, progress=progress,
                            say=lambda m, _s=str(stage), _o=str(out): say(m.replace(_s, _o)))
            summary["real"][fmt] = {"scans": len(d["scans"]), "corners": sum(len(s["corners"]) for s in d["scans"]),
                                    "walls": sum(len(s["walls"]) for s in d["scans"])}
        summary["sidescan"] = _sidescan_demo(stage / "sidescan", real, seed, say, str(stage), str(out))
        summary["echo"] = _echo_demo(stage / "echo", real, seed, say, str(stage), str(out))
        summary["fls"] = _fls_demo(stage / "fls", real, seed, say, str(stage), str(out))
        write_json(stage / "summary.json", summary)
    say("simulated scans (true corners found / false corners):")
    for r in rows:
        say(f"  scan {r['scan']} {'compensated  ' if r['compensated'] else 'uncompensated'}: "
            f"{r['found']}/{r['true']} found, {r['false']} false")
    say("document B's tank campaign (a few scans; `sonarkit segment evaluate` runs the whole grid):")
    for name, v in summary["segmentation"].items():
        say(f"  {name}: {v['correct']}/{v['visible']} corners, {v['false']} false, {v['uncertain']} on the walls")
    for fmt, v in summary["real"].items():
        say(f"  real {fmt}: {v}")
    ss = summary["sidescan"]
    say(f"side-scan (document C): a simulated pair of passes matched by {ss['method']}: corner error "
        f"{ss['corner_err_px']} px ({'recovered' if ss['recovered'] else 'not recovered'})"
        + (f"; the real XTF's waterfall {ss['waterfall']}" if ss.get("waterfall") else ""))
    ec = summary["echo"]
    say(f"single-beam (document D): simulated transect median depth error {ec['sim_median_err_m']:.3f} m"
        + (f"; Humminbird sample: {ec['humminbird']}" if ec.get("humminbird") else ""))
    fl = summary["fls"]
    say(f"forward-looking sonar (document E): {fl['sim']}" + (f"; real samples: {fl['real']}" if fl.get("real") else ""))
    say(f"report -> {out}/summary.json and PNGs")
    return summary


def _segmentation_demo(folder: Path, seed: int) -> dict:
    """Four scans of document B's campaign (smooth walls, gain 0.5) through our fused detector and
    the thesis's best-detecting combination; a PNG of each method on the first scan."""
    from ..core.model import PolarImage
    from ..segment.classify import classify
    from ..segment.methods import is_full_turn, method_runner
    from ..segment.report import plot_truth
    from ..segment.truth import corner_masks
    from ..sim.campaign import campaign_plan, render_campaign_scan

    import math

    folder.mkdir()
    plan = [it for it in campaign_plan(["smooth"]) if it["gain"] == 0.5 and it["position"] in (2, 5)]
    out: dict = {}
    for name in ("fused (ours)", "Th60 .* Gy .* Ly"):
        run, _ = method_runner(name)
        tot = {"correct": 0, "visible": 0, "false": 0, "uncertain": 0}
        for k, item in enumerate(plan):
            beams, truth = render_campaign_scan(item, seed * 1000 + k)
            scan = PolarImage.from_beams(beams)
            pose = (truth["pose"]["x"], truth["pose"]["y"], math.radians(truth["pose"]["yaw_deg"]))
            masks = corner_masks(truth["polygon"], pose, scan.bearings, scan.n_bins, truth["range_m"],
                                 truth["corner_ids"], full_turn=is_full_turn(scan.bearings))
            det, _ = run(scan)
            r = classify(det, masks, scan.bearings, scan.bin_length)
            for key in tot:
                tot[key] += getattr(r, key)
            if k == 0:
                safe = name.replace(" .* ", "_").replace(" (ours)", "").replace(" ", "_")
                plot_truth(folder / f"{safe}_{item['name']}.png", scan, masks,
                           f"{name} on smooth/{item['name']}: {r.correct}/{r.visible} corners, {r.false} false",
                           det=det)
        out[name] = tot
    return out


def _sidescan_demo(folder: Path, real: Optional[Path], seed: int, say, stage: str, out: str) -> dict:
    """One simulated pair of passes matched (AKAZE), and the sample XTF's waterfall when present."""
    import math

    from ..sidescan.match import corner_error, match_images, plot_matches
    from ..sim.sidescan_pairs import PairParams, sim_pass_pairs

    folder.mkdir()
    pair = sim_pass_pairs(seed + 7, PairParams(n_sim=1))[0]
    res = match_images(pair.img_a, pair.img_b, "akaze", mask_a=pair.mask_a, mask_b=pair.mask_b)
    err = corner_error(res.transform, pair.transform, pair.img_a.shape)
    plot_matches(folder / "matches_sim.png", pair.img_a, pair.img_b, res)
    doc = {"method": "akaze", "corner_err_px": None if not math.isfinite(err) else round(err, 2),
           "recovered": bool(err < 3.0)}
    xtf = real / "xtf" / "scotsman-iver2.xtf" if real is not None else None
    if xtf is not None and xtf.is_file():
        from .sidescan_waterfall import run_waterfall

        j = run_waterfall(xtf, folder / "waterfall", say=lambda m: say(m.replace(stage, out)))
        g = j.get("geometry", j)
        doc["waterfall"] = f"{g.get('rows')} x {g.get('cols')} px -> sidescan/waterfall/"
    return doc


def _echo_demo(folder: Path, real: Optional[Path], seed: int, say, stage: str, out: str) -> dict:
    """A simulated transect's depths against its truth, and the Humminbird sample's depth run."""
    import numpy as np

    from ..echo.range import RangeParams, estimate_ranges
    from ..echo.track import correct_depth
    from ..sim.echo_transect import EchoSimParams, simulate_transect

    folder.mkdir()
    tr, truth = simulate_transect(EchoSimParams(mode="vertical", seed=seed))
    b = estimate_ranges(tr, RangeParams(), ("nn", "mr", "er"))
    d = correct_depth(b.range_m, tr.angle_rad, None, tr.sound_speed, tr.transducer_depth_m)
    t = np.asarray(truth["depth_m"], float)
    ok = np.isfinite(d) & np.isfinite(t)
    doc = {"sim_median_err_m": float(np.median(np.abs(d[ok] - t[ok]))) if ok.any() else float("nan"),
           "sim_found": f"{int(ok.sum())}/{int(np.isfinite(t).sum())}"}
    hum = real / "humminbird" / "test.DAT" if real is not None else None
    if hum is not None and hum.is_file():
        from .echo import run_depth

        r = run_depth(hum, folder / "humminbird", say=lambda m: say(m.replace(stage, out)))
        if "median_abs_diff_m" in r:
            doc["humminbird"] = (f"bottom in {r['found']}/{r['pings']} pings, median |diff| to the unit "
                                 f"{r['median_abs_diff_m']:.2f} m over all pings (the unit locks on the double echo "
                                 "late in the file)")
    return doc


def _fls_demo(folder: Path, real: Optional[Path], seed: int, say, stage: str, out: str) -> dict:
    """A few simulated FLS frames classified with the shipped model against their truth, and the
    real Oculus, ARIS and Gemini samples classified (label PNGs)."""
    import numpy as np

    from ..core.fls import LABELS
    from ..fls.model import default_model
    from ..fls.pipeline import classify_frame
    from ..sim.fls import simulate_set
    from .fls import _save_frame_png, run_classify

    folder.mkdir()
    model = default_model()
    frames, truths = simulate_set(4, seed=seed, modem_rate=0.25, pulse_rate=0.25, exact_rates=True)
    agree = []
    flags = []
    for i, (f, t) in enumerate(zip(frames, truths)):
        r = classify_frame(f, model)
        bg = t["labels"] == LABELS["background"]
        agree.append(float((r.labels[bg] == LABELS["background"]).mean()) if bg.any() else float("nan"))
        flags.append(f"modem {t['modem']}/{r.modem}, pulse {t['pulse']}/{r.pulse}")
        _save_frame_png(folder / f"sim_{i}.png", f, r.labels)
    doc = {"sim": f"{len(frames)} simulated frames, true background labelled background "
                  f"{100 * np.nanmean(agree):.0f} %; (true/found) " + "; ".join(flags)}
    if real is not None:
        inputs = [p for p in (real / "oculus" / "three_pings_8bit.raw", real / "aris", real / "gemini") if p.exists()]
        if inputs:
            boxes = real / "aris" / "boxes.json"
            d = run_classify(inputs, folder / "real", boxes=boxes if boxes.is_file() else None,
                             say=lambda m: say(m.replace(stage, out)))
            doc["real"] = f"{len(d['frames'])} frames, {sum(len(r['obstacles']) for r in d['frames'])} obstacles"
            if "boxes_summary" in d:
                b = d["boxes_summary"]
                doc["real"] += f", ARIS boxes hit {b['found']}/{b['boxes']}"
    return doc


def demo_cmd(
    out: Path = typer.Option(Path("sonarkit-demo"), "--out", help="report folder"),
    data: Optional[Path] = typer.Option(None, "--data", help="folder of real samples (default: ../shared/data beside "
                                                             "the current folder, else beside the source tree)"),
    seed: int = typer.Option(0, "--seed", min=0),
):
    """Simulator + MSIS pipeline (+ the real samples when present): a small report of PNGs and JSON."""
    run_demo(out=out, data=data, seed=seed)
