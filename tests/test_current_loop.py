# amaranth: UnusedElaboratable=no

import dataclasses
import random

import pytest
from amaranth.hdl import Elaboratable, Fragment, Module
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore import current_loop
from pocore.current_loop import (
    DEFAULT_GAINS,
    ADCReader,
    CurrentChannel,
    CurrentLoop,
    SharedCurrentLoop,
)
from pocore.models import CurrentLoopModel
from pocore.pwm import BRIDGE_PINS
from pocore.sim.testbench import AD7476APins, AD7476ATimingError, run_simulation, strobe
from pocore.tools.bench.current import LoopScenario, simulate_float, simulate_gateware, step_metrics

# --- ADCReader ---------------------------------------------------------------------------------

def run_adc(dut, codes, *, triggers, n_cycles, zero_code=2048, sdo_stuck=None, clk_hz=24e6):
    """Drive the reader against the AD7476A model; return (samples, errors, overruns)."""
    queue = list(codes)
    model = AD7476APins(clk_hz, lambda: queue.pop(0))
    results = {"samples": [], "codes": [], "errors": 0, "overruns": 0}

    async def testbench(ctx):
        ctx.set(dut.zero_code, zero_code)
        for now in range(n_cycles):
            ctx.set(dut.trigger.strobe, int(now in triggers))
            sdo = model.cycle(now, ctx.get(dut.cs), ctx.get(dut.sclk))
            ctx.set(dut.sdo, sdo if sdo_stuck is None else sdo_stuck)
            if ctx.get(dut.sample_valid):
                results["samples"].append(ctx.get(dut.sample))
                results["codes"].append(ctx.get(dut.code))
                results["errors"] += ctx.get(dut.error)
            results["overruns"] += ctx.get(dut.overrun)
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=clk_hz)
    return results, model


@settings(max_examples=20, deadline=None)
@given(st.lists(st.integers(0, 4095), min_size=1, max_size=6), st.sampled_from([12e6, 5e6, 1e6]))
def test_adc_reads_codes_with_valid_timing(codes, sclk_hz):
    dut = ADCReader(clk_hz=24_000_000, sclk_hz=sclk_hz)
    spacing = dut.conversion_cycles + dut.quiet_cycles + 2
    triggers = {5 + k * spacing for k in range(len(codes))}
    results, model = run_adc(dut, codes, triggers=triggers, n_cycles=10 + len(codes) * spacing)
    assert results["codes"] == codes
    assert results["samples"] == [c - 2048 for c in codes]
    assert results["errors"] == 0 and results["overruns"] == 0
    assert model.conversions == len(codes)


def test_adc_sclk_and_latency():
    dut = ADCReader(clk_hz=24_000_000, sclk_hz=12e6)
    assert dut.sclk_hz == 12e6 and dut.half_period_cycles == 1
    assert ADCReader(clk_hz=24_000_000, sclk_hz=10e6).sclk_hz == 6e6   # 2 cycles per half
    assert dut.current_lsb == pytest.approx(3.3 / 4096 / 0.185)
    assert dut.conversion_cycles == 34


def test_adc_timing_violation_is_caught():
    # A reader built for a 48 MHz clock, stepped by a model that believes the clock is 100 MHz,
    # toggles SCLK at 25 MHz as far as the model can tell: the model must refuse it.
    dut = ADCReader(clk_hz=48_000_000, sclk_hz=20e6)
    with pytest.raises(AD7476ATimingError, match=r"SCLK above 20 MHz"):
        run_adc(dut, [100], triggers={3}, n_cycles=80, clk_hz=100e6)


def test_adc_stuck_high_and_overrun():
    dut = ADCReader(clk_hz=24_000_000)
    results, _ = run_adc(dut, [0, 0], triggers={5, 10, 60}, n_cycles=120, sdo_stuck=1)
    assert results["codes"] == [4095, 4095]
    assert results["errors"] == 2              # the leading zeros were not zero
    assert results["overruns"] == 1            # the trigger at cycle 10 came mid-conversion


