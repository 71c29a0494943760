"""SPI register file: one register map defined in Python, from which the gateware, the host
constants and the documentation all come.

Registers follow amaranth-soc's CSR conventions: access ``"r"`` (the design drives it), ``"rw"``
(the host writes it, the design reads it) or ``"rw1c"`` (sticky flags the design sets and the
host clears by writing 1). Registers are byte-addressed and little-endian: a register of ``n``
bytes at address ``a`` holds its least significant byte at ``a``.

Link
----
The host is an SPI master in mode 0 (CPOL 0, CPHA 0, MSB first). SCLK, MOSI and CS are
oversampled in the system clock domain through two-flip-flop synchronizers, so SCLK may run up
to ``clk/4`` (:attr:`RegisterFile.max_sclk_fraction`); MISO changes 3 cycles after each SCLK
rising edge, which at ``clk/4`` leaves the master one clock of set-up before the next one, less
the pad and board delays.

Frames (all bytes MSB first; CS low for the whole frame)
---------------------------------------------------------
Write
    host → device: ``0x01, address, length, data[length], crc``. ``crc`` is the CRC-8 of every
    byte before it. The data are staged in a block RAM, and committed only if the frame had
    exactly this many bytes, a good CRC and only writable addresses. The commit replays the
    staged bytes, and each register changes whole, in one cycle; the last one has changed
    ``length + 6`` cycles after CS rises at the pin (at most
    :attr:`RegisterFile.commit_cycles`). The next frame cannot observe the registers
    earlier: its first data byte comes at least 128 cycles after its CS falls.
Read
    host → device: ``0x02, address, length, crc`` then ``length + 1`` dummy bytes, during which
    the device sends ``data[length], crc``; its ``crc`` covers the header and the data. Each
    register is captured whole when the burst sends the first of its bytes, so a multi-byte
    register always reads coherently; the registers of one burst are captured one after the
    other, 8 SCLK periods per byte apart.

``length`` is 1 to :data:`MAX_BURST`. A frame that is aborted (CS rises early or late), has a bad
CRC, a bad command or length, or touches an address that is not mapped (or not writable, for a
write) changes nothing: it increments ``link_errors`` and sets a bit in ``link_status``. A read
with a bad header returns 0xFF bytes. CRC-8 is polynomial 0x07, initial value 0, no reflection
(CRC-8/SMBUS).
"""

import dataclasses
import keyword

from amaranth.hdl import Cat, Const, Module, Mux, Signal
from amaranth.lib import cdc, data, memory, wiring
from amaranth.lib.wiring import In, Out

from ._validate import check_bool, check_int

__all__ = ["Register", "RegisterMap", "RegisterFile", "crc8", "MAX_BURST",
           "WRITE", "READ", "LINK_STATUS_BITS", "encode_write", "encode_read",
           "check_read_response"]

WRITE = 0x01
READ = 0x02
MAX_BURST = 64
ID_VALUE = 0x504F                   # "PO"

#: Bits of ``link_status``.
LINK_STATUS_BITS = {"bad_crc": 0, "aborted": 1, "bad_address": 2, "bad_command": 3}

_ACCESS = ("r", "rw", "rw1c")


