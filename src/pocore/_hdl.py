"""Small HDL expressions that several blocks need, so that each is written once."""

from amaranth.hdl import C, Const, Mux, Signal, Value

__all__ = ["clamp", "fits", "saturate", "absolute", "next_state", "millisecond_tick",
           "round_robin"]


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


def round_robin(m, ready, take):
    """Add to ``m`` a round-robin choice among the set bits of ``ready`` (one a requester); return
    the index chosen, valid while ``ready`` has a bit set. It is the first set bit at or after
    the one after the last taken, cyclically, so that a requester waits for every other at most
    once. ``take`` takes the choice of its cycle: the next search starts after it."""
    count = len(ready)
    pointer = Signal(range(count), name="round_robin_pointer")
    at_or_after = Signal(count, name="round_robin_at_or_after")
    candidates = Signal(count, name="round_robin_candidates")
    chosen = Signal(range(count), name="round_robin_chosen")
    m.d.comb += [
        at_or_after.eq(ready & (C((1 << count) - 1, count) << pointer)[:count]),
        candidates.eq(Mux(at_or_after.any(), at_or_after, ready)),
    ]
    for k in reversed(range(count)):         # the lowest candidate, the last assignment
        with m.If(candidates[k]):
            m.d.comb += chosen.eq(k)
    with m.If(take):
        m.d.sync += pointer.eq(Mux(chosen == count - 1, 0, chosen + 1))
    return chosen
