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
The command byte's low four bits are the operation (:data:`WRITE` or :data:`READ`), its high four
bits the axis of a banked register file (``RegisterFile(axes=N)``): 0 to ``N - 1``, or
:data:`ALL_AXES` (0xF) for every axis of a core of more than one. A core of one axis takes axis
0 only, so its commands are the bytes 0x01 and 0x02. Registers marked ``shared`` (the link's,
for example) are one register in every bank.

Write
    host → device: ``0x01, address, length, data[length], crc``. With :data:`ALL_AXES`, the
    data go to every axis's registers at once. ``crc`` is the CRC-8 of every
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
    other, 8 SCLK periods per byte apart. With :data:`ALL_AXES`, the device sends the
    ``length`` bytes of axis 0, then those of axis 1, and so on (``N * length`` data bytes),
    then the CRC, and the host sends ``N * length + 1`` dummy bytes.

``length`` is 1 to :data:`MAX_BURST`. A frame that is aborted (CS rises early or late), has a bad
CRC, a bad command or length, or touches an address that is not mapped (or not writable, for a
write) changes nothing: it increments ``link_errors`` and sets a bit in ``link_status``. A read
with a bad header returns 0xFF bytes. CRC-8 is polynomial 0x07, initial value 0, no reflection
(CRC-8/SMBUS). docs/protocol.md states all of it for a host written without pocore.

Blocks
------
:class:`RegisterFile` is composed of small blocks, each tested on its own: the
:class:`SPIDeframer` (synchronizers and bytes), the :data:`CRC` of :mod:`amaranth.lib.crc` (both
the gateware's and :func:`crc8`), the :class:`AddressDecoder` (a ROM of what each address
holds), the :class:`WriteStage` (staging and replay) and the :class:`RegisterStorage` (the
registers and their actions).
"""

import dataclasses
import keyword
import numbers

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal
from amaranth.lib import cdc, crc, data, memory, wiring
from amaranth.lib.wiring import In, Out

from ._validate import check_bool, check_int

__all__ = ["Register", "RegisterMap", "RegisterFile", "SPIDeframer", "AddressDecoder",
           "WriteStage", "RegisterStorage", "FrameObservation", "CRC", "crc8", "MAX_BURST",
           "WRITE", "READ", "Flags", "LINK_STATUS", "LINK_STATUS_BITS", "encode_write",
           "encode_read", "check_read_response", "ALL_AXES", "MAX_AXES", "command_byte"]

WRITE = 0x01
READ = 0x02
#: The axis field of the command byte that addresses every axis of a banked register file.
ALL_AXES = 0xF
#: The most axes a banked register file has: the axis field is four bits, and 0xF is
#: :data:`ALL_AXES`.
MAX_AXES = 15
MAX_BURST = 64
ID_VALUE = 0x504F                   # "PO"



class Flags:
    """The bits of a flags register, written once: their numbers, the register's description
    and the order in which the gateware assembles them all come from here.

    Parameters
    ----------
    *flags : (str, str)
        ``(name, description)`` of each bit, bit 0 first.
    """
    def __init__(self, *flags):
        self._names = tuple(name for name, _ in flags)
        self._descriptions = tuple(description for _, description in flags)
        if len(set(self._names)) != len(self._names):
            raise ValueError(f"Flag names must differ, not {self._names}")

    @property
    def bits(self):
        """``{name: bit number}``."""
        return {name: bit for bit, name in enumerate(self._names)}

    def names(self, value):
        """Return the names of the flags set in ``value`` (an int), in bit order."""
        return tuple(name for bit, name in enumerate(self._names) if value >> bit & 1)

    def describe(self):
        """Return the bits in words, for the register's description: ``"bit 0 …, 1 …"``."""
        return "bit " + ", ".join(f"{bit} {description}"
                                  for bit, description in enumerate(self._descriptions))

    def cat(self, **values):
        """Return the flags' values assembled in bit order, one keyword argument per flag.

        Raises
        ------
        TypeError
            If a flag is missing or unknown.
        """
        if set(values) != set(self._names):
            raise TypeError(f"Flags must be exactly {', '.join(self._names)}, not "
                            f"{', '.join(values)}")
        return Cat(*(values[name] for name in self._names))


#: The bits of ``link_status``.
LINK_STATUS = Flags(("bad_crc", "bad CRC"), ("aborted", "aborted frame"),
                    ("bad_address", "bad address"), ("bad_command", "bad command or length"))
LINK_STATUS_BITS = LINK_STATUS.bits

_ACCESS = ("r", "rw", "rw1c")


#: The link's CRC: CRC-8/SMBUS (polynomial 0x07, initial value 0, no reflection, no final XOR),
#: from :mod:`amaranth.lib.crc`, which gives both the gateware and the software computation
#: (:func:`crc8`, through a table of the library's single-byte CRCs).
CRC = crc.catalog.CRC8_SMBUS


def _byte_table(algorithm):
    """Return the CRC of each single byte, by :mod:`amaranth.lib.crc`'s own computation, where
    that table computes ``algorithm`` a byte at a time: an 8-bit CRC from 0, with no reflection
    and no final XOR (``crc = table[crc ^ byte]``); else ``None``."""
    simple = (algorithm.crc_width == 8 and algorithm.initial_crc == 0
              and not algorithm.reflect_input and not algorithm.reflect_output
              and algorithm.xor_output == 0)
    if not simple:
        return None
    processor = algorithm(data_width=8)
    return bytes(processor.compute(bytes([value])) for value in range(256))


# The host computes a CRC for every frame; the library's bit-serial computation was a tenth of
# the closed loop's host Python (cProfile).
_CRC_TABLE = _byte_table(CRC)


