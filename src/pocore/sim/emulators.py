"""Gateware emulators of the parts around the core, for fast co-simulation.

A co-simulation is fast only when the simulator runs many cycles between exchanges with Python.
These blocks put the fast-moving parts of the plant and of the host link into the design:

:class:`ADCEmulator`
    An AD7476A's serial interface, presenting the code it is given.
:class:`EncoderEmulator`
    A quadrature encoder that moves its position to a target, starting a given number of cycles
    after the target changes.
:class:`SPIMasterEmulator`
    The host's SPI master: clocks a frame of bytes out of a wide input and collects the bytes
    received.
:class:`BridgeMonitor`
    Counts the cycles each bridge switch is on, so that Python integrates the winding over the
    mean voltage of each period.

They are test equipment: they take no pins and are never built for a board. They run in the
Amaranth simulator; ``contact_plant.cc`` (:class:`pocore.sim.compiled_plant.CompiledEmulators`)
has them again in C++ for CXXRTL, where a gateware emulator costs its evaluation in every cycle.
"""

from amaranth.hdl import Cat, Module, Mux, Signal, signed
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from .._hdl import next_state
from .._validate import check_int

__all__ = ["ADCEmulator", "EncoderEmulator", "SPIMasterEmulator", "BridgeMonitor",
           "ENCODER_SPACING", "SPI_HALF_PERIOD", "SPI_GAP"]

#: :class:`EncoderEmulator`'s default cycles between counts.
ENCODER_SPACING = 8
#: :class:`SPIMasterEmulator`'s default SCLK half period and CS-high gap after a frame, in
#: cycles (the timing of :class:`pocore.sim.testbench.SPIMasterPins`).
SPI_HALF_PERIOD, SPI_GAP = 2, 4


class ADCEmulator(wiring.Component):
    """An AD7476A's serial interface: CS falling samples ``code``, and SDO then shows four
    leading zeros and the code, MSB first, one bit after each SCLK falling edge.

    SDO follows CS and SCLK in the same cycle, as :class:`pocore.sim.AD7476APins` (the
    testbench model, which also checks the timing) does.

    Members
    -------
    code : In(12)
        The conversion result, an ADC code.
    cs, sclk : In(1)
        The design's chip select (active low) and serial clock.
    sdo : Out(1)
        Serial data to the design.
    """
    def __init__(self):
        super().__init__({"code": In(12), "cs": In(1), "sclk": In(1), "sdo": Out(1)})

    def elaborate(self, platform):
        m = Module()
        previous_cs = Signal(init=1)
        previous_sclk = Signal(init=1)
        m.d.sync += [previous_cs.eq(self.cs), previous_sclk.eq(self.sclk)]
        shift = Signal(16)
        following = next_state(m, shift)
        with m.If(previous_cs & ~self.cs):
            m.d.comb += following.eq(self.code)
        with m.Elif(~self.cs & previous_sclk & ~self.sclk):
            m.d.comb += following.eq(shift << 1)
        with m.Elif(~previous_cs & self.cs):
            m.d.comb += following.eq(0)
        m.d.comb += self.sdo.eq(following[15])
        return m


