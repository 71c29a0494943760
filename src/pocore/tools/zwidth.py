"""``pocore zwidth``: the Z-width map (Colgate & Brown 1994) of each condition, in the fast loop.

The host renders the wall ``K·x + B·v``, with ``v`` its own backward difference of the count at
1 kHz. Two measurements:

The grid
    For each condition of :data:`~pocore.plant.contact.CONDITIONS` and each grasp, the contact
    of :data:`ZWIDTH_SCENARIO` at every wall stiffness ``K`` of :data:`K_MULTIPLES` (times
    ``K_lim``) and virtual damping ``B`` of :data:`B_MULTIPLES` (times the device's ``b``). A
    point is stable when the true port energy stays above ``-ENERGY_EPSILON_MJ``, the hold's
    oscillation does not grow (:func:`~pocore.tools.demo.contact_bounded`) and there are at most
    :data:`MAX_BOUNCES` bounces.
The boundary of the injected damper
    For the ``damping`` condition and each ``b_inj`` of :data:`B_INJ`, the largest stable ``K``
    at ``B = 0``, found by bisection, against Colgate's line ``K = 2(b + b_inj - |B|)/T``. The
    line is a condition on the device alone, so it is checked there: no hand, and the handle
    launched into the wall at :data:`LAUNCH_RAD_S` (the wall-bounce test, without Coulomb
    friction, which the line leaves out). A bounce is stable when the handle leaves the wall no
    faster than it came in. The damper runs in its contact mode with no release time, so that it
    damps inside the wall only, as physical damping there would. With a hand the boundary sits
    higher; the same bisection with each grasp measures by how much.

The points run on ``dask.distributed`` (:mod:`~pocore.tools.cluster`): a ``LocalCluster`` of two
workers by default, ``--scheduler`` for a cluster elsewhere, ``--serial`` for this process, and
``--out`` to keep the points in a file and resume. ``--cxxrtl`` also runs the points of
:data:`CXXRTL_CHECKS` with the gateware in the loop, through CXXRTL, and reports them beside the
fast loop's verdicts.
"""

import dataclasses
import math
import time

import numpy as np

from ..plant.contact import CONDITIONS, GRASPS, ContactScenario, contact_metrics
from ..po_pc import SOURCES
from ..sim.closedloop import run_closed_loop
from ..sim.fastloop import run_contact
from ._command import JSON_HELP, Command, output_file
from .cluster import PointRunner, add_arguments, runner_options
from .demo import (
    ENERGY_EPSILON_MJ,
    GROWTH_FLOOR_RAD_S,
    GROWTH_TOLERANCE,
    SWEEP_SCENARIO,
    compile_loop_cores,
    contact_bounded,
    finish_report,
)

__all__ = ["ZWIDTH_SCENARIO", "DEVICE_SCENARIO", "K_MULTIPLES", "B_MULTIPLES", "B_INJ",
           "MAX_BOUNCES", "LAUNCH_RAD_S", "CXXRTL_CHECKS", "predicted_k_max", "point_verdict",
           "bounce_ratio", "zwidth_report", "cxxrtl_checks", "plot_zwidth", "main", "COMMANDS"]

#: The contact of the grid: the sweep's (the demo's, with a hold of
#: :data:`~pocore.tools.demo.GROWTH_HOLD_S` and a short withdrawal).
ZWIDTH_SCENARIO = SWEEP_SCENARIO
#: The launch speed of the device-alone bounce, in rad/s.
LAUNCH_RAD_S = 2.0
#: The device alone: launched into the wall, no hand, no Coulomb friction, the damper inside the
#: wall only.
DEVICE_SCENARIO = dataclasses.replace(
    ContactScenario(), launch_velocity=LAUNCH_RAD_S, coulomb_friction=0.0, approach_s=0.05,
    press_s=0.0, hold_s=0.1, withdraw_s=0.0, damping_mode="contact", damping_release_ms=0)
