"""The contact experiment of Han & Ryu 2008 (Figs. 9–11): the scenario, the device and hand,
the wall, and the metrics.

A hand grasps the handle and follows an intended motion: approach a virtual wall rendered by the
host at 1 kHz, press into it, hold, then withdraw slowly. The device is the motor of
:mod:`pocore.plant.motor` with its handle, the hand a second mass coupled through a grasp spring
and damper. Each step of the plant integrates the winding exactly and the mechanics by
semi-implicit Euler.

Two closed loops run it: :func:`pocore.sim.fastloop.run_contact` in Python, and
:class:`pocore.sim.closedloop.HapticLoop` with the gateware in the loop.

The true port energy is ``∫ -Kt·i·ω dt``, from the simulation's state, in joules.
"""

import dataclasses
import math

import numpy as np

from ..config import DEFAULT_CONFIG, CoreConfig
from . import motor

__all__ = ["ContactScenario", "ContactPlant", "passivity_limit", "motor_params",
           "wall_torque", "contact_metrics", "record_sample", "scenario_record", "RECORDED"]

#: The traces of a contact run, recorded every ``record_every`` steps: time (s), the device's
#: angle (rad) and velocity (rad/s), the true port energy (J), the PO (J), the PC current (A),
#: the current reference (A) and the winding current (A).
RECORDED = ("t", "angle", "velocity", "true_energy", "po", "pc", "iref", "current")


@dataclasses.dataclass(frozen=True)
class ContactScenario:
    """Every parameter of a contact run. Angles are at the motor shaft, in radians.

    Members
    -------
    wall_angle : float
        Wall position, in rad.
    wall_over_limit : float
        Wall stiffness as a multiple of the passivity limit :func:`passivity_limit`.
    viscous_damping, coulomb_friction : float
        The device's friction (motor, bearings and lever), in N·m·s/rad and N·m. The viscous
        part sets the passivity limit.
    press_depth : float
        How far past the wall the intended motion goes, in rad.
    approach_s, press_s, hold_s, withdraw_s : float
        Durations of the phases of the intended motion, in seconds.
    hand_inertia : float
        Hand mass at the lever, as an inertia at the shaft, in kg·m².
    grasp_stiffness, grasp_damping : float
        Grasp coupling between hand and handle, in N·m/rad and N·m·s/rad.
    muscle_stiffness, muscle_damping : float
        How stiffly the hand follows its intended motion, in N·m/rad and N·m·s/rad.
    host_period_s : float
        Rendering period of the host, in seconds.
    current_limit_a : float
        Largest current command, in amperes.
    pc_cap_a : float
        The gateware PC's force cap, in amperes.
    source : str
        The gateware observer's energy source: ``"edge"``, ``"mean"`` or ``"reference"``.
    core : CoreConfig
        The core and the parts around it (:mod:`pocore.config`): the gateware's clock, which sets
        the PC's decay timing, the current sensor and ADC, the encoder, and the motor's torque
        constant and supply, which the simulated device takes too.
    hall_noise_v : float
        RMS Hall sensor noise, in volts.
    seed : int
        Noise seed.
    """
    wall_angle: float = 0.2
    wall_over_limit: float = 5.0
    press_depth: float = 0.08
    approach_s: float = 0.2
    press_s: float = 0.2
    hold_s: float = 0.6
    withdraw_s: float = 1.0
    viscous_damping: float = 1e-4
    coulomb_friction: float = 0.1e-3
    hand_inertia: float = 0.3 * 0.05 ** 2
    grasp_stiffness: float = 0.05
    grasp_damping: float = 2e-5
    muscle_stiffness: float = 0.1
    muscle_damping: float = 2e-3
    host_period_s: float = 1e-3
    current_limit_a: float = 2.0
    pc_cap_a: float = 0.3
    source: str = "mean"
    core: CoreConfig = DEFAULT_CONFIG
    hall_noise_v: float = 3.5e-3
    seed: int = 1

    @property
    def clk_hz(self):
        """The gateware's clock, ``core.clk_hz``, in hertz."""
        return self.core.clk_hz

    def with_clock(self, clk_hz):
        """Return this scenario with the core clocked at ``clk_hz``."""
        return dataclasses.replace(self, core=dataclasses.replace(self.core, clk_hz=clk_hz))

    @property
    def k_lim(self):
        """The passivity limit :func:`passivity_limit` of the scenario's device, in N·m/rad."""
        return passivity_limit(motor_params(self), self.host_period_s)

    @property
    def k_wall(self):
        """The wall's stiffness, ``wall_over_limit`` times :attr:`k_lim`, in N·m/rad."""
        return self.wall_over_limit * self.k_lim

    @property
    def duration_s(self):
        """Length of the run, in seconds."""
        return self.approach_s + self.press_s + self.hold_s + self.withdraw_s + 0.2

    def phase_bounds(self):
        """Return the start and end times of the hold and of the withdrawal, in seconds."""
        hold = self.approach_s + self.press_s
        withdraw = hold + self.hold_s
        return (hold, withdraw), (withdraw, withdraw + self.withdraw_s)

    def intended(self, t):
        """Return the intended angle and angular velocity of the hand at time ``t``."""
        start = self.wall_angle - 0.05
        target = self.wall_angle + self.press_depth
        t1 = self.approach_s + self.press_s
        t2 = t1 + self.hold_s
        t3 = t2 + self.withdraw_s
        if t < t1:
            rate = (target - start) / t1
            return start + rate * t, rate
        if t < t2:
            return target, 0.0
        if t < t3:
            rate = (start - target) / self.withdraw_s
            return target + rate * (t - t2), rate
        return start, 0.0


