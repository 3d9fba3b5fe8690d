"""The ``sonarkit`` command line: one module per command group, thin wrappers over the library.

* :mod:`.common` -- the plumbing every command shares (staged output, one-line errors, exit codes
  of interrupts, progress bar, warnings, option checks);
* :mod:`.msis` (``msis corners``, ``msis live``), :mod:`.segment` (``segment evaluate``,
  ``segment run``), :mod:`.sim`, :mod:`.eval`, :mod:`.bench`,
  :mod:`.convert` (``convert``, ``formats``), :mod:`.demo`.

Modules here import only typer and the standard library at the top; numpy, numba, OpenCV and
matplotlib are imported inside the commands, so ``sonarkit --help`` is instant. The algorithm
packages never import this package.
"""

from __future__ import annotations

from typing import Optional

import typer

from .bench import bench_app
from .common import run_app
from .convert import convert_cmd, formats_cmd
from .demo import demo_cmd
from .echo import echo_app
from .eval import eval_app
from .fls import fls_app
from .msis import msis_app
from .segment import segment_app
from .sidescan import sidescan_app
from .sim import sim_app

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="sonarkit: sonar recordings to navigation features (MSIS corners, segmentation study, ...).")


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"sonarkit {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and exit")) -> None:
    """sonarkit: sonar recordings to navigation features (MSIS corners, segmentation study, ...)."""


app.add_typer(msis_app, name="msis")
app.add_typer(segment_app, name="segment")
app.add_typer(sidescan_app, name="sidescan")
app.add_typer(echo_app, name="echo")
app.add_typer(fls_app, name="fls")
app.add_typer(sim_app, name="sim")
app.add_typer(eval_app, name="eval")
app.add_typer(bench_app, name="bench")
app.command("formats")(formats_cmd)
app.command("convert")(convert_cmd)
app.command("demo")(demo_cmd)


def main(argv: Optional[list[str]] = None) -> None:
    """The ``sonarkit`` entry point: run the command line on ``argv`` (default ``sys.argv[1:]``)
    and exit with its code (see :func:`.common.run_app`)."""
    run_app(app, argv)


__all__ = ["app", "main"]
