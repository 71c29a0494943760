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

from .._validate import check_int, check_real
from ..config import DEFAULT_CONFIG, CoreConfig
from ..damping import RELEASE_MS, DampingMode
from . import motor

__all__ = ["ContactScenario", "ContactPlant", "passivity_limit", "motor_params",
           "wall_torque", "contact_metrics", "record_sample", "scenario_record", "highpass",
           "RECORDED", "CONDITIONS", "GRASPS", "DAMPING_MODES", "CHATTER_CUTOFF_HZ",
           "BOUNCE_COUNTS", "SETTLE_COUNTS", "LAST_WINDOW_S", "DURATIONS"]

#: The traces of a contact run, recorded every ``record_every`` steps: time (s), the device's
#: angle (rad) and velocity (rad/s), the true port energy (J), the PO (J), the PC current (A),
#: the current reference (A), the winding current (A) and the injected damping current (A).
RECORDED = ("t", "angle", "velocity", "true_energy", "po", "pc", "iref", "current", "damping")

#: The conditions of a contact run: the wall alone, the host's software PO/PC, the gateware
#: PO/PC, the injected damper alone, and the gateware PO/PC with the damper.
CONDITIONS = ("off", "software", "gateware", "damping", "gateware+damping")
#: The operator's grasps: the grasp's stiffness (N·m/rad) and the device's Coulomb friction
#: (N·m) that go with it. A firm grasp couples the hand stiffly to the handle.
GRASPS = {"light": {"grasp_stiffness": 0.05, "coulomb_friction": 0.1e-3},
          "firm": {"grasp_stiffness": 0.3, "coulomb_friction": 2e-4}}
#: The damper's modes, by the names that scenarios use, as :class:`~pocore.damping.DampingMode`
#: values.
DAMPING_MODES = tuple(mode.name.lower() for mode in DampingMode)
#: The fields of :class:`ContactScenario` that are the run's durations, in seconds and in their
#: order: the intended motion's four phases, then the rest after it. They add up to
#: :attr:`ContactScenario.duration_s`.
DURATIONS = ("approach_s", "press_s", "hold_s", "withdraw_s", "rest_s")


