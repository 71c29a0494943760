"""The contact metrics, on synthetic traces whose bounces, settling and chatter are known."""

import dataclasses
import math
import re

import numpy as np
import pytest

from pocore.plant.contact import RECORDED, ContactScenario, contact_metrics, highpass

SCENARIO = ContactScenario(approach_s=0.1, press_s=0.1, hold_s=0.3, withdraw_s=0.4)
COUNT = SCENARIO.core.count_rad
DT = 1e-4


def traces(penetration_counts, *, iref=None, velocity=None):
    """Traces of a run whose penetration (counts) is ``penetration_counts(t)``."""
    t = np.arange(0, SCENARIO.duration_s, DT)
    angle = SCENARIO.wall_angle + penetration_counts(t) * COUNT
    out = {key: np.zeros_like(t) for key in RECORDED}
    out.update(t=t, angle=angle, velocity=np.gradient(angle, DT) if velocity is None else
               velocity(t), iref=np.zeros_like(t) if iref is None else iref(t))
    return out


def test_bounces_count_exits_beyond_two_counts():
    # In at 0.15 s; out to -3 counts twice and to -1.5 counts once (dithering, not a bounce),
    # then in for good.
    def penetration(t):
        p = np.where(t < 0.15, -20.0, 5.0)
        for start, depth in ((0.17, -3.0), (0.19, -1.5), (0.21, -3.0)):
            p = np.where((t >= start) & (t < start + 0.005), depth, p)
        return p
    metrics = contact_metrics(SCENARIO, traces(penetration))
    assert metrics["bounces"] == 2


def test_settle_and_hold_figures():
    # First contact at 0.12 s, then a decaying oscillation of 6 counts about 4 counts deep:
    # it stays within 2 counts of its final mean once 6·exp(-(t - 0.12)/0.05) < 2.
    def penetration(t):
        inside = 4 + 6 * np.exp(-(t - 0.12) / 0.05) * np.cos(2 * math.pi * 40 * (t - 0.12))
        return np.where(t < 0.12, -10 + (t / 0.12) * 10, inside)
    metrics = contact_metrics(SCENARIO, traces(penetration))
    expected_ms = 0.05 * math.log(3) * 1e3
    assert metrics["settle_ms"] == pytest.approx(expected_ms, abs=13)   # within a half period
    assert metrics["hold_position_pp_counts"] < 2 * 6 * math.exp(-(0.4 - 0.12) / 0.05)
    assert metrics["bounces"] == 0
    # The hold (from 0.2 s) sees the tail: two reversals per 40 Hz period while the swing
    # exceeds a count, until 6·exp(-(t - 0.12)/0.05) = 0.5 at 0.244 s: about 3.5.
    assert 3 <= metrics["oscillations"] <= 4


def test_never_touching_has_no_settling_time():
    metrics = contact_metrics(SCENARIO, traces(lambda t: -10 + 0 * t))
    assert metrics["settle_ms"] is None and metrics["bounces"] == 0


def test_force_chatter_is_the_rms_above_100_hz():
    # A slow force (2 Hz) and a 0.1 A buzz at 1 kHz: the chatter is the buzz's RMS.
    def iref(t):
        return 0.5 * np.sin(2 * math.pi * 2 * t) + 0.1 * np.sin(2 * math.pi * 1000 * t)
    metrics = contact_metrics(SCENARIO, traces(lambda t: 3 + 0 * t, iref=iref))
    assert metrics["force_chatter_a"] == pytest.approx(0.1 / math.sqrt(2), rel=0.02)
    quiet = contact_metrics(SCENARIO, traces(lambda t: 3 + 0 * t,
                                             iref=lambda t: 0.5 * np.sin(2 * math.pi * 2 * t)))
    assert quiet["force_chatter_a"] < 1e-3


def test_highpass_response():
    t = np.arange(0, 1, DT)
    for frequency, gain in ((1000, 1.0), (100, 0.5), (10, 1e-4)):
        out = highpass(np.sin(2 * math.pi * frequency * t), 1 / DT, 100)
        amplitude = np.sqrt(2 * np.mean(out[2000:-2000] ** 2))
        assert amplitude == pytest.approx(gain, rel=0.05, abs=2e-5)


def test_free_drag_of_a_damper():
    # Free motion before contact at 0.15 s with iref = -b·ω/Kt: the drag at 1 rad/s is b.
    b = 2e-3
    kt = SCENARIO.core.kt_n_m_per_a

    def velocity(t):
        return 0.3 + np.sin(2 * math.pi * 5 * t)
    run = traces(lambda t: np.where(t < 0.15, -30.0, 2.0), velocity=velocity)
    run["iref"] = np.where(run["t"] < 0.15, -b * velocity(run["t"]) / kt, -0.3)
    assert contact_metrics(SCENARIO, run)["free_drag_mnm"] == pytest.approx(b * 1e3, rel=1e-6)


