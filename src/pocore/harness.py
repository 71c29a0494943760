"""Simulation models in gateware, for running :class:`~pocore.top.Top` in a closed loop.

A co-simulation is fast only when the simulator runs many cycles between exchanges with Python.
These blocks put the fast-moving parts of the plant and of the host link into the design, so that
Python exchanges one packed word in and one out per loop period (5 µs at the defaults):

:class:`ADCPinModel`
    An AD7476A's serial interface, presenting the code it is given.
:class:`EncoderPinModel`
    A quadrature encoder that moves its position to a target, starting a given number of cycles
    after the target changes.
:class:`SPIMasterModel`
    The host's SPI master: clocks a frame of bytes out of a wide input and collects the bytes
    received.
:class:`BridgeMonitor`
    Counts the cycles each bridge switch is on, so that Python integrates the winding over the
    mean voltage of each period.
:class:`HapticBench`
    ``Top`` with all four attached, and the ports that Python drives.

They are test equipment: they take no pins and are never built for a board.
"""

from amaranth.hdl import Cat, Module, Mux, Signal, signed
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from ._hdl import next_state
from ._validate import check_int
from .top import Probe, Top

__all__ = ["ADCPinModel", "EncoderPinModel", "SPIMasterModel", "BridgeMonitor", "HapticBench",
           "LinkBench", "BenchInputs", "BenchOutputs", "INJECT_BITS"]

#: Faults that a :class:`HapticBench` injects at the pins, by bit of ``inputs.inject``:
#: ``encoder_storm`` inverts both encoder channels together every 16 cycles (an illegal
#: transition each time); ``encoder_a_stuck`` holds channel A low; ``adc_sdo_high`` and
#: ``adc_sdo_low`` hold the ADC's data line at a rail (a disconnected or shorted ADC).
INJECT_BITS = {"encoder_storm": 0, "encoder_a_stuck": 1, "adc_sdo_high": 2, "adc_sdo_low": 3}


class ADCPinModel(wiring.Component):
    """An AD7476A's serial interface: CS falling samples ``code``, and SDO then shows four
    leading zeros and the code, MSB first, one bit after each SCLK falling edge.

    SDO follows CS and SCLK in the same cycle, as :class:`pocore.sim.AD7476AModel` (the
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


class EncoderPinModel(wiring.Component):
    """A quadrature encoder driven to a target position, A leading B for increasing counts.

    When ``target`` changes while the position is at rest, the first count moves ``delay``
    cycles later; counts follow one every ``spacing`` cycles until the position reaches the
    target. A target that changes while the position is still moving is followed on.

    Parameters
    ----------
    spacing : int
        Cycles between counts when several are pending; more than the decoder's glitch filter.
        Default 8.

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
    def __init__(self, *, spacing=8):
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


