"""Progress on standard error for the long commands: a bar over a set of runs, and a log of
timed steps."""

import sys
import time

__all__ = ["ProgressBar", "stderr_log"]


class ProgressBar:
    """A progress bar on standard error: redrawn in place on a terminal, a line per 10 %
    otherwise."""
    def __init__(self, keys, stream=None):
        self.stream = stream or sys.stderr
        self.done = dict.fromkeys(keys, 0.0)
        self.start = time.perf_counter()
        self._printed = -1

    def update(self, key, fraction):
        self.done[key] = fraction
        total = sum(self.done.values()) / len(self.done)
        elapsed = time.perf_counter() - self.start
        filled = int(30 * total)
        line = (f"[{'#' * filled}{'.' * (30 - filled)}] {100 * total:5.1f} %  "
                f"{elapsed:5.0f} s")
        if self.stream.isatty():
            self.stream.write("\r" + line)
            if total >= 1.0:
                self.stream.write("\n")
        elif int(10 * total) > self._printed:
            self._printed = int(10 * total)
            self.stream.write(line + "\n")
        self.stream.flush()


def stderr_log(stream=None):
    """Return a ``log(message)`` that prints each message on standard error at once, with the
    seconds since it was made."""
    stream = stream or sys.stderr
    start = time.perf_counter()

    def log(message):
        stream.write(f"[{time.perf_counter() - start:5.1f} s] {message}\n")
        stream.flush()
    return log
