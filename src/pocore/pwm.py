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

Output styles
-------------
Both are driven at once; a design wires the one its bridge needs.

* Sign-magnitude ``en``/``dir``, for a PmodHB5-type bridge: ``dir`` is the sign of the duty and
  ``en`` carries the pulses. ``dir`` only changes while ``en`` has been low for ``dead_time``
  cycles, and ``en`` stays low for ``dead_time`` cycles after.
* Complementary gates ``a_high``/``a_low``/``b_high``/``b_low`` for a discrete full bridge. For a
  positive duty, leg B's low side is on and leg A switches (high side during the pulse, low side
  otherwise); a negative duty swaps the legs. Every transition of a leg leaves both of its
  switches off for ``dead_time + 1`` cycles, so they are never on together. The dead time is
  compensated: the switching leg's request is held ``dead_time + 1`` cycles past each pulse, so
  its high side is on for exactly the pulse's length (later by that much), and the current loop
  does not see a dead-time voltage loss while the current flows the way the duty drives it.
  When the gap between two pulses is shorter than ``dead_time + 1`` cycles the request bridges
  it, and the high side stays on through the gap.
"""

from amaranth.hdl import Module, Mux, Signal, signed, unsigned
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ._validate import check_bool, check_clock_hz, check_int, check_real
from .config import DEFAULT_CONFIG
from .interfaces import ADCTrigger

__all__ = ["PWM", "DeadTimeLeg"]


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


class PWM(wiring.Component):
    """PWM generator for an H-bridge, with both output styles, dead time and a fault input.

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

    Members
    -------
    duty : In(signed(16))
        Duty cycle, a signed Q1.15 fraction of the supply voltage (:attr:`duty_lsb` = 2**-15);
        positive drives the motor forward. -32768 is treated as -32767. Latched at the start of
        every segment.
    dead_time : In(unsigned(dead_time_width))
        Dead time, in clock cycles; both switches of a leg stay off for ``dead_time + 1``
        cycles. Typical: 12 (0.5 µs at 24 MHz, :class:`~pocore.top.Top`'s reset value); as a
        port it resets to 0, which leaves one cycle.
    fault : In(1)
        While high, every switch is off (``en`` and all gates are 0) in the same cycle.
    en : Out(1)
        Sign-magnitude enable: the pulses.
    bridge_dir : Out(1)
        Sign-magnitude direction: 0 forward (positive duty), 1 reverse.
    a_high, a_low, b_high, b_low : Out(1)
        Complementary gates of legs A and B; the motor is connected from A to B.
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
        If a segment is not a whole number of at least 2 cycles.
    """
    DUTY_FRAC_BITS = 15

    def __init__(self, *, clk_hz, pwm_hz=DEFAULT_CONFIG.pwm_hz, centre_aligned=True,
                 dead_time_width=6):
        self._clk_hz = check_clock_hz(clk_hz)
        self._pwm_hz = check_real("PWM frequency", pwm_hz, positive=True)
        self._centre_aligned = check_bool("Centre-aligned", centre_aligned)
        self._dead_time_width = check_int("Dead time width", dead_time_width, minimum=1,
                                          maximum=16)
        segments_per_period = 2 if centre_aligned else 1
        segment = self._clk_hz / (self._pwm_hz * segments_per_period)
        if segment != int(segment) or segment < 2:
            raise ValueError(
                f"PWM frequency of {self._pwm_hz} Hz gives segments of {segment:g} cycles at "
                f"{self._clk_hz} Hz; they must be a whole number of at least 2 cycles")
        self._segment_cycles = int(segment)
        self._legs = None
        super().__init__({
            "duty": In(signed(16)),
            "dead_time": In(unsigned(dead_time_width)),
            "fault": In(1),
            "en": Out(1),
            "bridge_dir": Out(1),
            "a_high": Out(1),
            "a_low": Out(1),
            "b_high": Out(1),
            "b_low": Out(1),
            "adc_trigger": Out(ADCTrigger()),
            "on_cycles": Out(range(self._segment_cycles + 1)),
        })

    @property
    def clk_hz(self):
        """Clock frequency, in hertz."""
        return self._clk_hz

    def _leg(self, index):
        # Made on first use, so that a PWM that is never elaborated leaves no unused legs.
        if self._legs is None:
            self._legs = (DeadTimeLeg(self._dead_time_width), DeadTimeLeg(self._dead_time_width))
        return self._legs[index]

    @property
    def leg_a(self):
        """Leg A (:class:`DeadTimeLeg`), for formal specs and testbenches that watch its state."""
        return self._leg(0)

    @property
    def leg_b(self):
        """Leg B (:class:`DeadTimeLeg`)."""
        return self._leg(1)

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
        duty_1 = Signal.like(self.duty)
        duty = Signal.like(self.duty)
        residue = Signal(frac_bits)
        total = Signal(frac_bits + 1)
        positive = Signal(init=1)
        m.d.sync += [
            magnitude.eq(Mux(self.duty < 0,
                             Mux(self.duty == -(1 << frac_bits), (1 << frac_bits) - 1,
                                 -self.duty),
                             self.duty)),
            duty_1.eq(self.duty),
        ]
        m.d.comb += total.eq(residue + product[:frac_bits])
        m.d.sync += [product.eq(magnitude * segment), duty.eq(duty_1)]
        with m.If(last):
            m.d.sync += [
                self.on_cycles.eq(product[frac_bits:] + total[frac_bits]),
                residue.eq(total[:frac_bits]),
            ]
            with m.If(duty != 0):
                m.d.sync += positive.eq(duty > 0)

        # `on` is registered, as the sample strobe is: both follow the counter by one cycle, and
        # the comparison is off the dead-time legs' paths.
        on = Signal()
        if self._centre_aligned:
            # Cycles left in the segment, counted down beside `count`: on the rising half the
            # pulse is on while fewer than `on_cycles` remain, one comparison and no subtraction.
            remaining = Signal(range(segment), init=segment - 1)
            m.d.sync += remaining.eq(Mux(last, segment - 1, remaining - 1))
            m.d.sync += on.eq(Mux(up, remaining < self.on_cycles, count < self.on_cycles))
        else:
            m.d.sync += on.eq(count < self.on_cycles)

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

        sample = Signal()
        if self._centre_aligned:
            m.d.sync += sample.eq(count == 0)
        else:
            m.d.sync += sample.eq(count == (self.on_cycles >> 1))
        m.d.comb += self.adc_trigger.strobe.eq(sample)

        # Complementary legs: the leg on the positive terminal's side switches.
        m.submodules.leg_a = leg_a = self.leg_a
        m.submodules.leg_b = leg_b = self.leg_b
        m.d.comb += [
            leg_a.high_wanted.eq(leg_on & positive),
            leg_b.high_wanted.eq(leg_on & ~positive),
            leg_a.dead_time.eq(self.dead_time),
            leg_b.dead_time.eq(self.dead_time),
        ]

        # Sign-magnitude: change `dir` only with `en` held low for the dead time either side.
        direction = Signal()
        en = Signal()
        guard_left = Signal.like(self.dead_time)
        with m.FSM():
            with m.State("Run"):
                m.d.sync += en.eq(on & (direction == ~positive))
                with m.If(direction != ~positive):
                    m.d.sync += [en.eq(0), guard_left.eq(self.dead_time)]
                    m.next = "Drain"
            with m.State("Drain"):
                m.d.sync += en.eq(0)
                with m.If(guard_left == 0):
                    m.d.sync += [direction.eq(~positive), guard_left.eq(self.dead_time)]
                    m.next = "Settle"
                with m.Else():
                    m.d.sync += guard_left.eq(guard_left - 1)
            with m.State("Settle"):
                m.d.sync += en.eq(0)
                with m.If(guard_left == 0):
                    m.next = "Run"
                with m.Else():
                    m.d.sync += guard_left.eq(guard_left - 1)

        safe = ~self.fault
        m.d.comb += [
            self.en.eq(en & safe),
            self.bridge_dir.eq(direction),
            self.a_high.eq(leg_a.high & safe),
            self.a_low.eq(leg_a.low & safe),
            self.b_high.eq(leg_b.high & safe),
            self.b_low.eq(leg_b.low & safe),
        ]
        return m
