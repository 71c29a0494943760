"""The ``pocore`` command line: benchmarks and Verilog generation."""

import argparse
import sys

__all__ = ["main", "BLOCKS"]


def _blocks():
    from .current_loop import ADCReader, CurrentLoop
    from .po_pc import PassivityController
    from .pwm import PWM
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
    }


#: Block names accepted by ``pocore verilog``; each is built with its default parameters
#: (velocity estimators at 12 MHz, current-loop blocks at 24 MHz).
BLOCKS = ("decoder", "tmethod", "mmethod", "mtmethod", "pwm", "adc", "current_loop", "po_pc")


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
