# amaranth: UnusedElaboratable=no
import pytest

from pocore.config import CoreConfig
from pocore.damping import DampingMode
from pocore.models import LowPassModel
from pocore.po_pc import EnergySource
from pocore.pwm import BRIDGE_PINS
from pocore.regs import check_read_response, encode_read, encode_write
from pocore.sim.testbench import AD7476APins, SPIMasterPins, run_simulation
from pocore.tmethod import QuadratureDecoder
from pocore.top import (
    FAULT_BITS,
    FEATURE_FLAGS,
    STATUS_BITS,
    VELOCITY_FRAC_BITS,
    Top,
    Watchdog,
    register_map,
    telemetry_span,
    unpack_telemetry,
)

CLK_HZ = 12_000_000


class Host:
    """Register-level access to a simulated Top through its SPI pins."""
    def __init__(self, dut):
        self.map = dut.register_map
        self.spi = SPIMasterPins(dut.host_cs_n, dut.host_sclk, dut.host_mosi, dut.host_miso)

    async def write(self, ctx, name, value):
        address, register = self.map[name]
        await self.spi.frame(ctx, encode_write(
            address, (value & ((1 << 8 * register.size) - 1)).to_bytes(register.size, "little")))

    async def read(self, ctx, name):
        address, register = self.map[name]
        reply = await self.spi.frame(ctx, encode_read(address, register.size))
        return int.from_bytes(check_read_response(address, register.size, reply), "little")

    async def telemetry(self, ctx):
        start, length = telemetry_span(self.map)
        reply = await self.spi.frame(ctx, encode_read(start, length))
        return unpack_telemetry(self.map, check_read_response(start, length, reply))


def simulate(body, *, sdo_stuck=None, adc_code=3103, supply=None, **top_options):
    """Run ``body(ctx, dut, host, log)`` against a Top whose ADC reads ``adc_code``; with
    ``supply`` (a dict whose ``"code"`` the body may change), the core has the supply channel
    and its second ADC reads that code, conversion by conversion."""
    if supply is not None:
        top_options["supply_channel"] = True
    dut = Top(CoreConfig(clk_hz=CLK_HZ), **top_options)
    host = Host(dut)
    adc = AD7476APins(CLK_HZ, lambda: adc_code)
    second = AD7476APins(CLK_HZ, lambda: supply["code"]) if supply is not None else None
    log = {}

    async def adc_pins(ctx):
        now = 0
        while True:
            cs, sclk = ctx.get(dut.adc_cs), ctx.get(dut.adc_sclk)
            sdo = adc.cycle(now, cs, sclk)
            ctx.set(dut.adc_sdo, sdo if sdo_stuck is None else sdo_stuck)
            if second is not None:
                ctx.set(dut.adc_sdo1, second.cycle(now, cs, sclk))
            now += 1
            await ctx.tick()

    async def testbench(ctx):
        await body(ctx, dut, host, log)

    run_simulation(dut, [testbench], clk_hz=CLK_HZ, background=[adc_pins])
    return log


def bridge_off(ctx, dut):
    return not any(ctx.get(getattr(dut, pin)) for pin in BRIDGE_PINS[dut.bridge_style].values())


def test_register_map_and_telemetry():
    rm = register_map()
    start, length = telemetry_span(rm)
    assert length <= 64 and rm["sample_count"][0] == start

    async def body(ctx, dut, host, log):
        log["id"] = await host.read(ctx, "id")
        await host.write(ctx, "f2", 50)
        await host.write(ctx, "kp", 1000)
        log["kp"] = await host.read(ctx, "kp")
        await ctx.tick().repeat(2000)
        log["telemetry"] = await host.telemetry(ctx)
        log["faults"] = await host.read(ctx, "faults")
        log["bridge_on"] = not bridge_off(ctx, dut)

    log = simulate(body)
    assert log["id"] == 0x504F and log["kp"] == 1000
    assert log["faults"] == 0 and log["bridge_on"]
    telemetry = log["telemetry"]
    assert telemetry["iref"] == 50                      # no PC without motion
    assert telemetry["current"] == 0                    # the ADC reads the zero code
    assert telemetry["sample_count"] > 10


