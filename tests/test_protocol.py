# amaranth: UnusedElaboratable=no
"""docs/protocol.md's claims, checked against the register file: the CRC's check value and
every example frame, byte for byte."""
import pathlib
import re

from amaranth.lib import crc

from pocore.regs import MAX_BURST, READ, WRITE, RegisterFile, crc8
from pocore.sim.testbench import SPIMasterPins, run_simulation
from pocore.top import register_map

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def examples():
    """The ``host:``/``core:`` byte pairs of the document's examples, in order."""
    text = DOC.read_text()
    pairs = re.findall(r"```text\nhost: ([0-9A-F ]+)\ncore: ([0-9A-F ]+)\n```", text)
    return [(bytes.fromhex(host), bytes.fromhex(core)) for host, core in pairs]


def test_the_crc_is_the_one_the_document_names():
    text = DOC.read_text()
    assert "polynomial 0x07, initial value 0x00, no reflection" in text
    assert "is 0xF4" in text
    assert crc8(b"123456789") == 0xF4
    assert crc.catalog.CRC8_SMBUS(data_width=8).compute(b"123456789") == 0xF4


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
    dut = RegisterFile(register_map())
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso)
    replies = []

    async def testbench(ctx):
        for host, _ in frames:
            replies.append(bytes(await master.frame(ctx, host)))
            await ctx.tick().repeat(RegisterFile.commit_cycles)

    run_simulation(dut, [testbench], clk_hz=24e6)
    assert replies == [core for _, core in frames]


def test_every_example_of_two_axes_gives_the_documented_bytes():
    text = DOC.read_text()
    pairs = re.findall(r"```text axes=2\nhost: ([0-9A-F ]+)\ncore: ([0-9A-F ]+)\n```", text)
    frames = [(bytes.fromhex(host), bytes.fromhex(core)) for host, core in pairs]
    assert len(frames) == 6
    dut = RegisterFile(register_map(), axes=2)
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso)
    replies = []

    async def testbench(ctx):
        for host, _ in frames:
            replies.append(bytes(await master.frame(ctx, host)))
            await ctx.tick().repeat(RegisterFile.commit_cycles)

    run_simulation(dut, [testbench], clk_hz=24e6)
    assert replies == [core for _, core in frames]
