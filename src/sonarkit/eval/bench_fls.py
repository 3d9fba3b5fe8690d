"""``bench fls``: document E's whole-frame classification on one core.

Frames of the document's size (1024 bearings x 461 range bins, a BlueView 450X at 90 m) are
simulated (:mod:`sonarkit.sim.fls`, the four sites, 30 % with modem and 30 % with pulse noise so
that the interference paths are timed too) and a model is trained on other simulated frames before
any timing. Each frame is classified whole (smoothing, background, pulse and modem detection and
marking, the ground fit, the mixture and the obstacles); the row reports the median time a frame
against the issue's 25 ms, and the median share of each stage. A second row reports the frames the
chain found modem noise in alone (the modem's pattern is taken out of them, about 7 ms more; the
issue's 25 ms is asked of the median frame, so that row is not judged). A third row times the smoothing
alone as the run's reference (a 5 x 5 Gaussian of one frame), so that a slower machine shows as
a larger reference too.
"""

from __future__ import annotations

import time

import numpy as np

from .harness import BenchResult, median_ms, single_thread

FRAME_MS_TARGET = 25.0


def run_bench(repeats: int = 3, n_frames: int = 24, n_train: int = 60, seed: int = 0, model=None) -> list:
    """The rows (see the module docstring)."""
    from ..fls.background import smooth
    from ..fls.pipeline import classify_frame
    from ..fls.train import train_model
    from ..sim.fls import simulate_set

    single_thread()
    if model is None:
        tf, tt = simulate_set(n_train, seed=seed + 1000, modem_rate=0.3, pulse_rate=0.3, exact_rates=True)
        model = train_model(tf, [t["labels"] for t in tt])
    frames, _ = simulate_set(n_frames, seed=seed, modem_rate=0.3, pulse_rate=0.3, exact_rates=True)
    classify_frame(frames[0], model)                   # warm caches (remap tables, numba)
    per = []
    per_modem = []
    shares = {}
    for _ in range(max(1, repeats)):
        for f in frames:
            t0 = time.perf_counter()
            r = classify_frame(f, model)
            dt = time.perf_counter() - t0
            per.append(dt * 1e3)
            if r.modem:
                per_modem.append(dt * 1e3)
            for k, v in r.timings.items():
                shares.setdefault(k, []).append(v / dt)
    ms = float(np.median(per))
    ref = median_ms(lambda: smooth(frames[0].polar), repeats=20)
    info = {"frames": len(frames), "shape": "x".join(map(str, frames[0].polar.shape)),
            "p90_ms": round(float(np.percentile(per, 90)), 2)}
    info.update({f"share_{k}": round(float(np.median(v)), 3) for k, v in shares.items()})
    n_modem = len(per_modem) // max(1, repeats)
    modem_row = BenchResult("fls_classify_modem_frame", median_ms=float(np.median(per_modem)) if per_modem else None,
                            skipped=None if per_modem else "no frame with modem noise found",
                            info={"frames": n_modem, "what": "the frames the chain found modem noise in"})
    return [BenchResult("fls_classify_frame", median_ms=ms, target_ms=FRAME_MS_TARGET, info=info).judge(), modem_row,
            BenchResult("fls_reference_smooth_5x5", median_ms=ref, ratio=ms / ref if ref > 0 else None,
                        info={"what": "the frame's time as a multiple of one 5x5 Gaussian smoothing"})]
