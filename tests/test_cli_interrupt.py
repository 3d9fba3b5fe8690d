"""Ctrl-C and SIGTERM during a run: exit 130 / 143 with one line, and no half-written output."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sonarkit.io.base import write_beams
from test_cli import tank_beams

CLI = [sys.executable, "-m", "sonarkit.cli"]


def wait_for(pred, what: str, proc, limit_s: float = 60.0):
    """Poll ``pred`` until true (the run has reached the point to interrupt); fail if the
    process ends first."""
    t0 = time.monotonic()
    while not pred():
        if proc.poll() is not None:
            pytest.fail(f"the run ended (code {proc.returncode}) before {what}: {proc.stderr.read()}")
        if time.monotonic() - t0 > limit_s:
            proc.kill()
            pytest.fail(f"no {what} after {limit_s} s")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    p = tmp_path_factory.mktemp("long") / "long.npz"
    write_beams(p, tank_beams(n_turns=40, n_bins=300))       # 40 scans: minutes with a PNG each
    return p


def staging(out: Path) -> bool:
    return out.is_dir() and any(d.is_dir() for d in out.glob(".sonarkit-*"))


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_corners_interrupted(sig, code, word, long_recording, tmp_path):
    """SIGTERM into a folder the run makes (it is removed again); Ctrl-C into a folder that holds
    an earlier run (left as it was)."""
    if sig == signal.SIGTERM:
        out = tmp_path / "new" / "o"
    else:
        out = tmp_path / "o"
        out.mkdir()
        (out / "corners.json").write_text('{"earlier": true}')
    proc = subprocess.Popen(CLI + ["msis", "corners", str(long_recording), "--out", str(out), "--plots", "-1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: staging(out), "staging folder", proc)    # the run is under way
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err[-2000:]                  # (what it printed, if it failed)
    assert err.strip().splitlines() == [f"sonarkit: {word}"]
    if sig == signal.SIGTERM:
        assert not (tmp_path / "new").exists()                # the folders this run made are gone
    else:
        assert json.loads((out / "corners.json").read_text()) == {"earlier": True}
        assert sorted(q.name for q in out.iterdir()) == ["corners.json"]


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_live_interrupted(sig, code, word, tmp_path):
    """``msis live -`` on a pipe that stays open: interrupted after its first scan line."""
    rec = tmp_path / "r.ping360.bin"
    write_beams(rec, tank_beams(n_turns=3, n_bins=300), format="ping360")
    out = tmp_path / "o"
    proc = subprocess.Popen(CLI + ["msis", "live", "-", "--format", "ping360", "--out", str(out), "--plots", "0",
                                   "--idle-timeout", "600"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdin.write(rec.read_bytes())
    proc.stdin.flush()                                        # and keep the pipe open: the stream goes on
    jsonl = out / "corners.jsonl"
    wait_for(lambda: jsonl.exists() and jsonl.read_text().count("\n") >= 1, "scan line", proc)
    proc.send_signal(sig)
    try:
        # wait with the pipe still open (communicate() would close it and let the receiving
        # thread's read end): the exit must not hang or abort on the thread blocked in it
        proc.wait(timeout=60)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdin.close()
    assert proc.returncode == code, err.decode()[-2000:]         # (what it printed, if it failed)
    assert err.decode().strip().splitlines() == [f"sonarkit: {word}"]
    lines = jsonl.read_text().splitlines()                    # what was written stays, whole lines
    assert len(lines) >= 1 and all(json.loads(x)["n_beams"] > 300 for x in lines)


@pytest.mark.parametrize("signum, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_an_interrupt_inside_compiled_code_is_still_an_interrupt(signum, code, word, capsys):
    # a signal landing while a numba kernel runs comes out of the call as "SystemError: ...
    # returned a result with an exception set" caused by our handler's exception: the same exit
    # and one line as any interrupt, no traceback (seen once in CI, in `msis live` under SIGTERM)
    import typer

    from sonarkit.cli.common import Interrupted, run_app

    app = typer.Typer()

    @app.command()
    def go():
        try:
            raise Interrupted(signum)
        except Interrupted as e:
            raise SystemError("CPUDispatcher(<function k>) returned a result with an exception set") from e

    @app.command()
    def other():
        raise SystemError("a real bug")

    with pytest.raises(SystemExit) as ex:
        run_app(app, ["go"])
    assert ex.value.code == code
    assert capsys.readouterr().err.strip().splitlines() == [f"sonarkit: {word}"]
    with pytest.raises(SystemError, match="a real bug"):      # anything else keeps its traceback
        run_app(app, ["other"])


def test_an_interrupt_something_swallowed_still_ends_the_run(tmp_path, capsys):
    """The handler's exception swallowed on the way (numba compiling a kernel catches what is
    raised inside it): the staged output keeps nothing and the run exits 143 with one line."""
    import typer

    from sonarkit.cli import common

    out = tmp_path / "made" / "o"
    app = typer.Typer()

    @app.command()
    def run():
        with common.Staged(out) as stage:
            (stage / "result.json").write_text("{}")
            try:
                common._on_signal(signal.SIGTERM, None)       # as the signal would, then swallowed
            except BaseException:
                pass

    @app.callback()
    def cb():
        pass

    with pytest.raises(SystemExit) as e:
        common.run_app(app, ["run"])
    assert e.value.code == 143
    assert capsys.readouterr().err.strip().splitlines() == ["sonarkit: terminated"]
    assert not (tmp_path / "made").exists()
    assert common.pending_interrupt() is None


def test_an_interrupt_inside_a_c_callback_is_one_line(capsys):
    """A signal landing in a C callback (numba's compiler notifies its object cache through one,
    on a first run with no cache) is unraisable there: CPython printed "Exception ignored ..." and
    a traceback before the one line (seen once in CI). Other unraisable errors are still shown."""
    import ctypes
    import sys as _sys

    import typer

    from sonarkit.cli import common

    CB = ctypes.CFUNCTYPE(None)
    app = typer.Typer()

    @app.command()
    def run():
        CB(lambda: common._on_signal(signal.SIGTERM, None))()

    @app.command()
    def other():
        def bad():
            raise ValueError("a callback's own error")
        CB(bad)()

    @app.command()
    def kbd():
        def stray():
            raise KeyboardInterrupt                  # no signal of ours: not dropped
        CB(stray)()

    seen = []                                    # what reaches the hook in place before the run
    hook = _sys.unraisablehook
    mine = _sys.unraisablehook = lambda arg: seen.append(arg.exc_value)
    try:
        with pytest.raises(SystemExit) as e:
            common.run_app(app, ["run"])
        assert e.value.code == 143
        assert capsys.readouterr().err.strip().splitlines() == ["sonarkit: terminated"]
        assert seen == []
        with pytest.raises(SystemExit) as e:
            common.run_app(app, ["other"])
        assert e.value.code == 0 and [type(x) for x in seen] == [ValueError]
        with pytest.raises(SystemExit) as e:
            common.run_app(app, ["kbd"])
        assert e.value.code == 0 and [type(x) for x in seen] == [ValueError, KeyboardInterrupt]
        assert _sys.unraisablehook is mine                   # run_app's own hook taken off again
    finally:
        _sys.unraisablehook = hook