def test_watchdog_timing_fault_and_recovery():
    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 1)
        await host.write(ctx, "f2", 20)
        written = 0
        for cycle in range(CLK_HZ // 1000 * 2):
            if bridge_off(ctx, dut):
                log["off_after"] = cycle - written
                break
            await ctx.tick()
        log["status"] = await host.read(ctx, "status")
        log["faults"] = await host.read(ctx, "faults")
        log["f2_seen"] = (await host.telemetry(ctx))["iref"]
        await host.write(ctx, "faults", 0xFF)             # not enough: the watchdog still holds
        log["still_off"] = bridge_off(ctx, dut)
        await host.write(ctx, "f2", 20)
        await host.write(ctx, "faults", 0xFF)
        await ctx.tick().repeat(200)
        log["recovered"] = not bridge_off(ctx, dut)

    log = simulate(body)
    # Off within the watchdog time plus 100 µs of the write (the write's frame ends a few
    # cycles before the count starts).
    assert CLK_HZ // 1000 - 200 <= log["off_after"] <= CLK_HZ // 1000 + CLK_HZ // 10_000
    assert log["faults"] & (1 << FAULT_BITS["watchdog"])
    assert log["status"] & (1 << STATUS_BITS["watchdog_expired"])
    assert log["f2_seen"] == 0                            # the command was forced to 0
    assert log["still_off"] and log["recovered"]


def test_encoder_fault_latches_until_cleared():
    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 0)
        await ctx.tick().repeat(100)
        log["on_before"] = not bridge_off(ctx, dut)
        ctx.set(dut.enc_a, 1)
        ctx.set(dut.enc_b, 1)                             # both channels at once: illegal
        await ctx.tick().repeat(40)
        log["off"] = bridge_off(ctx, dut)
        log["faults"] = await host.read(ctx, "faults")
        await ctx.tick().repeat(500)
        log["still_off"] = bridge_off(ctx, dut)
        await host.write(ctx, "faults", 1 << FAULT_BITS["encoder"])
        await ctx.tick().repeat(200)
        log["recovered"] = not bridge_off(ctx, dut)

    log = simulate(body)
    assert log["on_before"] and log["off"] and log["still_off"] and log["recovered"]
    assert log["faults"] == 1 << FAULT_BITS["encoder"]


def test_encoder_line_fault_and_index():
    # A differential encoder with an index: the lines complementary while the encoder turns
    # forward through the index, then the A pair cut (both lines high): the bridge is off
    # within the line filter and 2 µs, and stays off until the host clears the fault.
    async def body(ctx, dut, host, log):
        for line in (dut.enc_a_n, dut.enc_b_n, dut.enc_z_n):    # sound lines from the start
            ctx.set(line, 1)
        await host.write(ctx, "watchdog_ms", 0)
        for k in range(9):
            a, b = (k + 1) // 2 % 2, k // 2 % 2 if k else 0
            ctx.set(dut.enc_a, a)
            ctx.set(dut.enc_a_n, 1 - a)
            ctx.set(dut.enc_b, b)
            ctx.set(dut.enc_b_n, 1 - b)
            await ctx.tick().repeat(100)
            ctx.set(dut.enc_z, k == 6)                    # inside count 6
            ctx.set(dut.enc_z_n, k != 6)
            await ctx.tick().repeat(50)
            ctx.set(dut.enc_z, 0)
            ctx.set(dut.enc_z_n, 1)
            await ctx.tick().repeat(50)
        log["faults_before"] = await host.read(ctx, "faults")
        log["index_position"] = await host.read(ctx, "index_position")
        log["status"] = await host.read(ctx, "status")
        log["position"] = (await host.telemetry(ctx))["position"]
        log["on_before"] = not bridge_off(ctx, dut)
        ctx.set(dut.enc_a, 1)
        ctx.set(dut.enc_a_n, 1)
        for cycle in range(200):
            if bridge_off(ctx, dut):
                log["off_after"] = cycle
                break
            await ctx.tick()
        log["faults"] = await host.read(ctx, "faults")
        ctx.set(dut.enc_a_n, 0)                           # the cable mended
        await ctx.tick().repeat(200)
        log["still_off"] = bridge_off(ctx, dut)
        await host.write(ctx, "faults", 1 << FAULT_BITS["encoder_line"])
        await ctx.tick().repeat(200)
        log["recovered"] = not bridge_off(ctx, dut)

    log = simulate(body, differential_encoder=True, encoder_index=True)
    assert log["faults_before"] == 0 and log["on_before"]
    assert log["index_position"] == 6 and log["position"] == 8
    assert log["status"] & (1 << STATUS_BITS["index_seen"])
    assert log["off_after"] <= QuadratureDecoder(differential=True).line_fault_latency + \
        2e-6 * CLK_HZ
    assert log["faults"] == 1 << FAULT_BITS["encoder_line"]
    assert log["still_off"] and log["recovered"]


