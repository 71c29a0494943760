"""Model of :class:`pocore.supply.SupplyCompensation`."""

from .base import Model, clamp

__all__ = ["SupplyCompensationModel"]


class SupplyCompensationModel(Model):
    """Bit-exact model of a :class:`~pocore.supply.SupplyCompensation`, one step a supply
    reading.

    Members
    -------
    gain : int
        The gain after the last reading, UQ2.14 (1.0 after construction).
    """
    STEP = "sample"

    def __init__(self, block):
        self.nominal = block.nominal
        self.frac_bits = block.GAIN_FRAC_BITS
        self.limit = block.GAIN_LIMIT
        self.gain = 1 << self.frac_bits

    def step(self, vbus):
        """Take a supply reading (ADC code); return the gain it sets: ``nominal * 2**14 //
        vbus``, or the limit when ``vbus`` is at most a quarter of the nominal."""
        if 4 * vbus <= self.nominal:
            self.gain = self.limit
        else:
            self.gain = (self.nominal << self.frac_bits) // vbus
        return self.gain

    def compensate(self, duty):
        """Return ``duty`` (Q1.15) scaled by the gain, floored and saturated to ±32767."""
        return clamp((duty * self.gain) >> self.frac_bits, -32767, 32767)
