"""Plumbing shared by every ``sonarkit`` command (MSIS today; side-scan, single-beam and FLS next).

* :class:`Staged` -- a run's files are written into a hidden folder inside the output folder and
  moved into place only when the run succeeds (an error or an interrupt leaves no half-written
  output and no new empty folders); :func:`check_out_dir` checks an output folder can be made.
* :func:`run_app` -- runs the typer app: bad input (:class:`InputError`, click's usage errors)
  gives one line ``sonarkit: error: ...`` and exit 2, Ctrl-C exit 130 with ``sonarkit:
  interrupted``, SIGTERM exit 143 with ``sonarkit: terminated``, warnings one line each.
* :func:`progress_bar` -- the rich progress bar (on a terminal only).
* :func:`check_finite`, :func:`check_choice`, :func:`parse_range` -- option checks with messages
  that name the option.

This module imports only the standard library and typer (``sonarkit --help`` stays instant).
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Iterable, Optional, Sequence

import typer

from ..core.errors import InputError

__all__ = ["InputError", "Staged", "check_out_dir", "check_finite", "check_choice", "parse_range",
           "progress_bar", "echo", "run_app", "Interrupted", "plot_name"]

#: exit codes of a run stopped by a signal (the shell's 128 + signal number)
EXIT_SIGINT = 128 + signal.SIGINT            # 130
EXIT_SIGTERM = 128 + signal.SIGTERM          # 143


def echo(msg: str = "") -> None:
    """A line on standard output."""
    typer.echo(msg)


def plot_name(index: int) -> str:
    """The file name of scan ``index``'s PNG (one naming for every command)."""
    return f"scan_{int(index):04d}.png"


# --------------------------------------------------------------------------------------- output

