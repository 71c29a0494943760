import math

import numpy as np
import pytest

from pocore import plant

# --- DC motor ----------------------------------------------------------------------------------

def test_default_parameters_are_the_paper_motor_with_handle():
    p = plant.MotorParams()
    assert (p.resistance, p.inductance, p.torque_constant, p.rotor_inertia) == \
        (2.2, 0.24e-3, 23.5e-3, 1.05e-6)
    assert p.inertia == pytest.approx(1.05e-6 + 0.02 * 0.05 ** 2)
    assert p.electrical_time_constant == pytest.approx(0.109e-3, rel=1e-2)


def test_locked_rotor_current_rises_with_l_over_r():
    p = plant.MotorParams(coulomb_friction=1.0)       # friction holds the rotor at rest
    motor = plant.DCMotor(p)
    tau = p.electrical_time_constant
    motor.step(2.2, tau)
    assert motor.velocity == 0.0
    assert motor.current == pytest.approx(1.0 * (1 - math.exp(-1)), rel=1e-3)
    motor.step(2.2, 20 * tau)
    assert motor.current == pytest.approx(1.0, rel=1e-6)


def test_free_run_reaches_analytic_steady_state():
    p = plant.MotorParams()
    motor = plant.DCMotor(p, max_substep=1e-6)
    voltage = 6.0
    motor.step(voltage, 3.0)
    # Steady state: Kt (V - Ke w) / R = b w + tc.
    kt, r = p.torque_constant, p.resistance
    w = (kt * voltage / r - p.coulomb_friction) / (kt * kt / r + p.viscous_damping)
    assert motor.velocity == pytest.approx(w, rel=1e-3)
    assert motor.current == pytest.approx((voltage - kt * w) / r, rel=1e-2)


def test_stiction_and_friction_never_reverse():
    p = plant.MotorParams()
    # The coast takes 0.65 s to stop. At a substep of 1 us, a hundredth of L/R, the angle it
    # stops at is the default substep's within 1e-7, in a tenth of the time.
    motor = plant.DCMotor(p, max_substep=1e-6)
    small = 0.5 * p.coulomb_friction / p.torque_constant * p.resistance
    motor.step(small, 0.01)
    assert motor.velocity == 0.0 and motor.angle == 0.0
    motor.step(6.0, 0.05)
    assert motor.velocity > 0
    motor.step(0.0, 1.0)          # coast: back-EMF braking and friction stop it
    assert motor.velocity == 0.0


def test_energy_balance():
    # Electrical energy in = copper loss + friction loss + kinetic + magnetic energy.
    p = plant.MotorParams()
    motor = plant.DCMotor(p, max_substep=1e-7)
    dt, voltage = 1e-5, 3.0
    e_in = e_cu = e_fr = 0.0
    for _ in range(2000):
        i0, w0 = motor.current, motor.velocity
        motor.step(voltage, dt)
        i, w = 0.5 * (i0 + motor.current), 0.5 * (w0 + motor.velocity)
        e_in += voltage * i * dt
        e_cu += p.resistance * i * i * dt
        e_fr += (p.viscous_damping * w * w + p.coulomb_friction * abs(w)) * dt
    stored = 0.5 * p.inertia * motor.velocity ** 2 + 0.5 * p.inductance * motor.current ** 2
    assert e_in == pytest.approx(e_cu + e_fr + stored, rel=2e-3)


@pytest.mark.parametrize("kwargs, error, message", [
    ({"resistance": 0}, ValueError, r"^Resistance must be positive, not 0\.0$"),
    ({"inductance": "1mH"}, TypeError, r"^Inductance must be a real number, not '1mH'$"),
    ({"coulomb_friction": -1}, ValueError, r"^Coulomb friction must be at least 0\.0, not -1\.0$"),
])
def test_motor_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        plant.MotorParams(**kwargs)


def test_motor_rejects_wrong_params_type():
    with pytest.raises(TypeError, match=r"^Motor parameters must be a MotorParams, not 3$"):
        plant.DCMotor(3)


# --- Encoder -----------------------------------------------------------------------------------

def test_constant_speed_edges_are_evenly_spaced_and_legal():
    encoder = plant.QuadratureEncoder()
    rpm = 300
    edges = encoder.edges(plant.constant_speed(rpm), 0.01)
    interval = 60 / (rpm * 4096)
    assert np.allclose(np.diff(edges.times), interval, rtol=1e-6)
    assert edges.times[0] == pytest.approx(0.5 * interval, rel=1e-6)
    states = [edges.initial] + list(zip(edges.a.tolist(), edges.b.tolist()))
    gray = [(0, 0), (1, 0), (1, 1), (0, 1)]
    for before, after in zip(states, states[1:]):
        assert gray.index(after) == (gray.index(before) + 1) % 4


