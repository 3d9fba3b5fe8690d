"""The onset detector (the bed as the leading edge of an extended return) and the Lowrance sample."""

import numpy as np
import pytest

from conftest import real_file
from sonarkit.core.traces import EchoTraces
from sonarkit.echo.onset import OnsetParams, bed_onset, estimate_onsets
from sonarkit.echo.track import TrackParams, track


def _extended(P, bed, dr=0.0025, n=1600, seed=0, weed=None):
    """Pings over a noisy water column (level 120) whose bed is the onset of a long return (level
    170, decaying slowly), like the Lowrance sample; ``weed``: a thin bright streak above the bed."""
    rng = np.random.default_rng(seed)
    r = (np.arange(n) + 0.5) * dr
    S = np.empty((P, n))
    for i in range(P):
        b = bed[i]
        v = 120 + 55 * (r >= b) * np.exp(-np.clip(r - b, 0, None) / 2.0)
        if weed is not None:
            v += 50 * (np.abs(r - weed[i]) < 0.02)
        S[i] = v + rng.normal(0, 12, n)
    return EchoTraces(np.clip(S, 0, 255).astype(np.uint8), None, dr, None, np.arange(P) * 0.1, None, None, None)


def test_onset_finds_the_leading_edge_of_an_extended_return_and_not_a_thin_streak():
    P = 60
    bed = 1.0 + 0.3 * np.sin(np.arange(P) / 10)
    weed = bed - 0.45
    tr = _extended(P, bed, weed=weed)
    b = estimate_onsets(tr)
    ok = np.isfinite(b.range_m)
    assert ok.mean() > 0.9
    err = np.abs(b.range_m[ok] - bed[ok])
    assert np.median(err) < 0.03                       # at the edge, not in the plateau
    assert np.mean(np.abs(b.range_m[ok] - weed[ok]) < 0.1) < 0.1
    # one trace alone gives the same
    r, step, conf, cr, ca = bed_onset(tr.samples[5], tr.sample_m[5])
    assert abs(r - b.range_m[5]) < 1e-9 and step > 0 and 0 <= conf <= 1 and len(cr) == len(ca) >= 1


def test_onset_finds_nothing_in_a_flat_trace():
    rng = np.random.default_rng(1)
    tr = EchoTraces(rng.normal(120, 10, (5, 800)).clip(0, 255).astype(np.uint8), None, 0.005, None, np.arange(5),
                    None, None, None)
    b = estimate_onsets(tr, OnsetParams(min_step_k=3.0))
    assert np.isnan(b.range_m).all()


def test_auto_detector_chooses_the_onset_for_extended_returns_and_the_peak_for_peaked_ones():
    P = 120
    bed = 1.2 + 0.2 * np.sin(np.arange(P) / 15)
    tr = _extended(P, bed)
    res = track(tr)
    assert res.detector == "onset"
    ok = np.isfinite(res.range_m)
    assert ok.mean() > 0.8 and np.median(np.abs(res.range_m[ok] - bed[ok])) < 0.03
    # a peaked echo above a quiet water column: the document's chain is kept
    rng = np.random.default_rng(2)
    dr, n = 0.01, 500
    r = (np.arange(n) + 0.5) * dr
    S = np.array([20 + 200 * np.exp(-0.5 * ((r - b) / 0.03) ** 2) + rng.normal(0, 3, n) for b in bed])
    pk = EchoTraces(S.clip(0, 255), None, dr, None, np.arange(P), None, None, None)
    res = track(pk)
    assert res.detector == "peak"
    assert np.median(np.abs(res.range_m - bed)) < 0.02
    with pytest.raises(ValueError, match="detector"):
        track(pk, TrackParams(detector="sideways"))


# median |ours - unit| per channel, target 0.10 m, met on all three (measured 9.6, 7.4 and 9.0 cm);
# under the weed canopies (pings 125-175, 275-325 of primary) ours still sits on the canopy's top
# where it finds a bed there (median 0.37 m above the unit's bed); the 0.8 m onset window finds
# fewer beds there rather than the canopy -- found share asserted as measured (74-77 %, DownScan 60 %)
TARGET_M = {"primary": 0.10, "secondary": 0.10, "downscan": 0.10}
FOUND = {"primary": 0.7, "secondary": 0.7, "downscan": 0.55}


