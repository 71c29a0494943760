# amaranth: UnusedElaboratable=no
import pytest
from amaranth.hdl import ClockDomain, Module, Signal
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore.models import RegisterFileModel
from pocore.regs import (
    ALL_AXES,
    CRC,
    LINK_STATUS,
    LINK_STATUS_BITS,
    MAX_BURST,
    READ,
    WRITE,
    AddressDecoder,
    Flags,
    Register,
    RegisterFile,
    RegisterMap,
    RegisterStorage,
    SPIDeframer,
    WriteStage,
    check_read_response,
    command_byte,
    crc8,
    encode_read,
    encode_write,
)
from pocore.sim.testbench import SPIMasterPins, run_simulation


def make_map():
    rm = RegisterMap()
    rm.add(Register("gain", 16, "rw", reset=0x1234, doc="a gain", unit="UQ12.4"))
    rm.add(Register("limit", 12, "rw", reset=0x7FF))
    rm.add(Register("position", 32, "r"))
    rm.add(Register("faults", 8, "rw1c"))
    rm.add(Register("mode", 1, "rw"))
    return rm


def run(frames, *, half_period=2, drive=None, set_faults=None, register_map=None):
    """Send (data, bits) frames; return what came back and the final port values."""
    rm = register_map or make_map()
    dut = RegisterFile(rm)
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso, half_period=half_period)
    replies, final = [], {}
    names = [r.name for _, r in rm if hasattr(dut, r.name) and r.access != "r"]

    async def testbench(ctx):
        for name, value in (drive or {}).items():
            ctx.set(getattr(dut, name), value)
        await ctx.tick().repeat(4)
        if set_faults is not None:
            ctx.set(dut.faults_set, set_faults)
            await ctx.tick()
            ctx.set(dut.faults_set, 0)
        for data, bits in frames:
            replies.append(await master.frame(ctx, data, bits=bits))
        await ctx.tick().repeat(RegisterFile.commit_cycles)
        for name in names:
            final[name] = ctx.get(getattr(dut, name))

    run_simulation(dut, [testbench], clk_hz=1e6)
    return replies, final


def read_frame(rm, name):
    address, register = rm[name]
    return encode_read(address, register.size), None


def test_crc8_known_value():
    assert crc8(b"123456789") == 0xF4            # CRC-8/SMBUS check value
    frame = encode_write(0x10, b"\x01\x02")
    assert crc8(frame) == 0


def test_every_register_read_and_written():
    rm = make_map()
    frames = [(encode_write(rm["gain"][0], b"\xcd\xab"), None),
              (encode_write(rm["limit"][0], b"\x21\x0f"), None),
              (encode_write(rm["mode"][0], b"\x01"), None)]
    for name in ("id", "link_status", "link_errors", "link_frames", "gain", "limit",
                 "position", "faults", "mode"):
        frames.append(read_frame(rm, name))
    replies, final = run(frames, drive={"position": 0xDEADBEEF}, set_faults=0x05)
    values = {}
    for (data, _), reply, name in zip(frames[3:], replies[3:],
                                      ("id", "link_status", "link_errors", "link_frames", "gain",
                                       "limit", "position", "faults", "mode")):
        address, register = rm[name]
        payload = check_read_response(address, register.size, reply)
        values[name] = int.from_bytes(payload, "little")
    assert values["id"] == 0x504F
    assert values["gain"] == 0xABCD and final["gain"] == 0xABCD
    assert values["limit"] == 0x0F21 & 0xFFF and final["limit"] == 0xF21
    assert values["mode"] == 1
    assert values["position"] == 0xDEADBEEF
    assert values["faults"] == 0x05
    assert values["link_errors"] == 0 and values["link_status"] == 0
    assert values["link_frames"] == 6                # three writes and three reads before it


def test_a_register_reads_back_only_its_bits():
    # `limit` has 12 bits: a write of 16 ones keeps 12, in the port and in what a read returns.
    rm = make_map()
    address = rm["limit"][0]
    frames = [(encode_write(address, b"\xff\xff"), None), read_frame(rm, "limit")]
    replies, final = run(frames)
    assert check_read_response(address, 2, replies[1]) == b"\xff\x0f"
    assert final["limit"] == 0xFFF


