"""Benchmarks: scripts that measure and print figures; tests never assert on their timings.

Each module has a ``COMMAND``, a subcommand of ``pocore bench``.
"""

import importlib
import sys

from .._command import Command

__all__ = ["progress", "BENCH_MODULES", "COMMANDS"]

#: The modules of ``pocore bench``'s subcommands, in the order of the help.
BENCH_MODULES = ("velocity", "current", "observer", "damping", "size", "speed", "robustness",
                 "axes", "schedule")


def progress(line):
    """Print a progress line on standard error, where it does not mix with the figures."""
    print(line, file=sys.stderr, flush=True)


def _arguments(parser):
    benches = parser.add_subparsers(dest="bench", required=True)
    for name in BENCH_MODULES:
        command = importlib.import_module(f"{__name__}.{name}").COMMAND
        sub = benches.add_parser(command.name, help=command.help)
        command.arguments(sub)
        sub.set_defaults(handler=command.run)


COMMANDS = [Command("bench", "run a benchmark and print its figures", _arguments, None)]