def test_adc_failure_is_a_fault():
    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 0)
        await ctx.tick().repeat(300)
        log["faults"] = await host.read(ctx, "faults")
        log["off"] = bridge_off(ctx, dut)

    log = simulate(body, sdo_stuck=1)
    assert log["faults"] & (1 << FAULT_BITS["adc"]) and log["off"]


def test_the_filtered_source_charges_the_low_pass_of_the_core_s_samples():
    # The ADC reads +100 LSBs throughout; after about 1.5 ms two counts forward, the PC off:
    # the second edge charges the low-pass of the samples taken by then, at most a few samples
    # before the edge shows in `sample_count`.
    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 0)
        await host.write(ctx, "control", EnergySource.FILTERED.value << 1)   # the PC off
        await ctx.tick().repeat(18_000)
        for a, b in ((1, 0), (1, 1)):                  # two counts forward
            ctx.set(dut.enc_a, a)
            ctx.set(dut.enc_b, b)
            await ctx.tick().repeat(300)
        log["po"] = await host.read(ctx, "po")
        log["samples"] = await host.read(ctx, "sample_count")

    log = simulate(body, adc_code=3203, filtered_source=True)
    po = register_map()["po"][1].decode(log["po"])
    # Every possible count of samples from 40 before the read: the edge came 300 cycles (2.5
    # samples at 12 MHz) and a read's frame before it.
    outputs = set()
    low_pass = LowPassModel()
    for count in range(log["samples"]):
        low_pass.sample(100)
        if count >= log["samples"] - 40:
            outputs.add(low_pass.output)
    assert 30 < -po < 100 and -po in outputs


