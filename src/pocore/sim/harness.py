"""Test harnesses in gateware: :class:`~pocore.top.Top` with the emulators of
:mod:`pocore.sim.emulators` attached, and the ports that Python drives.

:class:`HapticHarness`
    ``Top`` with the ADC, encoder, host SPI master and bridge monitor, for the closed loop.
:class:`LinkHarness`
    A register file with the host SPI master, for random link traffic.

They are test equipment: they take no pins and are never built for a board. The closed loop
runs :class:`HapticHarness` on the Amaranth simulator; through CXXRTL it runs the harness's
``Top`` (:func:`loop_core`) with the emulators compiled at its pins
(:class:`pocore.sim.compiled_plant.CompiledEmulators`), which a test holds to this harness, cycle
for cycle.
"""

from amaranth.hdl import Cat, Module, Signal, signed
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from .._validate import check_int
from ..config import DEFAULT_CONFIG
from ..top import AxisView, Probe, Top
from .emulators import ADCEmulator, BridgeMonitor, EncoderEmulator, SPIMasterEmulator

__all__ = ["HapticHarness", "LinkHarness", "HarnessInputs", "HarnessOutputs", "INJECT_BITS",
           "HARNESS_MAX_BYTES", "loop_core"]

#: A :class:`HapticHarness`'s longest host frame by default, in bytes: a burst of
#: :data:`pocore.regs.MAX_BURST` bytes with its command, address and CRC.
HARNESS_MAX_BYTES = 72

#: Faults that a :class:`HapticHarness` injects at the pins, by bit of ``inputs.inject``:
#: ``encoder_storm`` inverts both encoder channels (and their complements) together every 16
#: cycles (an illegal transition each time); ``encoder_a_stuck`` holds channel A low, its
#: complement still driven; ``adc_sdo_high`` and ``adc_sdo_low`` hold the ADC's data line at a
#: rail (a disconnected or shorted ADC); ``encoder_a_open`` pulls both lines of the A pair high
#: (its cable cut, at inputs with pull-ups).
INJECT_BITS = {"encoder_storm": 0, "encoder_a_stuck": 1, "adc_sdo_high": 2, "adc_sdo_low": 3,
               "encoder_a_open": 4}


def loop_core(config=DEFAULT_CONFIG, *, mt_method=False, mean_source=True,
              supply_channel=False, axes=1):
    """Return the :class:`~pocore.top.Top` of the closed loop: the core that a
    :class:`HapticHarness` of these arguments wraps, and that the compiled emulators of
    :mod:`pocore.sim.compiled_plant` drive at its pins. Its encoder takes differential pairs,
    so that line faults can be injected, and it has its probe. A core without the mean source
    has the filtered source, so that the closed loop can measure the cheaper stand-in."""
    return Top(config, mt_method=mt_method, mean_source=mean_source,
               filtered_source=not mean_source, differential_encoder=True,
               supply_channel=supply_channel, axes=axes, probe=True)


class HarnessInputs(data.StructLayout):
    """What Python drives into a :class:`HapticHarness` once per loop period.

    Members
    -------
    adc_code : unsigned(12)
        The Hall sensor's output as an ADC code.
    enc_target, enc_delay
        :class:`EncoderEmulator`'s ``target`` (counts) and ``delay`` (cycles).
    spi_bits, spi_request
        :class:`SPIMasterEmulator`'s ``bits`` and ``request``.
    inject : unsigned(4)
        Faults to inject, by :data:`INJECT_BITS`.
    vbus_code : unsigned(12)
        The bridge's supply as the supply channel's ADC code (with ``supply_channel``).
    """
    def __init__(self, max_bytes):
        super().__init__({"adc_code": 12, "enc_target": signed(32), "enc_delay": 8,
                          "spi_bits": range(8 * max_bytes + 1), "spi_request": 8,
                          "inject": len(INJECT_BITS), "vbus_code": 12})


class HarnessOutputs(data.StructLayout):
    """What Python reads from a :class:`HapticHarness` once per loop period.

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
        :class:`SPIMasterEmulator`'s ``served``.
    probe : Probe
        ``Top``'s probe.
    """
    def __init__(self):
        super().__init__({"on_cycles": data.ArrayLayout(16, 4), "off_cycles": 16,
                          "shoot_through": 1, "adc_cs": 1, "spi_served": 8,
                          "probe": Probe()})


