"""Shared test plumbing: where the real samples are, and what a missing sample means.

The real recordings live beside the clone, at ``../shared/data/real`` (see that folder's README);
they are never copied into the repository. Tests that need one call :func:`real_file` (or
:func:`missing_data` for a custom message), which skips with the path it tried when the sample is
absent, so that a fresh clone without the folder still passes.

:func:`fuzz_case` is the byte-level mutation the readers' seeded fuzz tests share, and
:func:`traces_fuzz_outcome` how the single-beam readers' cases are judged.

Set ``SONARKIT_REQUIRE_DATA=1`` (CI does, in ``.ci/run``) to turn every "sample data absent" skip
into a failure: a run that silently skipped the real-data tests must not look green. Besides the
helpers, a hook catches the older pattern too -- any skip whose reason names the shared data folder
(``shared/data``), from a test, a fixture or a whole module -- so test files that still call
``pytest.skip(f"... not available at {PATH}")`` themselves are covered.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NoReturn

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = (ROOT / ".." / "shared" / "data" / "real").resolve()

REQUIRE_ENV = "SONARKIT_REQUIRE_DATA"
# a skip reason that names the shared data folder is a "sample data absent" skip
_DATA_MARKERS = ("shared/data", DATA.as_posix())


def require_data() -> bool:
    """True when ``SONARKIT_REQUIRE_DATA`` is set to anything but empty, ``0``, ``false`` or ``no``."""
    return os.environ.get(REQUIRE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def missing_data(path: Path, what: str = "real sample") -> NoReturn:
    """Skip the calling test because ``path`` is absent -- or fail it under ``SONARKIT_REQUIRE_DATA``."""
    msg = f"{what} {path} absent (../shared/data is not beside this clone)"
    if require_data():
        pytest.fail(f"{msg}; {REQUIRE_ENV} is set, so missing sample data is a failure", pytrace=False)
    pytest.skip(msg)


def real_file(*parts) -> Path:
    """The path of a real sample under ``../shared/data/real`` (skip or fail when it is absent)."""
    p = DATA.joinpath(*parts)
    if not p.exists():
        missing_data(p)
    return p


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The folder of real samples, ``../shared/data/real`` (skip or fail when it is absent)."""
    if not DATA.is_dir():
        missing_data(DATA, "folder of real samples")
    return DATA


# ------------------------------------------------------------------------------------------------
# the hook for skips written before the helpers: a skip naming the data folder fails when required


def _skip_reason(longrepr) -> str:
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2])
    return str(longrepr)


def is_data_skip(reason: str) -> bool:
    """Does a skip reason say that sample data from the shared data folder is absent?"""
    r = reason.replace(os.sep, "/")
    return any(m in r for m in _DATA_MARKERS)


def _fail_instead(rep, where: str) -> None:
    reason = _skip_reason(rep.longrepr)
    rep.outcome = "failed"
    rep.longrepr = f"{where} skipped for absent sample data, and {REQUIRE_ENV} is set: {reason}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    rep = yield
    if rep.skipped and require_data() and not hasattr(rep, "wasxfail") and is_data_skip(_skip_reason(rep.longrepr)):
        _fail_instead(rep, item.nodeid)
    return rep


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector):
    rep = yield
    if rep.outcome == "skipped" and require_data() and is_data_skip(_skip_reason(rep.longrepr)):
        _fail_instead(rep, collector.nodeid or "collection")
    return rep


def pytest_report_header(config):
    state = "present" if DATA.is_dir() else "ABSENT"
    mode = f"{REQUIRE_ENV} set: absent data fails" if require_data() else f"absent data skips (set {REQUIRE_ENV}=1 to fail)"
    return f"sonarkit real samples: {DATA} ({state}); {mode}"


def read_all_quietly(read, path) -> list:
    """Everything ``read(path)`` yields, with any warning an error (an intact file warns of nothing)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return list(read(path))


def fuzz_case(blob: bytes, rng: np.random.Generator, header_bytes: int = 0) -> bytes:
    """One mutated copy of ``blob``: the campaign's :func:`mutate`, a zeroed region, a region of
    garbage, bit flips, (with ``header_bytes``) random bytes in the file's first ``header_bytes``,
    or a truncation."""
    from sonarkit.eval.fuzz import mutate

    k = int(rng.integers(6 if header_bytes else 5))
    b = bytearray(blob)
    n = len(b)
    if k == 0:
        return mutate(blob, rng)[0]
    if k == 1:
        a, ln = int(rng.integers(n)), int(rng.integers(1, 6000))
        b[a:a + ln] = bytes(len(b[a:a + ln]))
    elif k == 2:
        a, ln = int(rng.integers(n)), int(rng.integers(1, 6000))
        b[a:a + ln] = rng.bytes(len(b[a:a + ln]))
    elif k == 3:
        for _ in range(int(rng.integers(1, 64))):
            b[int(rng.integers(n))] ^= 1 << int(rng.integers(8))
    elif k == 4 and header_bytes:
        for _ in range(int(rng.integers(1, 12))):
            b[int(rng.integers(0, header_bytes))] = int(rng.integers(256))
    else:
        del b[int(rng.integers(n)):]
    return bytes(b)


def traces_fuzz_outcome(res, truncation_warnings, where) -> tuple:
    """One fuzz case of a single-beam reader: ``(outcome, problem)``, the outcome ``"error"``,
    ``"warned"`` or ``"pings"``, the problem a line to report or None. ``res`` is the
    :class:`EchoTraces` read or the :class:`InputError` raised; an error must be one line naming
    ``where``; traces must hold at least one ping and at most one truncation warning."""
    from sonarkit.core.errors import InputError

    if isinstance(res, InputError):
        bad = "\n" in str(res) or str(where) not in str(res)
        return "error", (repr(res) if bad else None)
    tw = truncation_warnings
    bad = len(tw) > 1 or res.n_pings < 1 or res.samples.shape[0] != res.n_pings
    return ("warned" if tw else "pings"), (f"{len(tw)} warnings, {res.n_pings} pings" if bad else None)


@pytest.fixture(scope="session")
def rough_campaign(tmp_path_factory):
    """Document B's campaign, rough walls only (48 scans), simulated once for the session: the
    folder of its scans."""
    from sonarkit.cli import main

    out = tmp_path_factory.mktemp("campaign") / "c"
    with pytest.raises(SystemExit) as e:
        main(["sim", "tank-campaign", "--out", str(out), "--echo", "rough", "--no-plots"])
    assert e.value.code == 0
    return out / "rough"
