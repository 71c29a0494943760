"""``pocore demo`` and ``pocore sweep``: the paper's contact experiment with the gateware in the
loop (:mod:`pocore.sim.closedloop`), through CXXRTL.

``demo``
    Four conditions (:data:`DEMO_CONDITIONS`: no PO/PC, the host's software PO/PC, the gateware
    PO/PC, and the gateware PO/PC with the injected damper) on one scenario: a metrics table, a
    figure like the paper's Figs. 9–11 and, with ``--json``, the report.
``sweep``
    The wall's stiffness from 0.5 to 20 times the passivity limit; for each of those conditions,
    whether
    the true port energy stays at least ``-ε`` and the contact stays bounded (the Z-width
    picture of Colgate and Brown).

The demo's runs go to worker processes, two at a time by default (this machine's cores); the
sweep's points go to ``dask.distributed`` (:mod:`~pocore.tools.cluster`): a ``LocalCluster`` of
two workers by default. Local workers compile nothing, as the parent compiles the harness once
into the CXXRTL cache first.
"""

import argparse
import dataclasses
import json
import math
import multiprocessing
import time

import numpy as np

from ..plant.contact import GRASPS, ContactScenario, scenario_record
from ..po_pc import SOURCES
from ..sim.closedloop import BACKENDS, run_closed_loop
from . import cluster
from ._command import (
    JSON_HELP,
    Command,
    core_clock_hz,
    non_negative_float,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
)
from ._progress import ProgressBar, stderr_log

__all__ = ["DEMO_SCENARIO", "DEMO_CONDITIONS", "GROWTH_HOLD_S", "SWEEP_SCENARIO",
           "SWEEP_MULTIPLES", "ENERGY_EPSILON_MJ", "GROWTH_TOLERANCE", "GROWTH_FLOOR_RAD_S",
           "compile_loop_cores", "run_conditions", "demo_report", "format_demo", "plot_demo",
           "contact_bounded", "sweep_row", "sweep_point", "sweep_report", "plot_sweep",
           "finish_report", "main_demo", "main_sweep", "COMMANDS"]

#: The demo's scenario: the wall at 5x the passivity limit, a 1.1 s approach, press, hold and
#: slow withdrawal.
DEMO_SCENARIO = ContactScenario(approach_s=0.1, press_s=0.1, hold_s=0.3, withdraw_s=0.4)
#: The conditions that the demo and the sweep run.
DEMO_CONDITIONS = ("off", "software", "gateware", "gateware+damping")
#: The hold of the sweep and the Z-width map, in seconds. Their growth test compares the hold's
#: first and last thirds, and over the demo's 0.3 s a dither of a count or two on the wall's
#: surface can swing more in the last 0.1 s than in the first without growing. Over a 1.2 s hold
#: the light grasp's point at 1x K_lim with the PO/PC and the damper swings by 0.06 to 0.16 rad/s
#: from one 0.1 s window to the next, with no trend. A slow loss of energy shows only over a long
#: hold too.
GROWTH_HOLD_S = 0.9
#: The sweep's scenario: the demo's, with a hold of :data:`GROWTH_HOLD_S` and a short withdrawal
#: (the sweep looks at the hold).
SWEEP_SCENARIO = dataclasses.replace(DEMO_SCENARIO, hold_s=GROWTH_HOLD_S, withdraw_s=0.1)
#: The sweep's wall stiffnesses, as multiples of the passivity limit.
SWEEP_MULTIPLES = (0.5, 1, 2, 3, 5, 7, 10, 15, 20)
#: How far below zero the true port energy may go and still count as passive, in mJ.
ENERGY_EPSILON_MJ = 0.05

_progress_queue = None


def _init_worker(queue):
    global _progress_queue
    _progress_queue = queue


def _run_job(job):
    key, scenario, condition, backend, cache_dir, vcd = job

    def report(fraction):
        if _progress_queue is not None:
            _progress_queue.put((key, fraction))

    traces, metrics = run_closed_loop(scenario, condition, backend=backend, cache_dir=cache_dir,
                                      progress=report, vcd=vcd)
    return key, traces, metrics


def compile_loop_cores(scenarios, *, cache_dir=None, log=None):
    """Compile the closed loop's CXXRTL core (:func:`~pocore.sim.closedloop.core_library`) of
    each distinct core among ``scenarios``, and the compiled plant and emulators, into the
    cache, so that worker processes find them there and compile nothing (and forked ones
    convert nothing either)."""
    from ..sim.closedloop import core_library
    from ..sim.compiled_plant import compile_plant
    from ..sim.cxxrtl import default_cache_dir
    for config, mean_source in {(s.core, s.source == "mean") for s in scenarios}:
        core_library(config, mean_source=mean_source, cache_dir=cache_dir, log=log)
    compile_plant(cache_dir or default_cache_dir(), log)


