"""How a tool joins the ``pocore`` command: a :class:`Command` that adds its own arguments."""

import argparse
import dataclasses
from collections.abc import Callable

__all__ = ["Command", "positive_int", "non_negative_int", "JSON_HELP"]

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


def non_negative_int(text):
    """Parse a command-line integer of at least 0."""
    return _int_at_least(text, 0)
