"""Small HDL expressions that several blocks need, so that each is written once."""

from amaranth.hdl import Mux, Value

__all__ = ["clamp", "saturate", "absolute"]


def clamp(value, low, high):
    """Return ``value`` saturated to ``[low, high]``."""
    return Mux(value > high, high, Mux(value < low, low, value))


def saturate(value, width):
    """Return signed ``value`` saturated to ``signed(width)``.

    The same result as ``clamp`` to the limits of the width, but without comparators: ``value``
    fits when every bit from ``width - 1`` up equals its sign."""
    value = Value.cast(value)
    if len(value) <= width:
        return value
    high = value[width - 1:]
    largest = (1 << (width - 1)) - 1
    return Mux(high.all() | ~high.any(), value[:width].as_signed(),
               Mux(value[-1], -largest - 1, largest))


def absolute(value):
    """Return ``|value|`` of a signed value (one bit wider than needed for the most negative)."""
    return Mux(value < 0, -value, value)
