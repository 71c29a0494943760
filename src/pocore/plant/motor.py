"""Python models of the physical plant: DC motor with handle, quadrature encoder, test motions.

Everything here is plain numpy and deterministic for a given seed. Units are SI throughout
(volts, amperes, newton-metres, radians, seconds) except where a name says otherwise
(``rpm``, ``counts``).

The defaults are the Maxon RE25-class motor of the paper with a 5 cm lever carrying 20 g
(docs/design.md, *The plant*). They are representative values, not a datasheet.
"""

import dataclasses
import math

import numpy as np

from .._validate import check_int, check_real
from ..config import ADC_BITS, DEFAULT_CONFIG

__all__ = [
    "MotorParams", "DCMotor", "BridgeState", "HBridge", "HallSensor", "adc_code",
    "QuadratureEncoder", "EdgeList",
    "MotionProfile", "constant_speed", "ramp", "reversal", "standstill", "stop", "sinusoid",
    "rpm_to_rad_s", "rad_s_to_rpm",
]


def rpm_to_rad_s(rpm):
    """Convert revolutions per minute to radians per second."""
    return np.asarray(rpm) * (2 * math.pi / 60)


def rad_s_to_rpm(rad_s):
    """Convert radians per second to revolutions per minute."""
    return np.asarray(rad_s) * (60 / (2 * math.pi))


# --- DC motor ------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class MotorParams:
    """Parameters of a brushed DC motor with a handle.

    Members
    -------
    resistance : float
        Terminal resistance R, in ohms.
    inductance : float
        Terminal inductance L, in henries.
    torque_constant : float
        Kt = Ke, in N·m/A (equivalently V·s/rad).
    rotor_inertia : float
        Rotor inertia, in kg·m².
    handle_mass : float
        Mass at the end of the lever, in kg.
    handle_length : float
        Lever length, in metres.
    viscous_damping : float
        Viscous friction b, in N·m·s/rad.
    coulomb_friction : float
        Coulomb (and breakaway) friction torque, in N·m.
    supply_voltage : float
        Supply voltage of the bridge, in volts.
    """
    resistance: float = 2.2
    inductance: float = 0.24e-3
    torque_constant: float = DEFAULT_CONFIG.kt_n_m_per_a
    rotor_inertia: float = 1.05e-6
    handle_mass: float = 0.020
    handle_length: float = 0.05
    viscous_damping: float = 2e-6
    coulomb_friction: float = 0.6e-3
    supply_voltage: float = DEFAULT_CONFIG.supply_v

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            name = field.name.replace("_", " ").capitalize()
            if field.name in ("viscous_damping", "coulomb_friction", "handle_mass",
                              "handle_length"):
                check_real(name, value, minimum=0.0)
            else:
                check_real(name, value, positive=True)

    @property
    def inertia(self):
        """Total inertia at the motor shaft, in kg·m²: rotor plus a point mass on the lever."""
        return self.rotor_inertia + self.handle_mass * self.handle_length ** 2

    @property
    def electrical_time_constant(self):
        """L/R, in seconds."""
        return self.inductance / self.resistance