def check_out_dir(out: Path) -> Path:
    """An output folder we can create: it, or its nearest existing ancestor, must be a writable
    folder. Raises :class:`InputError` naming ``out`` otherwise."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir():
        if not os.access(out, os.W_OK | os.X_OK):
            raise InputError(f"{out}: the output folder is not writable")
        return out
    _check_nearest_folder(out, "cannot make this folder")
    return out


def _check_nearest_folder(out: Path, cannot: str) -> None:
    """The nearest existing ancestor of ``out`` must be a writable folder (else ``OUT: CANNOT, ...``)."""
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{out}: {cannot}, {parent} is a file")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(f"{out}: {cannot}, {parent} is not writable")
            break


def check_out_file(out: Path) -> Path:
    """An output file we can write (checked before any work): not a folder, and its folder one we
    can make or write in. Raises :class:`InputError` naming ``out`` otherwise."""
    out = Path(out)
    if out.is_dir():
        raise InputError(f"{out}: is a folder, not a file to write")
    if out.exists() and not out.is_file():
        raise InputError(f"{out}: exists and is not a regular file")
    _check_nearest_folder(out, "cannot write here")
    return out


def first_beam(beams, input):
    """``(first beam, the rest)`` of a reader's beams, or one :class:`InputError` when there is
    none, which says why in the same line (the reader's warning, held until a beam came: a
    recording cut short before its first record had printed that warning and then the error)."""
    import itertools

    it = iter(beams)
    with warnings.catch_warnings(record=True) as held:
        warnings.simplefilter("always")
        first = next(it, None)
    if first is None:
        why = "; ".join(" ".join(str(w.message).split()).removeprefix(f"{input}: ") for w in held)
        raise InputError(f"{input}: no beams could be read" + (f" ({why})" if why else ""))
    for w in held:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return first, itertools.chain([first], it)


def make_out_dir(out: Path) -> Path:
    """Create ``out`` (checked with :func:`check_out_dir`) with a one-line error on failure."""
    out = check_out_dir(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot make the output folder ({exc.strerror})") from None
    return out


class Staged:
    """``with Staged(out) as stage:`` -- write a run's files into ``stage`` (a hidden folder
    inside ``out``); they are moved into ``out`` only when the block ends without an exception
    (an error, Ctrl-C or SIGTERM leaves ``out`` as it was and removes the folders this run made).

    ``replace`` lists glob patterns of files an earlier run wrote that this run's files replace as
    a set (default ``scan_*.png``): those this run did not write are removed, so that one folder
    never mixes two runs. Other files in ``out`` are left alone.
    """

    def __init__(self, out: Path, replace: Sequence[str] = ("scan_*.png",)):
        self.out = check_out_dir(out)
        self.replace = tuple(replace)
        # the folders this run creates, outermost first, to remove again on failure
        self.created = [p for p in reversed([self.out, *self.out.parents]) if not p.exists()]
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self.dir = Path(tempfile.mkdtemp(prefix=".sonarkit-", dir=self.out))
        except OSError as exc:
            self._remove_created()
            raise InputError(f"{out}: cannot make the output folder ({exc.strerror})") from None

    def __enter__(self) -> Path:
        return self.dir

    def _remove_created(self) -> None:
        for d in reversed(self.created):
            try:
                d.rmdir()
            except OSError:
                break

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and pending_interrupt() is not None:
            # an interrupt something swallowed: the run did not end as asked, keep nothing of it
            shutil.rmtree(self.dir, ignore_errors=True)
            self._remove_created()
            raise Interrupted(pending_interrupt())
        try:
            if exc_type is None:
                # (paths relative to the folder: a pattern may reach into a sub-folder)
                fresh = {f.relative_to(self.dir) for f in self.dir.rglob("*")}
                emptied = set()
                root = self.out.resolve()
                for pattern in self.replace:
                    for old in self.out.glob(pattern):
                        # never through a linked sub-folder into files outside the output folder
                        if old.parent != self.out and (old.parent.is_symlink() or root not in old.resolve().parents):
                            continue
                        if old.is_file() and old.relative_to(self.out) not in fresh:
                            old.unlink()
                            if old.parent != self.out:
                                emptied.add(old.parent)
                for d in emptied:               # a sub-folder the earlier run made, now empty
                    try:
                        d.rmdir()
                    except OSError:
                        pass
                for f in sorted(self.dir.rglob("*")):
                    rel = f.relative_to(self.dir)
                    if f.is_dir():
                        (self.out / rel).mkdir(parents=True, exist_ok=True)
                    else:
                        (self.out / rel).parent.mkdir(parents=True, exist_ok=True)
                        os.replace(f, self.out / rel)
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)
            if exc_type is not None:
                self._remove_created()
        return False


# --------------------------------------------------------------------------------------- checks

def check_finite(name: str, v: Optional[float], positive: bool = False, nonnegative: bool = False) -> None:
    """``v`` (``None``: not given) must be a finite number (positive / non-negative)."""
    if v is None:
        return
    if not math.isfinite(v) or (positive and v <= 0) or (nonnegative and v < 0):
        need = "a positive" if positive else "a non-negative" if nonnegative else "a finite"
        raise InputError(f"{name} must be {need} number, not {v}")


def check_choice(name: str, value: str, choices: Iterable[str]) -> str:
    """``value`` must be one of ``choices``."""
    choices = tuple(choices)
    if value not in choices:
        listed = ", ".join(choices[:-1]) + f" or {choices[-1]}" if len(choices) > 1 else choices[0]
        raise InputError(f"{name} must be {listed}, not '{value}'")
    return value


def parse_range(name: str, text: str, unit: str = "degrees", lo: float = -math.inf, hi: float = math.inf,
                example: str = "", strict_lo: bool = False, allow_equal: bool = False) -> tuple[float, float]:
    """``"MIN:MAX"`` as two finite floats with ``lo <= MIN < MAX <= hi`` (``strict_lo``:
    ``lo < MIN``; ``allow_equal``: ``MIN <= MAX``). ``MIN > MAX`` is refused unless ``hi`` is
    infinite and the caller checks the order itself (:func:`parse_pair`)."""
    a, b = parse_pair(name, text, unit, example)
    if not (a > lo if strict_lo else a >= lo) or b > hi or not (a <= b if allow_equal else a < b):
        rel = "<" if strict_lo else "<="
        order = "<=" if allow_equal else "<"
        bounds = f"{lo:g} {rel} MIN {order} MAX <= {hi:g}" if math.isfinite(hi) else f"{lo:g} {rel} MIN {order} MAX"
        raise InputError(f"{name} must satisfy {bounds} ({unit}), not '{text}'")
    return a, b


def parse_pair(name: str, text: str, unit: str = "degrees", example: str = "") -> tuple[float, float]:
    """``"A:B"`` as two finite floats, any order (the one "MIN:MAX" parser of every option)."""
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a, b = float(parts[0]), float(parts[1])
    except ValueError:
        eg = f", e.g. {example}" if example else ""
        raise InputError(f"{name} must be MIN:MAX in {unit}{eg}, not '{text}'") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise InputError(f"{name} must be two finite numbers MIN:MAX in {unit}, not '{text}'")
    return a, b


# ------------------------------------------------------------------------------------- terminal

def progress_bar():
    """A rich progress bar on standard error, shown only when it is a terminal (transient)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    transient=True, disable=not sys.stderr.isatty())


