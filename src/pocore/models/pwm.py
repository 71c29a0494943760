"""Model of :class:`pocore.pwm.PWM`'s on-times."""

from .base import Model

__all__ = ["PWMModel"]


class PWMModel(Model):
    """Bit-exact model of a :class:`~pocore.pwm.PWM`'s on-time, one step a segment.

    Each segment's on-time is the latched duty's magnitude times the segment's cycles, with the
    fraction below one cycle carried to the next segment by first-order dithering. For an
    ``"en_dir"`` PWM the magnitude is EN's duty, ``(1 + s * duty) / 2`` with ``s`` the
    direction's sign, in Q1.15 and truncated.

    Members
    -------
    residue : int
        The dither accumulator before the next segment, in duty LSBs times cycles.
    """
    STEP = "segment"

    def __init__(self, block):
        self.frac_bits = block.DUTY_FRAC_BITS
        self.segment_cycles = block.segment_cycles
        self.style = block.style
        self.residue = 0

    def step(self, duty, reverse=False):
        """Return ``(on_cycles, positive)`` of the segment that latches ``duty`` (and, for an
        ``"en_dir"`` PWM, ``reverse``).

        ``positive`` is ``None`` for a zero duty, which keeps the previous direction, except for
        ``"en_dir"``, where it is ``not reverse``.
        """
        frac_bits = self.frac_bits
        full = (1 << frac_bits) - 1
        if self.style == "en_dir":
            magnitude = min(((1 << frac_bits) + (-duty if reverse else duty)) >> 1, full)
        else:
            magnitude = min(abs(duty), full)
        product = magnitude * self.segment_cycles
        total = self.residue + (product & ((1 << frac_bits) - 1))
        on = (product >> frac_bits) + (total >> frac_bits)
        self.residue = total & ((1 << frac_bits) - 1)
        if self.style == "en_dir":
            return on, not reverse
        return on, (None if duty == 0 else duty > 0)
