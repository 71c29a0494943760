# amaranth: UnusedElaboratable=no
"""A core of several axes: a bank of registers and a datapath per axis, but one current loop, behind
one host link."""
import pytest

from pocore.config import CoreConfig
from pocore.pwm import BRIDGE_PINS
from pocore.regs import ALL_AXES, check_read_response, encode_read, encode_write
from pocore.sim.testbench import AD7476APins, SPIMasterPins, run_simulation
from pocore.top import FAULT_BITS, Top, check_axes, telemetry_span, unpack_telemetry

CLK_HZ = 12_000_000


class AxesHost:
    """Register access to a simulated Top of several axes, by axis."""
    def __init__(self, dut):
        self.map, self.axes = dut.register_map, dut.axes
        self.spi = SPIMasterPins(dut.host_cs_n, dut.host_sclk, dut.host_mosi, dut.host_miso)

    async def write(self, ctx, name, value, axis=0):
        address, register = self.map[name]
        data = (value & ((1 << 8 * register.size) - 1)).to_bytes(register.size, "little")
        await self.spi.frame(ctx, encode_write(address, data, axis=axis))

    async def read(self, ctx, name, axis=0):
        address, register = self.map[name]
        reply = await self.spi.frame(ctx, encode_read(address, register.size, axis=axis,
                                                      axes=self.axes))
        data = check_read_response(address, register.size, reply, axis=axis, axes=self.axes)
        return [int.from_bytes(data[k:k + register.size], "little")
                for k in range(0, len(data), register.size)]

    async def telemetry(self, ctx):
        """Every axis's telemetry, in one burst."""
        start, length = telemetry_span(self.map)
        reply = await self.spi.frame(ctx, encode_read(start, length, axis=ALL_AXES,
                                                      axes=self.axes))
        data = check_read_response(start, length, reply, axis=ALL_AXES, axes=self.axes)
        return [unpack_telemetry(self.map, data[k:k + length])
                for k in range(0, len(data), length)]


def simulate(body, *, axes=2, adc_codes=None):
    """Run ``body(ctx, dut, host, log)`` against a Top of ``axes`` axes whose ADCs read
    ``adc_codes``, one per axis (default: the zero code); return the log."""
    dut = Top(CoreConfig(clk_hz=CLK_HZ), axes=axes)
    host = AxesHost(dut)
    adc_codes = adc_codes or [3103] * axes
    adcs = [AD7476APins(CLK_HZ, lambda code=code: code) for code in adc_codes]
    log = {"adc_lines_differ": 0}

    async def adc_pins(ctx):
        now = 0
        while True:
            lines = [(ctx.get(dut.adc_cs[k]), ctx.get(dut.adc_sclk[k])) for k in range(axes)]
            log["adc_lines_differ"] += len(set(lines)) > 1
            for k, (cs, sclk) in enumerate(lines):
                ctx.set(dut.adc_sdo[k], adcs[k].cycle(now, cs, sclk))
            now += 1
            await ctx.tick()

    async def testbench(ctx):
        await body(ctx, dut, host, log)

    run_simulation(dut, [testbench], clk_hz=CLK_HZ, background=[adc_pins])
    return log


def bridge_on(ctx, dut, axis):
    return any(ctx.get(getattr(dut, pin)[axis]) for pin in BRIDGE_PINS[dut.bridge_style].values())


def test_each_axis_has_its_registers_and_one_burst_reads_them_all():
    async def body(ctx, dut, host, log):
        log["axis_count"] = await host.read(ctx, "axis_count")
        await host.write(ctx, "watchdog_ms", 0, axis=ALL_AXES)
        await host.write(ctx, "f2", 50, axis=0)
        await host.write(ctx, "f2", -70, axis=1)
        await host.write(ctx, "kp", 1000, axis=1)
        log["kp"] = await host.read(ctx, "kp", axis=ALL_AXES)
        log["watchdog_ms"] = await host.read(ctx, "watchdog_ms", axis=ALL_AXES)
        await ctx.tick().repeat(1500)
        log["telemetry"] = await host.telemetry(ctx)
        log["on"] = [bridge_on(ctx, dut, axis) for axis in range(2)]

    log = simulate(body, adc_codes=[3103, 3203])
    assert log["axis_count"] == [2]
    assert log["kp"][1] == 1000 and log["kp"][0] != 1000
    assert log["watchdog_ms"] == [0, 0]
    first, second = log["telemetry"]
    assert (first["iref"], second["iref"]) == (50, -70)          # no PC without motion
    assert (first["current"], second["current"]) == (0, 100)     # each axis its own ADC
    assert first["sample_count"] > 5 and second["sample_count"] > 5
    assert log["on"] == [True, True]
    # Every axis's ADC chip select and clock are the same in every cycle, so one PmodAD1 can
    # serve two axes (D0 and D1) from axis 0's CS and SCLK.
    assert log["adc_lines_differ"] == 0


