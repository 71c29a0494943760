"""``pocore verilog``: Verilog of one block, built with its default parameters."""

import sys

from ._command import Command, output_file, positive_int
from .blocks import BLOCKS, DEFAULT_CLK_HZ, block_factories

__all__ = ["COMMANDS", "main", "AXES_BLOCKS"]

#: The blocks that ``--axes`` builds for several axes: the core, its register file, and the
#: blocks it shares between its axes.
AXES_BLOCKS = ("top", "regs", "current_loop", "mtmethod")


def main(args):
    """Write the Verilog of ``args.block`` (``pocore verilog``)."""
    from amaranth.back import verilog
    if args.axes != 1:
        if args.block not in AXES_BLOCKS:
            print(f"pocore verilog: --axes is for {', '.join(AXES_BLOCKS)}, not {args.block}",
                  file=sys.stderr)
            return 1
        from .._validate import check_int
        from ..config import CoreConfig
        from ..current_loop import SharedCurrentLoop
        from ..regs import MAX_AXES, RegisterFile
        from ..tmethod import SharedMTMethodVelocity
        from ..top import Top, check_axes, register_map
        config = CoreConfig(clk_hz=args.clk_hz)
        # Checked before the block is made: a block whose constructor fails is still an
        # elaboratable that Amaranth warns was never used.
        try:
            check_int("Axes", args.axes, minimum=1, maximum=MAX_AXES)
            if args.block == "top":
                check_axes(args.axes, config)
        except ValueError as error:
            print(f"pocore verilog: {error}", file=sys.stderr)
            return 1
        block = {"top": lambda: Top(config, axes=args.axes),
                 "regs": lambda: RegisterFile(register_map(), axes=args.axes),
                 "current_loop": lambda: SharedCurrentLoop(axes=args.axes),
                 "mtmethod": lambda: SharedMTMethodVelocity(axes=args.axes,
                                                            clk_hz=args.clk_hz)}[args.block]()
    else:
        block = block_factories(args.clk_hz)[args.block]()
    text = verilog.convert(block, name=args.block)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        with open(args.output, "w") as f:
            f.write(text)
        print(f"wrote {args.output} ({len(text.splitlines())} lines)", file=sys.stderr)
    return 0


def _arguments(parser):
    parser.add_argument("block", choices=BLOCKS)
    parser.add_argument("-o", "--output", type=output_file, required=True, metavar="FILE",
                        help="output file, or - for standard output")
    parser.add_argument("--clk-hz", type=positive_int, default=DEFAULT_CLK_HZ, metavar="HZ",
                        help=f"the clock the block is built for (default {DEFAULT_CLK_HZ:,} Hz)")
    parser.add_argument("--axes", type=int, default=1, metavar="N",
                        help=f"for {', '.join(AXES_BLOCKS)}: the axes (default 1)")


COMMANDS = [Command("verilog", "write Verilog for a block", _arguments, main)]
