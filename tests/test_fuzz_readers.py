"""Fuzz the readers: mutated recordings give only beams, one warning, or our own InputError.

Seeded; a few hundred mutated files per format, from simulated recordings (always) and from the
real samples (skipped with a reason when ../shared/data is absent). Every file is read to the end
under a time limit and tracemalloc; the larger campaign is ``sonarkit.eval.fuzz.run_fuzz_campaign``.
Also here: numba's cache falls back to a writable folder when the package folder and $HOME are not
writable.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sonarkit.eval.fuzz import FORMATS, MUTATIONS, mutate, read_one, seed_files

N_SIM = 200         # mutated files per format from the simulated seeds (memory traced in half)
N_REAL = 100        # ... and from the real samples (and files written from their beams)
TIME_LIMIT = 5.0    # seconds a file: far above the slowest read (~0.1 s), a hang is a bug


@pytest.fixture(scope="module")
def sim_seeds(tmp_path_factory):
    return seed_files(tmp_path_factory.mktemp("sim-seeds"), None, n_sim=1)


@pytest.fixture(scope="module")
def real_seeds(tmp_path_factory, real_data):
    # real_data (conftest) skips with the path it tried when ../shared/data is absent
    return seed_files(tmp_path_factory.mktemp("real-seeds"), real_data.parent, n_sim=0)


def _campaign(tmp_path, fmt, seeds, n, seed):
    reader, _opts, ext = FORMATS[fmt]
    blobs = [p.read_bytes() for p in seeds[fmt]]
    assert blobs, f"no seed file for {fmt}"
    target = tmp_path / f"mutated{ext}"
    outcomes, problems = {}, []
    beams = 0
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        blob = blobs[int(rng.integers(len(blobs)))]
        data, kinds = mutate(blob, rng)
        target.write_bytes(data)
        r = read_one(target, reader, TIME_LIMIT, trace_memory=i % 2 == 0)   # tracing costs ~8x
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        beams += r["beams"]
        if r["outcome"] in ("uncaught", "hang"):
            problems.append(f"{i} [{kinds}]: {r['outcome']}: {r['message']}")
        if r["warnings"] > 1:
            problems.append(f"{i} [{kinds}]: {r['warnings']} warnings (one is promised)")
        if r["outcome"] == "our_error" and "\n" in r["message"]:
            problems.append(f"{i} [{kinds}]: error message of several lines")
        if r["peak_bytes"] > (8 << 20) + 4 * len(data):
            problems.append(f"{i} [{kinds}]: peak {r['peak_bytes']} bytes for a {len(data)}-byte file")
    return outcomes, beams, problems


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_fuzz_simulated(tmp_path, sim_seeds, fmt):
    outcomes, beams, problems = _campaign(tmp_path, fmt, sim_seeds, N_SIM, 20260 + list(FORMATS).index(fmt))
    assert problems == []
    assert sum(outcomes.values()) == N_SIM
    # the mutations leave much of the file readable: beams come out, and damage is reported
    assert beams > 0 and outcomes.get("warned", 0) > 0, outcomes


@pytest.mark.parametrize("fmt", list(FORMATS))
def test_fuzz_real(tmp_path, real_seeds, fmt):
    outcomes, beams, problems = _campaign(tmp_path, fmt, real_seeds, N_REAL, 7100 + list(FORMATS).index(fmt))
    assert problems == []
    assert beams > 0 and outcomes.get("warned", 0) > 0, outcomes


def test_mutations_are_seeded_and_change_the_file():
    rng_data = np.random.default_rng(0).bytes(5000)
    a = [mutate(rng_data, np.random.default_rng([1, i])) for i in range(50)]
    b = [mutate(rng_data, np.random.default_rng([1, i])) for i in range(50)]
    assert a == b
    assert all(d != rng_data for d, _ in a)
    assert {k for _, ks in a for k in ks.split("+")} <= set(MUTATIONS)


def test_read_one_classifies_outcomes(tmp_path, sim_seeds):
    p = sim_seeds["npz"][0]
    assert read_one(p, "npz")["outcome"] == "beams"
    q = tmp_path / "cut.npz"
    q.write_bytes(p.read_bytes()[:-3000])
    r = read_one(q, "npz")
    assert r["outcome"] == "warned" and r["beams"] > 0 and r["warnings"] == 1
    q.write_bytes(b"PK\x03\x04" + bytes(100))
    assert read_one(q, "npz")["outcome"] == "our_error"


# ------------------------------------------------------------------ numba cache fallback

_PROBE = textwrap.dedent("""
    from numba import njit

    @njit(cache=True)
    def f(x):
        return x + 1