@pytest.mark.parametrize("included", [True, False])
def test_options(included):
    # The encoder turns forward at one count per 300 cycles for 1.25 ms, long enough for a 1 ms
    # M window and an M/T window to close; every estimator sees it, unless it is left out, and
    # the damper, engaged always, pushes back. The core without the mean source runs as well.
    async def body(ctx, dut, host, log):
        await host.write(ctx, "b_inj", 4_000)
        await host.write(ctx, "damping_mode", DampingMode.ALWAYS.value)
        for k in range(50):
            ctx.set(dut.enc_a, (k + 1) // 2 % 2)
            ctx.set(dut.enc_b, k // 2 % 2 if k else 0)
            await ctx.tick().repeat(300)
        log["telemetry"] = await host.telemetry(ctx)
        log["features"] = await host.read(ctx, "features")

    log = simulate(body, m_method=included, mt_method=included, mean_source=included,
                   damping=included)
    telemetry = log["telemetry"]
    # The features register names what the core has: here the four blocks or none of them.
    optional = ("m_method", "mt_method", "mean_source", "damping")
    assert log["features"] == (sum(1 << FEATURE_FLAGS.bits[name] for name in optional)
                               if included else 0)
    assert telemetry["position"] > 30 and telemetry["velocity"] > 0
    assert (telemetry["velocity_mt"] > 0) == included
    assert (telemetry["velocity_m"] > 0) == included
    # 4,000 * speed / 2**16 current LSBs against the motion, within the limit. The burst
    # captures `damping` after `velocity`, and the estimate decays after the last count, so
    # the damping read is at most that of the velocity read.
    speed = telemetry["velocity"] >> VELOCITY_FRAC_BITS
    if included:
        assert -(4_000 * speed >> 16) <= telemetry["damping"] < 0
    else:
        assert telemetry["damping"] == 0


def test_validation():
    with pytest.raises(ValueError, match=r"^Clock frequency must be positive, not 0\.0$"):
        Top(CoreConfig(clk_hz=0))
    with pytest.raises(TypeError, match=r"^Configuration must be a CoreConfig, not 24000000$"):
        Top(24_000_000)
    with pytest.raises(TypeError, match=r"^M/T method must be a bool, not 1$"):
        Top(mt_method=1)
    with pytest.raises(TypeError, match=r"^Mean source must be a bool, not 0$"):
        Top(mean_source=0)
    with pytest.raises(TypeError, match=r"^M method must be a bool, not 1$"):
        Top(m_method=1)
    with pytest.raises(TypeError, match=r"^Damping must be a bool, not None$"):
        Top(damping=None)


def test_watchdog_expires_without_kicks_and_can_be_disabled():
    dut = Watchdog(clk_hz=10_000)                 # 10 cycles a millisecond
    seen = []

    async def testbench(ctx):
        ctx.set(dut.limit_ms, 3)
        for cycle in range(80):
            ctx.set(dut.kick, int(cycle == 40))
            ctx.set(dut.limit_ms, 0 if cycle >= 75 else 3)
            seen.append(ctx.get(dut.expired))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=10_000)
    first = seen.index(1)
    assert 20 <= first <= 31                       # 3 ms after reset, to within one
    assert seen[41] == 0 and seen.index(1, 41) - 40 in range(21, 32)
    assert seen[-1] == 0                           # disabled
    with pytest.raises(ValueError, match=r"^The watchdog counts milliseconds: its clock must be "
                                         r"at least 1000 Hz, not 999$"):
        Watchdog(clk_hz=999)


def shortest_leg_gap(trace):
    """Fewest cycles leg A had both switches off between one switch and the other."""
    gaps, off, last = [], 0, None
    for high, low in trace:
        on = "high" if high else "low" if low else None
        if on is None:
            off += 1
            continue
        if last is not None and on != last:
            gaps.append(off)
        off, last = 0, on
    return min(gaps)


def test_dead_time_below_the_floor_uses_the_floor_and_says_so():
    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 0)
        for name, value in (("kp", 0), ("ki", 0), ("kd", 0), ("kff", 3146)):
            await host.write(ctx, name, value)          # a duty of about 0.3 for f2 = 50
        await host.write(ctx, "f2", 50)
        for dead_time in (5, 30):
            await host.write(ctx, "dead_time", dead_time)
            log[dead_time, "status"] = await host.read(ctx, "status")
            log[dead_time, "readback"] = await host.read(ctx, "dead_time")
            trace = []
            for _ in range(600):
                trace.append((ctx.get(dut.gate_ah), ctx.get(dut.gate_al)))
                await ctx.tick()
            log[dead_time, "gap"] = shortest_leg_gap(trace)

    log = simulate(body, dead_time_floor=20)
    floored = 1 << STATUS_BITS["dead_time_floored"]
    assert log[5, "status"] & floored and log[5, "readback"] == 5
    assert log[5, "gap"] == 21                          # the floor's 20, plus the leg's cycle
    assert not log[30, "status"] & floored
    assert log[30, "gap"] == 31


