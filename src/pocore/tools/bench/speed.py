"""Simulation speed of the closed loop: ``Top`` with the plant and the host in the loop
(:class:`pocore.sim.closedloop.HapticLoop`), in the Amaranth simulator and through CXXRTL.

Each backend runs the demo's scenario, gateware condition, from reset for a stretch of simulated
time: the host's frames at 1 kHz, the plant stepped every loop period (on CXXRTL in compiled
code, :mod:`pocore.sim.compiled_plant`). Only the run is timed, not the compile or the set-up.
``Top`` alone (pins idle, no plant) is measured as well, through CXXRTL, as the ceiling, in turn
with the CXXRTL loop and several times each, the fastest run of each kept. The loop's core is
compiled with a profile of a contact (:class:`~pocore.sim.cxxrtl.Training`), so ``Top`` alone is
compiled with one of its own workload, its pins idle
(:data:`~pocore.sim.training.TOP_ALONE_TRAINING_CYCLES` cycles), and the two are compared like
for like. Then the harness
alone (the loop's core, :func:`~pocore.sim.harness.loop_core`, with the compiled emulators of its
ADC, encoder, host and bridge at its pins, inputs idle), which is the ceiling of the closed
loop's gateware; then the closed loop with the plant stepped in Python every period, for
comparison. The CXXRTL loop's row also gives the share of its time spent in the gateware's
cycles (``gateware_share``, timed inside the compiled plant) and the gateware's speed there
(``gateware_cycles_per_s``): the design with its inputs moving, which the idle ceilings are not.
The ratios are also taken from rounds of short runs a few milliseconds apart (:func:`_rounds`),
which the machine's swings move less: in each, a stretch of the loop, as many cycles of ``Top``
alone, and a second instance of the loop's core replaying the inputs that the loop's core had in
that stretch, with no emulator, plant or Python
(:meth:`~pocore.sim.compiled_plant.CompiledEmulators.replay_inputs`): the design under the
loop's moving inputs, which ``Top`` alone does not pay, and the ceiling of a loop that cost
nothing.

Last, the sweep's throughput: points of ``pocore sweep`` (its scenario at 5x ``K_lim``, the
four conditions in turn) run in this process one after another and then on a Dask
``LocalCluster`` of two workers (:mod:`~pocore.tools.cluster`), each counted in points per hour
from its first point's submission to its last result (the cluster's start-up and the compile
are not counted), with whether both gave the same rows.
"""

import json
import sys
import time

from ..._validate import check_int
from ...config import DEFAULT_CONFIG
from .._command import (
    JSON_HELP,
    Command,
    core_clock_hz,
    int_at_least,
    non_negative_int,
    positive_int,
)

__all__ = ["run_benchmark", "main", "COMMAND"]

_CLK_HZ = DEFAULT_CONFIG.clk_hz


def _loop(backend, clk_hz, duration_s, cache_dir, plant_step=None):
    from ...sim.closedloop import HapticLoop
    from ..demo import DEMO_SCENARIO
    scenario = DEMO_SCENARIO.with_clock(clk_hz)
    start = time.perf_counter()
    loop = HapticLoop(scenario, "gateware", backend=backend, cache_dir=cache_dir,
                      plant_step=plant_step)
    setup_s = time.perf_counter() - start
    start = time.perf_counter()
    loop.run(duration_s=duration_s)
    wall_s = time.perf_counter() - start
    cycles = loop.periods * loop.period_cycles
    row = {"cycles_per_s": round(cycles / wall_s), "real_time_factor": cycles / wall_s / clk_hz,
           "simulated_s": duration_s, "wall_s": round(wall_s, 2), "setup_s": round(setup_s, 1)}
    if loop.gateware_s:
        # Where the compiled loop's time goes: the gateware's cycles, or the plant and Python.
        row["gateware_share"] = round(loop.gateware_s / wall_s, 3)
        row["gateware_cycles_per_s"] = round(cycles / loop.gateware_s)
    return row


