"""``sonarkit echo depth`` and ``sonarkit echo map``: single-beam traces to depth, maps and sediment."""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path
from typing import Optional

import typer

from .common import InputError, Staged, check_choice, check_out_dir, echo, progress_bar

echo_app = typer.Typer(no_args_is_help=True,
                       help="Single-beam echo traces (document D): depth, bottom tracking, occupancy and sediment maps.")

FORMATS = ("auto", "humminbird", "lowrance", "traces")
#: fewer pings than this are stations of a transect, not a series to track
SPARSE_PINGS = 100


def read_echo_input(path: Path, channel: Optional[str] = None, format: str = "auto"):
    """Any single-beam input as :class:`~sonarkit.core.traces.EchoTraces`: a Humminbird recording
    (.DAT, .SON or its folder), a Lowrance .sl2 / .sl3, or sonarkit's traces .npz (``sonarkit sim echo``)."""
    check_choice("--format", format, FORMATS)
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    fmt = format
    if fmt == "auto":
        suf = path.suffix.lower()
        if suf in (".sl2", ".sl3"):
            fmt = "lowrance"
        elif suf in (".dat", ".son", ".idx") or path.is_dir():
            fmt = "humminbird"
        elif suf == ".npz":
            fmt = "traces"
        else:
            raise InputError(f"{path}: cannot tell its format from the name (give --format humminbird, lowrance "
                             "or traces)")
    if fmt == "humminbird":
        from ..io.humminbird import read_humminbird

        return read_humminbird(path, channel=channel or "down")
    if fmt == "lowrance":
        from ..io.lowrance import read_sl2

        return read_sl2(path, channel=channel or "primary")
    from ..io.traces_npz import read_traces

    if channel is not None:
        warnings.warn(f"--channel {channel}: a traces file holds one channel; ignored")
    return read_traces(path)


def _filters(text: str) -> tuple:
    from ..echo.range import FILTERS

    fs = tuple(dict.fromkeys(f.strip().lower() for f in text.split(",") if f.strip()))   # each once, in order
    bad = [f for f in fs if f not in FILTERS]
    if bad:
        raise InputError(f"--filters: {', '.join(bad)} not among {', '.join(FILTERS)}")
    if not fs:
        raise InputError(f"--filters: give at least one of {', '.join(FILTERS)} (e.g. nn,mr)")
    return fs


def run_depth(input: Path, out: Path, channel: Optional[str] = None, filters: str = "nn,mr",
              format: str = "auto", detector: str = "auto", say=echo) -> dict:
    """Depth per ping of any single-beam input into ``out`` (staged): depth.csv, echogram.png."""
    import numpy as np

    from ..echo.report import plot_echogram, write_depth_csv
    from ..echo.track import DETECTORS, TrackParams, track

    fs = _filters(filters)
    check_out_dir(out)
    t0 = time.perf_counter()
    tr = read_echo_input(input, channel, format)
    if tr.n_pings == 0:
        raise InputError(f"{input}: no pings could be read")
    lit = float(np.count_nonzero(tr.samples)) / max(1, int(np.sum(tr.n_samples)))
    if lit < 0.01:
        # (the SL3 logs of an HDS unit carry a DownScan channel of zeros: nothing to find in it)
        warnings.warn(f"{input}: channel {tr.channel} holds almost no echo ({100 * lit:.2f} % of its samples "
                      f"are not 0); try another --channel")
    from ..echo.track import recording_params

    check_choice("--detector", detector, DETECTORS)
    # the blanking set where this recording's ring-down ends (a bed just beyond it, DownScan's
    # 0.7 m in the Lowrance sample, keeps its leading edge)
    tp = recording_params(tr, TrackParams(filters=tuple(f for f in fs if f != "er") or ("nn",), detector=detector))
    if "er" in fs and tr.n_pings >= SPARSE_PINGS:
        # the tracker gates every ping by the range it expects from the pings before (the ER idea
        # across the recording), which the one-trace ER gate would only repeat
        warnings.warn(f"{input}: --filters er changes nothing on a recording of {tr.n_pings} pings: the bottom "
                      "tracker's own gate is the expected-range test (er applies to sparse stations only)")
    res = track(tr, tp)
    depth = res.depth_m
    if tr.n_pings < SPARSE_PINGS:
        # a few stations metres apart (document D's transect): nothing to track across; each
        # trace's own range (the filters asked for), corrected as the tracker would
        from ..echo.range import estimate_ranges
        from ..echo.track import correct_depth

        b = estimate_ranges(tr, tp.range, fs or ("nn",))
        depth = correct_depth(b.range_m, tr.angle_rad, tp.sound_speed, tr.sound_speed, tr.transducer_depth_m)
        res.confidence = np.asarray(b.confidence, float)
    unit = tr.unit_depth_m
    with Staged(out, replace=()) as stage:
        write_depth_csv(stage / "depth.csv", tr, depth, res.confidence)
        plot_echogram(stage / "echogram.png", tr, depth, unit_depth_m=unit,
                      title=f"{Path(input).name} ({tr.channel}): our depth (red), the unit's (cyan)")
    found = np.isfinite(depth)
    both = found & np.isfinite(unit)
    summary = {"pings": tr.n_pings, "found": int(found.sum()), "locks_rejected": int(res.lock.sum()),
               "blanking_m": float(tp.range.blanking_m), "detector": res.detector}
    msg = (f"{input}: {tr.n_pings} pings ({tr.channel}), blanking {tp.range.blanking_m:.2f} m, {res.detector} "
           f"detector, bottom found in "
           f"{found.sum()} ({100 * found.mean():.1f} %)")
    if both.any():
        d = np.abs(depth[both] - unit[both])
        summary.update({"median_abs_diff_m": float(np.median(d)), "within_10cm": float((d <= 0.1).mean())})
        msg += f"; against the unit's depth: median |diff| {np.median(d):.3f} m, {100 * (d <= 0.1).mean():.1f} % within 10 cm"
    say(msg + f" in {time.perf_counter() - t0:.2f} s -> {Path(out)}/depth.csv, echogram.png")
    return summary