# The range of each of ContactScenario's real numbers besides its durations: every one finite,
# and a stiffness multiple, a damping that sets the passivity limit, an inertia, a period and a
# current limit above 0; a friction, a coupling, a cap, a dead band, a threshold or a noise not
# below 0. The wall's virtual damping B and the launch velocity may have either sign.
_REAL_LIMITS = {
    **dict.fromkeys(("wall_over_limit", "viscous_damping", "hand_inertia", "host_period_s",
                     "current_limit_a"), {"positive": True}),
    **dict.fromkeys(("press_depth", "coulomb_friction", "grasp_stiffness", "grasp_damping",
                     "muscle_stiffness", "muscle_damping", "pc_cap_a", "po_deadband_a", "b_inj",
                     "damping_threshold_a", "hall_noise_v"), {"minimum": 0.0}),
    **dict.fromkeys(("wall_angle", "wall_damping", "launch_velocity"), {}),
}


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
    rest_s : float
        How long the run goes on after the withdrawal, the hand at rest where it started, in
        seconds. Only the energies at the end (``true_energy_end_mj``, ``po_end_mj``) see it;
        short test runs shorten it.
    hand_inertia : float
        Hand mass at the lever, as an inertia at the shaft, in kg·m².
    grasp_stiffness, grasp_damping : float
        Grasp coupling between hand and handle, in N·m/rad and N·m·s/rad.
    muscle_stiffness, muscle_damping : float
        How stiffly the hand follows its intended motion, in N·m/rad and N·m·s/rad.
    host_period_s : float
        Rendering period of the host, in seconds.
    wall_damping : float
        The wall's virtual damping ``B``, in N·m·s/rad: the host renders ``K·x + B·v`` inside
        the wall, with ``v`` its own backward difference of the count over one host period.
    launch_velocity : float
        0 for the hand's run. Otherwise the device alone (no hand: the grasp's forces are 0),
        launched from ``wall_angle - 0.01`` rad at this velocity, in rad/s (the wall-bounce
        test).
    current_limit_a : float
        Largest current command, in amperes.
    pc_cap_a : float
        The gateware PC's force cap, in amperes.
    source : str
        The gateware observer's energy source: ``"edge"``, ``"mean"``, ``"reference"`` or
        ``"filtered"`` (each but ``"mean"`` on a core without the mean source).
    po_deadband_a : float
        The gateware observer's current dead band (its ``deadband`` register), in amperes,
        rounded to whole current LSBs (:attr:`po_deadband_lsb`): currents this close to zero
        count as zero in the energy. The default, one LSB (4.4 mA at the default scale), keeps
        the current sensor's noise, which the mean current rounds to ±1 LSB at low speed, from
        charging the observer in free motion.
    b_inj : float
        The injected damping of the ``damping`` conditions, in N·m·s/rad.
    damping_mode : str
        When the damper is engaged in those conditions: one of :data:`DAMPING_MODES`.
    damping_threshold_a : float
        The contact mode's threshold on ``|f2|``, in amperes.
    damping_release_ms : int
        The contact mode's release time, in milliseconds.
    core : CoreConfig
        The core and the parts around it (:mod:`pocore.config`): the gateware's clock, which sets
        the PC's decay timing, the current sensor and ADC, the encoder, and the motor's torque
        constant and supply, which the simulated device takes too.
    hall_noise_v : float
        RMS Hall sensor noise, in volts.
    seed : int
        Noise seed, 0 or more.

    Raises
    ------
    TypeError
        If a number is of the wrong type (an ``int`` where ``damping_release_ms`` and ``seed``
        need one).
    ValueError
        If a duration is negative, or a number is not finite or out of its range: the stiffness
        multiple, ``viscous_damping``, ``hand_inertia``, ``host_period_s`` and
        ``current_limit_a`` above 0; the frictions, couplings, cap, dead band, ``b_inj``,
        threshold and noise at least 0; ``damping_release_ms`` within its 8-bit register.
    """
    wall_angle: float = 0.2
    wall_over_limit: float = 5.0
    press_depth: float = 0.08
    approach_s: float = 0.2
    press_s: float = 0.2
    hold_s: float = 0.6
    withdraw_s: float = 1.0
    rest_s: float = 0.2
    viscous_damping: float = 1e-4
    coulomb_friction: float = 0.1e-3
    hand_inertia: float = 0.3 * 0.05 ** 2
    grasp_stiffness: float = 0.05
    grasp_damping: float = 2e-5
    muscle_stiffness: float = 0.1
    muscle_damping: float = 2e-3
    host_period_s: float = 1e-3
    wall_damping: float = 0.0
    launch_velocity: float = 0.0
    current_limit_a: float = 2.0
    pc_cap_a: float = 0.3
    source: str = "mean"
    po_deadband_a: float = 0.005
    # The recommended damper: at 6e-3 the firm grasp keeps its energy where 4e-3 did not, for
    # more of the light grasp's buzz (docs/design.md, *Sub-count energy*).
    b_inj: float = 6e-3
    damping_mode: str = "contact"
    damping_threshold_a: float = 0.0
    damping_release_ms: int = RELEASE_MS
    core: CoreConfig = DEFAULT_CONFIG
    hall_noise_v: float = 3.5e-3
    seed: int = 1

    def __post_init__(self):
        for name in DURATIONS:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"The scenario's {name} must be a duration of 0 s or more, not "
                                 f"{value!r}")
        for name, limits in _REAL_LIMITS.items():
            check_real(f"The scenario's {name}", getattr(self, name), **limits)
        check_int("The scenario's damping_release_ms", self.damping_release_ms, minimum=0,
                  maximum=(1 << 8) - 1)
        # The noise generator takes a seed of 0 or more.
        check_int("The scenario's seed", self.seed, minimum=0)

    @property
    def clk_hz(self):
        """The gateware's clock, ``core.clk_hz``, in hertz."""
        return self.core.clk_hz

    def with_grasp(self, grasp):
        """Return this scenario with the grasp named ``grasp``, one of :data:`GRASPS`.

        Raises
        ------
        ValueError
            For an unknown grasp.
        """
        if grasp not in GRASPS:
            raise ValueError(f"Grasp must be one of {', '.join(map(repr, GRASPS))}, not "
                             f"{grasp!r}")
        return dataclasses.replace(self, **GRASPS[grasp])

    def with_clock(self, clk_hz):
        """Return this scenario with the core clocked at ``clk_hz``."""
        return dataclasses.replace(self, core=dataclasses.replace(self.core, clk_hz=clk_hz))

    @property
    def po_deadband_lsb(self):
        """The observer's dead band :attr:`po_deadband_a` in whole current LSBs.

        Raises
        ------
        ValueError
            If it is negative or beyond the 15-bit ``deadband`` register.
        """
        lsb = self.core.amperes_to_lsb(self.po_deadband_a)
        if not 0 <= lsb < 1 << 15:
            raise ValueError(f"The PO's dead band must be 0 to {(1 << 15) - 1} current LSBs "
                             f"({self.core.current_lsb:.4g} A each), not {self.po_deadband_a!r} A "
                             f"({lsb} LSBs)")
        return lsb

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
        return sum(getattr(self, name) for name in DURATIONS)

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
        if scenario.launch_velocity:
            self.angle = scenario.wall_angle - 0.01
            self.velocity = scenario.launch_velocity
        self.true_energy = 0.0

    def set_winding(self, resistance, inductance):
        """Change the winding's resistance (ohms) and inductance (henries) from now on: a
        short across the motor, for fault injection."""
        self.params = dataclasses.replace(self.params, resistance=resistance,
                                          inductance=inductance)
        self._decay = math.exp(-self.step_s * resistance / inductance)

    def adc_code(self, noise=None):
        """Return the ADC code of the Hall sensor's output now, noise included (``noise``
        volts if given, as :meth:`HallSensor.output <pocore.plant.motor.HallSensor.output>`
        takes it)."""
        return motor.adc_code(self.hall.output(noise), vref=self.scenario.core.adc_vref_v)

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
        grasp = 0.0 if scenario.launch_velocity else \
            (scenario.grasp_stiffness * (self.hand_angle - self.angle)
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
        "clk_hz": scenario.clk_hz,
    }