@pytest.mark.parametrize("kwargs, error, message", [
    ({"clk_hz": 24e6, "sclk_hz": 25e6}, ValueError,
     r"^SCLK frequency must be at most 20000000\.0, not 25000000\.0$"),
    ({"clk_hz": 24e6, "sclk_hz": 15e6}, ValueError,
     r"^SCLK frequency must be at most half the clock \(1.2e\+07 Hz\), not 1.5e\+07$"),
    ({"clk_hz": 24e6, "vref": 0}, ValueError, r"^Reference voltage must be positive, not 0\.0$"),
    ({"clk_hz": 24e6, "sensitivity": "185m"}, TypeError,
     r"^Sensitivity must be a real number, not '185m'$"),
    ({"clk_hz": 24e6, "quiet_s": -1}, ValueError, r"^Quiet time must be at least 0\.0, not -1\.0$"),
])
def test_adc_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        ADCReader(**kwargs)


# --- CurrentLoop arithmetic --------------------------------------------------------------------

def run_loop(dut, rows, *, spacing=8, trip_level=(1 << 15) - 1):
    """Feed (current, iref, kp, ki, kd, kff) samples; return the duty after each."""
    duties = []

    async def testbench(ctx):
        ctx.set(dut.trip_level, trip_level)
        for current, iref, kp, ki, kd, kff in rows:
            for port, value in ((dut.sample, current), (dut.iref, iref), (dut.kp, kp),
                                (dut.ki, ki), (dut.kd, kd), (dut.kff, kff)):
                ctx.set(port, value)
            await ctx.tick()                    # the loop registers iref on the way in
            ctx.set(dut.sample_valid, 1)
            await ctx.tick()
            ctx.set(dut.sample_valid, 0)
            await ctx.tick().repeat(spacing)
            duties.append(ctx.get(dut.duty))

    run_simulation(dut, [testbench], clk_hz=1e6)
    return duties


def step_model(model, current, iref, kp, ki, kd, kff):
    """Step the model with the gains of one row."""
    return model.configure(kp=kp, ki=ki, kd=kd, kff=kff).step(current, iref)


currents = st.integers(-4096, 4095)
refs = st.integers(-32768, 32767)
gains = st.integers(0, 65535)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(currents, refs, gains, gains, gains, gains), min_size=1, max_size=12),
       st.booleans(), st.booleans())