class EncoderEmulator(wiring.Component):
    """A quadrature encoder driven to a target position, A leading B for increasing counts.

    When ``target`` changes while the position is at rest, the first count moves ``delay``
    cycles later; counts follow one every ``spacing`` cycles until the position reaches the
    target. A target that changes while the position is still moving is followed on.

    Parameters
    ----------
    spacing : int
        Cycles between counts when several are pending; more than the decoder's glitch filter.
        Default :data:`ENCODER_SPACING` (8).

    Members
    -------
    target : In(signed(32))
        Position to move to, in counts.
    delay : In(8)
        Cycles from a change of ``target`` to the first count.
    a, b : Out(1)
        Encoder channels.
    position : Out(signed(32))
        Position now, in counts.

    Raises
    ------
    TypeError, ValueError
        If ``spacing`` is not an integer from 1 to 255.
    """
    def __init__(self, *, spacing=ENCODER_SPACING):
        self._spacing = check_int("Spacing", spacing, minimum=1, maximum=255)
        super().__init__({"target": In(signed(32)), "delay": In(8), "a": Out(1), "b": Out(1),
                          "position": Out(signed(32))})

    def elaborate(self, platform):
        m = Module()
        previous_target = Signal(signed(32))
        wait = Signal(8)
        m.d.sync += previous_target.eq(self.target)
        at_rest = self.position == previous_target
        with m.If((self.target != previous_target) & at_rest):
            m.d.sync += wait.eq(self.delay)
        with m.Elif(wait != 0):
            m.d.sync += wait.eq(wait - 1)
        with m.Elif(self.position != self.target):
            m.d.sync += [
                self.position.eq(Mux(self.target > self.position, self.position + 1,
                                     self.position - 1)),
                wait.eq(self._spacing - 1),
            ]
        # Gray code: positions 0, 1, 2, 3 are (a, b) = (0, 0), (1, 0), (1, 1), (0, 1).
        m.d.comb += [self.a.eq(self.position[1] ^ self.position[0]),
                     self.b.eq(self.position[1])]
        return m


class SPIMasterEmulator(wiring.Component):
    """The host's mode-0 SPI master: one frame, CS low throughout, per request.

    When ``request`` differs from ``served``, the first ``bits`` bits of ``tx`` are clocked out
    (from ``tx``'s top bit down: the first byte in the top bits, MSB first), SCLK at
    ``clk / (2 * half_period)``; MISO is sampled before each rising edge. ``tx`` is read bit by
    bit as the frame goes out, so it must hold still until ``served`` takes the request. A
    ``bits`` that is not a multiple of 8 cuts the frame inside a byte, as a CS glitch would.
    After the frame CS stays high for ``gap`` cycles, then ``served`` takes the value of
    ``request``, and the bits received are in ``rx``'s low ``bits`` bits, the first one highest.
    A frame takes ``half_period * (2 * bits + 2) + gap + 1`` cycles from the request to
    ``served``.

    Parameters
    ----------
    max_bytes : int
        Longest frame, in bytes.
    half_period, gap : int
        SCLK half period and the CS-high gap after a frame, in cycles. Defaults
        :data:`SPI_HALF_PERIOD` and :data:`SPI_GAP` (2 and 4).

    Members
    -------
    tx : In(8 * max_bytes)
        The frame, first byte in the top bits.
    bits : In(range(8 * max_bytes + 1))
        Bits in the frame.
    request : In(8)
        Change to start a frame.
    served : Out(8)
        ``request`` of the last frame done.
    rx : Out(8 * max_bytes)
        Bytes received.
    cs_n, sclk, mosi : Out(1)
        SPI pins to the design (``cs_n`` resets high).
    miso : In(1)
        SPI data from the design.

    Raises
    ------
    TypeError, ValueError
        For a parameter that is not a positive integer.
    """
    def __init__(self, *, max_bytes, half_period=SPI_HALF_PERIOD, gap=SPI_GAP):
        self._max_bytes = check_int("Largest frame", max_bytes, minimum=1)
        self._half_period = check_int("Half period", half_period, minimum=1)
        self._gap = check_int("Gap", gap, minimum=1)
        width = 8 * max_bytes
        super().__init__({
            "tx": In(width), "bits": In(range(width + 1)), "request": In(8),
            "served": Out(8), "rx": Out(width),
            "cs_n": Out(1, init=1), "sclk": Out(1), "mosi": Out(1), "miso": In(1),
        })

    @property
    def max_bytes(self):
        """Longest frame, in bytes."""
        return self._max_bytes

    def pack_frame(self, data):
        """Return the value of ``tx`` that sends the bytes ``data``.

        Raises
        ------
        ValueError
            If ``data`` is longer than :attr:`max_bytes`.
        """
        if len(data) > self._max_bytes:
            raise ValueError(f"Frame of {len(data)} bytes is longer than the harness's "
                             f"{self._max_bytes}")
        return int.from_bytes(bytes(data) + bytes(self._max_bytes - len(data)), "big")

    def received(self, rx, length):
        """Return the ``length`` bytes received in a frame of whole bytes, from ``rx``."""
        return (rx & ((1 << (8 * length)) - 1)).to_bytes(length, "big")

    def frame_cycles(self, bits):
        """Return the cycles from a request of ``bits`` bits to ``served``."""
        return self._half_period * (2 * bits + 2) + self._gap + 1

    def elaborate(self, platform):
        m = Module()
        half = self._half_period
        # The bit of `tx` on MOSI, counted from the bottom. Reading `tx` in place, rather than
        # shifting a copy of it, keeps a frame-wide register out of the design: CXXRTL copies and
        # compares every register in every cycle, and the copy was 3 % of the closed loop's
        # harness (130 of its 4,000 instructions a cycle).
        index = Signal(range(len(self.tx)))
        following = Signal.like(index)
        m.d.comb += following.eq(index - 1)
        bits_left = Signal(range(8 * self._max_bytes + 1))
        timer = Signal(range(max(half, self._gap)))
        done = timer == 0
        with m.If(~done):
            m.d.sync += timer.eq(timer - 1)
        with m.FSM():
            with m.State("Idle"):
                with m.If((self.request != self.served) & (self.bits != 0)):
                    m.d.sync += [index.eq(len(self.tx) - 1), bits_left.eq(self.bits),
                                 self.cs_n.eq(0), timer.eq(half - 1)]
                    m.next = "Lead"
                with m.Elif(self.request != self.served):
                    m.d.sync += self.served.eq(self.request)
            with m.State("Lead"):
                with m.If(done):
                    m.d.sync += [self.mosi.eq(self.tx[-1]), timer.eq(half - 1)]
                    m.next = "Low"
            with m.State("Low"):
                with m.If(done):
                    m.d.sync += [self.rx.eq(Cat(self.miso, self.rx[:-1])), self.sclk.eq(1),
                                 timer.eq(half - 1)]
                    m.next = "High"
            with m.State("High"):
                with m.If(done):
                    m.d.sync += [self.sclk.eq(0), bits_left.eq(bits_left - 1),
                                 timer.eq(half - 1)]
                    with m.If(bits_left == 1):
                        m.next = "Trail"
                    with m.Else():
                        m.d.sync += [self.mosi.eq(self.tx.bit_select(following, 1)),
                                     index.eq(following)]
                        m.next = "Low"
            with m.State("Trail"):
                with m.If(done):
                    m.d.sync += [self.cs_n.eq(1), timer.eq(self._gap - 1)]
                    m.next = "Gap"
            with m.State("Gap"):
                with m.If(done):
                    m.d.sync += self.served.eq(self.request)
                    m.next = "Idle"
        return m