#: The grid's wall stiffnesses, as multiples of ``K_lim``.
K_MULTIPLES = (0.5, 1, 2, 5, 10, 20)
#: The grid's virtual damping, as multiples of the device's viscous damping ``b``.
B_MULTIPLES = (0, 1, 2)
#: The injected damping values whose boundary is measured, in N·m·s/rad.
B_INJ = (0.0, 1e-4, 2e-4, 4e-4, 8e-4)
#: The most bounces a stable point may have.
MAX_BOUNCES = 2
#: The points that ``--cxxrtl`` checks: ``(grasp, condition, K over K_lim, B over b, b_inj)``,
#: with ``grasp`` ``"none"`` for the device alone (``b_inj`` ``None`` for the default).
CXXRTL_CHECKS = (("light", "gateware+damping", 5, 0, None),
                 ("light", "gateware+damping", 20, 0, None), ("light", "gateware", 5, 0, None),
                 ("firm", "gateware+damping", 20, 0, None), ("none", "damping", 3, 0, 4e-4),
                 ("none", "damping", 7, 0, 4e-4))
#: The bisection's range of ``K``, as multiples of ``K_lim``, and its number of steps.
_BISECT = (0.25, 64.0, 7)
_QUICK = {"k": (1, 20), "b": (0,), "b_inj": (0.0, 4e-4), "grasps": ("light",), "steps": 3}


def predicted_k_max(scenario, b_inj):
    """Return Colgate's line ``2(b + b_inj - |B|)/T`` for ``scenario``, in N·m/rad."""
    return 2 * (scenario.viscous_damping + b_inj - abs(scenario.wall_damping)) / \
        scenario.host_period_s


def bounce_ratio(scenario, traces):
    """Return the device-alone bounce's ratio of kinetic energies, leaving over entering the
    wall, from the velocities at the last sample outside before the contact and the first
    outside after it; ``None`` if the handle did not come out."""
    penetration = traces["angle"] - scenario.wall_angle
    inside = np.nonzero(penetration > 0)[0]
    if not len(inside):
        return None
    first = inside[0]
    after = np.nonzero(penetration[first:] <= 0)[0]
    if not len(after) or first == 0:
        return None
    v_in, v_out = traces["velocity"][first - 1], traces["velocity"][first + after[0]]
    return float((v_out / v_in) ** 2)


def point_verdict(scenario, traces):
    """Return ``(stable, metrics)`` for a grid point (a hand's contact)."""
    metrics = contact_metrics(scenario, traces)
    stable = (metrics["true_energy_min_mj"] >= -ENERGY_EPSILON_MJ
              and contact_bounded(traces, scenario) and metrics["bounces"] <= MAX_BOUNCES)
    return stable, metrics


def _grasped(grasp, source):
    return dataclasses.replace(ZWIDTH_SCENARIO.with_grasp(grasp), source=source)


def _verdict(scenario, traces):
    """Return the verdict of a run: ``stable``, and the figures it was judged by."""
    if scenario.launch_velocity:
        ratio = bounce_ratio(scenario, traces)
        return {"stable": ratio is not None and ratio <= 1.0, "energy_ratio": ratio}
    stable, metrics = point_verdict(scenario, traces)
    return {"stable": stable, **{key: metrics[key] for key in
                                 ("bounces", "true_energy_min_mj", "hold_position_pp_counts")}}


def _run_point(scenario, condition):
    """Run one point in the fast loop (on a worker of :mod:`~pocore.tools.cluster`); return its
    verdict."""
    return _verdict(scenario, run_contact(scenario, condition, record_every=10))


def _check_point(scenario, condition):
    """Run one point of :data:`CXXRTL_CHECKS` with the gateware in the loop; return its
    verdict."""
    return _verdict(scenario, run_closed_loop(scenario, condition)[0])


