# amaranth: UnusedElaboratable=no
"""The example user design: it imports pocore blocks into its own component."""

import pytest

from pocore import plant
from pocore.examples import velocity_brake
from pocore.sim.testbench import drive_encoder, run_simulation


@pytest.mark.parametrize("rpm", [10, -10])
def test_brake_pushes_against_the_motion(rpm):
    example = velocity_brake
    # The brake's duty follows the velocity in counts/s and its PWM period is 240 cycles at any
    # clock, so a clock of 4.8 MHz, not the iCEBreaker's 12, runs the same duty in fewer cycles.
    # EN's share of the 2,000 cycles watched moves with where they start in a PWM period: 0.651
    # here, 0.680 at 12 MHz.
    clk_hz = 4_800_000
    dut = example.VelocityBrake(clk_hz=clk_hz)
    duration = 4 * 60 / (abs(rpm) * 4096)
    edges = plant.QuadratureEncoder().edges(plant.constant_speed(rpm), duration)
    seen = {"en": 0, "dir": set(), "velocity": 0}

    async def watch(ctx):
        await ctx.tick().repeat(int(0.8 * duration * clk_hz))
        for _ in range(2000):
            seen["en"] += ctx.get(dut.en)
            seen["dir"].add(ctx.get(dut.dir))
            seen["velocity"] = ctx.get(dut.velocity)
            await ctx.tick()

    run_simulation(dut, [drive_encoder(dut.a, dut.b, edges.to_cycles(clk_hz),
                                       initial=edges.initial), watch], clk_hz=clk_hz)
    assert seen["velocity"] * rpm > 0                   # it measures the motion
    assert seen["dir"] == {1 if rpm > 0 else 0}         # and drives against it
    # At a third of the supply or so: EN pulses (1 + 1/3) / 2 of the time in fast decay.
    assert 0.6 < seen["en"] / 2000 < 0.75


def test_board_design_elaborates_for_the_icebreaker(tmp_path):
    from amaranth_boards.icebreaker import ICEBreakerPlatform
    example = velocity_brake
    plan = ICEBreakerPlatform().prepare(example.ICEBreakerBrake())
    files = plan.files
    assert any(name.endswith(".pcf") for name in files)
    pcf = next(content for name, content in files.items() if name.endswith(".pcf"))
    assert "hb5_0__en" in pcf