class HapticHarness(wiring.Component):
    """``Top`` (with its probe) wired to the plant and host models of this module.

    The core takes its encoder as differential pairs (``Top(differential_encoder=True)``), the
    harness driving each complement as the inverse of its channel, so that line faults can be
    injected; with sound lines it counts as a single-ended core does. With ``supply_channel``
    the core reads its supply (``Top(supply_channel=True)``) from a second ADC emulator, so
    that supply faults can be injected; at the nominal supply the duty's scaling is exactly 1.

    Parameters
    ----------
    config : CoreConfig
        Passed to :class:`~pocore.top.Top`. Default :data:`~pocore.config.DEFAULT_CONFIG`.
    mt_method, mean_source, supply_channel : bool
        Passed to :class:`~pocore.top.Top` (``supply_channel`` default ``False``: it slows the
        simulation by several per cent, and only the supply faults need it).
    max_bytes : int
        Longest host frame, in bytes. Default :data:`HARNESS_MAX_BYTES`.
    axes : int
        Passed to :class:`~pocore.top.Top`: each axis has emulators of its own, and, with more
        than one, ``inputs`` and ``outputs`` are arrays of one per axis (the host's fields of
        ``inputs[0]`` drive the one SPI master, and every ``outputs[k]`` shows its
        ``served``). Default 1.

    Members
    -------
    inputs : In(HarnessInputs)
        The plant's and the host's inputs.
    spi_tx : In(8 * max_bytes)
        The host frame to send, first byte highest.
    outputs : Out(HarnessOutputs)
        Switch on-times, host frames served and ``Top``'s probe.
    spi_rx : Out(8 * max_bytes)
        Bytes received in the last host frame.
    """
    def __init__(self, config=DEFAULT_CONFIG, *, mt_method=False, mean_source=True,
                 supply_channel=False, max_bytes=HARNESS_MAX_BYTES, axes=1):
        self._max_bytes = check_int("Largest frame", max_bytes, minimum=8)
        self._top = loop_core(config, mt_method=mt_method, mean_source=mean_source,
                              supply_channel=supply_channel, axes=axes)
        self._host = SPIMasterEmulator(max_bytes=max_bytes)
        inputs, outputs = In(HarnessInputs(max_bytes)), Out(HarnessOutputs())
        if axes > 1:
            inputs, outputs = inputs.array(axes), outputs.array(axes)
        super().__init__({
            "inputs": inputs, "spi_tx": In(8 * max_bytes),
            "outputs": outputs, "spi_rx": Out(8 * max_bytes),
        })

    @property
    def top(self):
        """The :class:`~pocore.top.Top` inside."""
        return self._top

    @property
    def host(self):
        """The :class:`SPIMasterEmulator` inside."""
        return self._host

    @property
    def max_bytes(self):
        """Longest host frame, in bytes."""
        return self._max_bytes

    @property
    def axes(self):
        """The core's axes."""
        return self._top.axes

    def elaborate(self, platform):
        m = Module()
        top = m.submodules.top = self._top
        m.submodules.host = host = self._host
        axes = top.axes
        if axes == 1:
            self._elaborate_axis(m, "", self.inputs, self.outputs, top)
            host_inputs = self.inputs
        else:
            for axis in range(axes):
                self._elaborate_axis(m, f"axis{axis}_", self.inputs[axis], self.outputs[axis],
                                     AxisView(top, axis))
            host_inputs = self.inputs[0]
        m.d.comb += [
            host.tx.eq(self.spi_tx), host.bits.eq(host_inputs.spi_bits),
            host.request.eq(host_inputs.spi_request),
            top.host_cs_n.eq(host.cs_n), top.host_sclk.eq(host.sclk),
            top.host_mosi.eq(host.mosi), host.miso.eq(top.host_miso),
            self.spi_rx.eq(host.rx),
        ]
        return m

    def _elaborate_axis(self, m, prefix, inputs, outputs, top):
        """Add one axis's emulators, their names after ``prefix``, between its ``inputs``,
        its ``outputs`` and its pins of ``top``."""
        m.submodules[prefix + "adc"] = adc = ADCEmulator()
        if self._top.supply_channel:
            m.submodules.supply_adc = supply_adc = ADCEmulator()
            m.d.comb += [supply_adc.code.eq(inputs.vbus_code), supply_adc.cs.eq(top.adc_cs),
                         supply_adc.sclk.eq(top.adc_sclk), top.adc_sdo1.eq(supply_adc.sdo)]
        m.submodules[prefix + "encoder"] = encoder = EncoderEmulator()
        m.submodules[prefix + "bridge"] = bridge = BridgeMonitor()
        inject = {name: inputs.inject[bit] for name, bit in INJECT_BITS.items()}
        storm_timer = Signal(4, name=prefix + "storm_timer")
        storm = Signal(name=prefix + "storm")
        with m.If(inject["encoder_storm"]):
            m.d.sync += storm_timer.eq(storm_timer + 1)
            with m.If(storm_timer == 15):
                m.d.sync += storm.eq(~storm)
        with m.Else():
            m.d.sync += [storm_timer.eq(0), storm.eq(0)]
        m.d.comb += [
            adc.code.eq(inputs.adc_code), adc.cs.eq(top.adc_cs), adc.sclk.eq(top.adc_sclk),
            top.adc_sdo.eq((adc.sdo | inject["adc_sdo_high"]) & ~inject["adc_sdo_low"]),
            encoder.target.eq(inputs.enc_target), encoder.delay.eq(inputs.enc_delay),
            top.enc_a.eq(((encoder.a & ~inject["encoder_a_stuck"]) ^ storm)
                         | inject["encoder_a_open"]),
            top.enc_a_n.eq(~(encoder.a ^ storm) | inject["encoder_a_open"]),
            top.enc_b.eq(encoder.b ^ storm),
            top.enc_b_n.eq(~(encoder.b ^ storm)),
            outputs.spi_served.eq(self._host.served),
            bridge.gates.eq(Cat(top.gate_ah, top.gate_al, top.gate_bh, top.gate_bl)),
            outputs.on_cycles.eq(bridge.on_cycles),
            outputs.off_cycles.eq(bridge.off_cycles),
            outputs.shoot_through.eq(bridge.shoot_through),
            outputs.adc_cs.eq(top.adc_cs),
            outputs.probe.eq(top.probe),
        ]


class LinkHarness(wiring.Component):
    """A :class:`~pocore.regs.RegisterFile` driven by a :class:`SPIMasterEmulator`, for campaigns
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
        from ..regs import RegisterFile
        self._max_bytes = check_int("Largest frame", max_bytes, minimum=8)
        self._file = RegisterFile(register_map)
        self._host = SPIMasterEmulator(max_bytes=max_bytes)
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
        """The :class:`SPIMasterEmulator` inside."""
        return self._host

    @property
    def register_file(self):
        """The :class:`~pocore.regs.RegisterFile` inside."""
        return self._file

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