def _bisect(runner, scenarios, steps):
    """For each ``{key: scenario}`` (condition ``damping``), bisect the largest stable ``K``
    over ``K_lim`` geometrically, the points of each step run together; return
    ``{key: multiple or None}`` (``None`` if even the lowest is unstable)."""
    low, high, _ = _BISECT
    bounds = {}
    first = runner.run(_run_point, {(key, "low"): (dataclasses.replace(s, wall_over_limit=low),
                                                   "damping")
                                    for key, s in scenarios.items()})
    for key in scenarios:
        bounds[key] = [low, high] if first[(key, "low")]["stable"] else None
    for _ in range(steps):
        jobs = {}
        for key, bound in bounds.items():
            if bound is not None:
                middle = math.sqrt(bound[0] * bound[1])
                jobs[(key, middle)] = (dataclasses.replace(scenarios[key],
                                                           wall_over_limit=middle), "damping")
        for (key, middle), verdict in runner.run(_run_point, jobs).items():
            bounds[key][0 if verdict["stable"] else 1] = middle
    return {key: None if bound is None else bound[0] for key, bound in bounds.items()}


def _check_scenario(grasp, k, b_multiple, b_inj, source):
    base = DEVICE_SCENARIO if grasp == "none" else _grasped(grasp, source)
    scenario = dataclasses.replace(base, wall_over_limit=k,
                                   wall_damping=b_multiple * base.viscous_damping)
    return scenario if b_inj is None else dataclasses.replace(scenario, b_inj=b_inj)


def cxxrtl_checks(runner, *, source=ZWIDTH_SCENARIO.source):
    """Run :data:`CXXRTL_CHECKS` in the fast loop and, on ``runner`` (a
    :class:`~pocore.tools.cluster.PointRunner`), through CXXRTL, the grasped ones with the PO's
    energy ``source``; return a row for each, with both verdicts."""
    scenarios = {point: _check_scenario(point[0], point[2], point[3], point[4], source)
                 for point in CXXRTL_CHECKS}
    if runner.local:
        compile_loop_cores(scenarios.values(), log=runner.log)
    closed = runner.run(_check_point, {point: (scenario, point[1])
                                       for point, scenario in scenarios.items()})
    rows = []
    for point, scenario in scenarios.items():
        grasp, condition, k, b_multiple, b_inj = point
        fast = run_contact(scenario, condition)
        rows.append({"grasp": grasp, "condition": condition, "k_over_lim": k,
                     "b_over_device_b": b_multiple, "b_inj": scenario.b_inj,
                     "fast": _verdict(scenario, fast),
                     "cxxrtl": closed[point]})
    return rows


