"""Small HDL expressions that several blocks need, so that each is written once."""

from amaranth.hdl import Const, Mux, Signal, Value

__all__ = ["clamp", "fits", "saturate", "absolute", "next_state", "millisecond_tick"]


def clamp(value, low, high):
    """Return ``value`` saturated to ``[low, high]``."""
    return Mux(value > high, high, Mux(value < low, low, value))


def fits(value, width, *, symmetric=False):
    """Return whether signed ``value`` fits ``signed(width)``: every bit from ``width - 1`` up
    equals its sign. ``symmetric`` excludes the most negative value as well."""
    value = Value.cast(value)
    if len(value) < width:
        return Const(1)
    high = value[width - 1:]
    inside = high.all() | ~high.any()
    if symmetric:
        inside &= ~(high.all() & ~value[:width - 1].any())
    return inside


def saturate(value, width, *, symmetric=False):
    """Return signed ``value`` saturated to ``signed(width)``, or to ``±(2**(width-1) - 1)`` if
    ``symmetric``.

    The same result as ``clamp`` to those limits, but without comparators (see :func:`fits`)."""
    value = Value.cast(value)
    if len(value) < width or (len(value) == width and not symmetric):
        return value
    largest = (1 << (width - 1)) - 1
    smallest = -largest if symmetric else -largest - 1
    return Mux(fits(value, width, symmetric=symmetric), value[:width].as_signed(),
               Mux(value[-1], smallest, largest))


def absolute(value):
    """Return ``|value|`` of a signed value (one bit wider than needed for the most negative)."""
    return Mux(value < 0, -value, value)


def millisecond_tick(m, clk_hz):
    """Add a free-running prescaler of ``clk_hz // 1000`` cycles to module ``m``; return
    ``(counter, strobe)``: the counter (a later ``m.d.sync`` assignment may restart it) and a
    strobe that is high in its last cycle of each millisecond."""
    ms_cycles = int(clk_hz) // 1000
    counter = Signal(range(ms_cycles), name="ms_counter")
    strobe = counter == ms_cycles - 1
    m.d.sync += counter.eq(Mux(strobe, 0, counter + 1))
    return counter, strobe


def next_state(m, register):
    """Return the next-state signal of ``register`` in module ``m``: ``register`` takes its value
    at every clock edge, and it holds ``register`` unless a later ``m.d.comb`` assignment sets
    it. Logic that reads it sees in one cycle what ``register`` will hold in the next."""
    following = Signal.like(register, name=f"{register.name}_next")
    m.d.comb += following.eq(register)
    m.d.sync += register.eq(following)
    return following
