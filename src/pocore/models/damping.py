"""Model of :class:`pocore.damping.DampingInjector`, cycle by cycle and bit for bit."""

from ..damping import B_INJ_FRAC_BITS, SPEED_MAX, DampingMode
from .base import Model

__all__ = ["DampingModel", "damping_current"]


def damping_current(b_inj, velocity, frac_bits):
    """Return the damper's current for a steady ``velocity`` (``2**-frac_bits`` counts/s), in
    current LSBs: ``-sign(velocity) * min(floor(b_inj * speed / 2**16), 32767)``, the speed in
    whole counts per second saturated at :data:`~pocore.damping.SPEED_MAX`."""
    speed = min(abs(velocity) >> frac_bits, SPEED_MAX)
    magnitude = min((b_inj * speed) >> B_INJ_FRAC_BITS, (1 << 15) - 1)
    return -magnitude if velocity > 0 else magnitude if velocity < 0 else 0


class DampingModel(Model):
    """Cycle-exact model of a :class:`~pocore.damping.DampingInjector`.

    :meth:`step` takes one cycle's inputs and returns ``(damping, engaged)`` as the block shows
    them in that cycle.

    Settings
    --------
    b_inj, mode, threshold, release_ms
        The block's inputs of the same names (defaults 0, ``OFF``, 0, 0).
    """
    STEP = "cycle"
    SETTINGS = {"b_inj": 0, "mode": DampingMode.OFF, "threshold": 0, "release_ms": 0}

    def __init__(self, block):
        self.frac_bits = block.frac_bits
        self.ms_cycles = int(block.clk_hz) // 1000
        self._tick = 0
        self._f2_magnitude = 0     # stage 1
        self._ms_passed = False
        self._speed = 0
        self._remaining = 0        # stage 2
        self._engaged = 0          # ... the ``engaged`` output
        self._product = 0
        self._magnitude = 0        # stage 3
        self._negative = 0

    def step(self, *, velocity, f2=0):
        """Run one cycle with the velocity estimate and ``f2`` of that cycle; return
        ``(damping, engaged)``."""
        negative = velocity < 0
        acting = velocity != 0 and self._negative == negative
        magnitude = self._magnitude
        damping = (magnitude if self._negative else -magnitude) if acting else 0
        out = (damping, self._engaged)

        # The registers, from this cycle's inputs and state.
        touching = self._f2_magnitude > self.threshold
        in_contact = touching or self._remaining != 0
        mode = self.mode.value if isinstance(self.mode, DampingMode) else int(self.mode)
        gate = {DampingMode.ALWAYS.value: True, DampingMode.CONTACT.value: in_contact}.get(
            mode, False)
        if touching:
            self._remaining = self.release_ms
        elif self._ms_passed and self._remaining:
            self._remaining -= 1
        last_tick = self._tick == self.ms_cycles - 1
        self._tick = 0 if last_tick else self._tick + 1
        self._ms_passed = last_tick
        self._f2_magnitude = abs(f2)
        shifted = self._product >> B_INJ_FRAC_BITS
        self._magnitude = min(shifted, (1 << 15) - 1) if self._engaged else 0
        self._product = self.b_inj * self._speed
        self._speed = min(abs(velocity) >> self.frac_bits, SPEED_MAX)
        self._engaged = int(gate)
        self._negative = negative
        return out