def test_a_reset_returns_the_reads_of_writable_registers_to_their_reset_values():
    # After a reset the registers read back their reset values, as the ports show them: a
    # copy of them kept anywhere else must be restored too.
    rm = make_map()
    m = Module()
    m.domains.sync = domain = ClockDomain("sync")
    m.submodules.regs = dut = RegisterFile(rm)
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso)
    replies, ports = [], []
    reads = [read_frame(rm, name)[0] for name in ("gain", "limit", "mode")]

    async def testbench(ctx):
        await ctx.tick().repeat(4)
        for name, data in (("gain", b"\xcd\xab"), ("limit", b"\x21\x03"), ("mode", b"\x01")):
            await master.frame(ctx, encode_write(rm[name][0], data))
        await ctx.tick().repeat(RegisterFile.commit_cycles)
        for data in reads:
            replies.append(await master.frame(ctx, data))
        ctx.set(domain.rst, 1)
        await ctx.tick()
        ctx.set(domain.rst, 0)
        ports.append([ctx.get(dut.gain), ctx.get(dut.limit), ctx.get(dut.mode)])
        for data in reads:
            replies.append(await master.frame(ctx, data))

    run_simulation(m, [testbench], clk_hz=1e6)
    values = [int.from_bytes(check_read_response(rm[name][0], rm[name][1].size, reply),
                             "little")
              for name, reply in zip(("gain", "limit", "mode") * 2, replies)]
    assert values == [0xABCD, 0x321, 1, 0x1234, 0x7FF, 0]
    assert ports == [[0x1234, 0x7FF, 0]]


def test_rw1c_clears_only_written_ones():
    rm = make_map()
    address = rm["faults"][0]
    frames = [(encode_write(address, b"\x04"), None), read_frame(rm, "faults")]
    replies, final = run(frames, set_faults=0x0D)
    assert check_read_response(address, 1, replies[1]) == b"\x09"
    assert final["faults"] == 0x09


def test_wide_reads_are_atomic():
    # The design changes all four bytes of `position` every cycle to the same byte value; a
    # coherent snapshot returns four equal bytes.
    rm = make_map()
    dut = RegisterFile(rm)
    top = Module()
    top.submodules.regs = dut
    counter = Signal(8)
    top.d.sync += counter.eq(counter + 1)
    top.d.comb += dut.position.eq(counter.replicate(4))
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso)
    replies = []

    async def testbench(ctx):
        for _ in range(5):
            replies.append(await master.frame(ctx, encode_read(rm["position"][0], 4)))

    run_simulation(top, [testbench], clk_hz=1e6)
    for reply in replies:
        data = check_read_response(rm["position"][0], 4, reply)
        assert len(set(data)) == 1


@pytest.mark.parametrize("frame, bits, status", [
    (encode_write(6, b"\x11\x22")[:-1] + b"\x00", None, "bad_crc"),           # bad CRC
    (encode_write(6, b"\x11\x22"), 8 * 4 + 3, "aborted"),                   # CS rose early
    (encode_write(6, b"\x11\x22") + b"\x00", None, "aborted"),              # too long
    (encode_write(0x40, b"\x11"), None, "bad_address"),                     # unknown address
    (encode_write(0, b"\x11"), None, "bad_address"),                        # read-only (id)
    (bytes([0x03, 6, 1, 0x11]) + bytes([crc8(bytes([0x03, 6, 1, 0x11]))]), None, "bad_command"),
    (encode_write(6, b""), None, "bad_command"),                           # length 0
])
def test_bad_frames_change_nothing(frame, bits, status):
    rm = make_map()
    frames = [(frame, bits), (encode_read(rm["link_status"][0], 2), None)]
    replies, final = run(frames)
    assert final["gain"] == 0x1234 and final["limit"] == 0x7FF and final["mode"] == 0
    link = check_read_response(rm["link_status"][0], 2, replies[1])
    assert link[0] & (1 << LINK_STATUS_BITS[status])
    assert link[1] == 1                               # link_errors