def test_loop_matches_model(rows, small_gains, interval_sums):
    if small_gains:      # reach the unsaturated region too, where the integral matters
        rows = [(c, r // 64, kp >> 6, ki >> 8, kd >> 6, kff >> 7) for c, r, kp, ki, kd, kff in rows]
    dut = CurrentLoop(interval_sums=interval_sums)
    model = CurrentLoopModel(dut)
    assert run_loop(dut, rows) == [step_model(model, *row) for row in rows]


def test_loop_saturates_at_the_extremes():
    dut = CurrentLoop()
    rows = [(-4096, 32767, 65535, 65535, 65535, 65535)] * 3 + \
           [(4095, -32768, 65535, 65535, 65535, 65535)] * 3
    duties = run_loop(dut, rows)
    assert duties[:3] == [32767] * 3 and duties[3:] == [-32767] * 3
    model = CurrentLoopModel(dut)
    assert duties == [step_model(model, *row) for row in rows]
    assert model.integral in (CurrentLoop.INTEGRAL_LIMIT, -CurrentLoop.INTEGRAL_LIMIT)


def test_latency():
    dut = CurrentLoop()
    seen = []

    async def testbench(ctx):
        ctx.set(dut.trip_level, 1000)
        ctx.set(dut.kp, 16)
        ctx.set(dut.iref, 100)
        await ctx.tick()
        ctx.set(dut.sample_valid, 1)
        await ctx.tick()
        ctx.set(dut.sample_valid, 0)
        for _ in range(10):
            seen.append(ctx.get(dut.duty))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen.index(100) == CurrentLoop.latency - 1


def test_a_sample_during_the_arithmetic_restarts_it():
    # The first sample's duty never shows; the second's is computed from the first's error as
    # the last (ki 0: the first sample's integral step is dropped with its duty).
    dut = CurrentLoop()
    seen = []

    async def testbench(ctx):
        ctx.set(dut.trip_level, 1000)
        for port, value in ((dut.kp, 16), (dut.kd, 32), (dut.kff, 8)):
            ctx.set(port, value)
        for current, gap in ((-40, 5), (25, 0)):
            ctx.set(dut.iref, 100)
            ctx.set(dut.sample, current)
            await ctx.tick()
            ctx.set(dut.sample_valid, 1)
            await ctx.tick()
            ctx.set(dut.sample_valid, 0)
            for _ in range(gap):
                seen.append(ctx.get(dut.duty))
                await ctx.tick()
        for _ in range(CurrentLoop.latency):
            seen.append(ctx.get(dut.duty))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    model = CurrentLoopModel(dut).configure(kp=16, kd=32, kff=8)
    model.step(-40, 100)
    last = model.step(25, 100)
    assert set(seen[:-1]) == {0} and seen[-1] == last != 0


def test_over_current_trip_latches_until_cleared():
    dut = CurrentLoop()
    trace = []

    async def testbench(ctx):
        ctx.set(dut.trip_level, 500)
        ctx.set(dut.kp, 160)
        ctx.set(dut.iref, 400)
        await ctx.tick()
        for k, current in enumerate([100, 200, 600, 100, 100, 100]):
            ctx.set(dut.sample, current)
            ctx.set(dut.sample_valid, 1)
            ctx.set(dut.clear_fault, int(k == 4))
            await ctx.tick()
            ctx.set(dut.sample_valid, 0)
            ctx.set(dut.clear_fault, 0)
            before = ctx.get(dut.fault)
            await ctx.tick()
            trace.append((before, ctx.get(dut.fault)))
            await ctx.tick().repeat(7)
            trace.append((ctx.get(dut.fault), ctx.get(dut.duty)))

    run_simulation(dut, [testbench], clk_hz=1e6)
    faults = trace[0::2]
    after = trace[1::2]
    assert [f for f, _ in faults] == [0, 0, 0, 1, 0, 0]  # not yet the cycle after the sample
    assert [f for _, f in faults] == [0, 0, 1, 1, 0, 0]  # latched two cycles after it
    assert [f for f, _ in after] == [0, 0, 1, 1, 0, 0]
    assert all(d == 0 for f, d in after if f)
    assert after[0][1] == 300 * 10 and after[-1][1] > 0


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 4200), st.data())
def test_over_current_trip_matches_model(trip_level, data):
    # |i| > trip_level on both signs, at the level's edges (i = ±level, ±(level + 1)) as well as
    # anywhere; the fault after each sample is the model's, and it is cleared before the next.
    near = st.sampled_from([trip_level - 1, trip_level, trip_level + 1]).map(lambda a: max(a, 0))
    signed_near = st.tuples(near, st.booleans()).map(
        lambda p: -min(p[0], 4096) if p[1] else min(p[0], 4095))
    samples = data.draw(st.lists(st.one_of(signed_near, currents), min_size=1, max_size=6))
    dut = CurrentLoop()
    faults = []

    async def testbench(ctx):
        ctx.set(dut.trip_level, trip_level)
        for current in samples:
            ctx.set(dut.sample, current)
            ctx.set(dut.sample_valid, 1)
            await ctx.tick()
            ctx.set(dut.sample_valid, 0)
            await ctx.tick().repeat(2)          # the test is registered, then the latch
            faults.append(ctx.get(dut.fault))
            ctx.set(dut.clear_fault, 1)
            await ctx.tick()
            ctx.set(dut.clear_fault, 0)
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    model = CurrentLoopModel(dut).configure(trip_level=trip_level)
    expected = []
    for current in samples:
        model.step(current, 0)
        expected.append(int(model.fault))
        model.clear_fault()
    assert faults == expected
    assert faults == [int(abs(current) > trip_level) for current in samples]