class SPIMasterModel(wiring.Component):
    """The host's mode-0 SPI master: one frame, CS low throughout, per request.

    When ``request`` differs from ``served``, the first ``bits`` bits of ``tx`` are clocked out
    (from ``tx``'s top bit down: the first byte in the top bits, MSB first), SCLK at
    ``clk / (2 * half_period)``; MISO is sampled before each rising edge. A ``bits`` that is not
    a multiple of 8 cuts the frame inside a byte, as a CS glitch would. After the frame CS stays
    high for ``gap`` cycles, then ``served`` takes the value of ``request``, and the bits
    received are in ``rx``'s low ``bits`` bits, the first one highest. A frame takes
    ``half_period * (2 * bits + 2) + gap + 1`` cycles from the request to ``served``.

    Parameters
    ----------
    max_bytes : int
        Longest frame, in bytes.
    half_period, gap : int
        SCLK half period and the CS-high gap after a frame, in cycles. Defaults 2 and 4 (the
        timing of :class:`pocore.sim.SPIMasterPins`).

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
    def __init__(self, *, max_bytes, half_period=2, gap=4):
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
            raise ValueError(f"Frame of {len(data)} bytes is longer than the bench's "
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
        shift = Signal(len(self.tx))
        bits_left = Signal(range(8 * self._max_bytes + 1))
        timer = Signal(range(max(half, self._gap)))
        done = timer == 0
        with m.If(~done):
            m.d.sync += timer.eq(timer - 1)
        with m.FSM():
            with m.State("Idle"):
                with m.If((self.request != self.served) & (self.bits != 0)):
                    m.d.sync += [shift.eq(self.tx), bits_left.eq(self.bits),
                                 self.cs_n.eq(0), timer.eq(half - 1)]
                    m.next = "Lead"
                with m.Elif(self.request != self.served):
                    m.d.sync += self.served.eq(self.request)
            with m.State("Lead"):
                with m.If(done):
                    m.d.sync += [self.mosi.eq(shift[-1]), timer.eq(half - 1)]
                    m.next = "Low"
            with m.State("Low"):
                with m.If(done):
                    m.d.sync += [self.rx.eq(Cat(self.miso, self.rx[:-1])), self.sclk.eq(1),
                                 timer.eq(half - 1)]
                    m.next = "High"
            with m.State("High"):
                with m.If(done):
                    m.d.sync += [self.sclk.eq(0), shift.eq(shift << 1),
                                 bits_left.eq(bits_left - 1), timer.eq(half - 1)]
                    with m.If(bits_left == 1):
                        m.next = "Trail"
                    with m.Else():
                        m.d.sync += self.mosi.eq(shift[-2])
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


class BenchInputs(data.StructLayout):
    """What Python drives into a :class:`HapticBench` once per loop period.

    Members
    -------
    adc_code : unsigned(12)
        The Hall sensor's output as an ADC code.
    enc_target, enc_delay
        :class:`EncoderPinModel`'s ``target`` (counts) and ``delay`` (cycles).
    spi_bits, spi_request
        :class:`SPIMasterModel`'s ``bits`` and ``request``.
    inject : unsigned(4)
        Faults to inject, by :data:`INJECT_BITS`.
    """
    def __init__(self, max_bytes):
        super().__init__({"adc_code": 12, "enc_target": signed(32), "enc_delay": 8,
                          "spi_bits": range(8 * max_bytes + 1), "spi_request": 8,
                          "inject": len(INJECT_BITS)})


class BenchOutputs(data.StructLayout):
    """What Python reads from a :class:`HapticBench` once per loop period.

    Members
    -------
    on_cycles : ArrayLayout(16, 4)
        :class:`BridgeMonitor`'s counts: A high, A low, B high, B low.
    off_cycles : unsigned(16)
        :class:`BridgeMonitor`'s cycles with every switch off.
    shoot_through : unsigned(1)
        :class:`BridgeMonitor`'s sticky shoot-through flag.
    adc_cs : unsigned(1)
        The ADC's chip select, as ``Top`` drives it.
    spi_served : unsigned(8)
        :class:`SPIMasterModel`'s ``served``.
    probe : Probe
        ``Top``'s probe.
    """
    def __init__(self):
        super().__init__({"on_cycles": data.ArrayLayout(16, 4), "off_cycles": 16,
                          "shoot_through": 1, "adc_cs": 1, "spi_served": 8,
                          "probe": Probe()})


class HapticBench(wiring.Component):
    """``Top`` (with its probe) wired to the plant and host models of this module.

    Parameters
    ----------
    clk_hz : int
        System clock, in hertz.
    mt_method, mean_source : bool
        Passed to :class:`~pocore.top.Top`.
    max_bytes : int
        Longest host frame, in bytes. Default 72, enough for a burst of
        :data:`pocore.regs.MAX_BURST` bytes.

    Members
    -------
    inputs : In(BenchInputs)
        The plant's and the host's inputs.
    spi_tx : In(8 * max_bytes)
        The host frame to send, first byte highest.
    outputs : Out(BenchOutputs)
        Switch on-times, host frames served and ``Top``'s probe.
    spi_rx : Out(8 * max_bytes)
        Bytes received in the last host frame.
    """
    def __init__(self, *, clk_hz=24_000_000, mt_method=False, mean_source=True, max_bytes=72):
        self._max_bytes = check_int("Largest frame", max_bytes, minimum=8)
        self._top = Top(clk_hz=clk_hz, mt_method=mt_method, mean_source=mean_source, probe=True)
        self._host = SPIMasterModel(max_bytes=max_bytes)
        super().__init__({
            "inputs": In(BenchInputs(max_bytes)), "spi_tx": In(8 * max_bytes),
            "outputs": Out(BenchOutputs()), "spi_rx": Out(8 * max_bytes),
        })

    @property
    def top(self):
        """The :class:`~pocore.top.Top` inside."""
        return self._top

    @property
    def host(self):
        """The :class:`SPIMasterModel` inside."""
        return self._host

    @property
    def max_bytes(self):
        """Longest host frame, in bytes."""
        return self._max_bytes

    def elaborate(self, platform):
        m = Module()
        top = m.submodules.top = self._top
        m.submodules.adc = adc = ADCPinModel()
        m.submodules.encoder = encoder = EncoderPinModel()
        m.submodules.host = host = self._host
        m.submodules.bridge = bridge = BridgeMonitor()
        inject = {name: self.inputs.inject[bit] for name, bit in INJECT_BITS.items()}
        storm_timer = Signal(4)
        storm = Signal()
        with m.If(inject["encoder_storm"]):
            m.d.sync += storm_timer.eq(storm_timer + 1)
            with m.If(storm_timer == 15):
                m.d.sync += storm.eq(~storm)
        with m.Else():
            m.d.sync += [storm_timer.eq(0), storm.eq(0)]
        m.d.comb += [
            adc.code.eq(self.inputs.adc_code), adc.cs.eq(top.adc_cs), adc.sclk.eq(top.adc_sclk),
            top.adc_sdo.eq((adc.sdo | inject["adc_sdo_high"]) & ~inject["adc_sdo_low"]),
            encoder.target.eq(self.inputs.enc_target), encoder.delay.eq(self.inputs.enc_delay),
            top.enc_a.eq((encoder.a & ~inject["encoder_a_stuck"]) ^ storm),
            top.enc_b.eq(encoder.b ^ storm),
            host.tx.eq(self.spi_tx), host.bits.eq(self.inputs.spi_bits),
            host.request.eq(self.inputs.spi_request),
            top.host_cs_n.eq(host.cs_n), top.host_sclk.eq(host.sclk),
            top.host_mosi.eq(host.mosi), host.miso.eq(top.host_miso),
            self.spi_rx.eq(host.rx), self.outputs.spi_served.eq(host.served),
            bridge.gates.eq(Cat(top.gate_ah, top.gate_al, top.gate_bh, top.gate_bl)),
            self.outputs.on_cycles.eq(bridge.on_cycles),
            self.outputs.off_cycles.eq(bridge.off_cycles),
            self.outputs.shoot_through.eq(bridge.shoot_through),
            self.outputs.adc_cs.eq(top.adc_cs),
            self.outputs.probe.eq(top.probe),
        ]
        return m


class LinkBench(wiring.Component):
    """A :class:`~pocore.regs.RegisterFile` driven by a :class:`SPIMasterModel`, for campaigns
    of host traffic: every register the host can write is an output.

    The read-only registers and the ``<name>_set`` inputs of the ``rw1c`` ones are held at 0.

    Parameters
    ----------
    register_map : RegisterMap
    max_bytes : int
        Longest frame, in bytes. Default 72.

    Members
    -------
    spi_tx, spi_bits, spi_request, spi_served
        The SPI master's ``tx``, ``bits``, ``request`` and ``served``.
    registers : Out(data.StructLayout)
        Every ``rw`` and ``rw1c`` register of the map, by name.
    """
    def __init__(self, register_map, *, max_bytes=72):
        from .regs import RegisterFile
        self._max_bytes = check_int("Largest frame", max_bytes, minimum=8)
        self._file = RegisterFile(register_map)
        self._host = SPIMasterModel(max_bytes=max_bytes)
        self._writable = [register for _, register in register_map
                          if register.access != "r" and hasattr(self._file, register.name)]
        layout = data.StructLayout({register.name: register.width
                                    for register in self._writable})
        super().__init__({
            "spi_tx": In(8 * max_bytes), "spi_bits": In(range(8 * max_bytes + 1)),
            "spi_request": In(8), "spi_served": Out(8), "registers": Out(layout),
        })

    @property
    def commit_cycles(self):
        """Cycles after CS rises by which a write has committed (the register file's)."""
        return self._file.commit_cycles

    @property
    def host(self):
        """The :class:`SPIMasterModel` inside."""
        return self._host

    def elaborate(self, platform):
        m = Module()
        regs = m.submodules.regs = self._file
        host = m.submodules.host = self._host
        m.d.comb += [
            host.tx.eq(self.spi_tx), host.bits.eq(self.spi_bits),
            host.request.eq(self.spi_request), self.spi_served.eq(host.served),
            regs.cs_n.eq(host.cs_n), regs.sclk.eq(host.sclk), regs.mosi.eq(host.mosi),
            host.miso.eq(regs.miso),
        ]
        for register in self._writable:
            m.d.comb += getattr(self.registers, register.name).eq(getattr(regs, register.name))
        return m