def test_commit_changes_each_register_whole_in_time():
    # A burst from `gain`'s high byte through `limit`: each register changes in one cycle, the
    # byte not written keeps its value, and all is done `length + 6` cycles after CS rises at
    # the pin, within `commit_cycles`.
    rm = make_map()
    dut = RegisterFile(rm)
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso)
    data = bytes([0xAB, 0x21, 0x0F])
    seen = []

    async def testbench(ctx):
        await master.frame(ctx, encode_write(rm["gain"][0] + 1, data), gap=0)
        for _ in range(RegisterFile.commit_cycles + 1):
            seen.append((ctx.get(dut.gain), ctx.get(dut.limit), ctx.get(dut.committed)))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen[0] == (0x1234, 0x7FF, 0)
    assert seen[-1][:2] == (0xAB34, 0xF21)
    assert {gain for gain, _, _ in seen} == {0x1234, 0xAB34}
    assert {limit for _, limit, _ in seen} == {0x7FF, 0xF21}
    done = [k for k, (*_, committed) in enumerate(seen) if committed]
    assert done == [len(data) + 6] and seen[done[0]][:2] == (0xAB34, 0xF21)
    assert done[0] <= RegisterFile.commit_cycles


def test_bad_read_header_returns_ff_and_counts():
    rm = make_map()
    header = bytes([0x02, rm["gain"][0], 2])
    frames = [(header + bytes([crc8(header) ^ 1]) + bytes(3), None),
              (encode_read(rm["link_errors"][0], 1), None)]
    replies, _ = run(frames)
    assert replies[0][4:6] == [0xFF, 0xFF]
    assert check_read_response(rm["link_errors"][0], 1, replies[1]) == b"\x01"


@pytest.mark.parametrize("half_period", [2, 3, 5])
def test_sclk_up_to_a_quarter_of_the_clock(half_period):
    rm = make_map()
    frames = [(encode_write(rm["gain"][0], b"\x55\xaa"), None), read_frame(rm, "gain")]
    replies, final = run(frames, half_period=half_period)
    assert final["gain"] == 0xAA55
    assert check_read_response(rm["gain"][0], 2, replies[1]) == b"\x55\xaa"
    assert RegisterFile.max_sclk_fraction == 0.25


frame_strategy = st.one_of(
    st.binary(min_size=0, max_size=12),                                     # noise
    st.builds(lambda a, d: encode_write(a, d), st.integers(0, 20), st.binary(min_size=1,
                                                                             max_size=4)),
    st.builds(lambda a, n: encode_read(a, n), st.integers(0, 20), st.integers(1, 4)),
)


def step_frames(model, items):
    """Step ``model`` through the random ``(data, extra_bits, cut)`` items, each frame cut
    ``8 - extra_bits`` bits short if ``cut``; return the ``(data, bits)`` frames and the bytes
    the model sent for each, then a read of the link's registers."""
    frames, sent = [], []
    for data, extra_bits, cut in items:
        bits = 8 * len(data)
        if cut and bits:
            bits = max(0, bits - 8 + extra_bits)
        frames.append((data, bits))
        sent.append(model.step(data, bits=bits))
    frames.append((encode_read(0, 6), None))
    return frames, sent


def assert_link_registers(reply, model):
    """The link's registers in ``reply``, a read of 6 bytes at 0, are the model's."""
    link = check_read_response(0, 6, reply)
    assert link[2] == model.values["link_status"]
    assert link[3] == model.values["link_errors"]
    assert int.from_bytes(link[4:6], "little") == model.values["link_frames"]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(frame_strategy, st.integers(0, 7), st.booleans()), min_size=1,
                max_size=6))
def test_random_traffic_matches_the_model(items):
    # Random byte strings, valid frames, and frames cut short: the block's registers always
    # equal what the model says the valid frames among them requested.
    rm = make_map()
    model = RegisterFileModel(RegisterFile(rm))
    frames, _ = step_frames(model, items)
    replies, final = run(frames)
    for name in ("gain", "limit", "mode"):
        assert final[name] == model.values[name]
    assert_link_registers(replies[-1], model)


def test_markdown_and_constants():
    rm = make_map()
    table = rm.markdown()
    assert "| 0x06 | `gain` | 16 | RW | 0x1234 | axis | UQ12.4 | a gain |" in table
    assert "| 0x00 | `id` | 16 | R | 0x504f | shared |" in table
    assert rm.constants()["position"] == (rm["position"][0], 4, "r")