def zwidth_report(runner, *, k_multiples=K_MULTIPLES, b_multiples=B_MULTIPLES,
                  b_inj_values=B_INJ, grasps=tuple(GRASPS), steps=_BISECT[2],
                  source=ZWIDTH_SCENARIO.source):
    """Run the map on ``runner`` (a :class:`~pocore.tools.cluster.PointRunner`), the gateware
    PO's energy ``source`` that of the grasped contacts (:data:`~pocore.po_pc.SOURCES`); return
    the report of ``pocore zwidth --json``."""
    b = ZWIDTH_SCENARIO.viscous_damping
    jobs = {}
    for grasp in grasps:
        for condition in CONDITIONS:
            for k in k_multiples:
                for b_multiple in b_multiples:
                    scenario = dataclasses.replace(_grasped(grasp, source), wall_over_limit=k,
                                                   wall_damping=b_multiple * b)
                    jobs[(grasp, condition, k, b_multiple)] = (scenario, condition)
    grid = runner.run(_run_point, jobs)
    boundary_scenarios = {("none", b_inj): dataclasses.replace(DEVICE_SCENARIO, b_inj=b_inj)
                          for b_inj in b_inj_values}
    boundary_scenarios.update({(grasp, b_inj): dataclasses.replace(_grasped(grasp, source),
                                                                   b_inj=b_inj)
                               for grasp in grasps for b_inj in b_inj_values})
    boundaries = _bisect(runner, boundary_scenarios, steps)

    points, largest = [], {grasp: {} for grasp in grasps}
    for (grasp, condition, k, b_multiple), verdict in sorted(grid.items()):
        points.append({"grasp": grasp, "condition": condition, "k_over_lim": k,
                       "b_over_device_b": b_multiple, **verdict})
    for grasp in grasps:
        for condition in CONDITIONS:
            best = None
            for k in sorted(k_multiples):
                if not grid[(grasp, condition, k, 0)]["stable"]:
                    break
                best = k
            largest[grasp][condition] = best
    k_lim = ZWIDTH_SCENARIO.k_lim
    boundary = []
    for (grasp, b_inj), multiple in boundaries.items():
        scenario = boundary_scenarios[(grasp, b_inj)]
        predicted = predicted_k_max(scenario, b_inj)
        measured = None if multiple is None else multiple * k_lim
        boundary.append({"grasp": grasp, "b_inj": b_inj, "measured_k_max": measured,
                         "predicted_k_max": predicted,
                         "measured_over_predicted": None if measured is None
                         else measured / predicted})
    return {
        "max_stable_k_over_lim": largest,
        "damping_boundary": boundary,
        "points": points,
        "k_lim_n_m_per_rad": k_lim,
        "device_b_n_m_s_per_rad": ZWIDTH_SCENARIO.viscous_damping,
        "host_period_s": ZWIDTH_SCENARIO.host_period_s,
        "default_b_inj": ZWIDTH_SCENARIO.b_inj,
        "damping_mode": ZWIDTH_SCENARIO.damping_mode,
        "source": source,
        "rule": {"energy_epsilon_mj": ENERGY_EPSILON_MJ, "max_bounces": MAX_BOUNCES,
                 "hold": (f"velocity swing over the hold's last third at most {GROWTH_TOLERANCE:g} "
                          f"times its first third's, or below {GROWTH_FLOOR_RAD_S:g} rad/s"),
                 "device_alone": "leaves the wall no faster than it came in"},
        "bisection": {"range_over_lim": list(_BISECT[:2]), "steps": steps},
    }