def _alone(clk_hz, cycles, cache_dir, *, harness):
    """Cycles per second of ``Top`` (pins idle), or of the closed loop's core and its compiled
    emulators with their inputs idle (``harness``), through CXXRTL with no plant and no Python
    in the loop."""
    return _alone_runner(clk_hz, cache_dir, harness=harness)(cycles)


def _alone_runner(clk_hz, cache_dir, *, harness):
    """Return ``rate(cycles)``, which runs :func:`_alone`'s design, built once, for ``cycles``
    more cycles and returns its row. Both designs are compiled with a profile: the harness's
    core with the closed loop's (:func:`~pocore.sim.closedloop.core_library`), ``Top`` with
    :func:`~pocore.sim.training.train_top_alone`'s."""
    from ...config import CoreConfig
    from ...sim.closedloop import core_library, harness_max_bytes
    from ...sim.compiled_plant import CompiledEmulators
    from ...sim.cxxrtl import CxxrtlSimulation, compile_design, default_cache_dir
    from ...sim.training import idle_top, top_alone_training
    from ...top import Top
    from ..demo import DEMO_SCENARIO
    config = CoreConfig(clk_hz=clk_hz)
    if harness:
        sim = CxxrtlSimulation(None, library=core_library(
            config, mean_source=DEMO_SCENARIO.source == "mean", cache_dir=cache_dir))
        run = CompiledEmulators(sim, axes=1, max_bytes=harness_max_bytes(config, 1),
                                supply_channel=False,
                                cache_dir=cache_dir or default_cache_dir()).run
    else:
        run = idle_top(CxxrtlSimulation(None, library=compile_design(
            Top(config), cache_dir=cache_dir, training=top_alone_training())))

    def rate(cycles):
        start = time.perf_counter()
        run(cycles)
        per_s = cycles / (time.perf_counter() - start)
        return {"cycles_per_s": round(per_s), "real_time_factor": per_s / clk_hz}
    return rate


def _rounds(clk_hz, cache_dir, alone_rate, *, rounds, periods):
    """Return the ratios of :func:`run_benchmark`'s ``"rounds"``, from ``rounds`` rounds of
    short runs: ``periods`` loop periods of the closed loop (host frames included, as
    :meth:`HapticLoop.advance <pocore.sim.closedloop.HapticLoop.advance>` runs them); as many
    cycles of ``Top`` alone (``alone_rate``, :func:`_alone_runner`); then the same stretch of
    the loop's core's inputs replayed into a second instance of the core, which, given every
    input from reset, goes through the loop's states. The inputs are recorded from a third loop
    that runs each stretch first, untimed, for recording costs the loop about 2 % (a /tmp
    measurement); the loop is deterministic, so its stretches are the timed loop's. Each ratio
    is ``{"median", "quartiles"}``, the quartiles the first and third."""
    import statistics

    from ...sim.closedloop import HapticLoop
    from ..demo import DEMO_SCENARIO
    scenario = DEMO_SCENARIO.with_clock(clk_hz)
    timed, recorder = (HapticLoop(scenario, "gateware", backend="cxxrtl", cache_dir=cache_dir)
                       for _ in range(2))
    replayed = HapticLoop(scenario, "gateware", backend="cxxrtl", cache_dir=cache_dir).emulators
    # Room for the frame's periods that a stretch may run past its end.
    room = (periods + 20) * recorder.period_cycles

    def stretch(run):
        recorder.emulators.record_inputs(room)
        run(recorder)
        inputs = recorder.emulators.recorded_inputs()
        before = timed.periods
        start = time.perf_counter()
        run(timed)
        loop_s = time.perf_counter() - start
        if len(inputs) != (timed.periods - before) * timed.period_cycles:
            raise RuntimeError("The recorded stretch of the loop is not the timed one")
        start = time.perf_counter()
        replayed.replay_inputs(inputs)
        return len(inputs) / loop_s, len(inputs) / (time.perf_counter() - start), len(inputs)

    # The first stretch finds the ADC's phase; its figures are not kept.
    stretch(lambda loop: (loop.configure(), loop.advance(periods)))
    ratios = {"loop_over_top_alone": [], "replay_over_top_alone": [], "loop_over_replay": []}
    for _ in range(rounds):
        loop_rate, replay_rate, cycles = stretch(lambda loop: loop.advance(periods))
        top_rate = alone_rate(cycles)["cycles_per_s"]
        ratios["loop_over_top_alone"].append(loop_rate / top_rate)
        ratios["replay_over_top_alone"].append(replay_rate / top_rate)
        ratios["loop_over_replay"].append(loop_rate / replay_rate)
    report = {"rounds": rounds, "periods_each": periods}
    for name, values in ratios.items():
        first, _, third = statistics.quantiles(values, n=4)
        report[name] = {"median": statistics.median(values), "quartiles": [first, third]}
    return report