class DCMotor:
    """A brushed DC motor driven by its terminal voltage.

    ``L di/dt = V - R i - Ke ω`` and ``J dω/dt = Kt i - b ω - τc sign(ω) + τ_ext``, with stiction:
    at rest, the rotor stays at rest while the net driving torque is within ``τc``.

    The electrical equation is integrated exactly over each sub-step with ω frozen (it is linear
    in i); the mechanical one by semi-implicit Euler, with friction never reversing the motion
    within a step. Sub-steps are at most ``max_substep`` long, much shorter than L/R.

    Parameters
    ----------
    params : MotorParams
        Motor and handle parameters. Default :class:`MotorParams()`.
    max_substep : float
        Longest integration sub-step, in seconds. Default 0.1 µs.

    Members
    -------
    current : float
        Winding current, in amperes.
    velocity : float
        Shaft angular velocity, in rad/s.
    angle : float
        Shaft angle, in rad.
    time : float
        Simulated time, in seconds.
    """
    def __init__(self, params=None, *, max_substep=1e-7):
        if params is None:
            params = MotorParams()
        if not isinstance(params, MotorParams):
            raise TypeError(f"Motor parameters must be a MotorParams, not {params!r}")
        self.params = params
        self.max_substep = check_real("Maximum sub-step", max_substep, positive=True)
        self.current = 0.0
        self.velocity = 0.0
        self.angle = 0.0
        self.time = 0.0
        self.locked = False

    def torque(self):
        """Return the electromagnetic torque Kt·i, in N·m."""
        return self.params.torque_constant * self.current

    def step(self, voltage, duration, external_torque=0.0):
        """Advance by ``duration`` seconds with a terminal voltage and an external torque.

        ``voltage`` is a number of volts, or a :class:`BridgeState` whose terminal voltage
        depends on the current (diodes conduct through switches that are off). With ``locked``
        set, the rotor does not turn.
        """
        duration = check_real("Duration", duration, minimum=0.0)
        if duration == 0:
            return
        p = self.params
        n = max(1, math.ceil(duration / self.max_substep))
        dt = duration / n
        decay = math.exp(-dt * p.resistance / p.inductance)
        j = p.inertia
        bridge = voltage if isinstance(voltage, BridgeState) else None
        for _ in range(n):
            back_emf = p.torque_constant * self.velocity
            if bridge is not None:
                volts, one_way = bridge.terminal_voltage(self.current, back_emf)
                if volts is None:                   # no conducting path: the current is 0
                    self.current = 0.0
                else:
                    steady = (volts - back_emf) / p.resistance
                    new_current = steady + (self.current - steady) * decay
                    # Through a diode the current decays to zero and stops there.
                    if one_way and new_current * self.current < 0:
                        new_current = 0.0
                    self.current = new_current
            else:
                steady = (voltage - back_emf) / p.resistance
                self.current = steady + (self.current - steady) * decay
            drive = p.torque_constant * self.current + external_torque
            if self.locked:
                self.time += dt
                continue
            if self.velocity == 0.0 and abs(drive) <= p.coulomb_friction:
                new_velocity = 0.0
            else:
                direction = math.copysign(1.0, self.velocity if self.velocity != 0.0 else drive)
                accel = (drive - p.viscous_damping * self.velocity
                         - p.coulomb_friction * direction) / j
                new_velocity = self.velocity + accel * dt
                if new_velocity * direction < 0:    # friction stops the rotor, never reverses it
                    new_velocity = 0.0
            self.angle += 0.5 * (self.velocity + new_velocity) * dt
            self.velocity = new_velocity
            self.time += dt


# --- H-bridge, Hall sensor, ADC ------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class BridgeState:
    """Switch states of a full H-bridge, the motor connected from leg A to leg B.

    Each leg is ``"H"`` (high side on), ``"L"`` (low side on) or ``"Z"`` (both off, so the
    diodes conduct the current that flows).

    Members
    -------
    leg_a, leg_b : str
        States of the two legs.
    supply_voltage : float
        Bridge supply, in volts.
    diode_drop : float
        Forward drop of the freewheeling diodes, in volts.
    """
    leg_a: str
    leg_b: str
    supply_voltage: float = DEFAULT_CONFIG.supply_v
    diode_drop: float = 0.7

    def _leg_voltage(self, leg, current_out):
        """Voltage of a leg's node when ``current_out`` flows from it into the motor."""
        if leg == "H":
            return self.supply_voltage
        if leg == "L":
            return 0.0
        # Off: current leaving the node comes up through the low diode, entering it goes up
        # through the high diode.
        return -self.diode_drop if current_out > 0 else self.supply_voltage + self.diode_drop

    def terminal_voltage(self, current, back_emf):
        """Return ``(volts, one_way)`` across the motor for a current from A to B.

        ``volts`` is ``None`` when no path conducts (the current stays 0); ``one_way`` is true
        when the path runs through a diode, which stops the current at zero.
        """
        floating = "Z" in (self.leg_a, self.leg_b)
        if current != 0 or not floating:
            direction = 1.0 if current >= 0 else -1.0
            volts = (self._leg_voltage(self.leg_a, direction)
                     - self._leg_voltage(self.leg_b, -direction))
            return volts, floating
        # At zero current with a leg off, the current starts only in a direction that the
        # resulting voltage would drive.
        for direction in (1.0, -1.0):
            volts = (self._leg_voltage(self.leg_a, direction)
                     - self._leg_voltage(self.leg_b, -direction))
            if (volts - back_emf) * direction > 0:
                return volts, True
        return None, True


