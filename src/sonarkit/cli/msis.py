"""``sonarkit msis corners`` and ``sonarkit msis live``: the MSIS corner chain on a recording or a
live stream (options checked here, the chain in :mod:`sonarkit.msis`)."""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path
from typing import Callable, Optional

import typer

from .common import (InputError, Staged, check_choice, check_finite, check_out_dir, echo, first_beam,
                     make_out_dir, parse_range, plot_name, progress_bar)

msis_app = typer.Typer(no_args_is_help=True, help="Mechanically scanned imaging sonar: scans, segmentation, corners.")

#: the PNGs of a run besides the per-scan ones
OVERVIEW_PNG = "overview.png"
#: scans plotted when --plots is not given (both commands)
DEFAULT_PLOTS = 4

SEGMENTS = ("max", "local_maxima", "cfar")
LEVELS = ("noise", "fixed")
PEAKS = ("first", "highest")
SCAN_MODES = ("auto", "full", "sector")
FRAMES = ("first", "middle", "last")


def msis_params(method: Optional[str], segment: Optional[str], scan_mode: str, frame: str = "middle",
                object_db: Optional[float] = None, blanking_m: Optional[float] = None,
                db_per_count: Optional[float] = None, window: Optional[int] = None,
                max_span_m: Optional[float] = None, angles: Optional[str] = None, level: Optional[str] = None,
                keep_partial: bool = False, peak: Optional[str] = None):
    """The chain's parameters from the options (``None``: the library's default, so that the
    default method, segmentation and levels are defined once, in :mod:`sonarkit.msis`), checked
    with one-line errors. ``object_db`` given without ``level`` means the fixed level (the user
    asked for a dB threshold). ``peak``: ``"highest"`` (each beam's highest bin, document A and the
    library's default) or ``"first"`` (its echo's first peak, ``SegmentParams.first_peak_share``).
    Returns ``(MsisParams, ScanParams)``."""
    from dataclasses import replace

    from ..msis.pipeline import METHODS, MsisParams
    from ..msis.segment import FIRST_PEAK_SHARE
    from ..msis.scans import ScanParams

    p = MsisParams()
    method = check_choice("--method", method if method is not None else p.method, METHODS)
    segment = check_choice("--segment", segment if segment is not None else p.segment.method, SEGMENTS)
    if segment == "local_maxima" and method == "window":
        raise InputError("--segment local_maxima gives several returns a beam, which the sliding window cannot "
                         "order along the walls: use it with --method walls")
    check_choice("--scan-mode", scan_mode, SCAN_MODES)
    check_choice("--frame", frame, FRAMES)
    check_finite("--object-db", object_db)
    if object_db is not None and abs(object_db) > 1000:
        raise InputError(f"--object-db must be within -1000..1000 dB, not {object_db!r}")
    check_finite("--blanking", blanking_m, nonnegative=True)
    check_finite("--db-per-count", db_per_count, positive=True)
    if window is not None and (window < 3 or window % 2 == 0):
        raise InputError(f"--window must be an odd number of at least 3, not {window}")
    check_finite("--max-span", max_span_m, positive=True)
    if method != "window" and (window is not None or max_span_m is not None):
        warnings.warn(f"--window and --max-span set the sliding window's corners; with --method {method} "
                      "they change nothing")
    seg = {"method": segment, "db_per_count": db_per_count}
    if peak is not None and segment == "local_maxima":
        warnings.warn("--peak chooses each beam's one return; with --segment local_maxima (every local maximum) "
                      "it changes nothing")
    if peak is not None:
        seg["first_peak_share"] = 0.0 if check_choice("--peak", peak, PEAKS) == "highest" else FIRST_PEAK_SHARE
    if level is not None or object_db is not None:
        if level == "fixed" or (level is None and object_db is not None):
            seg["auto_blanking"] = False          # the document's levels and its fixed blanking
        if hasattr(p.segment, "level"):
            seg["level"] = check_choice("--level", level if level is not None else "fixed", LEVELS)
        elif level is not None:
            raise InputError("--level is not supported by this version of the segmentation")
    if object_db is not None:
        if level == "noise":
            raise InputError("--object-db sets the fixed level: it cannot go with --level noise "
                             "(which sets each beam's level from its own noise)")
        seg["object_db"] = object_db
    if blanking_m is not None:
        seg["blanking_m"] = blanking_m          # a blanking the user sets is used as it is
        seg["auto_blanking"] = False            # (up to 20 % of each scan's range: said per scan)
    corners = {}
    walls = {}
    if window is not None:
        corners["window"] = window
    if max_span_m is not None:
        corners["max_span_m"] = max_span_m
    if angles is not None:
        a_min, a_max = parse_range("--angles", angles, "degrees", lo=0.0, hi=180.0, example="70:120")
        corners.update(angle_min_deg=a_min, angle_max_deg=a_max)
        walls.update(angle_min_deg=a_min, angle_max_deg=a_max)
    params = replace(p, method=method, frame=frame, segment=replace(p.segment, **seg),
                     corners=replace(p.corners, **corners), walls=replace(p.walls, **walls))
    return params, ScanParams(mode=scan_mode, keep_partial=keep_partial)