def _local_xy(tr):
    """Ping positions in local metres (east, north) when the traces carry them, else None."""
    import numpy as np

    x, y = np.asarray(tr.x, float), np.asarray(tr.y, float)
    if not (np.isfinite(x).any() and np.isfinite(y).any()):
        return None
    if tr.nav_units == "degrees":
        lat0 = float(np.nanmedian(y))
        e = (x - np.nanmedian(x)) * 111320.0 * math.cos(math.radians(lat0))
        n = (y - lat0) * 110540.0
        return e, n
    return x - np.nanmedian(x), y - np.nanmedian(y)


def run_map(input: Path, out: Path, channel: Optional[str] = None, format: str = "auto", cell_m: float = 0.1,
            say=echo) -> dict:
    """Occupancy map (PLY), depth grid PNG and sediment map PNG of any single-beam input."""
    import numpy as np

    from ..echo.track import track
    from ..mapping.occupancy import MAX_CELL_INDEX, OccupancyParams, SparseOccupancy, transect_points
    from ..mapping.sediment import classify_sediment, plot_sediment_map, reflection_coefficient

    if not (cell_m > 0 and math.isfinite(cell_m)):
        raise InputError(f"--cell must be a positive number, not {cell_m}")
    check_out_dir(out)
    t0 = time.perf_counter()
    tr = read_echo_input(input, channel, format)
    if tr.n_pings == 0:
        raise InputError(f"{input}: no pings could be read")
    res = track(tr)
    r = res.range_m
    ok = np.isfinite(r)
    xy = _local_xy(tr)
    draft = tr.transducer_depth_m
    if tr.extra.get("mode") == "scan" or xy is None:
        # the document's transform: x = x_p (along the transect), y = r cos(theta), z = r sin(theta) + z_p
        xp = np.asarray(tr.x, float) if np.isfinite(tr.x).all() else np.arange(tr.n_pings, dtype=float)
        pts = transect_points(r[ok], tr.angle_rad[ok], xp[ok], np.full(ok.sum(), draft))
        along, across = pts[:, 0], pts[:, 1]
    else:
        e, n = xy
        z = r * np.sin(tr.angle_rad) + draft
        pts = np.column_stack([e[ok], n[ok], z[ok]])
        along, across = e[ok], n[ok]
    fin = np.isfinite(pts).all(axis=1) if len(pts) else np.zeros(0, bool)    # (the map drops the others)
    if fin.any():
        reach = float(np.abs(pts[fin]).max())
        if reach / cell_m >= MAX_CELL_INDEX:
            # the suggestion rounded up, so that it is itself fine enough
            least = 1.01 * reach / MAX_CELL_INDEX
            e = math.floor(math.log10(least)) - 1
            least = math.ceil(least / 10 ** e) * 10 ** e
            raise InputError(f"{input}: --cell {cell_m:g} is too fine for this map, which reaches {reach:.4g} m "
                             f"from its origin ({MAX_CELL_INDEX} cells each way at most: --cell {least:.2g} or more)")
    occ = SparseOccupancy(OccupancyParams(cell_m=cell_m))
    if len(pts):
        occ.insert(pts)
    # bed echo intensity at the tracked range, against the surface echo when the traces hold one
    # (the scanning geometry), else against the file's median bed echo (a relative R)
    bed_i = np.full(tr.n_pings, np.nan)
    for i in np.nonzero(ok)[0]:
        k = int((r[i] - tr.range_start_m[i]) / tr.sample_m[i])
        lo, hi = max(k - 2, 0), min(k + 3, int(tr.n_samples[i]))
        if hi > lo:
            bed_i[i] = float(tr.samples[i, lo:hi].max())
    surf_i = tr.extra.get("surface_intensity")
    surf_r = tr.extra.get("surface_range_m")
    if surf_i is not None and surf_r is not None:
        R = reflection_coefficient(bed_i, r, np.asarray(surf_i, float), np.asarray(surf_r, float))
        kind = "eq. 2 against the surface echo"
    else:
        ref = np.nanmedian(bed_i * np.where(ok, r, np.nan) ** 2) if ok.any() else np.nan
        R = reflection_coefficient(bed_i, r, np.full(tr.n_pings, ref), np.ones(tr.n_pings))
        kind = "relative: against the recording's median range-corrected bed echo (no surface echo in these traces)"
        warnings.warn(f"{input}: no surface echo in the traces, so the sediment map shows R relative to the "
                      "recording's median bed echo, not eq. 2's absolute R")
    cls, names = classify_sediment(R[ok])
    with Staged(out, replace=()) as stage:
        occ.to_ply(stage / "map.ply")
        # the PNG's grid no finer than a few million cells (a tiny --cell stays in the sparse map)
        g_res = occ.grid_resolution_for()
        occ.plot_depth_grid(stage / "depth_grid.png", resolution=g_res,
                            title=f"{Path(input).name}: depth grid ({g_res:.3g} m cells)")
        plot_sediment_map(stage / "sediment.png", along, across if np.ptp(across) > 0 else pts[:, 2], cls, R=R[ok],
                          title=f"{Path(input).name}: sediment from R ({kind.split(':')[0]})")
    c, _p = occ.occupied()
    say(f"{input}: {ok.sum()} bed points -> {len(c)} occupied {cell_m:g} m cells in "
        f"{time.perf_counter() - t0:.2f} s -> {Path(out)}/map.ply, depth_grid.png, sediment.png (R {kind})")
    return {"points": int(ok.sum()), "cells": int(len(c)), "sediment": kind}


