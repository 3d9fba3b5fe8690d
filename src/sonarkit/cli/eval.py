"""``sonarkit eval msis``: the corner evaluation's command (the evaluation itself is
:mod:`sonarkit.eval.msis`)."""

from __future__ import annotations

import json
from contextlib import nullcontext
from pathlib import Path
from typing import Callable, Optional

import typer

from .common import InputError, Staged, check_choice, check_out_dir, parse_range, progress_bar

eval_app = typer.Typer(no_args_is_help=True, help="Accuracy evaluations against ground truth.")


def run_eval_cli(n_scans: int, seed: int, json_out: bool, out: Optional[Path], progress: Callable,
                 scenario: Optional[dict] = None, cells: str = "all", detectable: str = "somewhere") -> dict:
    """Run :func:`sonarkit.eval.msis.evaluate`, print its table (or JSON) and write
    ``out/eval_msis.json`` when ``out`` is given."""
    from ..eval.msis import _table, default_cells, evaluate
    from ..msis.report import write_json

    if n_scans < 1:
        raise InputError("--scans must be at least 1")
    all_cells = default_cells(n_scans)
    chosen = None
    if cells != "all":
        try:
            idx = [int(v) for v in cells.split(",")]
        except ValueError:
            raise InputError(f"--cells must be 'all' or cell numbers like 0,7,19, not '{cells}'") from None
        if not idx or any(not 0 <= i < len(all_cells) for i in idx):
            raise InputError(f"--cells: numbers must be 0..{len(all_cells) - 1}, not '{cells}'")
        if len(set(idx)) < len(idx):
            raise InputError(f"--cells: each cell once, not '{cells}'")
        chosen = [all_cells[i] for i in idx]
    check_choice("--detectable", detectable, ("somewhere", "near"))
    # the output folder is made before the evaluation runs (a bad --out fails at once), and the
    # file moved into it only when the evaluation is done
    with (Staged(Path(out), replace=()) if out is not None else nullcontext()) as stage:
        res = evaluate(n_scans, seed, progress, scenario=scenario, cells=chosen, detectable=detectable)
        if stage is not None:
            write_json(stage / "eval_msis.json", res)
    print(json.dumps(res, indent=1) if json_out else _table(res))
    if out is not None and not json_out:
        print(f"-> {Path(out) / 'eval_msis.json'}")
    return res


@eval_app.command("msis")
def eval_msis(
    scans: int = typer.Option(100, "--scans", help="simulated scans a cell (half of them with drift)"),
    cells: str = typer.Option("all", "--cells", help="all, or cell numbers 0,1,...: echo model (rough, smooth, "
                              "mixed) x gain (-6, 0, +6 dB) x corner echo (off, on) are 0-17, navigation noise "
                              "18-20, uncalibrated Ping360 counts 21-22"),
    seed: int = typer.Option(1, "--seed", min=0),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    out: Optional[Path] = typer.Option(None, "--out", help="also write eval_msis.json here"),
    range_m: float = typer.Option(10.0, "--range", help="sonar range, m"),
    bins: int = typer.Option(600, "--bins", min=16, help="bins a beam"),
    step_deg: float = typer.Option(0.9, "--step", help="head step, degrees (0.45, 0.9, 1.8)"),
    tank: str = typer.Option("4:15", "--tank", help="tank sizes MIN:MAX, m"),
    detectable: str = typer.Option("somewhere", "--detectable", help="somewhere: both walls echo above the noise "
                                   "floor somewhere (issue 5) | near: 75 % of their first 1.5 m above 22 dB (issue 2)"),
):
    """Corner detection and false-corner rates on simulated scans, per cell of echo model x gain x
    corner echo (+ navigation noise, uncalibrated counts): the default walls method, each of its
    rules switched off, fixed 22 dB, CFAR, no compensation, and document A's sliding window."""
    lo, hi = parse_range("--tank", tank, unit="metres", lo=0.0, hi=1000.0, example="4:15",
                         strict_lo=True, allow_equal=True)
    if not (0 < range_m < 1000) or not (0 < step_deg <= 30):
        raise InputError("--range and --step must be positive and sensible (range < 1000 m, step <= 30 degrees)")
    scenario = {}
    if (range_m, bins, step_deg, (lo, hi)) != (10.0, 600, 0.9, (4.0, 15.0)):
        scenario = {"range_m": range_m, "n_bins": bins, "step_deg": step_deg, "size_range": (lo, hi)}
    run_eval_cli(n_scans=scans, seed=seed, json_out=json_out, out=out, progress=progress_bar, scenario=scenario,
                 cells=cells, detectable=detectable)


