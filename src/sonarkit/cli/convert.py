"""``sonarkit formats`` and ``sonarkit convert``: the recording formats, and copying between them."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .common import InputError, check_choice, check_out_dir, echo, first_beam


#: the forward-looking sonar frame formats (``sonarkit fls classify`` / ``train`` read them; not
#: beam formats, so ``convert`` does not take them)
FLS_FORMATS = (
    ("oculus", "r ", ".oculus, .raw", "Blue Print Oculus SimplePingResult v1 / v2: captures, ViewPoint logs"),
    ("aris", "r ", ".aris", "Sound Metrics ARIS Explorer 1200 / 1800 / 3000 recordings"),
    ("image", "r ", ".png, .jpg, .tif, .bmp", "FLS frames as pictures, geometry from FRAME.png.json / geometry.json "
                                              "(--sidecar)"),
    ("rosbag", "r ", ".bag, ROS 2 folder", "ROS bags: marine_acoustic_msgs/ProjectedSonarImage, sensor_msgs/Image "
                                           "(--topic; pip install 'sonarkit[ros]')"),
    ("fls-npz", "rw", ".npz", "sonarkit's own FLS frame stack (polar frames, bearings, ranges, extras)"),
)


def formats_cmd():
    """List the recording formats sonarkit reads and writes."""
    from ..io.base import formats

    typer.echo("MSIS beams (msis corners / live, segment, convert):")
    for name, f in sorted(formats().items()):
        typer.echo(f"  {name:12s} {'rw' if f.write else 'r '}  {', '.join(f.extensions):24s} {f.description}")
    typer.echo("forward-looking sonar frames (fls classify / train):")
    for name, rw, ext, desc in FLS_FORMATS:
        typer.echo(f"  {name:12s} {rw}  {ext:24s} {desc}")


def output_format(output: Path, to: Optional[str]) -> str:
    """The format to write: ``--to``, else the one whose extension ``output`` has."""
    from ..io.base import formats

    fmts = formats()
    writable = sorted(n for n, f in fmts.items() if f.write is not None)
    if to is not None:
        return check_choice("--to", to, writable)
    name = Path(output).name.lower()
    for f in fmts.values():
        if f.write is not None and any(name.endswith(e) for e in f.extensions):
            return f.name
    raise InputError(f"{output}: cannot tell the format to write from the name: give --to "
                     f"({' | '.join(writable)})")


def input_format(input: Path, format: Optional[str]) -> str:
    """The format to read: ``--format``, else detected from the file's first bytes and name."""
    from ..core.errors import FormatError
    from ..io.base import detect_format, formats

    if format is not None:
        return check_choice("--format", format, sorted(formats()))
    def refuse(kind):
        raise InputError(f"{input}: a forward-looking sonar recording ({kind}); convert copies scanning-sonar beam "
                         f"recordings ({' | '.join(sorted(formats()))}); sonarkit fls classify reads it")

    try:
        fmt = detect_format(input)
    except FormatError as exc:
        if "empty" in str(exc):
            raise
        kind = _fls_kind(input)
        if kind is not None:
            refuse(kind)
        raise InputError(f"{input}: not a recording sonarkit recognises: give --format "
                         f"({' | '.join(sorted(formats()))}) if it is one") from None
    if fmt == "npz" and _fls_kind(input) is not None:     # a sonarkit-fls .npz is a zip as ours is
        refuse("sonarkit-fls .npz")
    return fmt


def _fls_kind(path: Path) -> Optional[str]:
    """The forward-looking sonar format of ``path`` by its content (never its name: a beam
    recording may be called anything): an Oculus capture or log, an ARIS recording, a
    sonarkit-fls .npz; else None."""
    from ..io.aris import sniff_aris
    from ..io.base import read_head
    from ..io.fls_npz import is_fls_npz
    from ..io.oculus import sniff_oculus

    try:
        head = read_head(path)
        if is_fls_npz(Path(path)):
            return "sonarkit-fls .npz"
    except Exception:               # unreadable: the beam readers say what it is
        return None
    if sniff_oculus(head) or (head.startswith(b"SQLite format 3") and Path(path).suffix.lower() == ".oculus"):
        return "oculus"
    return "aris" if sniff_aris(head) else None


def run_convert(input: Path, output: Path, format: Optional[str] = None, to: Optional[str] = None, say=echo) -> int:
    """Copy a recording into another format (beams streamed through; the writer writes a
    temporary file and renames it). Returns the number of beams."""
    from ..io.base import read_beams, write_beams

    to = output_format(output, to)
    if Path(output).resolve() == Path(input).resolve():
        raise InputError(f"{output}: the output would overwrite the input")
    if Path(output).exists() and not Path(output).is_file():   # a folder, a device, a FIFO
        raise InputError(f"{output}: exists and is not a regular file (refusing to replace it)")
    fmt = input_format(input, format)
    check_out_dir(Path(output).parent if str(Path(output).parent) else Path("."))
    _, beams = first_beam(read_beams(input, format=fmt), input)   # before anything is written
    n = 0

    def counted(it):
        nonlocal n
        for b in it:
            n += 1
            yield b

    write_beams(output, counted(beams), format=to)
    say(f"{input}: {n} beams -> {output}")
    return n


def convert_cmd(
    input: Path = typer.Argument(..., help="a recording sonarkit reads"),
    output: Path = typer.Argument(..., help="the file to write (format from --to or its extension)"),
    format: Optional[str] = typer.Option(None, "--format", help="the input's format (default: detect)"),
    to: Optional[str] = typer.Option(None, "--to", help="npz | seanet | ping360 | pingviewer (default: from OUT's extension)"),
):
    """Copy a recording into another format (e.g. a SeaNet log into sonarkit's open .npz)."""
    run_convert(input=input, output=output, format=format, to=to)
