"""``sonarkit sidescan waterfall``: the waterfall of a side-scan recording (XTF, a Lowrance ``.sl2``
with a side-scan channel, a Humminbird recording with B002 / B003 beams) as images and geometry.

Writes into ``--out`` (staged: nothing is left half-written on an error or interrupt):

* ``waterfall.png`` -- 8-bit, percentile-stretched, no data (nadir, water column, beyond range) 0;
* ``waterfall.tif`` -- the same stretch in 16 bits;
* ``nadir_mask.png`` -- 255 where there are no data;
* ``waterfall.json`` -- the geometry: pixel sizes along and across track, rows, columns, the
  nadir column, ground or slant range, the source ping of every row (summarised), the nadir mask
  run-length encoded, the altitude used, the timing of each step;
* ``waterfall_plot.png`` -- the waterfall with axes in metres.

A sidecar ``FILE.hits`` (lines ``channel sample ping``, as the sample recording ships) is read
when present: its positions are marked on the plot and listed in the JSON.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path
from typing import Optional

import typer

from .common import InputError, Staged, check_choice, check_finite, check_out_dir, echo, parse_pair, progress_bar
from .sidescan import sidescan_app

OUTPUTS = ("waterfall.png", "waterfall.tif", "nadir_mask.png", "waterfall.json", "waterfall_plot.png")
_MAX_HITS = 1000


def parse_pings(text: Optional[str]) -> Optional[slice]:
    """``--pings A:B`` as a slice of side-scan pings (A included, B excluded, 0-based)."""
    if text is None:
        return None
    a, b = parse_pair("--pings", text, unit="pings", example="100:300")
    if a != int(a) or b != int(b):
        raise InputError(f"--pings must be two whole ping numbers A:B, not '{text}'")
    if a < 0 or b <= a:
        raise InputError(f"--pings must satisfy 0 <= A < B, not '{text}'")
    return slice(int(a), int(b))


def read_hits(path: Path) -> list[tuple[int, int, int]]:
    """(channel, sample, ping) of each line of a ``.hits`` sidecar (lines that do not parse are
    skipped; at most 1000 lines of a file of at most 1 MB)."""
    try:
        if path.stat().st_size > 1 << 20:
            return []
        lines = path.read_text(errors="replace").splitlines()[:_MAX_HITS]
    except OSError:
        return []
    out = []
    for ln in lines:
        parts = ln.split()
        if len(parts) < 3:
            continue
        try:
            out.append((int(parts[0]), int(parts[1]), int(parts[2])))
        except ValueError:
            continue
    return out


def _rle(mask) -> dict:
    """Run lengths of the row-major flattened mask, the first run False (possibly 0 long)."""
    import numpy as np

    flat = mask.ravel()
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    edges = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(edges).tolist()
    if flat.size and flat[0]:
        runs = [0] + runs
    return {"order": "row-major", "first_value": False, "runs": runs}


def _hits_records(wf, hits) -> list[dict]:
    import numpy as np

    from ..sidescan.waterfall import source_to_waterfall

    recs = []
    for ch, sample, ping in hits:
        rec = {"channel": ch, "sample": sample, "ping": ping}
        try:
            pt = source_to_waterfall(wf, ch, sample, ping)
        except ValueError as exc:
            rec["outside"] = str(exc)
        else:
            row_along = float(np.interp(pt.row, np.arange(len(wf.along_m)), wf.along_m))
            rec.update(row=round(pt.row, 2), col=round(pt.col, 2),
                       across_m=round((pt.col - wf.nadir_col) * wf.pixel_across_m, 3),
                       along_m=round(row_along, 3), slant_range_m=round(pt.slant_range_m, 3),
                       ground_range_m=None if math.isnan(pt.ground_range_m) else round(pt.ground_range_m, 3),
                       in_water_column=pt.in_water_column, masked=pt.masked)
        recs.append(rec)
    return recs


def _plot(path: Path, wf, u8, title: str, hits: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import cv2

    rows, cols = u8.shape
    # the figure is about 900 pixels wide: draw a copy of about that size (area-averaged)
    scale = min(1.0, 1000.0 / cols, 2000.0 / rows)
    img = cv2.resize(u8, (max(1, round(cols * scale)), max(1, round(rows * scale))),
                     interpolation=cv2.INTER_AREA) if scale < 1 else u8
    px = wf.pixel_across_m
    x0 = (-0.5 - wf.nadir_col) * px
    x1 = (cols - 0.5 - wf.nadir_col) * px
    if wf.square:
        y0, y1 = -0.5 * wf.pixel_along_m, float(wf.along_m[-1]) + 0.5 * wf.pixel_along_m
        ylabel = "along track (m)"
    else:
        y0, y1 = float(wf.along_m[0]), float(wf.along_m[-1])
        ylabel = "along track (m; rows are pings, mean spacing)"
    width_m, height_m = x1 - x0, y1 - y0
    w_in = 8.0
    h_in = float(np.clip(w_in * height_m / max(width_m, 1e-9), 3.0, 18.0)) + 0.8
    fig, ax = plt.subplots(figsize=(w_in, h_in), dpi=110)
    try:
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, extent=(x0, x1, y1, y0), aspect="auto" if not wf.square else "equal",
                  interpolation="nearest")
        for h in hits:
            if "row" not in h:
                continue
            xa = h["across_m"]
            ya = h["along_m"]
            ax.plot([xa], [ya], "o", mfc="none", mec="red", ms=14, mew=1.5)
            ax.annotate(f"hit: ch {h['channel']} sample {h['sample']} ping {h['ping']}", (xa, ya),
                        xytext=(12, -12), textcoords="offset points", color="red", fontsize=8)
        ax.set_xlabel("across track (m, port < 0 < starboard)" + ("" if wf.ground_range else ", slant range"))
        ax.set_ylabel(ylabel)
        ax.set_title(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)


def _dumps(doc: dict) -> str:
    """JSON indented for reading, with the long number lists each on one line (non-finite numbers,
    e.g. a frequency the file leaves at 0, as null)."""
    from ..core.jsonsafe import jsonable

    longs = {}

    def strip(o):
        if isinstance(o, dict):
            return {k: strip(v) for k, v in o.items()}
        if isinstance(o, list) and len(o) > 16 and all(v is None or isinstance(v, (int, float)) for v in o):
            key = f"@@list{len(longs)}@@"
            longs[key] = json.dumps(o, separators=(",", ":"), allow_nan=False)
            return key
        if isinstance(o, list):
            return [strip(v) for v in o]
        return o

    text = json.dumps(strip(jsonable(doc)), indent=1, allow_nan=False)
    for key, val in longs.items():
        text = text.replace(f'"{key}"', val, 1)
    return text


def run_waterfall(input: Path, out: Path, pings: Optional[str] = None, ground_range: bool = True,
                  normalise: str = "gain", square: bool = True, pixel: Optional[float] = None,
                  say=echo, progress=progress_bar) -> dict:
    """The waterfall of ``input`` into ``out`` (staged); returns the JSON document written."""
    import numpy as np

    from ..io.sidescan_sources import read_sidescan
    from ..sidescan.waterfall import WaterfallParams, waterfall_from_pings

    check_choice("--normalise", normalise, ("gain", "none"))
    check_finite("--pixel", pixel, positive=True)
    sl = parse_pings(pings)
    check_out_dir(out)
    input = Path(input)
    params = WaterfallParams(normalise=normalise, square=square, pixel_m=pixel)
    t0 = time.perf_counter()
    with progress() as bar:
        task = bar.add_task(f"waterfall of {input.name}", total=3)
        data = read_sidescan(input, pings=sl)
        if sl is not None and sl.stop > data.n_file_pings:
            raise InputError(f"--pings {pings}: {input} has {data.n_file_pings} side-scan pings "
                             f"(0:{data.n_file_pings} is all of them)")
        if data.n_pings < 2:
            raise InputError(f"{input}: a waterfall needs at least 2 pings, "
                             f"{'--pings ' + pings + ' selects' if pings else 'the file holds'} {data.n_pings}")
        t_read = time.perf_counter() - t0
        bar.update(task, advance=1)
        wf = waterfall_from_pings(data, ground_range=ground_range, params=params)
        wf.timing_ms["read"] = 1e3 * t_read
        bar.update(task, advance=1)
        u8 = wf.to_uint8()
        u16 = wf.to_uint16()
        hits_path = input.with_name(input.name + ".hits")
        hits = _hits_records(wf, read_hits(hits_path)) if hits_path.is_file() else []
        geo = wf.geometry()
        fpi = wf.file_ping_index
        row_of_ping = wf.row_of_ping(fpi) if wf.square else np.arange(len(fpi), dtype=float)
        valid = ~wf.nadir_mask
        lo, hi = (np.percentile(wf.image[valid][::max(1, int(valid.sum()) // 1_000_000)],
                                params.stretch_percentiles) if valid.any() else (0.0, 0.0))
        doc = {
            "format": "sonarkit-waterfall", "version": 1, "source": str(input),
            "sonar": data.sonar_name, "frequency_khz": data.frequency_khz, "channels": list(data.channels),
            "pings": {"first": int(fpi[0]), "last": int(fpi[-1]), "count": int(len(fpi)),
                      "file_pings": int(data.n_file_pings)},
            **geo,
            "columns": "column c is centred (c - nadir_col) * pixel_across_m metres from the track, "
                       "negative to port: column 0 is far port, the last far starboard",
            "ping_index": {"description": "source ping (file side-scan ping index) of each row; rows interpolate "
                                          "linearly between pings",
                           "first": float(wf.ping_index[0]), "last": float(wf.ping_index[-1]),
                           "rows_per_ping": float(len(wf.ping_index) / max(len(fpi), 1)),
                           "row_of_ping": [round(float(r), 3) for r in row_of_ping]},
            "nadir_mask": {"png": "nadir_mask.png", "description": "True (255 in the PNG) where there are no data: "
                                                                    "nadir strip, water column, beyond a ping's range",
                           "masked_fraction": float(wf.nadir_mask.mean()), "rle": _rle(wf.nadir_mask)},
            "altitude": {"source": params.altitude_source, "from_file_fraction": float(wf.altitude_from_file.mean()),
                         "first_return_ratio": float(wf.first_return_ratio),
                         "min_m": float(np.min(wf.altitude_m)), "max_m": float(np.max(wf.altitude_m))},
            "images": {"png": "waterfall.png (8-bit, 1..255 data, 0 no data)",
                       "tif": "waterfall.tif (16-bit, 1..65535 data, 0 no data)",
                       "stretch": {"percentiles": list(params.stretch_percentiles), "low": float(lo), "high": float(hi)}},
            "hits": hits,
            "timing_ms": {k: round(v, 3) for k, v in wf.timing_ms.items()},
            "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(params).items()},
        }
        with Staged(out, replace=()) as stage:
            from ..io.image import write_image

            write_image(stage / "waterfall.png", u8)
            write_image(stage / "waterfall.tif", u16)
            write_image(stage / "nadir_mask.png", (wf.nadir_mask.astype(np.uint8) * 255))
            (stage / "waterfall.json").write_text(_dumps(doc) + "\n")
            title = (f"{input.name}: pings {int(fpi[0])}..{int(fpi[-1])}, "
                     f"{'ground' if wf.ground_range else 'slant'} range, "
                     f"{wf.pixel_across_m * 100:.1f} cm x {wf.pixel_along_m * 100:.1f} cm pixels")
            _plot(stage / "waterfall_plot.png", wf, u8, title, hits)
        bar.update(task, advance=1)
    rows, cols = wf.image.shape
    say(f"{input}: {len(fpi)} pings -> {rows} x {cols} waterfall ({'ground' if wf.ground_range else 'slant'} range, "
        f"{wf.pixel_across_m:.4f} m across x {wf.pixel_along_m:.4f} m along) in {time.perf_counter() - t0:.2f} s -> "
        f"{Path(out)}/" + ", ".join(OUTPUTS))
    for h in hits:
        if "row" in h:
            say(f"  hit channel {h['channel']} sample {h['sample']} ping {h['ping']}: row {h['row']:.1f}, "
                f"col {h['col']:.1f} ({h['across_m']:+.2f} m across, {h['along_m']:.2f} m along"
                f"{', in the nadir mask' if h['masked'] else ''})")
    return doc


@sidescan_app.command("waterfall")
def sidescan_waterfall(
    input: Path = typer.Argument(..., help="a side-scan recording: XTF, Lowrance .sl2 / .sl3, Humminbird .DAT / .SON / folder"),
    out: Path = typer.Option(..., "--out", help="output folder"),
    pings: Optional[str] = typer.Option(None, "--pings", help="side-scan pings A:B (0-based, B excluded)"),
    ground_range: bool = typer.Option(True, "--ground-range/--slant-range",
                                      help="slant-range correction to ground range (default) or raw slant range"),
    normalise: str = typer.Option("gain", "--normalise", help="across-track normalisation: gain (empirical) or none"),
    square: bool = typer.Option(True, "--square/--no-square",
                                help="resample along track to square pixels (by speed x time) or keep one row a ping"),
    pixel: Optional[float] = typer.Option(None, "--pixel", help="pixel size in metres (default: the slant sample spacing)"),
):
    """Waterfall of a side-scan recording (XTF, .sl2 / .sl3, Humminbird): PNG, 16-bit TIFF, nadir mask and waterfall.json with the geometry."""
    run_waterfall(input, out, pings=pings, ground_range=ground_range, normalise=normalise, square=square, pixel=pixel)
