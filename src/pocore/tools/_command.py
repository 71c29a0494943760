"""How a tool joins the ``pocore`` command: a :class:`Command` that adds its own arguments."""

import argparse
import dataclasses
import math
import os
from collections.abc import Callable

__all__ = ["Command", "positive_int", "int_at_least", "non_negative_int", "positive_float",
           "non_negative_float", "core_clock_hz", "output_file", "JSON_HELP"]

#: The help of every tool's ``--json`` flag.
JSON_HELP = "print the report as JSON"


@dataclasses.dataclass(frozen=True)
class Command:
    """One subcommand of ``pocore``.

    Members
    -------
    name : str
        The subcommand's name.
    help : str
        One line for ``pocore --help``.
    arguments : callable
        ``arguments(parser)`` adds the command's arguments to its ``argparse`` parser.
    run : callable
        ``run(args)`` runs the command and returns its exit status.
    """
    name: str
    help: str
    arguments: Callable
    run: Callable


def _int_at_least(text, least):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"must be at least {least}: {text!r}")
    return value


def positive_int(text):
    """Parse a command-line integer of at least 1."""
    return _int_at_least(text, 1)


def int_at_least(least):
    """Return a parser of a command-line integer of at least ``least``."""
    def parse(text):
        return _int_at_least(text, least)
    return parse


def non_negative_int(text):
    """Parse a command-line integer of at least 0."""
    return _int_at_least(text, 0)


def _finite_float(text, *, zero):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and (value > 0 or zero and value == 0)):
        bound = "0 or more" if zero else "above 0"
        raise argparse.ArgumentTypeError(f"must be a finite number {bound}: {text!r}")
    return value


def positive_float(text):
    """Parse a finite command-line number above 0."""
    return _finite_float(text, zero=False)


def non_negative_float(text):
    """Parse a finite command-line number of 0 or more."""
    return _finite_float(text, zero=True)


def core_clock_hz(text):
    """Parse a command-line clock, in hertz, that a :class:`~pocore.config.CoreConfig` takes
    (its PWM segments a whole number of cycles)."""
    from ..config import CoreConfig
    value = positive_int(text)
    try:
        CoreConfig(clk_hz=value)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return value


def output_file(text):
    """Parse the path of a file to write, checking that its directory exists: the runs that
    write one take minutes, and a path they cannot write should fail before them. ``''`` (no
    file) passes."""
    directory = os.path.dirname(text) or "."
    if text and not os.path.isdir(directory):
        raise argparse.ArgumentTypeError(f"no such directory: {directory!r}")
    return text