def _fastest(rows):
    """Return the fastest of ``rows`` (by ``cycles_per_s``), with every row's speed in
    ``cycles_per_s_each``, in the order run."""
    best = max(rows, key=lambda row: row["cycles_per_s"])
    return {**best, "cycles_per_s_each": [row["cycles_per_s"] for row in rows]}


def _sweep_throughput(scenario, points, workers, cache_dir, say):
    from ..cluster import SERIAL, PointRunner
    from ..demo import DEMO_CONDITIONS, compile_loop_cores, sweep_point
    jobs = {index: (scenario, DEMO_CONDITIONS[index % len(DEMO_CONDITIONS)], "cxxrtl",
                    cache_dir) for index in range(points)}
    compile_loop_cores([scenario], cache_dir=cache_dir)
    rows, report = {}, {"points": points, "workers": workers,
                        "point_simulated_s": scenario.duration_s}
    runs = (("serial", {"scheduler": SERIAL}, "in this process"),
            ("local_cluster", {"workers": workers}, f"on a LocalCluster of {workers} workers"))
    for name, options, where in runs:
        say(f"sweep throughput: {points} points {where}")
        with PointRunner(progress=False, **options) as runner:
            start = time.perf_counter()
            rows[name] = runner.run(sweep_point, jobs)
            wall_s = time.perf_counter() - start
        report[name] = {"points_per_hour": round(points * 3600 / wall_s, 1),
                        "wall_s": round(wall_s, 1)}
    report["speedup"] = report["local_cluster"]["points_per_hour"] / \
        report["serial"]["points_per_hour"]
    report["same_results"] = rows["serial"] == rows["local_cluster"]
    return report


