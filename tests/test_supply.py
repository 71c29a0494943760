# amaranth: UnusedElaboratable=no
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore.models import SupplyCompensationModel
from pocore.sim.testbench import run_simulation
from pocore.supply import SupplyCompensation

NOMINAL = 1354                                    # 12 V at the default divider


def run(dut, readings, duties):
    """Give each reading, wait for its gain, then apply the duties; return (gain, outputs)."""
    out = []

    async def testbench(ctx):
        for vbus, duty in zip(readings, duties):
            ctx.set(dut.vbus, vbus)
            ctx.set(dut.vbus_valid, 1)
            await ctx.tick()
            ctx.set(dut.vbus_valid, 0)
            await ctx.tick().repeat(dut.latency)
            ctx.set(dut.duty, duty)
            await ctx.tick()
            out.append((ctx.get(dut.gain), ctx.get(dut.compensated)))

    run_simulation(dut, [testbench], clk_hz=1e6)
    return out


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 4095), st.integers(-32768, 32767)), min_size=1,
                max_size=6))
def test_compensation_matches_the_model(cases):
    dut = SupplyCompensation(nominal=NOMINAL)
    model = SupplyCompensationModel(dut)
    got = run(dut, [v for v, _ in cases], [d for _, d in cases])
    expected = []
    for vbus, duty in cases:
        model.step(vbus)
        expected.append((model.gain, model.compensate(duty)))
    assert got == expected


def test_the_gain_is_the_nominal_over_the_supply():
    dut = SupplyCompensation(nominal=NOMINAL)
    # At the nominal supply 1.0; at 9 V (3/4) the duty is raised by 4/3; below a quarter, 4.
    (at_12, at_9, at_2) = run(dut, [NOMINAL, 1015, 200], [12000, 12000, 12000])
    assert at_12 == (16384, 12000)
    assert at_9[0] == NOMINAL * 16384 // 1015 and at_9[1] == pytest.approx(16000, abs=20)
    assert at_2 == (SupplyCompensation.GAIN_LIMIT, 32767)     # saturated


def test_the_gain_lands_after_the_stated_latency():
    dut = SupplyCompensation(nominal=NOMINAL)
    seen = []

    async def testbench(ctx):
        ctx.set(dut.vbus, NOMINAL // 2)
        ctx.set(dut.vbus_valid, 1)
        await ctx.tick()
        ctx.set(dut.vbus_valid, 0)
        for _ in range(dut.latency + 2):
            seen.append(ctx.get(dut.gain))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=1e6)
    # `seen[k]` is k + 1 cycles after the strobe's cycle.
    assert seen.index(2 * 16384) + 1 == dut.latency


def test_nominal_is_checked():
    with pytest.raises(ValueError, match=r"^Nominal supply code must be at most 4095, not 4096$"):
        SupplyCompensation(nominal=4096)
