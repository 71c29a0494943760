"""Simulation speed of the closed loop: ``Top`` with the plant and the host in the loop
(:class:`pocore.sim.closedloop.HapticLoop`), in the Amaranth simulator and through CXXRTL.

Each backend runs the demo's scenario, gateware condition, from reset for a stretch of simulated
time: the host's frames at 1 kHz, the plant stepped every loop period. Only the run is timed, not
the compile or the set-up. ``Top`` alone (pins idle, no plant) is measured as well, through
CXXRTL, as the ceiling that the loop's exchanges with Python come down from.
"""

import json
import sys
import time

from ...config import DEFAULT_CONFIG
from .._command import JSON_HELP, Command

__all__ = ["run_benchmark", "main", "COMMAND"]

_CLK_HZ = DEFAULT_CONFIG.clk_hz


def _loop(backend, clk_hz, duration_s, cache_dir):
    from ...sim.closedloop import HapticLoop
    from ..demo import DEMO_SCENARIO
    scenario = DEMO_SCENARIO.with_clock(clk_hz)
    start = time.perf_counter()
    loop = HapticLoop(scenario, "gateware", backend=backend, cache_dir=cache_dir)
    setup_s = time.perf_counter() - start
    start = time.perf_counter()
    loop.run(duration_s=duration_s)
    wall_s = time.perf_counter() - start
    cycles = loop.periods * loop.period_cycles
    return {"cycles_per_s": round(cycles / wall_s), "real_time_factor": cycles / wall_s / clk_hz,
            "simulated_s": duration_s, "wall_s": round(wall_s, 2),
            "setup_s": round(setup_s, 1)}


def _top_alone(clk_hz, cycles, cache_dir):
    from ...config import CoreConfig
    from ...sim.cxxrtl import CxxrtlSimulation
    from ...top import Top
    sim = CxxrtlSimulation(Top(CoreConfig(clk_hz=clk_hz)), cache_dir=cache_dir)
    sim.set("host_cs_n", 1)
    start = time.perf_counter()
    sim.run(cycles)
    rate = cycles / (time.perf_counter() - start)
    return {"cycles_per_s": round(rate), "real_time_factor": rate / clk_hz}


def run_benchmark(*, clk_hz=_CLK_HZ, amaranth_s=0.004, cxxrtl_s=0.1, cache_dir=None,
                  progress=None):
    """Return the report: ``{"clk_hz", "plant", "backends": {"amaranth": {...}, "cxxrtl":
    {...}}, "speedup", "top_alone_cxxrtl"}``."""
    say = progress or (lambda text: None)
    say(f"Amaranth simulator: {amaranth_s * 1e3:g} ms of the closed loop")
    amaranth = _loop("amaranth", clk_hz, amaranth_s, cache_dir)
    say(f"CXXRTL: {cxxrtl_s * 1e3:g} ms of the closed loop (compiled once, then cached)")
    cxxrtl = _loop("cxxrtl", clk_hz, cxxrtl_s, cache_dir)
    say("CXXRTL: Top alone, pins idle")
    alone = _top_alone(clk_hz, round(cxxrtl_s * clk_hz), cache_dir)
    return {
        "clk_hz": clk_hz,
        "plant": "in the loop: HapticLoop, demo scenario, gateware condition, host at 1 kHz",
        "backends": {"amaranth": amaranth, "cxxrtl": cxxrtl},
        "speedup": cxxrtl["cycles_per_s"] / amaranth["cycles_per_s"],
        "top_alone_cxxrtl": alone,
    }


def main(args):
    report = run_benchmark(clk_hz=args.clk_hz,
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
    print(f"Top alone through CXXRTL: {alone['cycles_per_s'] / 1e6:.3f} M cycles/s, real-time "
          f"factor {alone['real_time_factor']:.4f}")
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--clk-hz", type=int, default=_CLK_HZ, metavar="HZ",
                        help=f"Top's clock (default {_CLK_HZ:,} Hz)")


COMMAND = Command("sim", "closed-loop simulation speed, plant in the loop: Amaranth and CXXRTL",
                  _arguments, main)
