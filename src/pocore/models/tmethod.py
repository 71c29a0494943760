"""Cycle-exact models of the quadrature decoder and the velocity estimators of
:mod:`pocore.tmethod`.

Each mirrors its block cycle by cycle and bit for bit: :meth:`step` takes the inputs of one clock
cycle and returns the outputs that the block shows in that same cycle.
"""

from .base import Model
from .divider import divide

__all__ = ["QuadratureDecoderModel", "TMethodModel", "MMethodModel", "MTMethodModel"]


def _gray_index(a, b):
    # x4 decoding visits (a, b) = 00, 10, 11, 01 as the position increases (A leads B).
    return ((b & 1) << 1) | ((a ^ b) & 1)

class _DividerTiming:
    """Cycle timing of a :class:`SequentialDivider` whose result is always accepted."""
    def __init__(self, quotient_width):
        self.quotient_width = quotient_width
        self.latency = quotient_width + 1
        self._due = None
        self._result = None
        self._tag = None

    def ready(self, now):
        return self._due is None

    @property
    def tag(self):
        """The tag of the division in hand."""
        return self._tag

    def abort(self):
        """Drop the division in hand (the block's ``abort``)."""
        self._due = None

    def result(self, now):
        """Return ``(quotient, tag)`` if the result is valid in cycle ``now``, else ``None``."""
        if self._due == now:
            return self._result, self._tag
        return None

    def advance(self, now, request=None, tag=None):
        """Finish cycle ``now``, accepting ``(dividend, divisor)`` if given and ready."""
        if self._due == now:
            self._due = None
        elif request is not None and self._due is None:
            self._result = divide(*request, self.quotient_width)[0]
            self._tag = tag
            self._due = now + self.latency


class QuadratureDecoderModel(Model):
    """Cycle-exact model of a :class:`QuadratureDecoder` block, with its line diagnostics and
    index if the block has them."""
    STEP = "cycle"

    def __init__(self, block):
        self.position_width = block.position_width
        self.filter_cycles = block.filter_cycles
        self.differential = block.differential
        self.line_filter_cycles = block.line_filter_cycles
        self.index = block.index
        channels = 3 if self.index else 2
        self._warmup = 4
        self._sync = [(0,) * channels, (0,) * channels]
        self._level = [0] * channels
        self._seen = [0] * channels
        self._prev = (0, 0)
        self._prev_z = 0
        self._complement_sync = [(0,) * channels, (0,) * channels]
        self._equal_for = [0] * channels
        self.position = 0
        self.index_position = self.index_seen = 0
        self._step = self._dir = self._error = 0

    def step(self, a, b, *lines):
        """Return the outputs of this cycle and advance.

        ``lines`` are the block's further inputs, in this order: ``z`` (with ``index``), then
        ``a_n``, ``b_n`` and ``z_n`` (with ``differential``; ``z_n`` with ``index`` only). The
        outputs are ``(position, step, dir, error)``, then ``line_fault`` (with
        ``differential``), then ``index_position`` and ``index_seen`` (with ``index``).
        """
        index, differential = self.index, self.differential
        wanted = int(index) + (2 + int(index)) * differential
        if len(lines) != wanted:
            raise TypeError(f"This decoder takes {2 + wanted} inputs a cycle, not "
                            f"{2 + len(lines)}")
        inputs = (a, b) + lines[:int(index)]
        complements = lines[int(index):]
        out = (self.position, self._step, self._dir, self._error)
        if differential:
            out += (int(any(n == self.line_filter_cycles for n in self._equal_for)),)
        if index:
            out += (self.index_position, self.index_seen)
        synced = self._sync[1]
        level = tuple(self._level)
        if index:
            if level[2] and not self._prev_z and self._warmup == 0:
                self.index_position, self.index_seen = self.position, 1
            self._prev_z = level[2]
        if differential:
            for ch, complement in enumerate(self._complement_sync[1]):
                if synced[ch] != complement or self._warmup != 0:
                    self._equal_for[ch] = 0
                elif self._equal_for[ch] != self.line_filter_cycles:
                    self._equal_for[ch] += 1
            self._complement_sync = [complements, self._complement_sync[0]]
        level = level[:2]
        delta = 0
        if self._warmup == 0:
            delta = (_gray_index(*level) - _gray_index(*self._prev)) & 3

        self._step = self._error = 0
        limit = 1 << (self.position_width - 1)
        if delta == 1:
            self._step, self._dir = 1, 0
            self.position = min(self.position + 1, limit - 1)
        elif delta == 3:
            self._step, self._dir = 1, 1
            self.position = max(self.position - 1, -limit)
        elif delta == 2:
            self._error = 1

        self._prev = level
        for ch, now in enumerate(self._level):
            if self.filter_cycles == 1 or synced[ch] == now or self._warmup != 0:
                self._level[ch] = synced[ch]
                self._seen[ch] = 0
            elif self._seen[ch] == self.filter_cycles - 1:
                self._level[ch] = synced[ch]
                self._seen[ch] = 0
            else:
                self._seen[ch] += 1
        self._sync = [inputs, self._sync[0]]
        if self._warmup:
            self._warmup -= 1
        return out


