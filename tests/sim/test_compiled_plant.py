"""The closed loop's compiled plant against the Python reference: one plant step bit for bit over
random states, and whole closed-loop runs trace for trace."""

import ctypes
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore.plant.contact import ContactPlant, ContactScenario
from pocore.regs import MAX_AXES
from pocore.sim.closedloop import HapticLoop, core_library
from pocore.sim.compiled_plant import (
    BAD_AXES,
    FIELDS,
    PlantParams,
    PlantState,
    declarations,
    load_state,
    plant_library,
    plant_params,
    store_state,
)
from pocore.sim.cxxrtl import CxxrtlSimulation, default_cache_dir

#: A whole contact in 40 ms: the device alone, launched at the wall at 2 rad/s from 0.01 rad
#: before it, goes in at about 5 ms and bounces out by about 30 ms.
BOUNCE = ContactScenario(launch_velocity=2.0)
BOUNCE_S = 0.04
#: A contact of the hand, its phases short: in at about 50 ms, out by about 230 ms.
BRIEF = ContactScenario(approach_s=0.02, press_s=0.02, hold_s=0.04, withdraw_s=0.02)
BRIEF_S = 0.25

_STATE = ("angle", "velocity", "current", "hand_angle", "hand_velocity", "true_energy")


def _plant_state(plant):
    return tuple(getattr(plant, name) for name in _STATE) + (plant.hall.filtered,)