def _want_plot(plots: int, n_done: int) -> bool:
    return plots < 0 or n_done < plots


def _check_plots(plots: int) -> None:
    if plots < -1:
        raise InputError(f"--plots must be -1 (every scan), 0 (none) or a number of scans, not {plots}")


def run_corners(input: Path, out: Path, format: Optional[str] = None, pose: Optional[Path] = None,
                method: Optional[str] = None, frame: str = "middle", segment: Optional[str] = None,
                scan_mode: str = "auto", plots: int = DEFAULT_PLOTS, progress: Callable = progress_bar,
                say: Callable = echo, object_db: Optional[float] = None, blanking_m: Optional[float] = None,
                db_per_count: Optional[float] = None, window: Optional[int] = None,
                max_span_m: Optional[float] = None, angles: Optional[str] = None,
                level: Optional[str] = None, keep_partial: bool = False, peak: Optional[str] = None) -> dict:
    """Corners and walls of every scan of a recording into ``out`` (staged: corners.json,
    corners.csv, the first ``plots`` scans' PNGs and an overview PNG; ``plots`` -1: every scan,
    0: no PNG; ``keep_partial``: partial turns and sweeps too, ``"complete": false``). Returns the
    corners.json document."""
    from ..core.pose import PoseTrack
    from ..io.base import read_beams
    from ..msis.pipeline import process_scan
    from ..msis.report import plot_overview, plot_scan, scan_record, write_corners_csv, write_json
    from ..msis.scans import ScanAssembler

    params, scan_params = msis_params(method, segment, scan_mode, frame, object_db, blanking_m, db_per_count,
                                      window, max_span_m, angles, level, keep_partial=keep_partial, peak=peak)
    _check_plots(plots)
    check_out_dir(out)
    track = PoseTrack.from_csv(pose) if pose is not None else None
    _, beams = first_beam(read_beams(input, format=format), input)
    records = []
    n_plots = 0
    t0 = time.perf_counter()
    n_beams = 0
    warned_track = False
    warned_blank = False
    asm = ScanAssembler(scan_params)

    def scans():
        nonlocal n_beams
        for b in beams:
            n_beams += 1
            yield from asm.push(b)
        yield from asm.flush()

    n_overlap = 0                       # scans with at least one beam within the poses
    uncovered = None                    # the first scan wholly outside the poses
    with Staged(out, replace=("scan_*.png", OVERVIEW_PNG)) as stage, progress() as bar:
        task = bar.add_task(f"scans of {Path(input).name}", total=None)
        for scan in scans():
            if track is not None and scan.metadata.get("times_synthetic"):
                raise InputError(f"{input}: the recording has no time stamps, so the poses of {pose} cannot be "
                                 f"matched to its beams (record a V4LOG or PingViewer log, or through "
                                 f"'sonarkit msis live', which stamps beams with the host clock; or run without --pose)")
            overlaps = True
            if track is not None:
                overlaps = not (scan.times[-1] < track.t[0] or scan.times[0] > track.t[-1])
                n_overlap += overlaps
                if not overlaps and uncovered is None:
                    uncovered = (scan.metadata["index"], float(scan.times[0]), float(scan.times[-1]))
            # (a scan the poses miss entirely is named at the end: an error when no scan overlaps)
            if (track is not None and overlaps and not warned_track
                    and (scan.times[0] < track.t[0] or scan.times[-1] > track.t[-1])):
                warnings.warn(f"{pose}: the poses ({track.t[0]:.1f}..{track.t[-1]:.1f} s) do not cover scan "
                              f"{scan.metadata['index']} ({scan.times[0]:.1f}..{scan.times[-1]:.1f} s): "
                              "beams outside them take the nearest end pose")
                warned_track = True
            f = process_scan(scan, params, track)
            if blanking_m is not None and not warned_blank and f.returns.blanking_m < blanking_m - 1e-9:
                warnings.warn(f"--blanking {blanking_m:g} m: capped at {f.returns.blanking_m:.2f} m, "
                              f"{100 * params.segment.max_blanking_fraction:.0f} % of the range of scan {f.index}")
                warned_blank = True
            records.append(scan_record(scan, f))
            if _want_plot(plots, n_plots):
                plot_scan(stage / plot_name(f.index), scan, f, track=track, segment=params.segment,
                          title=f"{Path(input).name}: scan {f.index} ({scan.metadata.get('kind')}, {scan.n_beams} beams)")
                n_plots += 1
            bar.update(task, advance=1, description=f"scans of {Path(input).name} ({n_beams} beams)")
        if track is not None and records and n_overlap == 0:
            # not one beam of any scan within the poses: another recording's file, or another clock
            raise InputError(f"{pose}: the poses ({track.t[0]:.1f}..{track.t[-1]:.1f} s) do not overlap the scans "
                             f"of {input} ({records[0]['t_start']:.1f}..{records[-1]['t_end']:.1f} s) at all: the "
                             "poses of another recording, or times on another clock?")
        if uncovered is not None and not warned_track:
            warnings.warn(f"{pose}: the poses ({track.t[0]:.1f}..{track.t[-1]:.1f} s) do not cover scan {uncovered[0]} "
                          f"({uncovered[1]:.1f}..{uncovered[2]:.1f} s): beams outside them take the nearest end pose")
        if not records:
            warnings.warn(f"{input}: {n_beams} beams read but no complete scan in them"
                          + (f" with --scan-mode {scan_mode}" if scan_mode != "auto" else "")
                          + " (a scan is a full turn, or one sweep of a sector)")
        elif plots != 0:
            plot_overview(stage / OVERVIEW_PNG, records, title=f"{Path(input).name}: {len(records)} scans")
        doc = {"input": str(input), "method": params.method, "frame": params.frame, "segment": params.segment.method,
               "object_db": params.segment.object_db, "level": getattr(params.segment, "level", "fixed"),
               "peak": ("local maxima" if params.segment.method == "local_maxima"
                        else "first" if params.segment.first_peak_share > 0 else "highest"),
               "n_beams_read": n_beams,
               "n_partial_scans_dropped": asm.n_partial_dropped, "scans": records}
        write_json(stage / "corners.json", doc)
        write_corners_csv(stage / "corners.csv", records)
    n_c = sum(len(r["corners"]) for r in records)
    pngs = f", {n_plots} scan PNGs + {OVERVIEW_PNG}" if records and plots != 0 else ""
    say(f"{input}: {n_beams} beams, {len(records)} scans, {n_c} corners ({params.method}) in "
        f"{time.perf_counter() - t0:.2f} s -> {Path(out)}/corners.json{pngs}")
    return doc


