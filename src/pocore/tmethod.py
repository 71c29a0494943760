"""Quadrature decoding and encoder velocity estimation (Han & Ryu 2008, §4.1).

Three estimators share one output convention, so that a design can swap them:

* :class:`TMethodVelocity`, the fixed-position method: one count over the time between two edges,
  updated on every edge. Excellent at low speed, its quantization is about ``1/m`` for ``m`` clock
  cycles per count.
* :class:`MMethodVelocity`, the fixed-time method: counts per window. Its resolution is one count
  per window, the paper's baseline.
* :class:`MTMethodVelocity`, Ohmae's M/T method: counts over the clock time between the edges that
  close a window. Accurate at both ends of the speed range. :class:`SharedMTMethodVelocity` is
  the M/T estimators of several axes, with one multiplier and divider in turn.

Conventions
-----------
* ``step`` is a one-cycle strobe per encoder count; ``dir`` is valid with it, 0 when the position
  increases and 1 when it decreases.
* ``velocity`` is a signed fixed-point number, positive when the position increases. Its scale is
  the Python attribute ``velocity_lsb``, in counts per second per LSB; ``counts_per_rev`` converts
  counts to revolutions.
* ``updated`` strobes in the first cycle in which ``velocity`` shows a value computed from edges.
* ``period`` is an unsigned number of clock cycles: the measurement interval of the last update.
"""

import math

from amaranth.hdl import C, Cat, Module, Mux, Signal, signed, unsigned
from amaranth.lib import cdc, wiring
from amaranth.lib.wiring import In, Out

from ._hdl import absolute, indexed_name, next_state, round_robin, select
from ._validate import check_bool, check_clock_hz, check_int, check_real
from .config import DEFAULT_CONFIG
from .divider import SequentialDivider
from .interfaces import EncoderEdges, VelocityEstimate, alias

__all__ = ["QuadratureDecoder", "TMethodVelocity", "MMethodVelocity", "MTMethodVelocity",
           "SharedMTMethodVelocity", "LINE_FILTER_CYCLES", "line_fault_latency"]

#: :class:`QuadratureDecoder`'s default ``line_filter_cycles``: 0.5 µs at 24 MHz.
LINE_FILTER_CYCLES = 12


def line_fault_latency(line_filter_cycles=LINE_FILTER_CYCLES):
    """Return the cycles from a differential pair turning equal at the pins to a
    :class:`QuadratureDecoder`'s ``line_fault``: its two synchronizer stages and the filter."""
    return 2 + line_filter_cycles


def _cycles(name, seconds, clk_hz, *, width):
    seconds = check_real(name, seconds, positive=True)
    cycles = round(seconds * clk_hz)
    if cycles < 1:
        raise ValueError(f"{name} of {seconds} s is shorter than one clock cycle")
    if cycles >= 1 << width:
        raise ValueError(
            f"{name} of {seconds} s is {cycles} cycles, which does not fit a {width}-bit timer")
    return cycles