class HBridge:
    """Maps a bridge's inputs to :class:`BridgeState`, for each style of the PWM.

    Parameters
    ----------
    supply_voltage : float
        Supply, in volts. Default 12.
    diode_drop : float
        Diode forward drop, in volts. Default 0.7.
    """
    def __init__(self, *, supply_voltage=DEFAULT_CONFIG.supply_v, diode_drop=0.7):
        self.supply_voltage = check_real("Supply voltage", supply_voltage, positive=True)
        self.diode_drop = check_real("Diode drop", diode_drop, minimum=0.0)

    def _state(self, a, b):
        return BridgeState(a, b, self.supply_voltage, self.diode_drop)

    def from_gates(self, a_high, a_low, b_high, b_low):
        """Return the state for complementary gates.

        Raises
        ------
        ValueError
            If both switches of a leg are on (shoot-through).
        """
        legs = []
        for name, high, low in (("A", a_high, a_low), ("B", b_high, b_low)):
            if high and low:
                raise ValueError(f"Shoot-through: both switches of leg {name} are on")
            legs.append("H" if high else "L" if low else "Z")
        return self._state(*legs)

    def from_en_dir(self, en, dir):
        """Return the state for a Pmod "Type 4" sign-magnitude bridge (the PmodHB5): ``en``
        low turns every switch off, so the diodes carry the current (fast decay); ``en`` high
        drives the motor forward (``dir`` 0) or in reverse."""
        if not en:
            return self._state("Z", "Z")
        return self._state("L", "H") if dir else self._state("H", "L")

    def from_in_in(self, in1, in2):
        """Return the state for an IN/IN driver of the DRV8871/DRV8833 class, from its truth
        table: 0 0 coast (outputs off), 1 0 forward, 0 1 reverse, 1 1 brake (both low sides
        on). The driver's own dead time, a fraction of a microsecond at each transition, is
        not modelled."""
        if in1 and in2:
            return self._state("L", "L")
        if in1 or in2:
            return self._state("H", "L") if in1 else self._state("L", "H")
        return self._state("Z", "Z")

    def from_pins(self, style, pins):
        """Return the state for a bridge of ``style`` (one of
        :data:`~pocore.pwm.BRIDGE_STYLES`) from ``pins``, its outputs' values by the names of
        :data:`~pocore.pwm.BRIDGE_PINS`."""
        if style == "en_dir":
            return self.from_en_dir(pins["en"], pins["bridge_dir"])
        if style == "in_in":
            return self.from_in_in(pins["in1"], pins["in2"])
        return self.from_gates(pins["a_high"], pins["a_low"], pins["b_high"], pins["b_low"])


