"""The complete core: encoder, velocity, current loop, PWM, PO/PC and the host register file.

:class:`Top` wires every block of pocore and exposes it to the host through the SPI register
file of :func:`register_map`. Its ports are the pins: with ``platform=None`` they are the
component's ports (for simulation and Verilog); board files connect them to platform resources.

Safety
------
* A watchdog forces the force command ``f2`` to 0 and latches the ``watchdog`` fault when the host
  writes no ``f2`` for ``watchdog_ms`` milliseconds (default 5).
* ``faults`` is sticky (RW1C): over-current, encoder error (an illegal transition), watchdog,
  ADC error (leading bits not zero), in a core for a differential encoder an encoder line
  fault (the two lines of a pair equal for ``QuadratureDecoder.line_filter_cycles`` cycles),
  and in a core with the supply channel under- and over-voltage (``vbus`` below ``uv_level``
  or above ``ov_level`` at a sample).
  While any fault bit is set, every bridge switch is off; they come back on only when the host
  clears the faults. The over-current bit is set when the current loop trips; clearing it
  releases the loop's trip latch, and a current still over the trip level trips it again at
  the next sample.

Telemetry
---------
The ``TELEMETRY`` registers are contiguous, for one burst. ``status`` and ``pc`` are registered on
their way there, so they read the PO/PC one cycle late; ``iref`` is the PO/PC's own register,
two cycles behind its ``pc``.
"""

from amaranth.hdl import C, Module, Mux, Signal, signed
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from ._hdl import millisecond_tick
from ._validate import check_bool, check_choice, check_clock_hz, check_int
from .config import DEFAULT_CONFIG, check_config
from .current_loop import (
    STYLE_GAINS,
    CurrentChannel,
    CurrentLoop,
    SharedCurrentLoop,
    check_shared_schedule,
)
from .damping import RELEASE_MS, DampingInjector
from .interfaces import connect
from .po_pc import EnergySource, PassivityController
from .pwm import BRIDGE_PINS, BRIDGE_STYLES
from .regs import MAX_AXES, Flags, Register, RegisterFile, RegisterMap
from .tmethod import (
    MMethodVelocity,
    MTMethodVelocity,
    QuadratureDecoder,
    SharedMTMethodVelocity,
    TMethodVelocity,
)

__all__ = ["Top", "check_axes", "Watchdog", "Probe", "register_map", "telemetry_span",
           "unpack_telemetry", "DEAD_TIME_CYCLES", "UV_FRACTION", "OV_FRACTION", "TELEMETRY",
           "FAULTS", "FAULT_BITS", "STATUS", "STATUS_BITS", "VELOCITY_FRAC_BITS", "FEATURES",
           "FEATURE_FLAGS", "AxisView", "CONTROL"]

#: The telemetry registers, contiguous in the map in this order.
TELEMETRY = ("sample_count", "status", "position", "velocity", "period", "velocity_m",
             "velocity_mt", "current", "iref", "pc", "po", "dissipated", "damping")

#: The fields of the ``control`` register, from bit 0: the PC's enable, the PO's energy source
#: (:class:`~pocore.po_pc.EnergySource`) and the PO's reset (a level). The gateware views the
#: register through it, and a host builds and reads the register's value with it
#: (``CONTROL.const({...}).as_bits()``, ``CONTROL.from_bits(value)``).
CONTROL = data.StructLayout({"pc_enable": 1, "source": EnergySource, "po_reset": 1})

#: Fractional bits of the ``velocity`` and ``velocity_mt`` registers, in counts per second:
#: 1/256 count/s, under 1e-3 of the slowest speed the T-method measures at its default 0.1 s
#: timeout (10 counts/s). The estimators' own default of 16 costs eight bits more in each of
#: their registers.
VELOCITY_FRAC_BITS = 8

#: The bits of the ``faults`` register.
FAULTS = Flags(("over_current", "over-current"), ("encoder", "encoder"), ("watchdog", "watchdog"),
               ("adc", "ADC"), ("encoder_line", "encoder line"),
               ("under_voltage", "under-voltage"), ("over_voltage", "over-voltage"))
FAULT_BITS = FAULTS.bits
#: The bits of the ``status`` register.
STATUS = Flags(("pc_active", "PC active"), ("pc_saturated", "PC saturated"),
               ("loop_saturated", "loop saturated"), ("faulted", "faulted"),
               ("watchdog_expired", "watchdog expired"), ("index_seen", "index seen"),
               ("dead_time_floored", "dead time floored"))
STATUS_BITS = STATUS.bits


class Probe(data.StructLayout):
    """What a simulation watches inside :class:`Top` every cycle, without the host link.

    Members
    -------
    pc, iref : signed(16)
        The PO/PC's PC current and current reference, in current LSBs (as the registers).
    damping : signed(16)
        The injected damping current, in current LSBs (0 in a core without the damper).
    po : signed(32)
        Observed energy, in ``PassivityController.energy_lsb`` joules.
    faults : unsigned(8)
        The ``faults`` register.
    """
    def __init__(self):
        super().__init__({"pc": signed(16), "iref": signed(16), "po": signed(32),
                          "faults": 8, "damping": signed(16)})


