"""Size benchmark: synthesizes each block, and the whole core, for the iCE40 with Yosys.

Yosys and nextpnr come from the ``build`` extra (``pip install pocore[build]``, the yowasp
toolchains). The figures are Yosys's cell counts after ``synth_ice40`` with the options of an
iCEBreaker build (:func:`~pocore.tools.build.ice40_synth_options` of the UP5K: ``-dsp -device
u``), and, for a flattened block, the logic cells that nextpnr packs them into for the UP5K
(``lc``): the figure a build's fit is counted in. Each logic cell holds one LUT4, one flip-flop
and one carry, so a flip-flop that no LUT4 of its own drives (a copy of another register, or a
DSP's or block RAM's output), or a carry without its LUT4, takes a cell of its own: ``lc`` is
above ``lut4`` by those. The counts are before placement: a guide to where the logic goes, not a
fit report. A block's ports become I/O cells beyond the package's, which packing does not check.
"""

import json
import os
import re
import subprocess
import sys
import tempfile

from amaranth.back import rtlil

from ..._toolchain import ToolchainError, find_tool
from .._command import Command, positive_int
from ..blocks import BLOCKS, DEFAULT_CLK_HZ, block_factories
from ..build import ice40_synth_options

__all__ = ["CELL_KINDS", "synthesize", "synthesize_hierarchy", "main", "COMMAND"]

# Each kind of cell counted: the iCE40 cell that Yosys maps it to (the flip-flops' cells all
# start so), the tables' heading, and its column's width.
_KINDS = {"lut4": ("SB_LUT4", "LUT4", 6), "ff": ("SB_DFF", "FF", 6),
          "carry": ("SB_CARRY", "carry", 6), "dsp": ("SB_MAC16", "DSP", 4)}
#: The kinds of cell counted, in the order the tables show them: LUT4s, flip-flops, carries and
#: DSPs (``SB_LUT4``, ``SB_DFF*``, ``SB_CARRY``, ``SB_MAC16``).
CELL_KINDS = tuple(_KINDS)


def _yosys_stat(name, block, *, flatten=True):
    """Synthesize ``block`` for the iCE40 as module ``name``; return Yosys's ``stat`` text and,
    if ``flatten``, the logic cells that nextpnr packs the netlist into (else ``None``)."""
    with tempfile.TemporaryDirectory() as work:
        with open(os.path.join(work, f"{name}.il"), "w") as f:
            f.write(rtlil.convert(block, name=name))
        synth = f"synth_ice40 {ice40_synth_options('iCE40UP5K')} -top {name}" + \
            ("" if flatten else " -noflatten")
        netlist = f"; write_json {name}.json" if flatten else ""
        # Relative paths: the WebAssembly Yosys sees the working directory.
        result = subprocess.run(
            [find_tool("yosys"), "-q", "-p",
             f"read_rtlil {name}.il; {synth}; tee -q -o {name}.stat stat{netlist}"],
            cwd=work, capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"Yosys failed on {name}: {result.stderr.strip()[-500:]}")
        with open(os.path.join(work, f"{name}.stat")) as f:
            stat = f.read()
        return stat, _packed_cells(name, work) if flatten else None


# The device that the cells are packed for: the iCEBreaker's UP5K, its package's name as
# nextpnr takes it.
_PACK_DEVICE = ["--up5k", "--package", "sg48"]
_PACKED = re.compile(r"ICESTORM_LC:\s*(\d+)\s*/")


def _packed_cells(name, work):
    """Return the logic cells (``ICESTORM_LC``) that nextpnr packs ``{name}.json`` in ``work``
    into, for the UP5K, without placing it."""
    result = subprocess.run(
        [find_tool("nextpnr-ice40"), "--quiet", "--log", f"{name}.pack", *_PACK_DEVICE,
         "--json", f"{name}.json", "--pack-only"], cwd=work, capture_output=True, text=True)
    log = os.path.join(work, f"{name}.pack")
    text = ""
    if os.path.exists(log):
        with open(log) as f:
            text = f.read()
    found = _PACKED.search(text)
    if result.returncode != 0 or found is None:
        raise RuntimeError(f"nextpnr failed to pack {name}: "
                           f"{(result.stderr.strip() or text.strip())[-500:]}")
    return int(found.group(1))


def _module_counts(stat):
    """Return ``{module: {"lut4", "ff", "carry", "dsp"}}`` from a ``stat`` text: each module's
    own cells, its submodules' left out (the design hierarchy's totals are not read)."""
    modules, counts = {}, None
    for line in stat.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0] == parts[-1] == "===":
            if parts[1:-1] == ["design", "hierarchy"]:      # the totals
                break
            counts = modules[parts[1]] = dict.fromkeys(CELL_KINDS, 0)
        elif counts is not None and len(parts) == 2 and parts[0].isdigit():
            count, cell = int(parts[0]), parts[1]
            for kind, (prefix, _, _) in _KINDS.items():
                if cell.startswith(prefix):
                    counts[kind] += count
    return modules