def crc8(data):
    """Return the :data:`CRC` of ``data`` (bytes)."""
    if _CRC_TABLE is None:
        return CRC(data_width=8).compute(data)
    crc = 0
    for byte in data:
        crc = _CRC_TABLE[crc ^ byte]
    return crc


def command_byte(operation, axis=0):
    """Return the command byte of ``operation`` (:data:`WRITE` or :data:`READ`) for ``axis``
    (0 to ``MAX_AXES - 1``, or :data:`ALL_AXES`).

    Raises
    ------
    ValueError
        If the operation or the axis is not one of those.
    """
    if operation not in (WRITE, READ):
        raise ValueError(f"Operation must be WRITE (0x01) or READ (0x02), not {operation!r}")
    if axis != ALL_AXES:
        check_int("Axis", axis, minimum=0, maximum=MAX_AXES - 1)
    return operation | axis << 4


def _data_bytes(length, axis, axes):
    """The data bytes a read frame of ``length`` bytes for ``axis`` returns from a core of
    ``axes`` axes."""
    check_int("Axes", axes, minimum=1, maximum=MAX_AXES)
    return length * axes if axis == ALL_AXES else length


def encode_write(address, data, *, axis=0):
    """Return the bytes of a write frame of ``data`` at ``address`` of ``axis``."""
    frame = bytes([command_byte(WRITE, axis), address, len(data)]) + bytes(data)
    return frame + bytes([crc8(frame)])


def encode_read(address, length, *, axis=0, axes=1):
    """Return the bytes a host sends for a read frame of ``axis`` from a core of ``axes``
    axes: header, CRC, then dummy bytes (``axes * length + 1`` of them for
    :data:`ALL_AXES`)."""
    header = bytes([command_byte(READ, axis), address, length])
    return header + bytes([crc8(header)]) + bytes(_data_bytes(length, axis, axes) + 1)


def check_read_response(address, length, received, *, axis=0, axes=1):
    """Return the data of a read from the bytes received during :func:`encode_read` (for
    :data:`ALL_AXES`, every axis's ``length`` bytes one after the other).

    Raises
    ------
    ValueError
        If the response has the wrong length or a bad CRC.
    """
    expected = _data_bytes(length, axis, axes) + 1
    response = bytes(received[4:])
    if len(response) != expected:
        raise ValueError(f"Read response must be {expected} bytes, not {len(response)}")
    data, crc = response[:-1], response[-1]
    if crc8(bytes([command_byte(READ, axis), address, length]) + data) != crc:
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
    shared : bool
        In a banked register file (``RegisterFile(axes=N)``), one register for every axis
        rather than one per axis.
    """
    name: str
    width: int
    access: str
    reset: int = 0
    doc: str = ""
    unit: str = ""
    strobe: bool = False
    signed: bool = False
    shared: bool = False

    def decode(self, raw):
        """Return the value of the raw register contents, as the host reads it."""
        raw &= (1 << self.width) - 1
        if self.signed and raw >> (self.width - 1):
            raw -= 1 << self.width
        return raw

    @property
    def limits(self):
        """The smallest and the largest value the register holds, as the host reads it."""
        if self.signed:
            return -(1 << (self.width - 1)), (1 << (self.width - 1)) - 1
        return 0, (1 << self.width) - 1

    def encode(self, value):
        """Return the raw contents for ``value``.

        Raises
        ------
        TypeError
            If ``value`` is not an integer (``bool`` is refused as well).
        ValueError
            If ``value`` does not fit the register.
        """
        if not isinstance(value, numbers.Integral) or isinstance(value, bool):
            raise TypeError(f"Value of register {self.name!r} must be an integer, not {value!r}")
        value = int(value)
        low, high = self.limits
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
        # ``{name: (address, register)}`` in the order added: the host's driver looks
        # registers up by name in every access.
        self._by_name = {}
        self._next = 0
        self.add(Register("id", 16, "r", reset=ID_VALUE, doc="Identifies pocore: 0x504F ('PO')",
                          shared=True))
        self.add(Register("link_status", 8, "rw1c",
                          doc=f"Link errors seen: {LINK_STATUS.describe()}", shared=True))
        self.add(Register("link_errors", 8, "r", doc="Rejected frames, saturating at 255",
                          shared=True))
        self.add(Register("link_frames", 16, "r", doc="Accepted frames, wrapping", shared=True))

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
        if register.name in self._by_name:
            raise ValueError(f"Register name {register.name!r} is already used")
        if address is None:
            address = self._next
        check_int("Register address", address, minimum=0, maximum=255)
        if address + register.size > 256:
            raise ValueError(f"Register {register.name!r} at 0x{address:02x} does not fit below "
                             f"0x100")
        for other_address, other in self._by_name.values():
            if address < other_address + other.size and other_address < address + register.size:
                raise ValueError(f"Register {register.name!r} at 0x{address:02x} overlaps "
                                 f"{other.name!r} at 0x{other_address:02x}")
        self._by_name[register.name] = (address, register)
        self._next = max(self._next, address + register.size)
        return address

    def __iter__(self):
        return iter(sorted(self._by_name.values(), key=lambda entry: entry[0]))

    def __getitem__(self, name):
        entry = self._by_name.get(name)
        if entry is None:
            raise KeyError(f"No register named {name!r} in the map (`pocore regs` lists them)")
        return entry

    def constants(self):
        """Return ``{name: (address, size, access)}`` for the host driver."""
        return {register.name: (address, register.size, register.access)
                for address, register in self}

    def markdown(self):
        """Return the map as a Markdown table."""
        lines = ["| address | name | bits | access | reset | bank | unit / format | "
                 "description |",
                 "|---|---|---|---|---|---|---|---|"]
        for address, register in self:
            bank = "shared" if register.shared else "axis"
            lines.append(f"| 0x{address:02x} | `{register.name}` | {register.width} | "
                         f"{register.access.upper()} | 0x{register.reset:x} | {bank} | "
                         f"{register.unit} | {register.doc} |")
        return "\n".join(lines)


#: The link's own registers, which the register file holds itself.
_LINK_REGISTERS = ("id", "link_status", "link_errors", "link_frames")


def _register_members(register_map, *, readable=True, axes=1, holds=None):
    """Return the ports of the map's registers, the link's own excepted, as
    :class:`RegisterFile` shows them: an ``In`` for each ``"r"`` register (if ``readable``), an
    ``Out`` for each other one, a ``<name>_set`` input for each ``"rw1c"`` one and a
    ``<name>_written`` output for each ``"rw"`` one with ``strobe``. With ``axes`` above 1, the
    ports of the registers that are not ``shared`` are arrays of one per axis. ``holds``, if
    given, is the set of names to include."""
    members = {}
    for _, register in register_map:
        if register.name in _LINK_REGISTERS or (holds is not None and register.name not in holds):
            continue

        def banked(member, register=register):
            return member if axes == 1 or register.shared else member.array(axes)
        if register.access == "r":
            if readable:
                members[register.name] = banked(In(register.width))
            continue
        members[register.name] = banked(Out(register.width, init=register.reset))
        if register.access == "rw1c":
            members[f"{register.name}_set"] = banked(In(register.width))
        if register.strobe and register.access == "rw":
            members[f"{register.name}_written"] = banked(Out(1))
    return members


class FrameObservation(data.StructLayout):
    """A :class:`RegisterFile`'s frame state and commit path, as ``observe=True`` shows them.

    Members
    -------
    mosi, rise, start, end : unsigned(1)
        The synchronized data line, and the strobes of an SCLK rising edge in a frame, of CS
        falling and of CS rising.
    bit_count, byte_count, shift_in, crc, command, length : unsigned
        The frame so far: bits of the byte under way, bytes completed (saturating), the last
        eight bits, the :data:`CRC` of the bytes completed, the first and third bytes.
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


