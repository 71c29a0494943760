# amaranth: UnusedElaboratable=no
# (A CurrentChannel whose parameters fail leaves its PWM or ADC reader unused; the channel
# itself still warns if it is never used.)
"""Current acquisition and the current loop (Han & Ryu 2008, §4.2).

* :class:`ADCReader` reads an AD7476A-class 12-bit SPI ADC behind an ACS712-class Hall sensor and
  turns each code into a signed current.
* :class:`CurrentLoop` runs a PD controller, with optional feed-forward and integral terms, once
  per current sample (200 kHz when the PWM's ``sample`` strobe triggers the ADC). It trips a
  latched over-current fault, and it accumulates the samples between encoder edges for the
  passivity observer.
* :class:`SharedCurrentLoop` is the current loops of several axes, each a :class:`CurrentLoop`
  bit for bit, computed in turn by one multiplier.

Fixed-point formats
-------------------
Currents
    Signed integers in ADC codes: one LSB is ``vref / 4096 / sensitivity`` amperes
    (:attr:`ADCReader.current_lsb`, 4.36 mA for a 3.3 V reference and 185 mV/A). Positive current
    flows from bridge leg A to leg B, the direction a positive duty drives.
Gains
    Unsigned UQ12.4: the raw value over 16, in duty LSBs per current LSB (per sample for
    ``ki``). :meth:`CurrentLoop.gains_from_si` converts from volts per ampere.
Duty
    Signed Q1.15, the fraction of the supply voltage: the :class:`~pocore.pwm.PWM`'s input.
"""

import math

from amaranth.hdl import C, Cat, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, wiring
from amaranth.lib.wiring import In, Out

from ._hdl import fits, indexed_name, round_robin, saturate, select
from ._validate import check_bool, check_clock_hz, check_int, check_real
from .config import ADC_BITS, DEFAULT_CONFIG
from .interfaces import (
    ADCTrigger,
    CurrentCommand,
    CurrentSamples,
    EncoderEdges,
    alias,
    connect,
)

__all__ = ["ADCReader", "CurrentLoop", "SharedCurrentLoop", "FRONT_PHASES",
           "SHARED_STROBE_CYCLES", "CurrentChannel",
           "check_shared_schedule", "IntervalSum", "GAIN_FRAC_BITS", "DEFAULT_GAINS", "STYLE_GAINS"]

#: Fractional bits of the loop gains.
GAIN_FRAC_BITS = 4

#: Default gains in SI units. PD as in the paper, plus a feed-forward of the nominal winding
#: resistance (which removes the steady-state error a PD leaves) and a slow integral that
#: absorbs a resistance mismatch.
DEFAULT_GAINS = {"kp_v_per_a": 12.0, "ki_v_per_a_s": 5e3, "kd_v_s_per_a": 2e-5,
                 "kff_v_per_a": 2.2}

#: Default gains in SI units for each bridge style of :data:`~pocore.pwm.BRIDGE_STYLES`. The
#: synchronous styles (complementary, IN/IN) take :data:`DEFAULT_GAINS`. An EN/DIR bridge loses
#: two diode drops against the current between pulses, and its conduction turns discontinuous
#: near zero current, so its integral does real work: ``ki = kp * R / L`` (1.1e5 V/(A·s) for
#: the reference winding's 2.2 Ω and 0.24 mH), a PI whose zero cancels the winding's pole.
STYLE_GAINS = {
    "complementary": DEFAULT_GAINS,
    "en_dir": {**DEFAULT_GAINS, "ki_v_per_a_s": 1.1e5},
    "in_in": DEFAULT_GAINS,
}