def run_benchmark(*, clk_hz=_CLK_HZ, amaranth_s=0.004, cxxrtl_s=0.1, repeats=3, rounds=40,
                  round_periods=500, sweep_points=4, sweep_scenario=None, workers=2,
                  cache_dir=None, progress=None):
    """Return the report: ``{"clk_hz", "plant", "backends": {"amaranth": {...}, "cxxrtl":
    {...}}, "speedup", "top_alone_cxxrtl", "harness_alone_cxxrtl", "cxxrtl_python_plant",
    "loop_over_top_alone", "rounds", "repeats", "sweep", "sweep_points_per_hour"}``.
    ``"rounds"`` has the medians and quartiles of three ratios over ``rounds`` rounds of short
    runs, ``round_periods`` loop periods each (:func:`_rounds`): ``"loop_over_top_alone"``, the
    steadier figure on a machine whose speed moves; ``"replay_over_top_alone"``, the loop's core
    under the loop's own inputs with nothing else in the loop (the ceiling of a loop that cost
    nothing); and ``"loop_over_replay"``, what the loop's own work, the emulators, the plant and
    the host's Python, leaves of that. ``"sweep"`` runs
    ``sweep_points`` points of ``sweep_scenario`` (default: the sweep's, at 5x ``K_lim``);
    ``"sweep_points_per_hour"`` is its two throughputs, ``{"serial", "local_cluster"}``, in
    points per hour. Both are left out when ``sweep_points`` is 0.

    The CXXRTL closed loop and ``Top`` alone, whose ratio is the figure that matters, run
    ``repeats`` times each, in turn, and each row is the fastest of its runs (the speed of
    each run in ``cycles_per_s_each``): this machine's speed moves by a tenth within minutes,
    and the fastest run is the one least slowed by whatever else it was doing.

    Raises
    ------
    TypeError
        If ``repeats``, ``rounds`` or ``round_periods`` is not an integer.
    ValueError
        If ``repeats`` or ``round_periods`` is less than 1, or ``rounds`` less than 2.
    """
    check_int("Repeats", repeats, minimum=1)
    check_int("Rounds", rounds, minimum=2)           # two at least, for the quartiles
    check_int("Periods a round", round_periods, minimum=1)
    say = progress or (lambda text: None)
    say(f"Amaranth simulator: {amaranth_s * 1e3:g} ms of the closed loop")
    amaranth = _loop("amaranth", clk_hz, amaranth_s, cache_dir)
    alone_rate = _alone_runner(clk_hz, cache_dir, harness=False)
    loops, alones = [], []
    for repeat in range(1, repeats + 1):
        say(f"CXXRTL: {cxxrtl_s * 1e3:g} ms of the closed loop, then Top alone with its pins "
            f"idle (run {repeat} of {repeats}; compiled once, then cached)")
        loops.append(_loop("cxxrtl", clk_hz, cxxrtl_s, cache_dir))
        alones.append(alone_rate(round(cxxrtl_s * clk_hz)))
    cxxrtl, alone = _fastest(loops), _fastest(alones)
    say(f"CXXRTL: {rounds} rounds of {round_periods} loop periods of the closed loop, as many "
        f"cycles of Top alone, and the loop's core replaying the loop's inputs")
    rounds_report = _rounds(clk_hz, cache_dir, alone_rate, rounds=rounds, periods=round_periods)
    say("CXXRTL: the harness alone, inputs idle")
    harness = _alone(clk_hz, round(cxxrtl_s * clk_hz), cache_dir, harness=True)
    say(f"CXXRTL: {cxxrtl_s * 1e3:g} ms of the closed loop with the plant stepped in Python")
    python_plant = _loop("cxxrtl", clk_hz, cxxrtl_s, cache_dir, plant_step="python")
    report = {
        "clk_hz": clk_hz,
        "plant": "in the loop: HapticLoop, demo scenario, gateware condition, host at 1 kHz; "
                 "on CXXRTL in compiled code",
        "backends": {"amaranth": amaranth, "cxxrtl": cxxrtl},
        "speedup": cxxrtl["cycles_per_s"] / amaranth["cycles_per_s"],
        "top_alone_cxxrtl": alone,
        "harness_alone_cxxrtl": harness,
        "cxxrtl_python_plant": python_plant,
        "loop_over_top_alone": cxxrtl["cycles_per_s"] / alone["cycles_per_s"],
        "rounds": rounds_report,
        "repeats": repeats,
    }
    if sweep_points:
        if sweep_scenario is None:
            import dataclasses

            from ..demo import SWEEP_SCENARIO
            sweep_scenario = dataclasses.replace(SWEEP_SCENARIO.with_clock(clk_hz),
                                                 wall_over_limit=5)
        sweep = report["sweep"] = _sweep_throughput(sweep_scenario, sweep_points, workers,
                                                    cache_dir, say)
        report["sweep_points_per_hour"] = {name: sweep[name]["points_per_hour"]
                                           for name in ("serial", "local_cluster")}
    return report


def _millions(row):
    return ", ".join(f"{rate / 1e6:.3f}" for rate in row["cycles_per_s_each"])