def _name_safe_streams() -> None:
    """Standard output and error write a file name that is not valid UTF-8 back as the bytes it
    was given (``surrogateescape``), as a UTF-8 locale's strict streams would fail on it (a
    traceback after the work was done)."""
    for stream in (sys.stdout, sys.stderr):
        reconf = getattr(stream, "reconfigure", None)
        if reconf is not None and getattr(stream, "errors", None) == "strict":
            try:
                reconf(errors="surrogateescape")
            except (ValueError, OSError, TypeError):
                pass


def _warning_line(message, category, filename, lineno, file=None, line=None):
    text = " ".join(str(message).split())            # one line whatever the message holds
    typer.echo(f"sonarkit: warning: {text}", err=True)


class Interrupted(BaseException):
    """Raised in the main thread by SIGINT / SIGTERM. A ``BaseException`` (like
    ``KeyboardInterrupt``) so that no ``except Exception`` swallows it and every ``with`` block
    (staged output, open sources) unwinds."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: the last SIGINT / SIGTERM this process received under :func:`run_app` (None: none). The handler
#: raises :class:`Interrupted`, but a library may swallow it (numba compiling a kernel catches
#: what is raised inside it): the staged output and :func:`run_app` look here too.
_PENDING: Optional[int] = None


def _on_signal(signum, frame):
    global _PENDING
    _PENDING = signum
    raise Interrupted(signum)


def _unraisable(hook):
    """A ``sys.unraisablehook`` that says nothing of our own interrupt raised where it cannot
    propagate (a signal landing in a C callback, as numba's compiler's object-cache notifier:
    CPython would print "Exception ignored ..." and a traceback). The signal is in
    :data:`_PENDING` and is reported once, by :func:`run_app`; anything else (a ``KeyboardInterrupt``
    that is not our signal's, say) goes to ``hook``."""
    def _hook(arg):
        exc = getattr(arg, "exc_value", None)
        if _PENDING is not None and exc is not None and _interrupt_behind(exc) is not None:
            return                               # ours, and run_app reports it
        hook(arg)
    return _hook


def pending_interrupt() -> Optional[int]:
    """The signal received under :func:`run_app` and not yet reported (None: none)."""
    return _PENDING


def _interrupt_behind(exc: BaseException) -> Optional[BaseException]:
    """The :class:`Interrupted` or ``KeyboardInterrupt`` an exception was raised from (None: none).
    A signal that lands while compiled code runs (a numba kernel) raises our handler's exception
    inside the call, and CPython reports it as ``SystemError: ... returned a result with an
    exception set`` with the interrupt as its cause."""
    seen = set()
    e = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, (Interrupted, KeyboardInterrupt)):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def _report_interrupt(exc: BaseException) -> int:
    """The one line of an interrupt (SIGTERM: ``sonarkit: terminated``, else ``sonarkit:
    interrupted``) and its exit code (143 / 130)."""
    sigterm = isinstance(exc, Interrupted) and exc.signum == signal.SIGTERM
    typer.echo(f"sonarkit: {'terminated' if sigterm else 'interrupted'}", err=True)
    return EXIT_SIGTERM if sigterm else EXIT_SIGINT