def test_negative_speed_reverses_sequence():
    encoder = plant.QuadratureEncoder()
    edges = encoder.edges(plant.constant_speed(-300), 0.002)
    gray = [(0, 0), (1, 0), (1, 1), (0, 1)]
    states = [edges.initial] + list(zip(edges.a.tolist(), edges.b.tolist()))
    assert all(gray.index(b) == (gray.index(a) - 1) % 4 for a, b in zip(states, states[1:]))


def test_phase_error_shifts_channel_b():
    rpm = 100
    interval = 60 / (rpm * 4096)
    ideal = plant.QuadratureEncoder().edges(plant.constant_speed(rpm), 0.005)
    skewed = plant.QuadratureEncoder(phase_error=0.25).edges(plant.constant_speed(rpm), 0.005)
    b_ideal = ideal.times[np.diff(np.concatenate([[ideal.initial[1]], ideal.b])) != 0]
    b_skew = skewed.times[np.diff(np.concatenate([[skewed.initial[1]], skewed.b])) != 0]
    assert np.allclose(b_skew[:10] - b_ideal[:10], 0.25 * interval, rtol=1e-5)


def test_count_of_matches_edges():
    encoder = plant.QuadratureEncoder()
    profile = plant.sinusoid(60, 10)
    edges = encoder.edges(profile, 0.1)
    gray = [(0, 0), (1, 0), (1, 1), (0, 1)]
    states = [edges.initial] + list(zip(edges.a.tolist(), edges.b.tolist()))
    net = sum(1 if (gray.index(b) - gray.index(a)) % 4 == 1 else -1
              for a, b in zip(states, states[1:]))
    assert net == encoder.count_of(profile.position(0.1))


def test_to_cycles_merges_same_cycle_changes():
    edges = plant.EdgeList(times=np.array([1.1e-6, 1.4e-6, 3e-6]), a=np.array([1, 0, 1]),
                           b=np.array([0, 0, 0]), initial=(0, 0))
    assert edges.to_cycles(1e6) == [(2, 0, 0), (3, 1, 0)]


def test_glitches_are_deterministic_and_restore_levels():
    encoder = plant.QuadratureEncoder()
    edges = encoder.edges(plant.constant_speed(50), 0.01)
    one = plant.QuadratureEncoder.with_glitches(edges, count=10, width=1e-7, seed=3,
                                                duration=0.01)
    two = plant.QuadratureEncoder.with_glitches(edges, count=10, width=1e-7, seed=3,
                                                duration=0.01)
    other = plant.QuadratureEncoder.with_glitches(edges, count=10, width=1e-7, seed=4,
                                                  duration=0.01)
    assert np.array_equal(one.times, two.times)
    assert not np.array_equal(one.times, other.times)
    assert len(one) == len(edges) + 20
    assert (one.a[-1], one.b[-1]) == (edges.a[-1], edges.b[-1])


@pytest.mark.parametrize("kwargs, error, message", [
    ({"lines": 0}, ValueError, r"^Lines must be at least 1, not 0$"),
    ({"lines": 10.0}, TypeError, r"^Lines must be an integer, not 10\.0$"),
    ({"phase_error": 1.0}, ValueError, r"^Phase error must be at most 0\.999, not 1\.0$"),
])
def test_encoder_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        plant.QuadratureEncoder(**kwargs)


def test_glitch_validation():
    edges = plant.QuadratureEncoder().edges(plant.constant_speed(50), 0.01)
    with pytest.raises(ValueError, match=r"^Channel must be 'a' or 'b', not 'c'$"):
        plant.QuadratureEncoder.with_glitches(edges, count=1, width=1e-7, channel="c")


# --- Motion profiles ---------------------------------------------------------------------------

@pytest.mark.parametrize("profile", [
    plant.constant_speed(120), plant.ramp(10, 300, 0.05), plant.reversal(60, 0.02),
    plant.stop(100, 0.03), plant.standstill(1.0), plant.sinusoid(30, 2.0),
])
def test_profile_velocity_is_derivative_of_position(profile):
    t = np.linspace(0.001, 0.099, 500)
    h = 1e-7
    numeric = (profile.position(t + h) - profile.position(t - h)) / (2 * h)
    # Away from the corners of piecewise profiles the two agree.
    mask = np.ones_like(t, dtype=bool)
    for corner in (0.02, 0.03, 0.05):
        mask &= np.abs(t - corner) > 1e-6
    assert np.allclose(numeric[mask], profile.velocity(t)[mask], rtol=1e-5, atol=1e-6)
    assert np.max(np.abs(profile.velocity(t))) <= profile.peak_speed * (1 + 1e-9)


def test_sinusoid_passes_through_zero():
    profile = plant.sinusoid(60, 10)
    assert profile.velocity(0.025) == pytest.approx(0, abs=1e-9)
    assert profile.peak_speed == pytest.approx(plant.rpm_to_rad_s(60))


def test_unit_conversions():
    assert plant.rpm_to_rad_s(60) == pytest.approx(2 * math.pi)
    assert plant.rad_s_to_rpm(2 * math.pi) == pytest.approx(60)