class QuadratureDecoder(wiring.Component):
    """x4 quadrature decoder with input synchronizers, a glitch filter, and optionally line
    diagnostics for differential encoders and an index input.

    The inputs pass a two-flip-flop synchronizer, then a glitch filter per channel: a channel's
    filtered level changes only once the synchronized input has shown the new level on
    ``filter_cycles`` consecutive cycles. The filtered pair is decoded as Gray code, A leading B
    for increasing position.

    Differential lines
        An industrial encoder drives each channel as an RS-422 pair, A with its complement Ā
        (``a_n``), B with B̄. While the wiring is sound the two lines of a pair differ, but for
        a cycle or two of skew at an edge. With ``differential=True`` the decoder takes the
        complements too, synchronized like the channels, and ``line_fault`` rises once the two
        lines of a pair (Z with Z̄ as well, with ``index=True``) have been equal for
        ``line_filter_cycles`` consecutive cycles: a broken wire pulled to a rail, a short
        between the two lines, or a channel stuck at a level. A line stuck at the level its
        complement also has is seen at once; one stuck at the other level is seen when the
        channel would have changed, that is, at its next edge in motion. The channels are
        decoded from the true lines (A, B) as in the single-ended decoder.
    Index
        With ``index=True``, ``z`` (and ``z_n`` if differential) is the encoder's once-per-turn
        index, active high. It is synchronized and filtered as A and B are, and on each rising
        edge of the filtered index ``index_position`` latches the position that the decoder
        shows in that cycle, and ``index_seen`` rises and stays high.

    Parameters
    ----------
    position_width : int
        Width of ``position``, in bits. Default 32.
    filter_cycles : int
        Cycles that an input must be stable before it counts. 1 disables filtering. Default 3.
    differential : bool
        Take the complementary lines and watch each pair. Default ``False``.
    line_filter_cycles : int
        Cycles for which a pair's lines must be equal before ``line_fault`` rises, 2 or more
        (an edge's skew can make them equal for a cycle). Default 12, 0.5 µs at 24 MHz.
    index : bool
        Take an index input and latch the position at it. Default ``False``.

    Members
    -------
    a : In(1)
        Encoder channel A, asynchronous to the clock.
    b : In(1)
        Encoder channel B, asynchronous to the clock.
    position : Out(signed(position_width))
        Position, in counts (signed integer, 4 per encoder line). Saturates at the limits of its
        width; it never wraps.
    edges : Out(EncoderEdges)
        ``step`` strobes for one cycle per count, in the cycle in which ``position`` first shows
        it, even when ``position`` is saturated; ``dir`` is valid with it: 0 when the position
        increased, 1 when it decreased. The properties ``step`` and ``dir`` are these two
        signals.
    error : Out(1)
        Strobe on an illegal transition (both channels changed at once). An illegal transition
        does not move ``position``.
    a_n, b_n : In(1)
        Only with ``differential=True``: the complements Ā and B̄, asynchronous to the clock.
    line_fault : Out(1)
        Only with ``differential=True``: high in every cycle in which some pair's synchronized
        lines have been equal for the last ``line_filter_cycles`` cycles.
    z : In(1)
        Only with ``index=True``: the index, active high, asynchronous to the clock.
    z_n : In(1)
        Only with ``index=True`` and ``differential=True``: the index's complement Z̄.
    index_position : Out(signed(position_width))
        Only with ``index=True``: the position at the last rising edge of the index, in
        counts; 0 until the first.
    index_seen : Out(1)
        Only with ``index=True``: 1 from the first rising edge of the index on.

    Latency
    -------
    A change of ``a`` or ``b`` shows as ``step`` ``2 + filter_cycles + 1`` cycles later: two
    synchronizer stages, the filter, and the decode register. A pair that turns equal at the
    pins shows as ``line_fault`` ``2 + line_filter_cycles`` cycles later
    (:attr:`line_fault_latency`). A rising edge of ``z`` latches ``index_position`` after the
    same ``2 + filter_cycles + 1`` cycles as a step.

    Raises
    ------
    TypeError
        If a parameter is not an integer, or ``differential`` or ``index`` not a boolean.
    ValueError
        If ``position_width`` is less than 2, ``filter_cycles`` is less than 1 or
        ``line_filter_cycles`` less than 2.
    """
    def __init__(self, *, position_width=32, filter_cycles=3, differential=False,
                 line_filter_cycles=LINE_FILTER_CYCLES, index=False):
        self._position_width = check_int("Position width", position_width, minimum=2)
        self._filter_cycles = check_int("Filter cycles", filter_cycles, minimum=1)
        self._differential = check_bool("Differential", differential)
        self._line_filter_cycles = check_int("Line filter cycles", line_filter_cycles,
                                             minimum=2)
        self._index = check_bool("Index", index)
        members = {
            "a": In(1),
            "b": In(1),
            "position": Out(signed(position_width)),
            "edges": Out(EncoderEdges()),
            "error": Out(1),
        }
        if differential:
            members.update(a_n=In(1), b_n=In(1), line_fault=Out(1))
        if index:
            members.update(z=In(1), index_position=Out(signed(position_width)),
                           index_seen=Out(1))
            if differential:
                members["z_n"] = In(1)
        super().__init__(members)

    step = alias("edges.step")
    dir = alias("edges.dir")

    @property
    def position_width(self):
        """Width of ``position``, in bits."""
        return self._position_width

    @property
    def filter_cycles(self):
        """Cycles that an input must be stable before it counts."""
        return self._filter_cycles

    @property
    def differential(self):
        """Whether the decoder takes the complementary lines and watches each pair."""
        return self._differential

    @property
    def line_filter_cycles(self):
        """Cycles for which a pair's lines must be equal before ``line_fault`` rises."""
        return self._line_filter_cycles

    @property
    def index(self):
        """Whether the decoder takes an index input."""
        return self._index

    @property
    def latency(self):
        """Cycles from a change of ``a`` or ``b`` to the ``step`` it causes."""
        return 2 + self._filter_cycles + 1

    @property
    def line_fault_latency(self):
        """Cycles from a pair turning equal at the pins to ``line_fault``
        (:func:`line_fault_latency`)."""
        return line_fault_latency(self._line_filter_cycles)

    def elaborate(self, platform):
        m = Module()

        # Until the synchronizers have filled, the filtered levels load the inputs directly and
        # nothing is decoded: the encoder's state at start-up is not a count.
        warmup = Signal(range(5), init=4)
        with m.If(warmup != 0):
            m.d.sync += warmup.eq(warmup - 1)

        channels = ("a", "b", "z") if self._index else ("a", "b")
        filtered, synchronized = [], {}
        for name in channels:
            synced = synchronized[name] = Signal(name=f"{name}_sync")
            m.submodules[f"{name}_sync"] = cdc.FFSynchronizer(getattr(self, name), synced, stages=2)
            level = Signal(name=f"{name}_filtered")
            if self._filter_cycles == 1:
                m.d.sync += level.eq(synced)
            else:
                seen = Signal(range(self._filter_cycles), name=f"{name}_seen")
                with m.If((synced == level) | (warmup != 0)):
                    m.d.sync += [level.eq(synced), seen.eq(0)]
                with m.Elif(seen == self._filter_cycles - 1):
                    m.d.sync += [level.eq(synced), seen.eq(0)]
                with m.Else():
                    m.d.sync += seen.eq(seen + 1)
            filtered.append(level)

        if self._differential:
            # Each pair's lines equal for `line_filter_cycles` cycles in a row: the count
            # saturates there, and any pair at it is the fault.
            at_limit = []
            for name in channels:
                complement = Signal(name=f"{name}_n_sync")
                m.submodules[f"{name}_n_sync"] = cdc.FFSynchronizer(
                    getattr(self, f"{name}_n"), complement, stages=2)
                equal_for = Signal(range(self._line_filter_cycles + 1), name=f"{name}_equal_for")
                with m.If((synchronized[name] != complement) | (warmup != 0)):
                    m.d.sync += equal_for.eq(0)
                with m.Elif(equal_for != self._line_filter_cycles):
                    m.d.sync += equal_for.eq(equal_for + 1)
                at_limit.append(equal_for == self._line_filter_cycles)
            m.d.comb += self.line_fault.eq(Cat(at_limit).any())

        if self._index:
            z = filtered.pop()
            prev_z = Signal()
            m.d.sync += prev_z.eq(z)
            with m.If(z & ~prev_z & (warmup == 0)):
                m.d.sync += [self.index_position.eq(self.position), self.index_seen.eq(1)]

        a, b = filtered
        prev_a = Signal()
        prev_b = Signal()
        m.d.sync += [prev_a.eq(a), prev_b.eq(b)]

        delta = Signal(2)
        m.d.comb += delta.eq(Mux(warmup == 0, Cat(a ^ b, b) - Cat(prev_a ^ prev_b, prev_b), 0))

        pos_max = (1 << (self._position_width - 1)) - 1
        pos_min = -(1 << (self._position_width - 1))
        m.d.sync += [self.step.eq(0), self.error.eq(0)]
        with m.If(delta == 1):
            m.d.sync += [self.step.eq(1), self.dir.eq(0)]
            with m.If(self.position != pos_max):
                m.d.sync += self.position.eq(self.position + 1)
        with m.Elif(delta == 3):
            m.d.sync += [self.step.eq(1), self.dir.eq(1)]
            with m.If(self.position != pos_min):
                m.d.sync += self.position.eq(self.position - 1)
        with m.Elif(delta == 2):
            m.d.sync += self.error.eq(1)

        return m


def _velocity_scale(clk_hz, frac_bits):
    # One count per clock cycle, in LSBs: the dividend of every T-method division.
    return clk_hz << frac_bits