@pytest.mark.parametrize("build, error, message", [
    (lambda rm: rm.add(Register("gain", 8, "rw")), ValueError,
     r"^Register name 'gain' is already used$"),
    (lambda rm: rm.add(Register("x", 8, "rw"), address=6), ValueError,
     r"^Register 'x' at 0x06 overlaps 'gain' at 0x06$"),
    (lambda rm: rm.add(Register("x", 32, "rw"), address=254), ValueError,
     r"^Register 'x' at 0xfe does not fit below 0x100$"),
    (lambda rm: rm.add("x"), TypeError, r"^Register must be a Register, not 'x'$"),
    (lambda rm: Register("1x", 8, "rw"), ValueError,
     r"^Register name must be a Python identifier, not '1x'$"),
    (lambda rm: Register("x", 8, "wo"), ValueError,
     r"^Register access must be one of 'r', 'rw', 'rw1c', not 'wo'$"),
    (lambda rm: Register("x", 65, "rw"), ValueError,
     r"^Register width must be at most 64, not 65$"),
    (lambda rm: Register("x", 4, "rw", reset=16), ValueError,
     r"^Register reset value must be at most 15, not 16$"),
    (lambda rm: RegisterFile("map"), TypeError, r"^Register map must be a RegisterMap, not 'map'$"),
])
def test_validation(build, error, message):
    with pytest.raises(error, match=message):
        build(make_map())


def test_burst_limit():
    assert MAX_BURST == 64


# --- The register file's blocks ----------------------------------------------------------------

def test_the_gateware_crc_is_the_software_crc():
    # Both sides of the link's CRC come from one definition (amaranth.lib.crc's catalogue).
    data = bytes(range(0, 250, 7))
    dut = CRC(data_width=8).create()
    seen = []

    async def testbench(ctx):
        ctx.set(dut.start, 1)
        await ctx.tick()
        ctx.set(dut.start, 0)
        for value in data:
            ctx.set(dut.data, value)
            ctx.set(dut.valid, 1)
            await ctx.tick()
            seen.append(ctx.get(dut.crc))
        ctx.set(dut.valid, 0)

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen == [crc8(data[:k + 1]) for k in range(len(data))]


@settings(max_examples=20, deadline=None)
@given(st.lists(st.integers(0, 255), min_size=1, max_size=6), st.integers(0, 7))
def test_deframer_cuts_a_frame_into_bytes(data, extra_bits):
    dut = SPIDeframer()
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, Signal())
    completed, header = [], {}

    async def recorder(ctx):
        async for _, _, done, byte, count in ctx.tick().sample(dut.byte_done, dut.byte,
                                                                dut.byte_count):
            if done:
                completed.append((count, byte))

    async def testbench(ctx):
        await master.frame(ctx, bytes(data) + b"\x00", bits=8 * len(data) + extra_bits)
        header.update(bits=ctx.get(dut.bit_count), count=ctx.get(dut.byte_count),
                      command=ctx.get(dut.command), address=ctx.get(dut.address),
                      length=ctx.get(dut.length), bad=ctx.get(dut.bad_command))

    run_simulation(dut, [testbench], background=[recorder], clk_hz=1e6)
    assert completed == list(enumerate(data))
    assert header["bits"] == extra_bits and header["count"] == len(data)
    padded = data + [0, 0, 0]
    if len(data) >= 1:
        assert header["command"] == padded[0]
    if len(data) >= 3:
        assert (header["address"], header["length"]) == (padded[1], padded[2])
        assert header["bad"] == (padded[0] not in (WRITE, READ) or
                                 not 1 <= padded[2] <= MAX_BURST)


def test_address_decoder_says_what_each_address_holds():
    rm = make_map()
    dut = AddressDecoder(rm)
    got = {}

    async def testbench(ctx):
        for address in range(258):
            ctx.set(dut.fetch_address, address)
            ctx.set(dut.commit_address, address & 0xFF)
            await ctx.tick()
            commit = ctx.get(dut.commit)
            await ctx.tick()
            got[address] = (ctx.get(dut.fetch), commit)

    run_simulation(dut, [testbench], clk_hz=1e6)
    places = {address + k: (index, k, register)
              for index, (address, register) in enumerate(rm) for k in range(register.size)}
    for address, (fetch, commit) in got.items():
        if address in places:
            index, k, register = places[address]
            for decoded in (fetch, commit):
                assert (decoded.index, decoded.offset, decoded.mapped) == (index, k, 1)
                assert decoded.writable == (register.access != "r")
                assert decoded.final == (k == register.size - 1)
        else:
            assert fetch.mapped == 0 and fetch.writable == 0
            assert address > 0xFF or commit.mapped == 0