def _finite(low, high):
    return st.floats(low, high, allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(angle=_finite(0.1, 0.3), velocity=st.one_of(st.just(0.0), _finite(-20, 20)),
       current=st.one_of(st.just(0.0), _finite(-3, 3)), hand=_finite(-0.05, 0.05),
       hand_velocity=_finite(-5, 5), filtered=_finite(-3, 3), voltage=_finite(-13, 13),
       t=_finite(0, 1.3), cycles=st.integers(1, 120), stop_at_zero=st.booleans(),
       launched=st.booleans(), grasp=st.sampled_from(["light", "firm"]))
def test_one_step_is_the_python_plants_bit_for_bit(angle, velocity, current, hand,
                                                    hand_velocity, filtered, voltage, t, cycles,
                                                    stop_at_zero, launched, grasp):
    scenario = BRIEF.with_grasp(grasp)
    if launched:
        scenario = dataclasses.replace(scenario, launch_velocity=2.0)
    plant = ContactPlant(scenario, 5e-6)
    plant.angle, plant.velocity, plant.current = angle, velocity, current
    plant.hand_angle, plant.hand_velocity = angle + hand, hand_velocity
    plant.hall.filtered = filtered
    dt = cycles / scenario.clk_hz
    params = plant_params(plant, supply=12.0, diode_drop=0.7)
    state = PlantState()
    load_state(state, plant)
    plant_library(default_cache_dir()).pocore_plant_step(params, state, t, voltage,
                                                         stop_at_zero, dt)
    plant.step(t, voltage, stop_at_zero=stop_at_zero, dt=dt)
    compiled = ContactPlant(scenario, 5e-6)
    store_state(state, compiled)
    assert _plant_state(compiled) == _plant_state(plant)


@pytest.mark.parametrize("axes", [0, MAX_AXES + 1])
def test_a_run_of_no_axes_or_too_many_runs_nothing_and_says_so(axes):
    # The loop checks its axes before it calls; the library checks them again before it touches
    # a pointer, and its answer cannot be mistaken for a count of periods run.
    rows = ctypes.c_uint64(7)
    library = plant_library(default_cache_dir())
    run = library.pocore_contact_run(None, None, axes, None, None, 10, -1, None,
                                     ctypes.byref(rows))
    assert run == BAD_AXES and rows.value == 7
    assert library.pocore_gateware_run(None, axes, 10) == BAD_AXES


def test_declarations_come_from_the_ctypes_structures():
    text = declarations()
    for structure, name in ((PlantParams, "Params"), (PlantState, "State")):
        assert f"struct {name} {{" in text
        for field, _ in structure._fields_:
            assert f" {field};" in text or f" {field}[" in text
    assert f"F_{FIELDS[-1].replace('.', '_')} = {len(FIELDS) - 1}" in text


def _run(scenario, condition, plant_step, duration_s, *, faults=()):
    """Run ``scenario`` for ``duration_s``, applying ``faults`` (``(time_s, apply)`` pairs) on
    the way; return the traces and the loop."""
    loop = HapticLoop(scenario, condition, plant_step=plant_step, record_every=1)
    loop.configure()
    for at_s, apply in faults:
        loop.advance(round(at_s / loop.period_s) - loop.periods)
        apply(loop)
    loop.advance(round(duration_s / loop.period_s) - loop.periods)
    return {key: np.array(value) for key, value in loop.records.items()}, loop


def _same_runs(scenario, condition, duration_s):
    """Run ``scenario`` (or a list of them, one an axis of one core) with either plant step;
    check that every axis's run is a whole contact and the same, trace for trace."""
    runs = {step: _run(scenario, condition, step, duration_s)[1]
            for step in ("python", "compiled")}
    reference, loop = runs["python"], runs["compiled"]
    assert loop.gateware_s > 0 and reference.gateware_s == 0
    for axis, expected in zip(loop._axes, reference._axes, strict=True):
        traces = {key: np.array(value) for key, value in axis.records.items()}
        # The run is a whole contact: the device goes into the wall and comes out again.
        inside = traces["angle"] > axis.scenario.wall_angle
        assert inside.any() and not inside[-1], axis.index
        assert len(traces["t"]) >= round(duration_s / loop.period_s)
        for key, value in expected.records.items():
            assert np.array_equal(traces[key], np.array(value)), (axis.index, key)
        assert _plant_state(axis.plant) == _plant_state(expected.plant)
        assert axis.outputs == expected.outputs
    assert loop.sim.cycles == reference.sim.cycles
    return loop


@pytest.mark.parametrize("condition", ["gateware+damping", "software"])
def test_a_wall_bounce_is_the_python_plants_bit_for_bit(condition):
    _same_runs(BOUNCE, condition, BOUNCE_S)


def test_two_axes_are_the_python_plants_bit_for_bit():
    # Two bounces through one core of two axes, the second launched faster with other noise:
    # one compiled call steps both plants, and each axis's traces are the Python plants'.
    second = dataclasses.replace(BOUNCE, launch_velocity=3.0, seed=BOUNCE.seed + 1)
    loop = _same_runs([BOUNCE, second], "gateware+damping", BOUNCE_S)
    # The two axes ran contacts of their own.
    first, other = (axis.records["angle"] for axis in loop._axes)
    assert first != other


@pytest.mark.slow
def test_the_hands_whole_contact_is_the_python_plants_bit_for_bit():
    _same_runs(BRIEF, "gateware+damping", BRIEF_S)


def test_faults_reach_the_compiled_plant():
    # A supply dip (above the under-voltage level, which would stop the run), an ADC code held
    # near a rail and a shorted winding, each from a time within the run: with all three, the
    # same traces as the Python plant's; and each one changes the compiled run from its time
    # on, and not before.
    winding = (0.05, 2e-6)
    faults = [(0.006, lambda loop: setattr(loop, "supply", 10.0)),
              (0.012, lambda loop: setattr(loop, "adc_override", 3000)),
              (0.018, lambda loop: loop.plant.set_winding(*winding))]
    python, _ = _run(BOUNCE, "gateware", "python", 0.024, faults=faults)
    compiled = [_run(BOUNCE, "gateware", "compiled", 0.024, faults=faults[:k])[0]
                for k in range(len(faults) + 1)]
    for key in python:
        assert np.array_equal(python[key], compiled[-1][key]), key
    for (at_s, _), without, with_it in zip(faults, compiled, compiled[1:]):
        before = without["t"] <= at_s
        assert np.array_equal(without["current"][before], with_it["current"][before])
        assert not np.array_equal(without["current"], with_it["current"])


def test_compiled_plant_needs_cxxrtl():
    with pytest.raises(ValueError, match=r"Plant step must be one of python, compiled, not "
                                         r"'fortran'"):
        HapticLoop(BOUNCE, "off", plant_step="fortran")
    with pytest.raises(ValueError, match=r"The compiled plant runs only on the cxxrtl backend"):
        HapticLoop(BOUNCE, "off", backend="amaranth", plant_step="compiled")


def test_a_process_converts_each_loop_core_once():
    first = core_library(BOUNCE.core, mean_source=True)
    messages = []
    assert core_library(BOUNCE.core, mean_source=True, log=messages.append) == first
    assert messages == ["loop_core: converted earlier in this process"]
    with pytest.raises(TypeError, match=r"A CxxrtlSimulation needs a design or a library"):
        CxxrtlSimulation(None)


def test_an_equal_configuration_written_otherwise_finds_the_index(monkeypatch):
    # A new process (here: the process's own table emptied) finds the core by its index, with
    # the configuration's carrier written as an int rather than a float, and converts nothing.
    first = core_library(BOUNCE.core, mean_source=True)
    monkeypatch.setattr("pocore.sim.closedloop._CORE_LIBRARIES", {})
    config = dataclasses.replace(BOUNCE.core, pwm_hz=int(BOUNCE.core.pwm_hz))
    assert repr(config) != repr(BOUNCE.core)
    messages = []
    assert core_library(config, mean_source=True, log=messages.append) == first
    assert messages == [f"loop_core: compiled before, found in the cache ({default_cache_dir()})"]