def test_interval_accumulator():
    dut = CurrentLoop()
    out = []

    async def testbench(ctx):
        plan = [(10, 0), (20, 0), (-5, 1), (7, 0), (None, 1), (None, 1)]
        for current, step in plan:
            if current is not None:
                ctx.set(dut.sample, current)
            ctx.set(dut.sample_valid, int(current is not None))
            ctx.set(dut.step, step)
            await ctx.tick()
            ctx.set(dut.sample_valid, 0)
            ctx.set(dut.step, 0)
            if ctx.get(dut.interval_valid):
                out.append((ctx.get(dut.interval.sum), ctx.get(dut.interval.count)))

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert out == [(25, 3), (7, 1), (0, 0)]


def test_interval_sums_can_be_left_out():
    assert {"edges", "interval", "interval_valid"} <= set(CurrentLoop().signature.members)
    without = CurrentLoop(interval_sums=False)
    assert not {"edges", "interval", "interval_valid"} & set(without.signature.members)
    assert not without.interval_sums
    with pytest.raises(TypeError, match=r"^Interval sums must be a bool, not 0$"):
        CurrentLoop(interval_sums=0)


def test_gains_from_si():
    lsb = 3.3 / 4096 / 0.185
    kp, ki, kd, kff = CurrentLoop.gains_from_si(**DEFAULT_GAINS, supply_v=12.0, current_lsb=lsb,
                                                sample_hz=200e3)
    assert kp == round(12.0 * lsb * 32768 / 12 * 16)
    assert kff == round(2.2 * lsb * 32768 / 12 * 16)
    with pytest.raises(ValueError, match=r"^Gain kp of 100000 V/A is 1\.18919e\+06 duty LSBs per "
                                         r"current LSB, outside UQ12\.4 \(0 to 4095\.94\)$"):
        CurrentLoop.gains_from_si(kp_v_per_a=1e5, supply_v=12.0, current_lsb=lsb,
                                  sample_hz=200e3)


# --- Closed loop against the motor model -------------------------------------------------------

@pytest.mark.parametrize("locked", [False, True])
def test_closed_loop_step_response(locked):
    scenario = LoopScenario(locked=locked)
    gateware = step_metrics(simulate_gateware(scenario), scenario)
    reference = step_metrics(simulate_float(scenario), scenario)
    for gw, fl in zip(gateware, reference):
        assert gw["rise_time_us"] <= 50
        assert gw["overshoot_pct"] <= 10
        assert gw["steady_state_error_pct"] <= 2
        # The gateware loop behaves like the float model of the same loop.
        assert abs(gw["rise_time_us"] - fl["rise_time_us"]) <= 5
        assert abs(gw["overshoot_pct"] - fl["overshoot_pct"]) <= 8


def test_closed_loop_over_current_trips_and_stops_the_bridge():
    scenario = LoopScenario(steps=((20e-6, 2.5),), trip_a=1.0, duration_s=150e-6)
    trace = simulate_gateware(scenario)
    peak = trace["i"].max()
    assert 1.0 < peak < 1.6                   # it tripped soon after crossing the level
    assert abs(trace["i"][-1]) < 1e-3         # and the bridge is off: the current decayed


@pytest.mark.parametrize("style, locked", [("en_dir", False), ("en_dir", True),
                                           ("in_in", False), ("in_in", True)])
def test_closed_loop_step_response_of_each_bridge_style(style, locked):
    # An EN/DIR bridge turns every switch off while EN is low (fast decay through the diodes);
    # an IN/IN driver brakes between pulses (slow decay). Both meet the complementary bridge's
    # targets with their style's default gains.
    scenario = LoopScenario(style=style, locked=locked)
    for row in step_metrics(simulate_gateware(scenario), scenario):
        assert row["rise_time_us"] <= 50
        assert row["overshoot_pct"] <= 10
        assert row["steady_state_error_pct"] <= 2


def test_en_dir_without_its_integral_misses_the_current():
    # The diodes' drop between pulses, against the current, is what the EN/DIR style's larger
    # integral gain is for: with the synchronous styles' gains the current falls short.
    scenario = LoopScenario(style="en_dir", gains=DEFAULT_GAINS, steps=((50e-6, 0.5),),
                            duration_s=550e-6)
    (row,) = step_metrics(simulate_gateware(scenario), scenario)
    assert row["steady_state_error_pct"] > 4