class SPIDeframer(wiring.Component):
    """The link's front end: the host's pins synchronized, and each frame cut into bytes.

    The pins pass two-flip-flop synchronizers; edges are found between the synchronized value
    and its register, so every strobe comes three cycles after its edge at the pin. A frame's
    bits count only while CS is low, and CS falling wins over an SCLK edge in the same cycle.

    Parameters
    ----------
    axes : int
        The axes of the register file: 1 (default) takes the commands 0x01 and 0x02 only; more
        take an axis below ``axes``, or :data:`ALL_AXES`, in the command's high four bits.

    Members
    -------
    cs_n, sclk, mosi : In(1)
        The host's chip select (active low), clock and data; asynchronous.
    data : Out(1)
        The synchronized data line.
    rise, start, end : Out(1)
        Strobes: SCLK rising while CS is low (a bit), CS falling and CS rising.
    bit_count : Out(range(8))
        Bits of the byte under way.
    byte_count : Out(range(axes * MAX_BURST + 8))
        Bytes completed in the frame, saturating at ``axes * MAX_BURST + 7``.
    shift_in : Out(8)
        The last eight bits, the latest lowest.
    byte : Out(8)
        The byte that this cycle's bit would complete: ``shift_in``'s low seven bits and
        ``data``. It is a byte of the frame in the cycles that ``byte_done`` strobes.
    byte_done : Out(1)
        Strobe: this cycle's bit completes ``byte``, the frame's byte number ``byte_count``.
    command, address, length : Out(8)
        The frame's first three bytes, from the cycle after each completes.
    is_write, is_read : Out(1)
        From the cycle after the first byte: the command is a write, or a read, of an axis the
        register file has.
    axis : Out(4)
        From the cycle after the first byte: the command's axis field (0 in a core of one axis).
    all_axes : Out(1)
        The axis field is :data:`ALL_AXES` (never in a core of one axis).
    span : Out(range(axes * 255 + 1))
        From the cycle after the third byte: the data bytes of the frame, ``length``, or
        ``axes * length`` for a read of every axis (whatever the length, even a bad one).
    bad_command : Out(1)
        From the cycle after the third byte: the command is neither a write nor a read of an
        axis the register file has, or ``length`` is not 1 to :data:`MAX_BURST`. Cleared when
        CS falls.

    Raises
    ------
    TypeError, ValueError
        If ``axes`` is not an ``int`` from 1 to :data:`MAX_AXES`.
    """
    def __init__(self, *, axes=1):
        self._axes = check_int("Axes", axes, minimum=1, maximum=MAX_AXES)
        super().__init__({
            "cs_n": In(1, init=1), "sclk": In(1), "mosi": In(1), "data": Out(1),
            "rise": Out(1), "start": Out(1), "end": Out(1), "bit_count": Out(range(8)),
            "byte_count": Out(range(axes * MAX_BURST + 8)), "shift_in": Out(8),
            "byte": Out(8), "byte_done": Out(1),
            "command": Out(8), "address": Out(8), "length": Out(8),
            "is_write": Out(1), "is_read": Out(1), "axis": Out(4), "all_axes": Out(1),
            "span": Out(range(axes * 255 + 1)), "bad_command": Out(1),
        })

    @property
    def axes(self):
        """The axes of the register file."""
        return self._axes

    def elaborate(self, platform):
        m = Module()
        axes = self._axes

        def synced(name, port, init=0):
            out = Signal(name=f"{name}_sync", init=init)
            m.submodules[f"{name}_sync"] = cdc.FFSynchronizer(port, out, stages=2, init=init)
            return out

        cs_n = synced("cs_n", self.cs_n, init=1)
        sclk = synced("sclk", self.sclk)
        m.d.comb += self.data.eq(synced("mosi", self.mosi))
        sclk_prev = Signal()
        cs_prev = Signal(init=1)
        m.d.sync += [sclk_prev.eq(sclk), cs_prev.eq(cs_n)]
        m.d.comb += [
            self.rise.eq(sclk & ~sclk_prev & ~cs_n),
            self.start.eq(~cs_n & cs_prev),
            self.end.eq(cs_n & ~cs_prev),
            self.byte.eq(Cat(self.data, self.shift_in[:7])),
            self.byte_done.eq(self.rise & ~self.start & (self.bit_count == 7)),
        ]
        if axes == 1:
            m.d.comb += [self.is_write.eq(self.command == WRITE),
                         self.is_read.eq(self.command == READ)]
        else:
            # A command of an axis the file lacks is a bad command in every respect.
            axis, operation = self.command[4:], self.command[:4]
            m.d.comb += [self.axis.eq(axis), self.all_axes.eq(axis == ALL_AXES)]
            known_axis = (axis < axes) | self.all_axes
            m.d.comb += [self.is_write.eq(known_axis & (operation == WRITE)),
                         self.is_read.eq(known_axis & (operation == READ))]

        with m.If(self.start):
            m.d.sync += [self.bit_count.eq(0), self.byte_count.eq(0), self.bad_command.eq(0)]
        with m.Elif(self.rise):
            m.d.sync += [self.shift_in.eq(self.byte), self.bit_count.eq(self.bit_count + 1)]
        with m.If(self.byte_done):
            with m.If(self.byte_count != axes * MAX_BURST + 7):
                m.d.sync += self.byte_count.eq(self.byte_count + 1)
            with m.Switch(self.byte_count):
                with m.Case(0):
                    m.d.sync += self.command.eq(self.byte)
                with m.Case(1):
                    m.d.sync += self.address.eq(self.byte)
                with m.Case(2):
                    length_ok = (self.byte >= 1) & (self.byte <= MAX_BURST)
                    known = self.is_write | self.is_read
                    m.d.sync += [self.length.eq(self.byte),
                                 self.bad_command.eq(~known | ~length_ok)]
                    if axes > 1:
                        m.d.sync += self.span.eq(Mux(self.all_axes & self.is_read,
                                                     self.byte * axes, self.byte))
        if axes == 1:
            # One axis's frames carry `length` data bytes, whatever their command.
            m.d.comb += self.span.eq(self.length)
        return m