def passivity_limit(motor_params, host_period_s):
    """Return the stiffness ``2 b / T`` above which a sampled wall is not passive, in N·m/rad.

    ``b`` is the device's viscous damping (Colgate & Schenkel); Coulomb friction and the
    operator's damping are not counted.
    """
    return 2 * motor_params.viscous_damping / host_period_s


def motor_params(scenario):
    """Return the :class:`~pocore.plant.motor.MotorParams` of the scenario's device."""
    return dataclasses.replace(motor.MotorParams(), viscous_damping=scenario.viscous_damping,
                               coulomb_friction=scenario.coulomb_friction,
                               torque_constant=scenario.core.kt_n_m_per_a,
                               supply_voltage=scenario.core.supply_v)


class ContactPlant:
    """The device of the contact experiment and the hand that grasps it, in steps of
    constant winding voltage.

    Each :meth:`step` integrates the winding exactly for its mean voltage (velocity frozen), the
    Hall sensor's filter on the step's mean current, and the device and the hand by
    semi-implicit Euler, with Coulomb friction and stiction at the device.

    Parameters
    ----------
    scenario : ContactScenario
    step_s : float
        Length of a step, in seconds.

    Members
    -------
    params : MotorParams
    angle, velocity : float
        The device's shaft angle (rad) and velocity (rad/s).
    current : float
        Winding current, in amperes.
    hand_angle, hand_velocity : float
        The hand's angle and velocity, at the shaft.
    true_energy : float
        ``∫ -Kt·i·ω dt``: energy into the device from the motor, in joules.
    hall : HallSensor
    """
    def __init__(self, scenario, step_s):
        self.scenario = scenario
        self.step_s = step_s
        self.params = params = motor_params(scenario)
        self.hall = motor.HallSensor(sensitivity=scenario.core.sensor_v_per_a,
                                     noise_v=scenario.hall_noise_v, seed=scenario.seed)
        self._decay = math.exp(-step_s * params.resistance / params.inductance)
        self.hand_angle, self.hand_velocity = scenario.intended(0.0)
        self.angle, self.velocity, self.current = self.hand_angle, 0.0, 0.0
        self.true_energy = 0.0

    def set_winding(self, resistance, inductance):
        """Change the winding's resistance (ohms) and inductance (henries) from now on: a
        short across the motor, for fault injection."""
        self.params = dataclasses.replace(self.params, resistance=resistance,
                                          inductance=inductance)
        self._decay = math.exp(-self.step_s * resistance / inductance)

    def adc_code(self):
        """Return the ADC code of the Hall sensor's output now, noise included."""
        return motor.adc_code(self.hall.output(), vref=self.scenario.core.adc_vref_v)

    def count(self, step_rad):
        """Return the encoder count of the device's angle, for counts ``step_rad`` apart."""
        return math.floor(self.angle / step_rad + 0.5)

    def step(self, t, voltage, *, stop_at_zero=False, dt=None):
        """Advance from time ``t`` by one step (``dt`` seconds, if not ``step_s``) with
        ``voltage`` across the winding (mean).

        ``stop_at_zero`` holds the current at 0 when it would cross it (all switches off: the
        diodes conduct one way only)."""
        scenario, params = self.scenario, self.params
        if dt is None:
            dt, decay = self.step_s, self._decay
        else:
            decay = math.exp(-dt * params.resistance / params.inductance)
        kt, velocity = params.torque_constant, self.velocity
        before = self.current
        steady = (voltage - kt * velocity) / params.resistance
        current = steady + (before - steady) * decay
        if stop_at_zero and current * before < 0:
            current = 0.0
        self.current = current
        mean_current = 0.5 * (before + current)
        self.hall.track(mean_current, dt)

        motor_torque = kt * mean_current
        self.true_energy += -motor_torque * velocity * dt
        intended, intended_rate = scenario.intended(t)
        grasp = (scenario.grasp_stiffness * (self.hand_angle - self.angle)
                 + scenario.grasp_damping * (self.hand_velocity - velocity))
        muscle = (scenario.muscle_stiffness * (intended - self.hand_angle)
                  + scenario.muscle_damping * (intended_rate - self.hand_velocity))
        self.hand_velocity += (muscle - grasp) / scenario.hand_inertia * dt
        self.hand_angle += self.hand_velocity * dt
        drive = motor_torque + grasp
        if velocity == 0.0 and abs(drive) <= params.coulomb_friction:
            new_velocity = 0.0
        else:
            direction = math.copysign(1.0, velocity if velocity != 0.0 else drive)
            accel = (drive - params.viscous_damping * velocity
                     - params.coulomb_friction * direction) / params.inertia
            new_velocity = velocity + accel * dt
            if new_velocity * direction < 0:
                new_velocity = 0.0
        self.velocity = new_velocity
        self.angle += new_velocity * dt


