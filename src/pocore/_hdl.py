"""Small HDL expressions that several blocks need, so that each is written once."""

from amaranth.hdl import Array, C, Const, Mux, Signal, Value

__all__ = ["clamp", "fits", "saturate", "absolute", "next_state", "millisecond_tick",
           "round_robin", "select", "indexed_name"]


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


def round_robin(m, requests, free, *, cancel=None):
    """Add to ``m`` a round-robin arbiter for ``len(requests)`` requesters of one shared unit;
    return ``(start, chosen)``.

    A strobe of ``requests`` (one bit a requester) is held, pending, until it is served or
    dropped by its bit of ``cancel``. In a cycle in which ``free`` is high and a request is
    pending or strobes, ``start`` is high and ``chosen`` is the index served: the first
    requester at or after the one after the last served, cyclically, so that each waits for every
    other at most once. A request served in the cycle it strobes waits no cycle."""
    count = len(requests)
    pending = Signal(count, name="round_robin_pending")
    ready = Signal(count, name="round_robin_ready")
    pointer = Signal(range(count), name="round_robin_pointer")
    at_or_after = Signal(count, name="round_robin_at_or_after")
    candidates = Signal(count, name="round_robin_candidates")
    chosen = Signal(range(count), name="round_robin_chosen")
    start = Signal(name="round_robin_start")
    everyone = C((1 << count) - 1, count)
    m.d.comb += [
        ready.eq((pending | requests) & (everyone if cancel is None else ~cancel)),
        start.eq(free & ready.any()),
        at_or_after.eq(ready & (everyone << pointer)[:count]),
        candidates.eq(Mux(at_or_after.any(), at_or_after, ready)),
    ]
    for k in reversed(range(count)):         # the lowest candidate, the last assignment
        with m.If(candidates[k]):
            m.d.comb += chosen.eq(k)
    m.d.sync += pending.eq(ready & ~Mux(start, (C(1, count) << chosen)[:count], 0))
    with m.If(start):
        m.d.sync += pointer.eq(Mux(chosen == count - 1, 0, chosen + 1))
    return start, chosen


def select(signals, index):
    """Return the signal of ``signals`` (one a requester of a shared unit) at ``index``: the
    signal itself when there is one, with no multiplexer."""
    return signals[0] if len(signals) == 1 else Array(signals)[index]


def indexed_name(name, index, count):
    """Return the name of requester ``index``'s signal ``name``, of ``count``: ``name`` itself
    when there is one, ``name_index`` otherwise."""
    return name if count == 1 else f"{name}_{index}"