def test_write_stage_replays_each_register_whole():
    rm = make_map()
    decoder = AddressDecoder(rm)
    dut = WriteStage(decoder.layout, 2)
    m = Module()
    m.submodules.decoder, m.submodules.stage = decoder, dut
    m.d.comb += [decoder.commit_address.eq(dut.decode_address), dut.decode.eq(decoder.commit)]
    staged = [0xAB, 0x21, 0x0F]                    # gain's high byte, then limit
    loads = []

    async def testbench(ctx):
        for index, value in enumerate(staged):
            ctx.set(dut.stage_index, index)
            ctx.set(dut.stage_data, value)
            ctx.set(dut.stage_en, 1)
            await ctx.tick()
        ctx.set(dut.stage_en, 0)
        ctx.set(dut.address, rm["gain"][0] + 1)
        ctx.set(dut.length, len(staged))
        ctx.set(dut.commit, 1)
        await ctx.tick()
        ctx.set(dut.commit, 0)
        for cycle in range(len(staged) + 4):
            if ctx.get(dut.load):
                loads.append((cycle, ctx.get(dut.index), ctx.get(dut.value), ctx.get(dut.mask),
                              ctx.get(dut.committed)))
            await ctx.tick()

    run_simulation(m, [testbench], clk_hz=1e6)
    gain, limit = (list(rm).index(rm[name]) for name in ("gain", "limit"))
    assert [(index, value & (0xFF << 8 if mask == 0b10 else 0xFFFF), mask)
            for _, index, value, mask, _ in loads] == [(gain, 0xAB00, 0b10), (limit, 0x0F21, 0b11)]
    assert loads[-1][0] == len(staged) + 1          # the last load, length + 3 after commit


def test_storage_actions_and_a_set_wins_over_a_clear():
    rm = make_map()
    dut = RegisterStorage(rm, 2)
    faults = list(rm).index(rm["faults"])
    gain = list(rm).index(rm["gain"])
    seen = {}

    async def load(ctx, index, value, mask):
        ctx.set(dut.index, index)
        ctx.set(dut.value, value)
        ctx.set(dut.mask, mask)
        ctx.set(dut.load, 1)
        await ctx.tick()
        ctx.set(dut.load, 0)

    async def testbench(ctx):
        await load(ctx, gain, 0xBEEF, 0b01)             # only the low byte
        seen["gain"] = ctx.get(dut.gain)
        ctx.set(dut.faults_set, 0b101)
        await ctx.tick()
        ctx.set(dut.faults_set, 0b001)                  # set again while the host clears it
        await load(ctx, faults, 0b101, 0b01)
        ctx.set(dut.faults_set, 0)
        seen["faults"] = ctx.get(dut.faults)
        for good in (1, 0, 0):
            ctx.set(dut.frame_good, good)
            ctx.set(dut.frame_bad, 1 - good)
            await ctx.tick()
        ctx.set(dut.frame_bad, 0)
        seen["frames"], seen["errors"] = ctx.get(dut.link_frames), ctx.get(dut.link_errors)

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen == {"gain": 0x12EF, "faults": 0b001, "frames": 1, "errors": 2}


def test_flags_give_the_bits_the_description_and_the_order():
    flags = Flags(("low", "the low one"), ("high", "the high one"))
    assert flags.bits == {"low": 0, "high": 1}
    assert flags.describe() == "bit 0 the low one, 1 the high one"
    assert flags.names(0b10) == ("high",) and flags.names(0b11) == ("low", "high")
    assert flags.names(0) == ()
    assert flags.cat(high=Signal(name="h"), low=Signal(name="l")).shape().width == 2
    with pytest.raises(TypeError, match=r"^Flags must be exactly low, high, not low$"):
        flags.cat(low=1)
    with pytest.raises(ValueError, match=r"^Flag names must differ"):
        Flags(("a", "x"), ("a", "y"))
    assert LINK_STATUS_BITS == LINK_STATUS.bits == {"bad_crc": 0, "aborted": 1, "bad_address": 2,
                                                    "bad_command": 3}


def make_banked_map():
    rm = make_map()
    rm.add(Register("enable", 1, "rw", reset=1, shared=True))
    return rm