""")


def _hostile_copy(tmp_path: Path) -> Path:
    """A copy of the package where numba can write neither beside the sources nor in $HOME.

    The folders are made read-only (chmod), and, because chmod does not stop root, every
    ``__pycache__`` numba would use is a plain file, which defeats root too."""
    site = tmp_path / "site"
    shutil.copytree(Path(__import__("sonarkit").__file__).parent, site / "sonarkit",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (site / "probe.py").write_text(_PROBE)
    folders = [site] + [Path(d) for d, _, _ in os.walk(site / "sonarkit")]
    for d in folders:
        (d / "__pycache__").write_bytes(b"")
    for d in folders:
        d.chmod(0o555)
    return site


def _run(site: Path, tmp: Path, code: str) -> subprocess.CompletedProcess:
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": "/proc/self/no-home",
           "TMPDIR": str(tmp), "PYTHONPATH": str(site), "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([sys.executable, "-c", code], env=env, cwd=str(tmp), capture_output=True,
                          text=True, timeout=120)


def test_numba_cache_falls_back_to_a_writable_folder(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    site = _hostile_copy(tmp_path)
    try:
        # the simulation is real: numba alone, on a module of this copy, cannot cache at all
        r = _run(site, tmp, "import probe; print(probe.f(1))")
        assert r.returncode != 0 and "no locator available" in r.stderr, r.stderr[-2000:]
        # importing sonarkit first points numba at a per-user folder in $TMPDIR: no error, and
        # the package's own cached functions compile, run and are cached there
        r = _run(site, tmp, textwrap.dedent("""
            import os, numpy as np, sonarkit, probe
            from sonarkit.msis import segment
            print(probe.f(1), sonarkit.__file__, os.environ["NUMBA_CACHE_DIR"])
        """))
        assert r.returncode == 0, r.stderr[-2000:]
        value, where, cache = r.stdout.split()
        assert value == "2" and where.startswith(str(site))
        assert Path(cache) == tmp / f"sonarkit-numba-cache-{os.getuid()}"
        assert any(Path(cache).rglob("*.nbi")), "nothing was cached in the fallback folder"
    finally:
        for d, _, _ in os.walk(site):
            os.chmod(d, 0o755)


def test_numba_cache_left_alone_when_writable(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "mine"))
    r = subprocess.run([sys.executable, "-c", "import os, sonarkit; print(os.environ['NUMBA_CACHE_DIR'])"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == str(tmp_path / "mine")
    # and importing sonarkit does not import numba (``sonarkit --help`` stays instant)
    r = subprocess.run([sys.executable, "-c", "import sys, sonarkit; print('numba' in sys.modules)"],
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False"


def test_numba_compiles_without_a_cache_when_nothing_is_writable(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    site = _hostile_copy(tmp_path)
    try:
        # no fallback folder can be made either (the temporary folder and /dev/shm refuse it)
        r = _run(site, tmp, textwrap.dedent("""
            import os
            real = os.makedirs
            def refuse(p, *a, **k):
                if "sonarkit-numba-cache" in str(p):
                    raise PermissionError(13, "refused", str(p))
                return real(p, *a, **k)
            os.makedirs = refuse
            import tempfile
            def no_tmp():                 # no usable temporary folder at all (every candidate read-only)
                raise FileNotFoundError(2, "No usable temporary directory found")
            tempfile.gettempdir = no_tmp
            import numpy as np, sonarkit
            from sonarkit.msis.segment import segment_beams
            from sonarkit.core import PolarImage, SensorSettings, bin_ranges
            img = np.zeros((3, 100), np.uint8); img[1, 60] = 200
            s = PolarImage(img, np.zeros(3), bin_ranges(100, 10.0), np.arange(3.0), settings=SensorSettings())
            print(os.environ.get("SONARKIT_NUMBA_NO_CACHE"), segment_beams(s).beam.tolist())
        """))
        assert r.returncode == 0, r.stderr[-2000:]
        assert r.stdout.split()[0] == "1" and "[1]" in r.stdout
    finally:
        for d, _, _ in os.walk(site):
            os.chmod(d, 0o755)
