"""Models of :class:`pocore.current_loop.CurrentLoop`'s control law: bit-exact, and in
floating point."""

from .._validate import check_real
from ..current_loop import GAIN_FRAC_BITS
from .base import Model, clamp, saturate

__all__ = ["CurrentLoopModel", "FloatCurrentLoopModel"]


class CurrentLoopModel(Model):
    """Bit-exact model of a :class:`~pocore.current_loop.CurrentLoop`'s control arithmetic, one
    step a sample.

    Settings
    --------
    kp, ki, kd, kff : int
        The gains, UQ12.4, as the block's ports of the same names (default 0).
    trip_level : int
        The over-current trip level, in current LSBs (default the largest, 32767).
    """
    STEP = "sample"
    SETTINGS = {"kp": 0, "ki": 0, "kd": 0, "kff": 0, "trip_level": (1 << 15) - 1}

    def __init__(self, block):
        self.integral_limit = block.INTEGRAL_LIMIT
        self.duty_max = round(1 / block.duty_lsb) - 1
        self.integral = 0
        self.e_prev = 0
        self.duty = 0
        self.saturated = False
        self.fault = False

    def clear_fault(self):
        """Clear the latched fault, as ``clear_fault`` does."""
        self.fault = False

    def step(self, current, iref):
        """Process one current sample (ADC codes) and ``iref`` (current LSBs); return the new
        duty (Q1.15)."""
        if abs(current) > self.trip_level:
            self.fault = True
        if self.fault:
            self.integral = self.e_prev = self.duty = 0
            self.saturated = False
            return self.duty
        e = saturate(iref - current, 16)
        de = saturate(e - self.e_prev, 16)
        self.e_prev = e
        acc = self.kp * e + self.kd * de + self.kff * iref
        held = self.saturated and ((e > 0) == (self.duty > 0))
        if not held:
            self.integral = clamp(self.integral + self.ki * e, -self.integral_limit,
                                  self.integral_limit)
        acc += self.integral
        shifted = acc >> GAIN_FRAC_BITS
        self.saturated = abs(shifted) > self.duty_max
        self.duty = clamp(shifted, -self.duty_max, self.duty_max)
        return self.duty


class FloatCurrentLoopModel(Model):
    """The current loop's control law in floating point and SI units, one call per sample.

    The duty computed from a sample is applied from the next sample on, the one-sample delay of
    the gateware (conversion, arithmetic, then the PWM's segment latch).

    Parameters
    ----------
    gains : dict
        Gains in SI units, as :data:`~pocore.current_loop.DEFAULT_GAINS`.
    supply_v : float
        Bridge supply, in volts.
    sample_s : float
        Sample period, in seconds.
    """
    STEP = "sample"

    def __init__(self, gains, *, supply_v, sample_s):
        self.gains = dict(gains)
        self.supply_v = check_real("Supply voltage", supply_v, positive=True)
        self.sample_s = check_real("Sample period", sample_s, positive=True)
        self.integral = 0.0
        self._e_prev = 0.0
        self._duty_next = 0.0

    def step(self, iref, measured):
        """Take a sample (amperes); return the duty (a fraction of the supply) to apply now."""
        g, supply = self.gains, self.supply_v
        e = iref - measured
        self.integral = max(-supply, min(supply,
                                         self.integral + g["ki_v_per_a_s"] * e * self.sample_s))
        volts = (g["kp_v_per_a"] * e + g["kd_v_s_per_a"] * (e - self._e_prev) / self.sample_s
                 + g["kff_v_per_a"] * iref + self.integral)
        self._e_prev = e
        duty, self._duty_next = self._duty_next, max(-1.0, min(1.0, volts / supply))
        return duty