def synthesize(name, block):
    """Synthesize one block for the iCE40; return ``{"lut4", "ff", "carry", "dsp", "lc"}``,
    ``lc`` the logic cells that nextpnr packs it into for the UP5K."""
    stat, cells = _yosys_stat(name, block)
    return {**_module_counts(stat)[name], "lc": cells}


def synthesize_hierarchy(name, block, *, depth=1):
    """Synthesize ``block`` for the iCE40 without flattening it; return ``[(path, counts,
    own)]``: ``name`` with all its cells, then each submodule at most ``depth`` levels below it
    with the cells of its own subtree, in hierarchy order; ``own`` counts the module's cells
    outside its submodules.

    Kept apart, the submodules are not optimized across their boundaries, so the total is a
    little above :func:`synthesize`'s.
    """
    modules = _module_counts(_yosys_stat(name, block, flatten=False)[0])

    def subtree(path):
        rows = [counts for module, counts in modules.items()
                if module == path or module.startswith(path + ".")]
        return {key: sum(row[key] for row in rows) for key in CELL_KINDS}

    paths = [name] + sorted(module for module in modules
                            if module.startswith(name + ".") and
                            module.count(".") - name.count(".") <= depth)
    return [(path, subtree(path), modules[path]) for path in paths]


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
            if args.hierarchy is not None:
                rows[name] = synthesize_hierarchy(name, factory(), depth=args.hierarchy)
            else:
                rows[name] = synthesize(name, factory())
        except (RuntimeError, ToolchainError) as error:
            print(f"pocore bench size: {error}", file=sys.stderr)
            return 1
        print(f"{name}: {rows[name][0][1] if args.hierarchy is not None else rows[name]}",
              file=sys.stderr, flush=True)
    if args.hierarchy is not None:
        _print_hierarchy(rows, args.json)
    elif args.json:
        print(json.dumps({"device_family": "ice40", "clk_hz": DEFAULT_CLK_HZ, "blocks": rows},
                         indent=1))
    else:
        print(_table_row("block", _HEADINGS, 20, packed="LC"))
        for name, row in rows.items():
            print(_table_row(name, row, 20, packed=row["lc"]))
        if "top" in rows and "top_2_axes" in rows:
            # What a second axis adds: the whole datapath, less the link it shares.
            extra = {key: rows["top_2_axes"][key] - rows["top"][key]
                     for key in (*CELL_KINDS, "lc")}
            print(_table_row("second axis adds", extra, 20, packed=extra["lc"]))
        print("(iCE40UP5K: 5280 logic cells (LC), each one LUT4, one FF and one carry; 8 DSP)")
    return 0


def _print_hierarchy(rows, as_json):
    """Print :func:`synthesize_hierarchy`'s rows of each block, as a table or JSON."""
    if as_json:
        print(json.dumps({"device_family": "ice40", "clk_hz": DEFAULT_CLK_HZ, "flatten": False,
                          "hierarchy": {name: [{"path": path, **counts, "own": own}
                                               for path, counts, own in block]
                                        for name, block in rows.items()}}, indent=1))
        return
    print(_table_row("module (not flattened; each with its submodules)", _HEADINGS, 50))
    for block in rows.values():
        (name, total, own) = block[0]
        lines = [(name, total), (f"{name}.(own logic)", own)] + \
            [(path, counts) for path, counts, _ in block[1:]]
        for path, row in lines:
            print(_table_row("  " * path.count(".") + path.rsplit(".", 1)[-1], row, 50))


#: The tables' column headings, by cell kind.
_HEADINGS = {kind: heading for kind, (_, heading, _) in _KINDS.items()}


def _table_row(label, row, width, *, packed=None):
    """Return one line of a size table: ``label`` in ``width`` columns, then ``row``'s count of
    each of :data:`CELL_KINDS` (or heading, for the header), then ``packed``, the logic cells,
    if given."""
    cells = [f"{row[kind]:>{column}}" for kind, (_, _, column) in _KINDS.items()]
    return " ".join([f"{label:<{width}}", *cells] +
                    ([] if packed is None else [f"{packed:>6}"]))


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")
    parser.add_argument("--hierarchy", metavar="DEPTH", type=positive_int, default=None,
                        help="synthesize without flattening and give each submodule's cells, "
                             "DEPTH levels down")
    parser.add_argument("block", nargs="*",
                        help=f"blocks to synthesize, of {', '.join(BLOCKS)} (default: all)")


COMMAND = Command("size", "iCE40 cell counts of each block (Yosys, nextpnr's packing)",
                  _arguments, main)
