"""The host's conventional software PO/PC, the baseline that the gateware PO/PC is measured
against."""

import math

from .._validate import check_int, check_real
from ..config import DEFAULT_CONFIG

__all__ = ["SoftwarePassivityController"]


class SoftwarePassivityController:
    """The conventional software PO/PC of Hannaford & Ryu (2002), the baseline to beat.

    It runs on the host at the rendering rate, with the velocity from the M-method (counts per
    period) and the energy from the commanded torque, in the series (impedance-causality)
    form::

        E(n) = E(n-1) - τ_ve(n-1) * v(n) * T + α(n-1) * v(n)² * T
        α(n) = -E(n) / (T * v(n)²)  if E(n) < 0 and v(n) != 0, else 0
        τ_pc(n) = -α(n) * v(n)

    The sign convention is :mod:`pocore.po_pc`'s: energy into the environment and controller is
    positive. Units are SI: torques in N·m, velocities in rad/s, energy in joules.

    Parameters
    ----------
    period_s : float
        Host period T, in seconds. Default 1e-3.
    counts_per_rev : int
        Encoder counts per revolution. Default 4096.
    """
    def __init__(self, *, period_s=1e-3, counts_per_rev=DEFAULT_CONFIG.counts_per_rev):
        self.period_s = check_real("Host period", period_s, positive=True)
        self.step_rad = 2 * math.pi / check_int("Counts per revolution", counts_per_rev,
                                                minimum=1)
        self.energy = 0.0
        self.alpha = 0.0
        self._last_count = None
        self._last_torque = 0.0

    def update(self, count, environment_torque):
        """Run one host period: the encoder count now and the environment's torque command.

        Returns the PC torque to add to the command, in N·m.
        """
        if self._last_count is None:
            self._last_count = count
        velocity = (count - self._last_count) * self.step_rad / self.period_s
        self._last_count = count
        t = self.period_s
        self.energy += -self._last_torque * velocity * t + self.alpha * velocity ** 2 * t
        if self.energy < 0 and velocity != 0:
            self.alpha = -self.energy / (t * velocity ** 2)
        else:
            self.alpha = 0.0
        self._last_torque = environment_torque
        return -self.alpha * velocity
