"""Benchmarks: scripts that measure and print figures; tests never assert on their timings."""

import sys

__all__ = ["progress"]


def progress(line):
    """Print a progress line on standard error, where it does not mix with the figures."""
    print(line, file=sys.stderr, flush=True)
