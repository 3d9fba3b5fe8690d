"""``sonarkit segment evaluate`` and ``sonarkit segment run``: document B's study and its detectors."""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Optional

import typer

from .common import InputError, Staged, check_choice, check_out_dir, echo, first_beam, plot_name, progress_bar

segment_app = typer.Typer(no_args_is_help=True,
                          help="Document B: segmentation operators for MSIS corners, their evaluation against ground truth.")

DEFAULT_PLOTS = 4


def _resolve_method(method: str):
    from ..segment.best import resolve
    from ..segment.methods import method_runner

    from ..segment.methods import competitor_name

    try:
        name = resolve(method)
        run, combo = method_runner(name)
    except ValueError as exc:
        raise InputError(f"--method {method!r}: {exc}") from None
    return (combo.name if combo is not None else competitor_name(name)), run, combo


def run_evaluate(dataset: Path, out: Path, weights: Optional[str] = None, repeat: int = 3, plots: bool = True,
                 competitors: bool = True, false_scale: str = "linear", say=echo, progress=progress_bar) -> dict:
    """Every method on every image of ``dataset`` into ``out`` (staged)."""
    from ..eval.segment import all_methods, evaluate, load_dataset, write_outputs
    from ..segment.scoring import parse_weights

    w = None
    if weights is not None:
        try:
            w = parse_weights(weights)
        except ValueError as exc:
            raise InputError(f"--weights: {exc}") from None
    if repeat < 1:
        raise InputError("--repeat must be at least 1")
    check_choice("--false-scale", false_scale, ("linear", "log"))
    check_out_dir(out)
    t0 = time.perf_counter()
    items = load_dataset(dataset)
    methods = all_methods(competitors=competitors)
    with Staged(out, replace=("top_*.png", "scenario_*.png")) as stage, progress() as bar:
        task = bar.add_task(f"{len(methods)} methods x {len(items)} images", total=len(items))
        res = evaluate(items, methods, repeat=repeat, progress=lambda n: bar.update(task, advance=n))
        res.false_scale = false_scale
        summary = write_outputs(res, stage, weights=w, plots=plots)
    rows = {r["name"]: r for r in res.table()}
    best = summary["best"]
    say(f"{dataset}: {len(methods)} methods on {len(items)} images ({summary['n_true_corners']} visible corners) in "
        f"{time.perf_counter() - t0:.1f} s -> {Path(out)}/results.csv, scores.csv, summary.json")
    for scen in ("equal", "detection", "fewest-false"):
        if scen in best:
            r = rows[best[scen]]
            say(f"  best for {scen}: {best[scen]} (detects {100 * r['detection_rate']:.1f} % of "
                f"{r['visible']}, precision {100 * (r['precision'] if r['precision'] == r['precision'] else 0):.1f} % "
                f"of all detections)")
    return summary


@segment_app.command("evaluate")
def segment_evaluate(
    dataset: Path = typer.Argument(..., help="folder of NAME.truth.json + scans (e.g. from `sonarkit sim tank-campaign`)"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    weights: Optional[str] = typer.Option(None, "--weights", help="a user scenario's weights dc,fd,accu,cd (sum 1)"),
    repeat: int = typer.Option(3, "--repeat", help="timed runs per method and image (the median is kept)"),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="bar charts of the top 20"),
    false_scale: str = typer.Option("linear", "--false-scale",
                                    help="linear (eq. 3.5, the thesis's) or log: normalise log(1 + false detections)"),
):
    """Every operator combination of document B (and the competitors) scored against the ground-truth masks."""
    run_evaluate(dataset, out, weights=weights, repeat=repeat, plots=plots, false_scale=false_scale)


def run_segment(input: Path, out: Path, method: str = "best", format: Optional[str] = None,
                plots: int = DEFAULT_PLOTS, say=echo, progress=progress_bar) -> dict:
    """One method on every scan of any reader's input into ``out`` (staged): detections.json and PNGs."""
    from ..io.base import read_beams
    from ..msis.report import write_json
    from ..msis.scans import ScanAssembler
    from ..segment.report import detection_record, plot_detections

    name, run, combo = _resolve_method(method)
    if plots < -1:
        raise InputError("--plots must be -1 (every scan), 0 or a positive count")
    check_out_dir(out)
    t0 = time.perf_counter()
    _, beams = first_beam(read_beams(input, format=format), input)
    asm = ScanAssembler()
    records = []
    n_plots = 0
    def scans():
        for b in beams:
            yield from asm.push(b)
        yield from asm.flush()

    with Staged(out, replace=("scan_*.png",)) as stage, progress() as bar:
        task = bar.add_task(f"scans of {Path(input).name}", total=None)
        for k, scan in enumerate(scans()):
            det, mask = run(scan)
            idx = int(scan.metadata.get("index", k))
            records.append(detection_record(scan, det, idx))
            if plots == -1 or n_plots < plots:
                frc = None
                if mask is None and name in ("ridge (ours)", "fused (ours)"):
                    from ..segment.methods import first_returns

                    frc = first_returns(scan)[0]
                plot_detections(stage / plot_name(idx), scan, det, mask,
                                f"{Path(input).name} scan {idx}: {name}", first_return_cols=frc)
                n_plots += 1
            bar.update(task, advance=1)
        if not records:
            warnings.warn(f"{input}: no complete scan in its beams (a scan is a full turn, or one sweep of a sector)")
        doc = {"input": str(input), "method": name, "scans": records}
        write_json(stage / "detections.json", doc)
    n = sum(len(r["detections"]) for r in records)
    say(f"{input}: {len(records)} scans, {n} detections ({name}) in {time.perf_counter() - t0:.2f} s -> "
        f"{Path(out)}/detections.json" + (f", {n_plots} PNGs" if n_plots else ""))
    return doc


@segment_app.command("run")
def segment_run(
    input: Path = typer.Argument(..., help="a recording any sonarkit reader takes"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    method: str = typer.Option("best", "--method",
                               help='a combination ("Th50 .* Lx .* Ly"), a competitor (docA-walls, cfar, ridge, '
                                    'walls-snap, fused), best, best:SCENARIO or best-thesis'),
    format: Optional[str] = typer.Option(None, "--format", help="input format (default: detected)"),
    plots: int = typer.Option(DEFAULT_PLOTS, "--plots", help="scans to plot (-1: every scan, 0: none)"),
):
    """One segmentation method on every scan of a recording: detections.json and PNGs of the binary image and clusters."""
    run_segment(input, out, method=method, format=format, plots=plots)
