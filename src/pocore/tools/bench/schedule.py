# amaranth: UnusedElaboratable=no
# (The T-method estimator is built only to read its division interval.)
"""Schedule benchmark: the worst-case latencies of a core of several axes, measured in simulation
(``pocore bench schedule``).

Every axis runs at once, in the pattern that loads the shared blocks most:

* **Current loop.** :class:`~pocore.current_loop.SharedCurrentLoop` takes a sample of every
  axis in the same cycle, once a PWM segment, as the ADCs of a core in step give them. The
  latency of an axis is the cycles from its sample to its new duty; the deadline is the
  :attr:`~pocore.current_loop.CurrentChannel.duty_deadline`, after which the PWM would latch the
  duty a segment late.
* **M/T estimator.** :class:`~pocore.tmethod.SharedMTMethodVelocity` sees an edge on every axis
  in the same cycle, every ``edge_cycles`` cycles (the top speed), so every axis closes its
  window at the same edge. The latency is the cycles from the closing edge to the estimate.
* **PO/PC.** Each axis has a :class:`~pocore.po_pc.PassivityController` of its own, with the
  mean-current source; the latency is the cycles from an edge to its ``updated`` strobe, at the
  same edge rate, against the T-method's division interval (cycles between its divisions).
"""

import dataclasses
import json
import random
import sys

from ...config import DEFAULT_CONFIG
from ...current_loop import CurrentChannel, SharedCurrentLoop
from ...models import MTMethodModel
from ...po_pc import EnergySource, PassivityController
from ...sim.testbench import run_simulation, strobe
from ...tmethod import SharedMTMethodVelocity, TMethodVelocity
from ...top import VELOCITY_FRAC_BITS, check_axes
from .._command import JSON_HELP, Command, positive_int
from . import progress

__all__ = ["TOP_SPEED_EDGE_CYCLES", "run_benchmark", "format_report", "COMMAND"]

#: Cycles between encoder edges at the top speed the core is designed for, at 24 MHz.
TOP_SPEED_EDGE_CYCLES = 84


def _current_loop(axes, clk_hz, segments):
    """Return each axis's latencies from its sample to its new duty, over ``segments``."""
    dut = SharedCurrentLoop(axes=axes)
    segment = round(clk_hz / (2 * DEFAULT_CONFIG.pwm_hz))
    latencies = [[] for _ in range(axes)]

    async def testbench(ctx):
        for k in range(axes):
            ctx.set(dut.axis[k].trip_level, (1 << 15) - 1)
            ctx.set(dut.axis[k].kp, 16)                   # duty = iref - sample, exactly
        for n in range(segments):
            for k in range(axes):
                ctx.set(dut.axis[k].command.iref, 100 * (n + 1) + k)
            await ctx.tick()                      # the loop registers iref on the way in
            await strobe(ctx, [axis.samples.valid for axis in dut.axis])
            waiting = set(range(axes))
            for cycle in range(1, segment - 1):
                for k in sorted(waiting):
                    if ctx.get(dut.axis[k].duty) == 100 * (n + 1) + k:
                        latencies[k].append(cycle)
                        waiting.discard(k)
                await ctx.tick()
            assert not waiting, f"no duty within a segment for axes {sorted(waiting)}"

    run_simulation(dut, [testbench], clk_hz=clk_hz)
    return latencies


def _mt_method(axes, clk_hz, edge_cycles, windows, window_s):
    """Return each axis's latencies from a closing edge to its M/T estimate, and the block."""
    dut = SharedMTMethodVelocity(axes=axes, clk_hz=clk_hz, frac_bits=VELOCITY_FRAC_BITS,
                                 window_s=window_s)
    # An estimator alone, cycle for cycle: its estimates come one latency after their closing
    # edges, which tells each estimate of the shared block its closing edge.
    alone = MTMethodModel(dut)
    cycles = (windows + 1) * dut.window_cycles + 2 * dut.worst_latency
    updates = [[] for _ in range(axes)]
    closing = []

    async def testbench(ctx):
        for now in range(cycles):
            edge = int(now % edge_cycles == 0)
            for k in range(axes):
                ctx.set(dut.axis[k].edges.step, edge)
            if alone.step(edge, 0)[2]:
                closing.append(now - dut.latency)
            for k in range(axes):
                if ctx.get(dut.axis[k].updated):
                    updates[k].append(now)
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=clk_hz)
    for k, cycles_k in enumerate(updates):
        assert len(cycles_k) == len(closing), f"axis {k} missed an estimate"
    return [[c - edge for c, edge in zip(cycles_k, closing)] for cycles_k in updates], dut


def _po_pc(clk_hz, edge_cycles, edges):
    """Return the latencies from an edge to its PO/PC update, with the mean-current source."""
    dut = PassivityController()
    rng = random.Random(1)
    latencies = []

    async def testbench(ctx):
        ctx.set(dut.source, EnergySource.MEAN)
        ctx.set(dut.enable, 1)
        ctx.set(dut.pc_cap, 69)
        ctx.set(dut.current_limit, 458)
        for _ in range(edges):
            ctx.set(dut.current, rng.randrange(-400, 400))
            ctx.set(dut.interval.sum, rng.randrange(-4000, 4000))
            ctx.set(dut.interval.count, rng.randrange(1, 20))
            ctx.set(dut.step, 1)
            await ctx.tick()
            ctx.set(dut.step, 0)
            seen = None
            for cycle in range(1, edge_cycles):
                if seen is None and ctx.get(dut.updated):
                    seen = cycle
                await ctx.tick()
            assert seen is not None, "an edge was not charged before the next"
            latencies.append(seen)

    run_simulation(dut, [testbench], clk_hz=clk_hz)
    return latencies


