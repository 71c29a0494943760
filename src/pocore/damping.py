"""Damping injected in gateware: a damper on the T-method velocity, at the clock rate (Han & Ryu
2008, the title's *injecting physical damping*).

A sampled wall of stiffness ``K`` rendered every ``T`` seconds is passive while the device's
viscous damping ``b`` exceeds ``K·T/2`` (Colgate & Schenkel). The host cannot add damping of its
own at that rate without the noise of its 1 kHz velocity, but the T-method velocity is free of
noise, so the core can: :class:`DampingInjector` turns it into a current ``-b_inj·v`` in every
cycle, which :class:`~pocore.po_pc.PassivityController` adds to ``iref`` beside its PC. The wall
then stays passive up to ``K = 2(b + b_inj)/T`` (docs/design.md, *Damping injection*).

The damper keeps the PC's guarantees: it never pushes along the velocity estimate and is 0 while
the estimate is 0; it passes through the PO/PC's current limit; and its energy is counted in the
PO/PC's ``dissipated``, which charges ``iref - f2`` at every edge.
"""

import contextlib
import math

from amaranth.hdl import Module, Mux, Signal, signed, unsigned
from amaranth.lib import enum, wiring
from amaranth.lib.wiring import In, Out

from ._hdl import absolute, millisecond_tick
from ._validate import check_clock_hz, check_int, check_real
from .config import DEFAULT_CONFIG
from .interfaces import VelocityEstimate, alias

__all__ = ["DampingMode", "damping_mode", "DampingInjector", "B_INJ_FRAC_BITS", "SPEED_MAX",
           "RELEASE_MS", "b_inj_lsb", "b_inj_from_si"]

#: Fractional bits of ``b_inj``, in current LSBs per count per second.
B_INJ_FRAC_BITS = 16
#: The largest speed the damper multiplies, in counts per second: the speed saturates here.
SPEED_MAX = (1 << 16) - 1
#: The recommended release time of the contact mode, in milliseconds: long enough to span a
#: dither on the wall's surface, short enough to be gone before the hand moves away (README,
#: *Damping injection*).
RELEASE_MS = 5


def b_inj_lsb(kt, current_lsb, counts_per_rev):
    """Return the damping of one LSB of ``b_inj``, in N·m·s/rad: ``2**-16`` current LSBs per
    count per second, that is ``kt * current_lsb * 2**-16 / (2π / counts_per_rev)``."""
    return kt * current_lsb * 2.0 ** -B_INJ_FRAC_BITS * counts_per_rev / (2 * math.pi)


def b_inj_from_si(damping, lsb):
    """Return the ``b_inj`` value nearest ``damping`` N·m·s/rad, for ``lsb`` N·m·s/rad per LSB
    (:func:`b_inj_lsb`).

    Raises
    ------
    ValueError
        If ``damping`` is negative or beyond what ``b_inj`` holds.
    """
    damping = check_real("Damping", damping, minimum=0.0)
    value = round(damping / lsb)
    if value > (1 << 16) - 1:
        raise ValueError(f"Damping {damping:g} N·m·s/rad is beyond the largest b_inj, "
                         f"{((1 << 16) - 1) * lsb:.4g} N·m·s/rad")
    return value


class DampingMode(enum.Enum, shape=2):
    """When the damper is engaged."""
    OFF = 0         #: never
    ALWAYS = 1      #: in every cycle: free motion is damped too
    CONTACT = 2     #: while ``|f2| > threshold``, and ``release_ms`` after (the recommended mode)
    # 3 is free: it engages nothing. An energy-reserve mode (engaged while ``po`` is below a
    # reserve) was measured there and left out (docs/design.md, *Damping injection*).


def damping_mode(mode):
    """Return the :class:`DampingMode` that ``mode`` names: a mode, its value, or its name in
    lower case (``"off"``, ``"always"``, ``"contact"``, as scenarios give it).

    Raises
    ------
    ValueError
        If ``mode`` is none of these.
    """
    if isinstance(mode, str):
        if mode.islower() and mode.upper() in DampingMode.__members__:
            return DampingMode[mode.upper()]
    elif not isinstance(mode, bool):
        with contextlib.suppress(ValueError):
            return DampingMode(mode)
    names = ", ".join(repr(member.name.lower()) for member in DampingMode)
    raise ValueError(f"Damping mode must be a DampingMode, its value or one of {names}, not "
                     f"{mode!r}")