class HallSensor:
    """ACS712-class Hall current sensor: ``v = vcc/2 + sensitivity * i_filtered + noise``.

    The current passes a first-order low-pass filter of ``bandwidth_hz``; the noise is white and
    Gaussian, deterministic for a given seed.

    Parameters
    ----------
    sensitivity : float
        Volts per ampere. Default 0.185 (ACS712-05B).
    vcc : float
        Supply, in volts; the output at zero current is ``vcc / 2``. Default 5.
    bandwidth_hz : float
        Bandwidth, in hertz. Default 80 kHz.
    noise_v : float
        RMS output noise, in volts. Default 3.5 mV (about the datasheet's 21 mV peak to peak).
    seed : int
        Noise seed.
    """
    def __init__(self, *, sensitivity=DEFAULT_CONFIG.sensor_v_per_a, vcc=5.0, bandwidth_hz=80e3,
                 noise_v=3.5e-3, seed=0):
        self.sensitivity = check_real("Sensitivity", sensitivity, positive=True)
        self.vcc = check_real("Sensor supply", vcc, positive=True)
        self.bandwidth_hz = check_real("Bandwidth", bandwidth_hz, positive=True)
        self.noise_v = check_real("Noise", noise_v, minimum=0.0)
        self._rng = np.random.default_rng(seed)
        self.filtered = 0.0

    def track(self, current, duration):
        """Let the filter follow a constant ``current`` for ``duration`` seconds."""
        k = math.exp(-duration * 2 * math.pi * self.bandwidth_hz)
        self.filtered = current + (self.filtered - current) * k

    def draw_noise(self, samples):
        """Return the next ``samples`` noise voltages, in volts, as :meth:`output` would draw
        them one at a time (the same values in the same order)."""
        if not self.noise_v:
            return np.zeros(samples)
        return self._rng.normal(0.0, self.noise_v, size=samples)

    def output(self, noise=None):
        """Return the output voltage now, noise included: ``noise`` volts if given (a value
        of :meth:`draw_noise`), else the next value drawn."""
        if noise is None:
            noise = self._rng.normal(0.0, self.noise_v) if self.noise_v else 0.0
        return self.vcc / 2 + self.sensitivity * self.filtered + noise


def adc_code(voltage, *, vref=DEFAULT_CONFIG.adc_vref_v, bits=ADC_BITS):
    """Return the code of an ideal ``bits``-bit ADC for ``voltage``, clipped at the rails."""
    code = math.floor(voltage / vref * (1 << bits))
    return max(0, min((1 << bits) - 1, code))


# --- Encoder -------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class EdgeList:
    """Changes of a quadrature encoder's outputs.

    Members
    -------
    times : numpy.ndarray
        Time of each change, in seconds, ascending.
    a : numpy.ndarray
        Level of channel A after each change.
    b : numpy.ndarray
        Level of channel B after each change.
    initial : tuple
        Levels ``(a, b)`` before the first change.
    """
    times: np.ndarray
    a: np.ndarray
    b: np.ndarray
    initial: tuple

    def __len__(self):
        return len(self.times)

    def to_cycles(self, clk_hz):
        """Return ``(cycle, a, b)`` rows: the first clock sample at or after each change.

        Changes that fall on the same cycle are merged into the last of them, as a sampling
        input would see them.
        """
        cycles = np.ceil(np.asarray(self.times) * clk_hz - 1e-9).astype(np.int64)
        rows = []
        for cycle, a, b in zip(cycles.tolist(), self.a.tolist(), self.b.tolist()):
            if rows and rows[-1][0] == cycle:
                rows[-1] = (cycle, a, b)
            else:
                rows.append((cycle, a, b))
        return rows