def _decode_layout(register_map):
    registers = [register for _, register in register_map]
    return data.StructLayout({
        "index": range(len(registers)), "offset": range(max(r.size for r in registers)),
        "mapped": 1, "writable": 1, "final": 1,
    })


class AddressDecoder(wiring.Component):
    """Which register, and which of its bytes, each address holds: a ROM in block RAM with a
    port for the read path and one for the commit.

    Parameters
    ----------
    register_map : RegisterMap

    Members
    -------
    fetch_address : In(9)
        The address the read path needs next; one past 0xFF and beyond, nothing is there.
    fetch : Out(layout)
        Its decode, two cycles later (the ROM, then a register off the block RAM's slow
        clock-to-output): ``index`` (the register's place in the map), ``offset`` (the byte
        within it), ``mapped``, ``writable`` and ``final`` (its last byte).
    commit_address : In(8)
        The address the commit needs next.
    commit : Out(layout)
        Its decode, one cycle later.
    """
    def __init__(self, register_map):
        self._map = register_map
        self.layout = _decode_layout(register_map)
        super().__init__({"fetch_address": In(9), "fetch": Out(self.layout),
                          "commit_address": In(8), "commit": Out(self.layout)})

    def elaborate(self, platform):
        m = Module()
        table = [{}] * 256
        for index, (address, register) in enumerate(self._map):
            for k in range(register.size):
                table[address + k] = {"index": index, "offset": k, "mapped": 1,
                                      "writable": register.access != "r",
                                      "final": k == register.size - 1}
        m.submodules.rom = rom = memory.Memory(shape=self.layout, depth=256, init=table)
        fetch_port = rom.read_port(domain="sync")
        commit_port = rom.read_port(domain="sync")
        decoded = Signal(self.layout)
        beyond_rom = Signal()
        beyond = Signal()
        m.d.comb += [fetch_port.addr.eq(self.fetch_address[:8]),
                     commit_port.addr.eq(self.commit_address),
                     self.commit.eq(commit_port.data)]
        m.d.sync += [decoded.eq(fetch_port.data), beyond_rom.eq(self.fetch_address[8]),
                     beyond.eq(beyond_rom)]
        m.d.comb += [
            self.fetch.eq(decoded),
            self.fetch.mapped.eq(decoded.mapped & ~beyond),
            self.fetch.writable.eq(decoded.writable & ~beyond),
        ]
        return m