def test_metrics_refuse_a_run_that_is_not_a_whole_contact():
    run = traces(lambda t: 3 + 0 * t)
    del run["po"], run["damping"]
    with pytest.raises(ValueError, match=re.escape(
            "The run has no 'po', 'damping' trace: the contact metrics need every one of t, "
            "angle, velocity, true_energy, po, pc, iref, current, damping")):
        contact_metrics(SCENARIO, run)
    run = traces(lambda t: 3 + 0 * t)
    run["iref"] = run["iref"][:-1]
    with pytest.raises(ValueError, match="The run's traces differ in length: .*'iref': 10999"):
        contact_metrics(SCENARIO, run)
    # Cut at 0.5 s, before the withdrawal's end at 0.9 s.
    short = {name: trace[:5000] for name, trace in traces(lambda t: 3 + 0 * t).items()}
    with pytest.raises(ValueError, match=re.escape(
            "The run's traces end at 0.4999 s, before the withdrawal ends at 0.9 s: the contact "
            "metrics need the whole contact")):
        contact_metrics(SCENARIO, short)
    # The whole contact, to the withdrawal's last sample, is taken.
    whole = {name: trace[:9000] for name, trace in traces(lambda t: 3 + 0 * t).items()}
    assert contact_metrics(SCENARIO, whole)["bounces"] == 0


def test_grasps():
    firm = SCENARIO.with_grasp("firm")
    assert (firm.grasp_stiffness, firm.coulomb_friction) == (0.3, 2e-4)
    assert dataclasses.replace(firm, **{"grasp_stiffness": 0.05, "coulomb_friction": 0.1e-3}) \
        == SCENARIO.with_grasp("light")
    with pytest.raises(ValueError, match="Grasp must be one of 'light', 'firm', not 'loose'"):
        SCENARIO.with_grasp("loose")


def test_po_dead_band_in_current_lsbs():
    lsb = SCENARIO.core.current_lsb
    assert SCENARIO.po_deadband_lsb == 1
    assert dataclasses.replace(SCENARIO, po_deadband_a=0.0).po_deadband_lsb == 0
    assert dataclasses.replace(SCENARIO, po_deadband_a=3.4 * lsb).po_deadband_lsb == 3
    # A negative dead band is refused with the scenario; one beyond the register when used.
    with pytest.raises(ValueError, match=r"^The scenario's po_deadband_a must be at least 0\.0, "
                                         r"not -0\.01$"):
        dataclasses.replace(SCENARIO, po_deadband_a=-0.01)
    with pytest.raises(ValueError, match=r"The PO's dead band must be 0 to 32767 current LSBs "
                                         r"\(0\.004\d+ A each\), not 200 A \(\d+ LSBs\)"):
        dataclasses.replace(SCENARIO, po_deadband_a=200).po_deadband_lsb


@pytest.mark.parametrize("field, value", [("hold_s", -0.1), ("rest_s", math.nan),
                                          ("approach_s", "0.1")])
def test_scenario_rejects_a_bad_duration(field, value):
    with pytest.raises(ValueError, match=rf"^The scenario's {field} must be a duration of 0 s "
                                         rf"or more, not {re.escape(repr(value))}$"):
        ContactScenario(**{field: value})
    assert ContactScenario(rest_s=0.0).duration_s == pytest.approx(
        ContactScenario().duration_s - 0.2)


@pytest.mark.parametrize("field, value, error, message", [
    ("wall_over_limit", -1, ValueError, "wall_over_limit must be positive, not -1.0"),
    ("wall_over_limit", 0, ValueError, "wall_over_limit must be positive, not 0.0"),
    ("viscous_damping", 0.0, ValueError, "viscous_damping must be positive, not 0.0"),
    ("coulomb_friction", -1e-4, ValueError, "coulomb_friction must be at least 0.0, not -0.0001"),
    ("hall_noise_v", math.inf, ValueError, "hall_noise_v must be finite, not inf"),
    ("wall_damping", "0", TypeError, "wall_damping must be a real number, not '0'"),
    ("damping_release_ms", 256, ValueError, "damping_release_ms must be at most 255, not 256"),
    ("seed", -3, ValueError, "seed must be at least 0, not -3"),
    ("seed", 1.0, TypeError, "seed must be an integer, not 1.0"),
])
def test_scenario_rejects_a_bad_number(field, value, error, message):
    with pytest.raises(error, match=rf"^The scenario's {re.escape(message)}$"):
        ContactScenario(**{field: value})
    # The wall's virtual damping and the launch velocity may be negative; frictions may be 0.
    ContactScenario(wall_damping=-1e-4, launch_velocity=-1.0, coulomb_friction=0.0)
