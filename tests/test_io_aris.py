"""Sound Metrics ARIS recordings (``sonarkit.io.aris``): written with our writer and read back, the
beam model, damaged and foreign files, a seeded fuzz campaign and the command line. (The SDK's
real ``sample.aris`` is not among our samples; the README gives what the reader made of it.)"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

from clihelp import run
from conftest import fuzz_case, read_all_quietly
from sonarkit.core.errors import FormatError, InputError, TruncatedDataWarning
from sonarkit.core.fls import FLSFrame
from sonarkit.io.aris import BEAM_MODELS, beam_angles_deg, read_aris, write_aris
from sonarkit.io.fls import detect, read_frames

C = 1480.0
PERIOD_US = 14                               # a whole number of microseconds: exact round trips


def _frames(system, n_b, tele, n=3, n_s=300, seed=0, blob=None):
    rng = np.random.default_rng(seed)
    ang, _ = beam_angles_deg(system, n_b, tele)
    bearings = np.deg2rad(-ang[::-1])
    ranges = 0.5 * C * (2000 + PERIOD_US * np.arange(n_s)) * 1e-6
    out = []
    for i in range(n):
        img = rng.integers(20, 90, (n_b, n_s)).astype(np.float32)
        if blob is not None:
            b, r = blob
            img[b - 2:b + 3, r - 6:r + 6] = 250
        out.append(FLSFrame(polar=img, bearings=bearings, ranges=ranges, time_s=0.1 * i))
    return out


@pytest.mark.parametrize("system,n_b,tele", sorted(BEAM_MODELS))
def test_written_and_read_back(tmp_path, system, n_b, tele):
    frames = _frames(system, n_b, tele)
    p = tmp_path / "rec.aris"
    write_aris(p, frames, system_type=system, telephoto=tele, sound_speed=C)
    assert detect(p) == "aris"
    got = read_all_quietly(read_frames, p)
    assert len(got) == 3
    for a, b in zip(frames, got):
        np.testing.assert_array_equal(a.polar, b.polar)
        np.testing.assert_allclose(b.bearings, a.bearings, atol=1e-12)
        np.testing.assert_allclose(b.ranges, a.ranges, atol=1e-9)
        assert b.units == "m" and b.extra["telephoto"] == tele and b.extra["beam_model"]
    assert np.all(np.diff(got[0].bearings) > 0)                        # port to starboard
    assert [round(g.time_s - 1.7e9, 6) for g in got] == [0.0, 0.1, 0.2]
    # the stored array is the input picture: (samples, beams), starboard-most beam first
    raw = np.frombuffer(p.read_bytes(), np.uint8, n_b * 300, 2048).reshape(300, n_b)
    np.testing.assert_array_equal(raw[:, 0], got[0].polar[-1])
    assert got[0].to_input_px(n_b - 1, 10) == (0.5, 10.5)


def test_the_beam_models_span_the_lenses():
    for (system, n_b, tele) in BEAM_MODELS:
        a, ok = beam_angles_deg(system, n_b, tele)
        assert ok and len(a) == n_b and np.all(np.diff(a) > 0)
        lo, hi = (6.5, 7.5) if tele else (13.5, 14.8)       # 28-30 degrees, the telephoto lens about half
        assert lo < -a[0] < hi and lo < a[-1] < hi
    a, _ = beam_angles_deg(2, 48)                                      # the 1200's beams bunch at the edges
    assert np.diff(a)[0] < 0.7 * np.diff(a)[23]
    a, ok = beam_angles_deg(1, 128, telephoto=True)                    # no table for it
    assert not ok and np.allclose(np.diff(a), np.diff(a)[0])


def test_an_unmodelled_configuration_reads_with_a_warning(tmp_path):
    p = tmp_path / "t.aris"
    fr = _frames(1, 128, True)
    write_aris(p, fr, system_type=1, telephoto=True, sound_speed=C)
    with pytest.warns(UserWarning, match="no beam model for ARIS 3000 with 128 beams and the telephoto lens"):
        got = list(read_aris(p))
    assert len(got) == 3 and not got[0].extra["beam_model"]


def test_damage_truncation_and_foreign_files(tmp_path):
    p = tmp_path / "rec.aris"
    write_aris(p, _frames(0, 96, False, n=5), system_type=0, sound_speed=C)
    blob = bytearray(p.read_bytes())
    size = 1024 + 96 * 300
    bad = bytearray(blob)
    bad[1024 + 2 * size + 12:1024 + 2 * size + 16] = b"\0\0\0\0"        # frame 2's version
    q = tmp_path / "bad.aris"
    q.write_bytes(bytes(bad))
    with pytest.warns(TruncatedDataWarning, match=rf"bad\.aris.*damaged frame header at byte {1024 + 2 * size}"):
        got = list(read_aris(q))
    assert [g.extra["frame_index"] for g in got] == [0, 1, 3, 4]
    cut = tmp_path / "cut.aris"
    cut.write_bytes(bytes(blob[:1024 + 4 * size + 500]))
    with pytest.warns(TruncatedDataWarning, match=r"cut short at byte"):
        assert len(list(read_aris(cut))) == 4
    for name, content, msg in (("empty.aris", b"", "shorter than its two headers"),
                               ("text.aris", b"not sonar " * 300, "not an ARIS recording"),
                               ("one.aris", bytes(blob[:1024 + 1024 + 10]), "cut short inside its first frame")):
        f = tmp_path / name
        f.write_bytes(content)
        with pytest.raises(FormatError, match=msg) as e:
            list(read_aris(f))
        assert str(f) in str(e.value) and "\n" not in str(e.value)
    unordered = bytearray(blob)
    unordered[1024 + 516:1024 + 520] = b"\0\0\0\0"
    f = tmp_path / "raw.aris"
    f.write_bytes(bytes(unordered))
    with pytest.raises(FormatError, match="sonar's own order"):
        list(read_aris(f))
    with pytest.raises(InputError, match="no such file"):
        list(read_aris(tmp_path / "none.aris"))


def test_fuzz_gives_frames_a_warning_or_our_error(tmp_path):
    blobs = []
    for k, (system, n_b, tele) in enumerate(((1, 64, False), (2, 48, True))):
        p = tmp_path / f"s{k}.aris"
        write_aris(p, _frames(system, n_b, tele, n=3, n_s=120, seed=k), system_type=system, telephoto=tele)
        blobs.append(p.read_bytes())
    f = tmp_path / "fuzz.aris"
    outcomes = {}
    for i in range(200):
        rng = np.random.default_rng([7301, i])
        f.write_bytes(fuzz_case(blobs[i % 2], rng, header_bytes=2048))
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            try:
                got = list(read_aris(f))
                for g in got:
                    assert g.polar.shape == (len(g.bearings), len(g.ranges)) and np.isfinite(g.ranges).all()
                out = "warned" if any(issubclass(x.category, TruncatedDataWarning) for x in w) else "frames"
            except InputError as exc:
                assert "\n" not in str(exc)
                out = "our_error"
        others = [x for x in w if not issubclass(x.category, (TruncatedDataWarning, UserWarning))]
        assert not others, [str(x.message) for x in others]
        outcomes[out] = outcomes.get(out, 0) + 1
    assert outcomes.get("frames", 0) and outcomes.get("warned", 0) and outcomes.get("our_error", 0), outcomes


def test_fls_classify_an_aris_recording(tmp_path, capsys):
    p = tmp_path / "blob.aris"
    write_aris(p, _frames(1, 128, False, n=3, n_s=600, blob=(40, 400)), system_type=1, sound_speed=C)
    code, out, err = run(["fls", "classify", str(p), "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "frames.json").read_text())
    assert len(doc["frames"]) == 3 and all(f["source"] == "blob.aris" for f in doc["frames"])
    want_r = 0.5 * C * (2000 + PERIOD_US * 400) * 1e-6
    want_b = math.degrees(_frames(1, 128, False, n=1)[0].bearings[40])
    for f in doc["frames"]:
        near = [o for o in f["obstacles"] if abs(o["range_m"] - want_r) < 0.3 and abs(o["bearing_deg"] - want_b) < 1.5]
        assert near, f["obstacles"]
        # its box in the stored array's pixels: beam 40 from port is column 128 - 1 - 40
        assert any(b["col"] <= 87 <= b["col"] + b["w"] and b["row"] <= 400 <= b["row"] + b["h"]
                   for b in f["obstacles_px"])