class QuadratureEncoder:
    """Incremental quadrature encoder with x4 decoding.

    Position is measured in counts: ``counts = angle * counts_per_rev / 2π + offset``. Channel A
    is high for counts in [1, 3) modulo 4 and channel B for [2 + phase_error, 4 + phase_error), so
    the pair steps through 00, 10, 11, 01 as the angle increases (A leads B).

    Parameters
    ----------
    lines : int
        Lines per revolution. Default 1024, so 4096 counts per revolution.
    phase_error : float
        Shift of channel B, in counts (ideal 0). Must be within (-1, 1) so that the Gray sequence
        stays legal.
    offset : float
        Position at angle 0, in counts. Default 0.5, half-way between two edges.
    """
    def __init__(self, *, lines=1024, phase_error=0.0, offset=0.5):
        self.lines = check_int("Lines", lines, minimum=1)
        self.phase_error = check_real("Phase error", phase_error, minimum=-0.999, maximum=0.999)
        self.offset = check_real("Offset", offset)

    @property
    def counts_per_rev(self):
        """Counts per revolution (4 per line)."""
        return 4 * self.lines

    def counts(self, angle):
        """Return the position in counts for an angle in radians."""
        return np.asarray(angle) * (self.counts_per_rev / (2 * math.pi)) + self.offset

    def count_of(self, angle):
        """Return the integer count an ideal decoder reports at an angle, relative to angle 0."""
        return np.floor(self.counts(angle)).astype(np.int64) - math.floor(self.offset)

    def levels(self, counts):
        """Return channel levels ``(a, b)`` as integer arrays for positions in counts."""
        counts = np.asarray(counts, dtype=float)
        a = (np.mod(counts - 1, 4) < 2).astype(np.int64)
        b = (np.mod(counts - 2 - self.phase_error, 4) < 2).astype(np.int64)
        return a, b

    def edges(self, profile, duration, *, resolution=0.05):
        """Return the exact times at which the outputs change along a motion.

        The motion is scanned with steps of at most ``resolution`` counts; each change found is
        then located by bisection to well below a nanosecond. A pair of edges closer together than
        ``resolution`` counts (a turnaround just past a line) may be missed, as a real decoder
        sampling that slowly would miss it.

        Parameters
        ----------
        profile : MotionProfile
            The motion.
        duration : float
            Time span from 0, in seconds.
        resolution : float
            Largest scan step, in counts.
        """
        duration = check_real("Duration", duration, positive=True)
        peak = max(profile.peak_speed * self.counts_per_rev / (2 * math.pi), 1e-9)
        n = max(2, math.ceil(duration * peak / resolution) + 1)
        times = np.linspace(0.0, duration, n)
        a, b = self.levels(self.counts(profile.position(times)))
        state = a * 2 + b
        changed = np.nonzero(np.diff(state))[0]
        lo, hi = times[changed].copy(), times[changed + 1].copy()
        before = state[changed]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            ma, mb = self.levels(self.counts(profile.position(mid)))
            same = (ma * 2 + mb) == before
            lo = np.where(same, mid, lo)
            hi = np.where(same, hi, mid)
        after = state[changed + 1]
        return EdgeList(times=hi, a=after >> 1, b=after & 1, initial=(int(a[0]), int(b[0])))

    @staticmethod
    def with_glitches(edges, *, count, width, channel="a", duration=None, seed=0):
        """Return ``edges`` with ``count`` pulses of ``width`` seconds added on one channel.

        Each glitch inverts the channel for ``width`` seconds at a uniformly random time, then
        restores it. Glitches are placed away from real edges (by at least ``width``), so they do
        not merge with them.
        """
        count = check_int("Glitch count", count, minimum=0)
        width = check_real("Glitch width", width, positive=True)
        if channel not in ("a", "b"):
            raise ValueError(f"Channel must be 'a' or 'b', not {channel!r}")
        rng = np.random.default_rng(seed)
        times = np.asarray(edges.times)
        end = duration if duration is not None else (times[-1] if len(times) else 1.0)
        starts = []
        while len(starts) < count:
            t = rng.uniform(0.0, end - width)
            near = np.abs(times - t)
            if (near.min() if len(near) else np.inf) > 2 * width and \
                    all(abs(t - s) > 3 * width for s in starts):
                starts.append(t)
        events = [(t, "edge", int(a), int(b)) for t, a, b in zip(times, edges.a, edges.b)]
        events += [(t, "on", 0, 0) for t in starts]
        events += [(t + width, "off", 0, 0) for t in starts]
        events.sort(key=lambda e: e[0])
        a, b = edges.initial
        out_t, out_a, out_b = [], [], []
        glitch = 0
        for t, kind, ea, eb in events:
            if kind == "edge":
                a, b = ea, eb
            else:
                glitch = 1 if kind == "on" else 0
            ga = a ^ glitch if channel == "a" else a
            gb = b ^ glitch if channel == "b" else b
            out_t.append(t)
            out_a.append(ga)
            out_b.append(gb)
        return EdgeList(times=np.array(out_t), a=np.array(out_a), b=np.array(out_b),
                        initial=edges.initial)


# --- Motion profiles -----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class MotionProfile:
    """A prescribed shaft motion.

    Members
    -------
    name : str
        Short description, used in reports.
    position : callable
        Angle in radians as a function of time in seconds (vectorized over numpy arrays).
    velocity : callable
        Angular velocity in rad/s as a function of time (vectorized).
    peak_speed : float
        Largest ``|velocity|`` over the profile, in rad/s.
    """
    name: str
    position: object
    velocity: object
    peak_speed: float