def _cross_check(n: int, what: str, run: Callable, table: Callable, out: Optional[Path], name: str,
                 json_out: bool) -> None:
    """A second simulator's evaluation: the progress bar over ``n`` units, ``out/name`` written,
    the table (or JSON) printed."""
    from ..msis.report import write_json

    if out is not None:
        check_out_dir(Path(out))
    with progress_bar() as bar:
        task = bar.add_task(what, total=n)
        res = run(lambda done, total: bar.update(task, completed=done))
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json(Path(out) / name, res)
    print(json.dumps(res, indent=1) if json_out else table(res))


@eval_app.command("msis-tanks")
def eval_msis_tanks(
    scenes: int = typer.Option(30, "--scenes", help="random tanks a cell"),
    seed: int = typer.Option(1, "--seed", min=0),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    out: Optional[Path] = typer.Option(None, "--out", help="also write eval_msis_tanks.json here"),
    scene: str = typer.Option("", "--scene", help="FIELD=NUMBER,... every tank takes instead of its random draw, "
                              "e.g. trail_m=0.4,floor_m=0 (a sweep outside the simulator's ranges)"),
):
    """The corner chain on tank scenes of the second simulator (sonarkit.sim.tank, written apart
    from the first): each scene's full turn as a Ping360 byte stream, read back and put through the
    chain's defaults; per cell of wall material x corner echo x head step, every corner counted."""
    from ..eval.msis_tanks import evaluate_tanks, scene_overrides, tank_cells, tanks_table

    if scenes < 1:
        raise InputError("--scenes must be at least 1")
    try:
        ov = scene_overrides(scene)
    except ValueError as e:
        raise InputError(f"--scene {e}") from None
    _cross_check(scenes * len(tank_cells()), "tank scenes",
                 lambda prog: evaluate_tanks(scenes, seed, progress=prog, overrides=ov),
                 tanks_table, out, "eval_msis_tanks.json", json_out)


@eval_app.command("fls-seabed")
def eval_fls_seabed(
    frames: int = typer.Option(100, "--frames", help="random frames"),
    seed: int = typer.Option(1, "--seed", min=0),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    out: Optional[Path] = typer.Option(None, "--out", help="also write eval_fls_seabed.json here"),
):
    """The FLS chain on frames of the second FLS simulator (sonarkit.sim.seabed, written apart from
    the first): the shipped model and each frame's own background, as without a model of your own;
    ground fit classes, obstacles found, precision, background, interference false positives."""
    from ..eval.fls_seabed import VARIANTS, evaluate_seabed, seabed_table

    if frames < 1:
        raise InputError("--frames must be at least 1")
    _cross_check(frames * len(VARIANTS), "seabed frames", lambda prog: evaluate_seabed(frames, seed, progress=prog),
                 seabed_table, out, "eval_fls_seabed.json", json_out)


@eval_app.command("fuzz")
def eval_fuzz(
    files: int = typer.Option(2000, "--files", help="mutated files per format"),
    seed: int = typer.Option(1, "--seed", min=0),
    data: Optional[Path] = typer.Option(None, "--data", help="folder of real samples to mutate too "
                                        "(default ../shared/data when present)"),
    json_out: bool = typer.Option(False, "--json", help="print one JSON object"),
    out: Optional[Path] = typer.Option(None, "--out", help="also write eval_fuzz.json here"),
    time_limit: float = typer.Option(10.0, "--time-limit", help="seconds a file may take before it counts as a hang"),
):
    """Reader robustness: mutated SeaNet, Ping360, PingViewer and npz files (seeded); counts beams,
    warnings, our errors, uncaught errors, hangs and peak memory per format."""
    from ..eval.fuzz import format_report, run_fuzz_campaign
    from ..msis.report import write_json

    if files < 1:
        raise InputError("--files must be at least 1")
    if not (time_limit > 0):
        raise InputError(f"--time-limit must be a positive number of seconds, not {time_limit}")
    from .demo import find_data

    data, _tried = find_data(data)
    if data is not None and Path(data).name == "real" and not (Path(data) / "real").is_dir():
        data = Path(data).parent              # the real/ folder itself was given
    if out is not None:
        check_out_dir(Path(out))
    with progress_bar() as bar:
        tasks: dict = {}

        def tick(fmt, done, total):
            if fmt not in tasks:
                tasks[fmt] = bar.add_task(f"fuzz {fmt}", total=total)
            bar.update(tasks[fmt], completed=done)

        rep = run_fuzz_campaign(files, seed, data, progress=tick, time_limit=time_limit)
    if out is not None:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json(Path(out) / "eval_fuzz.json", rep)
    print(json.dumps(rep, indent=1) if json_out else format_report(rep))
    bad = sum(s["uncaught"] + s["hangs"] for s in rep["formats"].values())
    if bad:
        raise typer.Exit(1)