def run_banked(frames, *, axes, positions):
    """Send (data, bits) frames to a banked register file whose axes read ``positions``;
    return the replies and each axis's final writable values."""
    rm = make_banked_map()
    dut = RegisterFile(rm, axes=axes)
    master = SPIMasterPins(dut.cs_n, dut.sclk, dut.mosi, dut.miso, half_period=2)
    replies, final = [], [{} for _ in range(axes)]

    async def testbench(ctx):
        for axis, position in enumerate(positions):
            ctx.set(dut.position[axis], position)
        await ctx.tick().repeat(4)
        for data, bits in frames:
            replies.append(await master.frame(ctx, data, bits=bits))
        await ctx.tick().repeat(RegisterFile.commit_cycles)
        for axis in range(axes):
            for name in ("gain", "limit", "mode", "faults"):
                final[axis][name] = ctx.get(getattr(dut, name)[axis])
            final[axis]["enable"] = ctx.get(dut.enable)

    run_simulation(dut, [testbench], clk_hz=1e6)
    return replies, final


#: Axes of frames to a 3-axis file: its own, every one, and two it lacks.
banked_axis = st.sampled_from([0, 1, 2, ALL_AXES, 3, 9])
banked_frame = st.one_of(
    st.binary(min_size=0, max_size=10),
    st.builds(lambda a, d, x: encode_write(a, d, axis=x), st.integers(0, 20),
              st.binary(min_size=1, max_size=4), banked_axis),
    st.builds(lambda a, n, x: encode_read(a, n, axis=x, axes=3), st.integers(0, 20),
              st.integers(1, 6), banked_axis),
)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(banked_frame, st.integers(0, 7), st.booleans()), min_size=1,
                max_size=5))
def test_banked_traffic_matches_the_model(items):
    # Each axis's registers, the shared one, the link's, and every byte sent back equal what
    # the model says, for frames of one axis, of every axis, of axes the file lacks, and noise.
    axes, positions = 3, [0x11223344, 0x55667788, 0x99AABBCC]
    rm = make_banked_map()
    model = RegisterFileModel(RegisterFile(rm, axes=axes))
    for axis, position in enumerate(positions):
        model.banks[axis]["position"] = position
    frames, expected = step_frames(model, items)
    replies, final = run_banked(frames, axes=axes, positions=positions)
    for (data, bits), reply, sent in zip(frames, replies, expected):
        whole = bits // 8
        assert list(reply)[:whole] == sent[:whole], (data, bits)
    for axis in range(axes):
        for name in ("gain", "limit", "mode", "enable"):
            assert final[axis][name] == model.banks[axis][name], (axis, name)
    assert_link_registers(replies[-1], model)


def test_a_read_of_every_axis_sends_each_axis_in_turn():
    # From the middle of a register, so that every axis's bytes start a capture of their own.
    rm = make_banked_map()
    address = rm["position"][0] + 1
    positions = [0x11223344, 0x55667788]
    frames = [(encode_write(rm["gain"][0], b"\x01\x02", axis=1), None),
              (encode_write(rm["mode"][0], b"\x01", axis=ALL_AXES), None),
              (encode_read(address, 3, axis=ALL_AXES, axes=2), None),
              (encode_read(rm["gain"][0], 2, axis=0), None)]
    replies, final = run_banked(frames, axes=2, positions=positions)
    assert check_read_response(address, 3, replies[2], axis=ALL_AXES, axes=2) == \
        b"\x33\x22\x11\x77\x66\x55"
    assert check_read_response(rm["gain"][0], 2, replies[3]) == b"\x34\x12"
    assert [axis["gain"] for axis in final] == [0x1234, 0x0201]
    assert [axis["mode"] for axis in final] == [1, 1]


@pytest.mark.parametrize("build, error, message", [
    (lambda: RegisterFile(make_map(), axes=0), ValueError,
     r"^Axes must be at least 1, not 0$"),
    (lambda: RegisterFile(make_map(), axes=16), ValueError,
     r"^Axes must be at most 15, not 16$"),
    (lambda: RegisterFile(make_map(), axes=2, observe=True), ValueError,
     r"^Observe shows the frame state of a register file of one axis; this one has 2$"),
    (lambda: command_byte(0x03), ValueError,
     r"^Operation must be WRITE \(0x01\) or READ \(0x02\), not 3$"),
    (lambda: command_byte(READ, 16), ValueError,
     r"^Axis must be at most 14, not 16$"),
])
def test_banked_validation(build, error, message):
    with pytest.raises(error, match=message):
        build()
