"""H-bridge PWM generator, synchronized to the current loop (Han & Ryu 2008, §4.2).

The PWM is built from *segments*. In centre-aligned mode a segment is half a carrier period: the
output is on for the last ``n`` cycles of an up segment and the first ``n`` cycles of the next
down segment, so pulses are centred on the carrier's peak and gaps on its valley, and both
points see the mean of the current ripple. In edge-aligned mode a segment is a whole period, on
for its first ``n`` cycles. The duty is latched at the start of every segment (double-buffered:
its value of two cycles before the segment starts), and the ADC sample strobe fires where the
current equals its mean: at every segment boundary in centre-aligned mode, in the middle of the
on-time in edge-aligned mode.

Duty resolution
---------------
A segment of ``H`` cycles has ``H + 1`` on-times. The part of ``|duty| * H`` below one cycle is
not dropped: a first-order sigma-delta accumulator carries it from segment to segment, so the
on-time averaged over ``k`` segments resolves ``1 / (k * H)``. At the defaults (24 MHz, 100 kHz
centre-aligned, ``H = 120``) one segment resolves 1/120 (6.9 bits), one carrier period 1/240
(7.9 bits), and four segments (20 µs, a fifth of the motor's L/R) 1/480 (8.9 bits).

Bridge styles
-------------
A PWM drives one style of bridge, chosen by its ``style`` (one of :data:`BRIDGE_STYLES`); its
signature carries that style's outputs only. Each style turns the carrier's ``pulse`` into
switch commands so that the average voltage across the motor is ``duty`` times the supply while
the current flows:

* ``"complementary"``: gates ``a_high``/``a_low``/``b_high``/``b_low`` of a discrete full bridge
  with synchronous switches. For a positive duty, leg B's low side is on and leg A switches
  (high side during the pulse, low side otherwise); a negative duty swaps the legs. Between
  pulses both low sides are on, so the current decays slowly through them, in either direction,
  and the average voltage is ``duty * V``. Every transition of a leg leaves both of its switches
  off for ``dead_time + 1`` cycles, so they are never on together. The dead time is
  compensated: the switching leg's request is held ``dead_time + 1`` cycles past each pulse, so
  its high side is on for exactly the pulse's length (later by that much), and the current loop
  does not see a dead-time voltage loss while the current flows the way the duty drives it.
  When the gap between two pulses is shorter than ``dead_time + 1`` cycles the request bridges
  it, and the high side stays on through the gap.
* ``"en_dir"``: sign-magnitude ``en``/``bridge_dir`` for a Pmod "Type 4" H-bridge such as the
  Digilent PmodHB5. The Pmod interface specification (Digilent, Pmod Interface Specification
  1.2.0, §5.4) defines EN as active high, "a high logic level enables current flow through the
  bridge", so EN low turns every switch off and the current decays fast, through the diodes,
  against the whole supply; the PmodHB5 reference manual (Digilent doc 502-106) warns against
  changing DIR while EN is high. So ``bridge_dir`` follows the ``reverse`` input (the sign of
  the current wanted, not of the voltage), and changes only while ``en`` has been low for
  ``dead_time`` cycles, with ``en`` held low for ``dead_time`` cycles after. While the current
  flows the way ``bridge_dir`` drives, the motor sees ``+V`` during a pulse and ``-V`` between
  pulses, ``(2 d - 1) V`` on average for an EN duty ``d``; the PWM therefore pulses EN with
  ``d = (1 + s * duty) / 2``, ``s`` being +1 forward and -1 reverse, which gives ``duty * V``.
  Near zero current the conduction turns discontinuous (the current stops between pulses) and
  the average is higher; the current loop's integral term absorbs that, and the diodes' drop.
* ``"in_in"``: ``in1``/``in2`` of an IN/IN driver of the DRV8871 or DRV8833 class, whose truth
  table (as in TI's DRV8411 datasheet, SLVSGI0C, table 8-4, shared by the class) is: 0 0
  coast (outputs off, fast decay), 1 0 forward, 0 1 reverse, 1 1 brake (both low sides on, slow
  decay). A positive duty holds ``in1`` high and pulses forward against brake (``in2`` is the
  inverse of the pulse), a negative one holds ``in2`` high and pulses reverse against brake: slow
  decay, ``duty * V`` on average in either direction of the current. The driver inserts its own
  dead time, so ``dead_time`` is not used. A fault gives coast.
"""