def test_loop_scenario_checks_the_style():
    with pytest.raises(ValueError, match=r"^Bridge style must be one of complementary, en_dir, "
                                         r"in_in, not 'en-dir'$"):
        LoopScenario(style="en-dir")


def test_reverse_follows_the_sign_of_the_reference():
    # The direction an EN/DIR bridge is set to: the sign of iref at each sample, held at 0.
    dut = CurrentLoop()
    seen = []

    async def testbench(ctx):
        for iref in (5, 0, -3, 0, 0, 7):
            ctx.set(dut.iref, iref)
            await ctx.tick()
            ctx.set(dut.sample_valid, 1)
            await ctx.tick()
            ctx.set(dut.sample_valid, 0)
            await ctx.tick()
            seen.append(ctx.get(dut.reverse))

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen == [0, 0, 1, 1, 1, 0]


@pytest.mark.parametrize("supply_v", [8.0, 16.0])
def test_supply_compensation_keeps_the_step_response(supply_v):
    # The gains are set for 12 V. At 8 V the loop is a third short of its gain (slow, and a
    # steady-state error), at 16 V a third over (overshoot); with the supply read on the ADC's
    # second line and the duty scaled by it, the response is the 12 V one.
    steps, duration = ((50e-6, 0.5),), 550e-6
    nominal = LoopScenario(steps=steps, duration_s=duration, locked=True)
    (reference,) = step_metrics(simulate_gateware(nominal), nominal)
    rows = {}
    for channel in (False, True):
        scenario = dataclasses.replace(nominal, supply_v=supply_v, supply_channel=channel)
        (rows[channel],) = step_metrics(simulate_gateware(scenario), scenario)
    off, on = rows[False], rows[True]
    if supply_v < 12:
        assert off["steady_state_error_pct"] > 2 and off["rise_time_us"] > 40
    else:
        assert off["overshoot_pct"] > 10
    assert abs(on["rise_time_us"] - reference["rise_time_us"]) <= 2
    assert on["overshoot_pct"] <= 10 and on["steady_state_error_pct"] <= 2


def test_supply_compensation_needs_the_second_line():
    from pocore.current_loop import CurrentChannel
    with pytest.raises(ValueError, match=r"^Supply compensation needs the ADC's second line "
                                         r"\(adc_lines=2\)$"):
        CurrentChannel(clk_hz=24_000_000, supply_nominal=1354)


def test_adc_code_scale():
    adc = ADCReader(clk_hz=24_000_000, lines=2)
    assert adc.code_lsb_v == 3.3 / 4096
    assert adc.current_lsb == pytest.approx(adc.code_lsb_v / 0.185)


# --- SharedCurrentLoop -------------------------------------------------------------------------

