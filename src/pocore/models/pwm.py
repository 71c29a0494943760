"""Model of :class:`pocore.pwm.PWM`'s on-times."""

from .base import Model

__all__ = ["PWMModel"]


class PWMModel(Model):
    """Bit-exact model of a :class:`~pocore.pwm.PWM`'s on-time, one step a segment.

    Each segment's on-time is the latched duty's magnitude times the segment's cycles, with the
    fraction below one cycle carried to the next segment by first-order dithering.

    Members
    -------
    residue : int
        The dither accumulator before the next segment, in duty LSBs times cycles.
    """
    STEP = "segment"

    def __init__(self, block):
        self.frac_bits = block.DUTY_FRAC_BITS
        self.segment_cycles = block.segment_cycles
        self.residue = 0

    def step(self, duty):
        """Return ``(on_cycles, positive)`` of the segment that latches ``duty``.

        ``positive`` is ``None`` for a zero duty, which keeps the previous direction.
        """
        frac_bits = self.frac_bits
        magnitude = min(abs(duty), (1 << frac_bits) - 1)
        product = magnitude * self.segment_cycles
        total = self.residue + (product & ((1 << frac_bits) - 1))
        on = (product >> frac_bits) + (total >> frac_bits)
        self.residue = total & ((1 << frac_bits) - 1)
        return on, (None if duty == 0 else duty > 0)
