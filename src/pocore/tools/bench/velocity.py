"""Velocity benchmark: T, M and M/T estimators in the Amaranth simulator against the encoder model.

Every row comes from a gateware simulation of :class:`~pocore.tmethod.QuadratureDecoder` feeding
all three estimators, driven by exact encoder edge times from :mod:`pocore.plant`.

Metrics
-------
For constant speeds, each update's relative error is ``(estimate - true) / true``; the row gives
its RMS and maximum over the updates after the start (the T-method's documented zero at the first
edge is skipped). For the sinusoid, errors are against the true velocity at the update and are
divided by the peak speed, since the speed passes through zero. ``latency_us`` is the mean delay
from the input change that ends a measurement to its update, decoder included; for the M-method
it is the delay from the end of the window.
"""

import concurrent.futures
import dataclasses
import math
import os
import time

import numpy as np
from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In

from ... import plant
from ...config import DEFAULT_CONFIG
from ...interfaces import connect
from ...sim.testbench import (
    CycleCounter,
    drive_encoder,
    record_updates,
    run_simulation,
    sample_periodically,
)
from ...tmethod import (
    MMethodVelocity,
    MTMethodVelocity,
    QuadratureDecoder,
    TMethodVelocity,
)
from .._command import Command, output_file
from . import progress

__all__ = ["VelocityHarness", "VelocityScenario", "run_profile", "run_benchmark", "format_table",
           "plot_comparison", "DEFAULT_SPEEDS_RPM"]

DEFAULT_SPEEDS_RPM = (0.5, 1, 3, 10, 30, 100, 300, 1000, 3000)


class VelocityHarness(wiring.Component):
    """A decoder feeding every estimator under test, plus a cycle counter for timestamps.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    counts_per_rev : int
        Encoder counts per revolution.
    m_windows_s : tuple of float
        Windows of the M-method estimators, in seconds.
    mt_window_s : float
        Window of the M/T-method estimator, in seconds.

    Members
    -------
    a : In(1)
        Encoder channel A.
    b : In(1)
        Encoder channel B.
    """
    def __init__(self, *, clk_hz, counts_per_rev=DEFAULT_CONFIG.counts_per_rev,
                 m_windows_s=(1e-3, 1e-4), mt_window_s=1e-3):
        super().__init__({"a": In(1), "b": In(1)})
        self.decoder = QuadratureDecoder()
        self.counter = CycleCounter()
        self.estimators = {
            ("T", None): TMethodVelocity(clk_hz=clk_hz, counts_per_rev=counts_per_rev),
            ("MT", mt_window_s): MTMethodVelocity(clk_hz=clk_hz, counts_per_rev=counts_per_rev,
                                                  window_s=mt_window_s),
        }
        for window in m_windows_s:
            self.estimators[("M", window)] = MMethodVelocity(
                clk_hz=clk_hz, counts_per_rev=counts_per_rev, window_s=window)

    def elaborate(self, platform):
        m = Module()
        m.submodules.decoder = self.decoder
        m.submodules.counter = self.counter
        m.d.comb += [self.decoder.a.eq(self.a), self.decoder.b.eq(self.b)]
        for index, estimator in enumerate(self.estimators.values()):
            m.submodules[f"estimator_{index}"] = estimator
        connect(m, self.decoder.edges, *(estimator.edges for estimator in self.estimators.values()))
        return m


@dataclasses.dataclass(frozen=True)
class VelocityScenario:
    """Settings of a velocity benchmark run.

    Members
    -------
    clk_hz : int
        Clock frequency, in hertz.
    counts_per_rev : int
        Encoder counts per revolution.
    speeds_rpm : tuple of float
        Constant speeds to run.
    min_edges : int
        Least number of edges simulated per speed.
    min_windows : int
        Least number of 1 ms windows simulated per speed.
    sinusoid_peak_rpm : float
        Peak speed of the slow sinusoid.
    sinusoid_hz : float
        Frequency of the slow sinusoid; a quarter period either side of a turning point is run.
    """
    clk_hz: int = 12_000_000
    counts_per_rev: int = DEFAULT_CONFIG.counts_per_rev
    speeds_rpm: tuple = DEFAULT_SPEEDS_RPM
    min_edges: int = 6
    min_windows: int = 8
    sinusoid_peak_rpm: float = 60.0
    sinusoid_hz: float = 10.0