class BridgeMonitor(wiring.Component):
    """Counts, for each bridge switch, the cycles it is on: wrapping 16-bit totals, which
    Python differences over each loop period.

    Members
    -------
    gates : In(4)
        Switches A high, A low, B high, B low.
    on_cycles : Out(data.ArrayLayout(16, 4))
        Cycles each switch has been on since reset, modulo 2**16.
    off_cycles : Out(16)
        Cycles since any switch was last on (every switch off for that long), saturating at
        2**16 - 1.
    shoot_through : Out(1)
        Sticky: both switches of a leg were on in the same cycle.
    """
    def __init__(self):
        super().__init__({"gates": In(4), "on_cycles": Out(data.ArrayLayout(16, 4)),
                          "off_cycles": Out(16), "shoot_through": Out(1)})

    def elaborate(self, platform):
        m = Module()
        for k in range(4):
            with m.If(self.gates[k]):
                m.d.sync += self.on_cycles[k].eq(self.on_cycles[k] + 1)
        with m.If(self.gates.any()):
            m.d.sync += self.off_cycles.eq(0)
        with m.Elif(~self.off_cycles.all()):
            m.d.sync += self.off_cycles.eq(self.off_cycles + 1)
        with m.If((self.gates[0] & self.gates[1]) | (self.gates[2] & self.gates[3])):
            m.d.sync += self.shoot_through.eq(1)
        return m
