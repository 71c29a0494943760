"""Model of :class:`pocore.divider.SequentialDivider`."""

from .base import Model

__all__ = ["DividerModel", "divide"]


def divide(dividend, divisor, quotient_width):
    """Compute what :class:`SequentialDivider` computes, in Python.

    Returns ``(quotient, remainder)``. The precondition of the gateware is checked here too, so a
    caller that violates it in a model run learns about it instead of getting a silently wrong
    answer.

    Raises
    ------
    ValueError
        If ``divisor`` is zero, or the quotient does not fit in ``quotient_width`` bits.
    """
    if divisor <= 0:
        raise ValueError(f"Divisor must be positive, not {divisor}")
    if dividend >> quotient_width >= divisor:
        raise ValueError(
            f"Quotient of {dividend} / {divisor} does not fit in {quotient_width} bits")
    return divmod(dividend, divisor)


class DividerModel(Model):
    """Bit-exact model of a :class:`~pocore.divider.SequentialDivider`: one step a division.

    The block's result comes :attr:`~pocore.divider.SequentialDivider.latency` cycles after it
    accepts a request; this model gives the values only.
    """
    STEP = "division"

    def __init__(self, block):
        self.quotient_width = block.quotient_width

    def step(self, dividend, divisor):
        """Return ``(quotient, remainder)`` of one division (see :func:`divide`)."""
        return divide(dividend, divisor, self.quotient_width)