#: The bits of the ``features`` register: the optional blocks of :class:`Top`, by the names of
#: its parameters.
FEATURE_FLAGS = Flags(("m_method", "M-method"), ("mt_method", "M/T method"),
                      ("mean_source", "mean-current source"), ("damping", "damping injection"),
                      ("differential_encoder", "differential encoder"),
                      ("encoder_index", "encoder index"), ("supply_channel", "supply channel"),
                      ("filtered_source", "filtered-current source"))
#: The optional blocks of :class:`Top`, by the names of its parameters (and of
#: :attr:`Top.features`), in the order of their bits in ``features``.
FEATURES = tuple(FEATURE_FLAGS.bits)


#: The under- and over-voltage levels after reset, as fractions of the nominal supply.
UV_FRACTION, OV_FRACTION = 0.75, 1.25

#: The ``dead_time`` register's reset value, in clock cycles (0.5 µs at 24 MHz), unless the
#: core's floor is higher.
DEAD_TIME_CYCLES = 12


def check_axes(axes, config=DEFAULT_CONFIG):
    """Return ``axes`` if a :class:`Top` of that many axes can be built for ``config``: an ``int``
    from 1 to :data:`~pocore.regs.MAX_AXES`, and no more than the shared current loop serves
    within a PWM segment at ``config``'s clock and PWM frequency
    (:func:`~pocore.current_loop.check_shared_schedule`).

    Raises
    ------
    TypeError, ValueError
        If it cannot.
    """
    check_int("Axes", axes, minimum=1, maximum=MAX_AXES)
    if axes > 1:
        check_shared_schedule(axes, CurrentChannel.duty_deadline_for(
            clk_hz=config.clk_hz, pwm_hz=config.pwm_hz))
    return axes


