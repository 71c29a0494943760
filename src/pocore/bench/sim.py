"""Simulation speed: `Top` in the Amaranth simulator and through CXXRTL (:mod:`pocore.cxxrtl`).

Both backends run the same `Top` from reset with its pins held idle (CS high, no encoder motion,
the ADC's data line low). There is **no plant in the loop yet**: the figures are the core's own
evaluation speed, an upper bound for the closed loop, and the JSON says so in ``"plant"``.
"""

import json
import sys
import time

__all__ = ["run_benchmark", "main"]


def _amaranth(clk_hz, cycles):
    from amaranth.sim import Simulator
    from ..top import Top
    dut = Top(clk_hz=clk_hz)

    async def testbench(ctx):
        await ctx.tick().repeat(cycles)

    sim = Simulator(dut)
    sim.add_clock(1 / clk_hz)
    sim.add_testbench(testbench)
    start = time.perf_counter()
    sim.run()
    return cycles / (time.perf_counter() - start)


def _cxxrtl(clk_hz, cycles, cache_dir):
    from ..cxxrtl import CxxrtlSimulation
    from ..top import Top
    start = time.perf_counter()
    sim = CxxrtlSimulation(Top(clk_hz=clk_hz), cache_dir=cache_dir)
    compile_s = time.perf_counter() - start
    sim.set("host_cs_n", 1)
    start = time.perf_counter()
    sim.run(cycles)
    return cycles / (time.perf_counter() - start), compile_s


def run_benchmark(*, clk_hz=24_000_000, amaranth_cycles=20_000, cxxrtl_cycles=4_000_000,
                  cache_dir=None, progress=None):
    """Return the report: ``{"clk_hz", "plant", "backends": {"amaranth": {...}, "cxxrtl":
    {...}}, "speedup"}``."""
    say = progress or (lambda text: None)
    say(f"Amaranth simulator: {amaranth_cycles} cycles of Top")
    amaranth = _amaranth(clk_hz, amaranth_cycles)
    say(f"CXXRTL: compiling Top (cached after the first time), then {cxxrtl_cycles} cycles")
    cxxrtl, compile_s = _cxxrtl(clk_hz, cxxrtl_cycles, cache_dir)
    return {
        "clk_hz": clk_hz,
        "plant": "none: Top alone, pins idle (the closed-loop harness is not built yet)",
        "backends": {
            "amaranth": {"cycles_per_s": round(amaranth), "cycles": amaranth_cycles,
                         "real_time_factor": amaranth / clk_hz},
            "cxxrtl": {"cycles_per_s": round(cxxrtl), "cycles": cxxrtl_cycles,
                       "real_time_factor": cxxrtl / clk_hz, "compile_s": round(compile_s, 1)},
        },
        "speedup": cxxrtl / amaranth,
    }


def main(args):
    report = run_benchmark(clk_hz=args.clk_hz,
                           progress=lambda text: print(text, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"Top at {report['clk_hz'] / 1e6:g} MHz, {report['plant']}")
    for name, row in report["backends"].items():
        print(f"{name:<9} {row['cycles_per_s'] / 1e6:8.3f} M cycles/s   real-time factor "
              f"{row['real_time_factor']:.4f}")
    print(f"CXXRTL / Amaranth: {report['speedup']:.0f}x")
    return 0
