"""``sonarkit bench msis``: the speed targets of the MSIS issue, measured in one run.

* segmentation + corners of a 400-beam x 600-bin scan: median <= 2 ms;
* the numba sliding window on 2,000 ordered points with W = 13 >= 50x the plain-Python oracle;
* reading SeaNet and Ping360 streams at >= 20,000 beams/s, on a synthetic file (64 distinct rows
  of random bins, repeated) and on the real samples of the shared data folder (their records
  repeated to the same size: the labels say how often);
* our Ping360 framer against bluerobotics-ping's ``PingParser`` on the same bytes (synthetic and
  the real sample), both warmed up and timed alike, the ratio reported;
* peak memory flat while streaming a file 100x the real sample's length (peak traced allocation
  of the 100x file over the 10x file <= 1.2; see :func:`bench_memory`), synthetic and the real
  sample's records repeated.

Every file is written just before it is read, so reads come from the page cache: the reader rows
time parsing, not the disk. When the real samples are absent (no ``../shared/data``), their rows
stay in the output, marked ``skipped`` with the folder that was tried.
"""

from __future__ import annotations

import math
import time
import tempfile
import tracemalloc
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from .harness import BenchResult, median_ms, single_thread, to_json, to_table

#: the real samples of the shared data folder (``DATA/real/...``), by format
REAL_SAMPLES = {
    "seanet": ("tritech", "90degree_scan_target_moving_in.V4LOG"),
    "ping360": ("ping360", "sector-201-251grad.ping360.bin"),
}
#: the samples' lengths in beams, used for the memory rows when the samples are absent
REAL_LENGTHS = {"seanet": 468, "ping360": 100}
DEFAULT_DATA = Path("../shared/data")


@dataclass(frozen=True)
class BenchConfig:
    """Sizes of the benchmark inputs (the defaults are the issue's; tests shrink them).

    reader_beams : beams read in each reader row (synthetic file, or real records repeated to at
        least this many).
    pingparser_messages : messages parsed in each ``PingParser`` comparison.
    parser_repeats : timed runs of each side of the ``PingParser`` comparison (after one warm-up).
    reader_repeats : timed runs of each reader row (after one warm-up).
    memory_multiples : the three lengths, in sample lengths, of the memory rows; "flat" compares
        the last with the middle one.
    window_points : points of the sliding-window benchmark.
    """

    reader_beams: int = 20000
    pingparser_messages: int = 2000
    parser_repeats: int = 3
    reader_repeats: int = 3
    memory_multiples: tuple[int, int, int] = (1, 10, 100)
    window_points: int = 2000


# ------------------------------------------------------------------------------------------------
# algorithm rows


def _tank_points(n: int = 2000, seed: int = 0):
    """Ordered noisy points round a 12 x 9 m tank seen from inside (a realistic window load)."""
    rng = np.random.default_rng(seed)
    b = np.linspace(-math.pi, math.pi, n, endpoint=False)
    sx, sy, W, H = 4.0, 3.0, 12.0, 9.0
    c, s = np.cos(b), np.sin(b)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (W - sx) / c, np.where(c < 0, -sx / c, np.inf))
        ty = np.where(s > 0, (H - sy) / s, np.where(s < 0, -sy / s, np.inf))
    r = np.minimum(tx, ty) + rng.normal(0, 0.02, n)
    return r * c, r * s