def register_map(config=DEFAULT_CONFIG, *, bridge_style="complementary", dead_time_floor=0):
    """Return the register map of :class:`Top` built for ``config`` (a
    :class:`~pocore.config.CoreConfig`), a bridge of ``bridge_style`` and a dead-time floor of
    ``dead_time_floor`` cycles, with the current-loop gains reset to the style's defaults
    (:data:`~pocore.current_loop.STYLE_GAINS`) for its supply, current sensor and loop rate, the
    dead time to :data:`DEAD_TIME_CYCLES` or the floor, whichever is longer, and the limits to
    0.3 A (PC cap), 2 A (current limit) and 3 A (trip level) in its current LSBs.

    Raises
    ------
    TypeError
        If ``config`` is not a :class:`~pocore.config.CoreConfig`, or the floor not an ``int``.
    ValueError
        If ``bridge_style`` is not one of :data:`~pocore.pwm.BRIDGE_STYLES`, or the floor does
        not fit the 6-bit ``dead_time`` register.
    """
    check_config(config)
    check_choice("Bridge style", bridge_style, BRIDGE_STYLES)
    check_int("Dead time floor", dead_time_floor, minimum=0, maximum=63)
    current = "signed, current LSBs (ADCReader.current_lsb A)"
    lsb = config.current_lsb
    kp, ki, kd, kff = CurrentLoop.gains_from_si(**STYLE_GAINS[bridge_style],
                                                supply_v=config.supply_v,
                                                current_lsb=lsb, sample_hz=config.loop_hz)
    rm = RegisterMap()
    controls = [
        Register("f2", 16, "rw", doc="Force command from the virtual environment",
                 unit=current, strobe=True, signed=True),
        Register("control", 8, "rw",
                 reset=CONTROL.const({"pc_enable": 1, "source": EnergySource.MEAN}).as_bits(),
                 doc="bit 0 PC enable, bits 1-2 energy source (0 edge, 1 mean, 2 reference, "
                     "3 filtered; in a core without it, mean is filtered, or reference in one "
                     "without both, and filtered is reference), bit 3 PO reset (level)"),
        Register("pc_cap", 15, "rw", reset=round(0.3 / lsb), doc="PC force cap",
                 unit="current LSBs"),
        Register("deadband", 15, "rw", doc="Current dead-band of the PO", unit="current LSBs"),
        Register("current_limit", 15, "rw", reset=round(2.0 / lsb), doc="Largest abs(iref)",
                 unit="current LSBs"),
        Register("trip_level", 15, "rw", reset=round(3.0 / lsb), doc="Over-current trip level",
                 unit="current LSBs"),
        Register("kp", 16, "rw", reset=kp, doc="Current loop proportional gain", unit="UQ12.4"),
        Register("ki", 16, "rw", reset=ki, doc="Current loop integral gain, per sample",
                 unit="UQ12.4"),
        Register("kd", 16, "rw", reset=kd, doc="Current loop derivative gain, per sample",
                 unit="UQ12.4"),
        Register("kff", 16, "rw", reset=kff, doc="Current loop feed-forward gain",
                 unit="UQ12.4"),
        Register("dead_time", 6, "rw", reset=max(DEAD_TIME_CYCLES, dead_time_floor),
                 doc="PWM dead time; below the core's floor the floor is used, and status "
                     "shows dead_time_floored", unit="clock cycles"),
        Register("zero_code", 12, "rw", reset=3103, doc="ADC code at zero current",
                 unit="ADC code"),
        Register("watchdog_ms", 8, "rw", reset=5, doc="Watchdog on f2 writes; 0 disables it",
                 unit="ms"),
        Register("faults", 8, "rw1c", doc=FAULTS.describe()),
    ]
    for register in controls:
        rm.add(register)
    telemetry = [
        Register("sample_count", 16, "r", doc="Current samples taken, wrapping"),
        Register("status", 8, "r", doc=STATUS.describe()),
        Register("position", 32, "r", doc="Encoder position", unit="signed counts", signed=True),
        Register("velocity", 40, "r", doc="T-method velocity",
                 unit=f"signed, 2**-{VELOCITY_FRAC_BITS} counts/s", signed=True),
        Register("period", 24, "r", doc="T-method period", unit="clock cycles"),
        Register("velocity_m", 16, "r", doc="M-method velocity (1 ms)",
                 unit="signed counts per ms", signed=True),
        Register("velocity_mt", 40, "r", doc="M/T-method velocity",
                 unit=f"signed, 2**-{VELOCITY_FRAC_BITS} counts/s", signed=True),
        Register("current", 16, "r", doc="Measured current", unit=current, signed=True),
        Register("iref", 16, "r", doc="Current reference f2 + PC + damping, limited",
                 unit=current, signed=True),
        Register("pc", 16, "r", doc="PC current", unit=current, signed=True),
        Register("po", 32, "r", doc="Observed energy",
                 unit="signed, PassivityController.energy_lsb J", signed=True),
        Register("dissipated", 32, "r", doc="Energy the PC and the damping applied",
                 unit="signed, PassivityController.energy_lsb J", signed=True),
        Register("damping", 16, "r", doc="Injected damping current", unit=current,
                 signed=True),
    ]
    for register in telemetry:
        rm.add(register)
    # The damper's registers follow the telemetry, so that the addresses before stay as they
    # were before the damper.
    damping = [
        Register("b_inj", 16, "rw", doc="Injected damping (Device.b_inj_from_si converts)",
                 unit="UQ0.16 current LSBs per count/s (DampingInjector.b_inj_lsb N·m·s/rad)"),
        Register("damping_mode", 2, "rw",
                 doc="Damper engaged: 0 off, 1 always, 2 in contact (abs(f2) > "
                     "damping_threshold, and damping_release_ms after); 3 is off"),
        Register("damping_threshold", 15, "rw", doc="abs(f2) above which the damper's "
                 "contact mode is in contact", unit="current LSBs"),
        Register("damping_release_ms", 8, "rw", reset=RELEASE_MS,
                 doc="How long the contact mode stays engaged after contact", unit="ms"),
    ]
    for register in damping:
        rm.add(register)
    rm.add(Register("index_position", 32, "r", doc="Position at the encoder's last index "
                    "(0 in a core without the index input)", unit="signed counts", signed=True))
    # The supply channel's, after the index's.
    vbus = f"ADC codes (CoreConfig.vbus_lsb_v, {config.vbus_lsb_v * 1e3:.3g} mV)"
    supply = [
        Register("vbus", 12, "r", doc="Bridge supply, from the ADC's second channel (0 in a "
                 "core without the supply channel)", unit=vbus),
        Register("uv_level", 12, "rw", reset=config.volts_to_vbus_code(UV_FRACTION *
                                                                        config.supply_v),
                 doc="Under-voltage fault below this vbus", unit=vbus),
        Register("ov_level", 12, "rw", reset=config.volts_to_vbus_code(OV_FRACTION *
                                                                        config.supply_v),
                 doc="Over-voltage fault above this vbus", unit=vbus),
    ]
    for register in supply:
        rm.add(register)
    # The core's own, one for every axis.
    rm.add(Register("axis_count", 4, "r", doc="Axes of the core; each has a bank of the "
                    "registers that are not shared (docs/registers.md, Banks)", shared=True))
    rm.add(Register("global_off", 1, "rw", doc="1 turns every axis's bridge off and holds its "
                    "loop at rest, until it is written 0; it sets no fault", shared=True))
    # Sixteen bits for eight: an unmapped address reads 0xffff, which names no core.
    rm.add(Register("features", 16, "r", doc="The optional blocks the core has, a bit each "
                    "(1 included): " + FEATURE_FLAGS.describe(), shared=True))
    return rm


def telemetry_span(rm):
    """Return ``(address, length)`` of the telemetry block, readable in one burst."""
    start = rm[TELEMETRY[0]][0]
    address, register = rm[TELEMETRY[-1]]
    return start, address + register.size - start