class WriteStage(wiring.Component):
    """A write's data bytes, staged in block RAM until the frame is judged, then replayed.

    The replay reads the staged bytes one a cycle, with the decode of each one's address, and
    gathers the bytes of one register by offset: it loads them together at the register's last
    byte, or at the burst's last. The frame's address and length are copied at the commit, for
    the next frame may start before the replay ends.

    Parameters
    ----------
    decode_layout : Layout
        :class:`AddressDecoder`'s ``layout``.
    value_bytes : int
        Bytes of the widest writable register.

    Members
    -------
    stage_en, stage_index, stage_data : In
        Write ``stage_data`` as the frame's data byte number ``stage_index``.
    commit : In(1)
        Strobe: replay the ``length`` staged bytes into the registers at ``address`` on.
    address : In(8)
    length : In(range(MAX_BURST + 1))
    decode_address : Out(8)
        To :class:`AddressDecoder`'s ``commit_address``.
    decode : In(decode_layout)
        From :class:`AddressDecoder`'s ``commit``.
    load : Out(1)
        Strobe: load the register ``index`` with the bytes of ``value`` whose ``mask`` bits
        are set.
    index : Out(range of the map)
    value : Out(8 * value_bytes)
    mask : Out(value_bytes)
    committed : Out(1)
        Strobe in the cycle in which the burst's last register changes.
    replaying, read_valid, staged_valid : Out(1)
        The replay and its two register stages, for observation.
    replay_index : Out(range(MAX_BURST))
    replay_length : Out(range(MAX_BURST + 1))

    Latency
    -------
    The last register changes ``length + 3`` cycles after ``commit``.
    """
    def __init__(self, decode_layout, value_bytes):
        self._decode_layout = decode_layout
        self._value_bytes = value_bytes
        super().__init__({
            "stage_en": In(1), "stage_index": In(range(MAX_BURST)), "stage_data": In(8),
            "commit": In(1), "address": In(8), "length": In(range(MAX_BURST + 1)),
            "decode_address": Out(8), "decode": In(decode_layout),
            "load": Out(1), "index": Out(decode_layout.members["index"]),
            "value": Out(8 * value_bytes), "mask": Out(value_bytes), "committed": Out(1),
            "replaying": Out(1), "read_valid": Out(1), "staged_valid": Out(1),
            "replay_index": Out(range(MAX_BURST)), "replay_length": Out(range(MAX_BURST + 1)),
        })

    def elaborate(self, platform):
        m = Module()
        m.submodules.staging = staging = memory.Memory(shape=8, depth=MAX_BURST, init=[])
        stage_port = staging.write_port()
        replay_port = staging.read_port(domain="sync")
        m.d.comb += [stage_port.addr.eq(self.stage_index), stage_port.data.eq(self.stage_data),
                     stage_port.en.eq(self.stage_en)]

        replay_index, replay_length = self.replay_index, self.replay_length
        replay_address = Signal(8)
        m.d.comb += [replay_port.addr.eq(replay_index),
                     self.decode_address.eq(replay_address + replay_index)]
        replay_last = replay_index == replay_length - 1
        with m.If(self.commit):
            m.d.sync += [self.replaying.eq(1), replay_index.eq(0),
                         replay_address.eq(self.address), replay_length.eq(self.length)]
        with m.Elif(self.replaying):
            m.d.sync += replay_index.eq(replay_index + 1)
            with m.If(replay_last):
                m.d.sync += self.replaying.eq(0)
        # Two register stages after the read, as on the fetch path: the block RAM's output is
        # slow.
        read_last = Signal()
        m.d.sync += [self.read_valid.eq(self.replaying), read_last.eq(replay_last)]
        staged_last = Signal()
        staged_byte = Signal(8)
        staged_decode = Signal(self._decode_layout)
        m.d.sync += [self.staged_valid.eq(self.read_valid), staged_last.eq(read_last),
                     staged_byte.eq(replay_port.data), staged_decode.eq(self.decode)]
        gathered = Signal(8 * self._value_bytes)
        gathered_mask = Signal(self._value_bytes)
        m.d.comb += [
            self.load.eq(self.staged_valid & (staged_decode.final | staged_last)),
            self.index.eq(staged_decode.index),
        ]
        for k in range(self._value_bytes):
            here = staged_decode.offset == k
            m.d.comb += [
                self.value[8 * k:8 * k + 8].eq(Mux(here, staged_byte,
                                                   gathered[8 * k:8 * k + 8])),
                self.mask[k].eq(here | gathered_mask[k]),
            ]
        with m.If(self.load):
            m.d.sync += gathered_mask.eq(0)
        with m.Elif(self.staged_valid):
            m.d.sync += [gathered.eq(self.value), gathered_mask.eq(self.mask)]
        m.d.sync += self.committed.eq(self.load & staged_last)
        return m