def wall_torque(scenario, k_wall, angle, velocity=0.0):
    """Return the virtual wall's torque at a measured ``angle`` and ``velocity`` (rad/s), in
    N·m: a spring of ``k_wall`` N·m/rad and the damper ``scenario.wall_damping`` past
    ``scenario.wall_angle``, nothing before it."""
    penetration = angle - scenario.wall_angle
    if penetration <= 0:
        return 0.0
    return -k_wall * penetration - scenario.wall_damping * velocity


def record_sample(rec, t, device, po, pc, iref, damping):
    """Append one sample of every :data:`RECORDED` trace to ``rec``."""
    for key, value in zip(RECORDED, (t, device.angle, device.velocity, device.true_energy, po,
                                     pc, iref, device.current, damping)):
        rec[key].append(value)


#: The force chatter's high-pass cut-off, in hertz (:func:`highpass`).
CHATTER_CUTOFF_HZ = 100.0
#: A bounce is an exit to more than this many counts outside the wall.
BOUNCE_COUNTS = 2
#: The contact has settled once the position stays within this many counts of its final mean.
SETTLE_COUNTS = 2
#: The final window of the hold, over which the hold's metrics and the final mean are taken, in
#: seconds.
LAST_WINDOW_S = 0.1


def highpass(x, sample_hz, cutoff_hz):
    """Return ``x`` high-passed at ``cutoff_hz``: a second-order Butterworth section (bilinear
    transform) run forward and then backward, so with no phase shift and -6 dB at the cut-off,
    from rest at the first sample's value."""
    k = math.tan(math.pi * cutoff_hz / sample_hz)
    norm = 1 / (1 + math.sqrt(2) * k + k * k)
    b = (norm, -2 * norm, norm)
    a = (2 * (k * k - 1) * norm, (1 - math.sqrt(2) * k + k * k) * norm)

    def section(values):
        out = np.empty_like(values)
        x1 = x2 = y1 = y2 = 0.0
        for n, x0 in enumerate(values):
            y0 = b[0] * x0 + b[1] * x1 + b[2] * x2 - a[0] * y1 - a[1] * y2
            x2, x1, y2, y1 = x1, x0, y1, y0
            out[n] = y0
        return out

    values = np.asarray(x, dtype=float)
    values = values - values[0]
    return section(section(values)[::-1])[::-1]


def _bounces(penetration, until):
    """Wall exits: the penetration (counts) falling below ``-BOUNCE_COUNTS`` after being > 0, in
    the samples before ``until``."""
    bounces, inside = 0, False
    for value in penetration[:until]:
        if value > 0:
            inside = True
        elif inside and value < -BOUNCE_COUNTS:
            bounces, inside = bounces + 1, False
    return bounces


def _reversals(position):
    """Reversals of the direction of ``position`` (counts), each counted once the position has
    come back more than one count from its last extreme; the first move sets the direction."""
    if not len(position):
        return 0
    reversals, direction = 0, 0
    high = low = position[0]
    for value in position:
        if direction >= 0:
            high = max(high, value)
        if direction <= 0:
            low = min(low, value)
        if direction >= 0 and value < high - 1:
            reversals += direction == 1
            direction, low = -1, value
        elif direction <= 0 and value > low + 1:
            reversals += direction == -1
            direction, high = 1, value
    return int(reversals)


