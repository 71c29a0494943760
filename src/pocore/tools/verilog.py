"""``pocore verilog``: Verilog of one block, built with its default parameters."""

import sys

from ._command import Command
from .blocks import BLOCKS, DEFAULT_CLK_HZ, block_factories

__all__ = ["COMMANDS", "main"]


def main(args):
    """Write the Verilog of ``args.block`` (``pocore verilog``)."""
    from amaranth.back import verilog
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


COMMANDS = [Command("verilog", "write Verilog for a block", _arguments, main)]
