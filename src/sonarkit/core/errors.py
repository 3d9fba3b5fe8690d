"""Exceptions and warnings that the command line turns into one-line messages."""

from __future__ import annotations


class InputError(Exception):
    """A user's input is wrong: unreadable file, wrong format, bad parameter.

    The message names the file and the problem in one line; the CLI prints it and exits 2.
    """


class FormatError(InputError):
    """A file is not of the format its reader expects."""


class TruncatedDataWarning(UserWarning):
    """A recording is truncated or partly corrupt; the readable part was returned."""


class BeamsLeftOutWarning(UserWarning):
    """A writer left out beams that its format cannot store (the others were written)."""