def contact_metrics(scenario, result):
    """Return the metrics of one contact run (README, *Contact metrics*).

    ``bounces``, ``oscillations``, ``settle_ms``, ``hold_position_pp_counts``,
    ``hold_velocity_rms`` (rad/s), ``hold_velocity_pp`` (rad/s) and ``hold_penetration_mrad``
    judge the contact; ``force_chatter_a`` is the buzz the operator feels and
    ``free_drag_mnm`` the drag in free motion (``free_drag_damper_mnm`` the injected damper's
    part of it); ``true_energy_min_mj``, ``true_energy_end_mj``,
    ``po_end_mj``, ``pc_sign_flips`` and ``pc_rms_a`` are the passivity figures.

    Raises
    ------
    ValueError
        If ``result`` lacks a trace of :data:`RECORDED`, its traces differ in length, or they
        end before the scenario's withdrawal does: the figures need the whole contact.
    """
    (hold_start, hold_end), (withdraw_start, withdraw_end) = scenario.phase_bounds()
    missing = [name for name in RECORDED if name not in result]
    if missing:
        raise ValueError(f"The run has no {', '.join(map(repr, missing))} trace: the contact "
                         f"metrics need every one of {', '.join(RECORDED)}")
    t = result["t"]
    lengths = {name: len(result[name]) for name in RECORDED}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"The run's traces differ in length: {lengths}")
    # Samples are taken every `t[1] - t[0]`; the last one before the end of the withdrawal is
    # within a sample of it.
    if len(t) < 2 or t[-1] + (t[1] - t[0]) * 1.5 < withdraw_end:
        end = f"{t[-1]:.4g} s" if len(t) else "no sample"
        raise ValueError(f"The run's traces end at {end}, before the withdrawal ends at "
                         f"{withdraw_end:.4g} s: the contact metrics need the whole contact")
    counts = result["angle"] / scenario.core.count_rad
    penetration = counts - scenario.wall_angle / scenario.core.count_rad
    velocity = result["velocity"]
    before_end = int(np.searchsorted(t, hold_end))
    touching = np.nonzero(penetration[:before_end] > 0)[0]
    first = int(touching[0]) if len(touching) else None

    last = (t >= hold_end - LAST_WINDOW_S) & (t < hold_end)
    final_mean = counts[last].mean()
    settle_ms = None
    if first is not None:
        away = np.nonzero(np.abs(counts[first:before_end] - final_mean) > SETTLE_COUNTS)[0]
        settled_at = t[first + away[-1] + 1] if len(away) else t[first]
        settle_ms = float((settled_at - t[first]) * 1e3)

    hold = (t >= hold_start) & (t < hold_end)
    felt = (t >= hold_start) & (t < withdraw_end)
    chatter = highpass(result["iref"], 1 / (t[1] - t[0]), CHATTER_CUTOFF_HZ)[felt]

    # Free motion is the approach before the first contact; there f2 is 0, so iref is what the
    # PC and the damper add. Its torque fitted as a damping, times 1 rad/s.
    free = slice(0, first if first is not None else len(t))
    free_velocity = velocity[free]
    squares = float(np.mean(free_velocity ** 2)) if len(free_velocity) else 0.0

    def drag(current):
        """The fitted damping of ``current`` (A) in free motion, times 1 rad/s, in mN·m."""
        torque = scenario.core.kt_n_m_per_a * current[free]
        fitted = -float(np.mean(torque * free_velocity)) / squares if squares > 0 else 0.0
        return fitted * 1.0 * 1e3 + 0.0              # + 0.0: no negative zero in the report

    withdraw = (t >= withdraw_start) & (t < withdraw_end)
    pc = result["pc"][withdraw]
    signs = np.sign(pc)
    signs = signs[signs != 0]
    final_velocity = velocity[last]
    return {
        "bounces": _bounces(penetration, before_end),
        "oscillations": _reversals(counts[hold]),
        "settle_ms": settle_ms,
        "hold_position_pp_counts": float(np.ptp(counts[last])),
        "hold_velocity_rms": float(np.sqrt(np.mean((final_velocity - final_velocity.mean())
                                                   ** 2))),
        "hold_velocity_pp": float(np.ptp(final_velocity)),
        "hold_penetration_mrad": float(np.mean(penetration[last]) * scenario.core.count_rad
                                       * 1e3),
        "force_chatter_a": float(np.sqrt(np.mean(chatter ** 2))),
        "free_drag_mnm": drag(result["iref"]),
        "free_drag_damper_mnm": drag(result["damping"]),
        "true_energy_min_mj": float(result["true_energy"].min() * 1e3),
        "true_energy_end_mj": float(result["true_energy"][-1] * 1e3),
        "po_end_mj": float(result["po"][-1] * 1e3),
        "pc_sign_flips": int(np.sum(signs[1:] != signs[:-1])),
        "pc_rms_a": float(np.sqrt(np.mean(pc ** 2))) if len(pc) else 0.0,
    }