def unpack_telemetry(rm, data):
    """Return ``{name: value}`` of the telemetry registers in the bytes of one burst."""
    start, _ = telemetry_span(rm)
    values = {}
    for name in TELEMETRY:
        address, register = rm[name]
        offset = address - start
        values[name] = register.decode(int.from_bytes(data[offset:offset + register.size],
                                                      "little"))
    return values


class Watchdog(wiring.Component):
    """Expires when no kick came for a number of milliseconds.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.

    Members
    -------
    kick : In(1)
        Strobe: restart the count and clear ``expired``.
    limit_ms : In(8)
        Milliseconds without a kick after which ``expired`` is set; 0 disables the watchdog
        (and clears ``expired``).
    expired : Out(1)
        Set ``limit_ms`` milliseconds (to within one) after the last kick or reset, until the
        next kick.
    """
    kick: In(1)
    limit_ms: In(8)
    expired: Out(1)

    def __init__(self, *, clk_hz):
        self._clk_hz = check_clock_hz(clk_hz)
        if self._clk_hz < 1000:
            raise ValueError(f"The watchdog counts milliseconds: its clock must be at least "
                             f"1000 Hz, not {self._clk_hz}")
        super().__init__()

    def elaborate(self, platform):
        m = Module()
        tick, ms_strobe = millisecond_tick(m, self._clk_hz)
        ms_elapsed = Signal(8)
        with m.If(self.kick):
            m.d.sync += [tick.eq(0), ms_elapsed.eq(0), self.expired.eq(0)]
        with m.Elif(ms_strobe & (self.limit_ms != 0)):
            with m.If(ms_elapsed + 1 >= self.limit_ms):
                m.d.sync += self.expired.eq(1)
            with m.Else():
                m.d.sync += ms_elapsed.eq(ms_elapsed + 1)
        with m.If(self.limit_ms == 0):
            m.d.sync += self.expired.eq(0)
        return m


class AxisView:
    """One axis's ports of a component of several axes (a :class:`Top` or its
    :class:`~pocore.regs.RegisterFile`): for each member that is an array of one per axis, the
    element of ``axis``; any other member as it is. Code written for the ports of a core of one
    axis (a harness, say) takes it in place of the component.

    Parameters
    ----------
    component : wiring.Component
    axis : int
    """
    def __init__(self, component, axis):
        self._component = component
        self._axis = axis

    def __getattr__(self, name):
        value = getattr(self._component, name)
        return value[self._axis] if isinstance(value, list) else value


