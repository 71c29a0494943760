"""Size benchmark: synthesizes each block, and the whole core, for the iCE40 with Yosys.

Yosys comes from the ``build`` extra (``pip install pocore[build]``, the yowasp toolchain). The
figures are Yosys's cell counts after ``synth_ice40 -dsp``, before placement: a guide to where
the logic goes, not a fit report.
"""

import json
import os
import subprocess
import sys
import tempfile

from amaranth.back import rtlil

from ..._toolchain import ToolchainError, find_tool
from .._command import Command
from ..blocks import BLOCKS, DEFAULT_CLK_HZ, block_factories

__all__ = ["synthesize", "main", "COMMAND"]


def synthesize(name, block):
    """Synthesize one block for the iCE40; return ``{"lut4", "ff", "carry", "dsp"}``."""
    with tempfile.TemporaryDirectory() as work:
        with open(os.path.join(work, f"{name}.il"), "w") as f:
            f.write(rtlil.convert(block, name=name))
        # Relative paths: the WebAssembly Yosys sees the working directory.
        result = subprocess.run(
            [find_tool("yosys"), "-q", "-p",
             f"read_rtlil {name}.il; synth_ice40 -dsp -top {name}; tee -q -o {name}.stat stat"],
            cwd=work, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"Yosys failed on {name}: {result.stderr.strip()[-500:]}")
        counts = {"lut4": 0, "ff": 0, "carry": 0, "dsp": 0}
        with open(os.path.join(work, f"{name}.stat")) as f:
            for line in f:
                parts = line.split()
                if len(parts) == 2 and parts[0].isdigit():
                    count, cell = int(parts[0]), parts[1]
                    if cell == "SB_LUT4":
                        counts["lut4"] += count
                    elif cell.startswith("SB_DFF"):
                        counts["ff"] += count
                    elif cell == "SB_CARRY":
                        counts["carry"] += count
                    elif cell == "SB_MAC16":
                        counts["dsp"] += count
        return counts


def main(args):
    """Run the benchmark from the command line (``pocore bench size``)."""
    rows = {}
    unknown = [name for name in args.block if name not in BLOCKS]
    if unknown:
        print(f"pocore bench size: unknown block {unknown[0]!r}; the blocks are "
              f"{', '.join(BLOCKS)}", file=sys.stderr)
        return 1
    for name, factory in block_factories().items():
        if args.block and name not in args.block:
            continue
        try:
            rows[name] = synthesize(name, factory())
        except (RuntimeError, ToolchainError) as error:
            print(f"pocore bench size: {error}", file=sys.stderr)
            return 1
        print(f"{name}: {rows[name]}", file=sys.stderr, flush=True)
    if args.json:
        print(json.dumps({"device_family": "ice40", "clk_hz": DEFAULT_CLK_HZ, "blocks": rows},
                         indent=1))
    else:
        print(f"{'block':<20} {'LUT4':>6} {'FF':>6} {'carry':>6} {'DSP':>4}")
        for name, row in rows.items():
            print(f"{name:<20} {row['lut4']:>6} {row['ff']:>6} {row['carry']:>6} {row['dsp']:>4}")
        if "top" in rows and "top_2_axes" in rows:
            # What a second axis adds: the whole datapath, less the link it shares.
            extra = {key: rows["top_2_axes"][key] - rows["top"][key] for key in rows["top"]}
            print(f"{'second axis adds':<20} {extra['lut4']:>6} {extra['ff']:>6} "
                  f"{extra['carry']:>6} {extra['dsp']:>4}")
        print("(iCE40UP5K: 5280 LUT4, 8 DSP)")
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")
    parser.add_argument("block", nargs="*",
                        help=f"blocks to synthesize, of {', '.join(BLOCKS)} (default: all)")


COMMAND = Command("size", "iCE40 cell counts of each block (Yosys)", _arguments, main)