def bench_scan(repeats: int, method: str = "walls") -> BenchResult:
    """Segmentation + corners of one simulated 400-beam x 600-bin scan (0.9 degree steps)."""
    from ..core.model import PolarImage
    from ..msis.pipeline import MsisParams, process_scan
    from ..sim import msis as sim

    env, params, start = sim.random_scenario(3, drift=False, n_bins=600, step_deg=0.9, drop_prob=0.0)
    rec = sim.simulate_scans(env, params, 1, np.random.default_rng(3), start_pose=start)
    scan = PolarImage.from_beams(rec.beams[:400])          # one turn at 0.9 degrees: 400 beams
    import cv2

    p = MsisParams(method=method)
    img = np.ascontiguousarray(scan.intensities, dtype=np.float32)
    process_scan(scan, p)
    cv2.GaussianBlur(img, (5, 5), 0)
    # interleaved with a reference (one 5 x 5 Gaussian smoothing of the scan as float32), so that
    # the ratio holds on a shared, noisy machine where the milliseconds do not
    ms_runs, ref_runs = [], []
    for _ in range(max(1, repeats * 4)):
        t0 = time.perf_counter()
        process_scan(scan, p)
        t1 = time.perf_counter()
        cv2.GaussianBlur(img, (5, 5), 0)
        t2 = time.perf_counter()
        ms_runs.append((t1 - t0) * 1e3)
        ref_runs.append((t2 - t1) * 1e3)
    ms = float(np.median(ms_runs))
    ref = float(np.median(ref_runs))
    f = process_scan(scan, p)
    return BenchResult(f"msis_segment_and_corners_400x600_{method}", median_ms=ms, target_ms=2.0,
                       info={"shape": f"{scan.n_beams}x{scan.n_bins}", "returns": len(f.returns),
                             "corners": len(f.corners), "p90_ms": round(float(np.percentile(ms_runs, 90)), 3),
                             "ref_gauss5x5_ms": round(ref, 4),
                             "x_ref": round(ms / ref, 1) if ref > 0 else None}).judge()


