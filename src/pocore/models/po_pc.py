"""Models of :class:`pocore.po_pc.PassivityController`: bit-exact, and in floating point."""

import math

from .._validate import check_int, check_real
from ..po_pc import FILTER_SHIFT, EnergySource, charged_source
from .base import Model, clamp, saturate

__all__ = ["PassivityModel", "FloatPassivityModel", "LowPassModel"]


class LowPassModel:
    """The low-pass of :attr:`~pocore.po_pc.EnergySource.FILTERED`, bit for bit
    (:data:`~pocore.po_pc.FILTER_SHIFT`): :meth:`sample` takes each current sample, in current
    LSBs, and :attr:`output` is what the block charges."""
    def __init__(self):
        self.accumulator = 0

    def sample(self, current):
        """Take one sample, in current LSBs."""
        self.accumulator += current - (self.accumulator >> FILTER_SHIFT)

    @property
    def output(self):
        """The filtered current, in current LSBs, saturated to 16 bits."""
        value = (self.accumulator + (1 << (FILTER_SHIFT - 1))) >> FILTER_SHIFT
        return saturate(value, 16)


class PassivityModel(Model):
    """Bit-exact model of a :class:`~pocore.po_pc.PassivityController`, one step an edge.

    :meth:`step` charges one edge from the values the block captures, in the order the block
    processes them. Between edges, :meth:`tick` follows the block's cycle-by-cycle decay,
    :meth:`decayed` gives the magnitude that its ``pc`` shows in the next cycle, :meth:`pc` its
    PC from a magnitude, and :meth:`iref` the value its ``iref`` shows two cycles later.

    Settings
    --------
    source : EnergySource
        The block's ``source`` (default ``MEAN``).
    enable : bool
        The block's ``enable`` (default ``True``).
    pc_cap : int
        The block's ``pc_cap``, in current LSBs (default the largest, 32767).
    deadband : int
        The block's ``deadband``, in current LSBs (default 0).
    """
    STEP = "edge"
    SETTINGS = {"source": EnergySource.MEAN, "enable": True, "pc_cap": (1 << 15) - 1,
                "deadband": 0}

    def __init__(self, block):
        self.po_width = block.po_width
        self.timer_width = block.timer_width
        self.mean_source = block.mean_source
        self.filtered_source = block.filtered_source
        self.po = self.w = self.dissipated = 0
        self.pc_magnitude = 0
        self.cap_hit = False
        self.last_dir = None
        self.elapsed = 0
        self.period = 0
        self.shift = 0
        self.threshold = 0

    def po_reset(self):
        """Apply ``po_reset``: clear the energies and the PC, keep the edge timing."""
        self.po = self.w = self.dissipated = self.pc_magnitude = 0
        self.cap_hit = False

    def step(self, *, dir, current, iref, f2, sum, count, filtered=0):
        """Charge one edge; return ``(po, w, pc_magnitude, dissipated)``.

        ``dir`` is the edge's direction, ``current``, ``iref`` and ``f2`` the values the block
        captures with it, ``sum`` and ``count`` its interval's current sum and ``filtered`` the
        low-pass's output then (:class:`LowPassModel`), all in current LSBs.
        """
        source, enable, pc_cap, deadband = self.source, self.enable, self.pc_cap, self.deadband
        # A source the block lacks (its ``mean_source`` and ``filtered_source``) charges a
        # stand-in.
        source = charged_source(source, mean_source=self.mean_source,
                                filtered_source=self.filtered_source)
        if source == EnergySource.REFERENCE:
            i = iref
        elif source == EnergySource.FILTERED:
            i = filtered
        elif source == EnergySource.MEAN and count:
            i = (abs(sum) + count // 2) // count * (-1 if sum < 0 else 1)
        else:
            i = current
        counted = 0 if abs(i) <= deadband else i
        sign = 1 if dir == 0 else -1
        continues = self.last_dir is not None and dir == self.last_dir
        displacement = sign if continues else 0
        self.po = saturate(self.po - counted * displacement, self.po_width)
        self.dissipated = saturate(self.dissipated - (iref - f2) * displacement,
                                   self.po_width)
        self.w = saturate(self.po - counted * sign, self.po_width)
        self.last_dir = dir
        wanted = enable and self.w < 0
        self.pc_magnitude = clamp(-self.w, 0, pc_cap) if wanted else 0
        self.cap_hit = wanted and -self.w > pc_cap
        return self.po, self.w, self.pc_magnitude, self.dissipated

    def tick(self, step):
        """Advance the decay by one cycle; ``step`` is the block's ``step`` input then."""
        top = (1 << self.timer_width) - 1
        if step:
            # The threshold is the next halving's time less one: the block's PC shows the
            # state a cycle late, and halves when the time reaches the threshold.
            self.shift, self.threshold = 0, max(self.elapsed - 1, 0)
            self.period = self.elapsed
            self.elapsed = 1
            return
        if self.elapsed >= self.threshold and self.shift != 16:
            self.shift += 1
            if not self.threshold >> self.timer_width:
                self.threshold = 2 * self.threshold + 1
        self.elapsed = min(self.elapsed + 1, top)

    def decayed(self):
        """Return the decayed PC magnitude of the present state: the block's ``pc`` shows it in
        the next cycle."""
        return self.pc_magnitude >> self.shift

    def pc(self, velocity, previous=None, decayed=None):
        """Return the PC current for a velocity estimate, the estimate of the cycle before
        (``previous``; the same, if ``None``) and a decayed magnitude (``decayed``; that of the
        present state, if ``None``)."""
        previous = velocity if previous is None else previous
        if previous == 0 or (previous < 0) != (velocity < 0):
            return 0
        magnitude = self.decayed() if decayed is None else decayed
        return -magnitude if previous > 0 else magnitude

    @staticmethod
    def iref(f2, pc, current_limit, damping=0):
        """Return ``iref`` for ``f2``, ``pc`` and the injected ``damping``."""
        return clamp(f2 + pc + damping, -current_limit, current_limit)


class FloatPassivityModel(Model):
    """The datapath's algorithm in floating point and SI units, edge by edge.

    Energies are in joules, currents in amperes. It charges ``-Kt * i * Δθ * d`` per edge and
    sets the PC magnitude to ``min(-W / (Kt * Δθ), pc_cap)`` amperes when the predicted energy
    ``W`` is negative, exactly as :class:`PassivityController` does in integer units.

    Parameters
    ----------
    kt : float
        Torque constant, in N·m/A.
    counts_per_rev : int
        Encoder counts per revolution.
    pc_cap : float
        Largest PC magnitude, in amperes.
    """
    STEP = "edge"

    def __init__(self, *, kt, counts_per_rev, pc_cap=math.inf):
        self.kt = check_real("Torque constant", kt, positive=True)
        self.step_rad = 2 * math.pi / check_int("Counts per revolution", counts_per_rev,
                                                minimum=1)
        self.pc_cap = float(pc_cap)
        self.po = self.w = 0.0
        self.pc_magnitude = 0.0
        self.last_dir = None

    def step(self, dir, current, *, enable=True):
        """Charge one edge with a current in amperes; return ``(po, w, pc_magnitude)``."""
        sign = 1 if dir == 0 else -1
        continues = self.last_dir is not None and dir == self.last_dir
        per_count = self.kt * current * self.step_rad
        if continues:
            self.po -= per_count * sign
        self.w = self.po - per_count * sign
        self.last_dir = dir
        wanted = enable and self.w < 0
        self.pc_magnitude = min(-self.w / (self.kt * self.step_rad), self.pc_cap) if wanted \
            else 0.0
        return self.po, self.w, self.pc_magnitude