class _VelocityEstimator(wiring.Component):
    """Python-side scales shared by every velocity estimator; subclasses set ``velocity_lsb``."""

    @property
    def clk_hz(self):
        """Clock frequency, in hertz."""
        return self._clk_hz

    @property
    def counts_per_rev(self):
        """Encoder counts per revolution."""
        return self._counts_per_rev

    step = alias("edges.step")
    dir = alias("edges.dir")
    velocity = alias("estimate.velocity")

    @property
    def velocity_lsb(self):
        """Velocity per LSB, in counts per second."""
        raise NotImplementedError

    @property
    def rpm_lsb(self):
        """Velocity per LSB, in revolutions per minute."""
        return self.velocity_lsb * 60 / self._counts_per_rev

    @property
    def rad_per_s_lsb(self):
        """Velocity per LSB, in radians per second."""
        return self.velocity_lsb * 2 * math.pi / self._counts_per_rev


class _EdgeTimedEstimator(_VelocityEstimator):
    """Scales of the estimators that divide a time between edges into counts (T and M/T)."""

    @property
    def frac_bits(self):
        """Fractional bits of ``velocity``."""
        return self._frac_bits

    @property
    def timeout_cycles(self):
        """Standstill timeout, in clock cycles."""
        return self._timeout_cycles

    @property
    def scale(self):
        """Velocity of one count per clock cycle, in LSBs: the dividend of each division."""
        return self._scale

    @property
    def velocity_lsb(self):
        """Velocity per LSB, in counts per second."""
        return 2.0 ** -self._frac_bits