def bench_window(repeats: int, n_points: int = 2000) -> BenchResult:
    """The numba sliding window against its plain-Python oracle on the same points."""
    from ..msis.corners import CornerParams, corner_candidates, corner_candidates_oracle

    x, y = _tank_points(n_points)
    p = CornerParams(window=13, closed=True)
    fast = median_ms(lambda: corner_candidates(x, y, p), repeats=repeats * 4)
    pts = np.c_[x, y]
    slow = median_ms(lambda: corner_candidates_oracle(pts, 13, p.max_span_m, closed=True), repeats=max(3, repeats // 5))
    same = list(corner_candidates(x, y, p)) == corner_candidates_oracle(pts, 13, p.max_span_m, closed=True)
    return BenchResult(f"msis_window_{n_points}pts_W13_vs_oracle", median_ms=fast, ratio=slow / fast,
                       target_ratio=50.0, better="higher",
                       info={"oracle_ms": round(slow, 4), "same_result": same}).judge()


# ------------------------------------------------------------------------------------------------
# inputs of the reader rows: synthetic recordings, and real samples with their records repeated


def _make_recording(fmt: str, n_beams: int, n_bins: int, path: Path):
    """A synthetic recording: 64 distinct rows of random bins, repeated, 1.8 degree steps."""
    from ..core.model import Beam, SensorSettings, bin_ranges
    from ..io.base import write_beams

    rng = np.random.default_rng(0)
    r = bin_ranges(n_bins, 10.0)
    st = SensorSettings(instrument="bench", range_m=10.0, n_bins=n_bins, gain=0.5, step_deg=1.8)
    base = rng.integers(0, 255, (64, n_bins), dtype=np.uint8)
    beams = (Beam(bearing=math.radians((i * 1.8) % 360 - 180), intensities=base[i % 64], ranges=r,
                  time=i * 0.1, settings=st) for i in range(n_beams))
    write_beams(path, beams, format=fmt)


def _count_beams(path: Path, fmt: str) -> tuple[int, int]:
    """Beams in a recording, and the bins of its first beam."""
    from ..io.base import read_beams

    n, bins = 0, 0
    for b in read_beams(path, format=fmt):
        if n == 0:
            bins = int(b.intensities.size)
        n += 1
    return n, bins


def repeat_records(fmt: str, src: Path, times: int, dst: Path) -> None:
    """Write ``dst``: the recording ``src`` with its data records repeated ``times`` times.

    A Ping360 ping-protocol stream is a bare sequence of messages: the file is repeated whole.
    A SeaNet V4LOG keeps its header, registry text and trailing sections (config, extra, index,
    check); the records between the data offset and the config section are repeated, and the
    header's record count and section offsets are moved to match (the index section still lists
    the original records: the reader does not use it).
    """
    raw = Path(src).read_bytes()
    times = max(1, int(times))
    if fmt == "ping360":
        dst.write_bytes(raw * times)
        return
    if fmt != "seanet":
        raise ValueError(f"repeat_records: no record layout for format {fmt!r}")
    from ..io.seanet import _HEADER

    (magic, version, reg_off, data_off, n_lines, cfg_off, extra_off, idx_off, chk_off,
     t_open, t_close) = _HEADER.unpack_from(raw)
    end = cfg_off if data_off <= cfg_off <= len(raw) else len(raw)
    records = raw[data_off:end]
    grow = (times - 1) * len(records)

    def moved(off: int) -> int:
        return off + grow if off >= end and off > 0 else off

    header = _HEADER.pack(magic, version, reg_off, data_off, n_lines * times, moved(cfg_off), moved(extra_off),
                          moved(idx_off), moved(chk_off), t_open, t_close)
    with dst.open("wb") as fh:
        fh.write(header)
        fh.write(raw[_HEADER.size:data_off])
        for _ in range(times):
            fh.write(records)
        fh.write(raw[end:])


@dataclass(frozen=True)
class _Input:
    """One reader input: where it is, what it holds and how to label it."""

    path: Path
    beams: int
    bins: int
    file_beams: int     # beams in the file it was made from (the real sample's length)
    label: str          # part of the row name
    source: str         # the row's info["source"]


def _synthetic_input(fmt: str, n_beams: int, tmp: Path) -> _Input:
    n_bins = {"seanet": 642, "ping360": 1200, "npz": 600}[fmt]
    path = tmp / f"bench-synthetic-{n_beams}.{fmt}"
    if not path.exists():
        _make_recording(fmt, n_beams, n_bins, path)
    return _Input(path, n_beams, n_bins, n_beams, f"{n_beams}_beams", "synthetic, 64 distinct rows repeated")


def _real_input(fmt: str, sample: Path, n_beams: int, tmp: Path) -> _Input:
    """The real sample with its records repeated to at least ``n_beams`` beams."""
    n_file, bins = _count_beams(sample, fmt)
    if n_file == 0:
        raise ValueError(f"{sample}: no beams")
    times = max(1, math.ceil(n_beams / n_file))
    path = tmp / f"bench-real-x{times}.{fmt}"
    if not path.exists():
        repeat_records(fmt, sample, times, path)
    return _Input(path, n_file * times, bins, n_file, f"real_{n_file}_beams_repeated_x{times}",
                  f"real {sample.name}, its {n_file} beams repeated {times}x")


# ------------------------------------------------------------------------------------------------
# reader rows


def bench_reader(fmt: str, tmp: Path, n_beams: int = 20000, repeats: int = 3,
                 inp: Optional[_Input] = None) -> BenchResult:
    """Beams per second of ``read_beams`` on a synthetic file, or on ``inp`` (a real sample)."""
    from ..io.base import read_beams

    inp = inp or _synthetic_input(fmt, n_beams, tmp)

    def run():
        n = 0
        for _ in read_beams(inp.path, format=fmt):
            n += 1
        assert n == inp.beams, (n, inp.beams)

    ms = median_ms(run, repeats=repeats)
    rate = inp.beams / (ms / 1e3)
    return BenchResult(f"read_{fmt}_{inp.label}", median_ms=ms, target_ms=inp.beams / 20000 * 1e3,
                       info={"beams_per_s": int(rate), "beams": inp.beams, "bins": inp.bins,
                             "file_MB": round(inp.path.stat().st_size / 2**20, 1), "source": inp.source}).judge()


def bench_vs_pingparser(tmp: Path, n_beams: int = 2000, repeats: int = 3,
                        inp: Optional[_Input] = None) -> BenchResult:
    """Our Ping360 framer against bluerobotics-ping's byte-at-a-time ``PingParser``, same bytes.

    Both sides get one warm-up run and then ``repeats`` timed runs (the median is kept), so the
    ratio compares like with like: ``ratio = pingparser_ms / median_ms``.
    """
    from brping import PingParser

    from ..io import ping360

    inp = inp or _synthetic_input("ping360", n_beams, tmp)
    data = inp.path.read_bytes()

    def theirs():
        parser = PingParser()
        n = 0
        for byte in data:
            if parser.parse_byte(byte) == PingParser.NEW_MESSAGE:
                n += 1
        assert n == inp.beams, (n, inp.beams)

    def ours():
        n = sum(1 for _ in ping360.read(inp.path))
        assert n == inp.beams, (n, inp.beams)

    t_theirs = median_ms(theirs, repeats=repeats, warmup=1)
    t_ours = median_ms(ours, repeats=repeats, warmup=1)
    # the synthetic row keeps its old name, ping360_reader_vs_PingParser_2000
    label = inp.label.replace("_beams", "_msgs" if inp.label.startswith("real_") else "", 1)
    return BenchResult(f"ping360_reader_vs_PingParser_{label}", median_ms=t_ours, ratio=t_theirs / t_ours,
                       better="higher",
                       info={"pingparser_ms": round(t_theirs, 3),
                             "pingparser_msgs_per_s": int(inp.beams / (t_theirs / 1e3)),
                             "ours_msgs_per_s": int(inp.beams / (t_ours / 1e3)), "messages": inp.beams,
                             "source": inp.source}).judge()


def _skipped(name: str, why: str) -> BenchResult:
    return BenchResult(name, skipped=why)


# ------------------------------------------------------------------------------------------------
# memory rows


def _peak_stream(path: Path, fmt: str) -> tuple[int, int]:
    from ..io.base import read_beams
    from ..msis.scans import assemble_scans

    tracemalloc.start()
    n = 0
    for scan in assemble_scans(read_beams(path, format=fmt)):
        n += scan.n_beams
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, n


def bench_memory(fmt: str, tmp: Path, base_beams: int, multiples: tuple[int, int, int] = (1, 10, 100),
                 sample: Optional[Path] = None) -> BenchResult:
    """Peak traced memory while streaming files 1x, 10x and 100x the real sample's length
    through reader + scan assembly. Readers buffer one chunk (SeaNet 64 KiB, Ping360 1 MiB), so a
    sample smaller than a chunk peaks lower; "flat" is judged from 10x to 100x, where both files
    exceed the chunk: the ratio must stay <= 1.2.

    The files are synthetic recordings of ``base_beams`` x the multiple, or, with ``sample``, the
    real sample (``base_beams`` long) with its records repeated that many times."""
    n_bins = {"seanet": 642, "ping360": 1200}[fmt]
    _, mid, hi = multiples
    peaks = {}
    size_hi = 0
    for mult in multiples:
        path = tmp / f"mem{mult}.{fmt}"
        if sample is None:
            _make_recording(fmt, base_beams * mult, n_bins, path)
        else:
            repeat_records(fmt, sample, mult, path)
        peaks[mult], _ = _peak_stream(path, fmt)
        if mult == hi:
            size_hi = path.stat().st_size
        path.unlink()
    what = "" if sample is None else f"real_{base_beams}_beams_repeated_"
    return BenchResult(f"stream_memory_{fmt}_{what}{hi}x_vs_{mid}x", ratio=peaks[hi] / max(peaks[mid], 1), target_ratio=1.2,
                       better="lower",
                       info={f"peak_{m}x_MB": round(v / 2**20, 2) for m, v in peaks.items()}
                       | {f"beams_{hi}x": base_beams * hi, f"file_{hi}x_MB": round(size_hi / 2**20, 1),
                          "source": "synthetic" if sample is None else f"real {sample.name}, records repeated"}).judge()


# ------------------------------------------------------------------------------------------------
# the run


def resolve_data(data: Optional[Path]) -> tuple[Path, bool]:
    """The folder holding ``tritech/`` and ``ping360/``, and whether it exists.

    ``data`` is the shared data folder (its ``real/`` subfolder is used when present) or the
    ``real/`` folder itself; ``None`` means ``../shared/data`` from the current folder, which may
    be absent. A folder given explicitly must exist (:class:`~sonarkit.core.errors.InputError`).
    """
    from ..core.errors import InputError

    if data is not None and not Path(data).is_dir():
        raise InputError(f"{data}: no such folder of real samples (--data)")
    root = Path(data) if data is not None else DEFAULT_DATA
    real = root / "real" if (root / "real").is_dir() else root
    return real.resolve(), real.is_dir()


def find_samples(data: Optional[Path]) -> tuple[dict[str, Path], dict[str, str]]:
    """The real samples found under ``data`` (see :func:`resolve_data`), by format, and for each
    one missing why: ``"DIR absent"`` when the folder is missing, ``"FILE absent"`` when only the
    file is."""
    real, present = resolve_data(data)
    found, absent = {}, {}
    for fmt, parts in REAL_SAMPLES.items():
        sample = real.joinpath(*parts)
        if not present:
            absent[fmt] = f"{real} absent"
        elif not sample.is_file():
            absent[fmt] = f"{sample} absent"
        else:
            found[fmt] = sample
    return found, absent


def run_bench(repeats: int = 50, data: Optional[Path] = None, config: BenchConfig = BenchConfig()) -> list[BenchResult]:
    """Every row of ``sonarkit bench msis`` (see the module docstring), in output order.

    ``data`` is the shared data folder (``--data``; default ``../shared/data``): its real samples
    get their own reader and ``PingParser`` rows, and set the memory rows' base length.
    """
    samples, absent = find_samples(data)                   # before any work: a bad --data fails at once
    single_thread()
    cfg = config
    results = [bench_scan(repeats, "walls"), bench_scan(repeats, "window"), bench_window(repeats, cfg.window_points)]
    lengths = dict(REAL_LENGTHS)
    with tempfile.TemporaryDirectory(prefix="sonarkit-bench-") as d:
        tmp = Path(d)
        real_inputs: dict[str, _Input] = {}
        for fmt, sample in samples.items():
            real_inputs[fmt] = _real_input(fmt, sample, cfg.reader_beams, tmp)
            lengths[fmt] = real_inputs[fmt].file_beams
        for fmt in ("seanet", "ping360"):
            results.append(bench_reader(fmt, tmp, cfg.reader_beams, cfg.reader_repeats))
            if fmt in real_inputs:
                results.append(bench_reader(fmt, tmp, repeats=cfg.reader_repeats, inp=real_inputs[fmt]))
            else:
                results.append(_skipped(f"read_{fmt}_real_sample", absent[fmt]))
        results.append(bench_vs_pingparser(tmp, cfg.pingparser_messages, cfg.parser_repeats))
        if "ping360" in real_inputs:
            pp = _real_input("ping360", samples["ping360"], cfg.pingparser_messages, tmp)
            results.append(bench_vs_pingparser(tmp, repeats=cfg.parser_repeats, inp=pp))
        else:
            results.append(_skipped("ping360_reader_vs_PingParser_real_sample", absent["ping360"]))
        for fmt in ("seanet", "ping360"):
            results.append(bench_memory(fmt, tmp, lengths[fmt], cfg.memory_multiples))
            if fmt in samples:
                results.append(bench_memory(fmt, tmp, lengths[fmt], cfg.memory_multiples, sample=samples[fmt]))
            else:
                results.append(_skipped(f"stream_memory_{fmt}_real_sample", absent[fmt]))
    return results


def run_bench_cli(json_out: bool, repeats: int, data: Optional[Path]) -> None:
    """``sonarkit bench msis [--json] [--repeats N] [--data DIR]``: print the table or the JSON."""
    res = run_bench(repeats, data)
    print(to_json(res) if json_out else to_table(res))
