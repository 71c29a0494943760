"""Several-axes benchmark: two independent contacts through one core of two axes, each against
the same contact through a core of one (``pocore bench axes``).

Axis 0 runs the demo's scenario (:data:`~pocore.tools.demo.DEMO_SCENARIO`, light grasp, 5x
``K_lim``) and axis 1 the same contact with the sensor noise of another seed, both in the
``gateware+damping`` condition, through :class:`~pocore.sim.closedloop.HapticLoop` on CXXRTL.
Each axis's contact metrics (:func:`~pocore.plant.contact.contact_metrics`) are printed beside
those of its scenario run alone. Axis 0's frames reach the core at the cycles a core of one
axis sees them, so its figures are the 1-axis figures exactly; axis 1's frames come after axis
0's telemetry burst and ``f2`` write in each host period, about 70 µs later than alone, so its
host renders the wall that much later.
"""

import dataclasses
import json
import time

from ...plant.contact import DURATIONS, contact_metrics
from ...sim.closedloop import HapticLoop
from .._command import JSON_HELP, Command
from ..demo import DEMO_SCENARIO
from . import progress

__all__ = ["FIGURES", "scenarios", "run_benchmark", "format_report", "COMMAND"]

#: The figures of the table, of :func:`~pocore.plant.contact.contact_metrics`.
FIGURES = ("bounces", "settle_ms", "hold_position_pp_counts", "force_chatter_a",
           "true_energy_min_mj", "po_end_mj", "pc_sign_flips")
#: The condition both axes run.
CONDITION = "gateware+damping"


def scenarios(phase_scale=1.0):
    """Return the two axes' scenarios: the demo's, and the demo's with another seed, with the
    approach, press, hold, withdrawal and rest ``phase_scale`` times as long (shorter, for
    tests)."""
    first = DEMO_SCENARIO
    if phase_scale != 1.0:
        first = dataclasses.replace(first, **{name: getattr(first, name) * phase_scale
                                              for name in DURATIONS})
    return first, dataclasses.replace(first, seed=first.seed + 1)


def run_benchmark(*, phase_scale=1.0, progress=None):
    """Run both axes together, then each alone; return the JSON-ready report: per axis its
    metrics in the 2-axis core (``"two_axes"``) and alone (``"alone"``), and the seconds each
    run took."""
    pair = scenarios(phase_scale)
    say = progress or (lambda line: None)
    say("two axes, one core: compiling and running (the plants in compiled code)")
    start = time.perf_counter()
    loop = HapticLoop(list(pair), CONDITION)
    together = loop.run()
    seconds = {"two_axes": time.perf_counter() - start}
    axes = []
    for index, scenario in enumerate(pair):
        say(f"axis {index} alone")
        start = time.perf_counter()
        alone = HapticLoop(scenario, CONDITION).run()
        seconds[f"axis{index}_alone"] = time.perf_counter() - start
        axes.append({"axis": index, "seed": scenario.seed,
                     "two_axes": contact_metrics(scenario, together[index]),
                     "alone": contact_metrics(scenario, alone)})
    return {"condition": CONDITION, "duration_s": pair[0].duration_s,
            "periods": loop.periods, "axes": axes,
            "seconds": {key: round(value, 1) for key, value in seconds.items()}}


def format_report(report):
    """Return the report as a text table."""
    heads = [f"axis {row['axis']} {where}" for row in report["axes"]
             for where in ("two axes", "alone")]
    lines = [f"{report['condition']}, {report['duration_s']:g} s, two axes through one core "
             f"and each alone",
             f"{'figure':<24} " + " ".join(f"{head:>16}" for head in heads)]
    for name in FIGURES:
        cells = []
        for row in report["axes"]:
            for where in ("two_axes", "alone"):
                value = row[where][name]
                cells.append(f"{'-':>16}" if value is None else f"{value:>16.4g}")
        lines.append(f"{name:<24} " + " ".join(cells))
    seconds = report["seconds"]
    lines.append("seconds: " + ", ".join(f"{key} {value:g}" for key, value in seconds.items()))
    return "\n".join(lines)


def main(args):
    """Run the benchmark from the command line (``pocore bench axes``)."""
    report = run_benchmark(progress=progress)
    print(json.dumps(report, indent=1) if args.json else format_report(report))
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


COMMAND = Command("axes", "two contacts through one core of two axes, and each alone",
                  _arguments, main)