from amaranth.hdl import Module, Mux, Signal, signed, unsigned
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ._validate import check_bool, check_choice, check_clock_hz, check_int, check_real
from .config import DEFAULT_CONFIG
from .interfaces import ADCTrigger

__all__ = ["PWM", "DeadTimeLeg", "DirectionGuard", "BRIDGE_STYLES", "BRIDGE_PINS"]

#: For each bridge style a :class:`PWM` drives (see the module docstring), its outputs and the
#: names of the pins that carry them out of :class:`~pocore.current_loop.CurrentChannel` and
#: :class:`~pocore.top.Top`.
BRIDGE_PINS = {
    "complementary": {"a_high": "gate_ah", "a_low": "gate_al", "b_high": "gate_bh",
                      "b_low": "gate_bl"},
    "en_dir": {"en": "hb_en", "bridge_dir": "hb_dir"},
    "in_in": {"in1": "hb_in1", "in2": "hb_in2"},
}

#: The bridge styles.
BRIDGE_STYLES = tuple(BRIDGE_PINS)


class DeadTimeLeg(wiring.Component):
    """One half-bridge leg with dead time.

    Parameters
    ----------
    dead_time_width : int
        Width of ``dead_time``, in bits.

    Members
    -------
    high_wanted : In(1)
        1 to have the high side on, 0 to have the low side on.
    dead_time : In(unsigned(dead_time_width))
        Dead time, in clock cycles, sampled when a switch turns off.
    high : Out(1)
        High-side gate.
    low : Out(1)
        Low-side gate.
    remaining : Out(unsigned(dead_time_width))
        Dead-time cycles left while both switches are off, before the wanted one turns on; 0
        while one is on.

    Latency
    -------
    A switch turns off one cycle after it stops being wanted; the other turns on after both have
    been off for ``dead_time + 1`` cycles. After reset both are off and the wanted one turns on
    after one cycle.
    """
    def __init__(self, dead_time_width):
        super().__init__({
            "high_wanted": In(1),
            "dead_time": In(unsigned(dead_time_width)),
            "high": Out(1),
            "low": Out(1),
            "remaining": Out(unsigned(dead_time_width)),
        })

    def elaborate(self, platform):
        m = Module()
        off_left = self.remaining
        with m.If(self.high_wanted & self.low | ~self.high_wanted & self.high):
            m.d.sync += [self.high.eq(0), self.low.eq(0), off_left.eq(self.dead_time)]
        with m.Elif(~self.high & ~self.low):
            with m.If(off_left == 0):
                m.d.sync += [self.high.eq(self.high_wanted), self.low.eq(~self.high_wanted)]
            with m.Else():
                m.d.sync += off_left.eq(off_left - 1)
        return m


class DirectionGuard(wiring.Component):
    """The direction of a sign-magnitude (EN/DIR) bridge, changed only with EN low.

    Parameters
    ----------
    dead_time_width : int
        Width of ``dead_time``, in bits.

    Members
    -------
    pulse : In(1)
        The carrier's pulse.
    reverse : In(1)
        The direction wanted: 1 reverse.
    dead_time : In(unsigned(dead_time_width))
        Cycles that ``en`` stays low either side of a change of ``direction``.
    en : Out(1)
        The enable: the pulse while the direction is the one wanted, registered.
    direction : Out(1)
        The direction, 1 reverse.
    phase : Out(2)
        :attr:`RUN` (``en`` follows the pulse), :attr:`DRAIN` (``en`` low before a change) or
        :attr:`SETTLE` (``en`` low after it).
    remaining : Out(unsigned(dead_time_width))
        Cycles left in the draining or settling phase.

    Latency
    -------
    A change of ``reverse`` lowers ``en`` in the next cycle; ``direction`` changes after ``en``
    has been low for ``dead_time + 1`` cycles, and ``en`` follows the pulse again after
    ``dead_time + 2`` more.
    """
    RUN, DRAIN, SETTLE = 0, 1, 2

    def __init__(self, dead_time_width):
        super().__init__({
            "pulse": In(1),
            "reverse": In(1),
            "dead_time": In(unsigned(dead_time_width)),
            "en": Out(1),
            "direction": Out(1),
            "phase": Out(2),
            "remaining": Out(unsigned(dead_time_width)),
        })

    def elaborate(self, platform):
        m = Module()
        phase, left = self.phase, self.remaining
        with m.Switch(phase):
            with m.Case(self.RUN):
                m.d.sync += self.en.eq(self.pulse & (self.direction == self.reverse))
                with m.If(self.direction != self.reverse):
                    m.d.sync += [self.en.eq(0), left.eq(self.dead_time), phase.eq(self.DRAIN)]
            with m.Case(self.DRAIN):
                with m.If(left == 0):
                    m.d.sync += [self.direction.eq(self.reverse), left.eq(self.dead_time),
                                 phase.eq(self.SETTLE)]
                with m.Else():
                    m.d.sync += left.eq(left - 1)
            with m.Default():
                with m.If(left == 0):
                    m.d.sync += phase.eq(self.RUN)
                with m.Else():
                    m.d.sync += left.eq(left - 1)
        return m