class RegisterStorage(wiring.Component):
    """The registers of a map that the host writes, with their actions, and the link's
    counters.

    Registers change only here: an ``"rw"`` register takes the bytes a commit loads into it;
    an ``"rw1c"`` register clears the bits loaded as 1 and sets those of its ``<name>_set``
    input, a set winning over a clear in the same cycle.

    Parameters
    ----------
    register_map : RegisterMap
    value_bytes : int
        Bytes of :class:`WriteStage`'s ``value``.
    holds : set of str, optional
        The names of the registers this storage holds (default: all of them), as a banked
        register file has one storage per axis and one for the shared registers. The link's
        counters are in the storage that holds ``link_status``.

    Members
    -------
    load, index, value, mask : In
        From :class:`WriteStage`; ``index`` is the register's place in the whole map.
    frame_good, frame_bad : In(1)
        Strobes: a frame was accepted (``link_frames`` counts it, wrapping), or rejected
        (``link_errors`` counts it, saturating at 255).
    link_set : In(8)
        Bits to set in ``link_status``.
    link_status, link_errors, link_frames : Out
        The link's registers.

    Every ``"rw"`` and ``"rw1c"`` register that it holds, other than the link's, has an ``Out``
    of its name, every ``"rw1c"`` one a ``<name>_set`` input, and every ``"rw"`` one with
    ``strobe`` a ``<name>_written`` output, as :class:`RegisterFile` has.
    """
    def __init__(self, register_map, value_bytes, *, holds=None):
        self._map = register_map
        self._holds = None if holds is None else frozenset(holds)
        self._link = holds is None or "link_status" in holds
        layout = _decode_layout(register_map)
        members = {"load": In(1), "index": In(layout.members["index"]),
                   "value": In(8 * value_bytes), "mask": In(value_bytes),
                   **_register_members(register_map, readable=False, holds=self._holds)}
        if self._link:
            members.update({"frame_good": In(1), "frame_bad": In(1), "link_set": In(8),
                            "link_status": Out(8), "link_errors": Out(8),
                            "link_frames": Out(16)})
        super().__init__(members)

    def elaborate(self, platform):
        m = Module()
        if self._link:
            with m.If(self.frame_good):
                m.d.sync += self.link_frames.eq(self.link_frames + 1)
            with m.If(self.frame_bad):
                m.d.sync += self.link_errors.eq(Mux(self.link_errors == 255, 255,
                                                    self.link_errors + 1))
        for index, (_, register) in enumerate(self._map):
            if register.access == "r" or (self._holds is not None and
                                          register.name not in self._holds):
                continue
            port = getattr(self, register.name)
            loaded = self.load & (self.index == index)
            if register.access == "rw":
                # Byte by byte, so that each byte is a plain enabled load.
                for k in range(register.size):
                    with m.If(loaded & self.mask[k]):
                        m.d.sync += port[8 * k:8 * k + 8].eq(self.value[8 * k:8 * k + 8])
                if register.strobe:
                    m.d.sync += getattr(self, f"{register.name}_written").eq(loaded)
            else:
                setter = self.link_set if register.name == "link_status" else \
                    getattr(self, f"{register.name}_set")
                mask = Cat(self.mask[k].replicate(8) for k in range(register.size))
                cleared = Mux(loaded, self.value[:register.width] & mask[:register.width], 0)
                m.d.sync += port.eq((port & ~cleared) | setter)
        return m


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

    def __init__(self, register_map, *, axes=1, observe=False):
        if not isinstance(register_map, RegisterMap):
            raise TypeError(f"Register map must be a RegisterMap, not {register_map!r}")
        self._map = register_map
        self._axes = check_int("Axes", axes, minimum=1, maximum=MAX_AXES)
        self._observe = check_bool("Observe", observe)
        if observe and axes > 1:
            raise ValueError("Observe shows the frame state of a register file of one axis; "
                             f"this one has {axes}")
        members = {"cs_n": In(1, init=1), "sclk": In(1), "mosi": In(1), "miso": Out(1),
                   "committed": Out(1)}
        if observe:
            members["observation"] = Out(FrameObservation())
        members.update(_register_members(register_map, axes=axes))
        super().__init__(members)

    @property
    def register_map(self):
        """The register map."""
        return self._map

    @property
    def axes(self):
        """The banks of registers, one per axis."""
        return self._axes

    def elaborate(self, platform):
        m = Module()
        axes = self._axes
        m.submodules.deframer = frame = SPIDeframer(axes=axes)
        m.d.comb += [frame.cs_n.eq(self.cs_n), frame.sclk.eq(self.sclk),
                     frame.mosi.eq(self.mosi)]
        m.submodules.decoder = decoder = AddressDecoder(self._map)
        widest_writable = max((register.size for _, register in self._map
                               if register.access != "r"), default=1)
        m.submodules.write_stage = stage = WriteStage(decoder.layout, widest_writable)
        m.d.comb += [decoder.commit_address.eq(stage.decode_address),
                     stage.decode.eq(decoder.commit),
                     self.committed.eq(stage.committed)]
        # One storage in a core of one axis; in a banked one, one for the shared registers and
        # one per axis, which loads the commits of its axis and of every axis.
        shared = None if axes == 1 else \
            {register.name for _, register in self._map if register.shared}
        m.submodules.storage = storage = RegisterStorage(self._map, widest_writable,
                                                         holds=shared)
        banks = [(storage, None)]
        if axes > 1:
            # The next frame may start before the replay ends: the axis is copied at the commit.
            commit_axis, commit_all = Signal(4), Signal()
            with m.If(stage.commit):
                m.d.sync += [commit_axis.eq(frame.axis), commit_all.eq(frame.all_axes)]
            others = {register.name for _, register in self._map} - shared
            for axis in range(axes):
                bank = RegisterStorage(self._map, widest_writable, holds=others)
                m.submodules[f"storage_{axis}"] = bank
                m.d.comb += bank.load.eq(stage.load & (commit_all | (commit_axis == axis)))
                banks.append((bank, axis))
        m.d.comb += storage.load.eq(stage.load)
        for bank, axis in banks:
            m.d.comb += [bank.index.eq(stage.index), bank.value.eq(stage.value),
                         bank.mask.eq(stage.mask)]
            for name, member in bank.signature.members.items():
                if name not in self.signature.members:
                    continue
                port = getattr(self, name)
                if axis is not None:
                    port = port[axis]
                if member.flow == Out:
                    m.d.comb += port.eq(getattr(bank, name))
                else:
                    m.d.comb += getattr(bank, name).eq(port)

        # The CRC of the bytes received: a byte ends a good frame when it is the CRC of the
        # bytes before it.
        m.submodules.rx_crc = rx_crc = CRC(data_width=8).create()
        m.d.comb += [rx_crc.start.eq(frame.start), rx_crc.valid.eq(frame.byte_done),
                     rx_crc.data.eq(frame.byte)]
        state = _FrameState()
        crc_matches = rx_crc.crc == frame.byte
        data_index = Signal(max(8, len(frame.byte_count)))
        m.d.comb += data_index.eq(frame.byte_count - 3)
        # The axis whose registers the read path fetches, with the address.
        fetch_axis = Signal(4)
        if axes == 1:
            m.d.comb += decoder.fetch_address.eq(frame.address + frame.byte_count - 3)
        else:
            # A read of every axis sends each axis's `length` bytes in turn: the offset within
            # them and the axis follow the data byte to present next.
            offset = Signal(range(MAX_BURST + 1))
            burst_axis = Signal(4)
            with m.If(frame.start):
                m.d.sync += [offset.eq(0), burst_axis.eq(0)]
            with m.Elif(frame.byte_done & (frame.byte_count >= 3)):
                with m.If(offset + 1 >= frame.length):
                    m.d.sync += [offset.eq(0), burst_axis.eq(burst_axis + 1)]
                with m.Else():
                    m.d.sync += offset.eq(offset + 1)
            m.d.comb += [decoder.fetch_address.eq(frame.address + offset),
                         fetch_axis.eq(Mux(frame.all_axes, burst_axis, frame.axis))]
        with m.If(frame.start):
            m.d.sync += [state.bad_address.eq(0), state.header_ok.eq(0), state.crc_ok.eq(0)]

        # A write's data bytes are staged, if every one is writable (the decoder has the
        # address of the byte that completes next); the byte after them is the CRC.
        with m.If(frame.byte_done & frame.is_write & (frame.byte_count >= 3)):
            with m.If(data_index < frame.length):
                with m.If(decoder.fetch.writable):
                    m.d.comb += [stage.stage_index.eq(data_index),
                                 stage.stage_data.eq(frame.byte), stage.stage_en.eq(1)]
                with m.Else():
                    m.d.sync += state.bad_address.eq(1)
            with m.If(data_index == frame.length):
                m.d.sync += state.crc_ok.eq(crc_matches)
        self._read_path(m, frame, decoder, storage, state, crc_matches, fetch_axis)
        commit = self._judge(m, frame, stage, storage, state)
        if self._observe:
            seen = self.observation
            m.d.comb += [
                seen.mosi.eq(frame.data), seen.rise.eq(frame.rise), seen.start.eq(frame.start),
                seen.end.eq(frame.end), seen.bit_count.eq(frame.bit_count),
                seen.byte_count.eq(frame.byte_count), seen.shift_in.eq(frame.shift_in),
                seen.crc.eq(rx_crc.crc), seen.command.eq(frame.command),
                seen.length.eq(frame.length), seen.crc_ok.eq(state.crc_ok),
                seen.bad_command.eq(frame.bad_command), seen.complete.eq(state.complete),
                seen.frame_ended.eq(state.frame_ended), seen.commit.eq(commit),
                seen.replaying.eq(stage.replaying), seen.read_valid.eq(stage.read_valid),
                seen.staged_valid.eq(stage.staged_valid), seen.load.eq(stage.load),
                seen.replay_index.eq(stage.replay_index),
                seen.replay_length.eq(stage.replay_length),
            ]
        return m

    def _read_path(self, m, frame, decoder, storage, state, crc_matches, fetch_axis):
        """Send a read's data and their CRC on MISO."""
        byte_count, span = frame.byte_count, frame.span
        # The decode comes two cycles after its address: so does the axis it is fetched for.
        decoded_axis = Signal(4)
        axis_stage = Signal(4)
        m.d.sync += [axis_stage.eq(fetch_axis), decoded_axis.eq(axis_stage)]
        values = {"id": Const(ID_VALUE, 16), "link_status": storage.link_status,
                  "link_errors": storage.link_errors, "link_frames": storage.link_frames}
        for _, register in self._map:
            if register.name not in values:
                values[register.name] = getattr(self, register.name)
        registers = [register for _, register in self._map]

        # The CRC of the bytes sent: the header's, then the data's. A sent byte's is taken in
        # the next cycle, off the path that loads the byte.
        m.submodules.tx_crc = tx_crc = CRC(data_width=8).create()
        shift_out = Signal(8)
        crc_pending = Signal()
        crc_input = Signal(8)
        m.d.comb += [
            self.miso.eq(shift_out[7]),
            tx_crc.start.eq(frame.start),
            tx_crc.valid.eq((frame.byte_done & (byte_count < 3)) | crc_pending),
            tx_crc.data.eq(Mux(crc_pending, crc_input, frame.byte)),
        ]
        m.d.sync += crc_pending.eq(0)

        # The byte to send next is fetched ahead: the address of the byte that completes next
        # holds for the whole byte before it is sent (at least 32 cycles at the fastest SCLK), so
        # the fetch is three register stages: the register and byte that the address selects
        # (two, in the decoder), then the register's value (with several axes, five: each
        # bank's copy of the decode and its pick come between). A register is captured whole for
        # the first of its bytes that a burst sends, and its other bytes come from that capture.
        fetched = decoder.fetch
        fetch_value = Signal(8 * max(register.size for register in registers))
        # Frozen from the send of a register's first byte until the next byte to send is the
        # first of another register: its later bytes all come from that one capture.
        frozen = Signal()
        just_sent = Signal(2)                   # the decode still shows the byte just sent
        sending = Signal()                      # a byte is loaded for sending this cycle
        if self._axes == 1:
            with m.If(~frozen & ~sending):
                m.d.sync += fetch_value.eq(self._select(m, fetched.index, registers, values))
        else:
            # Each bank's register is picked and registered beside it, then the axis's: the
            # banks are spread over the device with their axes, and the fetch has a byte's time
            # to settle. Picking the register first registers one value a bank, where picking
            # the axis first registered every register (regs_2_axes of `pocore bench size`:
            # 1,736 LUT4s and 875 flip-flops, from 1,950 and 1,390).
            # The shared registers are picked once, beside the banks: each bank's pick has only
            # its own registers, and reads 0 at a shared one's place, as the shared pick does at
            # a banked one's, so the two picks are ORed.
            banked = {register.name for register in registers if not register.shared}
            picked = []
            for axis in range(self._axes):
                bank_values = {name: values[name][axis] for name in banked}
                # Each bank takes the decode into a register of its own, a cycle more, while
                # the fetch is for its axis: the decode's route to every bank was the 8-axis
                # ULX3S build's critical path (87.3 MHz, 9.3 ns of its 11.5 in routing). The
                # enable is the bank's own, so synthesis keeps one copy a bank.
                index = Signal.like(fetched.index, name=f"fetch_index_{axis}")
                with m.If(decoded_axis == axis):
                    m.d.sync += index.eq(fetched.index)
                pick = Signal.like(fetch_value, name=f"picked_{axis}")
                m.d.sync += pick.eq(self._select(m, index, registers, bank_values))
                picked.append(pick)
            shared_pick = Signal.like(fetch_value, name="picked_shared")
            shared_values = {name: value for name, value in values.items() if name not in banked}
            m.d.sync += shared_pick.eq(self._select(m, fetched.index, registers, shared_values))
            with m.If(~frozen & ~sending):
                m.d.sync += fetch_value.eq(Array(picked)[decoded_axis] | shared_pick)
        m.d.sync += just_sent.eq(just_sent >> 1)
        first_byte = fetched.offset == 0
        if self._axes > 1:
            # A read of every axis starts each axis's bytes with a capture of its own, even in
            # the middle of a register.
            sent_axis = Signal(4)
            with m.If(sending):
                m.d.sync += sent_axis.eq(decoded_axis)
            first_byte |= decoded_axis != sent_axis
        with m.If(first_byte & ~just_sent.any()):
            m.d.sync += frozen.eq(0)
        next_byte = Mux(fetched.mapped, fetch_value.word_select(fetched.offset, 8), 0xFF)

        # Whether the byte that completes next is one of a read's data bytes (or its header's
        # CRC, which presents data byte 0): registered, for it gates the fetch. The count and the
        # header change only as a byte completes, at least 32 cycles before the next one does.
        read_slot = Signal()
        m.d.sync += read_slot.eq(frame.is_read & (byte_count >= 3) &
                                 ((byte_count == 3) | (byte_count < 3 + span)))

        with m.If(frame.start):
            m.d.sync += [shift_out.eq(0), frozen.eq(0)]
        with m.Elif(frame.rise):
            m.d.sync += shift_out.eq(shift_out << 1)
        with m.If(frame.byte_done & frame.is_read):
            # Byte 3 (the header's CRC) presents data byte 0, byte 3 + j byte j.
            ok = Mux(byte_count == 3, crc_matches & ~frame.bad_command, state.header_ok)
            sent = Mux(ok, next_byte, 0xFF)
            with m.If(read_slot):
                m.d.sync += [state.header_ok.eq(ok), shift_out.eq(sent), crc_pending.eq(1),
                             crc_input.eq(sent), frozen.eq(1), just_sent.eq(0b11)]
                m.d.comb += sending.eq(1)
                with m.If(~fetched.mapped):
                    m.d.sync += state.bad_address.eq(1)
            with m.Elif(byte_count == 3 + span):
                m.d.sync += shift_out.eq(tx_crc.crc)

    @staticmethod
    def _select(m, index, registers, values):
        """Return the value of the register whose place in the map is ``index``, of
        ``values`` (by name), or 0 if ``values`` does not have that register."""
        widest = max(len(value) for value in values.values())
        selected = Signal(widest)
        with m.Switch(index):
            for place, register in enumerate(registers):
                if register.name in values:
                    with m.Case(place):
                        m.d.comb += selected.eq(values[register.name])
        return selected

    def _judge(self, m, frame, stage, storage, state):
        """Judge each frame as CS rises: commit a good write, count the frame; return the commit
        strobe."""
        # The frame is judged in the cycle after CS rises, from comparisons registered in the
        # cycle it rises: nothing changes the frame's state meanwhile, and the comparisons are
        # off the judgement's path.
        bit_count, byte_count, length = frame.bit_count, frame.byte_count, frame.length
        span = frame.span
        is_write, is_read = frame.is_write, frame.is_read
        m.d.sync += [
            state.complete.eq((bit_count == 0) & (byte_count >= 3) &
                              Mux(is_write, byte_count == length + 4, byte_count == span + 5)),
            state.frame_ended.eq(frame.end & ((bit_count != 0) | (byte_count != 0))),
        ]
        bad_command, complete = frame.bad_command, state.complete
        good_write = is_write & ~bad_command & complete & state.crc_ok & ~state.bad_address
        good_read = is_read & ~bad_command & complete & state.header_ok & ~state.bad_address
        good = good_write | good_read
        commit = state.frame_ended & good_write
        m.d.comb += [
            stage.commit.eq(commit), stage.address.eq(frame.address), stage.length.eq(length),
            storage.frame_good.eq(state.frame_ended & good),
            storage.frame_bad.eq(state.frame_ended & ~good),
        ]
        with m.If(state.frame_ended & ~good):
            m.d.comb += storage.link_set.eq(LINK_STATUS.cat(
                bad_crc=complete & ~bad_command & Mux(is_write, ~state.crc_ok, ~state.header_ok),
                aborted=~complete,
                bad_address=state.bad_address,
                bad_command=bad_command))
        return commit


class _FrameState:
    """The judgement's inputs, which the write path, the read path and the judgement share."""
    def __init__(self):
        self.bad_address = Signal()
        self.header_ok = Signal()
        self.crc_ok = Signal()
        self.complete = Signal()
        self.frame_ended = Signal()