def run_shared_loop(dut, schedule, *, trip_level=(1 << 15) - 1):
    """Feed each axis ``k`` the samples ``schedule[k]``, rows of (cycle, current, iref, kp, ki, kd,
    kff); return each axis's duty :attr:`~SharedCurrentLoop.worst_latency` cycles after each
    of its samples."""
    worst = dut.worst_latency
    duties = {k: [] for k in schedule}
    end = max(row[0] for rows in schedule.values() for row in rows) + worst + 1

    async def testbench(ctx):
        for k in schedule:
            ctx.set(dut.axis[k].trip_level, trip_level)
        for now in range(end):
            for k, rows in schedule.items():
                axis = dut.axis[k]
                for when, current, iref, kp, ki, kd, kff in rows:
                    if when == now + 1:        # the loop registers iref on the way in
                        for port, value in ((axis.samples.payload, current),
                                            (axis.command.iref, iref), (axis.kp, kp),
                                            (axis.ki, ki), (axis.kd, kd), (axis.kff, kff)):
                            ctx.set(port, value)
                ctx.set(axis.samples.valid, int(any(row[0] == now for row in rows)))
            await ctx.tick()
            for k, rows in schedule.items():
                if any(row[0] + worst == now + 1 for row in rows):
                    duties[k].append(ctx.get(dut.axis[k].duty))

    run_simulation(dut, [testbench], clk_hz=1e6)
    return duties


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 4), st.booleans(), st.data())
def test_shared_loop_matches_a_model_an_axis(axes, in_step, data):
    # Every axis computes what a CurrentLoop alone would, whether the axes sample together or
    # at any times at least the worst latency apart.
    dut = SharedCurrentLoop(axes=axes, interval_sums=data.draw(st.booleans()))
    worst = dut.worst_latency
    row = st.tuples(currents, refs.map(lambda r: r // 64), gains.map(lambda g: g >> 6),
                    gains.map(lambda g: g >> 8), gains.map(lambda g: g >> 6),
                    gains.map(lambda g: g >> 7))
    gaps = st.lists(st.integers(worst, worst + 30), min_size=1, max_size=4)

    def times(first, steps):
        out = [first]
        for gap in steps[1:]:
            out.append(out[-1] + gap)
        return out

    shared_times = times(1, data.draw(gaps))
    schedule = {}
    for k in range(axes):
        when = shared_times if in_step else times(data.draw(st.integers(1, worst)),
                                                  data.draw(gaps))
        rows = data.draw(st.lists(row, min_size=len(when), max_size=len(when)))
        schedule[k] = [(t, *r) for t, r in zip(when, rows)]
    duties = run_shared_loop(dut, schedule)
    for k, rows in schedule.items():
        model = CurrentLoopModel(dut)
        assert duties[k] == [step_model(model, *r[1:]) for r in rows], f"axis {k}"


def test_shared_loop_latency_of_each_axis_in_step():
    dut = SharedCurrentLoop(axes=3)
    seen = {k: [] for k in range(3)}

    async def testbench(ctx):
        for k in range(3):
            ctx.set(dut.axis[k].trip_level, 1000)
            ctx.set(dut.axis[k].kp, 16)
            ctx.set(dut.axis[k].command.iref, 100 * (k + 1))
        await ctx.tick()                          # the loop registers iref on the way in
        await strobe(ctx, [axis.samples.valid for axis in dut.axis])
        for _ in range(40):
            for k in range(3):
                seen[k].append(ctx.get(dut.axis[k].duty))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert [seen[k].index(100 * (k + 1)) + 1 for k in range(3)] == \
        [SharedCurrentLoop.latency(k) for k in range(3)] == [10, 15, 20]
    assert dut.worst_latency == 20


def test_shared_loop_keeps_each_axis_fault_and_hold():
    dut = SharedCurrentLoop(axes=2)
    seen = []

    async def testbench(ctx):
        for k in range(2):
            ctx.set(dut.axis[k].trip_level, 1000)
            ctx.set(dut.axis[k].kp, 16)
            ctx.set(dut.axis[k].command.iref, 100)
        ctx.set(dut.axis[1].samples.payload, 1001)          # over the trip level
        await ctx.tick()                          # the loop registers iref on the way in
        await strobe(ctx, [axis.samples.valid for axis in dut.axis])
        await ctx.tick().repeat(30)
        seen.append([(ctx.get(dut.axis[k].fault), ctx.get(dut.axis[k].duty)) for k in range(2)])

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen == [[(0, 100), (1, 0)]]


def duties_with_a_hold(dut, loop, rows, hold_at, *, others=()):
    """Feed ``loop`` (an interface of ``dut``) a sample of ``rows`` (current, iref, kp, ki, kd,
    kff) every 60 cycles, the ``others`` theirs in the same cycles, and raise ``loop.hold`` for
    the one cycle ``hold_at`` cycles after the second sample; return the duty 40 cycles after
    each sample."""
    duties = []
    every = [loop, *others]

    async def testbench(ctx):
        for axis in every:
            ctx.set(axis.trip_level, (1 << 15) - 1)
        for index, row in enumerate(rows):
            for axis in every:
                for port, value in zip((axis.samples.payload, axis.command.iref, axis.kp,
                                        axis.ki, axis.kd, axis.kff), row):
                    ctx.set(port, value)
            await ctx.tick()                    # the loop registers iref on the way in
            for cycle in range(60):
                for axis in every:
                    ctx.set(axis.samples.valid, int(cycle == 0))
                ctx.set(loop.hold, int(index == 1 and cycle == hold_at))
                if cycle == 40:
                    duties.append(ctx.get(loop.duty))
                await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    return duties


def assert_each_hold_acts_as_on_a_loop_alone(axis, rows):
    """Hold ``axis`` of a 2-axis shared loop for one cycle at each of 12 offsets into the second
    sample's arithmetic, and a loop alone at the same phase; assert the same duties."""
    shift = SharedCurrentLoop.latency(axis) - CurrentLoop.latency
    for hold_at in range(12):
        alone = CurrentLoop()
        expected = duties_with_a_hold(alone, alone, rows, hold_at)
        shared = SharedCurrentLoop(axes=2)
        got = duties_with_a_hold(shared, shared.axis[axis], rows, hold_at + shift,
                                 others=[shared.axis[1 - axis]])
        assert got == expected, hold_at


def outcomes_of_holds(rows, offsets):
    """The distinct duties of a loop alone held at each of ``offsets``."""
    outcomes = set()
    for at in offsets:
        alone = CurrentLoop()
        outcomes.add(tuple(duties_with_a_hold(alone, alone, rows, at)))
    return outcomes


@pytest.mark.parametrize("axis", [0, 1])
def test_a_hold_during_the_arithmetic_acts_on_an_axis_as_on_a_loop_alone(axis):
    # A hold of one cycle clears the loop's state in the middle of a sample's arithmetic, and
    # what the later phases read of it. An axis of a shared loop, whose phases come later, must
    # act as a loop alone held at the same phase, at every phase. The first sample grows the
    # integral and saturates the duty, so the second's integral step is held unless the hold
    # has cleared the saturation: both the held integral and the cleared one are read.
    rows = [(-4000, 4000, 65535, 16, 0, 0), (3900, 4000, 256, 16, 0, 0),
            (3950, 4000, 256, 16, 0, 0)]
    assert_each_hold_acts_as_on_a_loop_alone(axis, rows)
    # The hold matters: before the integral step, at it, after it, and after the duty.
    assert len(outcomes_of_holds(rows, (5, 6, 7, 30))) == 4


@pytest.mark.parametrize("axis", [0, 1])
def test_a_hold_before_the_difference_acts_on_an_axis_as_on_a_loop_alone(axis):
    # As above, with the derivative term alone: a hold clears the last error, which the
    # sample's difference reads in its first phase, and an axis of a shared loop, whose first
    # phase comes later, must read it as a loop alone held at the same phase does.
    rows = [(-1000, 1000, 0, 0, 4096, 0), (-200, 1000, 0, 0, 4096, 0),
            (100, 1000, 0, 0, 4096, 0)]
    assert_each_hold_acts_as_on_a_loop_alone(axis, rows)
    # The hold matters: held at the sample, the difference is from 0, not from the error before.
    assert len(outcomes_of_holds(rows, (0, 30))) == 2


GATES = tuple(BRIDGE_PINS["complementary"].values())


class ChannelPairs(Elaboratable):
    """Channels of ``axes`` axes twice: through one shared loop, and each with a loop of its
    own."""
    def __init__(self, axes, **kwargs):
        self.shared = SharedCurrentLoop(axes=axes)
        self.through_shared = [CurrentChannel(**kwargs, shared_loop=self.shared, axis=k)
                               for k in range(axes)]
        self.own = [CurrentChannel(**kwargs) for _ in range(axes)]

    def elaborate(self, platform):
        m = Module()
        m.submodules.shared = self.shared
        for k, channel in enumerate(self.through_shared):
            m.submodules[f"shared_{k}"] = channel
        for k, channel in enumerate(self.own):
            m.submodules[f"own_{k}"] = channel
        return m


def bridge_differences(axes, clk_hz, segments=8):
    """Run :class:`ChannelPairs` against ADC models that give both channels of an axis the same
    codes; return the cycles where the bridge pins of an axis's two channels differ."""
    dut = ChannelPairs(axes, clk_hz=clk_hz)
    rng = random.Random(axes)
    codes = [[rng.randrange(2048 - 300, 2048 + 300) for _ in range(40)] for _ in range(axes)]
    adcs = {(group, k): AD7476APins(clk_hz, iter(codes[k]).__next__)
            for group in ("shared", "own") for k in range(axes)}
    differences = []

    async def testbench(ctx):
        for group, channels in (("shared", dut.through_shared), ("own", dut.own)):
            for k, channel in enumerate(channels):
                for port, value in ((channel.kp, 1024), (channel.ki, 3), (channel.kd, 200),
                                    (channel.kff, 64), (channel.trip_level, 2000),
                                    (channel.dead_time, 2), (channel.zero_code, 2048),
                                    (channel.iref, 40 * (k + 1))):
                    ctx.set(port, value)
        for now in range(segments * dut.own[0].pwm.segment_cycles):
            for (group, k), adc in adcs.items():
                channel = (dut.through_shared if group == "shared" else dut.own)[k]
                ctx.set(channel.adc_sdo,
                        adc.cycle(now, ctx.get(channel.adc_cs), ctx.get(channel.adc_sclk)))
            await ctx.tick()
            for k in range(axes):
                shared, own = (tuple(ctx.get(getattr(channel, pin)) for pin in GATES)
                               for channel in (dut.through_shared[k], dut.own[k]))
                if shared != own:
                    differences.append((now, k, shared, own))

    run_simulation(dut, [testbench], clk_hz=clk_hz)
    assert all(adc.conversions >= segments - 1 for adc in adcs.values())
    return differences


@pytest.mark.parametrize("axes, clk_hz", [(2, 10.6e6), (8, 25e6)])
def test_channels_through_a_shared_loop_drive_the_bridges_as_their_own_loops_do(axes, clk_hz):
    # At 10.6 MHz and 100 kHz the second axis's duty comes exactly at the PWM's deadline; 25
    # MHz is the ULX3S's clock.
    if axes == 2:
        assert CurrentChannel.duty_deadline_for(clk_hz=clk_hz) == SharedCurrentLoop.latency(1)
    assert bridge_differences(axes, clk_hz) == []


def test_the_pwm_deadline_is_tight(monkeypatch):
    # A cycle less (10.4 MHz), which the channel refuses, and the second axis's bridge differs.
    monkeypatch.setattr(current_loop, "check_shared_schedule", lambda axes, deadline: None)
    assert CurrentChannel.duty_deadline_for(clk_hz=10.4e6) == SharedCurrentLoop.latency(1) - 1
    differences = bridge_differences(2, 10.4e6)
    assert differences and {k for _, k, _, _ in differences} == {1}


def test_a_shared_loop_is_refused_where_its_last_duty_misses_the_pwm():
    shared = SharedCurrentLoop(axes=3)
    with pytest.raises(ValueError, match=r"A current loop shared by 3 axes gives the last its "
                                         r"duty 20 cycles after its sample, but the PWM latches "
                                         r"the next segment's duty 15 cycles after the sample: "
                                         r"at most 2 axes fit"):
        CurrentChannel(clk_hz=10.6e6, shared_loop=shared, axis=0)
    assert CurrentChannel.duty_deadline_for(clk_hz=10.6e6) == 15
    Fragment.get(shared, None)           # the refused channels leave the loop itself unharmed


@pytest.mark.parametrize("kwargs, error, message", [
    ({"axes": 0}, ValueError, "Axes must be at least 1"),
    ({"axes": 2.0}, TypeError, "Axes must be an integer"),
    ({"axes": 2, "interval_sums": 1}, TypeError, "Interval sums must be a bool"),
])
def test_shared_loop_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        SharedCurrentLoop(**kwargs)


def test_channel_shared_loop_validation():
    shared = SharedCurrentLoop(axes=2)
    with pytest.raises(TypeError, match="Shared loop must be a SharedCurrentLoop"):
        CurrentChannel(clk_hz=24e6, shared_loop=CurrentLoop())
    with pytest.raises(ValueError, match="Axis must be at most 1"):
        CurrentChannel(clk_hz=24e6, shared_loop=shared, axis=2)
    with pytest.raises(ValueError, match=r"The shared loop's interval sums \(True\) must be the "
                                         r"channel's \(False\)"):
        CurrentChannel(clk_hz=24e6, shared_loop=shared, interval_sums=False)
    Fragment.get(shared, None)