class TMethodVelocity(_EdgeTimedEstimator):
    """T-method (fixed-position) velocity estimator, updated on every encoder edge.

    At each ``step``, the number of clock cycles ``m`` since the previous step is divided into one
    count: ``velocity = floor(clk_hz * 2**frac_bits / m)`` in LSBs of ``2**-frac_bits`` counts per
    second, with the sign of ``dir``. Truncation adds at most ``m / (clk_hz * 2**frac_bits)``
    relative error, far below the ``1/m`` clock quantization at the defaults.

    Rules
    -----
    Reversal
        An edge opposite in direction to the previous one crosses the same encoder line again, so
        the displacement over that interval is zero (docs/design.md, *Reversal*). The velocity is
        set to exactly 0 at such an edge, and ``updated`` strobes. The next edge in the same
        direction is one count away from it and is measured normally.
    Turnaround (with ``turnaround``)
        A reversal still shows 0 first, but is then divided as if it had moved half a count
        over its interval ``m``: it shows ``floor(clk_hz * 2**frac_bits / min(2 * m, timeout))``
        with the sign of the new direction, and ``updated`` strobes again. The device has just
        crossed the line in that direction, at a speed that the encoder cannot measure; half a
        count over ``m`` is the mean speed of a turnaround a quarter of a count deep, and a
        damper on it (:mod:`pocore.damping`) damps the motion between a reversal and the next
        edge, where it would otherwise see 0 (docs/design.md, *Turnaround estimate*). The
        standstill bound holds for it as for any estimate, and ``period`` still reads ``m``.
    Standstill
        Between edges, ``|velocity|`` never exceeds one count over the time since the last edge:
        ``|velocity| <= clk_hz * 2**frac_bits / t`` in every cycle, ``t`` cycles after the last
        ``step``. While ``t`` is at most the period ``m`` of the shown estimate the bound holds by
        itself. Beyond it, the output is clamped to the larger of two lower bounds of the exact
        one: a tangent ``q - j * s`` for ``t = m + j`` (``s`` is ``q`` shifted right by
        ``floor(log2 m)``, plus one; the shift takes a cycle a bit after ``q`` lands, and the
        steeper slope meanwhile only lowers the tangent), and a bound for a time
        ``bound_horizon`` cycles ahead of ``t`` that the divider recomputes whenever no edge
        needs it. The output pipeline (see Latency) applies the tangent four slopes further on,
        so that it is within about ``5/m`` of exact in the first late cycles. The velocity is
        exactly 0 once ``t`` reaches the timeout.
    Start
        The first edge after reset or after a timeout has no interval to measure: the velocity
        is set to 0 there, ``updated`` strobes and ``period`` reads the timeout.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    counts_per_rev : int
        Encoder counts per revolution (4 per line). Default 4096. It sets only the Python-side
        scales :attr:`rpm_lsb` and :attr:`rad_per_s_lsb`.
    timer_width : int
        Width of the cycle timer, in bits. Default 24.
    timeout_s : float
        Standstill timeout, in seconds. Default 0.1.
    frac_bits : int
        Fractional bits of ``velocity``, in counts per second. Default 16.
    turnaround : bool
        Show the turnaround estimate after a reversal (see *Turnaround*). Default ``False``:
        a reversal reads 0 until the next edge.

    Members
    -------
    edges : In(EncoderEdges)
        Counts from :class:`QuadratureDecoder`: ``step`` strobes once per count, ``dir`` is
        valid with it (0 increasing, 1 decreasing). The properties ``step`` and ``dir`` are
        these two signals.
    estimate : Out(VelocityEstimate), with ``velocity : Out(signed(velocity_width))``
        Velocity, in counts per second with ``frac_bits`` fractional bits (scale
        :attr:`velocity_lsb`). Positive when the position increases.
    period : Out(unsigned(timer_width))
        Clock cycles between the last two edges, saturated at the timeout.
    updated : Out(1)
        Strobe in the first cycle in which ``velocity`` shows a value computed at an edge.

    Latency
    -------
    ``updated`` strobes :attr:`latency` cycles after the ``step`` it measures, when edges are at
    least :attr:`interval` cycles apart. Faster edges are not lost from ``position`` but only the
    newest pending interval is measured: the estimator keeps up with :attr:`max_edge_rate`. At
    12 MHz with 16 fractional bits the quotient has 40 bits, a division takes 42 cycles and
    every edge is measured up to 285,714 counts/s (4185 RPM at 4096 counts/rev); ``updated``
    follows its ``step`` by 46 cycles (3.8 µs). ``velocity``, ``period`` and ``updated`` come
    out of a three-stage pipeline behind the estimator's state: the clamp shown in each cycle
    is computed from the state of three cycles before, against bounds good three cycles on, so
    the bound holds in every cycle with one carry chain per stage.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range, or the timeout does not fit the timer.
    """
    def __init__(self, *, clk_hz, counts_per_rev=DEFAULT_CONFIG.counts_per_rev, timer_width=24,
                 timeout_s=0.1, frac_bits=16, turnaround=False):
        self._clk_hz = check_clock_hz(clk_hz)
        self._turnaround = check_bool("Turnaround", turnaround)
        self._counts_per_rev = check_int("Counts per revolution", counts_per_rev, minimum=1)
        self._timer_width = check_int("Timer width", timer_width, minimum=2, maximum=48)
        self._frac_bits = check_int("Fractional bits", frac_bits, minimum=0, maximum=32)
        self._timeout_s = check_real("Standstill timeout", timeout_s, positive=True)
        self._timeout_cycles = _cycles("Standstill timeout", timeout_s, self._clk_hz,
                                       width=timer_width)

        self._scale = _velocity_scale(self._clk_hz, frac_bits)
        self._quotient_width = self._scale.bit_length()
        super().__init__({
            "edges": In(EncoderEdges()),
            "estimate": Out(VelocityEstimate(self._quotient_width + 1)),
            "period": Out(unsigned(timer_width)),
            "updated": Out(1),
        })

    @property
    def timer_width(self):
        """Width of the cycle timer, in bits."""
        return self._timer_width

    @property
    def turnaround(self):
        """Whether a reversal shows the turnaround estimate (see *Turnaround*) rather than 0."""
        return self._turnaround

    @property
    def interval(self):
        """Cycles between back-to-back divisions: the shortest edge interval measured in full."""
        return self._quotient_width + 2

    @property
    def latency(self):
        """Cycles from a ``step`` to its ``updated`` strobe, when the divider is idle."""
        return self._quotient_width + 6

    @property
    def max_edge_rate(self):
        """Highest sustained edge rate at which every edge is measured, in counts per second."""
        return self._clk_hz / self.interval

    @property
    def bound_horizon(self):
        """Cycles ahead of the present for which each standstill bound is computed."""
        return 4 * self.interval

    def elaborate(self, platform):
        m = Module()

        timeout = self._timeout_cycles
        qw = self._quotient_width
        # One divider serves the edges' estimates and the standstill bounds; an edge comes first.
        pw = len(Signal(range(timeout + 1)))     # periods never exceed the timeout
        m.submodules.divider = divider = SequentialDivider(qw, pw, qw)

        # Cycles since the last step (the step cycle itself excluded), saturating at the timeout.
        count = Signal(range(timeout + 1), init=timeout)
        count_next = next_state(m, count)
        # `count == timeout`, registered from the next state: many paths start at it.
        stopped = Signal(init=1)
        m.d.sync += stopped.eq(count_next == timeout)
        with m.If(self.step):
            m.d.comb += count_next.eq(1)
        with m.Elif(~stopped):
            m.d.comb += count_next.eq(count + 1)

        # The estimate on show: magnitude, sign, and the period it was measured over.
        magnitude = Signal(qw)
        negative = Signal()
        shown_period = Signal.like(count, name="shown_period", init=0)
        last_dir = Signal()

        # At most one interval waits for the divider; a newer edge replaces it.
        pending = Signal()
        pending_period = Signal.like(count, name="pending_period", init=0)
        pending_dir = Signal()
        busy_dir = Signal()
        busy_period = Signal.like(count, name="busy_period", init=0)
        busy_stale = Signal()
        busy_with_edge = Signal()               # what the divider works on: an edge or a bound
        # The divider has a request in hand (not `~request.ready`, which depends on `abort`).
        dividing = Signal()
        bound_wanted = ~self.step & ~stopped
        bound_divisor = Signal.like(count, name="bound_divisor", init=0)

        # The divider is ready exactly when it has nothing in hand: `abort` is only raised while
        # `dividing`. Taking readiness from `dividing` keeps the step, through `abort`, off the
        # path into `pending` (five LUTs deep that way: the 8-axis ULX3S's critical path).
        accepted = divider.request.valid & ~dividing
        m.d.comb += [
            divider.request.valid.eq(pending | bound_wanted),
            divider.request.payload.dividend.eq(self._scale),
            divider.request.payload.divisor.eq(Mux(pending, pending_period, bound_divisor)),
            divider.result.ready.eq(1),
            # A step makes the bound in progress useless; the edge needs the divider.
            divider.abort.eq(self.step & ~busy_with_edge & dividing),
        ]
        with m.If(accepted):
            m.d.sync += [busy_with_edge.eq(pending), dividing.eq(1)]
        with m.Elif(divider.result.valid | divider.abort):
            m.d.sync += dividing.eq(0)
        with m.If(accepted & pending):
            m.d.sync += [
                pending.eq(0),
                busy_period.eq(pending_period),
                busy_dir.eq(pending_dir),
                busy_stale.eq(0),
            ]
        edge_result = divider.result.valid & busy_with_edge
        bound_result = divider.result.valid & ~busy_with_edge

        # Strobes when the state takes a new estimate; `updated` follows it with the output.
        shown_changes = Signal()
        edge_period = Signal.like(count, name="edge_period", init=0)
        m.d.sync += shown_changes.eq(0)
        # The count from which the clamp can act three cycles on: max(shown_period - 2, 0).
        activation = Signal.like(count, name="activation", init=0)
        with m.If(edge_result & ~busy_stale):
            m.d.sync += [
                magnitude.eq(divider.result.payload.quotient),
                negative.eq(busy_dir),
                shown_period.eq(busy_period),
                activation.eq(Mux(busy_period > 2, busy_period - 2, 0)),
            ]
            m.d.sync += shown_changes.eq(1)

        with m.If(self.step):
            m.d.sync += [
                last_dir.eq(self.dir),
                edge_period.eq(count),
            ]
            with m.If(stopped | (self.dir != last_dir)):
                # Reversal or start: no displacement to measure, and nothing older may land.
                m.d.sync += [
                    magnitude.eq(0),
                    shown_changes.eq(1),
                    pending.eq(0),
                    busy_stale.eq(1),
                ]
                if self._turnaround:
                    # A reversal (not a start): half a count over the turnaround's time, as the
                    # estimate of a continuing edge over twice the interval (a shift).
                    doubled = Mux(count > timeout // 2, timeout, count << 1)
                    with m.If(~stopped):
                        m.d.sync += [
                            pending.eq(1),
                            pending_period.eq(doubled),
                            pending_dir.eq(self.dir),
                        ]
            with m.Else():
                m.d.sync += [
                    pending.eq(1),
                    pending_period.eq(count),
                    pending_dir.eq(self.dir),
                ]

        # Standstill bound, recomputed whenever the divider is free, for `bound_horizon` cycles
        # ahead of `count`: a result lands at most `interval` cycles after its request and is
        # replaced `interval` cycles later, so it is valid for every cycle in which it is used.
        # Until the first result after an edge lands (at most an edge division in progress, the
        # new edge's, and a bound later), `count` is below `bound_horizon` and `fallback` holds.
        bound = Signal(qw)
        bound_fresh = Signal()
        bound_stale = Signal()
        fallback = self._scale // self.bound_horizon
        # The divisor is `min(count + bound_horizon + 1, timeout)` of the cycle before, one
        # further ahead: the same divisor whenever the count has advanced by one, and a larger one
        # (a lower bound) after a step. Both parts are kept as the count moves rather than
        # computed: `near` is `count >= near_limit`, and below it the sum follows the count up by
        # one a cycle from a step's `bound_horizon + 2`, so it never exceeds the timeout.
        near_limit = max(timeout - self.bound_horizon - 1, 0)
        if near_limit > 1:
            near = Signal(init=1)
            with m.If(self.step):
                m.d.sync += near.eq(0)
            with m.Elif(~stopped & (count == near_limit - 1)):
                m.d.sync += near.eq(1)
            after_step = Signal()               # the count is 1
            m.d.sync += after_step.eq(self.step)
            m.d.sync += bound_divisor.eq(Mux(near, timeout,
                                             Mux(after_step, self.bound_horizon + 2,
                                                 bound_divisor + 1)))
        else:
            m.d.sync += bound_divisor.eq(timeout)
        with m.If(accepted & ~pending):
            m.d.sync += bound_stale.eq(0)
        with m.If(bound_result & ~bound_stale):
            m.d.sync += [bound.eq(divider.result.payload.quotient), bound_fresh.eq(1)]
        with m.If(self.step):
            m.d.sync += bound_fresh.eq(0)
            m.d.sync += bound_stale.eq(1)

        # Tangent bound, tight just after a late edge is due: with q = floor(scale / m) and a
        # slope s > q / m, q - j*s <= scale / (m + j) for every j (1/x lies above its tangent).
        # The slope rounds m down to a power of two, so it needs a shift, not a division.
        # `ramp` is q - j*s while count = m + j; it is only loaded while count < m, and reads 0
        # (no bound) when an estimate lands later than that.
        result_lands = edge_result & ~busy_stale
        quotient = divider.result.payload.quotient
        period_log2 = Signal(range(pw))
        for bit in range(pw):
            with m.If(busy_period[bit]):
                m.d.comb += period_log2.eq(bit)
        ramp = Signal(qw)
        # The slope is `slope_base + 1`; `slope_base` is shifted down one bit a cycle after a
        # result lands (no barrel shifter). Until it is done the slope is steeper than its final
        # value, which only lowers the tangent: it stays a lower bound.
        slope_base = Signal(qw)
        shifts = Signal(range(pw))
        decreased = Signal(qw + 1)
        m.d.comb += decreased.eq(ramp + ~slope_base)        # ramp - slope, non-negative if bit qw
        with m.If(~self.step & (count >= shown_period) & ~stopped):
            m.d.sync += ramp.eq(Mux(decreased[qw], decreased[:qw], 0))
        with m.If(result_lands):
            m.d.sync += ramp.eq(Mux(count < busy_period, quotient, 0))
            m.d.sync += [slope_base.eq(quotient), shifts.eq(period_log2)]
        with m.Elif(shifts != 0):
            m.d.sync += [slope_base.eq(slope_base >> 1), shifts.eq(shifts - 1)]
        with m.If(self.step):
            with m.If(stopped | (self.dir != last_dir)):
                m.d.sync += ramp.eq(0)
            with m.Else():
                m.d.sync += ramp.eq(Mux(result_lands, quotient, magnitude))

        # The output is a three-stage pipeline behind the state, one carry chain a stage: in
        # cycle t + 3 it shows the clamp of the state of cycle t, against bounds good for the
        # count of cycle t + 3 if no step comes meanwhile (the tangent four steps further on,
        # divided bounds computed further ahead). Stage 1 takes the tangent and the candidates,
        # stage 2 compares and selects, stage 3 applies the sign. A step seen by stage 2 or 3
        # makes that count 2 or 1, and the unclamped estimate is shown instead.
        s1_magnitude = Signal(qw)
        s1_negative = Signal()
        s1_ramp = Signal(qw)
        s1_zero = Signal()
        s1_active = Signal()
        s1_single = Signal()                    # the estimate's period is one cycle
        ahead = Signal(qw + 3)                  # ramp - 4 * slope, non-negative if bit qw + 2
        m.d.comb += ahead.eq(ramp + ~Cat(C(3, 2), slope_base))
        m.d.sync += [s1_magnitude.eq(magnitude), s1_negative.eq(negative),
                     s1_single.eq(shown_period <= 1)]
        with m.If(self.step):
            # The count of cycle t + 3 is at least 1 and at most 3: only m < 3 exceeds this.
            m.d.sync += [s1_ramp.eq(0), s1_zero.eq(0), s1_active.eq(1)]
        with m.Else():
            m.d.sync += [
                s1_ramp.eq(Mux(ahead[qw + 2], ahead[:qw], 0)),
                s1_zero.eq(count >= max(timeout - 3, 0)),
                s1_active.eq(count >= activation),
            ]
        s2_shown = Signal(qw)
        s2_unclamped = Signal(qw)
        s2_negative = Signal()
        clamped = Signal(qw)
        # The divided bound is taken by stage 1 as well: a result is good for longer than it is
        # used (one cycle more here), and after a step `fallback` is good for small counts.
        divided = Signal(qw)
        m.d.sync += divided.eq(Mux(self.step, self._scale // 3,
                                   Mux(bound_fresh, bound, fallback)))
        over_ramp = s1_magnitude > s1_ramp
        over_divided = s1_magnitude > divided
        ramp_larger = s1_ramp > divided
        with m.If(s1_zero):
            m.d.comb += clamped.eq(0)
        with m.Elif(s1_active & over_ramp & over_divided):
            m.d.comb += clamped.eq(Mux(ramp_larger, s1_ramp, divided))
        with m.Else():
            m.d.comb += clamped.eq(s1_magnitude)
        m.d.sync += [
            s2_shown.eq(Mux(self.step & ~s1_single, s1_magnitude, clamped)),
            s2_unclamped.eq(s1_magnitude),
            s2_negative.eq(s1_negative),
        ]
        shown = Mux(self.step, s2_unclamped, s2_shown)
        # `updated` and `period` follow the same three stages.
        updated_1, updated_2 = Signal(), Signal()
        period_1 = Signal.like(count, name="period_1", init=0)
        period_2 = Signal.like(count, name="period_2", init=0)
        m.d.sync += [
            self.velocity.eq(Mux(s2_negative, -shown, shown)),
            self.estimate.moving.eq(shown.any()),
            updated_1.eq(shown_changes), updated_2.eq(updated_1), self.updated.eq(updated_2),
            period_1.eq(edge_period), period_2.eq(period_1), self.period.eq(period_2),
        ]

        return m


class MMethodVelocity(_VelocityEstimator):
    """M-method (fixed-time) velocity estimator: counts per window.

    The signed count of steps in each window of ``window_s`` is the velocity, so its LSB is one
    count per window: at 1 ms, 1000 counts/s, the paper's 14.65 RPM at 4096 counts/rev.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    counts_per_rev : int
        Encoder counts per revolution. Default 4096. It sets only the Python-side scales.
    window_s : float
        Window length, in seconds. Default 1e-3.

    Members
    -------
    edges : In(EncoderEdges)
        Counts from :class:`QuadratureDecoder`: ``step`` strobes once per count, ``dir`` is
        valid with it (0 increasing, 1 decreasing). The properties ``step`` and ``dir`` are
        these two signals.
    estimate : Out(VelocityEstimate), with ``velocity : Out(signed(...))``
        Net counts in the last window, a signed integer (scale :attr:`velocity_lsb`).
    period : Out(unsigned(...))
        The window, in clock cycles (a constant).
    updated : Out(1)
        Strobe in the first cycle that shows a window's count.

    Latency
    -------
    A window's count shows one cycle after the window's last cycle; ``updated`` strobes every
    :attr:`window_cycles` cycles.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range.
    """
    def __init__(self, *, clk_hz, counts_per_rev=DEFAULT_CONFIG.counts_per_rev, window_s=1e-3):
        self._clk_hz = check_clock_hz(clk_hz)
        self._counts_per_rev = check_int("Counts per revolution", counts_per_rev, minimum=1)
        self._window_cycles = _cycles("Window", window_s, self._clk_hz, width=32)
        count_shape = signed(self._window_cycles.bit_length() + 1)
        super().__init__({
            "edges": In(EncoderEdges()),
            "estimate": Out(VelocityEstimate(count_shape.width)),
            "period": Out(unsigned(self._window_cycles.bit_length()), init=self._window_cycles),
            "updated": Out(1),
        })

    @property
    def window_cycles(self):
        """Window length, in clock cycles."""
        return self._window_cycles

    @property
    def velocity_lsb(self):
        """Velocity per LSB, in counts per second."""
        return self._clk_hz / self._window_cycles

    def elaborate(self, platform):
        m = Module()

        window = self._window_cycles
        elapsed = Signal(range(window))
        counted = Signal.like(self.velocity)
        step_delta = Mux(self.step, Mux(self.dir, -1, 1), 0)
        closing_count = counted + step_delta     # the window's count, with this cycle's step

        m.d.sync += self.updated.eq(0)
        with m.If(elapsed == window - 1):
            m.d.sync += [
                elapsed.eq(0),
                counted.eq(0),
                self.velocity.eq(closing_count),
                self.estimate.moving.eq(closing_count != 0),
                self.updated.eq(1),
            ]
        with m.Else():
            m.d.sync += [
                elapsed.eq(elapsed + 1),
                counted.eq(closing_count),
            ]
        m.d.comb += self.period.eq(window)

        return m


class MTMethodVelocity(_EdgeTimedEstimator):
    """M/T-method velocity estimator (Ohmae 1982): counts over the time between two edges.

    A window opens at an edge. The first edge at least ``window_s`` later closes it and opens the
    next one. With ``m1`` the net signed count and ``m2`` the clock cycles between the two edges,
    ``velocity = m1 * clk_hz * 2**frac_bits / m2`` (truncated toward zero), in the same format as
    :class:`TMethodVelocity`. The count is exact and the time is measured edge to edge, so the
    relative error is about ``1/m2`` at any speed: at least ``window_s * clk_hz`` cycles.

    If no edge arrives for ``timeout_s``, the velocity becomes exactly 0 and the next edge opens a
    fresh window. Between updates the last estimate is held.

    Parameters
    ----------
    clk_hz : int
        Clock frequency, in hertz.
    counts_per_rev : int
        Encoder counts per revolution. Default 4096. It sets only the Python-side scales.
    window_s : float
        Minimum window length, in seconds. Default 1e-3.
    timer_width : int
        Width of the cycle timers, in bits. Default 24.
    timeout_s : float
        Standstill timeout, in seconds. Default 0.1.
    frac_bits : int
        Fractional bits of ``velocity``, in counts per second. Default 16.

    Members
    -------
    edges : In(EncoderEdges)
        Counts from :class:`QuadratureDecoder`: ``step`` strobes once per count, ``dir`` is
        valid with it (0 increasing, 1 decreasing). The properties ``step`` and ``dir`` are
        these two signals.
    estimate : Out(VelocityEstimate), with ``velocity : Out(signed(velocity_width))``
        Velocity, in counts per second with ``frac_bits`` fractional bits (scale
        :attr:`velocity_lsb`). Positive when the position increases.
    period : Out(unsigned(timer_width))
        Clock cycles ``m2`` of the last closed window.
    updated : Out(1)
        Strobe in the first cycle that shows a window's estimate.

    Latency
    -------
    ``updated`` strobes :attr:`latency` cycles after the edge that closes a window.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range, the window or timeout does not fit the timer, or the
        window is shorter than one division.
    """
    def __init__(self, *, clk_hz, counts_per_rev=DEFAULT_CONFIG.counts_per_rev, window_s=1e-3,
                 timer_width=24, timeout_s=0.1, frac_bits=16):
        self._clk_hz = check_clock_hz(clk_hz)
        self._counts_per_rev = check_int("Counts per revolution", counts_per_rev, minimum=1)
        self._timer_width = check_int("Timer width", timer_width, minimum=2, maximum=48)
        self._frac_bits = check_int("Fractional bits", frac_bits, minimum=0, maximum=32)
        self._window_cycles = _cycles("Window", window_s, self._clk_hz, width=timer_width)
        self._timeout_cycles = _cycles("Standstill timeout", timeout_s, self._clk_hz,
                                       width=timer_width)
        if self._window_cycles + self._timeout_cycles >= 1 << timer_width:
            raise ValueError(
                f"Window plus standstill timeout is {self._window_cycles + self._timeout_cycles} "
                f"cycles, which does not fit a {timer_width}-bit timer")
        self._scale = _velocity_scale(self._clk_hz, frac_bits)
        self._quotient_width = self._scale.bit_length()
        if self._window_cycles <= self.latency:
            raise ValueError(
                f"Window of {self._window_cycles} cycles must be longer than one division "
                f"({self.latency} cycles)")
        super().__init__(self._signature_members({
            "edges": In(EncoderEdges()),
            "estimate": Out(VelocityEstimate(self._quotient_width + 1)),
            "period": Out(unsigned(timer_width)),
            "updated": Out(1),
        }))

    def _signature_members(self, members):
        # The members of one estimator are the block's own.
        return members

    @property
    def window_cycles(self):
        """Minimum window length, in clock cycles."""
        return self._window_cycles

    @property
    def edge_stages(self):
        """Cycles that the edges are registered before the window counts them: 0."""
        return 0

    @property
    def dividend_stages(self):
        """Cycles that a closed window is staged while its dividend is formed: 2."""
        return 2

    @property
    def latency(self):
        """Cycles from the edge that closes a window to its ``updated`` strobe."""
        return self._quotient_width + 3 + self.edge_stages + self.dividend_stages

    def elaborate(self, platform):
        m = Module()
        _elaborate_mt(m, self, [self])
        return m


class SharedMTMethodVelocity(MTMethodVelocity):
    """The M/T-method estimators of several axes, with one multiplier and one divider in turn.

    Each axis is an :class:`MTMethodVelocity` with the same parameters: the same members, at
    ``axis[k]``, and the same estimates from the same edges (its model is
    :class:`~pocore.models.MTMethodModel`). Each axis keeps its window, count and timeout, and
    stages a closed window until the shared arithmetic, which forms the dividend and divides, is
    free. It takes one window at a time, for :attr:`turn_cycles` cycles; when free, it goes to
    the first waiting axis after the one served last (round robin).

    Latency
    -------
    An axis whose window closes while the arithmetic is free shows its estimate
    :attr:`~MTMethodVelocity.latency` cycles after the closing edge: with several axes two
    cycles more than an :class:`MTMethodVelocity`, for each axis's edges are registered before
    its window counts them (:attr:`edge_stages`), and the served window's values are picked into
    registers before the multipliers (:attr:`dividend_stages`). One that waits shows it at most
    :attr:`worst_latency` cycles after it. The windows of one axis are at least ``window_s``
    apart, which must exceed that.

    Parameters
    ----------
    axes : int
        Number of axes, at least 1.
    clk_hz, counts_per_rev, window_s, timer_width, timeout_s, frac_bits
        As :class:`MTMethodVelocity`'s, for every axis.

    Members
    -------
    axis : Out(MTMethodVelocity's signature).array(axes)
        The axes: ``axis[k]`` has the members of an :class:`MTMethodVelocity`, in the same
        formats and units (``axis[k].edges``, ``axis[k].estimate``, ``axis[k].period``,
        ``axis[k].updated``).

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range, as for :class:`MTMethodVelocity`, or the windows are not
        longer than :attr:`worst_latency`.
    """
    def __init__(self, *, axes, clk_hz, counts_per_rev=DEFAULT_CONFIG.counts_per_rev,
                 window_s=1e-3, timer_width=24, timeout_s=0.1, frac_bits=16):
        self._axes = check_int("Axes", axes, minimum=1)
        super().__init__(clk_hz=clk_hz, counts_per_rev=counts_per_rev, window_s=window_s,
                         timer_width=timer_width, timeout_s=timeout_s, frac_bits=frac_bits)
        if self._window_cycles <= self.worst_latency:
            raise ValueError(
                f"Window of {self._window_cycles} cycles must be longer than the worst latency "
                f"of {axes} axes ({self.worst_latency} cycles)")

    def _signature_members(self, members):
        return {"axis": Out(wiring.Signature(members)).array(self._axes)}

    @property
    def axes(self):
        """Number of axes."""
        return self._axes

    @property
    def edge_stages(self):
        """Cycles that each axis's edges are registered before its window counts them: 0 for
        one axis, 1 for several, whose edges come from decoders spread over the die."""
        return 0 if self._axes == 1 else 1

    @property
    def dividend_stages(self):
        """Cycles that a closed window is staged while its dividend is formed: 2 for one axis,
        3 for several, whose window's values are picked from its axis first."""
        return 2 if self._axes == 1 else 3

    @property
    def turn_cycles(self):
        """Cycles that the shared arithmetic spends on one window, from its pick to its
        ``updated`` strobe: the :attr:`~MTMethodVelocity.latency` less :attr:`edge_stages`."""
        return self.latency - self.edge_stages

    @property
    def worst_latency(self):
        """Most cycles from the edge that closes a window to its ``updated`` strobe: the
        :attr:`~MTMethodVelocity.latency`, after every other axis's turn
        (:attr:`turn_cycles`)."""
        return self.latency + (self._axes - 1) * self.turn_cycles

    def elaborate(self, platform):
        m = Module()
        _elaborate_mt(m, self, list(self.axis))
        return m


def _elaborate_mt(m, block, estimators):
    """Add to ``m`` the M/T method of ``block``'s parameters for ``estimators``, interfaces with
    :class:`MTMethodVelocity`'s members: each keeps its window, and one multiplier and one divider
    form their estimates in turn."""
    count = len(estimators)
    qw, tw = block._quotient_width, block._timer_width
    window, timeout = block._window_cycles, block._timeout_cycles
    span_max = window + timeout
    m1_width = span_max.bit_length()
    m.submodules.divider = divider = SequentialDivider(m1_width + qw, tw, qw)

    def named(name, k):
        return indexed_name(name, k, count)

    # A closed window is staged for two cycles while its dividend, net * scale, is formed:
    # two registered partial products, then their registered sum, so that neither the
    # multipliers nor the sum are on the divider's path (three cycles with several axes, whose
    # values are picked first: `dividend_stages`). Windows close at least `window`
    # cycles apart, so the staged values hold meanwhile.
    staged = Signal()
    multiplied = Signal()
    low_bits = min(17, qw)
    scale_low, scale_high = block._scale & ((1 << low_bits) - 1), block._scale >> low_bits
    product_low = Signal(m1_width + low_bits)
    product_high = Signal(m1_width + qw - low_bits)
    staged_net = [Signal(m1_width, name=named("staged_net", k)) for k in range(count)]
    staged_negative = [Signal(name=named("staged_negative", k)) for k in range(count)]
    staged_period = [Signal(tw, name=named("staged_period", k)) for k in range(count)]
    request_dividend = Signal(m1_width + qw)
    request_negative = Signal()
    request_period = Signal(tw)
    request = Signal()
    busy_negative = Signal()
    busy_stale = Signal()
    turn = Signal(range(count))          # the axis whose window is staged or requested
    busy_turn = Signal(range(count))     # ... and whose division is under way

    m.d.comb += [
        divider.request.valid.eq(request),
        divider.request.payload.dividend.eq(request_dividend),
        divider.request.payload.divisor.eq(request_period),
        divider.result.ready.eq(1),
    ]
    accepted = divider.request.valid & divider.request.ready
    with m.If(accepted):
        m.d.sync += [request.eq(0), busy_negative.eq(request_negative), busy_stale.eq(0),
                     busy_turn.eq(turn)]
    dividing_turn = Mux(accepted, turn, busy_turn)      # whose division runs from the next cycle
    if count == 1:
        operand_net, operand_negative, operand_period = (
            staged_net[0], staged_negative[0], staged_period[0])
        multiplying = staged
        in_flight = staged | multiplied | request
    else:
        # Several axes pick the served window's values into registers of their own first, a
        # cycle more: the select from the axis's `turn` into the multipliers was the 8-axis
        # ULX3S build's critical path (68.2 MHz, 7.9 ns of its 14.7 in routing).
        picked = Signal()
        operand_net = Signal(m1_width, name="picked_net")
        operand_negative = Signal(name="picked_negative")
        operand_period = Signal(tw, name="picked_period")
        m.d.sync += picked.eq(staged)
        with m.If(staged):
            m.d.sync += [operand_net.eq(select(staged_net, turn)),
                         operand_negative.eq(select(staged_negative, turn)),
                         operand_period.eq(select(staged_period, turn))]
        multiplying = picked
        in_flight = staged | picked | multiplied | request
    m.d.sync += [staged.eq(0), multiplied.eq(multiplying),
                 product_low.eq(operand_net * scale_low),
                 product_high.eq(operand_net * scale_high)]
    with m.If(multiplied):
        m.d.sync += [
            request.eq(1),
            request_dividend.eq((product_high << low_bits) + product_low),
            request_negative.eq(operand_negative),
            request_period.eq(operand_period),
        ]

    for estimator in estimators:
        m.d.sync += estimator.updated.eq(0)
    with m.If(divider.result.valid & ~busy_stale):
        quotient = divider.result.payload.quotient
        for k, estimator in enumerate(estimators):
            with m.If(busy_turn == k):
                m.d.sync += [
                    estimator.estimate.velocity.eq(Mux(busy_negative, -quotient, quotient)),
                    estimator.estimate.moving.eq(quotient.any()),
                    estimator.updated.eq(1),
                ]

    # One estimator stages its window as it closes. Several wait, each with its window staged,
    # until the arithmetic is free: nothing staged, multiplied or requested, and the divider
    # idle.
    closes = Signal(count)
    timing_out = Signal(count)
    if count > 1:
        free = ~in_flight & divider.request.ready
        start, chosen = round_robin(m, closes, free, cancel=timing_out)
        with m.If(start):
            m.d.sync += [staged.eq(1), turn.eq(chosen)]

    for k, estimator in enumerate(estimators):
        step, direction = estimator.edges.step, estimator.edges.dir
        if block.edge_stages:
            # The decoder's `step` drives its own axis's T-method and PO/PC too; from it to the
            # T-method, drawn across the die towards the shared arithmetic, was the 8-axis ULX3S
            # build's critical path (71.1 MHz, 11.9 ns of its 14.1 in routing).
            step_in = Signal(name=named("edge_step", k))
            dir_in = Signal(name=named("edge_dir", k))
            m.d.sync += [step_in.eq(step), dir_in.eq(direction)]
            step, direction = step_in, dir_in
        open_ = Signal(name=named("open", k))                    # a window is open
        span = Signal(range(span_max + 1), name=named("span", k))  # cycles since it opened
        since_edge = Signal(range(timeout + 1), init=timeout, name=named("since_edge", k))
        net = Signal(signed(m1_width + 1), name=named("net", k))  # net counts since it opened
        # `full` is `span >= window` in every cycle, registered beside each write of `span`: the
        # comparison, through the arbiter of 8 axes into its pointer, was the critical path of
        # one placement of the 8-axis ULX3S build (82.8 MHz, 3.9 ns of logic and 8.2 of routing).
        full = Signal(name=named("full", k))

        # `expired` is `since_edge == timeout` in every cycle, registered from the next count:
        # the comparison, from each axis into the shared arithmetic's cancellation, was the
        # 8-axis ULX3S build's critical path (72.9 MHz, 10.9 ns of its 13.7 in routing).
        expired = Signal(init=1, name=named("expired", k))
        with m.If(step):
            m.d.sync += [since_edge.eq(1), expired.eq(timeout == 1)]
        with m.Elif(~expired):
            m.d.sync += [since_edge.eq(since_edge + 1), expired.eq(since_edge == timeout - 1)]
        with m.If(open_ & (span != span_max)):
            m.d.sync += [span.eq(span + 1), full.eq(span >= window - 1)]

        closing_net = Signal.like(net, name=named("closing_net", k))
        m.d.comb += closing_net.eq(net + Mux(direction, -1, 1))
        with m.If(step):
            with m.If(open_ & full):
                m.d.comb += closes[k].eq(1)
                m.d.sync += [
                    staged_net[k].eq(absolute(closing_net)),
                    staged_negative[k].eq(closing_net < 0),
                    staged_period[k].eq(span),
                    estimator.period.eq(span),
                ]
                if count == 1:
                    m.d.sync += staged.eq(1)
                m.d.sync += [net.eq(0), span.eq(1), full.eq(window <= 1)]
            with m.Elif(open_):
                m.d.sync += net.eq(closing_net)
            with m.Else():
                m.d.sync += [open_.eq(1), net.eq(0), span.eq(1), full.eq(window <= 1)]
        with m.Elif(expired):
            # The timeout drops this axis's window wherever it is: waiting, staged, requested,
            # or in the divider.
            m.d.comb += timing_out[k].eq(1)
            m.d.sync += [open_.eq(0), estimator.estimate.velocity.eq(0),
                         estimator.estimate.moving.eq(0)]
            with m.If((turn == k) & in_flight):
                m.d.sync += [staged.eq(0), multiplied.eq(0), request.eq(0)]
                if count > 1:
                    m.d.sync += picked.eq(0)
            with m.If(dividing_turn == k):
                m.d.sync += busy_stale.eq(1)