def plot_zwidth(report, path):
    """Write the map: per grasp, each condition's stable and unstable points in the (K, B)
    plane with Colgate's line; and the damper's measured boundaries against the line."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    grasps = list(report["max_stable_k_over_lim"])
    fig, axes = plt.subplots(1, len(grasps) + 1, figsize=(4.6 * (len(grasps) + 1), 4.2),
                             squeeze=False)
    axes = axes[0]
    k_lim, b = report["k_lim_n_m_per_rad"], report["device_b_n_m_s_per_rad"]
    period = report["host_period_s"]
    offsets = {c: (i - (len(CONDITIONS) - 1) / 2) * 0.12 for i, c in enumerate(CONDITIONS)}
    colours = dict(zip(CONDITIONS, ("tab:gray", "tab:orange", "tab:blue", "tab:purple",
                                    "tab:green")))
    for ax, grasp in zip(axes, grasps):
        for point in report["points"]:
            if point["grasp"] != grasp:
                continue
            condition = point["condition"]
            ax.scatter(point["k_over_lim"] * k_lim,
                       (point["b_over_device_b"] + offsets[condition]) * b,
                       marker="o" if point["stable"] else "x", color=colours[condition])
        bs = np.linspace(0, max(B_MULTIPLES) * b, 20)
        handles = [Line2D([], [], color=colours[c], marker="s", ls="", label=c)
                   for c in CONDITIONS]
        for b_inj, style in ((0.0, "--"), (report["default_b_inj"], ":")):
            handles += ax.plot(2 * (b + b_inj - bs) / period, bs, "k", ls=style, lw=0.8,
                               label=f"2(b + {b_inj:g} - B)/T")
        ax.legend(handles=handles, fontsize=6)
        ax.set_xscale("log")
        ax.set_xlabel("wall stiffness K (N·m/rad)")
        ax.set_ylabel("virtual damping B (N·m·s/rad)")
        ax.set_title(f"{grasp} grasp: o stable, x not (conditions offset in B)", fontsize=9)
        ax.grid(True, lw=0.3)
    ax = axes[-1]
    for grasp, marker in (("none", "o"), *((g, "s") for g in grasps)):
        rows = [row for row in report["damping_boundary"] if row["grasp"] == grasp
                and row["measured_k_max"] is not None]
        ax.plot([row["b_inj"] for row in rows], [row["measured_k_max"] for row in rows],
                marker=marker, ls="-", lw=0.8, label=f"measured, {grasp}")
    rows = [row for row in report["damping_boundary"] if row["grasp"] == "none"]
    ax.plot([row["b_inj"] for row in rows], [row["predicted_k_max"] for row in rows], "k--",
            lw=0.8, label="2(b + b_inj)/T")
    ax.set_xlabel("b_inj (N·m·s/rad)")
    ax.set_ylabel("largest stable K (N·m/rad)")
    ax.set_title("damping: boundary against the line (B = 0)", fontsize=9)
    ax.legend(fontsize=6)
    ax.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args):
    """Run ``pocore zwidth``."""
    start = time.perf_counter()
    options = {}
    if args.quick:
        options.update(k_multiples=_QUICK["k"], b_multiples=_QUICK["b"],
                       b_inj_values=_QUICK["b_inj"], grasps=_QUICK["grasps"],
                       steps=_QUICK["steps"])
    with PointRunner(**runner_options(args)) as runner:
        report = zwidth_report(runner, source=args.source, **options)
        if args.cxxrtl:
            report["cxxrtl_checks"] = cxxrtl_checks(runner, source=args.source)
    if finish_report(report, start, args, plot_zwidth):
        return 0
    print(f"Z-width, fast loop; K_lim = {report['k_lim_n_m_per_rad']:.3g} N·m/rad; PO source "
          f"{report['source']}")
    print("largest stable K / K_lim at B = 0 (grid):")
    for grasp, row in report["max_stable_k_over_lim"].items():
        cells = ", ".join(f"{c} {'none' if k is None else f'{k:g}x'}" for c, k in row.items())
        print(f"  {grasp}: {cells}")
    print("damping boundary (B = 0), measured against 2(b + b_inj)/T:")
    for row in report["damping_boundary"]:
        measured = row["measured_k_max"]
        text = "none" if measured is None else \
            f"{measured:.3g} N·m/rad ({row['measured_over_predicted']:.2f} of the line)"
        print(f"  {row['grasp']:<6} b_inj {row['b_inj']:g}: {text}, line "
              f"{row['predicted_k_max']:.3g}")
    for row in report.get("cxxrtl_checks", ()):
        print(f"  CXXRTL check {row['grasp']} {row['condition']} {row['k_over_lim']:g}x: "
              f"fast {row['fast']}, CXXRTL {row['cxxrtl']}")
    if args.figure:
        print(f"figure: {args.figure}")
    print(f"wall time {report['wall_s']:g} s")
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--figure", type=output_file, default="pocore-zwidth.png",
                        metavar="FILE",
                        help="write the figure here (default pocore-zwidth.png; '' for none)")
    add_arguments(parser)
    parser.add_argument("--cxxrtl", action="store_true",
                        help="also run a handful of points with the gateware in the loop "
                             "(CXXRTL) and compare")
    parser.add_argument("--source", choices=tuple(SOURCES), default=ZWIDTH_SCENARIO.source,
                        help=f"the gateware PO/PC's energy source (default "
                             f"{ZWIDTH_SCENARIO.source}), as pocore demo takes it")
    parser.add_argument("--quick", action="store_true",
                        help="a tiny grid (1x and 20x K_lim, B = 0, the light grasp), for a "
                             "first look")


COMMANDS = [Command("zwidth", "Z-width map of every condition, and the damper's boundary "
                              "against Colgate's line (fast loop)", _arguments, main)]
