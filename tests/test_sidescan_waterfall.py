"""Waterfall formation (``sonarkit.sidescan.waterfall``) and ``sonarkit sidescan waterfall``.

Synthetic pings with a known geometry check each step against numbers worked out by hand; the real
sample (``../shared/data/real/xtf/scotsman-iver2.xtf``, its wreck at starboard sample 138 of ping
281 per its ``.hits`` file) checks the chain end to end.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import real_file
from sonarkit.cli import main
from sonarkit.core.errors import InputError
from sonarkit.io.image import read_image
from sonarkit.io.xtf import SidescanPings
from sonarkit.sidescan.waterfall import (BottomTrack, WaterfallParams, along_track_positions, bench_waterfall,
                                         bottom_track, choose_altitude, nadir_mask, normalise_gain,
                                         resample_along_track, slant_to_ground, source_to_waterfall, unhold,
                                         waterfall_from_pings, waterfall_from_xtf)

WATER = 60000            # water-column samples of the synthetic pings: any leak shows


def make_pings(altitude, n=600, R=30.0, seed=0, speed=1.5, dt=0.1, water=WATER, targets=(), file_altitude=None,
               blank=8, port_far_first=True) -> SidescanPings:
    """Synthetic pings over a flat seabed: sample k (centre (k + 0.5) dr, dr = R / n) holds
    ``water`` in the water column (s < h) and a speckled return ~ 3000 (h / s) beyond it; the
    first ``blank`` samples are a saturated transmit pulse. ``targets``: (side, sample, ping, value)
    with side 0 port / 1 starboard and the sample index as stored (port far first)."""
    rng = np.random.default_rng(seed)
    h = np.asarray(altitude, dtype=float)
    P = len(h)
    s = (np.arange(n) + 0.5) * R / n
    sides = []
    for _ in range(2):
        a = 3000.0 * (h[:, None] / np.maximum(s[None, :], 1e-3)) * rng.exponential(1.0, (P, n))
        a = np.where(s[None, :] < h[:, None], water, a)
        a[:, :blank] = 65535
        sides.append(np.clip(a, 0, 65535).astype(np.uint16))
    port, stbd = sides
    for side, k, p, v in targets:
        if side == 0:
            port[p, (n - 1 - k) if port_far_first else k] = v
        else:
            stbd[p, k] = v
    nan = np.full(P, np.nan)
    return SidescanPings(
        port=port, starboard=stbd, n_port=np.full(P, n), n_starboard=np.full(P, n), slant_range_m=np.full(P, R),
        slant_range_starboard_m=np.full(P, R), range_start_m=np.zeros(P), time_s=1e9 + dt * np.arange(P),
        x=nan, y=nan, nav_units="metres", heading_deg=nan,
        altitude_m=h.copy() if file_altitude is None else np.asarray(file_altitude, dtype=float),
        speed_mps=np.full(P, speed), pitch_deg=np.zeros(P), roll_deg=np.zeros(P), depth_m=nan,
        sound_velocity=np.full(P, 750.0), frequency_khz=600.0, ping_number=np.arange(P),
        file_ping_index=np.arange(P), offsets=np.zeros(P, np.int64), source=Path("synthetic"),
        port_far_first=port_far_first, channels=(0, 1), n_file_pings=P)


# ------------------------------------------------------------------------------- slant -> ground


def test_slant_to_ground_against_the_hand_computed_geometry():
    """Altitude 5 m: a target at slant 13 m is at ground sqrt(13^2 - 5^2) = 12 m."""
    n, R = 300, 30.0                                    # dr = 0.1 m, centres 0.05, 0.15, ...
    centres = (np.arange(n) + 0.5) * R / n
    ramp = np.tile(centres, (2, 1))                     # a channel whose value is its slant range
    g, ok = slant_to_ground(ramp, R, 5.0, 5, 24.0)      # ground bins centred 2.4, 7.2, 12.0, 16.8, 21.6 m
    expect = np.sqrt(np.array([2.4, 7.2, 12.0, 16.8, 21.6]) ** 2 + 25.0)
    np.testing.assert_allclose(g[0], expect, atol=2e-4)
    assert g[0, 2] == pytest.approx(13.0, abs=2e-4) and ok.all()
    # a point target in the sample spanning 13.0 m lands in the ground bin holding 12 m
    spike = np.zeros((1, n))
    spike[0, 130] = 1.0                                 # spans 13.0 .. 13.1 m, centre 13.05
    g, ok = slant_to_ground(spike, R, 5.0, 240, 24.0)   # 0.1 m ground bins
    j = int(np.argmax(g[0]))
    assert (j + 0.5) * 0.1 == pytest.approx(math.sqrt(13.05 ** 2 - 25.0), abs=0.1)
    assert abs((j + 0.5) * 0.1 - 12.0) < 0.2
    # per ping, the resampling is np.interp of the ping at s = sqrt(g^2 + h^2)
    rng = np.random.default_rng(2)
    ch = rng.random((4, n)).astype(np.float32)
    h = np.array([2.0, 5.0, 7.5, 11.0])
    g, ok = slant_to_ground(ch, R, h, 200, 28.0)
    gc = (np.arange(200) + 0.5) * 28.0 / 200
    for p in range(4):
        s = np.sqrt(gc ** 2 + h[p] ** 2)
        want = np.interp(s, centres, ch[p])
        inside = s <= R
        np.testing.assert_allclose(g[p][inside], want[inside], atol=1e-4)
        assert np.array_equal(ok[p], inside) and (g[p][~inside] == 0).all()


def test_slant_to_ground_with_zero_altitude_is_the_slant_grid():
    ch = np.arange(12, dtype=np.float32).reshape(1, 12)
    g, ok = slant_to_ground(ch, 12.0, 0.0, 12, 12.0)
    np.testing.assert_allclose(g[0], ch[0], atol=1e-5)
    assert ok.all()
    g, ok = slant_to_ground(ch, 12.0, np.nan, 12, 12.0)  # unknown altitude: nothing valid
    assert not ok.any() and (g == 0).all()


def test_nadir_mask_covers_the_water_column():
    h = np.array([5.0, 8.0])
    m = nadir_mask(h, 0.1, 300, 0.1, ground_range=False, margin_samples=0)
    x = (np.arange(300) + 0.5) * 0.1
    assert np.array_equal(m[0], x < 5.0) and np.array_equal(m[1], x < 8.0)
    # ground range: the first two samples after the bottom, sqrt((h + 2 dr)^2 - h^2) of ground
    m = nadir_mask(h, 0.1, 300, 0.1, ground_range=True, margin_samples=2)
    lim = np.sqrt((h + 0.2) ** 2 - h ** 2)
    assert np.array_equal(m[0], x < lim[0]) and np.array_equal(m[1], x < lim[1])
    # a first return later than the altitude widens it
    m = nadir_mask(h, 0.1, 300, 0.1, ground_range=True, first_return_m=h * 1.2, margin_samples=0)
    assert np.array_equal(m[0], x < math.sqrt(6.0 ** 2 - 25.0))
    assert nadir_mask(np.array([np.nan]), 0.1, 10, 0.1).all()


@pytest.mark.parametrize("ground", [True, False])
def test_no_valid_pixel_holds_the_water_column(ground):
    """The water column (s < h) never reaches a valid pixel, through every step."""
    P = 120
    h = 6.0 + 1.5 * np.sin(np.arange(P) / 15.0)
    pings = make_pings(h, seed=4)
    for params in (WaterfallParams(normalise="none", square=False), WaterfallParams(normalise="none", square=True),
                   WaterfallParams(square=True)):
        wf = waterfall_from_pings(pings, ground_range=ground, params=params)
        valid = ~wf.nadir_mask
        assert valid.mean() > 0.5
        assert (wf.image[wf.nadir_mask] == 0).all()
        if params.normalise == "none":
            assert wf.image[valid].max() < WATER / 2        # seabed returns stay below 3000 x (h/s) x speckle
        if not ground:
            # slant range of every column; each row's altitude
            x = np.abs(np.arange(wf.image.shape[1]) - wf.nadir_col) * wf.pixel_across_m
            hr = np.interp(wf.ping_index, np.arange(P), wf.altitude_m)
            assert not (valid & (x[None, :] < hr[:, None])).any()
        u8 = wf.to_uint8()
        assert (u8[wf.nadir_mask] == 0).all() and (u8[valid] >= 1).all()
    # the nadir strip sits in the middle: port columns to the left, starboard to the right
    c = int(wf.nadir_col)
    assert wf.nadir_mask[:, c].all() and wf.nadir_mask[:, c + 1].all()


# ------------------------------------------------------------------------------- bottom tracking


def test_bottom_tracking_follows_a_known_altitude_profile():
    P, n, R = 400, 1000, 30.0
    dr = R / n
    h = 7.0 + 2.5 * np.sin(2 * np.pi * np.arange(P) / 250.0)
    pings = make_pings(h, n=n, R=R, water=150, seed=5)
    rng = np.random.default_rng(6)
    # the water column is noisy, and a school of fish crosses it at 3 m for a few pings
    for arr in (pings.port, pings.starboard):
        arr[:] = np.where(arr == 150, rng.exponential(150.0, arr.shape), arr).astype(np.uint16)
    fish = np.arange(200, 204)
    k = int(3.0 / dr)
    pings.starboard[fish, k:k + 10] = 40000
    pings.port[fish, n - 1 - k - 10:n - 1 - k] = 40000
    tr = bottom_track(pings.port, pings.starboard, R, 0.0)
    assert isinstance(tr, BottomTrack) and tr.altitude_m.shape == (P,)
    err = np.abs(tr.altitude_m - h)
    assert np.median(err) < 2 * dr and err.max() < 6 * dr, (np.median(err), err.max())
    # the fish were picked by the raw detector and rejected along track
    assert (np.abs(tr.raw_m[fish] - 3.0) < 0.5).all() and not tr.accepted[fish].any()
    assert tr.accepted.mean() > 0.95
    np.testing.assert_allclose(tr.samples, tr.altitude_m / dr - 0.5)
    # without a seabed (pure noise) nothing is picked
    flat = np.random.default_rng(1).exponential(100.0, (20, n)).astype(np.uint16)
    assert np.isnan(bottom_track(flat, flat, R).raw_m).all()


def test_the_file_altitude_is_used_where_valid_and_the_track_where_it_is_wrong():
    P = 300
    h = 6.0 + np.sin(np.arange(P) / 30.0)
    f = h.copy()
    f[10:15] = np.nan                    # missing
    f[100] = 0.0                         # the reader makes 0 NaN; a 0 here is wrong too
    f[200:203] = 25.0                    # wrong
    pings = make_pings(h, file_altitude=f, seed=8, water=150)
    tr = bottom_track(pings.port, pings.starboard, 30.0)
    ch = choose_altitude(f, tr, np.zeros(P), WaterfallParams(unhold=False))
    bad = np.zeros(P, bool)
    bad[10:15] = bad[100] = bad[200:203] = True
    assert not ch.from_file[bad].any() and ch.from_file[~bad].mean() > 0.97
    assert np.abs(ch.altitude_m - h).max() < 0.15
    assert 0.97 < ch.first_return_ratio < 1.03
    only_track = choose_altitude(f, tr, None, WaterfallParams(altitude_source="track"))
    assert not only_track.from_file.any()
    # pitch: the fan's nearest seabed is h / cos(pitch)
    pc = choose_altitude(np.full(P, 6.0), BottomTrack(np.full(P, 6.0 / math.cos(math.radians(20))), np.full(P, 7.0),
                                                      np.ones(P, bool), np.zeros(P)), np.full(P, 20.0))
    np.testing.assert_allclose(pc.altitude_m, 6.0 / math.cos(math.radians(20)))
    # a sample-and-hold altimeter is interpolated between its updates
    np.testing.assert_allclose(unhold([4.0, 4.0, 4.0, 4.0, 6.0, 6.0]), [4.0, 4.5, 5.0, 5.5, 6.0, 6.0])


# --------------------------------------------------------------------------------- normalisation


def test_gain_normalisation_flattens_an_across_track_gain():
    rng = np.random.default_rng(9)
    P, C = 400, 300
    c = np.arange(C)
    gain = 1.0 + 6.0 * np.exp(-c / 60.0) + 0.5 * np.sin(c / 20.0)       # beam pattern and range loss
    img = (gain[None, :] * rng.exponential(1.0, (P, C))).astype(np.float32)
    nodata = np.zeros((P, C), bool)
    nodata[:, :20] = True
    nodata[150:170, 100:140] = True
    img[nodata] = 999.0                                                   # must not enter the gain
    before = np.array([img[~nodata[:, j], j].mean() for j in range(20, C)])
    out = normalise_gain(img, nodata)
    after = np.array([out[~nodata[:, j], j].mean() for j in range(20, C)])
    assert before.std() / before.mean() > 0.5
    np.testing.assert_allclose(after, 1.0, atol=1e-4)                     # whole file: exactly flat
    assert (out[nodata] == 0).all()
    # a gain that changes along track: the running window follows it, the whole-file one cannot
    img2 = img.copy()
    img2[200:] *= 3.0
    win = normalise_gain(img2, nodata, window=51)
    whole = normalise_gain(img2, nodata)
    top = np.array([win[:150, j][~nodata[:150, j]].mean() for j in range(20, C)])
    bot = np.array([win[250:, j][~nodata[250:, j]].mean() for j in range(20, C)])
    assert abs(top.mean() - 1) < 0.05 and abs(bot.mean() - 1) < 0.05
    assert abs(whole[250:, 20:].mean() - whole[:150, 20:].mean()) > 0.8
    med = normalise_gain(img, nodata, stat="median")
    np.testing.assert_allclose(np.median(med[:, 60]), 1.0, atol=1e-3)


# ------------------------------------------------------------------------------------ along track


def test_square_pixels_from_a_known_speed():
    """101 pings 0.1 s apart at 2 m/s: 20 m of track; 0.05 m pixels give floor(20 / 0.05) + 1 rows."""
    P = 101
    pos, used = along_track_positions(1e9 + 0.1 * np.arange(P), np.full(P, 2.0), n=P)
    assert used == "speed"
    np.testing.assert_allclose(pos, 0.2 * np.arange(P), atol=1e-6)
    img = np.tile(np.arange(P, dtype=np.float32)[:, None], (1, 3))
    out, m, fi, along = resample_along_track(img, np.zeros(img.shape, bool), pos, 0.05)
    assert out.shape == (401, 3) and not m.any()
    np.testing.assert_allclose(fi, np.arange(401) / 4.0, atol=1e-6)                # 4 rows a ping
    np.testing.assert_allclose(out[:, 0], fi, atol=1e-5)                  # linear between pings
    # the same through the chain, with the pixel from the sample spacing (30 m / 600)
    pings = make_pings(np.full(P, 5.0), speed=2.0, dt=0.1)
    wf = waterfall_from_pings(pings)
    assert wf.square and wf.pixel_along_m == wf.pixel_across_m == pytest.approx(0.05)
    assert wf.image.shape[0] == 401 and wf.along_source == "speed"
    np.testing.assert_allclose(wf.ping_index[::4], np.arange(P), atol=1e-5)
    flat = waterfall_from_pings(pings, params=WaterfallParams(square=False))
    assert flat.image.shape[0] == P and flat.pixel_along_m == pytest.approx(0.2)
    # navigation instead of speed; a fix repeated over pings is spread over them
    x = np.repeat(0.4 * np.arange(51), 2)[:P]
    pos, used = along_track_positions(None, None, x, np.zeros(P), "metres", n=P, source="nav")
    assert used == "nav" and pos[-1] == pytest.approx(0.4 * 50, abs=1e-6) and (np.diff(pos) > 0).all()
    # no speed, no navigation: document C's 1.5 m/s
    pos, used = along_track_positions(1e9 + 0.1 * np.arange(P), np.full(P, np.nan), n=P)
    assert used == "default speed" and pos[-1] == pytest.approx(15.0)
    with pytest.raises(InputError):
        resample_along_track(img, np.zeros(img.shape, bool), pos, 1e-6, max_rows=1000)


def test_source_positions_map_onto_their_targets():
    P = 80
    h = np.full(P, 5.0)
    targets = [(1, 300, 40, 65535), (0, 200, 20, 65535)]           # starboard sample 300, port sample 200
    pings = make_pings(h, targets=targets, seed=11, water=0)
    for ground in (True, False):
        wf = waterfall_from_pings(pings, ground_range=ground, params=WaterfallParams(normalise="none", square=False))
        for side, k, p, _ in targets:
            pt = source_to_waterfall(wf, side, k, p)
            row, col = pt
            r, c = np.unravel_index(np.argmax(np.where(np.abs(np.arange(P) - p)[:, None] < 1, wf.image, 0)),
                                    wf.image.shape)
            assert r == p and abs(c - col) <= 1.0, (ground, side, c, col)
            # sample 300 of 600 over 30 m: slant (300 + 0.5) x 0.05 = 15.025 m
            if side == 1:
                assert pt.slant_range_m == pytest.approx(15.025)
                assert pt.ground_range_m == pytest.approx(math.sqrt(15.025 ** 2 - 25))
        assert source_to_waterfall(wf, "starboard", 50, 10).in_water_column      # 2.55 m < 5 m
    with pytest.raises(ValueError):
        source_to_waterfall(wf, 3, 10, 10)


# ------------------------------------------------------------------------------------ real sample


@pytest.fixture(scope="module")
def sample():
    return real_file("xtf", "scotsman-iver2.xtf")


@pytest.fixture(scope="module")
def real_wf(sample):
    return waterfall_from_xtf(sample)


def test_the_real_waterfall_and_its_wreck(real_wf, sample):
    wf = real_wf
    assert wf.image.dtype == np.float32 and wf.nadir_mask.shape == wf.image.shape
    assert wf.pixel_across_m == pytest.approx(29.9835 / 1024, rel=1e-4) and wf.pixel_along_m == wf.pixel_across_m
    rows, cols = wf.image.shape
    assert cols == 2 * wf.n_side and wf.nadir_col == wf.n_side - 0.5
    assert 3000 < rows < 4200                                  # ~105 m of track at 1.7-2.2 m/s
    assert 0.08 < wf.nadir_mask.mean() < 0.25
    assert wf.altitude_from_file.mean() > 0.9 and 1.0 < wf.first_return_ratio < 1.3
    for k in ("read", "bottom_track", "slant_to_ground", "normalise", "along_track", "total"):
        assert wf.timing_ms[k] >= 0
    # the .hits entry: channel 1 (starboard), sample 138, ping 281
    hits = (sample.parent / (sample.name + ".hits")).read_text().split()
    assert [int(v) for v in hits] == [1, 138, 281]
    pt = source_to_waterfall(wf, 1, 138, 281)
    assert abs(pt.row - wf.row_of_ping(281)) < 1e-6 and 2150 < pt.row < 2230
    assert 1.2 < (pt.col - wf.nadir_col) * wf.pixel_across_m < 1.8       # 1.5 m to starboard
    # the wreck: a bright hull and its dark shadow fill the starboard swath beside that ping;
    # the same stretch of port seabed is plain
    r = int(pt.row)
    box = slice(r - 600, r + 600)
    stb = wf.image[box, int(wf.nadir_col) + 100:int(wf.nadir_col) + 500]
    prt = wf.image[box, int(wf.nadir_col) - 500:int(wf.nadir_col) - 100]
    m_s = ~wf.nadir_mask[box, int(wf.nadir_col) + 100:int(wf.nadir_col) + 500]
    m_p = ~wf.nadir_mask[box, int(wf.nadir_col) - 500:int(wf.nadir_col) - 100]
    assert stb[m_s].std() > 1.5 * prt[m_p].std()
    assert (stb[m_s] < 0.1).mean() > 5 * max((prt[m_p] < 0.1).mean(), 1e-3)   # the shadow


def test_the_real_waterfall_in_slant_range_and_for_a_ping_range(sample):
    wf = waterfall_from_xtf(sample, pings=slice(250, 320), ground_range=False,
                            params=WaterfallParams(square=False))
    assert wf.image.shape == (70, 2048) and not wf.ground_range
    assert np.array_equal(wf.ping_index, np.arange(250, 320))
    pt = source_to_waterfall(wf, 1, 138, 281)
    assert pt.row == pytest.approx(31) and pt.col == pytest.approx(1024 + 138)
    with pytest.raises(ValueError):
        source_to_waterfall(wf, 1, 138, 100)


def test_bench_waterfall_reports_both_speeds(sample):
    r = bench_waterfall(sample, repeats=1)
    assert r["pings"] == 461
    for k in ("pyxtf", "read", "waterfall", "waterfall_no_square"):
        assert r[k]["seconds"] > 0 and r[k]["pings_per_s"] > 0
    assert r["waterfall"]["shape"][1] == 2042
    # the target is 0.5 (bench measures it); here a margin for a loaded machine
    assert r["waterfall_no_square"]["ratio_to_pyxtf"] > 0.3 and r["read"]["ratio_to_pyxtf"] > 1.0


# -------------------------------------------------------------------------------------------- CLI


from clihelp import one_line_error, run  # noqa: E402


def test_cli_writes_the_waterfall_files(sample, tmp_path, capsys):
    out = tmp_path / "wf"
    code, so, err = run(["sidescan", "waterfall", str(sample), "--pings", "200:330", "--out", str(out)], capsys)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["waterfall.png", "waterfall.tif", "nadir_mask.png", "waterfall.json", "waterfall_plot.png"])
    doc = json.loads((out / "waterfall.json").read_text())
    png, tif, mask = read_image(out / "waterfall.png"), read_image(out / "waterfall.tif"), read_image(out / "nadir_mask.png")
    assert png.dtype == np.uint8 and tif.dtype == np.uint16 and png.shape == tif.shape == mask.shape
    assert png.shape == (doc["rows"], doc["cols"]) and doc["pings"] == {"first": 200, "last": 329, "count": 130,
                                                                           "file_pings": 461}
    assert doc["ground_range"] and doc["square_pixels"] and doc["pixel_along_m"] == doc["pixel_across_m"]
    assert doc["nadir_col"] == doc["cols"] / 2 - 0.5
    # the run-length mask is the PNG mask, and no data is black in both images
    runs = doc["nadir_mask"]["rle"]["runs"]
    flat = np.repeat(np.arange(len(runs)) % 2 == 1, runs)
    assert np.array_equal(flat.reshape(png.shape), mask == 255)
    assert (png[mask == 255] == 0).all() and (tif[mask == 255] == 0).all() and (png[mask == 0] > 0).all()
    assert len(doc["ping_index"]["row_of_ping"]) == 130
    (hit,) = doc["hits"]
    assert (hit["channel"], hit["sample"], hit["ping"]) == (1, 138, 281) and 1.2 < hit["across_m"] < 1.8
    assert "hit channel 1 sample 138 ping 281" in so



def test_cli_a_file_without_a_frequency_writes_null(sample, tmp_path, capsys):
    # a converted recording (e.g. WizMap's) leaves every frequency field at 0: the reader gives NaN,
    # which the JSON must carry as null (strict JSON), not end the run with a traceback
    import struct

    b = bytearray(sample.read_bytes())
    for ch in range(2):                              # the file header's CHANINFO Frequency (float32)
        struct.pack_into("<f", b, 256 + 128 * ch + 32, 0.0)
    size = struct.unpack_from("<I", b, 1024 + 10)[0]
    n_samples = 1024
    for off in range(1024, len(b) - size + 1, size):  # each ping's two channel headers' Frequency (u16)
        for ch in range(2):
            struct.pack_into("<H", b, off + 256 + ch * (64 + 2 * n_samples) + 26, 0)
    src = tmp_path / "nofreq.xtf"
    src.write_bytes(bytes(b))
    out = tmp_path / "wf"
    code, so, err = run(["sidescan", "waterfall", str(src), "--pings", "200:260", "--out", str(out)], capsys)
    assert code == 0, err
    doc = json.loads((out / "waterfall.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    assert doc["frequency_khz"] is None and doc["pings"]["count"] == 60

def test_cli_slant_range_without_square_pixels(sample, tmp_path, capsys):
    out = tmp_path / "s"
    code, so, err = run(["sidescan", "waterfall", str(sample), "--slant-range", "--no-square", "--normalise", "none",
                         "--out", str(out)], capsys)
    assert code == 0, err
    doc = json.loads((out / "waterfall.json").read_text())
    assert (doc["rows"], doc["cols"]) == (461, 2048) and not doc["ground_range"] and not doc["square_pixels"]
    assert doc["normalise"] == "none" and doc["pixel_along_m"] > 5 * doc["pixel_across_m"]


def test_cli_bad_input_is_one_line_and_writes_nothing(sample, tmp_path, capsys):
    text = tmp_path / "notes.xtf"
    text.write_text("this is not sonar data\n" * 100)
    cut = tmp_path / "cut.xtf"
    cut.write_bytes(sample.read_bytes()[:3000])
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases = [
        ([str(tmp_path / "missing.xtf")], "no such file"),
        ([str(text)], "not an XTF file"),
        ([str(cut)], "no readable side-scan ping"),
        ([str(sample), "--pings", "300:200"], "--pings"),
        ([str(sample), "--pings", "a:b"], "--pings"),
        ([str(sample), "--pings", "0:462"], "461 side-scan pings"),
        ([str(sample), "--pings", "1.5:20"], "--pings"),
        ([str(sample), "--normalise", "flat"], "--normalise"),
        ([str(sample), "--pixel", "0"], "--pixel"),
    ]
    for args, words in cases:
        out = tmp_path / "never"
        code, so, err = run(["sidescan", "waterfall", *args, "--out", str(out)], capsys)
        assert one_line_error(code, err), (args, err)
        assert words in err, (args, err)
        assert not out.exists(), args
    code, so, err = run(["sidescan", "waterfall", str(sample), "--out", str(afile)], capsys)
    assert one_line_error(code, err) and "not a folder" in err