def main(args):
    report = run_benchmark(clk_hz=args.clk_hz, sweep_points=args.sweep_points,
                           workers=args.workers, repeats=args.repeats, rounds=args.rounds,
                           progress=lambda text: print(text, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"closed loop at {report['clk_hz'] / 1e6:g} MHz ({report['plant']})")
    for name, row in report["backends"].items():
        print(f"{name:<9} {row['cycles_per_s'] / 1e6:8.3f} M cycles/s   real-time factor "
              f"{row['real_time_factor']:.4f}   ({row['simulated_s'] * 1e3:g} ms in "
              f"{row['wall_s']:g} s)")
    print(f"CXXRTL / Amaranth: {report['speedup']:.0f}x")
    alone = report["top_alone_cxxrtl"]
    print(f"Top alone through CXXRTL, profiled on its pins idle: "
          f"{alone['cycles_per_s'] / 1e6:.3f} M cycles/s, real-time "
          f"factor {alone['real_time_factor']:.4f}; the closed loop runs at "
          f"{report['loop_over_top_alone']:.2f} of it (the fastest of {report['repeats']} runs "
          f"each, in turn: the loop at {_millions(report['backends']['cxxrtl'])}, Top alone at "
          f"{_millions(alone)} M cycles/s)")
    rounds = report["rounds"]
    print(f"in {rounds['rounds']} rounds of short runs ({rounds['periods_each']} loop periods of "
          f"the loop, as many cycles of Top alone, and of the loop's core replaying the loop's "
          f"inputs with no emulator, plant or Python), median and quartiles:")
    for name, what in (("loop_over_top_alone", "the loop over Top alone"),
                       ("replay_over_top_alone", "the replay over Top alone"),
                       ("loop_over_replay", "the loop over the replay")):
        ratio = rounds[name]
        print(f"  {what}: {ratio['median']:.2f} ({ratio['quartiles'][0]:.2f} to "
              f"{ratio['quartiles'][1]:.2f})")
    loop = report["backends"]["cxxrtl"]
    if "gateware_share" in loop:
        print(f"the closed loop's time in the gateware's cycles: {loop['gateware_share']:.1%}, "
              f"at {loop['gateware_cycles_per_s'] / 1e6:.3f} M cycles/s; the rest is the plant "
              f"and Python")
    harness = report["harness_alone_cxxrtl"]
    python_plant = report["cxxrtl_python_plant"]
    print(f"the harness alone (the loop's core and its compiled emulators, no plant): "
          f"{harness['cycles_per_s'] / 1e6:.3f} M cycles/s; the closed loop with the plant in "
          f"Python: {python_plant['cycles_per_s'] / 1e6:.3f} M cycles/s")
    if "sweep" in report:
        sweep = report["sweep"]
        print(f"sweep points ({sweep['point_simulated_s']:g} s each): serial "
              f"{sweep['serial']['points_per_hour']:g}/h, LocalCluster of {sweep['workers']} "
              f"workers {sweep['local_cluster']['points_per_hour']:g}/h "
              f"({sweep['speedup']:.2f}x), same results: {sweep['same_results']}")
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--clk-hz", type=core_clock_hz, default=_CLK_HZ, metavar="HZ",
                        help=f"Top's clock (default {_CLK_HZ:,} Hz)")
    parser.add_argument("--sweep-points", type=non_negative_int, default=4, metavar="N",
                        help="sweep points for the throughput, serial and on the local "
                             "cluster (default 4; 0 to skip)")
    parser.add_argument("--repeats", type=positive_int, default=3, metavar="N",
                        help="runs of the CXXRTL closed loop and of Top alone, in turn, the "
                             "fastest of each reported (default 3)")
    parser.add_argument("--workers", type=positive_int, default=2, metavar="N",
                        help="the local cluster's workers (default 2)")
    parser.add_argument("--rounds", type=int_at_least(2), default=40, metavar="N",
                        help="rounds of short runs of the loop, Top alone and the replay, for "
                             "the ratios' medians (default 40)")


COMMAND = Command("sim", "closed-loop simulation speed, plant in the loop: Amaranth and CXXRTL",
                  _arguments, main)