def test_a_fault_turns_off_its_axis_only_and_the_global_off_every_axis():
    async def body(ctx, dut, host, log):
        await host.write(ctx, "watchdog_ms", 0, axis=ALL_AXES)
        await ctx.tick().repeat(100)
        log["on_before"] = [bridge_on(ctx, dut, axis) for axis in range(2)]
        ctx.set(dut.enc_a[1], 1)
        ctx.set(dut.enc_b[1], 1)                   # both channels at once: illegal, on axis 1
        await ctx.tick().repeat(200)
        log["faults"] = await host.read(ctx, "faults", axis=ALL_AXES)
        log["on_fault"] = [bridge_on(ctx, dut, axis) for axis in range(2)]
        await host.write(ctx, "global_off", 1)
        await ctx.tick().repeat(200)
        log["on_off"] = [bridge_on(ctx, dut, axis) for axis in range(2)]
        log["faults_off"] = await host.read(ctx, "faults", axis=ALL_AXES)
        await host.write(ctx, "global_off", 0, axis=1)   # shared: any axis's bank writes it
        await host.write(ctx, "faults", 1 << FAULT_BITS["encoder"], axis=1)
        await ctx.tick().repeat(200)
        log["on_after"] = [bridge_on(ctx, dut, axis) for axis in range(2)]

    log = simulate(body)
    # A fault leaves its axis's ADC in lockstep with the others, as does the global off, so
    # the axis that lends its CS and SCLK to a shared converter may fault without harm.
    assert log["adc_lines_differ"] == 0
    assert log["on_before"] == [True, True]
    assert log["faults"] == [0, 1 << FAULT_BITS["encoder"]]
    assert log["on_fault"] == [True, False]
    assert log["on_off"] == [False, False]
    assert log["faults_off"] == [0, 1 << FAULT_BITS["encoder"]]  # the off sets no fault
    assert log["on_after"] == [True, True]


def test_a_core_of_one_axis_keeps_its_ports_and_map():
    one, two = Top(), Top(axes=2)
    assert one.register_map.markdown() == two.register_map.markdown()
    assert not isinstance(one.enc_a, list) and len(two.enc_a) == 2
    assert not isinstance(two.host_cs_n, list)


@pytest.mark.parametrize("options, error, message", [
    ({"axes": 0}, ValueError, r"^Axes must be at least 1, not 0$"),
    ({"axes": 16}, ValueError, r"^Axes must be at most 15, not 16$"),
    ({"axes": 2.0}, TypeError, r"^Axes must be an integer, not 2\.0$"),
    ({"axes": 2, "supply_channel": True}, ValueError,
     r"^The supply channel is for a core of one axis, not 2: the ADC's second line carries "
     r"the second axis's current$"),
])
def test_axes_validation(options, error, message):
    with pytest.raises(error, match=message):
        Top(**options)


def test_the_shared_current_loop_bounds_the_axes():
    # 24 MHz and 100 kHz: 82 cycles from a sample to the PWM's latch, 10 + 5 * 14 for 15 axes.
    # The ULX3S's 25 MHz halves the ADC's clock: 54 cycles, 9 axes.
    assert check_axes(15) == 15 and check_axes(9, CoreConfig(clk_hz=25_000_000)) == 9
    with pytest.raises(ValueError, match=r"^A current loop shared by 10 axes gives the last its "
                                         r"duty 55 cycles after its sample, but the PWM latches "
                                         r"the next segment's duty 54 cycles after the sample: "
                                         r"at most 9 axes fit"):
        Top(CoreConfig(clk_hz=25_000_000), axes=10)