class Top(wiring.Component):
    """pocore's complete core.

    Parameters
    ----------
    config : CoreConfig
        What the core is built for: its clock, the PWM carrier, the current sensor and ADC, the
        encoder, the torque constant and the supply (:mod:`pocore.config`). Default
        :data:`~pocore.config.DEFAULT_CONFIG` (24 MHz).
    m_method : bool
        Include the M-method estimator for the ``velocity_m`` telemetry. Default ``True``.
        Without it ``velocity_m`` reads 0; the host has the same figure from two readings of
        ``position`` 1 ms apart.
    mt_method : bool
        Include the M/T-method estimator for the ``velocity_mt`` telemetry. Default ``True``.
        Without it (about 600 iCE40 logic cells and 2 DSPs less) ``velocity_mt`` reads 0.
    mean_source : bool
        Include the PO/PC's mean-current energy source and the current sums it needs. Default
        ``True``. Without it (about 540 iCE40 logic cells less), the ``control`` register's
        source 1 (mean), its reset value, charges the filtered current, as source 3 does, on a
        core with ``filtered_source``, and the reference current, as source 2 does, on one
        without (:class:`~pocore.po_pc.PassivityController`, ``mean_source``).
    filtered_source : bool
        Include the PO/PC's filtered-current energy source, source 3 of ``control``: a
        first-order low-pass of the measured current (:data:`~pocore.po_pc.FILTER_SHIFT`), a
        cheap stand-in for the mean that the closed loop measures (docs/design.md, *Which
        current*). Default ``False``; without it, source 3 charges the reference current.
    damping : bool
        Include the damping injection (:mod:`pocore.damping`), and the T-method's turnaround
        estimate after a reversal (:class:`~pocore.tmethod.TMethodVelocity`, *Turnaround*),
        which the damper and the PC both act on. Default ``True``. Without it, its registers read
        back what is written and do nothing, ``damping`` reads 0, and a reversal reads 0.
    differential_encoder : bool
        Take the encoder as RS-422 pairs, with the complements ``enc_a_n`` and ``enc_b_n``
        (and ``enc_z_n``), and raise the ``encoder_line`` fault when a pair's lines are equal
        for :attr:`~pocore.tmethod.QuadratureDecoder.line_filter_cycles` cycles (12, 0.5 µs at
        24 MHz): a broken or shorted wire, or a stuck channel. Default ``False``.
    encoder_index : bool
        Take the encoder's index ``enc_z``: ``index_position`` latches the position at each
        index and ``status`` shows ``index_seen``. Default ``False``; without it
        ``index_position`` reads 0.
    bridge_style : str
        The bridge's style, one of :data:`~pocore.pwm.BRIDGE_STYLES`: ``"complementary"``
        (default) gates ``gate_ah`` ... ``gate_bl``, ``"en_dir"`` for a Pmod "Type 4" bridge
        such as the PmodHB5 (``hb_en``, ``hb_dir``), or ``"in_in"`` for a DRV8871/DRV8833-class
        driver (``hb_in1``, ``hb_in2``). It sets the bridge pins and the current loop's reset
        gains (:data:`~pocore.current_loop.STYLE_GAINS`).
    supply_channel : bool
        Read the bridge's supply on the ADC's second data line ``adc_sdo1`` (the PmodAD1's
        D1, through a divider of ``config.supply_divider``): the ``vbus`` register, and the
        ``under_voltage`` and ``over_voltage`` faults below ``uv_level`` and above ``ov_level``
        (reset to 75 % and 125 % of ``config.supply_v``), checked at every sample; and the
        duty scaled by ``config.supply_v`` over the supply read (:mod:`pocore.supply`), so that
        the loop's gain does not change with the supply. Default ``False``; without it
        ``vbus`` reads 0 and the levels do nothing.
    dead_time_floor : int
        The least dead time the bridge takes, in clock cycles, from its datasheet (a board
        parameter). While the ``dead_time`` register is below it, the PWM uses the floor and
        ``status`` shows ``dead_time_floored``. Default 0, no floor.
    axes : int
        The axes of the core, 1 (default) to :data:`~pocore.regs.MAX_AXES` (:func:`check_axes`):
        each has its own encoder, estimators, ADC reader, PWM, PO/PC, damper, watchdog and
        faults, and a bank of the registers that are not shared; the host link is one for all
        (docs/registers.md, *Banks*). With more than one, every pin but the host's is an array
        of one per axis (``enc_a[k]``, ``enc_a__k`` in Verilog), as the probe is. The axes'
        current loops are one :class:`~pocore.current_loop.SharedCurrentLoop`, whose last axis's
        duty must still reach the PWM's next segment: 15 axes at most at 24 MHz and 100 kHz, 10
        at 25 MHz. Their M/T estimators are one
        :class:`~pocore.tmethod.SharedMTMethodVelocity`: axis 0's ``velocity_mt`` can change up
        to ``(axes - 1)`` M/T latencies later than in a core of one axis.
    probe : bool
        Add the ``probe`` output, for simulations. Default ``False``.

    Members
    -------
    enc_a, enc_b : In(1)
        Encoder channels.
    enc_a_n, enc_b_n : In(1)
        Only with ``differential_encoder=True``: their complements.
    enc_z : In(1)
        Only with ``encoder_index=True``: the index, active high.
    enc_z_n : In(1)
        Only with both: the index's complement.
    adc_cs, adc_sclk : Out(1)
        ADC chip select (active low) and clock.
    adc_sdo : In(1)
        ADC data.
    adc_sdo1 : In(1)
        Only with ``supply_channel=True``: the second ADC's data, the supply.
    host_cs_n, host_sclk, host_mosi : In(1)
        Host SPI (mode 0).
    host_miso : Out(1)
        Host SPI data out.
    gate_ah, gate_al, gate_bh, gate_bl : Out(1)
        Only with ``bridge_style="complementary"``: the bridge's gates.
    hb_en, hb_dir : Out(1)
        Only with ``bridge_style="en_dir"``: EN and DIR.
    hb_in1, hb_in2 : Out(1)
        Only with ``bridge_style="in_in"``: IN1 and IN2.
    probe : Out(Probe)
        Only with ``probe=True``: the PO/PC's outputs and the faults, as they are in each cycle.

    Raises
    ------
    TypeError, ValueError
        For a ``config`` that is not a :class:`~pocore.config.CoreConfig`, or a non-boolean
        ``m_method``, ``mt_method``, ``mean_source``, ``filtered_source``, ``damping``,
        ``differential_encoder``, ``encoder_index`` or ``probe``, an unknown ``bridge_style``, a
        ``dead_time_floor`` that is not an ``int`` from 0 to 63, ``axes`` that is not an ``int``
        from 1 to :data:`~pocore.regs.MAX_AXES`, more axes than the shared current loop serves in a
        PWM segment (:func:`~pocore.current_loop.check_shared_schedule`), or the supply channel in a
        core of more than one axis (its line is the second axis's current on a shared PmodAD1).
    """
    def __init__(self, config=DEFAULT_CONFIG, *, m_method=True, mt_method=True,
                 mean_source=True, damping=True, differential_encoder=False,
                 encoder_index=False, bridge_style="complementary", supply_channel=False,
                 dead_time_floor=0, axes=1, probe=False, filtered_source=False):
        self._config = check_config(config)
        self._m_method = check_bool("M method", m_method)
        self._mt_method = check_bool("M/T method", mt_method)
        self._mean_source = check_bool("Mean source", mean_source)
        self._filtered_source = check_bool("Filtered source", filtered_source)
        self._damping = check_bool("Damping", damping)
        self._differential_encoder = check_bool("Differential encoder", differential_encoder)
        self._encoder_index = check_bool("Encoder index", encoder_index)
        self._probe = check_bool("Probe", probe)
        self._supply_channel = check_bool("Supply channel", supply_channel)
        self._axes = check_axes(axes, self._config)
        if supply_channel and axes > 1:
            raise ValueError(f"The supply channel is for a core of one axis, not {axes}: the "
                             f"ADC's second line carries the second axis's current")
        self._map = register_map(config, bridge_style=bridge_style,
                                 dead_time_floor=dead_time_floor)
        self._dead_time_floor = dead_time_floor
        self._bridge_style = bridge_style
        axis_members = {
            "enc_a": In(1), "enc_b": In(1),
            "adc_cs": Out(1, init=1), "adc_sclk": Out(1, init=1), "adc_sdo": In(1),
            **{pin: Out(1) for pin in BRIDGE_PINS[bridge_style].values()},
        }
        if differential_encoder:
            axis_members.update(enc_a_n=In(1), enc_b_n=In(1))
        if encoder_index:
            axis_members["enc_z"] = In(1)
            if differential_encoder:
                axis_members["enc_z_n"] = In(1)
        if supply_channel:
            axis_members["adc_sdo1"] = In(1)
        if probe:
            axis_members["probe"] = Out(Probe())
        if axes > 1:
            axis_members = {name: member.array(axes) for name, member in axis_members.items()}
        super().__init__({"host_cs_n": In(1, init=1), "host_sclk": In(1), "host_mosi": In(1),
                          "host_miso": Out(1), **axis_members})

    @property
    def config(self):
        """The :class:`~pocore.config.CoreConfig` the core is built for."""
        return self._config

    @property
    def clk_hz(self):
        """System clock, in hertz."""
        return self._config.clk_hz

    @property
    def m_method(self):
        """Whether the M-method estimator is included."""
        return self._m_method

    @property
    def mt_method(self):
        """Whether the M/T-method estimator is included."""
        return self._mt_method

    @property
    def mean_source(self):
        """Whether the PO/PC's mean-current energy source is included."""
        return self._mean_source

    @property
    def filtered_source(self):
        """Whether the PO/PC's filtered-current energy source is included."""
        return self._filtered_source

    @property
    def damping(self):
        """Whether the damping injection is included."""
        return self._damping

    @property
    def differential_encoder(self):
        """Whether the encoder is taken as differential pairs, with the line fault."""
        return self._differential_encoder

    @property
    def encoder_index(self):
        """Whether the encoder's index input is included."""
        return self._encoder_index

    @property
    def bridge_style(self):
        """The bridge's style, one of :data:`~pocore.pwm.BRIDGE_STYLES`."""
        return self._bridge_style

    @property
    def supply_channel(self):
        """Whether the supply channel is included."""
        return self._supply_channel

    @property
    def dead_time_floor(self):
        """The least dead time the PWM uses, in clock cycles."""
        return self._dead_time_floor

    @property
    def axes(self):
        """The axes of the core."""
        return self._axes

    @property
    def features(self):
        """The names of the optional blocks included, of :data:`FEATURES`, in that order."""
        return tuple(name for name in FEATURES if getattr(self, f"_{name}"))

    @property
    def probe_enabled(self):
        """Whether the ``probe`` output is present."""
        return self._probe

    @property
    def register_map(self):
        """The register map."""
        return self._map

    def elaborate(self, platform):
        m = Module()
        m.submodules.regs = regs = RegisterFile(self._map, axes=self._axes)
        m.d.comb += [
            regs.cs_n.eq(self.host_cs_n), regs.sclk.eq(self.host_sclk),
            regs.mosi.eq(self.host_mosi), self.host_miso.eq(regs.miso),
            regs.axis_count.eq(self._axes),
            regs.features.eq(FEATURE_FLAGS.cat(**{name: C(name in self.features, 1)
                                                  for name in FEATURES})),
        ]
        if self._axes == 1:
            self._elaborate_axis(m, "", regs, self)
        else:
            # One current loop, and one M/T estimator's arithmetic, for every axis, in turn.
            config = self._config
            m.submodules.current_loop = shared_loop = SharedCurrentLoop(
                axes=self._axes, current_lsb=config.current_lsb,
                interval_sums=self._mean_source)
            shared_mt = None
            if self._mt_method:
                m.submodules.mtmethod = shared_mt = SharedMTMethodVelocity(
                    axes=self._axes, clk_hz=config.clk_hz, counts_per_rev=config.counts_per_rev,
                    frac_bits=VELOCITY_FRAC_BITS)
            for axis in range(self._axes):
                self._elaborate_axis(m, f"axis{axis}_", AxisView(regs, axis),
                                     AxisView(self, axis), shared_loop=shared_loop,
                                     shared_mt=shared_mt, axis=axis)
        return m

    def _elaborate_axis(self, m, prefix, regs, pins, *, shared_loop=None, shared_mt=None,
                        axis=0):
        """Add one axis's blocks to ``m``, their submodules' names after ``prefix``, wired to
        ``regs`` (its bank of the register file) and ``pins`` (its pins); its current loop is
        ``shared_loop.axis[axis]`` and its M/T estimator ``shared_mt.axis[axis]`` where they are
        shared."""
        submodules = _Prefixed(m, prefix)
        config = self._config
        clk_hz, counts = config.clk_hz, config.counts_per_rev
        differential, index = self._differential_encoder, self._encoder_index
        submodules.decoder = decoder = QuadratureDecoder(differential=differential, index=index)
        frac_bits = VELOCITY_FRAC_BITS
        submodules.tmethod = tmethod = TMethodVelocity(clk_hz=clk_hz, counts_per_rev=counts,
                                                         frac_bits=frac_bits,
                                                         turnaround=self._damping)
        estimators = [tmethod]
        if self._m_method:
            submodules.mmethod = mmethod = MMethodVelocity(clk_hz=clk_hz,
                                                             counts_per_rev=counts)
            estimators.append(mmethod)
        if self._mt_method:
            if shared_mt is None:
                submodules.mtmethod = mtmethod = MTMethodVelocity(
                    clk_hz=clk_hz, counts_per_rev=counts, frac_bits=frac_bits)
            else:
                mtmethod = shared_mt.axis[axis]
            estimators.append(mtmethod)
        mean = self._mean_source
        submodules.channel = channel = CurrentChannel(
            clk_hz=clk_hz, pwm_hz=config.pwm_hz, vref=config.adc_vref_v,
            sensitivity=config.sensor_v_per_a, interval_sums=mean,
            bridge_style=self._bridge_style, adc_lines=2 if self._supply_channel else 1,
            supply_nominal=(config.volts_to_vbus_code(config.supply_v)
                            if self._supply_channel else None),
            shared_loop=shared_loop, axis=axis)
        submodules.po_pc = po_pc = PassivityController(
            velocity_width=tmethod.velocity.shape().width, kt=config.kt_n_m_per_a,
            current_lsb=channel.adc.current_lsb, counts_per_rev=counts, mean_source=mean,
            filtered_source=self._filtered_source)
        if self._filtered_source:
            # The channel's `current` shows a sample from the cycle after its strobe.
            sampled = Signal(name=f"{prefix}sampled")
            m.d.sync += sampled.eq(channel.sample_valid)
            m.d.comb += po_pc.sampled.eq(sampled)

        # Pins.
        m.d.comb += [
            decoder.a.eq(pins.enc_a), decoder.b.eq(pins.enc_b),
            pins.adc_cs.eq(channel.adc_cs), pins.adc_sclk.eq(channel.adc_sclk),
            channel.adc_sdo.eq(pins.adc_sdo),
        ]
        # The encoder's optional lines: the pins that this core has are the decoder's inputs.
        for line in ("a_n", "b_n", "z", "z_n"):
            if hasattr(decoder, line):
                m.d.comb += getattr(decoder, line).eq(getattr(pins, f"enc_{line}"))
        for pin in BRIDGE_PINS[self._bridge_style].values():
            m.d.comb += getattr(pins, pin).eq(getattr(channel, pin))

        # Encoder to the estimators, the PO/PC and the current sums.
        if self._mean_source:
            connect(m, decoder.edges, *(block.edges for block in estimators), po_pc.edges,
                    channel.edges)
            m.d.comb += po_pc.interval.eq(channel.interval)
        else:
            connect(m, decoder.edges, *(block.edges for block in estimators), po_pc.edges)

        # Watchdog on writes of f2.
        submodules.watchdog = watchdog = Watchdog(clk_hz=clk_hz)
        m.d.comb += [watchdog.kick.eq(regs.f2_written), watchdog.limit_ms.eq(regs.watchdog_ms)]
        expired = watchdog.expired
        f2 = Mux(expired, 0, regs.f2.as_signed())

        # Current loop, ADC and PWM.
        m.d.comb += [
            channel.zero_code.eq(regs.zero_code),
            channel.kp.eq(regs.kp), channel.ki.eq(regs.ki), channel.kd.eq(regs.kd),
            channel.kff.eq(regs.kff),
            channel.trip_level.eq(regs.trip_level),
        ]
        floor = self._dead_time_floor
        floored = regs.dead_time < floor
        m.d.comb += channel.dead_time.eq(Mux(floored, floor, regs.dead_time))

        # PO/PC.
        control = data.View(CONTROL, regs.control[:CONTROL.size])
        connect(m, tmethod.estimate, po_pc.estimate)
        connect(m, po_pc.command, channel.command)
        m.d.comb += [
            po_pc.current.eq(channel.current),
            po_pc.f2.eq(f2),
            po_pc.enable.eq(control.pc_enable),
            po_pc.source.eq(control.source),
            po_pc.po_reset.eq(control.po_reset),
            po_pc.pc_cap.eq(regs.pc_cap),
            po_pc.current_limit.eq(regs.current_limit),
            po_pc.deadband.eq(regs.deadband),
        ]

        # Damping injection, on the T-method velocity, into the PO/PC's sum.
        if self._damping:
            submodules.damper = damper = DampingInjector(
                clk_hz=clk_hz, velocity_width=tmethod.velocity.shape().width,
                frac_bits=frac_bits, kt=config.kt_n_m_per_a,
                current_lsb=channel.adc.current_lsb, counts_per_rev=counts)
            connect(m, tmethod.estimate, damper.estimate)
            m.d.comb += [
                damper.b_inj.eq(regs.b_inj),
                damper.mode.as_value().eq(regs.damping_mode),
                damper.threshold.eq(regs.damping_threshold),
                damper.release_ms.eq(regs.damping_release_ms),
                damper.f2.eq(f2),
                po_pc.damping.eq(damper.damping),
            ]
            # Registered on its way to the telemetry, as the PC is.
            m.d.sync += regs.damping.eq(damper.damping)

        # Faults: sticky; any one turns the axis's bridge off, and holds its loop at rest, until
        # the host clears it, as the global off does every axis's. The loop's own trip latch is
        # cleared with the register bit.
        faulted = regs.faults != 0
        off = faulted | regs.global_off
        # The loop's trip latch holds until the register bit is cleared, so the bit is set on
        # the latch's rising edge only: set by the level, it could never be cleared.
        trip_seen = Signal()
        m.d.sync += trip_seen.eq(channel.fault)
        tripped = channel.fault & ~trip_seen
        # The supply's levels, checked with every sample: one register stage, then the fault.
        under, over = Signal(), Signal()
        if self._supply_channel:
            m.d.sync += [under.eq(0), over.eq(0)]
            with m.If(channel.sample_valid):
                m.d.sync += [under.eq(channel.code1 < regs.uv_level),
                             over.eq(channel.code1 > regs.ov_level)]
            m.d.comb += [channel.adc_sdo1.eq(pins.adc_sdo1), regs.vbus.eq(channel.code1)]
        m.d.comb += [
            regs.faults_set.eq(FAULTS.cat(
                over_current=tripped, encoder=decoder.error, watchdog=expired,
                adc=channel.adc_error,
                encoder_line=decoder.line_fault if differential else C(0, 1),
                under_voltage=under, over_voltage=over)),
            channel.fault_in.eq(off),
            channel.hold.eq(off),
            channel.clear_fault.eq(~regs.faults[FAULT_BITS["over_current"]]),
        ]

        # Telemetry.
        samples = Signal(16)
        with m.If(channel.sample_valid):
            m.d.sync += samples.eq(samples + 1)
        # The PO/PC's combinational outputs are registered on their way to the telemetry.
        m.d.sync += [
            regs.status.eq(STATUS.cat(pc_active=po_pc.pc_active,
                                      pc_saturated=po_pc.pc_saturated,
                                      loop_saturated=channel.saturated, faulted=faulted,
                                      watchdog_expired=expired,
                                      index_seen=decoder.index_seen if index else C(0, 1),
                                      dead_time_floored=floored)),
            regs.pc.eq(po_pc.pc),
        ]
        m.d.comb += [
            regs.sample_count.eq(samples),
            regs.position.eq(decoder.position),
            regs.velocity.eq(tmethod.velocity),
            regs.period.eq(tmethod.period),
            regs.current.eq(channel.current),
            regs.iref.eq(po_pc.iref),
            regs.po.eq(po_pc.po),
            regs.dissipated.eq(po_pc.dissipated),
        ]
        if self._m_method:
            m.d.comb += regs.velocity_m.eq(mmethod.velocity)
        if self._mt_method:
            m.d.comb += regs.velocity_mt.eq(mtmethod.estimate.velocity)
        if index:
            m.d.comb += regs.index_position.eq(decoder.index_position)
        if self._probe:
            probe = pins.probe
            m.d.comb += [probe.pc.eq(po_pc.pc), probe.iref.eq(po_pc.iref),
                         probe.po.eq(po_pc.po), probe.faults.eq(regs.faults)]
            if self._damping:
                m.d.comb += probe.damping.eq(damper.damping)


class _Prefixed:
    """``m.submodules`` with every name after a prefix: an axis's blocks in a core of several."""
    def __init__(self, m, prefix):
        object.__setattr__(self, "_m", m)
        object.__setattr__(self, "_prefix", prefix)

    def __setattr__(self, name, value):
        self._m.submodules[self._prefix + name] = value