def run_conditions(jobs, *, backend="cxxrtl", workers=2, progress=True, cache_dir=None,
                   vcd=None):
    """Run closed-loop jobs ``{key: (scenario, condition)}`` in ``workers`` processes; return
    ``{key: (traces, metrics)}``. ``vcd`` is ``{key: (path, start_s, length_s)}`` for the jobs
    that record one (see :class:`~pocore.sim.closedloop.HapticLoop`).

    Raises
    ------
    ValueError
        If ``workers`` is less than 1.
    """
    if workers < 1:
        raise ValueError(f"Workers must be at least 1, not {workers}")
    log = stderr_log() if progress else None
    if backend == "cxxrtl":
        compile_loop_cores([scenario for scenario, _ in jobs.values()], cache_dir=cache_dir,
                          log=log)
    if progress:
        log(f"running {len(jobs)} closed-loop runs, {min(workers, len(jobs))} at a time")
    bar = ProgressBar(jobs) if progress else None
    vcd = vcd or {}
    work = [(key, scenario, condition, backend, cache_dir, vcd.get(key))
            for key, (scenario, condition) in jobs.items()]
    results = {}
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    with context.Pool(min(workers, len(work)), initializer=_init_worker,
                      initargs=(queue,)) as pool:
        pending = pool.map_async(_run_job, work)
        while not pending.ready() or not queue.empty():
            try:
                key, fraction = queue.get(timeout=0.2)
            except Exception:               # queue.Empty: nothing new yet
                continue
            if bar:
                bar.update(key, fraction)
        for key, traces, metrics in pending.get():
            results[key] = (traces, metrics)
    if bar:
        for key in jobs:
            bar.update(key, 1.0)
    return results


def demo_report(scenario, runs, *, wall_s=None, backend="cxxrtl"):
    """Return the demo's JSON report from ``{condition: (traces, metrics)}``."""
    conditions = {condition: metrics for condition, (_, metrics) in runs.items()}
    report = {
        "wall_stiffness_over_limit": scenario.wall_over_limit,
        "conditions": conditions,
        "scenario": scenario_record(scenario),
        "backend": backend,
        "energy_epsilon_mj": ENERGY_EPSILON_MJ,
    }
    if wall_s is not None:
        report["wall_s"] = round(wall_s, 1)
    return report


def format_demo(report):
    """Return the demo's metrics as a text table."""
    s = report["scenario"]
    lines = [
        f"contact at {s['wall_over_limit']:g}x K_lim (K = {s['k_wall_n_m_per_rad']:.3g} "
        f"N·m/rad, K_lim = {s['k_lim_n_m_per_rad']:.3g}; b = {s['viscous_damping']:g} "
        f"N·m·s/rad, Coulomb {s['coulomb_friction']:g} N·m, grasp {s['grasp_stiffness']:g} "
        f"N·m/rad, host {1 / s['host_period_s']:g} Hz, {s['clk_hz'] / 1e6:g} MHz, "
        f"{s['duration_s']:g} s; damper {s['b_inj']:g} N·m·s/rad, {s['damping_mode']}; "
        f"PO source {s['source']})",
        "",
    ]
    columns = [  # (key, heading, unit, format)
        ("bounces", "bounces", "", "d"),
        ("oscillations", "osc.", "", "d"),
        ("settle_ms", "settle", "ms", ".0f"),
        ("hold_position_pp_counts", "hold pp", "counts", ".1f"),
        ("hold_velocity_rms", "hold v", "rad/s", ".3f"),
        ("force_chatter_a", "chatter", "A", ".4f"),
        ("free_drag_mnm", "drag", "mN·m", ".4f"),
        ("true_energy_min_mj", "E_true min", "mJ", ".4f"),
        ("po_end_mj", "PO end", "mJ", ".4f"),
        ("pc_sign_flips", "PC flips", "", "d"),
        ("pc_rms_a", "PC rms", "A", ".4f"),
    ]
    width = 16
    lines.append(f"{'condition':<{width}} " + " ".join(f"{h:>10}" for _, h, _, _ in columns))
    lines.append(f"{'':<{width}} " + " ".join(f"{u:>10}" for _, _, u, _ in columns))
    for name, row in report["conditions"].items():
        cells = [f"{'-':>10}" if row[key] is None else f"{row[key]:>10{spec}}"
                 for key, _, _, spec in columns]
        lines.append(f"{name:<{width}} " + " ".join(cells))
    if "wall_s" in report:
        lines += ["", f"wall time {report['wall_s']:g} s ({report['backend']})"]
    return "\n".join(lines)


