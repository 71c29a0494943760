# amaranth: UnusedElaboratable=no
"""docs/protocol.md's claims, checked against the register file: the CRC's check value and
every example frame, byte for byte."""
import pathlib
import re

from amaranth.lib import crc
from hypothesis import given
from hypothesis import strategies as st

from pocore.regs import MAX_BURST, READ, WRITE, RegisterFile, crc8
from pocore.sim.testbench import SPIMasterPins, run_simulation
from pocore.top import register_map

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def examples(fence="text"):
    """The ``host:``/``core:`` byte pairs of the document's examples in blocks that open with
    ``fence`` (``"text"`` for a core of one axis, ``"text axes=2"`` for two), in order."""
    text = DOC.read_text()
    pairs = re.findall(rf"```{fence}\nhost: ([0-9A-F ]+)\ncore: ([0-9A-F ]+)\n```", text)
    return [(bytes.fromhex(host), bytes.fromhex(core)) for host, core in pairs]


def replies(frames, *, axes=1):
    """Send each example's host bytes to a register file of ``axes`` axes, in order, with time
    to commit between them; return what the core sent back for each."""
    dut = RegisterFile(register_map(), axes=axes)
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso)
    received = []

    async def testbench(ctx):
        for host, _ in frames:
            received.append(bytes(await master.frame(ctx, host)))
            await ctx.tick().repeat(RegisterFile.commit_cycles)

    run_simulation(dut, [testbench], clk_hz=24e6)
    return received


def test_the_crc_is_the_one_the_document_names():
    text = DOC.read_text()
    assert "polynomial 0x07, initial value 0x00, no reflection" in text
    assert "is 0xF4" in text
    assert crc8(b"123456789") == 0xF4
    assert crc.catalog.CRC8_SMBUS(data_width=8).compute(b"123456789") == 0xF4


@given(st.binary(max_size=300))
def test_the_hosts_crc_is_the_librarys(data):
    # crc8 goes a byte at a time through a table of the library's own single-byte CRCs.
    assert crc8(data) == crc.catalog.CRC8_SMBUS(data_width=8).compute(data)


def test_a_crc_the_table_cannot_compute_is_left_to_the_library():
    from pocore.regs import _byte_table
    assert _byte_table(crc.catalog.CRC8_MAXIM_DOW) is None          # reflected
    assert _byte_table(crc.catalog.CRC8_ITU) is None                # a final XOR
    assert _byte_table(crc.catalog.CRC8_SMBUS)[1] == 0x07


def test_the_document_states_the_protocol_constants():
    text = DOC.read_text()
    assert f"| 0 | 0x{WRITE:02X} (write) |" in text
    assert f"| 0 | 0x{READ:02X} (read) |" in text
    assert f"1 to {MAX_BURST} (`MAX_BURST`)" in text
    assert f"({RegisterFile.commit_cycles} for the longest)" in text
    rm = register_map()
    assert f"`f2` is at 0x{rm['f2'][0]:02X} and `id` at 0x{rm['id'][0]:02X}" in text


def test_every_example_frame_gives_the_documented_bytes():
    frames = examples()
    assert len(frames) == 9
    assert replies(frames) == [core for _, core in frames]


def test_every_example_of_two_axes_gives_the_documented_bytes():
    frames = examples("text axes=2")
    assert len(frames) == 6
    assert replies(frames, axes=2) == [core for _, core in frames]