def run_profile(profile, duration, *, clk_hz, counts_per_rev=DEFAULT_CONFIG.counts_per_rev,
                encoder=None, m_windows_s=(1e-3, 1e-4), sample_every=None):
    """Simulate the harness along a motion and return the updates of every estimator.

    If ``sample_every`` is a number of cycles, the T-method's output is also sampled at that
    interval, between updates as well (``"samples"``: ``[(time_s, velocity_counts_per_s)]``).

    Returns
    -------
    dict
        ``{"edges": EdgeList, "rows": [(cycle, a, b)], "updates": {(method, window): [(time_s,
        velocity_counts_per_s, period_cycles)]}, "samples": [...], "estimators": {(method,
        window): block}, "cycles": int}``.
    """
    if encoder is None:
        encoder = plant.QuadratureEncoder(lines=counts_per_rev // 4)
    edges = encoder.edges(profile, duration)
    rows = edges.to_cycles(clk_hz)
    harness = VelocityHarness(clk_hz=clk_hz, counts_per_rev=counts_per_rev,
                              m_windows_s=m_windows_s)
    end_cycle = math.ceil(duration * clk_hz)
    logs = {key: [] for key in harness.estimators}
    recorders = [
        record_updates(harness.counter.cycle, est.updated, (est.velocity, est.period), logs[key])
        for key, est in harness.estimators.items()
    ]
    samples = []
    tmethod = harness.estimators[("T", None)]
    if sample_every:
        recorders.append(sample_periodically(harness.counter.cycle, (tmethod.velocity,),
                                             sample_every, samples))
    run_simulation(harness, [drive_encoder(harness.a, harness.b, rows, initial=edges.initial,
                                           end_cycle=end_cycle)],
                   clk_hz=clk_hz, background=recorders)
    updates = {}
    for key, log in logs.items():
        lsb = harness.estimators[key].velocity_lsb
        updates[key] = [(cycle / clk_hz, raw * lsb, period) for cycle, raw, period in log]
    samples = [(cycle / clk_hz, raw * tmethod.velocity_lsb) for cycle, raw in samples]
    return {"edges": edges, "rows": rows, "updates": updates, "samples": samples,
            "estimators": harness.estimators, "cycles": end_cycle}


def _latency_us(key, updates, rows, clk_hz):
    method, _ = key
    if method == "M":
        return 1e6 / clk_hz
    change_cycles = np.array([row[0] for row in rows])
    delays = []
    for t, _, _ in updates:
        cycle = round(t * clk_hz)
        index = np.searchsorted(change_cycles, cycle, side="right") - 1
        if index >= 0:
            delays.append(cycle - change_cycles[index])
    return float(np.mean(delays)) * 1e6 / clk_hz if delays else float("nan")


def _row(key, estimator, updates, rows, *, clk_hz, counts_per_rev, rpm, profile, true_velocity,
         normalise):
    method, window = key
    estimates = np.array([v for _, v, _ in updates])
    truth = np.array([true_velocity(t) for t, _, _ in updates])
    errors = (estimates - truth) / (normalise if normalise is not None else truth)
    counts_per_s = abs(rpm) * counts_per_rev / 60
    return {
        "method": method,
        "window_s": window,
        "profile": profile,
        "rpm": rpm,
        "clk_hz": clk_hz,
        "counts_per_rev": counts_per_rev,
        "m_cycles": clk_hz / counts_per_s,
        "updates": len(updates),
        "rms_rel_error": float(np.sqrt(np.mean(errors ** 2))) if len(errors) else float("nan"),
        "max_rel_error": float(np.max(np.abs(errors))) if len(errors) else float("nan"),
        "lsb_rpm": estimator.velocity_lsb * 60 / counts_per_rev,
        "latency_us": _latency_us(key, updates, rows, clk_hz),
    }


def _constant_speed_job(rpm, scenario):
    clk_hz, cpr = scenario.clk_hz, scenario.counts_per_rev
    interval = 60 / (rpm * cpr)
    duration = max((scenario.min_edges + 0.5) * interval,
                   (scenario.min_windows + 1) * 1e-3 + 2 * interval)
    result = run_profile(plant.constant_speed(rpm), duration, clk_hz=clk_hz, counts_per_rev=cpr)
    true_counts_per_s = rpm * cpr / 60
    rows = []
    for key, updates in result["updates"].items():
        if key[0] == "T":
            updates = updates[1:]           # the first edge after reset is reported as 0
        rows.append(_row(key, result["estimators"][key], updates, result["rows"], clk_hz=clk_hz,
                         counts_per_rev=cpr, rpm=rpm, profile="constant",
                         true_velocity=lambda t: true_counts_per_s, normalise=None))
    return rows, result["cycles"], None


def _sinusoid_profile(scenario):
    return plant.sinusoid(scenario.sinusoid_peak_rpm, scenario.sinusoid_hz)


def _sinusoid_job(scenario):
    # A quarter period either side of the first turning point.
    profile = _sinusoid_profile(scenario)
    cpr = scenario.counts_per_rev
    result = run_profile(profile, 0.5 / scenario.sinusoid_hz, clk_hz=scenario.clk_hz,
                         counts_per_rev=cpr, sample_every=scenario.clk_hz // 20_000)
    peak = scenario.sinusoid_peak_rpm * cpr / 60

    def true_velocity(t):
        return float(profile.velocity(t)) * cpr / (2 * math.pi)

    rows = []
    for key, updates in result["updates"].items():
        if key[0] == "T":
            updates = updates[1:]
        rows.append(_row(key, result["estimators"][key], updates, result["rows"],
                         clk_hz=scenario.clk_hz, counts_per_rev=cpr,
                         rpm=scenario.sinusoid_peak_rpm, profile="sinusoid",
                         true_velocity=true_velocity, normalise=peak))
    return rows, result["cycles"], (result["updates"], result["samples"])


def run_benchmark(scenario=VelocityScenario(), *, progress=None, workers=None):
    """Run every speed and the sinusoid; return ``(rows, sinusoid_updates, stats)``.

    Runs are spread over ``workers`` processes (default: one per CPU). ``progress``, if given,
    is called with a line of text as each run finishes.
    """
    jobs = [("sinusoid", _sinusoid_job, (scenario,))]
    jobs += [(f"{rpm:g} rpm", _constant_speed_job, (rpm, scenario))
             for rpm in sorted(scenario.speeds_rpm)]
    order = {"sinusoid": len(jobs)} | {f"{rpm:g} rpm": i for i, rpm in
                                        enumerate(sorted(scenario.speeds_rpm))}
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    started = time.perf_counter()
    outcomes = {}
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(function, *args): name for name, function, args in jobs}
        for future in concurrent.futures.as_completed(futures):
            name = futures[future]
            outcomes[name] = future.result()
            if progress:
                progress(f"[{len(outcomes)}/{len(jobs)}] {name}: {outcomes[name][1]} cycles, "
                         f"{time.perf_counter() - started:.0f} s")
    rows, cycles = [], 0
    for name in sorted(outcomes, key=order.get):
        job_rows, job_cycles, _ = outcomes[name]
        rows += job_rows
        cycles += job_cycles
    elapsed = time.perf_counter() - started
    stats = {"cycles": cycles, "wall_s": elapsed, "workers": workers,
             "cycles_per_s": cycles / elapsed}
    return rows, outcomes["sinusoid"][2], stats


def _method_label(row):
    if row["method"] == "T":
        return "T"
    return f"{row['method']} {row['window_s'] * 1e3:g}ms"


def format_table(rows):
    """Return the benchmark rows as a fixed-width text table."""
    header = (f"{'profile':<9} {'rpm':>7} {'method':<9} {'m':>9} {'updates':>7} "
              f"{'rms rel':>10} {'max rel':>10} {'0.6/m':>10} {'lsb rpm':>10} {'lat us':>7}")
    lines = [header, "-" * len(header)]
    for row in rows:
        target = f"{0.6 / row['m_cycles']:10.2e}" if row["method"] == "T" and \
            row["profile"] == "constant" else f"{'':>10}"
        lines.append(
            f"{row['profile']:<9} {row['rpm']:>7g} {_method_label(row):<9} "
            f"{row['m_cycles']:>9.1f} {row['updates']:>7d} {row['rms_rel_error']:>10.2e} "
            f"{row['max_rel_error']:>10.2e} {target} {row['lsb_rpm']:>10.4g} "
            f"{row['latency_us']:>7.2f}")
    return "\n".join(lines)


def plot_comparison(scenario, sinusoid_traces, path):
    """Draw the paper's Fig. 4 and Fig. 5 comparison on the sinusoid run and save it as a PNG.

    Panels: M-method at 1 ms, M-method at 0.1 ms, and T-method, each against the true speed.
    The T-method panel shows its updates and its output sampled at 20 kHz, which includes the
    standstill bound between edges.
    """
    updates, samples = sinusoid_traces
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    profile = _sinusoid_profile(scenario)
    counts_per_rev = scenario.counts_per_rev
    t = np.linspace(0, 0.5 / scenario.sinusoid_hz, 2000)
    true_rpm = plant.rad_s_to_rpm(profile.velocity(t))
    panels = [(("M", 1e-3), "M-method, 1 ms (Fig. 4a)"),
              (("M", 1e-4), "M-method, 0.1 ms (Fig. 4b)"),
              (("T", None), "T-method, every edge (Fig. 5b)")]
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 8), sharex=True)
    for ax, (key, title) in zip(axes, panels):
        points = updates.get(key, [])
        ts = np.array([p[0] for p in points])
        rpm = np.array([p[1] for p in points]) * 60 / counts_per_rev
        ax.plot(t * 1e3, true_rpm, color="0.6", lw=1, label="true")
        if key[0] == "T":
            ax.plot([p[0] * 1e3 for p in samples],
                    [p[1] * 60 / counts_per_rev for p in samples], lw=1, color="C1",
                    label="output at 20 kHz")
            ax.plot(ts * 1e3, rpm, ".", ms=3, color="C0", label="updates")
        else:
            ax.step(ts * 1e3, rpm, where="post", lw=1, label="estimate")
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("velocity (rpm)")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (ms)")
    fig.suptitle(f"{profile.name}, {counts_per_rev} counts/rev")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(args):
    """Run the benchmark from the command line (``pocore bench velocity``)."""
    import json

    scenario = VelocityScenario()
    if args.quick:
        # Two speeds, one full 1 ms window each and a faster sinusoid: every row and the
        # figure, in about a third of the cycles of three speeds over two windows.
        scenario = dataclasses.replace(scenario, speeds_rpm=(300, 3000), min_edges=3,
                                       min_windows=1, sinusoid_hz=200.0)

    rows, sinusoid_updates, stats = run_benchmark(scenario, progress=progress)
    if args.plot:
        plot_comparison(scenario, sinusoid_updates, args.plot)
        progress(f"wrote {args.plot}")
    if args.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"velocity estimators at {scenario.clk_hz / 1e6:g} MHz, "
              f"{scenario.counts_per_rev} counts/rev (Amaranth simulator, "
              f"{stats['cycles']} cycles in {stats['wall_s']:.0f} s on {stats['workers']} "
              f"processes)")
        print(format_table(rows))
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help="print rows as JSON")
    parser.add_argument("--plot", type=output_file, metavar="FILE",
                        help="write the Fig. 4/5 comparison PNG")
    parser.add_argument("--quick", action="store_true",
                        help="fewer speeds and edges, for a smoke run")


COMMAND = Command("velocity", "T, M and M/T velocity error against the encoder model", _arguments,
                  main)
