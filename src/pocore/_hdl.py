"""Small HDL expressions that several blocks need, so that each is written once."""

from amaranth.hdl import Mux

__all__ = ["clamp", "absolute"]


def clamp(value, low, high):
    """Return ``value`` saturated to ``[low, high]``."""
    return Mux(value > high, high, Mux(value < low, low, value))


def absolute(value):
    """Return ``|value|`` of a signed value (one bit wider than needed for the most negative)."""
    return Mux(value < 0, -value, value)
