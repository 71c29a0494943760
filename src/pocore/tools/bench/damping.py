"""Damping benchmark: every mode of the injected damper, in the fast loop (``pocore bench
damping``).

The ``gateware+damping`` condition of the demo's scenario (:data:`~pocore.tools.demo.
DEMO_SCENARIO`) with each :class:`~pocore.damping.DampingMode` and each injected damping of
:data:`B_INJ`, for the light grasp at 5x ``K_lim`` and the firm grasp at 10x, with the
contact metrics of :func:`~pocore.plant.contact.contact_metrics`. The ``software`` and
``gateware`` conditions are the baselines.
"""

import dataclasses
import json
import multiprocessing

from ...plant.contact import contact_metrics
from ...sim.fastloop import run_contact
from .._command import JSON_HELP, Command
from ..demo import DEMO_SCENARIO
from . import progress

__all__ = ["CASES", "B_INJ", "run_benchmark", "format_report", "COMMAND"]

#: The grasps and wall stiffnesses (over ``K_lim``) the modes are measured at.
CASES = (("light", 5.0), ("firm", 10.0))
#: The injected damping values, in N·m·s/rad.
B_INJ = (2e-3, 4e-3, 6e-3)
#: The figures of the table.
FIGURES = ("bounces", "settle_ms", "hold_position_pp_counts", "force_chatter_a",
           "free_drag_mnm", "true_energy_min_mj", "pc_sign_flips")


def _run(job):
    key, scenario, condition = job
    return key, contact_metrics(scenario, run_contact(scenario, condition))


def _jobs():
    jobs = []
    for grasp, multiple in CASES:
        base = dataclasses.replace(DEMO_SCENARIO.with_grasp(grasp), wall_over_limit=multiple)
        for condition in ("software", "gateware"):
            jobs.append(((grasp, condition, None, None), base, condition))
        for b_inj in B_INJ:
            for mode in ("always", "contact"):
                jobs.append(((grasp, "gateware+damping", mode, b_inj),
                             dataclasses.replace(base, b_inj=b_inj, damping_mode=mode),
                             "gateware+damping"))
    return jobs


def run_benchmark(*, workers=2, progress=None):
    """Run every case; return the JSON-ready report: a list of rows, each with its grasp,
    condition, mode, ``b_inj`` (N·m·s/rad) and metrics."""
    jobs = _jobs()
    rows = []
    with multiprocessing.get_context("fork").Pool(workers) as pool:
        for index, (key, metrics) in enumerate(pool.imap(_run, jobs)):
            grasp, condition, mode, b_inj = key
            rows.append({"grasp": grasp, "over_limit": dict(CASES)[grasp],
                         "condition": condition, "mode": mode, "b_inj": b_inj, **metrics})
            if progress:
                progress(f"{index + 1}/{len(jobs)}: {grasp} {condition} {mode or ''} "
                         f"{'' if b_inj is None else f'{b_inj:g}'}")
    release = DEMO_SCENARIO.damping_release_ms
    return {"rows": rows, "release_ms": release,
            "threshold_a": DEMO_SCENARIO.damping_threshold_a}


def format_report(report):
    """Return the report as a text table."""
    head = f"{'grasp':<6} {'condition':<17} {'mode':<8} {'b_inj':>6} " + \
        " ".join(f"{name[:10]:>10}" for name in FIGURES)
    lines = [f"gateware+damping modes (release {report['release_ms']} ms, threshold "
             f"{report['threshold_a']:g} A)", head]
    for row in report["rows"]:
        cells = [f"{'-':>10}" if row[name] is None else f"{row[name]:>10.4g}"
                 for name in FIGURES]
        b_inj = "" if row["b_inj"] is None else f"{row['b_inj']:g}"
        lines.append(f"{row['grasp']:<6} {row['condition']:<17} {row['mode'] or '':<8} "
                     f"{b_inj:>6} " + " ".join(cells))
    return "\n".join(lines)


def main(args):
    """Run the benchmark from the command line (``pocore bench damping``)."""
    report = run_benchmark(progress=progress)
    print(json.dumps(report, indent=1) if args.json else format_report(report))
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


COMMAND = Command("damping", "every mode of the injected damper, fast loop", _arguments, main)