def plot_demo(scenario, runs, path):
    """Write the figure: position, velocity, energy (true and PO) and PC current against time,
    one column per condition."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(runs)
    fig, axes = plt.subplots(4, len(names), figsize=(4.2 * len(names), 9), sharex=True,
                             squeeze=False)
    for column, name in enumerate(names):
        traces = runs[name][0]
        t = traces["t"]
        ax = axes[:, column]
        ax[0].plot(t, traces["angle"] * 1e3, lw=0.8, label="device")
        ax[0].axhline(scenario.wall_angle * 1e3, color="k", lw=0.6, ls="--", label="wall")
        ax[0].set_title(name)
        ax[1].plot(t, traces["velocity"], lw=0.6)
        ax[2].plot(t, traces["true_energy"] * 1e3, lw=0.8, label="true")
        ax[2].plot(t, traces["po"] * 1e3, lw=0.8, label="PO")
        ax[3].plot(t, traces["pc"], lw=0.6, label="PC")
        if np.any(traces["damping"]):
            ax[3].plot(t, traces["damping"], lw=0.6, label="damping")
            ax[3].legend(fontsize=7)
        for row in ax:
            row.grid(True, lw=0.3)
        ax[3].set_xlabel("time (s)")
        if column == 0:
            ax[0].set_ylabel("angle (mrad)")
            ax[1].set_ylabel("velocity (rad/s)")
            ax[2].set_ylabel("energy (mJ)")
            ax[3].set_ylabel("PC and damping current (A)")
            ax[0].legend(fontsize=7)
            ax[2].legend(fontsize=7)
    fig.suptitle(f"Contact at {scenario.wall_over_limit:g}x the passivity limit, grasp "
                 f"{scenario.grasp_stiffness:g} N·m/rad (gateware through CXXRTL)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: How much the hold's velocity swing may differ from its first third to its last and still
#: count as not growing: a steady dither between two counts varies by a few percent from one
#: third to the next.
GROWTH_TOLERANCE = 1.25
#: The velocity swing, in rad/s, below which a hold counts as bounded whatever its growth: about
#: one count per 15 ms.
GROWTH_FLOOR_RAD_S = 0.1


def contact_bounded(traces, scenario):
    """Return whether the hold's oscillation does not grow: the velocity's peak-to-peak over
    the hold's last third is at most :data:`GROWTH_TOLERANCE` times that over its first third,
    or below :data:`GROWTH_FLOOR_RAD_S`."""
    (start, end), _ = scenario.phase_bounds()
    third = (end - start) / 3
    t, velocity = traces["t"], traces["velocity"]
    first = velocity[(t >= start) & (t < start + third)]
    last = velocity[(t >= end - third) & (t < end)]
    return bool(np.ptp(last) <= max(GROWTH_TOLERANCE * np.ptp(first), GROWTH_FLOOR_RAD_S))


def sweep_row(scenario, traces, metrics):
    """Return the sweep's row for one run of ``scenario``: its stiffness over the limit, whether
    it was passive and bounded, and its contact metrics."""
    return {"over_limit": scenario.wall_over_limit,
            "passive": metrics["true_energy_min_mj"] >= -ENERGY_EPSILON_MJ,
            "bounded": contact_bounded(traces, scenario), **metrics}


def sweep_point(scenario, condition, backend="cxxrtl", cache_dir=None):
    """Run one point of the sweep (on a worker of :mod:`~pocore.tools.cluster`); return its
    :func:`sweep_row`."""
    traces, metrics = run_closed_loop(scenario, condition, backend=backend, cache_dir=cache_dir)
    return sweep_row(scenario, traces, metrics)


def sweep_report(scenario, multiples, points):
    """Return the sweep's JSON report from ``{(multiple, condition): row}``, each row a
    :func:`sweep_row`."""
    rows = {condition: [] for condition in dict.fromkeys(c for _, c in points)}
    for (multiple, condition), row in sorted(points.items()):
        rows[condition].append(row)
    largest = {}
    for condition, points in rows.items():
        # The largest stiffness below which every point tried was passive and bounded.
        best = None
        for point in sorted(points, key=lambda p: p["over_limit"]):
            if not (point["passive"] and point["bounded"]):
                break
            best = point["over_limit"]
        largest[condition] = best
    return {"multiples": list(multiples), "energy_epsilon_mj": ENERGY_EPSILON_MJ,
            "conditions": rows, "largest_stable_over_limit": largest,
            "scenario": scenario_record(scenario)}


def plot_sweep(report, path):
    """Write the sweep's figure: each condition's passive and bounded points against the wall's
    stiffness."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3))
    for row, (condition, points) in enumerate(report["conditions"].items()):
        for point in points:
            good = point["passive"] and point["bounded"]
            ax.scatter(point["over_limit"], row, marker="o" if good else "x",
                       color="tab:green" if good else "tab:red")
    ax.set_xscale("log")
    ax.set_yticks(range(len(report["conditions"])), list(report["conditions"]))
    ax.set_xlabel("wall stiffness / K_lim")
    scenario = report["scenario"]
    ax.set_title(f"passive (E_true >= -{ENERGY_EPSILON_MJ} mJ) and bounded: o, otherwise x\n"
                 f"b = {scenario['viscous_damping']:g} N·m·s/rad, Coulomb "
                 f"{scenario['coulomb_friction']:g} N·m, T = {scenario['host_period_s']:g} s, "
                 f"K_lim = {scenario['k_lim_n_m_per_rad']:.3g} N·m/rad", fontsize=9)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main_demo(args):
    """Run ``pocore demo``."""
    scenario = dataclasses.replace(DEMO_SCENARIO.with_clock(args.clk_hz).with_grasp(args.grasp),
                                   wall_over_limit=args.wall_over_limit, seed=args.seed,
                                   source=args.source)
    vcd = None
    if args.vcd:
        hold_start = scenario.phase_bounds()[0][0]
        start_s = hold_start if args.vcd_start is None else args.vcd_start
        end_s = start_s + args.vcd_length
        # A window past the run's end would leave no file, or a shorter one than reported.
        if end_s > scenario.duration_s:
            raise SystemExit(f"pocore demo: the VCD window, {start_s:g} s to {end_s:g} s, ends "
                             f"after the run, at {scenario.duration_s:g} s")
        vcd = {"gateware": (args.vcd, start_s, args.vcd_length)}
    start = time.perf_counter()
    runs = run_conditions({c: (scenario, c) for c in DEMO_CONDITIONS}, workers=args.workers,
                          backend=args.backend, vcd=vcd)
    report = demo_report(scenario, runs, wall_s=time.perf_counter() - start,
                         backend=args.backend)
    if args.figure:
        plot_demo(scenario, runs, args.figure)
        report["figure"] = args.figure
    if vcd:
        report["vcd"] = {"path": args.vcd, "condition": "gateware", "start_s": vcd["gateware"][1],
                         "length_s": args.vcd_length}
    print(json.dumps(report, indent=1) if args.json else format_demo(report))
    if not args.json:
        if args.figure:
            print(f"figure: {args.figure}")
        if vcd:
            print(f"VCD of the gateware condition, {args.vcd_length * 1e3:g} ms from "
                  f"{vcd['gateware'][1]:g} s: {args.vcd}")
    return 0


