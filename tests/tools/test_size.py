import json

import pytest

from pocore.tools import cli
from pocore.tools.bench.size import _module_counts, _packed_cells

# The shape of Yosys's `stat` of a design synthesized without flattening: each module's own
# cells, then the design hierarchy's totals, which must not be read as the last module's.
STAT = """
=== core ===

        +----------Local Count, excluding submodules.
        |
       10 cells
        3   SB_CARRY
        2   SB_DFFESR
        1   SB_DFFSR
        4   SB_LUT4
        1 submodules
        1   core.divider

=== core.divider ===

        +----------Local Count, excluding submodules.
        |
        9 cells
        7   SB_LUT4
        1   SB_MAC16
        1   SB_DFF

=== design hierarchy ===

       19 cells
        3   SB_CARRY
       11   SB_LUT4
"""


def test_stat_is_read_module_by_module():
    assert _module_counts(STAT) == {
        "core": {"lut4": 4, "ff": 3, "carry": 3, "dsp": 0},
        "core.divider": {"lut4": 7, "ff": 1, "carry": 0, "dsp": 1},
    }


def test_bench_size_hierarchy(capsys):
    # The PO/PC with its divider, kept apart: the block's row counts its divider's cells.
    assert cli.main(["bench", "size", "--hierarchy", "1", "--json", "po_pc"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["flatten"] is False
    rows = report["hierarchy"]["po_pc"]
    assert [row["path"] for row in rows] == ["po_pc", "po_pc.divider"]
    block, divider = rows
    assert divider["lut4"] > 0 and divider["ff"] > 0
    assert all(block[key] > divider[key] for key in ("lut4", "ff", "carry"))
    # Each row's own cells, outside its submodules: all of a leaf's, the rest of the block's.
    assert divider["own"] == {key: divider[key] for key in ("lut4", "ff", "carry", "dsp")}
    assert all(block["own"][key] + divider[key] == block[key]
               for key in ("lut4", "ff", "carry", "dsp"))
    assert cli.main(["bench", "size", "--hierarchy", "1", "po_pc"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in table[1:]] == ["po_pc", "(own", "divider"]
    own, divider_row = table[2].split()[-4:], table[3].split()[-4:]
    assert [int(a) for a in own] == [block["own"][key] for key in ("lut4", "ff", "carry", "dsp")]
    assert [int(a) + int(b) for a, b in zip(own, divider_row)] == \
        [block[key] for key in ("lut4", "ff", "carry", "dsp")]


def test_bench_size_counts_the_packed_logic_cells(capsys):
    assert cli.main(["bench", "size", "--json", "decoder"]) == 0
    row = json.loads(capsys.readouterr().out)["blocks"]["decoder"]
    # A logic cell holds one LUT4, one flip-flop and one carry: at least as many cells as the
    # most of any, at most one each.
    assert max(row["lut4"], row["ff"], row["carry"]) <= row["lc"] <= \
        row["lut4"] + row["ff"] + row["carry"]
    assert cli.main(["bench", "size", "decoder"]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[-1] == "LC" and int(table[1].split()[-1]) == row["lc"]


def test_a_netlist_that_does_not_pack_is_reported(tmp_path):
    (tmp_path / "broken.json").write_text("{ not a netlist")
    with pytest.raises(RuntimeError, match=r"^nextpnr failed to pack broken: "):
        _packed_cells("broken", str(tmp_path))