def crc8(data, crc=0):
    """Return the CRC-8/SMBUS (polynomial 0x07, initial 0) of ``data`` (bytes), from ``crc``."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def encode_write(address, data):
    """Return the bytes of a write frame of ``data`` at ``address``."""
    frame = bytes([WRITE, address, len(data)]) + bytes(data)
    return frame + bytes([crc8(frame)])


def encode_read(address, length):
    """Return the bytes a host sends for a read frame: header, CRC, then dummy bytes."""
    header = bytes([READ, address, length])
    return header + bytes([crc8(header)]) + bytes(length + 1)


def check_read_response(address, length, received):
    """Return the data of a read from the bytes received during :func:`encode_read`.

    Raises
    ------
    ValueError
        If the response has the wrong length or a bad CRC.
    """
    response = bytes(received[4:])
    if len(response) != length + 1:
        raise ValueError(f"Read response must be {length + 1} bytes, not {len(response)}")
    data, crc = response[:-1], response[-1]
    if crc8(bytes([READ, address, length]) + data) != crc:
        raise ValueError("Read response has a bad CRC")
    return data


@dataclasses.dataclass(frozen=True)
class Register:
    """One register of the map.

    Members
    -------
    name : str
        Python identifier; names the gateware port and the host constant.
    width : int
        Width, in bits (1 to 64).
    access : str
        ``"r"``, ``"rw"`` or ``"rw1c"``.
    reset : int
        Value after reset (``"rw"`` and ``"rw1c"``).
    doc : str
        One line of description, for the documentation.
    unit : str
        Unit and fixed-point format of the value, for the documentation.
    strobe : bool
        For ``"rw"``: give the register file a ``<name>_written`` output that strobes when a
        frame commits a write to it (a watchdog, for example, watches it).
    signed : bool
        Whether the host reads the value as two's complement.
    """
    name: str
    width: int
    access: str
    reset: int = 0
    doc: str = ""
    unit: str = ""
    strobe: bool = False
    signed: bool = False

    def decode(self, raw):
        """Return the value of the raw register contents, as the host reads it."""
        raw &= (1 << self.width) - 1
        if self.signed and raw >> (self.width - 1):
            raw -= 1 << self.width
        return raw

    def encode(self, value):
        """Return the raw contents for ``value``.

        Raises
        ------
        ValueError
            If ``value`` does not fit the register.
        """
        low = -(1 << (self.width - 1)) if self.signed else 0
        high = (1 << (self.width - (1 if self.signed else 0))) - 1
        if not low <= value <= high:
            raise ValueError(f"Value {value} does not fit register {self.name!r} "
                             f"({low} to {high})")
        return value & ((1 << self.width) - 1)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier() or \
                keyword.iskeyword(self.name):
            raise ValueError(f"Register name must be a Python identifier, not {self.name!r}")
        check_int("Register width", self.width, minimum=1, maximum=64)
        if self.access not in _ACCESS:
            raise ValueError(f"Register access must be one of 'r', 'rw', 'rw1c', not "
                             f"{self.access!r}")
        check_int("Register reset value", self.reset, minimum=0, maximum=(1 << self.width) - 1)

    @property
    def size(self):
        """Size, in bytes."""
        return (self.width + 7) // 8


class RegisterMap:
    """Places registers at byte addresses and describes the result.

    The link's own registers come first: ``id`` (0x00, reads 0x504F), ``link_status``,
    ``link_errors`` and ``link_frames``.
    """
    def __init__(self):
        self._entries = []
        self._names = set()
        self._next = 0
        self.add(Register("id", 16, "r", reset=ID_VALUE, doc="Identifies pocore: 0x504F ('PO')"))
        self.add(Register("link_status", 8, "rw1c",
                          doc="Link errors seen: bit 0 bad CRC, 1 aborted frame, 2 bad address, "
                              "3 bad command or length"))
        self.add(Register("link_errors", 8, "r", doc="Rejected frames, saturating at 255"))
        self.add(Register("link_frames", 16, "r", doc="Accepted frames, wrapping"))

    def add(self, register, *, address=None):
        """Place ``register`` at ``address`` (default: the next free byte); return the address.

        Raises
        ------
        TypeError
            If ``register`` is not a :class:`Register`.
        ValueError
            If the name is taken, or the register overlaps another or leaves the 256-byte space.
        """
        if not isinstance(register, Register):
            raise TypeError(f"Register must be a Register, not {register!r}")
        if register.name in self._names:
            raise ValueError(f"Register name {register.name!r} is already used")
        if address is None:
            address = self._next
        check_int("Register address", address, minimum=0, maximum=255)
        if address + register.size > 256:
            raise ValueError(f"Register {register.name!r} at 0x{address:02x} does not fit below "
                             f"0x100")
        for other_address, other in self._entries:
            if address < other_address + other.size and other_address < address + register.size:
                raise ValueError(f"Register {register.name!r} at 0x{address:02x} overlaps "
                                 f"{other.name!r} at 0x{other_address:02x}")
        self._entries.append((address, register))
        self._names.add(register.name)
        self._next = max(self._next, address + register.size)
        return address

    def __iter__(self):
        return iter(sorted(self._entries, key=lambda entry: entry[0]))

    def __getitem__(self, name):
        for address, register in self._entries:
            if register.name == name:
                return address, register
        raise KeyError(name)

    def constants(self):
        """Return ``{name: (address, size, access)}`` for the host driver."""
        return {register.name: (address, register.size, register.access)
                for address, register in self}

    def markdown(self):
        """Return the map as a Markdown table."""
        lines = ["| address | name | bits | access | reset | unit / format | description |",
                 "|---|---|---|---|---|---|---|"]
        for address, register in self:
            lines.append(f"| 0x{address:02x} | `{register.name}` | {register.width} | "
                         f"{register.access.upper()} | 0x{register.reset:x} | {register.unit} | "
                         f"{register.doc} |")
        return "\n".join(lines)


def _crc_bit(crc, bit):
    feedback = crc[7] ^ bit
    return Cat(feedback, crc[0] ^ feedback, crc[1] ^ feedback, crc[2:7])


def _crc_byte(m, crc, byte, name):
    """Return a signal with the CRC after ``byte``; each bit step is a signal of its own, so the
    expression does not grow with the number of references to the previous step."""
    for k in range(7, -1, -1):
        step = Signal(8, name=f"{name}_{k}")
        m.d.comb += step.eq(_crc_bit(crc, byte[k]))
        crc = step
    return crc


class FrameObservation(data.StructLayout):
    """A :class:`RegisterFile`'s frame state and commit path, as ``observe=True`` shows them.

    Members
    -------
    mosi, rise, start, end : unsigned(1)
        The synchronized data line, and the strobes of an SCLK rising edge in a frame, of CS
        falling and of CS rising.
    bit_count, byte_count, shift_in, crc, command, length : unsigned
        The frame so far: bits of the byte under way, bytes completed (saturating), the last
        eight bits, the CRC of every bit, the first and third bytes.
    crc_ok, bad_command, complete, frame_ended, commit : unsigned(1)
        The judgement's inputs and the commit strobe.
    replaying, read_valid, staged_valid, load : unsigned(1)
        The replay and its two register stages, and the strobe that loads a register.
    replay_index, replay_length : unsigned
        The staged byte being replayed, and the bytes to replay.
    """
    def __init__(self):
        super().__init__({
            "mosi": 1, "rise": 1, "start": 1, "end": 1,
            "bit_count": range(8), "byte_count": range(MAX_BURST + 8), "shift_in": 8, "crc": 8,
            "command": 8, "length": 8,
            "crc_ok": 1, "bad_command": 1, "complete": 1, "frame_ended": 1,
            "commit": 1, "replaying": 1, "read_valid": 1, "staged_valid": 1, "load": 1,
            "replay_index": range(MAX_BURST), "replay_length": range(MAX_BURST + 1),
        })


class RegisterFile(wiring.Component):
    """The SPI slave and registers of a :class:`RegisterMap`.

    Parameters
    ----------
    register_map : RegisterMap
        The map. For each register ``r`` the component has ports named after it: an ``"r"``
        register is ``In(r.width)``; an ``"rw"`` register is ``Out(r.width)``; an ``"rw1c"``
        register is ``Out(r.width)`` with an ``In(r.width)`` ``<name>_set`` whose ones set flags
        (a set wins over a clear in the same cycle). The link's own registers are internal.
    observe : bool
        Add the ``observation`` output (see below). Default ``False``.

    Members
    -------
    cs_n : In(1)
        Chip select from the host, active low; asynchronous.
    sclk : In(1)
        SPI clock from the host; asynchronous.
    mosi : In(1)
        Data from the host; asynchronous.
    miso : Out(1)
        Data to the host.
    committed : Out(1)
        Strobe in the cycle in which the last register of a write frame changes, at most
        :attr:`commit_cycles` cycles after CS rises.

    Registers with ``strobe`` set also have ``<name>_written : Out(1)``, which strobes in the
    cycle in which a frame's write to them takes effect.

    With ``observe=True``, ``observation : Out(FrameObservation)`` shows the frame state and the
    commit path, for formal specs (:mod:`pocore.tools.formal`).

    Raises
    ------
    TypeError
        If ``register_map`` is not a :class:`RegisterMap`, or ``observe`` not a bool.
    """
    max_sclk_fraction = 0.25
    #: Cycles after CS rises at the pin by which a write of ``MAX_BURST`` bytes has committed:
    #: the synchronizer, the judgement, the replay and its three register stages.
    commit_cycles = MAX_BURST + 6

    def __init__(self, register_map, *, observe=False):
        if not isinstance(register_map, RegisterMap):
            raise TypeError(f"Register map must be a RegisterMap, not {register_map!r}")
        self._map = register_map
        self._observe = check_bool("Observe", observe)
        members = {"cs_n": In(1, init=1), "sclk": In(1), "mosi": In(1), "miso": Out(1),
                   "committed": Out(1)}
        if observe:
            members["observation"] = Out(FrameObservation())
        for _, register in register_map:
            if register.name in ("id", "link_status", "link_errors", "link_frames"):
                continue
            if register.access == "r":
                members[register.name] = In(register.width)
            else:
                members[register.name] = Out(register.width, init=register.reset)
            if register.access == "rw1c":
                members[f"{register.name}_set"] = In(register.width)
            if register.strobe and register.access == "rw":
                members[f"{register.name}_written"] = Out(1)
        super().__init__(members)

    @property
    def register_map(self):
        """The register map."""
        return self._map

    def elaborate(self, platform):
        m = Module()

        def synced(name, port, init=0):
            out = Signal(name=f"{name}_sync", init=init)
            m.submodules[f"{name}_sync"] = cdc.FFSynchronizer(port, out, stages=2, init=init)
            return out

        cs_n = synced("cs_n", self.cs_n, init=1)
        sclk = synced("sclk", self.sclk)
        mosi = synced("mosi", self.mosi)
        sclk_prev = Signal()
        cs_prev = Signal(init=1)
        m.d.sync += [sclk_prev.eq(sclk), cs_prev.eq(cs_n)]
        rise = sclk & ~sclk_prev & ~cs_n
        start = ~cs_n & cs_prev
        end = cs_n & ~cs_prev

        # The link's own registers, then the design's.
        status = Signal(8)
        errors = Signal(8)
        frames = Signal(16)
        values = {"id": Const(ID_VALUE, 16), "link_status": status, "link_errors": errors,
                  "link_frames": frames}
        for _, register in self._map:
            values.setdefault(register.name, getattr(self, register.name, None))

        writable = {address + k for address, register in self._map if register.access != "r"
                    for k in range(register.size)}

        bit_count = Signal(range(8))
        byte_count = Signal(range(MAX_BURST + 8))
        shift_in = Signal(8)
        crc = Signal(8)
        command = Signal(8)
        address = Signal(8)
        length = Signal(8)
        header_crc = Signal(8)
        bad_address = Signal()
        bad_command = Signal()
        header_ok = Signal()
        crc_ok = Signal()
        shift_out = Signal(8)
        tx_crc = Signal(8)
        # The CRC of a sent byte is taken in the next cycle, off the path that loads the byte; it
        # is needed only for the last byte of the frame.
        crc_pending = Signal()
        crc_input = Signal(8)
        crc_from_header = Signal()
        m.d.comb += self.miso.eq(shift_out[7])

        # A write's data bytes, by their index in the frame, until the frame is judged.
        m.submodules.staging = staging = memory.Memory(shape=8, depth=MAX_BURST, init=[])
        stage_port = staging.write_port()
        replay_port = staging.read_port(domain="sync")

        byte = Cat(mosi, shift_in[:7])              # the byte this rising edge completes
        new_crc = _crc_bit(crc, mosi)
        data_index = Signal(8)
        m.d.comb += data_index.eq(byte_count - 3)
        next_read = Signal(9)
        m.d.comb += next_read.eq(address + byte_count - 3)

        # The byte to send next is fetched ahead: `next_read` holds for the whole byte before it
        # is sent (at least 32 cycles at the fastest SCLK), so the fetch is three register stages:
        # the register and byte that the address selects (two), then the register's value.
        # A register is captured whole for the first of its bytes that a burst sends, and its
        # other bytes come from the same capture.
        # Which register and byte each address holds, and whether it is writable, come from a
        # ROM (a block RAM) read two cycles ahead; a write's data byte goes to `next_read` as
        # well. The commit reads the same ROM through a port of its own.
        registers = [register for _, register in self._map]
        widest = max(register.size for register in registers)
        decode_layout = data.StructLayout({
            "index": range(len(registers)), "offset": range(widest), "mapped": 1,
            "writable": 1, "final": 1,
        })
        decode_init = [{}] * 256
        for index, (address_, register) in enumerate(self._map):
            for k in range(register.size):
                a = address_ + k
                decode_init[a] = {"index": index, "offset": k, "mapped": 1,
                                  "writable": a in writable, "final": k == register.size - 1}
        m.submodules.decode = decode = memory.Memory(shape=decode_layout, depth=256,
                                                     init=decode_init)
        decode_port = decode.read_port(domain="sync")
        # The ROM's output is registered once more, off the block RAM's slow clock-to-output.
        decoded = Signal(decode_layout)
        beyond_rom = Signal()
        beyond = Signal()                       # the address is past 0xFF: nothing is there
        m.d.comb += decode_port.addr.eq(next_read[:8])
        m.d.sync += [decoded.eq(decode_port.data), beyond_rom.eq(next_read[8]),
                     beyond.eq(beyond_rom)]
        fetch_index = decoded.index
        fetch_offset = decoded.offset
        fetch_mapped = decoded.mapped & ~beyond
        fetch_value = Signal(8 * widest)
        # Frozen from the send of a register's first byte until the next byte to send is the
        # first of another register: its later bytes all come from that one capture.
        frozen = Signal()
        just_sent = Signal(2)                   # the decode still shows the byte just sent
        sending = Signal()                      # a byte is loaded for sending this cycle
        with m.If(~frozen & ~sending):
            with m.Switch(fetch_index):
                for index, register in enumerate(registers):
                    with m.Case(index):
                        m.d.sync += fetch_value.eq(values[register.name])
        m.d.sync += just_sent.eq(just_sent >> 1)
        with m.If((fetch_offset == 0) & ~just_sent.any()):
            m.d.sync += frozen.eq(0)
        next_byte = Mux(fetch_mapped, fetch_value.word_select(fetch_offset, 8), 0xFF)

        # Whether the byte that completes next is one of a read's data bytes (or its header's
        # CRC, which presents data byte 0): registered, for it gates the fetch. The count and the
        # header change only as a byte completes, at least 32 cycles before the next one does.
        read_slot = Signal()
        m.d.sync += read_slot.eq((command == READ) & (byte_count >= 3) &
                                 ((byte_count == 3) | (byte_count < 3 + length)))

        with m.If(crc_pending):
            m.d.sync += [
                tx_crc.eq(_crc_byte(m, Mux(crc_from_header, header_crc, tx_crc), crc_input, "crc")),
                crc_pending.eq(0),
            ]

        with m.If(start):
            m.d.sync += [bit_count.eq(0), byte_count.eq(0), crc.eq(0), bad_address.eq(0),
                         bad_command.eq(0), header_ok.eq(0), crc_ok.eq(0), shift_out.eq(0),
                         frozen.eq(0)]
        with m.Elif(rise):
            m.d.sync += [shift_in.eq(byte), crc.eq(new_crc), bit_count.eq(bit_count + 1),
                         shift_out.eq(shift_out << 1)]
            with m.If(bit_count == 7):
                with m.If(byte_count != MAX_BURST + 7):
                    m.d.sync += byte_count.eq(byte_count + 1)
                with m.If(byte_count == 0):
                    m.d.sync += command.eq(byte)
                with m.If(byte_count == 1):
                    m.d.sync += address.eq(byte)
                with m.If(byte_count == 2):
                    length_ok = (byte >= 1) & (byte <= MAX_BURST)
                    m.d.sync += [
                        length.eq(byte),
                        header_crc.eq(new_crc),
                        bad_command.eq(((command != WRITE) & (command != READ)) | ~length_ok),
                    ]
                with m.If((command == WRITE) & (byte_count >= 3)):
                    with m.If(data_index < length):
                        with m.If(decoded.writable & ~beyond):
                            m.d.comb += [stage_port.addr.eq(data_index), stage_port.data.eq(byte),
                                         stage_port.en.eq(1)]
                        with m.Else():
                            m.d.sync += bad_address.eq(1)
                    with m.If(data_index == length):
                        m.d.sync += crc_ok.eq(new_crc == 0)
                with m.If(command == READ):
                    # Byte 3 (the header's CRC) presents data byte 0, byte 3 + j byte j.
                    ok = Mux(byte_count == 3, (new_crc == 0) & ~bad_command, header_ok)
                    sent = Mux(ok, next_byte, 0xFF)
                    with m.If(read_slot):
                        m.d.sync += [header_ok.eq(ok), shift_out.eq(sent),
                                     crc_pending.eq(1), crc_input.eq(sent),
                                     crc_from_header.eq(byte_count == 3)]
                        m.d.sync += [frozen.eq(1), just_sent.eq(0b11)]
                        m.d.comb += sending.eq(1)
                        with m.If(~fetch_mapped):
                            m.d.sync += bad_address.eq(1)
                    with m.Elif(byte_count == 3 + length):
                        m.d.sync += shift_out.eq(tx_crc)

        # End of frame: commit a good write, or count the error. The frame is judged in the
        # cycle after CS rises, from comparisons registered in the cycle it rises: nothing
        # changes the frame's state meanwhile, and the comparisons are off the judgement's path.
        is_write = command == WRITE
        is_read = command == READ
        complete = Signal()
        frame_ended = Signal()
        m.d.sync += [
            complete.eq((bit_count == 0) & (byte_count >= 3) &
                        Mux(is_write, byte_count == length + 4, byte_count == length + 5)),
            frame_ended.eq(end & ((bit_count != 0) | (byte_count != 0))),
        ]
        good_write = is_write & ~bad_command & complete & crc_ok & ~bad_address
        good_read = is_read & ~bad_command & complete & header_ok & ~bad_address
        commit = frame_ended & good_write
        link_set = Signal(8)
        with m.If(frame_ended):
            with m.If(good_write | good_read):
                m.d.sync += frames.eq(frames + 1)
            with m.Else():
                m.d.sync += errors.eq(Mux(errors == 255, 255, errors + 1))
                m.d.comb += link_set.eq(Cat(
                    complete & ~bad_command & Mux(is_write, ~crc_ok, ~header_ok),
                    ~complete,
                    bad_address,
                    bad_command))

        # The commit replays the staged bytes, with the decode of each one's address; the bytes of
        # one register are gathered by offset and loaded together at its last byte, or at the
        # burst's last. The frame's address and length are copied, for the next frame may start
        # before the replay ends.
        replaying = Signal()
        replay_index = Signal(range(MAX_BURST))
        replay_address = Signal(8)
        replay_length = Signal(range(MAX_BURST + 1))
        commit_port = decode.read_port(domain="sync")
        m.d.comb += [replay_port.addr.eq(replay_index),
                     commit_port.addr.eq(replay_address + replay_index)]
        replay_last = replay_index == replay_length - 1
        with m.If(commit):
            m.d.sync += [replaying.eq(1), replay_index.eq(0), replay_address.eq(address),
                         replay_length.eq(length)]
        with m.Elif(replaying):
            m.d.sync += replay_index.eq(replay_index + 1)
            with m.If(replay_last):
                m.d.sync += replaying.eq(0)
        # Two register stages after the read, as on the fetch path: the block RAM's output is
        # slow.
        read_valid, read_last = Signal(), Signal()
        m.d.sync += [read_valid.eq(replaying), read_last.eq(replay_last)]
        staged_valid, staged_last = Signal(), Signal()
        staged_byte = Signal(8)
        staged_decode = Signal(decode_layout)
        m.d.sync += [staged_valid.eq(read_valid), staged_last.eq(read_last),
                     staged_byte.eq(replay_port.data), staged_decode.eq(commit_port.data)]
        widest_writable = max((register.size for _, register in self._map
                               if register.access != "r"), default=1)
        gathered = Signal(8 * widest_writable)
        gathered_mask = Signal(widest_writable)
        load = staged_valid & (staged_decode.final | staged_last)
        value_bytes = Signal(8 * widest_writable)
        value_mask = Signal(widest_writable)
        for k in range(widest_writable):
            here = staged_decode.offset == k
            m.d.comb += [
                value_bytes[8 * k:8 * k + 8].eq(Mux(here, staged_byte, gathered[8 * k:8 * k + 8])),
                value_mask[k].eq(here | gathered_mask[k]),
            ]
        with m.If(load):
            m.d.sync += gathered_mask.eq(0)
        with m.Elif(staged_valid):
            m.d.sync += [gathered.eq(value_bytes), gathered_mask.eq(value_mask)]
        m.d.sync += self.committed.eq(load & staged_last)

        # Registers change only here: a committed write, and (rw1c) the design's sets, which win
        # over the host's clears in the same cycle.
        setters = {"link_status": link_set}
        for _, register in self._map:
            if register.access == "rw1c" and register.name != "link_status":
                setters[register.name] = getattr(self, f"{register.name}_set")
        for index, (address, register) in enumerate(self._map):
            if register.access == "r":
                continue
            port = values[register.name]
            loaded = load & (staged_decode.index == index)
            if register.access == "rw":
                # Byte by byte, so that each byte is a plain enabled load.
                for k in range(register.size):
                    with m.If(loaded & value_mask[k]):
                        m.d.sync += port[8 * k:8 * k + 8].eq(value_bytes[8 * k:8 * k + 8])
                if register.strobe:
                    strobe = getattr(self, f"{register.name}_written")
                    m.d.sync += strobe.eq(loaded)
            else:
                mask = Cat(value_mask[k].replicate(8) for k in range(register.size))
                cleared = Mux(loaded, value_bytes[:register.width] & mask[:register.width], 0)
                m.d.sync += port.eq((port & ~cleared) | setters[register.name])
        if self._observe:
            seen = self.observation
            m.d.comb += [
                seen.mosi.eq(mosi), seen.rise.eq(rise), seen.start.eq(start), seen.end.eq(end),
                seen.bit_count.eq(bit_count), seen.byte_count.eq(byte_count),
                seen.shift_in.eq(shift_in), seen.crc.eq(crc),
                seen.command.eq(command), seen.length.eq(length), seen.crc_ok.eq(crc_ok),
                seen.bad_command.eq(bad_command), seen.complete.eq(complete),
                seen.frame_ended.eq(frame_ended), seen.commit.eq(commit),
                seen.replaying.eq(replaying), seen.read_valid.eq(read_valid),
                seen.staged_valid.eq(staged_valid), seen.load.eq(load),
                seen.replay_index.eq(replay_index), seen.replay_length.eq(replay_length),
            ]
        return m