class ADCReader(wiring.Component):
    """SPI master for an AD7476A-class ADC: CS, SCLK and SDO, 16 clocks per conversion.

    A ``trigger`` lowers CS, which samples the analog input. SDO is read at each of the 16 SCLK
    falling edges, as the part presents each bit after the previous falling edge (the first
    leading zero after CS falls): four leading zeros, then 12 data bits, MSB first. CS then
    rises and stays high for at least the quiet time before the next conversion.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    sclk_hz : float
        Highest SCLK frequency wanted, in hertz: at most 20 MHz and at most ``clk_hz / 2``. The
        SCLK used is ``clk_hz / (2 * ceil(clk_hz / (2 * sclk_hz)))`` (:attr:`sclk_hz`).
    vref : float
        ADC reference voltage, in volts. Default 3.3 (a PmodAD1 on a 3.3 V supply).
    sensitivity : float
        Hall sensor sensitivity, in volts per ampere. Default 0.185 (ACS712-05B).
    quiet_s : float
        Least time CS stays high between conversions, in seconds. Default 50 ns (the AD7476A's
        t_QUIET).
    lines : int
        Data lines read in each conversion: 1 (default), or 2 for a PmodAD1's two AD7476As,
        which share CS and SCLK; the second (D1) gives ``sdo1`` and ``code1``.

    Members
    -------
    trigger : In(ADCTrigger)
        ``strobe`` starts a conversion. It is ignored (and ``overrun`` strobes) while a
        conversion is under way.
    cs : Out(1)
        Chip select, active low.
    sclk : Out(1)
        Serial clock, idle high.
    sdo : In(1)
        Serial data from the ADC.
    zero_code : In(unsigned(12))
        ADC code at zero current (the Hall sensor's offset, VCC/2), set at run time. Typical:
        3103 (2.5 V on a 3.3 V reference).
    code : Out(unsigned(12))
        Last ADC code.
    samples : Out(CurrentSamples(current_lsb))
        ``payload`` is ``code - zero_code``: the current in ADC LSBs (scale :attr:`current_lsb`),
        positive when it flows from leg A to leg B (the sensor's sense), held; ``valid`` strobes
        in the first cycle that shows a new one. The properties ``sample`` and ``sample_valid``
        are these two signals.
    sdo1 : In(1)
        With ``lines=2``: serial data from the second ADC.
    code1 : Out(unsigned(12))
        With ``lines=2``: the second ADC's last code, updated with ``samples.valid``; one code
        is :attr:`code_lsb_v` volts at that ADC's input.
    error : Out(1)
        Strobe with ``samples.valid`` when the four leading bits of a line were not zero (no ADC
        answering, or SDO stuck high).
    overrun : Out(1)
        Strobe when a trigger was ignored.

    Latency
    -------
    ``samples.valid`` strobes :attr:`conversion_cycles` cycles after the trigger.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range.
    """
    def __init__(self, *, clk_hz, sclk_hz=12e6, vref=DEFAULT_CONFIG.adc_vref_v,
                 sensitivity=DEFAULT_CONFIG.sensor_v_per_a, quiet_s=50e-9, lines=1):
        self._clk_hz = check_clock_hz(clk_hz)
        sclk_hz = check_real("SCLK frequency", sclk_hz, positive=True, maximum=20e6)
        if sclk_hz > self._clk_hz / 2:
            raise ValueError(f"SCLK frequency must be at most half the clock "
                             f"({self._clk_hz / 2:g} Hz), not {sclk_hz:g}")
        self._half = math.ceil(self._clk_hz / (2 * sclk_hz) - 1e-9)
        self._vref = check_real("Reference voltage", vref, positive=True)
        self._sensitivity = check_real("Sensitivity", sensitivity, positive=True)
        quiet_s = check_real("Quiet time", quiet_s, minimum=0.0)
        self._quiet = max(1, math.ceil(quiet_s * self._clk_hz - 1e-9))
        self._lines = check_int("Data lines", lines, minimum=1, maximum=2)
        second = {"sdo1": In(1), "code1": Out(unsigned(12))} if lines == 2 else {}
        super().__init__({
            **second,
            "trigger": In(ADCTrigger()),
            "cs": Out(1, init=1),
            "sclk": Out(1, init=1),
            "sdo": In(1),
            "zero_code": In(unsigned(12)),
            "code": Out(unsigned(12)),
            "samples": Out(CurrentSamples(self.current_lsb)),
            "error": Out(1),
            "overrun": Out(1),
        })

    @property
    def clk_hz(self):
        """Clock frequency, in hertz."""
        return self._clk_hz

    @property
    def sclk_hz(self):
        """SCLK frequency used, in hertz."""
        return self._clk_hz / (2 * self._half)

    @property
    def lines(self):
        """Data lines read in each conversion."""
        return self._lines

    @property
    def code_lsb_v(self):
        """Volts per ADC code at a converter's input: ``vref / 2**12``."""
        return self._vref / (1 << ADC_BITS)

    @property
    def half_period_cycles(self):
        """Clock cycles per SCLK half period."""
        return self._half

    @property
    def quiet_cycles(self):
        """Least clock cycles CS stays high between conversions."""
        return self._quiet

    @property
    def conversion_cycles(self):
        """Cycles from a trigger to ``samples.valid``."""
        return 33 * self._half + 1

    @property
    def current_lsb(self):
        """Current per LSB of ``samples.payload``, in amperes."""
        return self.code_lsb_v / self._sensitivity

    sample = alias("samples.payload")
    sample_valid = alias("samples.valid")

    def elaborate(self, platform):
        m = Module()
        half = self._half
        timer = Signal(range(max(half, self._quiet) + 1))
        bits = Signal(range(17))
        shift = Signal(16)
        # One shift register a data line; the second line's bits are taken at the same edges.
        lines = [(self.sdo, shift)]
        if self._lines == 2:
            shift1 = Signal(16)
            lines.append((self.sdo1, shift1))
        shift_in = [register.eq(Cat(sdo, register)) for sdo, register in lines]
        leading_bits = [register[12:] != 0 for _, register in lines]

        m.d.sync += [self.sample_valid.eq(0), self.error.eq(0), self.overrun.eq(0)]
        with m.FSM():
            with m.State("Idle"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.If(self.trigger.strobe):
                    with m.If(timer == 0):
                        m.d.sync += [self.cs.eq(0), timer.eq(half - 1), bits.eq(0)]
                        m.next = "Setup"
                    with m.Else():
                        m.d.sync += self.overrun.eq(1)
            with m.State("Setup"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.Else():
                    m.d.sync += [self.sclk.eq(0), *shift_in, bits.eq(1), timer.eq(half - 1)]
                    m.next = "Low"
            with m.State("Low"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.Else():
                    m.d.sync += [self.sclk.eq(1), timer.eq(half - 1)]
                    m.next = "High"
            with m.State("High"):
                with m.If(timer != 0):
                    m.d.sync += timer.eq(timer - 1)
                with m.Elif(bits == 16):
                    m.d.sync += [
                        self.cs.eq(1),
                        timer.eq(self._quiet - 1),
                        self.code.eq(shift[:12]),
                        self.sample.eq(shift[:12] - self.zero_code),
                        self.sample_valid.eq(1),
                        self.error.eq(Cat(*leading_bits).any()),
                    ]
                    if self._lines == 2:
                        m.d.sync += self.code1.eq(shift1[:12])
                    m.next = "Idle"
                with m.Else():
                    m.d.sync += [self.sclk.eq(0), *shift_in, bits.eq(bits + 1),
                                 timer.eq(half - 1)]
                    m.next = "Low"
        # A trigger while converting is an overrun too.
        with m.If(self.trigger.strobe & (self.cs == 0)):
            m.d.sync += self.overrun.eq(1)
        return m


class IntervalSum(data.StructLayout):
    """Current samples accumulated between two encoder edges.

    Members
    -------
    sum : signed(32)
        Sum of the samples, in current LSBs; saturates.
    count : unsigned(16)
        Number of samples; saturates.
    """
    def __init__(self):
        super().__init__({"sum": signed(32), "count": unsigned(16)})


def _interval_members(present):
    """The members that carry the interval sums, if ``present``: the encoder's edges in, the sums
    out."""
    if not present:
        return {}
    return {"edges": In(EncoderEdges()), "interval": Out(IntervalSum()),
            "interval_valid": Out(1)}


def _loop_members(current_lsb, interval_sums):
    """The members of one current loop: :class:`CurrentLoop`'s, and each axis's of a
    :class:`SharedCurrentLoop`."""
    return {
        "samples": In(CurrentSamples(current_lsb)),
        "command": In(CurrentCommand(current_lsb)),
        "kp": In(unsigned(16)),
        "ki": In(unsigned(16)),
        "kd": In(unsigned(16)),
        "kff": In(unsigned(16)),
        "trip_level": In(unsigned(15)),
        "clear_fault": In(1),
        "hold": In(1),
        "duty": Out(signed(16)),
        "current": Out(signed(16)),
        "error": Out(signed(16)),
        "saturated": Out(1),
        "reverse": Out(1),
        "fault": Out(1),
        **_interval_members(interval_sums),
    }


class _LoopBlock(wiring.Component):
    """What :class:`CurrentLoop` and :class:`SharedCurrentLoop` have alike: their parameters, the
    scales of their ports, and the integral's bounds; ``members_of`` turns one loop's members into
    the block's."""
    def __init__(self, members_of, *, current_lsb, interval_sums):
        self._current_lsb = check_real("Current LSB", current_lsb, positive=True)
        self._interval_sums = check_bool("Interval sums", interval_sums)
        super().__init__(members_of(_loop_members(current_lsb, interval_sums)))

    @property
    def interval_sums(self):
        """Whether each loop accumulates its samples between encoder edges."""
        return self._interval_sums

    @property
    def current_lsb(self):
        """Current per LSB of the samples, ``iref`` and ``current``, in amperes."""
        return self._current_lsb

    @property
    def duty_lsb(self):
        """Duty per LSB of ``duty``, as a fraction of the supply voltage."""
        return 2.0 ** -15

    #: Largest magnitude of the integral, in products' units (duty LSBs << GAIN_FRAC_BITS): the
    #: largest symmetric 20-bit value, which is full duty (and a fraction of an LSB) once shifted,
    #: so that the clamp is a test of the sign bits.
    INTEGRAL_WIDTH = 20
    INTEGRAL_LIMIT = (1 << (INTEGRAL_WIDTH - 1)) - 1


class CurrentLoop(_LoopBlock):
    """Current controller: PD with optional feed-forward and integral terms, run per sample.

    On every current sample ``i``, with ``e = iref - i`` and ``de`` the change of ``e`` since the
    last sample (both saturated to 16 bits)::

        integral = clamp(integral + ki * e, ±INTEGRAL_LIMIT)   # held while the duty is
                                                               # saturated that way
        duty     = clamp((kp * e + kd * de + kff * iref + integral) >> 4, ±32767)

    One multiplier is shared by the four products, so the duty is ready :attr:`latency` cycles
    after the sample. The duty and the integral are 0 while the fault is latched.

    An over-current trip latches ``fault`` when ``|i| > trip_level``; ``fault`` drives the PWM's
    fault input and clears only on ``clear_fault``.

    Sign convention
    ---------------
    A current is positive when it flows from bridge leg A to leg B, the direction a positive
    ``duty`` drives; the motor's torque ``Kt·i`` then moves the position up.

    Typical run-time inputs
    -----------------------
    The gains of :data:`DEFAULT_GAINS` through :meth:`gains_from_si`; ``trip_level`` about 1.5
    times the largest current wanted (3 A, 688 LSBs at the default scale). As ports they reset
    to 0, which leaves the loop at rest and trips at any current; :class:`~pocore.top.Top`'s
    registers reset to the typical values.

    Parameters
    ----------
    current_lsb : float
        Current per LSB of the samples and of ``iref``, in amperes: the :class:`ADCReader`'s
        :attr:`~ADCReader.current_lsb`. It sets only the scale that the interfaces carry (the
        gains are per LSB). Default the reference build's.
    interval_sums : bool
        Accumulate the samples between encoder edges (``edges``, ``interval`` and
        ``interval_valid``), for the passivity observer's mean current. Default ``True``;
        without them the block has none of those three ports.

    Members
    -------
    samples : In(CurrentSamples(current_lsb))
        Measured currents, in current LSBs, from :class:`ADCReader`'s ``samples``. The
        properties ``sample`` and ``sample_valid`` are its ``payload`` and ``valid``.
    command : In(CurrentCommand(current_lsb))
        ``iref``, the current reference, in current LSBs; a sample uses its value of the cycle
        before ``samples.valid``. The property ``iref`` is this signal.
    kp, ki, kd, kff : In(unsigned(16))
        Gains, UQ12.4 in duty LSBs per current LSB (``ki`` per sample).
    trip_level : In(unsigned(15))
        Over-current level, in current LSBs.
    clear_fault : In(1)
        Clears the latched fault (it relatches at once if the current is still over the level).
    hold : In(1)
        Holds the loop at rest like the fault does (duty 0, integral 0), for faults raised
        elsewhere.
    edges : In(EncoderEdges)
        Encoder counts: each ``step`` ends the current accumulation interval (with
        ``interval_sums``; the property ``step`` is ``edges.step``).
    duty : Out(signed(16))
        Duty for the PWM, signed Q1.15.
    current : Out(signed(16))
        Last measured current, in current LSBs.
    error : Out(signed(16))
        Last current error ``e``, in current LSBs.
    saturated : Out(1)
        The last duty was clamped.
    reverse : Out(1)
        1 while the reference of the last sample was negative, held while it is 0: the
        direction an ``"en_dir"`` bridge is set to (:class:`~pocore.pwm.PWM`'s ``reverse``).
    fault : Out(1)
        Over-current fault, latched.
    interval : Out(IntervalSum())
        At each ``step``, the samples accumulated since the previous one (a sample arriving with
        the ``step`` belongs to the interval that ends), held until the next (with
        ``interval_sums``).
    interval_valid : Out(1)
        Strobe in the first cycle that shows a new ``interval`` (with ``interval_sums``).

    Latency
    -------
    ``duty`` changes :attr:`latency` cycles after ``samples.valid``; ``fault`` latches two
    cycles after the offending sample.

    Raises
    ------
    TypeError
        If ``interval_sums`` is not a ``bool``.
    """
    def __init__(self, *, current_lsb=DEFAULT_CONFIG.current_lsb, interval_sums=True):
        super().__init__(lambda members: members, current_lsb=current_lsb,
                         interval_sums=interval_sums)

    sample = alias("samples.payload")
    sample_valid = alias("samples.valid")
    iref = alias("command.iref")
    step = alias("edges.step")

    latency = 9

    @staticmethod
    def gains_from_si(*, kp_v_per_a=0.0, ki_v_per_a_s=0.0, kd_v_s_per_a=0.0, kff_v_per_a=0.0,
                      supply_v, current_lsb, sample_hz):
        """Return raw ``(kp, ki, kd, kff)`` gains for gains in SI units.

        A proportional gain of K V/A gives ``K * current_lsb / supply_v`` of the supply per LSB
        of error; ``ki`` integrates once per sample and ``kd`` differences once per sample.

        Raises
        ------
        ValueError
            If a gain is negative or does not fit UQ12.4.
        """
        duty_per_volt = (1 << 15) / supply_v
        scale = current_lsb * duty_per_volt * (1 << GAIN_FRAC_BITS)
        si = {"kp": (kp_v_per_a, "V/A"), "ki": (ki_v_per_a_s, "V/(A·s)"),
              "kd": (kd_v_s_per_a, "V·s/A"), "kff": (kff_v_per_a, "V/A")}
        raw = {
            "kp": kp_v_per_a * scale,
            "ki": ki_v_per_a_s * scale / sample_hz,
            "kd": kd_v_s_per_a * scale * sample_hz,
            "kff": kff_v_per_a * scale,
        }
        top = ((1 << 16) - 1) / (1 << GAIN_FRAC_BITS)
        for name, value in raw.items():
            if not 0 <= round(value) < 1 << 16:
                given, unit = si[name]
                raise ValueError(
                    f"Gain {name} of {given:g} {unit} is {value / (1 << GAIN_FRAC_BITS):g} duty "
                    f"LSBs per current LSB, outside UQ12.4 (0 to {top:g})")
        return tuple(round(raw[name]) for name in ("kp", "ki", "kd", "kff"))

    def elaborate(self, platform):
        m = Module()
        _elaborate_loops(m, [self], self._interval_sums, registered_strobes=False)
        return m


#: Cycles that one sample holds the front of a current loop's arithmetic, its phases 1 to 5 of 8:
#: the stride of a :class:`SharedCurrentLoop`'s schedule.
FRONT_PHASES = 5
#: Cycles that a :class:`SharedCurrentLoop` adds to a :class:`CurrentLoop`'s latency: the
#: register that takes the samples' strobes.
SHARED_STROBE_CYCLES = 1


class SharedCurrentLoop(_LoopBlock):
    """The current loops of several axes, computed in turn by one multiplier.

    Each axis is a :class:`CurrentLoop`: the same members, at ``axis[k]``, the same arithmetic,
    bit for bit (its model is :class:`~pocore.models.CurrentLoopModel`), its own gains, trip
    latch, hold and interval sums. Only the sequence of phases that computes a duty is shared.
    Its front stage (the multiplier's four products) holds a sample for :data:`FRONT_PHASES`
    cycles; its back stage (the integral and the clamp) finishes one sample while the front
    takes the next. The axes' samples take the front in turn. A sample that finds it busy waits;
    when it comes free, it goes to the first waiting axis after the one served last (round
    robin), so that a sample waits for every other axis at most once.

    Schedule
    --------
    Samples of every axis in the same cycle, as the PWMs of a core in step give them: axis
    ``k``'s duty changes :meth:`latency` ``(k)`` ``= 10 + 5 k`` cycles after the sample, axis
    0's a cycle after a :class:`CurrentLoop`'s (the register that takes the strobes,
    :data:`SHARED_STROBE_CYCLES`). Samples at any times: every duty changes within
    :attr:`worst_latency` ``= 5 axes + 5`` cycles of its sample, as long as the samples of one
    axis are at least that far apart (a sample closer to the one before corrupts that one's
    duty, as in a :class:`CurrentLoop`, where it restarts the computation).

    Parameters
    ----------
    axes : int
        Number of axes, at least 1.
    current_lsb : float
        Current per LSB of the samples and of ``iref``, in amperes, as :class:`CurrentLoop`'s.
    interval_sums : bool
        Accumulate each axis's samples between its encoder edges, as :class:`CurrentLoop`'s.
        Default ``True``.

    Members
    -------
    axis : Out(CurrentLoop's signature).array(axes)
        The axes: ``axis[k]`` has the members of a :class:`CurrentLoop`, in the same formats
        and units (``axis[k].samples``, ``axis[k].command``, ``axis[k].kp`` ...,
        ``axis[k].duty`` ...).

    Raises
    ------
    TypeError
        If ``axes`` is not an integer or ``interval_sums`` not a ``bool``.
    ValueError
        If ``axes`` is smaller than 1.
    """
    def __init__(self, *, axes, current_lsb=DEFAULT_CONFIG.current_lsb, interval_sums=True):
        self._axes = check_int("Axes", axes, minimum=1)
        super().__init__(lambda members: {"axis": Out(wiring.Signature(members)).array(axes)},
                         current_lsb=current_lsb, interval_sums=interval_sums)

    @property
    def axes(self):
        """Number of axes."""
        return self._axes

    @staticmethod
    def latency(axis):
        """Cycles from a sample to axis ``axis``'s new duty when every axis samples in the same
        cycle: ``CurrentLoop.latency + SHARED_STROBE_CYCLES + FRONT_PHASES * axis``."""
        return CurrentLoop.latency + SHARED_STROBE_CYCLES + FRONT_PHASES * axis

    @property
    def worst_latency(self):
        """Most cycles from any axis's sample to its new duty, whenever the samples come:
        the last axis's :meth:`latency`."""
        return self.latency(self._axes - 1)

    def elaborate(self, platform):
        m = Module()
        _elaborate_loops(m, list(self.axis), self._interval_sums, registered_strobes=True)
        return m


def check_shared_schedule(axes, deadline):
    """Check that a :class:`SharedCurrentLoop` of ``axes`` axes gives every axis its duty within
    ``deadline`` cycles of its sample (a :attr:`CurrentChannel.duty_deadline`).

    Raises
    ------
    ValueError
        If the last axis's duty comes later.
    """
    latency = SharedCurrentLoop.latency(axes - 1)
    if latency > deadline:
        most = max(0, (deadline - SharedCurrentLoop.latency(0)) // FRONT_PHASES + 1)
        raise ValueError(
            f"A current loop shared by {axes} axes gives the last its duty {latency} cycles "
            f"after its sample, but the PWM latches the next segment's duty {deadline} cycles "
            f"after the sample: at most {most} axes fit (a faster clock or a lower PWM "
            f"frequency leaves more)")


def _duty_deadline(pwm, adc):
    # The centre-aligned PWM triggers the ADC one cycle into a segment, and the on-time it
    # latches for the next segment comes from the duty of three cycles before that one starts.
    return pwm.segment_cycles - 4 - adc.conversion_cycles


def _elaborate_loops(m, loops, interval_sums, *, registered_strobes):
    """Add to ``m`` the control arithmetic of ``loops``, interfaces with :class:`CurrentLoop`'s
    members: one multiplier and one sequence of phases, which the samples of the loops take in
    turn (round robin), their strobes through a register if ``registered_strobes``. The loops'
    samples are captured, and their faults, holds and interval sums kept, each on its own."""
    count = len(loops)

    def named(name, k):
        return indexed_name(name, k, count)

    e = [Signal(signed(16), name=named("e", k)) for k in range(count)]
    e_prev = [Signal(signed(16), name=named("e_prev", k)) for k in range(count)]
    iref = [Signal(signed(16), name=named("iref", k)) for k in range(count)]
    integral = [Signal(signed(16 + GAIN_FRAC_BITS + 2), name=named("integral", k))
                for k in range(count)]
    de = Signal(signed(16))
    acc = Signal(signed(40))
    # A sample's arithmetic is eight phases in two stages: the front (phases 1 to 5) chooses
    # the multiplier's four operands and sums three products, the back (6 to 8) updates the
    # integral, adds it and clamps the duty. The front takes the next sample while the back
    # finishes the last: the back's accumulator writes fall in the next sample's phases 1 and
    # 2, and its clamp reads the sum in the cycle that the next sample's first product is
    # written.
    # A loop alone needs no overlap: one counter is both stages' phase.
    phase = Signal(range(9 if count == 1 else FRONT_PHASES + 1))  # the front's, 0 when free
    back = phase if count == 1 else Signal(range(9))  # the back's, 6 to 8, 0 when it is free
    turn = Signal(range(count))              # the loop whose sample is in the front
    back_turn = Signal(range(count))         # ... and in the back

    def of_loops(name, index):
        return select([getattr(loop, name) for loop in loops], index)

    e_now, e_prev_now, iref_now = select(e, turn), select(e_prev, turn), select(iref, turn)
    e_back, integral_back = select(e, back_turn), select(integral, back_turn)
    duty_back, saturated_back = of_loops("duty", back_turn), of_loops("saturated", back_turn)

    # The shared multiplier: a gain times a signed 16-bit operand, chosen by `phase`, with
    # its operands and its product registered (the DSP's registers), so each step is one
    # short path; a product is ready two phases after its operands are chosen.
    gain = Signal(unsigned(16))
    operand = Signal(signed(16))
    gain_in = Signal(unsigned(16))
    operand_in = Signal(signed(16))
    product = Signal(signed(33))
    m.d.sync += [gain_in.eq(gain), operand_in.eq(operand), product.eq(gain_in * operand_in)]
    with m.Switch(phase):
        with m.Case(1):
            m.d.comb += [gain.eq(of_loops("kp", turn)), operand.eq(e_now)]
        with m.Case(2):
            m.d.comb += [gain.eq(of_loops("kd", turn)), operand.eq(de)]
        with m.Case(3):
            m.d.comb += [gain.eq(of_loops("kff", turn)), operand.eq(iref_now)]
        with m.Case(4):
            m.d.comb += [gain.eq(of_loops("ki", turn)), operand.eq(e_now)]

    # Each sample is captured by its loop: the error, the reference and the direction.
    for k, loop in enumerate(loops):
        sample, valid = loop.samples.payload, loop.samples.valid
        # The reference is registered on the way in: the PO/PC's combinational output path
        # ends here, not in the error's subtraction.
        iref_in = Signal(signed(16), name=named("iref_in", k))
        m.d.sync += iref_in.eq(loop.command.iref)
        with m.If(valid):
            m.d.sync += [
                loop.current.eq(sample),
                e[k].eq(saturate(iref_in - sample, 16)),
                iref[k].eq(iref_in),
            ]
            with m.If(iref_in != 0):
                m.d.sync += loop.reverse.eq(iref_in < 0)

    # One loop starts its phases at its sample. Several take the front in turn: a sample waits,
    # pending, until the front is free, and the free front goes to the first loop with a sample
    # from the one after the last served, so that each waits for every other at most once.
    strobes = Cat(loop.samples.valid for loop in loops)
    if registered_strobes:
        # A shared loop takes the strobes through a register of its own: with the axes spread
        # over the device, the route from a far axis's ADC reader into the arbiter was the
        # core's critical path (8 axes on the ULX3S: 61.7 MHz, 12.5 ns of its 16.2 in routing).
        # It costs every duty a cycle (SHARED_STROBE_CYCLES).
        registered = Signal(count, name="strobes")
        m.d.sync += registered.eq(strobes)
        strobes = registered
    if count == 1:
        restart = strobes[0]
    else:
        restart = C(0, 1)
        start, chosen = round_robin(m, strobes, (phase == 0) | (phase == FRONT_PHASES))

    # Whether phase 6 holds the integral: while the last duty was clamped in the direction e
    # would push. A loop alone decides in phase 6. Several decide in the front's phase 5, from
    # the state that phase 6 would read, and take the integral into a register with it: the
    # select by `back_turn` of an axis's duty, saturation and integral, into the integral's
    # write, was the 8-axis ULX3S build's critical path (74.7 MHz, 10.8 ns of its 13.4 in
    # routing). In phase 5 the back is idle and no other sample of the same loop can come, so
    # phase 6 would read the same values, or 0 where the loop's fault or hold clears them.
    def holds(e_, duty_, saturated_):
        return saturated_ & ((e_ > 0) == (duty_ > 0))

    if count == 1:
        held = holds(e_back, duty_back, saturated_back)
        integral_before = integral_back
    else:
        held = Signal(name="held")
        integral_before = Signal.like(integral[0], name="integral_before")
        cleared = of_loops("fault", turn) | of_loops("hold", turn)
        with m.If(phase == 5):
            m.d.sync += [
                held.eq(~cleared & holds(e_now, of_loops("duty", turn),
                                         of_loops("saturated", turn))),
                integral_before.eq(Mux(cleared, 0, select(integral, turn))),
            ]

    def back_stage(opener):
        # Phase 6: ki * e, unless the integral is held.
        with opener(back == 6):
            grown = Signal(signed(34))
            m.d.comb += grown.eq(integral_before + product)
            with m.If(~held):
                m.d.sync += integral_back.eq(saturate(grown, CurrentLoop.INTEGRAL_WIDTH,
                                                      symmetric=True))
            m.d.sync += back.eq(7)
        with m.Elif(back == 7):
            m.d.sync += [acc.eq(acc + integral_back), back.eq(8)]
        with m.Elif(back == 8):
            shifted = acc >> GAIN_FRAC_BITS
            m.d.sync += [
                duty_back.eq(saturate(shifted, 16, symmetric=True)),
                saturated_back.eq(~fits(shifted, 16, symmetric=True)),
                of_loops("error", back_turn).eq(e_back),
                back.eq(0),
            ]

    with m.If(restart):
        m.d.sync += [back.eq(0), phase.eq(1)]
    with m.Elif(phase == 1):
        m.d.sync += [de.eq(saturate(e_now - e_prev_now, 16)), e_prev_now.eq(e_now),
                     phase.eq(2)]
    with m.Elif(phase == 2):
        m.d.sync += phase.eq(3)                                         # kp * e on its way
    with m.Elif(phase == 3):
        m.d.sync += [acc.eq(product), phase.eq(4)]                      # kp * e
    with m.Elif(phase == 4):
        m.d.sync += [acc.eq(acc + product), phase.eq(5)]                # kd * de
    with m.Elif(phase == 5):
        m.d.sync += [acc.eq(acc + product), phase.eq(0),                # kff * iref
                     back.eq(6), back_turn.eq(turn)]
    # A loop alone has one chain of phases, which its restart overrides; several run the back
    # beside the front.
    if count == 1:
        back_stage(m.Elif)
    else:
        back_stage(m.If)

    if count > 1:
        with m.If(start):
            m.d.sync += [phase.eq(1), turn.eq(chosen)]

    for k, loop in enumerate(loops):
        # Over-current trip, latched; the loop output is forced to 0 while it holds. The test
        # is registered, a path of its own; the duty it forces to 0 comes later still. It is
        # `|i| > trip_level` as two comparisons side by side, not a negation and then one: the
        # sample comes from each axis's ADC reader, at 8 axes across the device.
        over = Signal(name=named("over", k))
        sample = loop.samples.payload
        m.d.sync += over.eq(loop.samples.valid
                            & ((sample > loop.trip_level) | (sample + loop.trip_level < 0)))
        with m.If(loop.clear_fault):
            m.d.sync += loop.fault.eq(0)
        with m.If(over):
            m.d.sync += loop.fault.eq(1)
        with m.If(loop.fault | loop.hold):
            m.d.sync += [loop.duty.eq(0), integral[k].eq(0), e_prev[k].eq(0),
                         loop.saturated.eq(0)]
        if interval_sums:
            _elaborate_interval_sums(m, loop, lambda name: named(name, k))


def _elaborate_interval_sums(m, loop, named):
    # Samples between encoder edges, for the passivity observer; `named` names its signals.
    sample, valid = loop.samples.payload, loop.samples.valid
    interval_sum = Signal(signed(32), name=named("interval_sum"))
    interval_count = Signal(unsigned(16), name=named("interval_count"))
    # The sample is added whether or not it is valid, and the strobe picks the sum after the
    # add: the strobe then reaches only a select before the registers, where through the add
    # its route from a far axis's ADC reader was the 8-axis ULX3S build's critical path
    # (80.6 MHz, 9.5 ns of its 12.4 in routing). The sum without the sample is in range, so
    # picking it is what adding 0 and saturating gave.
    with_sample_sum = Signal(signed(33), name=named("with_sample_sum"))
    m.d.comb += with_sample_sum.eq(interval_sum + sample)
    saturated_sum = Mux(valid, saturate(with_sample_sum, 32), interval_sum)
    counted = Mux(valid & (interval_count != (1 << 16) - 1), interval_count + 1, interval_count)
    m.d.sync += loop.interval_valid.eq(0)
    with m.If(loop.edges.step):
        m.d.sync += [
            loop.interval_valid.eq(1),
            loop.interval.sum.eq(saturated_sum),
            loop.interval.count.eq(counted),
            interval_sum.eq(0),
            interval_count.eq(0),
        ]
    with m.Else():
        m.d.sync += [interval_sum.eq(saturated_sum), interval_count.eq(counted)]


class CurrentChannel(wiring.Component):
    """The current loop with its ADC reader and PWM, wired as in the core.

    The PWM's sample strobe triggers the ADC, each sample runs the loop, and the loop's duty
    drives the PWM, so acquisition, control and duty update are synchronized at the PWM's
    :attr:`~pocore.pwm.PWM.loop_hz`. The bridge turns off while the loop's over-current trip or
    ``fault_in`` is set.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    pwm_hz : float
        PWM carrier frequency, in hertz (centre-aligned). Default 100 kHz.
    sclk_hz : float
        Highest ADC SCLK, in hertz; at most half the clock is used. Default 12 MHz.
    vref : float
        ADC reference, in volts. Default 3.3.
    sensitivity : float
        Current sensor sensitivity, in volts per ampere. Default 0.185 (ACS712-05B).
    interval_sums : bool
        Accumulate the current samples between encoder edges (:class:`CurrentLoop`'s
        ``interval_sums``). Default ``True``; without them there are no ``edges``,
        ``interval`` and ``interval_valid`` ports.
    bridge_style : str
        The bridge's style, one of :data:`~pocore.pwm.BRIDGE_STYLES` (default
        ``"complementary"``); it sets the bridge outputs.
    adc_lines : int
        The ADC's data lines (:class:`ADCReader`'s ``lines``): 2 adds ``adc_sdo1`` and
        ``code1``. Default 1.
    supply_nominal : int or None
        With ``adc_lines=2``, the second line is the supply: the duty is scaled by
        ``supply_nominal / code1`` on its way to the PWM
        (:class:`~pocore.supply.SupplyCompensation`), ``supply_nominal`` being the code at the
        supply the gains were set for. Default ``None``, no scaling.
    shared_loop : SharedCurrentLoop or None
        A loop shared by the channels of several axes, of which this channel uses
        ``shared_loop.axis[axis]`` instead of a :class:`CurrentLoop` of its own; the shared loop
        is a submodule of the design, not of the channel. Its ``interval_sums`` must be the
        channel's. Default ``None``, a loop of its own. The channels of the axes, built alike and
        reset together, sample in the same cycle.
    axis : int
        With ``shared_loop``: the axis of it that the channel uses. Default 0.

    Members
    -------
    command : In(CurrentCommand)
        ``iref``, the current reference, in current LSBs (the property ``iref``).
    kp, ki, kd, kff : In(unsigned(16))
        Loop gains (UQ12.4), as :class:`CurrentLoop`'s.
    trip_level : In(unsigned(15))
        Over-current level, in current LSBs.
    clear_fault : In(1)
        Clears the loop's over-current latch.
    hold : In(1)
        Holds the loop at rest (for faults raised elsewhere).
    fault_in : In(1)
        Turns every bridge switch off.
    dead_time : In(unsigned(6))
        PWM dead time, in cycles.
    zero_code : In(unsigned(12))
        ADC code at zero current.
    edges : In(EncoderEdges)
        Encoder counts, for the per-interval current sums.
    adc_cs, adc_sclk : Out(1)
        ADC chip select (active low) and clock.
    adc_sdo : In(1)
        ADC data.
    adc_sdo1 : In(1)
        With ``adc_lines=2``: the second ADC's data.
    code1 : Out(unsigned(12))
        With ``adc_lines=2``: the second ADC's last code, updated with ``sample_valid``
        (``adc.code_lsb_v`` volts at its input per code).
    gate_ah, gate_al, gate_bh, gate_bl : Out(1)
        ``"complementary"``: the gates (:class:`~pocore.pwm.PWM`'s ``a_high`` ... ``b_low``).
    hb_en, hb_dir : Out(1)
        ``"en_dir"``: EN and DIR (the PWM's ``en`` and ``bridge_dir``).
    hb_in1, hb_in2 : Out(1)
        ``"in_in"``: IN1 and IN2 (the PWM's ``in1`` and ``in2``).
    current : Out(signed(16))
        Last measured current, in current LSBs.
    sample_valid : Out(1)
        Strobe with each new current sample.
    interval : Out(IntervalSum())
        Current samples over the last edge interval, with ``interval_valid``.
    interval_valid : Out(1)
        Strobe with each new ``interval``.
    saturated : Out(1)
        The loop's last duty was clamped.
    fault : Out(1)
        The loop's over-current trip.
    adc_error : Out(1)
        Strobe when a conversion's leading bits were not zero.

    Raises
    ------
    TypeError, ValueError
        For a parameter of the wrong type or out of range (from the blocks it contains), and
        a shared loop whose last axis's duty would come after the PWM latches the next
        segment's (:func:`check_shared_schedule`).
    """
    def __init__(self, *, clk_hz, pwm_hz=DEFAULT_CONFIG.pwm_hz, sclk_hz=12e6,
                 vref=DEFAULT_CONFIG.adc_vref_v, sensitivity=DEFAULT_CONFIG.sensor_v_per_a,
                 interval_sums=True, bridge_style="complementary", adc_lines=1,
                 supply_nominal=None, shared_loop=None, axis=0):
        from .pwm import BRIDGE_PINS, PWM
        clk_hz = check_clock_hz(clk_hz)
        self.pwm = PWM(clk_hz=clk_hz, pwm_hz=pwm_hz, style=bridge_style)
        self._bridge_pins = BRIDGE_PINS[bridge_style]
        self.adc = ADCReader(clk_hz=clk_hz, sclk_hz=min(sclk_hz, clk_hz / 2), vref=vref,
                             sensitivity=sensitivity, lines=adc_lines)
        second = {"adc_sdo1": In(1), "code1": Out(unsigned(12))} if adc_lines == 2 else {}
        self.compensation = None
        if supply_nominal is not None:
            from .supply import SupplyCompensation
            if adc_lines != 2:
                raise ValueError("Supply compensation needs the ADC's second line (adc_lines=2)")
            self.compensation = SupplyCompensation(nominal=supply_nominal)
        interval_sums = check_bool("Interval sums", interval_sums)
        self._shared_loop = shared_loop
        if shared_loop is None:
            self.loop = CurrentLoop(current_lsb=self.adc.current_lsb, interval_sums=interval_sums)
        else:
            if not isinstance(shared_loop, SharedCurrentLoop):
                raise TypeError(f"Shared loop must be a SharedCurrentLoop, not {shared_loop!r}")
            check_int("Axis", axis, minimum=0, maximum=shared_loop.axes - 1)
            if shared_loop.interval_sums != interval_sums:
                raise ValueError(f"The shared loop's interval sums ({shared_loop.interval_sums}) "
                                 f"must be the channel's ({interval_sums})")
            check_shared_schedule(shared_loop.axes, self.duty_deadline)
            self.loop = shared_loop.axis[axis]
        super().__init__({
            "command": In(CurrentCommand(self.adc.current_lsb)),
            "kp": In(16), "ki": In(16), "kd": In(16), "kff": In(16),
            "trip_level": In(15), "clear_fault": In(1), "hold": In(1), "fault_in": In(1),
            "dead_time": In(6), "zero_code": In(12),
            "adc_cs": Out(1, init=1), "adc_sclk": Out(1, init=1), "adc_sdo": In(1),
            **second,
            **{pin: Out(1) for pin in self._bridge_pins.values()},
            "current": Out(signed(16)), "sample_valid": Out(1),
            "saturated": Out(1), "fault": Out(1), "adc_error": Out(1),
            **_interval_members(interval_sums),
        })
        self._interval_sums = interval_sums

    iref = alias("command.iref")

    @property
    def duty_deadline(self):
        """Most cycles from a current sample to a new duty that the PWM still latches for the next
        segment."""
        return _duty_deadline(self.pwm, self.adc)

    @classmethod
    def duty_deadline_for(cls, *, clk_hz, pwm_hz=DEFAULT_CONFIG.pwm_hz, sclk_hz=12e6):
        """The :attr:`duty_deadline` of a channel at ``clk_hz``, ``pwm_hz`` and ``sclk_hz``,
        without building one."""
        from .pwm import PWM
        pwm = PWM(clk_hz=clk_hz, pwm_hz=pwm_hz)
        adc = ADCReader(clk_hz=clk_hz, sclk_hz=min(sclk_hz, clk_hz / 2))
        return _duty_deadline(pwm, adc)

    def elaborate(self, platform):
        m = Module()
        m.submodules.pwm = pwm = self.pwm
        m.submodules.adc = adc = self.adc
        loop = self.loop
        if self._shared_loop is None:
            m.submodules.loop = loop
        connect(m, pwm.adc_trigger, adc.trigger)
        connect(m, adc.samples, loop.samples)
        connect(m, wiring.flipped(self.command), loop.command)
        m.d.comb += [
            adc.zero_code.eq(self.zero_code),
            adc.sdo.eq(self.adc_sdo),
            self.adc_cs.eq(adc.cs),
            self.adc_sclk.eq(adc.sclk),
            loop.kp.eq(self.kp), loop.ki.eq(self.ki), loop.kd.eq(self.kd), loop.kff.eq(self.kff),
            loop.trip_level.eq(self.trip_level),
            loop.clear_fault.eq(self.clear_fault),
            loop.hold.eq(self.hold),
            pwm.fault.eq(loop.fault | self.fault_in),
            pwm.dead_time.eq(self.dead_time),
            *(getattr(self, pin).eq(getattr(pwm, output))
              for output, pin in self._bridge_pins.items()),
            self.current.eq(loop.current),
            self.sample_valid.eq(adc.sample_valid),
            self.saturated.eq(loop.saturated),
            self.fault.eq(loop.fault),
            self.adc_error.eq(adc.error),
        ]
        if self.pwm.style == "en_dir":
            m.d.comb += pwm.reverse.eq(loop.reverse)
        if self.adc.lines == 2:
            m.d.comb += [adc.sdo1.eq(self.adc_sdo1), self.code1.eq(adc.code1)]
        if self.compensation is not None:
            m.submodules.compensation = compensation = self.compensation
            m.d.comb += [compensation.vbus.eq(adc.code1),
                         compensation.vbus_valid.eq(adc.sample_valid),
                         compensation.duty.eq(loop.duty), pwm.duty.eq(compensation.compensated)]
        else:
            m.d.comb += pwm.duty.eq(loop.duty)
        if self._interval_sums:
            connect(m, wiring.flipped(self.edges), loop.edges)
            m.d.comb += [self.interval.eq(loop.interval),
                         self.interval_valid.eq(loop.interval_valid)]
        return m
