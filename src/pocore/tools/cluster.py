"""The points of a sweep, run on ``dask.distributed``.

``pocore sweep`` and ``pocore zwidth`` are many independent runs ("points"), each a function of
its arguments alone. :class:`PointRunner` runs them:

- on a ``LocalCluster`` of this machine, one single-threaded worker process per core by
  default (the scheduler on the loopback address, its HTTP server on a free port);
- on an existing cluster, given its scheduler's address (``tcp://HOST:PORT``), whose workers
  have the same pocore installed;
- or in this process (``serial``), for debugging and as the reference.

A point's result depends on its arguments only (every random draw comes from the scenario's
seed), so every way of running gives the same results, bit for bit. A point that fails is
reported and submitted once more; if it fails again it is reported and left out of the results,
and :class:`PointsFailed` is raised once every other point has finished. With ``out``, each
result is appended to a file of JSON lines as it arrives; a later run with the same file skips
the points found there, so an interrupted sweep resumes where it stopped.

The ``LocalCluster``'s workers are new processes that import the function by name, so a script
that makes a :class:`PointRunner` must guard its top level with ``if __name__ ==
"__main__":``, as for any ``multiprocessing`` spawn.
"""

import argparse
import hashlib
import json
import logging
import os

from ._progress import ProgressBar, stderr_log

__all__ = ["SERIAL", "PointsFailed", "point_id", "local_cores", "PointRunner", "check_scheduler",
           "add_arguments", "runner_options"]

#: The scheduler name that runs the points in this process, one after another.
SERIAL = "serial"
# The scheduler serves HTTP even without a dashboard, on port 8787 unless told otherwise; a
# second cluster on the machine would find it taken (a warning, and an error under pytest).
_ANY_PORT = "127.0.0.1:0"


class PointsFailed(RuntimeError):
    """Raised by :meth:`PointRunner.run` when points failed twice; the others' results are in
    ``results``.

    Members
    -------
    failures : dict
        ``{key: message}`` of the points that failed.
    results : dict
        ``{key: result}`` of the points that finished.
    """
    def __init__(self, failures, results):
        self.failures = failures
        self.results = results
        listed = "; ".join(f"{key!r}: {message}" for key, message in failures.items())
        super().__init__(f"{len(failures)} of {len(failures) + len(results)} points failed "
                         f"twice: {listed}")


