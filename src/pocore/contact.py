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

__all__ = ["ContactScenario", "run_contact", "passivity_limit"]

_STEP_S = 5e-6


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
    params = dataclasses.replace(plant.MotorParams(), viscous_damping=scenario.viscous_damping,
                                 coulomb_friction=scenario.coulomb_friction)
    kt, resistance, inductance = params.torque_constant, params.resistance, params.inductance
    supply = params.supply_voltage
    counts_per_rev = 4096
    step_rad = 2 * math.pi / counts_per_rev
    k_wall = scenario.wall_over_limit * passivity_limit(params, scenario.host_period_s)
    current_lsb = 3.3 / 4096 / 0.185
    hall = plant.HallSensor(noise_v=scenario.hall_noise_v, seed=scenario.seed)
    zero_code = plant.adc_code(hall.vcc / 2)
    controller = FloatCurrentController(DEFAULT_GAINS, supply_v=supply, sample_s=_STEP_S)

    joules_per_lsb = energy_lsb(kt, current_lsb, counts_per_rev)
    sources = {"edge": EnergySource.EDGE, "mean": EnergySource.MEAN,
               "reference": EnergySource.REFERENCE}
    acting = PassivityModel() if condition == "gateware" else None
    watchers = {name: PassivityModel() for name in observers}
    software = SoftwarePassivityController(period_s=scenario.host_period_s,
                                           counts_per_rev=counts_per_rev)
    cap_lsb = min(round(scenario.pc_cap_a / current_lsb), (1 << 15) - 1)
    limit_lsb = round(scenario.current_limit_a / current_lsb)

    # State.
    angle, velocity, current = 0.0, 0.0, 0.0
    hand_angle, hand_velocity = scenario.intended(0.0)
    angle = hand_angle
    decay = math.exp(-_STEP_S * resistance / inductance)
    count = math.floor(angle / step_rad + 0.5)
    last_edge_time, period_cycles, last_dir, v_sign = None, 0, None, 0
    interval_sum, interval_count = 0, 0
    f2_lsb, software_torque, environment_torque = 0, 0.0, 0.0
    measured_lsb = 0
    iref_lsb = 0
    true_energy = 0.0
    steps_per_host = round(scenario.host_period_s / _STEP_S)
    n_steps = round(scenario.duration_s / _STEP_S)
    timeout_s = 0.1
    inertia = params.inertia
    rec = {key: [] for key in ("t", "angle", "velocity", "true_energy", "po", "pc", "iref",
                               "current")}
    energy_min = (0.0, {name: 0.0 for name in watchers})

    for n in range(n_steps):
        t = n * _STEP_S
        # Host: render the wall (and the software PO/PC) at the host rate from the count.
        if n % steps_per_host == 0:
            penetration = count * step_rad - scenario.wall_angle
            environment_torque = -k_wall * penetration if penetration > 0 else 0.0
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

        # Current loop: sample, control (applied next step), drive the winding.
        code = plant.adc_code(hall.output())
        measured_lsb = code - zero_code
        measured = measured_lsb * current_lsb
        interval_sum += measured_lsb
        interval_count += 1
        duty = controller.sample(iref_a, measured)
        back_emf = kt * velocity
        before = current
        steady = (duty * supply - back_emf) / resistance
        current = steady + (current - steady) * decay
        mean_current = 0.5 * (before + current)
        hall.track(mean_current, _STEP_S)

        # Mechanics: device and hand, coupled by the grasp.
        motor_torque = kt * mean_current
        true_energy += -motor_torque * velocity * _STEP_S
        intended, intended_rate = scenario.intended(t)
        grasp = (scenario.grasp_stiffness * (hand_angle - angle)
                 + scenario.grasp_damping * (hand_velocity - velocity))
        muscle = (scenario.muscle_stiffness * (intended - hand_angle)
                  + scenario.muscle_damping * (intended_rate - hand_velocity))
        hand_velocity += (muscle - grasp) / scenario.hand_inertia * _STEP_S
        hand_angle += hand_velocity * _STEP_S
        drive = motor_torque + grasp
        if velocity == 0.0 and abs(drive) <= params.coulomb_friction:
            new_velocity = 0.0
        else:
            direction = math.copysign(1.0, velocity if velocity != 0.0 else drive)
            accel = (drive - params.viscous_damping * velocity
                     - params.coulomb_friction * direction) / inertia
            new_velocity = velocity + accel * _STEP_S
            if new_velocity * direction < 0:
                new_velocity = 0.0
        velocity = new_velocity
        angle += velocity * _STEP_S

        # Encoder edges, and the observers charged at each.
        new_count = math.floor(angle / step_rad + 0.5)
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
                acting.edge(source=sources[scenario.source], pc_cap=cap_lsb, **inputs)
            for name, watcher in watchers.items():
                watcher.edge(source=sources[name], enable=False, **inputs)
            interval_sum, interval_count = 0, 0
            last_edge_time, last_dir = edge_time, edge_dir
        if last_edge_time is not None and t - last_edge_time > timeout_s:
            v_sign = 0
        if true_energy < energy_min[0]:
            energy_min = (true_energy, {name: w.po * joules_per_lsb
                                        for name, w in watchers.items()})

        if n % record_every == 0:
            rec["t"].append(t)
            rec["angle"].append(angle)
            rec["velocity"].append(velocity)
            rec["true_energy"].append(true_energy)
            po = acting.po * joules_per_lsb if acting is not None else software.energy
            rec["po"].append(po if condition != "off" else 0.0)
            pc = pc_lsb * current_lsb if condition == "gateware" else \
                software_torque / kt if condition == "software" else 0.0
            rec["pc"].append(pc)
            rec["iref"].append(iref_a)
            rec["current"].append(current)

    out = {key: np.array(value) for key, value in rec.items()}
    out["k_wall"] = k_wall
    out["observer_energy"] = {
        name: {"end": watcher.po * joules_per_lsb, "at_true_min": energy_min[1][name]}
        for name, watcher in watchers.items()}
    out["true_energy_min"] = energy_min[0]
    return out