def run_benchmark(*, axes=8, clk_hz=DEFAULT_CONFIG.clk_hz, segments=6, windows=2, edges=20,
                  edge_cycles=TOP_SPEED_EDGE_CYCLES, mt_window_s=1e-3, progress=None):
    """Measure the schedule of ``axes`` axes at ``clk_hz``; return the report.

    Parameters
    ----------
    segments, windows, edges : int
        PWM segments of the current loop, M/T windows and PO/PC edges to run.
    edge_cycles : int
        Cycles between the edges of every axis.
    mt_window_s : float
        The M/T estimator's window, in seconds. Its latencies do not depend on the window, so a
        shorter one than the core's measures them in fewer cycles.

    Returns
    -------
    dict
        ``{"axes", "clk_hz", "edge_cycles", "current_loop", "mt_method", "po_pc"}``. Each
        latency is in clock cycles: per axis its worst over the run (``per_axis``), the worst
        of all (``worst``), and what it is measured against.

    Raises
    ------
    TypeError, ValueError
        If a core of ``axes`` axes cannot be built at ``clk_hz``
        (:func:`~pocore.top.check_axes`).
    """
    check_axes(axes, dataclasses.replace(DEFAULT_CONFIG, clk_hz=clk_hz))

    def say(line):
        if progress is not None:
            progress(line)

    say(f"current loop: {axes} axes, {segments} PWM segments")
    loop = _current_loop(axes, clk_hz, segments)
    deadline = CurrentChannel.duty_deadline_for(clk_hz=clk_hz)
    say(f"M/T estimator: {axes} axes, an edge every {edge_cycles} cycles, {windows} windows")
    mt, mt_block = _mt_method(axes, clk_hz, edge_cycles, windows, mt_window_s)
    say(f"PO/PC: {edges} edges, one every {edge_cycles} cycles")
    po_pc = _po_pc(clk_hz, edge_cycles, edges)
    division = TMethodVelocity(clk_hz=clk_hz, frac_bits=VELOCITY_FRAC_BITS).interval
    return {
        "axes": axes, "clk_hz": clk_hz, "edge_cycles": edge_cycles,
        "current_loop": {
            "per_axis": [max(values) for values in loop],
            "worst": max(max(values) for values in loop),
            "samples_per_axis": segments,
            "segment_cycles": round(clk_hz / (2 * DEFAULT_CONFIG.pwm_hz)),
            "deadline": deadline,
        },
        "mt_method": {
            "per_axis": [max(values) for values in mt],
            "worst": max(max(values) for values in mt),
            "estimates_per_axis": min(len(values) for values in mt),
            "window_cycles": mt_block.window_cycles,
        },
        "po_pc": {"worst": max(po_pc), "edges": edges, "tmethod_division": division},
    }


def format_report(report):
    """Return the report as lines of text."""
    loop, mt, po_pc = report["current_loop"], report["mt_method"], report["po_pc"]
    verdict = "met" if loop["worst"] <= loop["deadline"] else "MISSED"
    pc_verdict = "met" if po_pc["worst"] <= po_pc["tmethod_division"] else "MISSED"
    return "\n".join([
        f"{report['axes']} axes at {report['clk_hz'] / 1e6:g} MHz, edges every "
        f"{report['edge_cycles']} cycles on every axis",
        f"current loop   sample to duty, per axis {loop['per_axis']} cycles; worst "
        f"{loop['worst']}, deadline {loop['deadline']} (of a {loop['segment_cycles']}-cycle "
        f"segment): {verdict}",
        f"M/T estimator  closing edge to estimate, per axis {mt['per_axis']} cycles; worst "
        f"{mt['worst']}, window {mt['window_cycles']}",
        f"PO/PC          edge to update, worst {po_pc['worst']} cycles, the T-method's division "
        f"{po_pc['tmethod_division']}: {pc_verdict}",
    ])


def main(args):
    """Run the benchmark from the command line (``pocore bench schedule``)."""
    try:
        report = run_benchmark(axes=args.axes, clk_hz=args.clk_hz, progress=progress)
    except ValueError as error:
        print(f"pocore bench schedule: {error}", file=sys.stderr)
        return 1
    print(json.dumps(report, indent=1) if args.json else format_report(report))
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--axes", type=positive_int, default=8, metavar="N",
                        help="the axes that run at once (default 8)")
    parser.add_argument("--clk-hz", type=positive_int, default=DEFAULT_CONFIG.clk_hz,
                        metavar="HZ", help="the clock (default 24 MHz)")


COMMAND = Command("schedule", "worst-case latencies of the shared blocks, every axis at once",
                  _arguments, main)
