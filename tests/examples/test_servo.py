# amaranth: UnusedElaboratable=no
"""The installed 1-axis servo example: the whole chain, composed with connect, simulated."""
from pocore.config import DEFAULT_CONFIG
from pocore.examples.servo import ServoAxis
from pocore.sim.testbench import AD7476APins, run_simulation


def test_the_servo_chain_drives_the_command_into_the_bridge():
    # At rest and with no current measured, a positive force command becomes a positive current
    # reference, and the loop drives leg A high against leg B's low side, never both switches
    # of a leg together.
    dut = ServoAxis()
    f2 = DEFAULT_CONFIG.amperes_to_lsb(0.5)
    adc = AD7476APins(DEFAULT_CONFIG.clk_hz, lambda: 3103)        # zero current
    seen = {"iref": set(), "a_on": 0, "b_low_on": 0, "b_high_on": 0, "shoot_through": 0}

    async def testbench(ctx):
        ctx.set(dut.f2, f2)
        for cycle in range(3000):
            ctx.set(dut.adc_sdo, adc.cycle(cycle, ctx.get(dut.adc_cs), ctx.get(dut.adc_sclk)))
            gates = [ctx.get(getattr(dut, f"gate_{name}")) for name in ("ah", "al", "bh", "bl")]
            seen["shoot_through"] += (gates[0] & gates[1]) | (gates[2] & gates[3])
            seen["a_on"] += gates[0]
            seen["b_high_on"] += gates[2]
            seen["b_low_on"] += gates[3]
            if cycle > 10:
                seen["iref"].add(ctx.get(dut.iref))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=DEFAULT_CONFIG.clk_hz)
    assert seen["iref"] == {f2}
    assert adc.conversions > 20                      # the PWM triggered the ADC at 200 kHz
    assert seen["shoot_through"] == 0
    assert seen["a_on"] > 0 and seen["b_low_on"] > seen["b_high_on"]