class TMethodModel(Model):
    """Cycle-exact model of a :class:`TMethodVelocity` block."""
    STEP = "cycle"

    def __init__(self, block):
        self.scale = block.scale
        self.timeout = block.timeout_cycles
        self.horizon = block.bound_horizon
        self.velocity_lsb = block.velocity_lsb
        self.turnaround = block.turnaround
        width = block.scale.bit_length()
        self._divider = _DividerTiming(width)   # shared: tag ("edge", (period, dir)) or "bound"
        self._now = 0
        self.count = self.timeout
        self.magnitude = self.negative = self.shown_period = self.last_dir = 0
        self.pending = None                 # (period, dir) waiting for the edge divider
        self.busy_stale = False
        self.bound = None                   # fresh standstill bound, or None
        self.bound_stale = False
        self.period = 0
        # The output pipeline: three stages behind the state.
        self.changes = 0
        self.stage1 = (0, 0, 0, False, False, True, 0)
        self.stage2 = (0, 0, 0)
        self.shown = 0
        self.updated_out = [0, 0, 0]
        self.period_out = [0, 0, 0]
        self.bound_divisor = 0
        self.ramp = self.slope_base = self.shifts = 0

    def _stage1(self, step):
        """Return the block's first output stage, from this cycle's state."""
        single = self.shown_period <= 1
        if step:
            return self.magnitude, self.negative, 0, False, True, single, self.scale // 3
        ramp_ahead = max(self.ramp - 4 * (self.slope_base + 1), 0)
        divided = self.bound if self.bound is not None else self.scale // self.horizon
        return (self.magnitude, self.negative, ramp_ahead,
                self.count >= max(self.timeout - 3, 0),
                self.count >= max(self.shown_period - 2, 0), single, divided)

    def _stage2(self, stage1, step):
        magnitude, negative, ramp_ahead, zero, active, single, divided = stage1
        if zero:
            clamped = 0
        elif active and magnitude > ramp_ahead and magnitude > divided:
            clamped = max(ramp_ahead, divided)
        else:
            clamped = magnitude
        return (magnitude if step and not single else clamped), magnitude, negative

    @staticmethod
    def _stage3(stage2, step):
        shown, unclamped, negative = stage2
        shown = unclamped if step else shown
        return -shown if negative else shown

    def step(self, step, dir):
        """Return ``(velocity, period, updated)`` for this cycle and advance."""
        now, count = self._now, self.count
        busy_stale, bound_stale = self.busy_stale, self.bound_stale
        shown_period = self.shown_period
        out = (self.shown, self.period_out[-1], self.updated_out[-1])
        self.shown = self._stage3(self.stage2, step)
        self.stage2 = self._stage2(self.stage1, step)
        self.stage1 = self._stage1(step)
        self.updated_out = [self.changes] + self.updated_out[:-1]
        self.period_out = [self.period] + self.period_out[:-1]
        bound_divisor, self.bound_divisor = self.bound_divisor, min(count + self.horizon + 1,
                                                                    self.timeout)

        result = self._divider.result(now)
        busy = not self._divider.ready(now) and result is None
        if self._divider.ready(now):
            if self.pending is not None:
                self._divider.advance(now, (self.scale, self.pending[0]),
                                      tag=("edge", self.pending))
                self.pending = None
                self.busy_stale = False
            elif not step and count != self.timeout:
                self._divider.advance(now, (self.scale, bound_divisor), tag=("bound", None))
                self.bound_stale = False
            else:
                self._divider.advance(now)
        else:
            self._divider.advance(now)
            if busy and step and self._divider.tag[0] == "bound":
                self._divider.abort()
        self.changes = 0
        lands = result is not None and result[1][0] == "edge" and not busy_stale
        if not step and count >= shown_period and count != self.timeout:
            self.ramp = max(self.ramp - self.slope_base - 1, 0)
        if lands:
            quotient, (_, (period, direction)) = result
            self.magnitude, self.negative, self.shown_period = quotient, direction, period
            self.changes = 1
            self.ramp = quotient if count < period else 0
            self.slope_base, self.shifts = quotient, period.bit_length() - 1
        elif self.shifts:
            self.slope_base, self.shifts = self.slope_base >> 1, self.shifts - 1
        if result is not None and result[1][0] == "bound" and not bound_stale:
            self.bound = result[0]

        if step:
            reverse = dir != self.last_dir
            self.last_dir = dir
            self.period = count
            if count == self.timeout or reverse:
                self.magnitude = 0
                self.changes = 1
                self.pending = None
                self.busy_stale = True
                self.ramp = 0
                if self.turnaround and count != self.timeout:
                    self.pending = (min(2 * count, self.timeout), dir)
            else:
                self.pending = (count, dir)
                self.ramp = self.magnitude      # the new estimate, if one landed this cycle
            self.bound = None
            self.bound_stale = True
            self.count = 1
        elif count != self.timeout:
            self.count = count + 1
        self._now += 1
        return out