def scenario_record(scenario):
    """Return every parameter of ``scenario`` for a JSON report, with the wall's stiffness and
    the passivity limit, and what the limit assumes."""
    return dataclasses.asdict(scenario) | {
        "k_wall_n_m_per_rad": scenario.k_wall,
        "k_lim_n_m_per_rad": scenario.k_lim,
        "k_lim_assumes": "b = viscous_damping only (device), T = host_period_s",
        "duration_s": scenario.duration_s,
    }


def wall_torque(scenario, k_wall, angle):
    """Return the virtual wall's torque at a measured ``angle``, in N·m: a spring of
    ``k_wall`` N·m/rad past ``scenario.wall_angle``, nothing before it."""
    penetration = angle - scenario.wall_angle
    return -k_wall * penetration if penetration > 0 else 0.0


def record_sample(rec, t, device, po, pc, iref):
    """Append one sample of every :data:`RECORDED` trace to ``rec``."""
    for key, value in zip(RECORDED, (t, device.angle, device.velocity, device.true_energy, po,
                                     pc, iref, device.current)):
        rec[key].append(value)


def contact_metrics(scenario, result):
    """Return the hold, withdrawal and energy metrics of one contact run (see
    :mod:`pocore.tools.bench.observer` for their definitions)."""
    (hold_start, hold_end), (withdraw_start, withdraw_end) = scenario.phase_bounds()
    t = result["t"]
    # The hold's first 0.2 s (a third of a shorter hold) settle the contact.
    hold = (t >= hold_start + min(0.2, scenario.hold_s / 3)) & (t < hold_end)
    withdraw = (t >= withdraw_start) & (t < withdraw_end)
    pc = result["pc"][withdraw]
    signs = np.sign(pc)
    signs = signs[signs != 0]
    velocity = result["velocity"][hold]
    counts = result["angle"][hold] * scenario.core.counts_per_rev / (2 * math.pi)
    penetration = result["angle"][hold] - scenario.wall_angle
    return {
        "true_energy_min_mj": float(result["true_energy"].min() * 1e3),
        "true_energy_end_mj": float(result["true_energy"][-1] * 1e3),
        "po_end_mj": float(result["po"][-1] * 1e3),
        "hold_velocity_pp": float(np.ptp(velocity)),
        "hold_velocity_rms": float(np.sqrt(np.mean((velocity - velocity.mean()) ** 2))),
        "hold_position_pp_counts": float(np.ptp(counts)),
        "hold_penetration_mrad": float(np.mean(penetration) * 1e3),
        "pc_sign_flips": int(np.sum(signs[1:] != signs[:-1])),
        "pc_rms_a": float(np.sqrt(np.mean(pc ** 2))) if len(pc) else 0.0,
    }