def run_live(source: str, out: Path, format: str = "ping360", method: Optional[str] = None,
             segment: Optional[str] = None, scan_mode: str = "auto", max_scans: int = 0,
             idle_timeout_s: float = 10.0, plots: int = DEFAULT_PLOTS, say: Callable = echo,
             queue_chunks: Optional[int] = None, level: Optional[str] = None,
             object_db: Optional[float] = None, peak: Optional[str] = None) -> int:
    """Corners of a live stream, scan by scan: one JSON line per completed scan appended to
    ``out/corners.jsonl`` (each line written whole and flushed; the first scan's replaces an
    earlier run's file), the first ``plots`` scans' PNGs
    as they complete and an overview PNG when the stream ends. The source is opened before any
    output is made. Warns when bytes arrived but no beam or no complete scan came of them, and
    when the receive queue dropped data. Returns the number of scans."""
    import json as _json

    from ..io import live
    from ..msis.pipeline import process_scan
    from ..msis.report import plot_overview, plot_scan, scan_record
    from ..msis.scans import assemble_scans

    params, scan_params = msis_params(method, segment, scan_mode, object_db=object_db, level=level, peak=peak)
    check_choice("--format", format, ("ping360", "seanet"))
    check_finite("--idle-timeout", idle_timeout_s, positive=True)
    _check_plots(plots)
    check_out_dir(out)
    src = live.open_source(source, idle_timeout_s)        # before any output: a bad source leaves none
    beams = live.live_beams(src, format, idle_timeout_s=idle_timeout_s,
                            queue_chunks=queue_chunks or live.QUEUE_CHUNKS)
    n = n_beams = 0
    records = []

    def counted(it):
        nonlocal n_beams
        for b in it:
            n_beams += 1
            if n_beams == 1:
                release()             # a beam decoded: the warnings go out as they come from now on
            yield b

    # the readers' warnings are held until the first beam decodes: bytes of which none decodes
    # are one error line, not a warning about the skipped bytes and then the error
    held = warnings.catch_warnings(record=True)
    caught = held.__enter__()
    holding = True

    def release(drop: bool = False):
        nonlocal holding
        if holding:
            holding = False
            held.__exit__(None, None, None)
            if not drop:
                seen = set()
                for w in caught:       # once each, as the default filter shows them
                    key = (w.category, str(w.message))
                    if key not in seen:
                        seen.add(key)
                        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

    fh = None
    try:
        with beams:
            for scan in assemble_scans(counted(beams), scan_params):
                f = process_scan(scan, params)
                rec = scan_record(scan, f)
                if fh is None:                # the folder and file are made when a scan completes
                    out = make_out_dir(out)
                    # this run's file and plots replace an earlier run's (as msis corners' do)
                    for old in [*out.glob("scan_*.png"), out / OVERVIEW_PNG]:
                        if old.is_file():
                            old.unlink()
                    try:
                        fh = open(out / "corners.jsonl", "w", buffering=1)
                    except OSError as exc:
                        raise InputError(f"{out / 'corners.jsonl'}: cannot write ({exc.strerror or exc})") from None
                fh.write(_json.dumps(rec) + "\n")
                records.append(rec)
                if _want_plot(plots, n):
                    plot_scan(out / plot_name(f.index), scan, f, title=f"{source}: scan {f.index}",
                              segment=params.segment)
                say(f"scan {f.index}: {scan.n_beams} beams, {len(f.corners)} corners, {len(f.walls)} walls")
                n += 1
                if max_scans and n >= max_scans:
                    break
    finally:
        if fh is not None:
            fh.close()
        # (an interrupt or an error too: what was held is said; bytes of no beam: the error below)
        release(drop=n_beams == 0 and bool(src.n_bytes) and sys.exc_info()[0] is None)
    if n == 0:
        nbytes = src.n_bytes
        if nbytes and n_beams == 0:
            hint = ""
            if src.head.startswith(b"SeaNetV4"):
                hint = " (they are a V4LOG file: read files with 'sonarkit msis corners FILE')"
            # bad input, as a file of no beams is for `msis corners`: one line, exit 2
            raise InputError(f"{source}: {nbytes} bytes read but no {format} beam could be decoded from them{hint}")
        elif n_beams:
            warnings.warn(f"{source}: {n_beams} beams read but no complete scan in them"
                          + (f" with --scan-mode {scan_mode}" if scan_mode != "auto" else "")
                          + " (a scan is a full turn, or one sweep of a sector)")
        else:
            warnings.warn(f"{source}: no bytes arrived (ended after {idle_timeout_s:g} s of silence or by the peer)")
    elif plots != 0:
        plot_overview(out / OVERVIEW_PNG, records, title=f"{source}: {n} scans")
    say(f"{source}: {n} scans -> {out}/corners.jsonl" if n else f"{source}: 0 scans, nothing written")
    return n


