"""The ``pocore`` command line: benchmarks, bitstream builds, register map and Verilog."""

import argparse
import sys

__all__ = ["main", "BLOCKS"]


def _blocks():
    from .current_loop import ADCReader, CurrentLoop
    from .po_pc import PassivityController
    from .pwm import PWM
    from .top import Top
    from .tmethod import MMethodVelocity, MTMethodVelocity, QuadratureDecoder, TMethodVelocity
    return {
        "decoder": lambda: QuadratureDecoder(),
        "tmethod": lambda: TMethodVelocity(clk_hz=12_000_000),
        "mmethod": lambda: MMethodVelocity(clk_hz=12_000_000),
        "mtmethod": lambda: MTMethodVelocity(clk_hz=12_000_000),
        "pwm": lambda: PWM(clk_hz=24_000_000),
        "adc": lambda: ADCReader(clk_hz=24_000_000),
        "current_loop": lambda: CurrentLoop(),
        "po_pc": lambda: PassivityController(),
        "top": lambda: Top(),
    }


#: Block names accepted by ``pocore verilog``; each is built with its default parameters
#: (velocity estimators at 12 MHz, current-loop blocks at 24 MHz).
BLOCKS = ("decoder", "tmethod", "mmethod", "mtmethod", "pwm", "adc", "current_loop", "po_pc",
          "top")


def _verilog(args):
    from amaranth.back import verilog
    block = _blocks()[args.block]()
    text = verilog.convert(block, name=args.block)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        with open(args.output, "w") as f:
            f.write(text)
        print(f"wrote {args.output} ({len(text.splitlines())} lines)", file=sys.stderr)
    return 0


def _bench_velocity(args):
    from .bench import velocity
    return velocity.main(args)


def _bench_current(args):
    from .bench import current
    return current.main(args)


def _bench_observer(args):
    from .bench import observer
    return observer.main(args)


def _bench_sim(args):
    from .bench import sim
    return sim.main(args)


def _bench_robustness(args):
    from . import robustness
    return robustness.main(args)


def _bench_size(args):
    from .bench import size
    return size.main(args)


def _demo(args):
    from . import demo
    return demo.main_demo(args)


def _sweep(args):
    from . import demo
    return demo.main_sweep(args)


def _multiples(text):
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}")
    if not values or min(values) <= 0:
        raise argparse.ArgumentTypeError(f"multiples must be positive: {text!r}")
    return values


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1: {text!r}")
    return value


def _closed_loop_options(parser, figure):
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--clk-hz", type=int, default=24_000_000, metavar="HZ",
                        help="Top's clock (default 24 MHz)")
    parser.add_argument("--figure", default=figure, metavar="FILE",
                        help=f"write the figure here (default {figure}; '' for none)")
    parser.add_argument("--workers", type=_positive_int, default=2, metavar="N",
                        help="runs at a time, one process each (default 2)")
    parser.add_argument("--backend", choices=("cxxrtl", "amaranth"), default="cxxrtl",
                        help="simulator (default cxxrtl; amaranth is about 100x slower)")


def _build(args):
    import json
    from .build import ToolchainError, build, format_report
    try:
        report = build(args.board, build_dir=args.build_dir, clk_hz=args.clk_hz)
    except (ToolchainError, ValueError) as error:
        print(f"pocore build: {error}", file=sys.stderr)
        return 1
    print(json.dumps(report, indent=1) if args.json else format_report(report))
    return 0 if report["timing_met"] else 2


def _formal(args):
    import json
    from .formal import CHECKS, FormalError, check
    names = args.check or list(CHECKS)
    unknown = [name for name in names if name not in CHECKS]
    if unknown:
        print(f"pocore formal: unknown check {unknown[0]!r}; the checks are "
              f"{', '.join(CHECKS)}", file=sys.stderr)
        return 1
    results, failed = {}, False
    for name in names:
        spec, mode, depth = CHECKS[name]
        try:
            results[name] = {**check(spec(), mode=mode, depth=depth), "passed": True}
        except FormalError as error:
            results[name] = {"mode": mode, "depth": depth, "passed": False, "error": str(error)}
            failed = True
        if not args.json:
            row = results[name]
            outcome = f"proven ({row['seconds']} s)" if row["passed"] else "FAILED"
            print(f"{name:<8} {mode} to depth {depth:<3} {outcome}", flush=True)
            if not row["passed"]:
                print(row["error"], file=sys.stderr)
    if args.json:
        print(json.dumps(results, indent=1))
    return 1 if failed else 0


def _regs(args):
    from .top import register_map
    text = registers_markdown(register_map())
    if args.output:
        with open(args.output, "w") as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


def registers_markdown(register_map):
    """Return the Markdown document of a register map, as ``docs/registers.md`` holds it."""
    return ("# pocore registers\n\n"
            "Generated by `pocore regs -o docs/registers.md` from `pocore.top.register_map()`; "
            "do not edit. Frames, CRC and access rules are described in `pocore.regs`. "
            "Multi-byte registers are little-endian.\n\n" + register_map.markdown() + "\n")