def _usage_error_line(exc) -> str:
    """Click's usage error as one line: its message, and the command's help to look at."""
    msg = " ".join(exc.format_message().split()).rstrip(".")
    ctx = getattr(exc, "ctx", None)
    where = f" (see '{ctx.command_path} --help')" if ctx is not None and getattr(ctx, "command_path", None) else ""
    return f"{msg}{where}"


def _is_usage_error(exc: BaseException) -> bool:
    # click's, or the copy of click that newer typer releases bundle: both have exit_code and
    # format_message; FileError / UsageError / BadParameter ... all derive from ClickException
    return (hasattr(exc, "format_message") and hasattr(exc, "exit_code")
            and any(c.__name__ == "ClickException" for c in type(exc).__mro__))


def run_app(app, argv: Optional[list[str]] = None) -> None:
    """Run the typer ``app`` on ``argv`` and exit with its code (never returns).

    0 success; 2 bad input or usage (one line ``sonarkit: error: ...``); 130 Ctrl-C (``sonarkit:
    interrupted``); 143 SIGTERM (``sonarkit: terminated``). Anything else is a bug and keeps its
    traceback.
    """
    global _PENDING
    old_showwarning = warnings.showwarning
    old_unraisable = sys.unraisablehook
    old_handlers = {}
    _PENDING = None
    code = 0
    try:
        try:
            # (inside the try: a signal landing while these are set up is reported, and they are
            # put back)
            warnings.showwarning = _warning_line
            sys.unraisablehook = _unraisable(old_unraisable)
            _name_safe_streams()
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    old_handlers[sig] = signal.signal(sig, _on_signal)
                except ValueError:               # not the main thread: leave signals alone
                    pass
            rv = app(args=argv, prog_name="sonarkit", standalone_mode=False)
            # typer returns Exit's code in non-standalone mode (and 130 for a KeyboardInterrupt it
            # caught itself); a command returns None
            code = rv if isinstance(rv, int) and not isinstance(rv, bool) else 0
            if _PENDING is not None and code != EXIT_SIGINT:
                # the handler's exception was swallowed on the way (see _PENDING): report it now
                code = _report_interrupt(Interrupted(_PENDING))
            elif code == EXIT_SIGINT:
                typer.echo("sonarkit: interrupted", err=True)
        except (Interrupted, KeyboardInterrupt) as exc:
            code = _report_interrupt(exc)
        except InputError as exc:
            typer.echo(f"sonarkit: error: {' '.join(str(exc).split())}", err=True)
            code = 2
        except typer.Exit as exc:
            code = exc.exit_code
        except typer.Abort:
            typer.echo("sonarkit: aborted", err=True)
            code = EXIT_SIGINT
        except Exception as exc:
            intr = _interrupt_behind(exc)
            if intr is not None:
                code = _report_interrupt(intr)
            elif not _is_usage_error(exc):
                raise
            else:
                typer.echo(f"sonarkit: error: {_usage_error_line(exc)}", err=True)
                code = 2
    finally:
        warnings.showwarning = old_showwarning
        sys.unraisablehook = old_unraisable
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
        _PENDING = None
    sys.exit(code)