def constant_speed(rpm, *, angle0=0.0):
    """Return a motion at a constant speed, in RPM (negative for decreasing angle)."""
    rpm = check_real("Speed", rpm)
    w = float(rpm_to_rad_s(rpm))
    return MotionProfile(
        name=f"constant {rpm:g} rpm",
        position=lambda t: angle0 + w * np.asarray(t, dtype=float),
        velocity=lambda t: np.full_like(np.asarray(t, dtype=float), w),
        peak_speed=abs(w))


def ramp(rpm_start, rpm_end, duration):
    """Return a motion whose speed ramps linearly from ``rpm_start`` to ``rpm_end``, then holds."""
    w0 = float(rpm_to_rad_s(check_real("Start speed", rpm_start)))
    w1 = float(rpm_to_rad_s(check_real("End speed", rpm_end)))
    duration = check_real("Ramp duration", duration, positive=True)
    k = (w1 - w0) / duration

    def velocity(t):
        t = np.asarray(t, dtype=float)
        return np.where(t < duration, w0 + k * t, w1)

    def position(t):
        t = np.asarray(t, dtype=float)
        tr = np.minimum(t, duration)
        return w0 * tr + 0.5 * k * tr ** 2 + w1 * np.maximum(t - duration, 0.0)

    return MotionProfile(name=f"ramp {rpm_start:g}->{rpm_end:g} rpm", position=position,
                         velocity=velocity, peak_speed=max(abs(w0), abs(w1)))


def reversal(rpm, t_reverse):
    """Return a motion at ``rpm`` that reverses abruptly to ``-rpm`` at ``t_reverse``."""
    w = float(rpm_to_rad_s(check_real("Speed", rpm)))
    t_reverse = check_real("Reversal time", t_reverse, minimum=0.0)

    def position(t):
        t = np.asarray(t, dtype=float)
        return np.where(t < t_reverse, w * t, w * (2 * t_reverse - t))

    return MotionProfile(
        name=f"reversal at {t_reverse:g} s, {rpm:g} rpm", position=position,
        velocity=lambda t: np.where(np.asarray(t, dtype=float) < t_reverse, w, -w),
        peak_speed=abs(w))


def stop(rpm, t_stop):
    """Return a motion at ``rpm`` that stops dead at ``t_stop`` and stays at rest."""
    w = float(rpm_to_rad_s(check_real("Speed", rpm)))
    t_stop = check_real("Stop time", t_stop, minimum=0.0)
    return MotionProfile(
        name=f"stop at {t_stop:g} s from {rpm:g} rpm",
        position=lambda t: w * np.minimum(np.asarray(t, dtype=float), t_stop),
        velocity=lambda t: np.where(np.asarray(t, dtype=float) < t_stop, w, 0.0),
        peak_speed=abs(w))


def standstill(angle=0.0):
    """Return a shaft at rest at ``angle`` radians."""
    angle = check_real("Angle", angle)
    return MotionProfile(
        name="standstill",
        position=lambda t: np.full_like(np.asarray(t, dtype=float), angle),
        velocity=lambda t: np.zeros_like(np.asarray(t, dtype=float)),
        peak_speed=0.0)


def sinusoid(peak_rpm, frequency):
    """Return a slow sinusoid ``θ = A sin(2π f t)`` whose speed peaks at ``peak_rpm``.

    The speed passes through zero twice per period, at the turning points.
    """
    peak = float(rpm_to_rad_s(check_real("Peak speed", peak_rpm, positive=True)))
    frequency = check_real("Frequency", frequency, positive=True)
    w = 2 * math.pi * frequency
    amplitude = peak / w
    return MotionProfile(
        name=f"sinusoid {peak_rpm:g} rpm peak at {frequency:g} Hz",
        position=lambda t: amplitude * np.sin(w * np.asarray(t, dtype=float)),
        velocity=lambda t: peak * np.cos(w * np.asarray(t, dtype=float)),
        peak_speed=peak)