def build_parser():
    """Return the argument parser of the ``pocore`` command."""
    parser = argparse.ArgumentParser(prog="pocore", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    bench = commands.add_parser("bench", help="run a benchmark and print its figures")
    benches = bench.add_subparsers(dest="bench", required=True)
    velocity = benches.add_parser(
        "velocity", help="T, M and M/T velocity error against the encoder model")
    velocity.add_argument("--json", action="store_true", help="print rows as JSON")
    velocity.add_argument("--plot", metavar="FILE", help="write the Fig. 4/5 comparison PNG")
    velocity.add_argument("--quick", action="store_true",
                          help="fewer speeds and edges, for a smoke run")
    velocity.set_defaults(handler=_bench_velocity)
    current = benches.add_parser(
        "current", help="current-loop step responses against the motor model")
    current.add_argument("--json", action="store_true", help="print the report as JSON")
    current.add_argument("--plot", metavar="FILE", help="write the step responses as a PNG")
    current.set_defaults(handler=_bench_current)
    observer = benches.add_parser(
        "observer", help="PO faithfulness and PC chatter in the contact experiment")
    observer.add_argument("--json", action="store_true", help="print the report as JSON")
    observer.set_defaults(handler=_bench_observer)
    sim = benches.add_parser(
        "sim", help="closed-loop simulation speed, plant in the loop: Amaranth and CXXRTL")
    sim.add_argument("--json", action="store_true", help="print the report as JSON")
    sim.add_argument("--clk-hz", type=int, default=24_000_000, metavar="HZ",
                     help="Top's clock (default 24 MHz)")
    sim.set_defaults(handler=_bench_sim)
    robust = benches.add_parser(
        "robustness", help="fault injection in the closed loop and random link traffic")
    robust.add_argument("--json", action="store_true", help="print the report as JSON")
    robust.add_argument("--frames", type=_positive_int, default=100_000, metavar="N",
                        help="random frames for the register file (default 100000)")
    robust.add_argument("--seed", type=int, default=0, help="the frames' seed (default 0)")
    robust.set_defaults(handler=_bench_robustness)
    size = benches.add_parser("size", help="iCE40 cell counts of each block (Yosys)")
    size.add_argument("--json", action="store_true", help="print the counts as JSON")
    size.add_argument("block", nargs="*", help="blocks to synthesize (default: all)")
    size.set_defaults(handler=_bench_size)

    demo = commands.add_parser(
        "demo", help="the paper's contact experiment, gateware in the loop: three conditions")
    _closed_loop_options(demo, "pocore-demo.png")
    demo.add_argument("--wall-over-limit", type=float, default=5.0, metavar="X",
                      help="wall stiffness as a multiple of the passivity limit (default 5)")
    demo.add_argument("--vcd", metavar="FILE",
                      help="record every signal of the gateware condition's bench into FILE")
    demo.add_argument("--vcd-start", type=float, metavar="S",
                      help="start of the VCD window, in seconds (default: the start of the hold)")
    demo.add_argument("--vcd-length", type=float, default=2e-3, metavar="S",
                      help="length of the VCD window, in seconds (default 2 ms)")
    demo.set_defaults(handler=_demo)
    sweep = commands.add_parser(
        "sweep", help="wall stiffness sweep, 0.5 to 20x the passivity limit (Z-width)")
    _closed_loop_options(sweep, "pocore-sweep.png")
    sweep.add_argument("--multiples", type=_multiples, metavar="LIST",
                       default=(0.5, 1, 2, 3, 5, 7, 10, 15, 20),
                       help="comma-separated stiffnesses over the limit (default "
                            "0.5,1,2,3,5,7,10,15,20)")
    sweep.set_defaults(handler=_sweep)

    from .boards import BOARDS
    build = commands.add_parser(
        "build", help="build a board's bitstream and print its resources and timing")
    build.add_argument("--board", required=True, choices=list(BOARDS))
    build.add_argument("--json", action="store_true", help="print the report as JSON")
    build.add_argument("--build-dir", default="build", metavar="DIR",
                       help="directory for the build files (default: build)")
    build.add_argument("--clk-hz", type=int, metavar="HZ",
                       help="system clock (default: the board's, 24 MHz on the iCEBreaker)")
    build.set_defaults(handler=_build)

    formal = commands.add_parser(
        "formal", help="prove the safety properties (SymbiYosys and Z3) and print the results")
    formal.add_argument("--json", action="store_true", help="print the results as JSON")
    formal.add_argument("check", nargs="*", help="checks to run (default: all)")
    formal.set_defaults(handler=_formal)

    regs = commands.add_parser("regs", help="print the register map as Markdown")
    regs.add_argument("-o", "--output", metavar="FILE", help="write it to FILE instead")
    regs.set_defaults(handler=_regs)

    verilog = commands.add_parser("verilog", help="write Verilog for a block")
    verilog.add_argument("block", choices=BLOCKS)
    verilog.add_argument("-o", "--output", required=True, metavar="FILE",
                         help="output file, or - for standard output")
    verilog.set_defaults(handler=_verilog)
    return parser


def main(argv=None):
    """Run the ``pocore`` command with ``argv`` (default: the process arguments)."""
    args = build_parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