def main_sweep(args):
    """Run ``pocore sweep``."""
    scenario = dataclasses.replace(SWEEP_SCENARIO.with_clock(args.clk_hz).with_grasp(args.grasp),
                                   seed=args.seed, source=args.source)
    multiples = args.multiples
    jobs = {(k, c): (dataclasses.replace(scenario, wall_over_limit=k), c, args.backend)
            for k in multiples for c in DEMO_CONDITIONS}
    start = time.perf_counter()
    runner = cluster.PointRunner(**cluster.runner_options(args))
    if args.backend == "cxxrtl" and runner.local:
        # Workers elsewhere compile for themselves, into their own machine's cache.
        compile_loop_cores([job[0] for job in jobs.values()], log=runner.log)
    with runner:
        runs = runner.run(sweep_point, jobs)
    report = sweep_report(scenario, multiples, runs)
    if finish_report(report, start, args, plot_sweep):
        return 0
    print(f"stiffness sweep, {len(jobs)} runs of {scenario.duration_s:g} s, "
          f"eps = {ENERGY_EPSILON_MJ} mJ")
    print(f"{'K / K_lim':>9} " + " ".join(f"{c:>16}" for c in DEMO_CONDITIONS))
    for index, multiple in enumerate(multiples):
        cells = []
        for condition in DEMO_CONDITIONS:
            point = report["conditions"][condition][index]
            cells.append(f"{'passive' if point['passive'] else 'ACTIVE':>8}"
                         f"{'/bounded' if point['bounded'] else '/GROWS':>8}")
        print(f"{multiple:>9g} " + " ".join(cells))
    for condition, largest in report["largest_stable_over_limit"].items():
        print(f"{condition}: largest stable stiffness "
              f"{'none' if largest is None else f'{largest:g}x K_lim'}")
    print(f"wall time {report['wall_s']:g} s")
    return 0