class PWM(wiring.Component):
    """PWM generator for an H-bridge of one style, with dead time and a fault input.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    pwm_hz : float
        Carrier frequency, in hertz. Default 100 kHz.
    centre_aligned : bool
        Centre-aligned (default) or edge-aligned carrier.
    dead_time_width : int
        Width of the ``dead_time`` input, in bits. Default 6 (up to 63 cycles).
    style : str
        The bridge's style, one of :data:`BRIDGE_STYLES`: ``"complementary"`` (default),
        ``"en_dir"`` or ``"in_in"``.

    Members
    -------
    duty : In(signed(16))
        Duty cycle, a signed Q1.15 fraction of the supply voltage (:attr:`duty_lsb` = 2**-15):
        the average voltage wanted across the motor; positive drives the motor forward. -32768
        is treated as -32767. Latched at the start of every segment.
    dead_time : In(unsigned(dead_time_width))
        Dead time, in clock cycles: with ``"complementary"`` both switches of a leg stay off for
        ``dead_time + 1`` cycles; with ``"en_dir"`` ``en`` is low for ``dead_time`` cycles either
        side of a change of ``bridge_dir``. Typical: 12 (0.5 µs at 24 MHz,
        :class:`~pocore.top.Top`'s reset value); as a port it resets to 0, which leaves one
        cycle. Not used with ``"in_in"``.
    fault : In(1)
        While high, every switch is off in the same cycle (``en``, all gates, or ``in1`` and
        ``in2``, are 0).
    reverse : In(1)
        ``"en_dir"`` only: 1 while the current wanted is negative; ``bridge_dir`` follows it.
        Latched at the start of every segment, with the duty.
    en, bridge_dir : Out(1)
        ``"en_dir"`` only: the enable, pulsed, and the direction: 0 forward, 1 reverse.
    a_high, a_low, b_high, b_low : Out(1)
        ``"complementary"`` only: gates of legs A and B; the motor is connected from A to B.
    in1, in2 : Out(1)
        ``"in_in"`` only: the driver's inputs.
    pulse : Out(1)
        The carrier's pulse, before the bridge's mapping: high for ``on_cycles`` of each
        segment.
    adc_trigger : Out(ADCTrigger)
        ``strobe`` at the points of mean current, to start a conversion: :attr:`loop_hz` per
        second.
    on_cycles : Out(range(segment_cycles + 1))
        On-time of the current segment, in cycles.

    Latency
    -------
    Outputs follow the carrier by one cycle (they are registered); the trigger is registered with
    them, so it marks the carrier's peak and valley as seen at the pins.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a segment is not a whole number of at least 2 cycles, or the style is unknown.
    """
    DUTY_FRAC_BITS = 15

    def __init__(self, *, clk_hz, pwm_hz=DEFAULT_CONFIG.pwm_hz, centre_aligned=True,
                 dead_time_width=6, style="complementary"):
        self._clk_hz = check_clock_hz(clk_hz)
        self._pwm_hz = check_real("PWM frequency", pwm_hz, positive=True)
        self._centre_aligned = check_bool("Centre-aligned", centre_aligned)
        self._dead_time_width = check_int("Dead time width", dead_time_width, minimum=1,
                                          maximum=16)
        self._style = check_choice("Bridge style", style, BRIDGE_STYLES)
        segments_per_period = 2 if centre_aligned else 1
        segment = self._clk_hz / (self._pwm_hz * segments_per_period)
        if segment != int(segment) or segment < 2:
            raise ValueError(
                f"PWM frequency of {self._pwm_hz} Hz gives segments of {segment:g} cycles at "
                f"{self._clk_hz} Hz; they must be a whole number of at least 2 cycles")
        self._segment_cycles = int(segment)
        self._legs = None
        self._guard = None
        super().__init__({
            "duty": In(signed(16)),
            "dead_time": In(unsigned(dead_time_width)),
            "fault": In(1),
            **self.bridge_members(style),
            "pulse": Out(1),
            "adc_trigger": Out(ADCTrigger()),
            "on_cycles": Out(range(self._segment_cycles + 1)),
        })

    @staticmethod
    def bridge_members(style):
        """Return the signature members that a bridge of ``style`` adds to a :class:`PWM`."""
        inputs = {"reverse": In(1)} if style == "en_dir" else {}
        return {**inputs, **{name: Out(1) for name in BRIDGE_PINS[style]}}

    @property
    def clk_hz(self):
        """Clock frequency, in hertz."""
        return self._clk_hz

    @property
    def style(self):
        """The bridge's style, one of :data:`BRIDGE_STYLES`."""
        return self._style

    def _leg(self, index):
        # Made on first use, so that a PWM that is never elaborated leaves no unused legs.
        if self._style != "complementary":
            raise AttributeError(f"A PWM of style {self._style!r} has no dead-time legs")
        if self._legs is None:
            self._legs = (DeadTimeLeg(self._dead_time_width), DeadTimeLeg(self._dead_time_width))
        return self._legs[index]

    @property
    def leg_a(self):
        """Leg A (:class:`DeadTimeLeg`), for formal specs and testbenches that watch its state;
        ``"complementary"`` only."""
        return self._leg(0)

    @property
    def leg_b(self):
        """Leg B (:class:`DeadTimeLeg`); ``"complementary"`` only."""
        return self._leg(1)

    @property
    def direction_guard(self):
        """The :class:`DirectionGuard` that sets DIR, for formal specs; ``"en_dir"`` only."""
        if self._style != "en_dir":
            raise AttributeError(f"A PWM of style {self._style!r} has no direction guard")
        if self._guard is None:
            self._guard = DirectionGuard(self._dead_time_width)
        return self._guard

    @property
    def pwm_hz(self):
        """Carrier frequency, in hertz."""
        return self._pwm_hz

    @property
    def centre_aligned(self):
        """Whether the carrier is centre-aligned."""
        return self._centre_aligned

    @property
    def segment_cycles(self):
        """Cycles per segment: the duty's update interval and its steps per segment."""
        return self._segment_cycles

    @property
    def loop_hz(self):
        """Rate of ADC trigger strobes and of duty updates, in hertz."""
        return self._clk_hz / self._segment_cycles

    @property
    def duty_lsb(self):
        """Duty per LSB, as a fraction of the supply voltage."""
        return 2.0 ** -self.DUTY_FRAC_BITS

    def elaborate(self, platform):
        m = Module()

        segment = self._segment_cycles
        frac_bits = self.DUTY_FRAC_BITS
        count = Signal(range(segment))
        up = Signal(init=1)                        # centre-aligned: rising half of the carrier
        last = count == segment - 1
        m.d.sync += count.eq(Mux(last, 0, count + 1))
        if self._centre_aligned:
            with m.If(last):
                m.d.sync += up.eq(~up)

        # Latch the next segment's on-time and sign in the last cycle of a segment, from the
        # duty of two cycles before: its magnitude and the product are registers, so that the
        # multiplier's path starts and ends at flip-flops.
        magnitude = Signal(frac_bits)
        product = Signal(frac_bits + segment.bit_length())
        residue = Signal(frac_bits)
        total = Signal(frac_bits + 1)
        positive = Signal(init=1)
        full = (1 << frac_bits) - 1
        if self._style == "en_dir":
            # EN's duty (1 + s * duty) / 2, s the direction's sign: fast decay gives (2d - 1) V.
            reverse_1, reverse = Signal(), Signal()
            toward = Signal(signed(18))
            m.d.comb += toward.eq((1 << frac_bits) + Mux(self.reverse, -self.duty, self.duty))
            m.d.sync += [magnitude.eq(Mux(toward[1:] > full, full, toward[1:])),
                         reverse_1.eq(self.reverse), reverse.eq(reverse_1)]
        else:
            # The sign, two cycles late like the product, for the direction latched with it.
            duty_1, duty = Signal.like(self.duty), Signal.like(self.duty)
            m.d.sync += [magnitude.eq(Mux(self.duty < 0,
                                          Mux(self.duty == -(1 << frac_bits), full, -self.duty),
                                          self.duty)),
                         duty_1.eq(self.duty), duty.eq(duty_1)]
        m.d.comb += total.eq(residue + product[:frac_bits])
        m.d.sync += product.eq(magnitude * segment)
        with m.If(last):
            m.d.sync += [
                self.on_cycles.eq(product[frac_bits:] + total[frac_bits]),
                residue.eq(total[:frac_bits]),
            ]
            if self._style == "en_dir":
                m.d.sync += positive.eq(~reverse)
            else:
                with m.If(duty != 0):
                    m.d.sync += positive.eq(duty > 0)

        # `on` is registered, as the sample strobe is: both follow the counter by one cycle, and
        # the comparison is off the dead-time legs' paths.
        on = self.pulse
        if self._centre_aligned:
            # Cycles left in the segment, counted down beside `count`: on the rising half the
            # pulse is on while fewer than `on_cycles` remain, one comparison and no subtraction.
            remaining = Signal(range(segment), init=segment - 1)
            m.d.sync += remaining.eq(Mux(last, segment - 1, remaining - 1))
            m.d.sync += on.eq(Mux(up, remaining < self.on_cycles, count < self.on_cycles))
        else:
            m.d.sync += on.eq(count < self.on_cycles)

        sample = Signal()
        if self._centre_aligned:
            m.d.sync += sample.eq(count == 0)
        else:
            m.d.sync += sample.eq(count == (self.on_cycles >> 1))
        m.d.comb += self.adc_trigger.strobe.eq(sample)

        safe = ~self.fault
        if self._style == "complementary":
            self._elaborate_complementary(m, on, positive, safe)
        elif self._style == "en_dir":
            self._elaborate_en_dir(m, on, positive, safe)
        else:
            # Registered, like the other styles' outputs, so that a pin never glitches when the
            # pulse and the sign change in the same cycle.
            in1, in2 = Signal(init=1), Signal(init=1)
            m.d.sync += [in1.eq(positive | ~on), in2.eq(~positive | ~on)]
            m.d.comb += [self.in1.eq(in1 & safe), self.in2.eq(in2 & safe)]
        return m

    def _elaborate_complementary(self, m, on, positive, safe):
        # The legs turn their high side on `dead_time + 1` cycles after it is requested, so the
        # request is stretched by as much after each pulse: the high side is then on for exactly
        # the pulse's length.
        stretch = Signal(range((1 << self._dead_time_width) + 1))
        leg_on = Signal()
        with m.If(on):
            m.d.sync += stretch.eq(self.dead_time + 1)
        with m.Elif(stretch != 0):
            m.d.sync += stretch.eq(stretch - 1)
        m.d.comb += leg_on.eq(on | (stretch != 0))

        # The leg on the positive terminal's side switches.
        m.submodules.leg_a = leg_a = self.leg_a
        m.submodules.leg_b = leg_b = self.leg_b
        m.d.comb += [
            leg_a.high_wanted.eq(leg_on & positive),
            leg_b.high_wanted.eq(leg_on & ~positive),
            leg_a.dead_time.eq(self.dead_time),
            leg_b.dead_time.eq(self.dead_time),
            self.a_high.eq(leg_a.high & safe),
            self.a_low.eq(leg_a.low & safe),
            self.b_high.eq(leg_b.high & safe),
            self.b_low.eq(leg_b.low & safe),
        ]

    def _elaborate_en_dir(self, m, on, positive, safe):
        m.submodules.guard = guard = self.direction_guard
        m.d.comb += [
            guard.pulse.eq(on), guard.reverse.eq(~positive), guard.dead_time.eq(self.dead_time),
            self.en.eq(guard.en & safe), self.bridge_dir.eq(guard.direction),
        ]
