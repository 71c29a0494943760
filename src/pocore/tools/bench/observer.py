"""Observer benchmark: the contact experiment with the PO/PC's bit-exact model in the loop.

Observer faithfulness
    With no PC acting, four passive observers (edge-sampled, interval-mean, reference and
    low-pass filtered current) watch the same run; each one's energy is compared with the true
    port energy at the end of the run (after the withdrawal) and at the true energy's minimum.
Chatter
    During the slow withdrawal, the sign flips of the PC force (zeros skipped) and its RMS, for
    the software PO/PC on the host and the gateware PO/PC.
Contact
    The contact metrics of :func:`~pocore.plant.contact.contact_metrics` for each condition
    (README, *Contact metrics*).
"""

import json
import math

from ...plant.contact import ContactScenario, contact_metrics, scenario_record
from ...po_pc import SOURCES
from ...sim.fastloop import run_contact
from .._command import JSON_HELP, Command
from . import progress

__all__ = ["contact_metrics", "run_benchmark", "format_report"]

#: The contact that ``pocore bench observer`` runs: the default scenario, whose slow withdrawal
#: (1 s) is the chatter's test.
SCENARIO = ContactScenario()


def run_benchmark(scenario=SCENARIO, *, progress=None):
    """Run the three conditions and the passive observers; return the JSON-ready report."""
    runs = {}
    for condition in ("off", "software", "gateware"):
        observers = tuple(SOURCES) if condition == "off" else ()
        runs[condition] = run_contact(scenario, condition, observers=observers)
        if progress:
            progress(f"{condition}: done")
    off = runs["off"]
    true_end = float(off["true_energy"][-1])
    true_min = float(off["true_energy_min"])
    sources = {}
    for name, energy in off["observer_energy"].items():
        sources[name] = {
            "energy_ratio": energy["end"] / true_end if true_end else math.nan,
            "energy_ratio_at_min": energy["at_true_min"] / true_min if true_min else math.nan,
            "observed_end_mj": energy["end"] * 1e3,
        }
    conditions = {name: contact_metrics(scenario, run) for name, run in runs.items()}
    record = scenario_record(scenario) | {
        "true_energy_end_off_mj": true_end * 1e3,
        "true_energy_min_off_mj": true_min * 1e3,
    }
    return {
        "sources": sources,
        "withdrawal": {name: {key: conditions[name][key] for key in ("pc_sign_flips", "pc_rms_a")}
                       for name in ("software", "gateware")},
        "conditions": conditions,
        "scenario": record,
    }


def format_report(report):
    """Return the report as text tables."""
    s = report["scenario"]
    lines = [
        f"contact at {s['wall_over_limit']:g}x K_lim (K = {s['k_wall_n_m_per_rad']:.3g} N·m/rad, "
        f"b = {s['viscous_damping']:g} N·m·s/rad, Coulomb {s['coulomb_friction']:g} N·m, "
        f"host {1 / s['host_period_s']:g} Hz)",
        "",
        "observer faithfulness, no PC (observed / true port energy):",
    ]
    for name, row in report["sources"].items():
        lines.append(f"  {name:<10} end {row['energy_ratio']:6.3f}   at the true minimum "
                     f"{row['energy_ratio_at_min']:6.3f}")
    lines += ["", f"{'condition':<10} {'E min mJ':>9} {'E end mJ':>9} {'hold v pp':>10} "
              f"{'hold v rms':>10} {'hold pp cnt':>11} {'PC flips':>9} {'PC rms A':>9}"]
    for name, row in report["conditions"].items():
        lines.append(
            f"{name:<10} {row['true_energy_min_mj']:>9.4f} {row['true_energy_end_mj']:>9.4f} "
            f"{row['hold_velocity_pp']:>10.3f} {row['hold_velocity_rms']:>10.4f} "
            f"{row['hold_position_pp_counts']:>11.2f} {row['pc_sign_flips']:>9d} "
            f"{row['pc_rms_a']:>9.4f}")
    return "\n".join(lines)


def main(args):
    """Run the benchmark from the command line (``pocore bench observer``)."""
    report = run_benchmark(SCENARIO, progress=progress)
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(format_report(report))
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)


COMMAND = Command("observer", "PO faithfulness and PC chatter in the contact experiment",
                  _arguments, main)