def test_dead_time_floor_sets_the_reset_value_and_is_checked():
    assert Top(CoreConfig(clk_hz=CLK_HZ)).register_map["dead_time"][1].reset == 12
    assert Top(CoreConfig(clk_hz=CLK_HZ), dead_time_floor=30).register_map["dead_time"][1] \
        .reset == 30
    with pytest.raises(ValueError, match=r"^Dead time floor must be at most 63, not 64$"):
        Top(dead_time_floor=64)
    with pytest.raises(TypeError, match=r"^Dead time floor must be an integer, not 1\.5$"):
        Top(dead_time_floor=1.5)


def test_en_dir_core_resets_its_styles_integral_gain():
    from pocore.current_loop import STYLE_GAINS, CurrentLoop
    config = CoreConfig(clk_hz=CLK_HZ)
    top = Top(config, bridge_style="en_dir")
    ki = CurrentLoop.gains_from_si(**STYLE_GAINS["en_dir"], supply_v=config.supply_v,
                                   current_lsb=config.current_lsb, sample_hz=config.loop_hz)[1]
    assert top.register_map["ki"][1].reset == ki > Top(config).register_map["ki"][1].reset
    assert {"hb_en", "hb_dir"} <= set(top.signature.members)
    assert not {"gate_ah", "hb_in1"} & set(top.signature.members)


@pytest.mark.parametrize("fault, volts", [("under_voltage", 6.0), ("over_voltage", 18.0)])
def test_supply_fault_turns_the_bridge_off_and_holds_until_cleared(fault, volts):
    # A sag below uv_level (9 V after reset) or regenerative braking pumping the supply above
    # ov_level (15 V): off within 10 µs of the sample that sees it (CS falling, where the
    # AD7476A samples), and back on only when the host clears the fault with the supply back.
    config = CoreConfig(clk_hz=CLK_HZ)
    supply = {"code": config.volts_to_vbus_code(12.0)}

    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 0)
        await host.write(ctx, "f2", 50)
        await ctx.tick().repeat(300)
        log["vbus"] = await host.read(ctx, "vbus")
        log["on_before"] = not bridge_off(ctx, dut)
        supply["code"] = config.volts_to_vbus_code(volts)
        # The next conversion samples the new supply as CS falls.
        while not ctx.get(dut.adc_cs):
            await ctx.tick()
        while ctx.get(dut.adc_cs):
            await ctx.tick()
        for cycle in range(CLK_HZ // 100_000):            # 10 µs
            if bridge_off(ctx, dut):
                log["off_after"] = cycle
                break
            await ctx.tick()
        log["faults"] = await host.read(ctx, "faults")
        await host.write(ctx, "faults", 0xFF)             # the supply is still out of range
        await ctx.tick().repeat(200)
        log["still_off"] = bridge_off(ctx, dut)
        supply["code"] = config.volts_to_vbus_code(12.0)
        await ctx.tick().repeat(200)
        log["off_until_cleared"] = bridge_off(ctx, dut)
        await host.write(ctx, "faults", 0xFF)
        await ctx.tick().repeat(200)
        log["recovered"] = not bridge_off(ctx, dut)

    log = simulate(body, supply=supply)
    assert log["vbus"] == config.volts_to_vbus_code(12.0) == 1354
    assert log["on_before"]
    # The frame's 16 SCLK periods (2 cycles each here), then a register stage and the fault.
    assert "off_after" in log and log["off_after"] <= 40
    assert log["faults"] == 1 << FAULT_BITS[fault]
    assert log["still_off"] and log["off_until_cleared"] and log["recovered"]


def test_supply_levels_reset_from_the_nominal_supply():
    config = CoreConfig(clk_hz=CLK_HZ)
    rm = register_map(config)
    assert rm["uv_level"][1].reset == config.volts_to_vbus_code(9.0)
    assert rm["ov_level"][1].reset == config.volts_to_vbus_code(15.0)
    assert config.vbus_lsb_v == pytest.approx(3.3 / 4096 * 11)
    assert "adc_sdo1" not in Top(config).signature.members
    with pytest.raises(ValueError, match=r"^Supply divider must be at least 1\.0, not 0\.5$"):
        CoreConfig(supply_divider=0.5)