@echo_app.command("depth")
def echo_depth(
    input: Path = typer.Argument(..., help="Humminbird .DAT/.SON (or folder), Lowrance .sl2 / .sl3, or a traces .npz"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    channel: Optional[str] = typer.Option(None, "--channel", help="humminbird: down | down_high | down_low | B00N; "
                                                                  "lowrance: primary | secondary | downscan"),
    filters: str = typer.Option("nn,mr", "--filters", help="one-trace filters before the tracker: nn,mr,er"),
    format: str = typer.Option("auto", "--format", help="auto | humminbird | lowrance | traces"),
    detector: str = typer.Option("auto", "--detector", help="bed detector: auto (per recording) | peak (the "
                                                            "document's maxima) | onset (leading edge of an "
                                                            "extended return)"),
):
    """Depth per ping (range estimation + bottom tracking): depth.csv and the echogram with the unit's depth."""
    run_depth(input, out, channel=channel, filters=filters, format=format, detector=detector)


@echo_app.command("map")
def echo_map(
    input: Path = typer.Argument(..., help="Humminbird, Lowrance or a traces .npz (e.g. `sonarkit sim echo`)"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    channel: Optional[str] = typer.Option(None, "--channel"),
    format: str = typer.Option("auto", "--format", help="auto | humminbird | lowrance | traces"),
    cell_m: float = typer.Option(0.1, "--cell", help="occupancy cell size, m"),
):
    """Sparse 3-D occupancy map (map.ply), the 2.5-D depth grid PNG and the sediment map PNG."""
    run_map(input, out, channel=channel, format=format, cell_m=cell_m)