class MMethodModel(Model):
    """Cycle-exact model of an :class:`MMethodVelocity` block."""
    STEP = "cycle"

    def __init__(self, block):
        self.window = block.window_cycles
        self.velocity_lsb = block.velocity_lsb
        self._elapsed = self._counted = 0
        self.velocity = self.updated = 0

    def step(self, step, dir):
        """Return ``(velocity, period, updated)`` for this cycle and advance."""
        out = (self.velocity, self.window, self.updated)
        delta = (-1 if dir else 1) if step else 0
        self.updated = 0
        if self._elapsed == self.window - 1:
            self.velocity, self.updated = self._counted + delta, 1
            self._elapsed = self._counted = 0
        else:
            self._elapsed += 1
            self._counted += delta
        return out


class MTMethodModel(Model):
    """Cycle-exact model of an :class:`MTMethodVelocity` block."""
    STEP = "cycle"

    def __init__(self, block):
        self.scale = block.scale
        self.window = block.window_cycles
        self.timeout = block.timeout_cycles
        self.velocity_lsb = block.velocity_lsb
        self._span_max = self.window + self.timeout
        self._divider = _DividerTiming(block.scale.bit_length())
        self._now = 0
        self._open = False
        self._span = 0
        self._since_edge = self.timeout
        self._net = 0
        self._stages = block.dividend_stages
        self._edges = [(0, 0)] * block.edge_stages   # the edges registered on the way in
        self._staged = [None] * self._stages  # (net, period) whose dividend is being formed
        self._request = None               # (net, period) waiting for the divider
        self._busy_stale = False
        self.velocity = self.period = self.updated = 0

    def step(self, step, dir):
        """Return ``(velocity, period, updated)`` for this cycle and advance."""
        if self._edges:
            self._edges.append((step, dir))
            step, dir = self._edges.pop(0)
        now = self._now
        out = (self.velocity, self.period, self.updated)
        is_open, span, since_edge, net = self._open, self._span, self._since_edge, self._net
        busy_stale = self._busy_stale

        result = self._divider.result(now)
        if self._request is not None and self._divider.ready(now):
            request_net, request_period = self._request
            self._divider.advance(now, (abs(request_net) * self.scale, request_period),
                                  tag=request_net < 0)
            self._request = None
            self._busy_stale = False
        else:
            self._divider.advance(now)
        if self._staged[-1] is not None:
            self._request = self._staged[-1]
        self._staged = [None] + self._staged[:-1]
        self.updated = 0
        if result is not None and not busy_stale:
            quotient, negative = result
            self.velocity, self.updated = (-quotient if negative else quotient), 1

        self._since_edge = 1 if step else min(since_edge + 1, self.timeout)
        if is_open and span != self._span_max:
            self._span = span + 1
        if step:
            closing_net = net + (-1 if dir else 1)
            if is_open and span >= self.window:
                self._staged[0] = (closing_net, span)
                self.period = span
                self._net, self._span = 0, 1
            elif is_open:
                self._net = closing_net
            else:
                self._open, self._net, self._span = True, 0, 1
        elif since_edge == self.timeout:
            self._open = False
            self.velocity = 0
            self._staged, self._request = [None] * self._stages, None
            self._busy_stale = True
        self._now += 1
        return out