def point_id(function, args):
    """Return the identity of the point ``function(*args)`` in an ``out`` file: a hash of the
    function's qualified name and the arguments' ``repr``."""
    text = f"{function.__module__}.{function.__qualname__}{args!r}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def local_cores():
    """Return the cores this process may run on: the default number of ``LocalCluster``
    workers."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:            # not on Linux
        return os.cpu_count() or 1


def _describe(error):
    return f"{type(error).__name__}: {error}"


def check_scheduler(scheduler):
    """Return ``scheduler`` if it is :data:`SERIAL` or a scheduler's address (``tcp://HOST:PORT``
    and the like).

    Raises
    ------
    TypeError
        If it is not a string.
    ValueError
        If it is neither.
    """
    if not isinstance(scheduler, str):
        raise TypeError(f"Scheduler must be a string, not {scheduler!r}")
    if scheduler != SERIAL and "://" not in scheduler:
        raise ValueError(f"Scheduler must be {SERIAL!r} or an address such as tcp://HOST:PORT, "
                         f"not {scheduler!r}")
    return scheduler


def _scheduler_argument(text):
    try:
        return check_scheduler(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


class PointRunner:
    """Runs points on a Dask cluster (or in this process), as a context manager that holds the
    cluster for every :meth:`run` inside it.

    Parameters
    ----------
    scheduler : str or None
        ``None`` for a new ``LocalCluster``; :data:`SERIAL` for this process; otherwise the
        address of a running scheduler, such as ``tcp://10.0.0.5:8786``.
    workers : int or None
        The ``LocalCluster``'s worker processes (one thread each); ``None`` for one per core
        (:func:`local_cores`).
    out : str or None
        A file of JSON lines: each finished point is appended to it, and the points already in
        it are not run again.
    progress : bool
        Whether to log on standard error and draw a progress bar over the points.
    log : callable or None
        ``log(message)`` for the runner's messages; :func:`~pocore.tools._progress.stderr_log`
        by default when ``progress``.
    timeout_s : float
        How long to try to reach a ``scheduler`` address, in seconds. Default 10.

    Raises
    ------
    TypeError
        If ``workers`` is not an integer or ``scheduler`` not a string.
    ValueError
        If ``workers`` is less than 1, or ``scheduler`` is neither :data:`SERIAL` nor an
        address with a scheme (``tcp://``, ``tls://``, ...).
    """
    def __init__(self, *, scheduler=None, workers=None, out=None, progress=True, log=None,
                 timeout_s=10):
        if workers is None:
            workers = local_cores()
        if not isinstance(workers, int) or isinstance(workers, bool):
            raise TypeError(f"Workers must be an integer, not {workers!r}")
        if workers < 1:
            raise ValueError(f"Workers must be at least 1, not {workers}")
        if scheduler is not None:
            check_scheduler(scheduler)
        if log is None and progress:
            log = stderr_log()
        self.scheduler = scheduler
        self.workers = workers
        self.out = out
        self.timeout_s = timeout_s
        self.progress = progress
        #: ``log(message)``: where the runner's messages go.
        self.log = log or (lambda message: None)
        self._cluster = self._client = None
        self._done = {}
        self._entered = False

    @property
    def local(self):
        """Whether the points run on this machine (a ``LocalCluster`` or this process)."""
        return self.scheduler is None or self.scheduler == SERIAL

    def __enter__(self):
        self._entered = True
        if self.out is not None:
            self._done = self._read_out()
        if self.scheduler == SERIAL:
            self.log("running the points in this process, one at a time")
            return self
        from dask.distributed import Client, LocalCluster
        if self.scheduler is None:
            self.log(f"starting a Dask LocalCluster of {self.workers} worker processes")
            self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                         processes=True, host="127.0.0.1",
                                         dashboard_address=_ANY_PORT, memory_limit=0,
                                         silence_logs=logging.ERROR)
            self._client = Client(self._cluster)
        else:
            try:
                self._client = Client(self.scheduler, timeout=self.timeout_s)
            except OSError as error:
                raise OSError(f"Cannot reach the Dask scheduler at {self.scheduler}: "
                              f"{error}") from error
            count = len(self._client.scheduler_info()["workers"])
            self.log(f"connected to the Dask scheduler at {self.scheduler}, {count} workers")
        return self

    def __exit__(self, *exc):
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None
        self._entered = False

    def _read_out(self):
        done = {}
        if not os.path.exists(self.out):
            return done
        with open(self.out) as f:
            for number, line in enumerate(f, 1):
                try:
                    record = json.loads(line)
                    done[record["id"]] = record["result"]
                except (ValueError, KeyError, TypeError):
                    # A line cut short when a run was stopped: its point runs again.
                    self.log(f"{self.out}, line {number}: not a finished point; ignored")
        return done

    def _record(self, identity, key, result):
        if self.out is not None:
            line = json.dumps({"id": identity, "key": key, "result": result})
            with open(self.out, "a") as f:
                f.write(line + "\n")

    def run(self, function, points):
        """Run ``function(*args)`` for each ``{key: args}`` of ``points``; return
        ``{key: result}`` in the order of ``points``.

        ``function`` must be importable by name (a module's top-level function) and its result
        JSON-serializable when there is an ``out`` file.

        Raises
        ------
        RuntimeError
            If called outside the runner's ``with`` block.
        PointsFailed
            If any point failed twice.
        """
        if not self._entered:
            raise RuntimeError("PointRunner.run() must be called inside 'with PointRunner(...)'")
        identities = {key: point_id(function, args) for key, args in points.items()}
        results = {key: self._done[identity] for key, identity in identities.items()
                   if identity in self._done}
        pending = {key: args for key, args in points.items() if key not in results}
        if results:
            self.log(f"{len(results)} of {len(points)} points found in {self.out}; running "
                      f"the other {len(pending)}")
        bar = ProgressBar(points) if self.progress and points else None
        if bar:
            for key in results:
                bar.update(key, 1.0)
        failures = {}

        def finished(key, result):
            self._record(identities[key], key, result)
            self._done[identities[key]] = result
            results[key] = result
            if bar:
                bar.update(key, 1.0)

        def failed(key, attempt, message):
            if attempt == 1:
                self.log(f"point {key!r} failed ({message}); running it once more")
                return True
            self.log(f"point {key!r} failed again ({message}); left out")
            failures[key] = message
            return False

        if self._client is None:
            for key, args in pending.items():
                for attempt in (1, 2):
                    try:
                        result = function(*args)
                    except Exception as error:
                        if failed(key, attempt, _describe(error)):
                            continue
                    else:
                        finished(key, result)
                    break
        else:
            self._run_on_cluster(function, pending, finished, failed)
        ordered = {key: results[key] for key in points if key in results}
        if failures:
            raise PointsFailed(failures, ordered)
        return ordered

    def _run_on_cluster(self, function, pending, finished, failed):
        from dask.distributed import as_completed
        futures = {self._client.submit(function, *args, pure=False): (key, 1)
                   for key, args in pending.items()}
        completed = as_completed(list(futures))
        for future in completed:
            key, attempt = futures.pop(future)
            if future.status == "finished":
                finished(key, future.result())
            else:
                try:
                    message = _describe(future.exception())
                except Exception as error:   # a cancelled future has no exception to give
                    message = _describe(error)
                if failed(key, attempt, message):
                    retry = self._client.submit(function, *pending[key], pure=False)
                    futures[retry] = (key, 2)
                    completed.add(retry)
            future.release()


def add_arguments(parser):
    """Add the runner's options to a command's ``argparse`` parser: ``--workers``,
    ``--scheduler``, ``--serial`` and ``--out``."""
    from ._command import output_file, positive_int
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help=f"worker processes of the local Dask cluster (default one per "
                             f"core, here {local_cores()})")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", type=_scheduler_argument, metavar="ADDRESS",
                       help="run on an existing Dask cluster, e.g. tcp://HOST:8786, whose "
                            "workers have this pocore installed")
    where.add_argument("--serial", action="store_true",
                       help="run the points in this process, one at a time")
    parser.add_argument("--out", type=output_file, metavar="FILE",
                        help="append each finished point to FILE (JSON lines); rerunning the "
                             "same command skips the points already there")


def runner_options(args):
    """Return the :class:`PointRunner` options of the arguments that :func:`add_arguments`
    added."""
    return {"scheduler": SERIAL if args.serial else args.scheduler, "workers": args.workers,
            "out": args.out}
