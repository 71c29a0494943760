"""``pocore verilog``: Verilog of one block, built with its default parameters."""

import sys

from ._command import Command
from .blocks import BLOCKS, DEFAULT_CLK_HZ, block_factories

__all__ = ["COMMANDS", "main"]


def main(args):
    """Write the Verilog of ``args.block`` (``pocore verilog``)."""
    from amaranth.back import verilog
    if args.axes != 1:
        if args.block not in ("top", "regs"):
            print(f"pocore verilog: --axes is for top and regs, not {args.block}",
                  file=sys.stderr)
            return 1
        from .._validate import check_int
        from ..config import CoreConfig
        from ..regs import MAX_AXES, RegisterFile
        from ..top import Top, register_map
        # Checked before the block is made: a block whose constructor fails is still an
        # elaboratable that Amaranth warns was never used.
        try:
            check_int("Axes", args.axes, minimum=1, maximum=MAX_AXES)
        except ValueError as error:
            print(f"pocore verilog: {error}", file=sys.stderr)
            return 1
        block = Top(CoreConfig(clk_hz=args.clk_hz), axes=args.axes) if args.block == "top" \
            else RegisterFile(register_map(), axes=args.axes)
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
    parser.add_argument("-o", "--output", required=True, metavar="FILE",
                        help="output file, or - for standard output")
    parser.add_argument("--clk-hz", type=int, default=DEFAULT_CLK_HZ, metavar="HZ",
                        help=f"the clock the block is built for (default {DEFAULT_CLK_HZ:,} Hz)")
    parser.add_argument("--axes", type=int, default=1, metavar="N",
                        help="for top and regs: the axes of the core (default 1)")


COMMANDS = [Command("verilog", "write Verilog for a block", _arguments, main)]
