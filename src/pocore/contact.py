"""The contact experiment of Han & Ryu 2008 (Figs. 9–11) as a fast Python closed loop.

A hand grasps the handle and follows an intended motion: approach a virtual wall rendered by the
host at 1 kHz, press into it, hold, then withdraw slowly. The plant is the motor of
:mod:`pocore.plant` with its handle, the hand a second mass coupled through a grasp spring and
damper. The current loop is the float model of the gateware loop at 200 kHz (averaged PWM,
Hall sensor with noise, 12-bit ADC), and every step of 5 µs integrates the winding exactly and
the mechanics by semi-implicit Euler.

Three conditions share the scenario:

``off``
    The wall alone.
``software``
    The host's conventional PO/PC (:class:`~pocore.po_pc.SoftwarePassivityController`).
``gateware``
    The bit-exact model of :class:`~pocore.po_pc.PassivityController`, charged at every encoder
    edge from the measured current, its PC force decaying between edges as the block's does.

The true port energy is ``∫ -Kt·i·ω dt``, from the simulation's state, in joules.
"""

import dataclasses
import math

import numpy as np

from . import plant
from .current_loop import DEFAULT_GAINS, FloatCurrentController
from .po_pc import EnergySource, PassivityModel, SoftwarePassivityController, energy_lsb

__all__ = ["ContactScenario", "ContactPlant", "run_contact", "passivity_limit", "motor_params",
           "wall_torque", "contact_metrics", "record_sample", "scenario_record", "RECORDED"]