@msis_app.command("corners")
def msis_corners(
    input: Path = typer.Argument(..., help="recording: SeaNet .V4LOG / packet capture, Ping360 stream, PingViewer .bin, sonarkit .npz"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    format: Optional[str] = typer.Option(None, "--format", help="seanet | ping360 | pingviewer | npz (default: detect)"),
    pose: Optional[Path] = typer.Option(None, "--pose", help="CSV of poses t,x,y,yaw[,z,roll,pitch] (degrees)"),
    method: Optional[str] = typer.Option(None, "--method", help="walls (RANSAC walls) | window (document A); default: the evaluation's winner, walls"),
    frame: str = typer.Option("middle", "--frame", help="reference beam of each scan: first | middle | last"),
    segment: Optional[str] = typer.Option(None, "--segment", help="max (document A) | local_maxima | cfar (default: the library's)"),
    scan_mode: str = typer.Option("auto", "--scan-mode", help="auto | full | sector"),
    level: Optional[str] = typer.Option(None, "--level", help="noise (each scan's own noise floor; the default) | fixed (--object-db)"),
    object_db: Optional[float] = typer.Option(None, "--object-db", help="fixed object threshold, dB (document A: 22; implies --level fixed)"),
    peak: Optional[str] = typer.Option(None, "--peak", help="highest (each beam's highest bin, document A; the default) | first (its strongest echo's first peak: for echoes trailing far behind the wall)"),
    blanking: Optional[float] = typer.Option(None, "--blanking", help="fixed blanking range, m (default: where each scan's ringing ends, at most document A's 2 m; never over 20 % of the range)"),
    db_per_count: Optional[float] = typer.Option(None, "--db-per-count", help="dB per stored count (default: the reader's, 80/255)"),
    window: Optional[int] = typer.Option(None, "--window", help="sliding window W, odd (document A: 13)"),
    max_span: Optional[float] = typer.Option(None, "--max-span", help="window distance threshold on dis(i, j), m (default 2.5)"),
    angles: Optional[str] = typer.Option(None, "--angles", help="corner angle band MIN:MAX, degrees (document A: 70:120)"),
    plots: int = typer.Option(DEFAULT_PLOTS, "--plots", help="a PNG for each of the first N scans, plus overview.png (-1: every scan; 0: no PNG)"),
    keep_partial: bool = typer.Option(False, "--keep-partial", help="keep partial turns and sweeps too (\"complete\": false; default: dropped and counted)"),
):
    """Corners (and walls) of every scan of an MSIS recording -> DIR/corners.json, corners.csv, PNGs."""
    run_corners(input=input, out=out, format=format, pose=pose, method=method, frame=frame, segment=segment,
                scan_mode=scan_mode, plots=plots, object_db=object_db, blanking_m=blanking,
                db_per_count=db_per_count, window=window, max_span_m=max_span, angles=angles, level=level,
                keep_partial=keep_partial, peak=peak)


@msis_app.command("live")
def msis_live(
    source: str = typer.Argument(..., help="tcp://HOST:PORT | udp://HOST:PORT | serial:///dev/ttyUSB0?baud=115200 | -"),
    out: Path = typer.Option(..., "--out", help="output folder (corners.jsonl, a line a scan)"),
    format: str = typer.Option("ping360", "--format", help="ping360 | seanet"),
    method: Optional[str] = typer.Option(None, "--method", help="walls | window (default: as msis corners)"),
    segment: Optional[str] = typer.Option(None, "--segment", help="max | local_maxima | cfar (default: as msis corners)"),
    scan_mode: str = typer.Option("auto", "--scan-mode", help="auto | full | sector"),
    level: Optional[str] = typer.Option(None, "--level", help="noise | fixed (default: as msis corners)"),
    object_db: Optional[float] = typer.Option(None, "--object-db", help="fixed object threshold, dB (implies --level fixed)"),
    peak: Optional[str] = typer.Option(None, "--peak", help="highest | first (default: as msis corners)"),
    max_scans: int = typer.Option(0, "--max-scans", min=0, help="stop after N scans (0: until the stream ends)"),
    idle_timeout: float = typer.Option(10.0, "--idle-timeout", help="end when no byte arrives for this many seconds"),
    plots: int = typer.Option(DEFAULT_PLOTS, "--plots", help="a PNG for each of the first N scans, plus overview.png at the end (-1: every scan; 0: no PNG)"),
):
    """Corners of a live MSIS stream, scan by scan, as the head turns (sonarkit only listens)."""
    run_live(source=source, out=out, format=format, method=method, segment=segment, scan_mode=scan_mode,
             max_scans=max_scans, idle_timeout_s=idle_timeout, plots=plots, level=level, object_db=object_db,
             peak=peak)