@pytest.mark.parametrize("channel", ["primary", "secondary", "downscan"])
def test_depth_on_the_lowrance_sample_follows_the_units_depth(tmp_path, capsys, channel):
    import csv

    from clihelp import run
    from scipy.ndimage import median_filter

    sl2 = real_file("lowrance", "example.sl2")
    code, out, err = run(["echo", "depth", str(sl2), "--out", str(tmp_path / "o"), "--channel", channel], capsys)
    assert code == 0, err
    assert "onset detector" in out
    rows = list(csv.DictReader(open(tmp_path / "o" / "depth.csv")))
    d = np.array([float(r["depth_m"]) if r["depth_m"] else np.nan for r in rows])
    u = np.array([float(r["unit_depth_m"]) if r["unit_depth_m"] else np.nan for r in rows])
    sc = np.abs(u - median_filter(np.nan_to_num(u), 11)) < 0.3
    ok = sc & np.isfinite(d)
    assert ok.sum() >= FOUND[channel] * sc.sum()      # was 0.2-45 % with the peak chain
    assert np.median(np.abs(d[ok] - u[ok])) <= TARGET_M[channel]   # was 0.24-0.31 m
    assert np.sum(ok & (d > 1.6 * u)) == 0            # never on the double (DownScan's start was)
    if channel == "downscan":
        # pings 590-653: a canopy from within the ring-down, nothing clearly above the noise; the
        # path must not jump to the noise at ~3 m there
        assert np.nansum(d[590:] > 1.6 * np.nanmedian(u[590:])) == 0


def test_auto_takes_the_onset_of_a_return_metres_long_even_when_the_peaks_are_found():
    """A bed whose return stays bright over metres (real SL3 logs of an HDS unit at 11 m: a 3.9 m
    plateau): the peak chain finds a maximum on every ping, anywhere in the plateau; the auto
    detector measures the return's length and takes its leading edge."""
    from sonarkit.echo.track import return_length

    P, dr, n = 150, 0.02, 1500
    rng = np.random.default_rng(4)
    bed = 11.0 + 0.1 * np.sin(np.arange(P) / 20)
    r = (np.arange(n) + 0.5) * dr
    S = np.empty((P, n))
    for i in range(P):
        hot = 11.5 + 2.0 * rng.random()                     # the plateau's maximum wanders in it
        S[i] = 60 + 90 * ((r >= bed[i]) & (r < bed[i] + 4.0)) + 25 * np.exp(-0.5 * ((r - hot) / 0.05) ** 2)
        S[i] += rng.normal(0, 4, n)
    tr = EchoTraces(np.clip(S, 0, 255).astype(np.uint8), None, dr, None, np.arange(P) * 0.2, None, None, None)
    peak = track(tr, TrackParams(detector="peak"))
    assert np.isfinite(peak.range_m).mean() > 0.9 and np.nanmedian(peak.range_m - bed) > 0.4   # in the plateau
    auto = track(tr)
    assert auto.detector == "onset"
    ok = np.isfinite(auto.range_m)
    assert ok.mean() > 0.8 and np.median(np.abs(auto.range_m[ok] - bed[ok])) < 0.05
    assert 3.5 < return_length(tr, auto.range_m) < 4.5
    # the same plateau 0.5 m long is an ordinary return: the peak chain is kept
    S2 = np.where((r[None, :] >= bed[:, None] + 0.5), 60.0, S) + rng.normal(0, 4, (P, n))
    short = EchoTraces(np.clip(S2, 0, 255).astype(np.uint8), None, dr, None, np.arange(P) * 0.2, None, None, None)
    assert return_length(short, track(short, TrackParams(detector="onset")).range_m) < 0.7
    assert track(short).detector == "peak"


def test_a_faint_line_at_half_the_beds_range_does_not_make_the_bed_its_double():
    """A bright bed at 11 m, a faint line at 5.6 m (a calibration rig's, near half its range) and a
    bright near field at 0.5-3 m, as in real 146 m-range SL3 logs: the bed is no double of the
    faint line (a double is weaker than its first echo), so the path stays on it. (This scene the
    old rule also tracks; the real logs' failure is in the README: the rule is checked directly.)"""
    from sonarkit.echo.track import _multiples

    P, dr, n = 120, 0.047, 3000
    rng = np.random.default_rng(8)
    r = (np.arange(n) + 0.5) * dr
    bed = 11.0 + 0.05 * np.sin(np.arange(P) / 15)
    S = np.empty((P, n))
    for i in range(P):
        v = 100 + 40 * ((r > 0.5) & (r < 3.0)) + 12 * (np.abs(r - 5.6) < 0.1)
        v += 45 * ((r >= bed[i]) & (r < bed[i] + 3.0)) + 20 * ((r >= 2 * bed[i]) & (r < 2 * bed[i] + 2.0))
        S[i] = v + rng.normal(0, 4, n)
    tr = EchoTraces(np.clip(S, 0, 255).astype(np.uint8), None, dr, None, np.arange(P) * 0.2, None, None, None)
    res = track(tr, TrackParams(detector="onset"))
    ok = np.isfinite(res.range_m)
    assert ok.mean() > 0.85 and np.median(np.abs(res.range_m[ok] - bed[ok])) < 0.1
    # the rule itself: 11 m is no double of the faint 5.6 m line; 22 m stays 11 m's double
    cr = np.array([[5.6, 11.0, 22.0]])
    ca = np.array([[10.0, 40.0, 20.0]])
    assert _multiples(cr, 0.12).tolist() == [[False, True, True]]
    assert _multiples(cr, 0.12, ca, 0.5).tolist() == [[False, False, True]]      # 22 m: 11 m's double