_STEP_S = 5e-6
_SOURCES = {"edge": EnergySource.EDGE, "mean": EnergySource.MEAN,
            "reference": EnergySource.REFERENCE}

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
    clk_hz : int
        Gateware clock, in hertz (sets the PC's decay timing).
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
    clk_hz: int = 24_000_000
    hall_noise_v: float = 3.5e-3
    seed: int = 1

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
    """Return the :class:`~pocore.plant.MotorParams` of the scenario's device."""
    return dataclasses.replace(plant.MotorParams(), viscous_damping=scenario.viscous_damping,
                               coulomb_friction=scenario.coulomb_friction)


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
        self.hall = plant.HallSensor(noise_v=scenario.hall_noise_v, seed=scenario.seed)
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
        return plant.adc_code(self.hall.output())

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
    :mod:`pocore.bench.observer` for their definitions)."""
    (hold_start, hold_end), (withdraw_start, withdraw_end) = scenario.phase_bounds()
    t = result["t"]
    # The hold's first 0.2 s (a third of a shorter hold) settle the contact.
    hold = (t >= hold_start + min(0.2, scenario.hold_s / 3)) & (t < hold_end)
    withdraw = (t >= withdraw_start) & (t < withdraw_end)
    pc = result["pc"][withdraw]
    signs = np.sign(pc)
    signs = signs[signs != 0]
    velocity = result["velocity"][hold]
    counts = result["angle"][hold] * 4096 / (2 * math.pi)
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


def run_contact(scenario, condition, *, observers=(), record_every=20):
    """Run one condition of the contact experiment.

    Parameters
    ----------
    scenario : ContactScenario
    condition : str
        ``"off"``, ``"software"`` or ``"gateware"``.
    observers : iterable of str
        Energy sources (``"edge"``, ``"mean"``, ``"reference"``) of extra passive observers
        that watch the run without acting, for the observer-faithfulness figures.
    record_every : int
        Record the traces every this many 5 µs steps.

    Returns
    -------
    dict
        Traces (``t``, ``angle``, ``velocity``, ``true_energy``, ``po``, ``pc``, ``iref``,
        ``current``) as arrays, ``observer_energy`` per observer (joules, at the end and at the
        minimum of the true energy), and ``k_wall``.
    """
    if condition not in ("off", "software", "gateware"):
        raise ValueError(f"Condition must be 'off', 'software' or 'gateware', not {condition!r}")
    device = ContactPlant(scenario, _STEP_S)
    params = device.params
    kt, supply = params.torque_constant, params.supply_voltage
    counts_per_rev = 4096
    step_rad = 2 * math.pi / counts_per_rev
    k_wall = scenario.k_wall
    current_lsb = 3.3 / 4096 / 0.185
    zero_code = plant.adc_code(device.hall.vcc / 2)
    controller = FloatCurrentController(DEFAULT_GAINS, supply_v=supply, sample_s=_STEP_S)

    joules_per_lsb = energy_lsb(kt, current_lsb, counts_per_rev)
    acting = PassivityModel() if condition == "gateware" else None
    watchers = {name: PassivityModel() for name in observers}
    software = SoftwarePassivityController(period_s=scenario.host_period_s,
                                           counts_per_rev=counts_per_rev)
    cap_lsb = min(round(scenario.pc_cap_a / current_lsb), (1 << 15) - 1)
    limit_lsb = round(scenario.current_limit_a / current_lsb)

    count = device.count(step_rad)
    last_edge_time, period_cycles, last_dir, v_sign = None, 0, None, 0
    interval_sum, interval_count = 0, 0
    f2_lsb, software_torque, environment_torque = 0, 0.0, 0.0
    measured_lsb = 0
    iref_lsb = 0
    steps_per_host = round(scenario.host_period_s / _STEP_S)
    n_steps = round(scenario.duration_s / _STEP_S)
    timeout_s = 0.1
    rec = {key: [] for key in RECORDED}
    energy_min = (0.0, {name: 0.0 for name in watchers})

    for n in range(n_steps):
        t = n * _STEP_S
        # Host: render the wall (and the software PO/PC) at the host rate from the count.
        if n % steps_per_host == 0:
            environment_torque = wall_torque(scenario, k_wall, count * step_rad)
            if condition == "software":
                software_torque = software.update(count, environment_torque)
            f2_lsb = round(environment_torque / kt / current_lsb)
        # PC current now, as the gateware's decays between edges.
        pc_lsb = 0
        if acting is not None and last_edge_time is not None and v_sign != 0:
            elapsed = (t - last_edge_time) * scenario.clk_hz
            shift = 0
            if period_cycles > 0 and elapsed > period_cycles:
                shift = min(16, math.floor(math.log2((elapsed - 1) / period_cycles)) + 1)
            magnitude = 0 if shift == 16 else acting.pc_magnitude >> shift
            pc_lsb = -magnitude * v_sign
        if condition == "software":
            iref_a = max(-scenario.current_limit_a, min(scenario.current_limit_a,
                         (environment_torque + software_torque) / kt))
            iref_lsb = round(iref_a / current_lsb)
        else:
            iref_lsb = max(-limit_lsb, min(limit_lsb, f2_lsb + pc_lsb))
            iref_a = iref_lsb * current_lsb

        # Current loop: sample, control (applied next step), drive the winding and the device.
        measured_lsb = device.adc_code() - zero_code
        measured = measured_lsb * current_lsb
        interval_sum += measured_lsb
        interval_count += 1
        duty = controller.sample(iref_a, measured)
        device.step(t, duty * supply)

        # Encoder edges, and the observers charged at each.
        new_count = device.count(step_rad)
        while new_count != count:
            edge_dir = 0 if new_count > count else 1
            count += 1 if edge_dir == 0 else -1
            edge_time = t + _STEP_S
            if last_edge_time is not None and edge_time - last_edge_time < timeout_s:
                period_cycles = round((edge_time - last_edge_time) * scenario.clk_hz)
                v_sign = (1 if edge_dir == 0 else -1) if edge_dir == last_dir else 0
            else:
                period_cycles, v_sign = 0, 0
            inputs = {"dir": edge_dir, "current": measured_lsb, "iref": iref_lsb, "f2": f2_lsb,
                      "sum": interval_sum, "count": interval_count}
            if acting is not None:
                acting.edge(source=_SOURCES[scenario.source], pc_cap=cap_lsb, **inputs)
            for name, watcher in watchers.items():
                watcher.edge(source=_SOURCES[name], enable=False, **inputs)
            interval_sum, interval_count = 0, 0
            last_edge_time, last_dir = edge_time, edge_dir
        if last_edge_time is not None and t - last_edge_time > timeout_s:
            v_sign = 0
        if device.true_energy < energy_min[0]:
            energy_min = (device.true_energy, {name: w.po * joules_per_lsb
                                               for name, w in watchers.items()})

        if n % record_every == 0:
            po = acting.po * joules_per_lsb if acting is not None else software.energy
            pc = pc_lsb * current_lsb if condition == "gateware" else \
                software_torque / kt if condition == "software" else 0.0
            record_sample(rec, t, device, po if condition != "off" else 0.0, pc, iref_a)

    out = {key: np.array(value) for key, value in rec.items()}
    out["k_wall"] = k_wall
    out["observer_energy"] = {
        name: {"end": watcher.po * joules_per_lsb, "at_true_min": energy_min[1][name]}
        for name, watcher in watchers.items()}
    out["true_energy_min"] = energy_min[0]
    return out