def finish_report(report, start, args, plot):
    """Add the wall time since ``start`` (``time.perf_counter()``) to ``report``, draw the figure
    with ``plot(report, path)`` if ``args.figure`` names one, and print the report as JSON if
    ``args.json``; return whether it did."""
    report["wall_s"] = round(time.perf_counter() - start, 1)
    if args.figure:
        plot(report, args.figure)
        report["figure"] = args.figure
    if args.json:
        print(json.dumps(report, indent=1))
    return args.json


def _multiples(text):
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}") \
            from None
    if not all(math.isfinite(value) and value > 0 for value in values):
        raise argparse.ArgumentTypeError(f"multiples must be finite and positive: {text!r}")
    # A repeated multiple would be one point shown twice, and count twice in the figures.
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"a multiple is repeated: {text!r}")
    return values


def _closed_loop_arguments(parser, figure, workers=True):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--clk-hz", type=core_clock_hz, default=DEMO_SCENARIO.clk_hz,
                        metavar="HZ",
                        help=f"Top's clock (default {DEMO_SCENARIO.clk_hz:,} Hz)")
    parser.add_argument("--figure", type=output_file, default=figure, metavar="FILE",
                        help=f"write the figure here (default {figure}; '' for none)")
    if workers:
        parser.add_argument("--workers", type=positive_int, default=2, metavar="N",
                            help="runs at a time, one process each (default 2)")
    parser.add_argument("--backend", choices=BACKENDS, default=BACKENDS[0],
                        help=f"simulator (default {BACKENDS[0]}; amaranth is about 100x slower)")
    parser.add_argument("--grasp", choices=tuple(GRASPS), default="light",
                        help="the operator's grasp: light (0.05 N·m/rad, Coulomb 1e-4 N·m) or "
                             "firm (0.3 N·m/rad, Coulomb 2e-4 N·m); default light")
    parser.add_argument("--seed", type=non_negative_int, default=DEMO_SCENARIO.seed, metavar="N",
                        help=f"the Hall sensor noise's seed (default {DEMO_SCENARIO.seed})")
    parser.add_argument("--source", choices=tuple(SOURCES), default=DEMO_SCENARIO.source,
                        help=f"the gateware PO/PC's energy source (default "
                             f"{DEMO_SCENARIO.source}); the others run a core without the mean "
                             f"source, as on the iCEBreaker, whose reset source is the "
                             f"reference; filtered is the low-pass that the iCEBreaker lacks")


def _demo_arguments(parser):
    _closed_loop_arguments(parser, "pocore-demo.png")
    parser.add_argument("--wall-over-limit", type=positive_float,
                        default=DEMO_SCENARIO.wall_over_limit,
                        metavar="X", help="wall stiffness as a multiple of the passivity limit "
                                          f"(default {DEMO_SCENARIO.wall_over_limit:g})")
    parser.add_argument("--vcd", type=output_file, metavar="FILE",
                        help="record every signal of the gateware condition's harness into FILE")
    parser.add_argument("--vcd-start", type=non_negative_float, metavar="S",
                        help="start of the VCD window, in seconds (default: the start of the "
                             "hold)")
    parser.add_argument("--vcd-length", type=positive_float, default=2e-3, metavar="S",
                        help="length of the VCD window, in seconds (default 2 ms)")


def _sweep_arguments(parser):
    _closed_loop_arguments(parser, "pocore-sweep.png", workers=False)
    cluster.add_arguments(parser)
    default = ",".join(f"{k:g}" for k in SWEEP_MULTIPLES)
    parser.add_argument("--multiples", type=_multiples, metavar="LIST", default=SWEEP_MULTIPLES,
                        help=f"comma-separated stiffnesses over the limit (default {default})")


COMMANDS = [
    Command("demo", "the paper's contact experiment, gateware in the loop: four conditions",
            _demo_arguments, main_demo),
    Command("sweep", "wall stiffness sweep, 0.5 to 20x the passivity limit (Z-width)",
            _sweep_arguments, main_sweep),
]