class DampingInjector(wiring.Component):
    """An adjustable damper on the velocity estimate, engaged by a mode.

    In every cycle::

        speed   = min(floor(|velocity| / 2**frac_bits), 65535)        # counts per second
        damping = -sign(velocity) * min(floor(b_inj * speed / 2**16), 32767)   if engaged

    in current LSBs, from the velocity of three cycles before; the sign is the velocity's of the
    cycle before, and the output is 0 in any cycle whose velocity is 0 or has the other sign, so
    that it never pushes along the estimate. Flooring keeps ``|damping|`` at most
    ``b_inj · |velocity|``.

    Engagement, registered with the product (:class:`DampingMode`): ``CONTACT`` is engaged while
    ``|f2| > threshold`` and for ``release_ms`` milliseconds after (to within one), so that a
    contact that dithers on the wall's surface, where ``f2`` comes and goes, stays damped, and
    free motion away from contact is not.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz (the release timer counts milliseconds).
    velocity_width : int
        Width of the ``velocity`` input. Default 34 (a :class:`~pocore.tmethod.TMethodVelocity`
        at 24 MHz with 8 fractional bits).
    frac_bits : int
        Fractional bits of ``velocity``, in counts per second. Default 8.
    kt, current_lsb, counts_per_rev : float, float, int
        Torque constant (N·m/A), current per LSB (A) and counts per revolution. They set the
        Python-side scale :attr:`b_inj_lsb` only. Defaults those of
        :data:`~pocore.config.DEFAULT_CONFIG`.

    Members
    -------
    estimate : In(VelocityEstimate(velocity_width))
        The T-method velocity (the property ``velocity``), ``2**-frac_bits`` counts per second,
        and ``moving``, which must be ``velocity != 0`` in every cycle.
    b_inj : In(unsigned(16))
        The damping, UQ0.16 current LSBs per count per second (:attr:`b_inj_lsb` N·m·s/rad).
    mode : In(DampingMode)
        When the damper is engaged.
    threshold : In(unsigned(15))
        ``CONTACT``: the ``|f2|`` above which the device is in contact, in current LSBs.
    release_ms : In(unsigned(8))
        ``CONTACT``: how long the damper stays engaged after contact ends, in milliseconds.
    f2 : In(signed(16))
        The virtual environment's force command, in current LSBs.
    damping : Out(signed(16))
        The damping current, in current LSBs; for the PO/PC's ``damping`` input.
    engaged : Out(1)
        The damper is engaged (registered: it gates the magnitude one cycle later), from the
        ``f2``, ``mode``, ``threshold`` and ``release_ms`` of two cycles before.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range.
    """
    #: Cycles from a velocity to the magnitude that it gives.
    LATENCY = 3

    def __init__(self, *, clk_hz=DEFAULT_CONFIG.clk_hz, velocity_width=34, frac_bits=8,
                 kt=DEFAULT_CONFIG.kt_n_m_per_a,
                 current_lsb=DEFAULT_CONFIG.current_lsb,
                 counts_per_rev=DEFAULT_CONFIG.counts_per_rev):
        self._clk_hz = check_clock_hz(clk_hz)
        if self._clk_hz < 1000:
            raise ValueError(f"The release timer counts milliseconds: the clock must be at "
                             f"least 1000 Hz, not {self._clk_hz}")
        self._velocity_width = check_int("Velocity width", velocity_width, minimum=2)
        self._frac_bits = check_int("Fractional bits", frac_bits, minimum=0, maximum=32)
        self._kt = check_real("Torque constant", kt, positive=True)
        self._current_lsb = check_real("Current LSB", current_lsb, positive=True)
        self._counts_per_rev = check_int("Counts per revolution", counts_per_rev, minimum=1)
        super().__init__({
            "estimate": In(VelocityEstimate(velocity_width)),
            "b_inj": In(unsigned(16)),
            "mode": In(DampingMode),
            "threshold": In(unsigned(15)),
            "release_ms": In(unsigned(8)),
            "f2": In(signed(16)),
            "damping": Out(signed(16)),
            "engaged": Out(1),
        })

    velocity = alias("estimate.velocity")

    @property
    def clk_hz(self):
        """Clock frequency, in hertz."""
        return self._clk_hz

    @property
    def frac_bits(self):
        """Fractional bits of ``velocity``."""
        return self._frac_bits

    @property
    def current_lsb(self):
        """Current per LSB of ``f2``, ``threshold`` and ``damping``, in amperes."""
        return self._current_lsb

    @property
    def b_inj_lsb(self):
        """Damping per LSB of ``b_inj``, in N·m·s/rad."""
        return b_inj_lsb(self._kt, self._current_lsb, self._counts_per_rev)

    def b_inj_from_si(self, damping):
        """Return the ``b_inj`` value nearest ``damping`` N·m·s/rad (:func:`b_inj_from_si`)."""
        return b_inj_from_si(damping, self.b_inj_lsb)

    def elaborate(self, platform):
        m = Module()
        velocity = self.velocity

        # Stage 1: |f2|, registered so that the contact test starts at a flip-flop: the path
        # from the watchdog's `expired` through `f2`, its negation and the comparison was the
        # core's critical path on both boards. The millisecond strobe is registered with it, so
        # that the release counts the milliseconds it counted before.
        _, ms_strobe = millisecond_tick(m, self._clk_hz)
        f2_magnitude = Signal(unsigned(16))
        ms_passed = Signal()
        m.d.sync += [f2_magnitude.eq(absolute(self.f2)), ms_passed.eq(ms_strobe)]

        # Stage 1, beside it: the speed in whole counts per second, saturated.
        speed = Signal(unsigned(16))
        # Saturation by the high bits, not a comparator: it costs no carry chain.
        whole = absolute(velocity) >> self._frac_bits
        m.d.sync += speed.eq(Mux(whole[16:].any(), SPEED_MAX, whole[:16]))

        # Stage 2: contact, with its release time (a count of milliseconds), and the
        # engagement; beside them the product, a 16 x 16 multiply (one DSP on an iCE40 UP5K).
        remaining = Signal(8)
        touching = f2_magnitude > self.threshold
        with m.If(touching):
            m.d.sync += remaining.eq(self.release_ms)
        with m.Elif(ms_passed & (remaining != 0)):
            m.d.sync += remaining.eq(remaining - 1)
        in_contact = touching | (remaining != 0)
        with m.Switch(self.mode):
            with m.Case(DampingMode.ALWAYS):
                m.d.sync += self.engaged.eq(1)
            with m.Case(DampingMode.CONTACT):
                m.d.sync += self.engaged.eq(in_contact)
            with m.Default():
                m.d.sync += self.engaged.eq(0)
        product = Signal(unsigned(32))
        m.d.sync += product.eq(self.b_inj * speed)

        # Stage 3: the magnitude, floored and saturated to 15 bits, and its negation.
        magnitude = Signal(unsigned(15))
        negated = Signal(signed(16))
        shifted = product[B_INJ_FRAC_BITS:]
        limited = Mux(self.engaged, Mux(shifted[15], (1 << 15) - 1, shifted[:15]), 0)
        m.d.sync += [magnitude.eq(limited), negated.eq(-limited)]

        # The sign is the registered one; an estimate of 0, or of the other sign, turns the
        # output off in the same cycle. The producer's `moving` says that it is 0: the zero test
        # of the velocity itself, into the PO/PC's sum, was the critical path of the iCEBreaker
        # and of the 8-axis ULX3S.
        negative = Signal()
        m.d.sync += negative.eq(velocity[-1])
        acting = self.estimate.moving & (negative == velocity[-1])
        m.d.comb += self.damping.eq(Mux(acting, Mux(negative, magnitude, negated), 0))
        return m
