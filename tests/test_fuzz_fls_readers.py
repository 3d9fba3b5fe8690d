"""Fuzz the FLS readers: mutated Oculus captures, frame images, sidecars and ROS bags give only
frames, at most one TruncatedDataWarning (or the no-geometry warning), or our own
InputError / FormatError -- never another exception. Seeded, from simulated files (always) and
the real samples (skipped when ../shared/data is absent)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from conftest import fuzz_case, real_file
from sonarkit.core.errors import InputError, TruncatedDataWarning
from sonarkit.core.fls import FLSFrame
from sonarkit.io.fls import read_frames
from sonarkit.io.fls_image import NoGeometryWarning, load_sidecar
from sonarkit.io.oculus import write_oculus

ALLOWED_WARNINGS = (TruncatedDataWarning, NoGeometryWarning)


def _frames(seed, n=2, nb=32, nr=60):
    rng = np.random.default_rng(seed)
    return [FLSFrame(polar=rng.integers(0, 255, (nb, nr)).astype(np.float32),
                     bearings=np.deg2rad(np.linspace(-30, 30, nb)), ranges=(np.arange(nr) + 0.5) * 0.02)
            for _ in range(n)]


def read_all(path, **options):
    """('frames' | 'warned' | 'our_error', n_frames), failing on anything else."""
    n = 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            for f in read_frames(path, **options):
                assert isinstance(f, FLSFrame) and f.polar.ndim == 2
                assert f.polar.shape == (len(f.bearings), len(f.ranges))
                n += 1
            outcome = "frames"
        except InputError as exc:
            assert "\n" not in str(exc), str(exc)
            outcome = "our_error"
    ours = [w for w in caught if issubclass(w.category, ALLOWED_WARNINGS)]
    others = [w for w in caught if not issubclass(w.category, ALLOWED_WARNINGS)]
    assert not others, [str(w.message) for w in others]
    assert sum(issubclass(w.category, TruncatedDataWarning) for w in ours) <= 1
    if outcome == "frames" and any(issubclass(w.category, TruncatedDataWarning) for w in ours):
        outcome = "warned"
    return outcome, n


def _campaign(tmp_path, blobs, name, n, seed, header_bytes=0, read_path=None, **options):
    """``n`` seeded mutations of ``blobs`` written to ``tmp_path / name`` and read (from
    ``read_path`` when given: the folder a mutated file belongs to)."""
    target = tmp_path / name
    outcomes = {}
    frames = 0
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        target.write_bytes(fuzz_case(blobs[int(rng.integers(len(blobs)))], rng, header_bytes))
        try:
            out, k = read_all(read_path or target, **options)
        except AssertionError:
            raise
        except Exception as exc:                    # any other exception is a bug: say which case
            pytest.fail(f"case {i}: {exc.__class__.__name__}: {exc}")
        outcomes[out] = outcomes.get(out, 0) + 1
        frames += k
    return outcomes, frames


# ------------------------------------------------------------------------------------------------


def test_fuzz_oculus_simulated(tmp_path):
    blobs = []
    for v, bits, gain in ((1, 8, False), (2, 16, True), (1, 32, False)):
        p = tmp_path / f"seed{v}{bits}.oculus"
        write_oculus(p, _frames(v * bits), version=v, data_bits=bits, gain=gain, gap=b"\x00SO\x11" * 4)
        blobs.append(p.read_bytes())
    outcomes, frames = _campaign(tmp_path, blobs, "m.oculus", 150, 9100, header_bytes=250)
    assert frames > 0 and outcomes.get("warned", 0) > 0, outcomes


def test_fuzz_oculus_real(tmp_path):
    blobs = [real_file("oculus", n).read_bytes() for n in ("one_ping_8bit.raw", "three_pings_8bit.raw")]
    outcomes, frames = _campaign(tmp_path, blobs, "m.raw", 60, 9200, header_bytes=700)
    assert frames > 0 and outcomes.get("warned", 0) > 0, outcomes


def test_fuzz_oculus_viewpoint_logs(tmp_path):
    blobs = []
    for k, (container, compress) in enumerate((("log", False), ("log", True), ("sqlite", False), ("sqlite", True))):
        p = tmp_path / f"seed{k}.oculus"
        write_oculus(p, _frames(40 + k, n=3, nb=48, nr=120), version=1 + k % 2, data_bits=8 * (1 + k % 2),
                     container=container, compress=compress)
        blobs.append(p.read_bytes())
    # a log cut short, read from its leaf pages (its pings span overflow pages)
    p = tmp_path / "seed_cut.oculus"
    write_oculus(p, _frames(50, n=8, nb=64, nr=400), container="sqlite")
    blobs.append(p.read_bytes()[:int(0.8 * p.stat().st_size)])
    outcomes, frames = _campaign(tmp_path, blobs, "m.oculus", 200, 9150, header_bytes=400)
    assert frames > 0 and outcomes.get("warned", 0) > 0 and outcomes.get("our_error", 0) > 0, outcomes


def test_fuzz_images(tmp_path):
    import cv2

    rng = np.random.default_rng(5)
    blobs = [cv2.imencode(".png", rng.integers(0, 255, (40, 30), dtype=np.uint8))[1].tobytes(),
             cv2.imencode(".png", rng.integers(0, 65535, (20, 16), dtype=np.uint16))[1].tobytes(),
             cv2.imencode(".jpg", rng.integers(0, 255, (24, 24), dtype=np.uint8))[1].tobytes()]
    (tmp_path / "geometry.json").write_text(json.dumps(
        {"layout": "fan", "fov_deg": 40, "range_max_m": 3, "apex_px": [15, 40]}))
    outcomes, frames = _campaign(tmp_path, blobs, "m.png", 120, 9300, header_bytes=64)
    assert frames > 0 and outcomes.get("our_error", 0) > 0, outcomes


def test_fuzz_real_aris_image(tmp_path):
    blob = real_file("aris", "marine-debris-aris3k-1001.png").read_bytes()
    # the shipped sidecar is found by the file's name
    (tmp_path / "marine-debris-aris3k-1001.png").write_bytes(blob)
    assert read_all(tmp_path / "marine-debris-aris3k-1001.png") == ("frames", 1)
    # libpng refuses nearly any damage (CRCs): the point is that only our errors come out
    outcomes, _ = _campaign(tmp_path, [blob], "marine-debris-aris3k-1001.png", 25, 9400, header_bytes=64)
    assert sum(outcomes.values()) == 25, outcomes


def test_fuzz_sidecars(tmp_path):
    seeds = [{"layout": "fan", "fov_deg": 30, "range_min_m": 1.2, "range_max_m": 5, "apex_px": [160, 602.8],
              "px_per_m": 115.7},
             {"layout": "polar", "fov_deg": 120, "range_max_m": 2, "far_at_top": True, "bearings_deg": [-1, 0, 1]}]
    blobs = [json.dumps(s).encode() for s in seeds]
    target = tmp_path / "x.png.json"
    for b in blobs:
        target.write_bytes(b)
        load_sidecar(target)
    ok = bad = 0
    for i in range(300):
        rng = np.random.default_rng([9500, i])
        target.write_bytes(fuzz_case(blobs[i % 2], rng))
        try:
            load_sidecar(target)
            ok += 1
        except InputError as exc:
            assert "\n" not in str(exc) and "x.png.json" in str(exc)
            bad += 1
    assert ok + bad == 300 and bad > 0


def test_fuzz_rosbag(tmp_path):
    pytest.importorskip("rosbags")
    from test_io_fls import write_sonar_bag

    seed = tmp_path / "seed.bag"
    write_sonar_bag(seed, n=4, ros1=True)
    outcomes, frames = _campaign(tmp_path, [seed.read_bytes()], "m.bag", 60, 9600, header_bytes=400)
    assert frames > 0 and sum(outcomes.values()) == 60, outcomes


def test_fuzz_ros1_bag_read_by_its_records(tmp_path):
    """Bags whose index is gone (cut short at 85 %), uncompressed, bz2 and lz4, then mutated: the
    record scanner, not rosbags, reads them."""
    pytest.importorskip("rosbags")
    from test_io_fls import write_sonar_bag

    blobs = []
    for comp in (None, "bz2", "lz4"):
        p = tmp_path / f"seed_{comp}.bag"
        write_sonar_bag(p, n=6, ros1=True, image_topic=True, compression=comp, chunk_bytes=2500)
        data = p.read_bytes()
        blobs.append(data[:int(0.85 * len(data))])
    outcomes, frames = _campaign(tmp_path, blobs, "m.bag", 100, 9700, header_bytes=400)
    assert frames > 0 and outcomes.get("warned", 0) > 0 and sum(outcomes.values()) == 100, outcomes


def test_fuzz_ros2_bag_database(tmp_path):
    """A ROS 2 bag folder whose .db3 is mutated (cut short too): rosbags, or the page reader when
    the database is cut short or refused."""
    pytest.importorskip("rosbags")
    import shutil

    from test_io_fls import write_sonar_bag

    src = tmp_path / "seed_bag"
    write_sonar_bag(src, n=6, ros1=False, image_topic=True)
    db = next(src.glob("*.db3"))
    blob = db.read_bytes()
    bag = tmp_path / "m_bag"
    shutil.copytree(src, bag)
    outcomes, frames = _campaign(tmp_path, [blob], f"m_bag/{db.name}", 80, 9800, header_bytes=400, read_path=bag)
    assert frames > 0 and outcomes.get("warned", 0) > 0, outcomes


def test_fuzz_open_npz(tmp_path):
    from sonarkit.io.fls_npz import write_fls_npz

    p = tmp_path / "seed.npz"
    fr = _frames(7, n=3)
    write_fls_npz(p, fr, extras={"labels": np.ones((3, 32, 60), np.uint8)})
    outcomes, frames = _campaign(tmp_path, [p.read_bytes()], "m.npz", 80, 9300, header_bytes=400)
    assert frames > 0 and outcomes.get("our_error", 0) > 0, outcomes
