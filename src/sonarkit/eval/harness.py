"""The benchmark harness every ``sonarkit bench NAME`` uses.

A benchmark result is one row of ``{"benchmarks": [...]}``:
``name, median_ms, target_ms, ratio, target_ratio, met`` (``None`` where a field does not apply)
plus ``better`` ("lower"/"higher": which way ``ratio`` should go), ``skipped`` (why a row could
not be measured, e.g. ``"../shared/data/real absent"``; ``None`` for a measured row) and free-form
``info``. A skipped row stays in the output, with no figures and ``met`` ``None``.
Timings run single-threaded (numba and OpenCV set to one thread) and report the median of
repeated runs, after a warm-up call (numba compiles once, with ``cache=True``).
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Optional


def single_thread() -> None:
    """One core: numba and OpenCV to a single thread (BLAS is not on the hot paths measured)."""
    try:
        import numba

        numba.set_num_threads(1)
    except Exception:  # pragma: no cover - numba without threading layer
        pass
    try:
        import cv2

        cv2.setNumThreads(1)
    except Exception:  # pragma: no cover
        pass


def median_ms(fn: Callable[[], object], repeats: int = 20, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeats`` runs, after ``warmup`` untimed runs."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return float(statistics.median(ts))


@dataclass
class BenchResult:
    """One benchmark row; :meth:`judge` sets ``met`` from the targets that apply."""

    name: str
    median_ms: Optional[float] = None
    target_ms: Optional[float] = None
    ratio: Optional[float] = None
    target_ratio: Optional[float] = None
    met: Optional[bool] = None
    better: Optional[str] = None
    skipped: Optional[str] = None
    info: dict = field(default_factory=dict)

    def judge(self) -> "BenchResult":
        """Set ``met``: every target given is met (``None`` when no target applies or the row was skipped)."""
        if self.skipped is not None:
            self.met = None
            return self
        ok = []
        if self.target_ms is not None and self.median_ms is not None:
            ok.append(self.median_ms <= self.target_ms)
        if self.target_ratio is not None and self.ratio is not None:
            ok.append(self.ratio >= self.target_ratio if self.better == "higher" else self.ratio <= self.target_ratio)
        self.met = all(ok) if ok else None
        return self


def _r(v, nd=3):
    return None if v is None else round(float(v), nd)


def pct(v) -> str:
    """A share (0 to 1) as the evaluation tables print it: ``"12.3 %"``, ``"n/a"`` for None or NaN."""
    return "n/a" if v is None or v != v else f"{100 * v:.1f} %"


def to_json(results: list[BenchResult]) -> str:
    """``{"benchmarks": [row, ...]}``, times and ratios rounded to 4 decimals."""
    rows = []
    for r in results:
        d = asdict(r)
        for k in ("median_ms", "target_ms", "ratio", "target_ratio"):
            d[k] = _r(d[k], 4)
        rows.append(d)
    return json.dumps({"benchmarks": rows}, indent=1)


def to_table(results: list[BenchResult]) -> str:
    """The rows as a rich table (plain text, 160 columns); a skipped row says ``skipped: WHY``."""
    from io import StringIO

    from rich.console import Console
    from rich.table import Table

    t = Table(title="benchmarks (one core)")
    t.add_column("name", overflow="fold")
    for c in ("median ms", "target ms", "ratio", "target ratio", "met", "info"):
        t.add_column(c)
    for r in results:
        t.add_row(r.name, f"{r.median_ms:.3f}" if r.median_ms is not None else "-",
                  f"{r.target_ms:g}" if r.target_ms is not None else "-",
                  f"{r.ratio:.2f}" if r.ratio is not None else "-",
                  (("≥" if r.better == "higher" else "≤") + f"{r.target_ratio:g}") if r.target_ratio is not None else "-",
                  "skipped" if r.skipped is not None else {True: "yes", False: "NO", None: "-"}[r.met],
                  f"skipped: {r.skipped}" if r.skipped is not None
                  else ", ".join(f"{k}={v}" for k, v in r.info.items()))
    buf = StringIO()
    Console(file=buf, width=160).print(t)
    return buf.getvalue()
