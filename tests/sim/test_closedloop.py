# amaranth: UnusedElaboratable=no
import dataclasses

import numpy as np
import pytest
from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from pocore.current_loop import ADCReader
from pocore.plant.contact import ContactScenario
from pocore.regs import encode_read, encode_write
from pocore.sim.closedloop import HapticLoop, core_library, layout_fields
from pocore.sim.compiled_plant import CompiledEmulators, unpack_fields
from pocore.sim.cxxrtl import CxxrtlSimulation, default_cache_dir
from pocore.sim.emulators import ADCEmulator, EncoderEmulator, SPIMasterEmulator
from pocore.sim.fastloop import run_contact
from pocore.sim.harness import INJECT_BITS, HapticHarness, HarnessOutputs
from pocore.sim.testbench import AD7476APins, run_simulation
from pocore.tools.demo import (
    ENERGY_EPSILON_MJ,
    contact_bounded,
    run_conditions,
    sweep_report,
    sweep_row,
)
from pocore.top import register_map, telemetry_span

#: A short contact: approach, press, hold and a slow withdrawal, then 20 ms at rest, in 0.72 s;
#: wall at 5x K_lim.
SHORT = ContactScenario(approach_s=0.1, press_s=0.1, hold_s=0.3, withdraw_s=0.2, rest_s=0.02)


class _ADCPair(wiring.Component):
    def __init__(self):
        super().__init__({"trigger": In(1), "code_in": In(12), "code": Out(12), "cs": Out(1),
                          "sclk": Out(1), "sdo": Out(1), "valid": Out(1)})

    def elaborate(self, platform):
        m = Module()
        m.submodules.reader = reader = ADCReader(clk_hz=24_000_000)
        m.submodules.adc = adc = ADCEmulator()
        m.d.comb += [reader.trigger.strobe.eq(self.trigger), adc.code.eq(self.code_in),
                     adc.cs.eq(reader.cs), adc.sclk.eq(reader.sclk), reader.sdo.eq(adc.sdo),
                     self.code.eq(reader.code), self.cs.eq(reader.cs),
                     self.sclk.eq(reader.sclk), self.sdo.eq(adc.sdo),
                     self.valid.eq(reader.sample_valid)]
        return m


def test_adc_pin_model_matches_the_testbench_model():
    # The gateware ADC model shows the same SDO as the timing-checking testbench model in every
    # cycle, and the reader gets each code back.
    dut = _ADCPair()
    codes = [0, 4095, 0xA5A, 3103, 1]
    read, mismatches = [], []

    async def testbench(ctx):
        pending = list(codes)
        model = AD7476APins(24_000_000, lambda: pending[0])
        for cycle in range(len(codes) * 60):
            ctx.set(dut.trigger, cycle % 60 == 5)
            ctx.set(dut.code_in, pending[0] if pending else 0)
            expected = model.cycle(cycle, ctx.get(dut.cs), ctx.get(dut.sclk))
            if ctx.get(dut.sdo) != expected:
                mismatches.append(cycle)
            if ctx.get(dut.valid):
                read.append(ctx.get(dut.code))
                pending.pop(0)
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=24_000_000)
    assert mismatches == []
    assert read == codes


def test_encoder_pin_model_moves_after_the_delay_then_every_spacing():
    dut = EncoderEmulator(spacing=8)
    trace = []

    async def testbench(ctx):
        ctx.set(dut.target, 3)
        ctx.set(dut.delay, 10)
        for _ in range(60):
            await ctx.tick()
            trace.append((ctx.get(dut.position), ctx.get(dut.a), ctx.get(dut.b)))
        ctx.set(dut.target, 1)
        ctx.set(dut.delay, 0)
        for _ in range(30):
            await ctx.tick()
            trace.append((ctx.get(dut.position), ctx.get(dut.a), ctx.get(dut.b)))

    run_simulation(dut, [testbench], clk_hz=24_000_000)
    positions = [p for p, _, _ in trace]
    changes = [k for k in range(1, len(positions)) if positions[k] != positions[k - 1]]
    # The target is seen in the first cycle, the delay counts down, then a count per 8 cycles.
    assert changes[:3] == [11, 19, 27]
    assert positions[59] == 3 and positions[-1] == 1
    gray = {0: (0, 0), 1: (1, 0), 2: (1, 1), 3: (0, 1)}
    assert all((a, b) == gray[p % 4] for p, a, b in trace)


@pytest.mark.parametrize("data, bits", [(b"\xa5\x0f\x81", 24), (b"\xc3\x3c", 13),
                                        (bytes(range(1, 9)), 64)])
def test_spi_master_model_clocks_the_frame_out_and_back_in(data, bits):
    # MISO looped back to MOSI: the bits received are the first `bits` bits of the frame. MOSI
    # changes only while SCLK is low, CS is low over the frame, and `served` takes the request
    # after the stated cycles.
    dut = SPIMasterEmulator(max_bytes=8)
    trace = []

    async def testbench(ctx):
        ctx.set(dut.tx, dut.pack_frame(data))
        ctx.set(dut.bits, bits)
        ctx.set(dut.request, 1)
        for _ in range(dut.frame_cycles(bits) + 4):
            ctx.set(dut.miso, ctx.get(dut.mosi))
            trace.append((ctx.get(dut.cs_n), ctx.get(dut.sclk), ctx.get(dut.mosi),
                          ctx.get(dut.served)))
            await ctx.tick()
        trace.append(ctx.get(dut.rx))

    run_simulation(dut, [testbench], clk_hz=24_000_000)
    rx = trace.pop()
    sent = int.from_bytes(data.ljust(8, b"\0"), "big") >> (64 - bits)
    assert rx == sent
    served = [k for k, (*_, done) in enumerate(trace) if done == 1]
    assert served[0] == dut.frame_cycles(bits)
    rising = [k for k in range(1, len(trace)) if trace[k][1] and not trace[k - 1][1]]
    assert len(rising) == bits and all(trace[k][0] == 0 for k in rising)
    # The bit on MOSI at each rising edge, MSB first.
    assert [trace[k][2] for k in rising] == [(sent >> (bits - 1 - n)) & 1 for n in range(bits)]
    assert all(trace[k][2] == trace[k - 1][2] for k in range(1, len(trace)) if trace[k][1])


def _emulator_stimulus(cycle):
    """The harness's inputs in ``cycle`` of the emulators' comparison: the ADC's code and the
    supply's moving, the encoder sent forward, back and forward again with delays, and each pin
    fault in turn."""
    faults = list(INJECT_BITS.values())
    fault = faults[(cycle // 400) % len(faults)] if 1600 <= cycle < 1600 + 400 * len(faults) \
        else None
    # About 0 A and 12 V (3103 and 1354 codes), not to trip the core's current or supply
    # faults before the pin faults.
    return {"adc_code": 3090 + 7 * (cycle // 120) % 40, "vbus_code": 1345 + cycle // 240,
            "enc_target": [0, 5, 2, -3, 4][(cycle // 700) % 5],
            "enc_delay": (cycle // 700) * 13 % 120,
            "inject": 0 if fault is None else 1 << fault}


def test_compiled_emulators_are_the_harness_cycle_for_cycle():
    # The harness in gateware on the Amaranth simulator against the loop's core through CXXRTL
    # with the compiled emulators at its pins: the same inputs, two host frames (a telemetry
    # burst, then a write cut inside a byte) and every pin fault; every input pin of the core
    # and every output of the harness equal after every cycle, and the bytes received equal.
    config, cycles = SHORT.core, 4400
    harness = HapticHarness(config, mean_source=True, supply_channel=True)
    host = harness.host
    f2 = register_map(config)["f2"][0]
    frames = {60: (encode_write(f2, (400).to_bytes(2, "little")), None),
              400: (encode_read(*telemetry_span(register_map(config))), None),
              3600: (encode_write(f2, b"\x12\x34"), 29)}
    pins = ("adc_sdo", "adc_sdo1", "enc_a", "enc_a_n", "enc_b", "enc_b_n", "host_cs_n",
            "host_sclk", "host_mosi", "host_miso", "adc_cs", "adc_sclk", "gate_ah", "gate_bl")
    outputs = layout_fields(HarnessOutputs())
    expected, received = [], []

    async def testbench(ctx):
        request = 0
        for cycle in range(cycles):
            for name, value in _emulator_stimulus(cycle).items():
                ctx.set(getattr(harness.inputs, name), value)
            if cycle in frames:
                data, bits = frames[cycle]
                request += 1
                ctx.set(harness.spi_tx, host.pack_frame(data))
                ctx.set(harness.inputs.spi_bits, bits or 8 * len(data))
                ctx.set(harness.inputs.spi_request, request)
            await ctx.tick()
            expected.append(({name: ctx.get(getattr(harness.top, name)) for name in pins},
                             unpack_fields(ctx.get(harness.outputs.as_value()), outputs)))
            if cycle + 1 in frames or cycle + 1 == cycles:
                received.append(ctx.get(harness.spi_rx))

    run_simulation(harness, [testbench], clk_hz=config.clk_hz)
    sim = CxxrtlSimulation(None, library=core_library(config, mean_source=True,
                                                      supply_channel=True))
    emulators = CompiledEmulators(sim, axes=1, max_bytes=host.max_bytes, supply_channel=True,
                                  cache_dir=default_cache_dir())
    got, got_received, request = [], [], 0
    for cycle in range(cycles):
        for name, value in _emulator_stimulus(cycle).items():
            setattr(emulators.axes[0], name, value)
        if cycle in frames:
            data, bits = frames[cycle]
            request += 1
            emulators.send(host.pack_frame(data), bits or 8 * len(data), request)
        emulators.run(1)
        got.append(({name: sim.get(name) for name in pins}, emulators.outputs(0)))
        if cycle + 1 in frames or cycle + 1 == cycles:
            got_received.append(emulators.received())
    for cycle, (want, have) in enumerate(zip(expected, got, strict=True)):
        assert have == want, f"cycle {cycle}"
    assert got_received == received
    # The run did exercise every emulator and fault.
    assert {row[1]["spi_served"] for row in expected} == {0, 1, 2, 3}
    assert len({row[0]["adc_sdo1"] for row in expected}) == 2
    assert len({(row[0]["enc_a"], row[0]["enc_b"]) for row in expected}) == 4
    assert any(row[0]["enc_a"] and row[0]["enc_a_n"] for row in expected)      # A pair open
    assert expected[-1][1]["probe.faults"] != 0
    # f2 = 400 LSBs with the sensor at 0 A: the loop drives leg A, switching it both ways.
    assert expected[1599][1]["on_cycles.0"] > 0 and expected[1599][1]["on_cycles.1"] > 0


def test_encoder_pin_model_rejects_a_bad_spacing():
    with pytest.raises(ValueError, match=r"Spacing must be at most 255, not 256"):
        EncoderEmulator(spacing=256)
    with pytest.raises(ValueError, match=r"Largest frame must be at least 1, not 0"):
        SPIMasterEmulator(max_bytes=0)


def test_the_loop_is_the_same_on_both_backends():
    # The same configuration frames, telemetry burst, f2 write and 30 loop periods, on the
    # Amaranth simulator and through CXXRTL: every output of the harness equal in every period
    # (its emulators in gateware on the one, compiled on the other), and the host's telemetry
    # (which passed its CRC) equal.
    runs = {}
    for backend in ("amaranth", "cxxrtl"):
        loop = HapticLoop(SHORT, "gateware", backend=backend, record_every=1,
                          plant_step="python")
        words = []
        original = loop.step

        def step(original=original, words=words, loop=loop):
            original()
            words.append(loop.outputs)

        loop.step = step
        loop.configure()
        loop.host_period()
        telemetry = loop.device.telemetry()
        for _ in range(30):
            loop.step()
        runs[backend] = (words, telemetry.raw, loop.plant.current)
    assert len(runs["amaranth"][0]) > 60
    assert runs["amaranth"] == runs["cxxrtl"]


def test_loop_rejects_bad_arguments():
    with pytest.raises(ValueError, match=r"Condition must be one of off, software, gateware, "
                                         r"damping, gateware\+damping, not 'both'"):
        HapticLoop(SHORT, "both")
    with pytest.raises(ValueError, match=r"Damping mode must be one of off, always, contact, "
                                         r"not 'reserve'"):
        HapticLoop(dataclasses.replace(SHORT, damping_mode="reserve"), "damping")
    with pytest.raises(ValueError,
                       match=r"Backend must be one of cxxrtl, amaranth, not 'iverilog'"):
        HapticLoop(SHORT, "off", backend="iverilog")
    with pytest.raises(ValueError, match=r"Energy source must be one of edge, mean, reference, "
                                         r"filtered, not 'psychic'"):
        HapticLoop(dataclasses.replace(SHORT, source="psychic"), "off")
    with pytest.raises(ValueError, match=r"^VCD start must be at least 0\.0, not -0\.1$"):
        HapticLoop(SHORT, "off", vcd=("x.vcd", -0.1, 1e-3))
    with pytest.raises(ValueError, match=r"^VCD length must be positive, not 0\.0$"):
        HapticLoop(SHORT, "off", vcd=("x.vcd", 0.0, 0))
    with pytest.raises(ValueError, match=r"Workers must be at least 1, not 0"):
        run_conditions({}, workers=0)
    loop = HapticLoop(SHORT, "off")
    with pytest.raises(ValueError, match=r"^Duration must be positive, not -1\.0$"):
        loop.run(duration_s=-1)
    with pytest.raises(TypeError, match=r"^Duration must be a real number, not '1'$"):
        loop.run(duration_s="1")
    assert loop.periods == 0                   # refused before a period ran


def test_a_run_in_two_parts_is_one_run():
    # The second call carries on from the first: no restart, and no second configuration,
    # whose write of f2 = 0 would take the wall away in the middle of the press.
    whole = HapticLoop(SHORT, "gateware").run(duration_s=0.19)
    loop = HapticLoop(SHORT, "gateware")
    first = loop.run(duration_s=0.18)
    assert len(first["t"]) == round(len(whole["t"]) * 18 / 19)
    assert first["iref"][-1] != 0                      # in contact where it stopped
    parts = loop.run(duration_s=0.19)
    assert loop.run(duration_s=0.185)["t"].tolist() == parts["t"].tolist()   # already there
    for key in ("t", "angle", "iref", "po", "true_energy"):
        assert parts[key].tolist() == whole[key].tolist(), key


def test_configure_writes_the_observers_dead_band():
    for deadband_a, lsbs in ((0.0, 0), (0.005, 1), (0.013, 3)):
        loop = HapticLoop(dataclasses.replace(SHORT, po_deadband_a=deadband_a), "gateware")
        loop.configure()
        assert loop.device.read("deadband") == lsbs


def test_a_cap_beyond_its_register_is_refused_not_clamped():
    # 15 bits of 4.35 mA: 142.7 A. Both loops refuse more, where they once wrote the largest
    # value.
    message = r"^pc_cap_a of 200 A does not fit its 15-bit register: 0 to 142\.7 A at 4\.35 mA " \
        r"per LSB$"
    scenario = dataclasses.replace(SHORT, pc_cap_a=200.0)
    with pytest.raises(ValueError, match=message):
        HapticLoop(scenario, "gateware").configure()
    with pytest.raises(ValueError, match=message):
        run_contact(scenario, "gateware")
    with pytest.raises(ValueError, match=r"^current_limit_a of -1 A does not fit"):
        SHORT.core.amperes_to_register(-1.0, "current_limit_a")
    assert SHORT.core.amperes_to_register(0.3, "pc_cap_a") == SHORT.core.amperes_to_lsb(0.3)


def test_loop_rejects_a_frame_too_long_for_the_harness():
    loop = HapticLoop(SHORT, "off")
    with pytest.raises(ValueError, match=r"Frame of 73 bytes is longer than the harness's 72"):
        loop.exchange_frame(bytes(73))


# The tests of these runs share them: one worker of pytest-xdist runs them all
# (``--dist loadgroup``).
@pytest.fixture(scope="module")
def short_runs():
    return run_conditions({c: (SHORT, c) for c in ("off", "software", "gateware",
                                                   "gateware+damping")}, progress=False)


@pytest.mark.slow
@pytest.mark.xdist_group("short_runs")
def test_contact_without_po_pc_generates_energy(short_runs):
    # The paper's claims: without PO/PC the wall at 5x its passivity limit generates energy
    # and the contact bounces harder than with either PO/PC.
    off, software, gateware = (short_runs[c][1] for c in ("off", "software", "gateware"))
    assert off["true_energy_min_mj"] < -ENERGY_EPSILON_MJ
    assert off["true_energy_end_mj"] < -ENERGY_EPSILON_MJ
    assert off["hold_velocity_pp"] > gateware["hold_velocity_pp"]
    assert off["hold_velocity_pp"] > software["hold_velocity_pp"]
    # The gateware PO watches (its PC disabled) and sees the generated energy too.
    assert off["po_end_mj"] < -ENERGY_EPSILON_MJ


@pytest.mark.slow
@pytest.mark.xdist_group("short_runs")
def test_gateware_po_pc_keeps_the_port_passive_without_chatter(short_runs):
    software, gateware = short_runs["software"][1], short_runs["gateware"][1]
    assert gateware["true_energy_min_mj"] >= -ENERGY_EPSILON_MJ
    assert software["pc_sign_flips"] >= 10
    assert gateware["pc_sign_flips"] * 10 <= software["pc_sign_flips"]
    for condition, (traces, _) in short_runs.items():
        assert traces["faults"] == 0, condition


@pytest.mark.slow
@pytest.mark.xdist_group("short_runs")
def test_injected_damping_settles_the_contact(short_runs):
    # The gateware PO/PC alone keeps the contact passive but lets it bounce; with the damper
    # injected the contact bounces less and holds still, and stays passive.
    gateware, damped = short_runs["gateware"][1], short_runs["gateware+damping"][1]
    assert damped["bounces"] < gateware["bounces"]
    assert damped["hold_position_pp_counts"] < gateware["hold_position_pp_counts"]
    assert damped["true_energy_min_mj"] >= -ENERGY_EPSILON_MJ
    assert np.any(short_runs["gateware+damping"][0]["damping"] != 0)
    # The damper is off in free motion (contact mode), and the observer's dead band keeps the
    # sensor's noise from charging it there, so nothing drags before the contact.
    assert damped["free_drag_mnm"] == 0


@pytest.mark.slow
@pytest.mark.xdist_group("short_runs")
def test_sweep_report_finds_the_largest_stable_stiffness(short_runs):
    rows = {(5.0, c): sweep_row(SHORT, *run) for c, run in short_runs.items()}
    report = sweep_report(SHORT, (5.0,), rows)
    rows = report["conditions"]
    assert rows["off"][0]["passive"] is False
    assert report["largest_stable_over_limit"]["off"] is None
    gateware = rows["gateware"][0]
    assert gateware["passive"] is True
    expected = 5.0 if gateware["bounded"] else None
    assert report["largest_stable_over_limit"]["gateware"] == expected
    assert gateware["bounded"] == contact_bounded(short_runs["gateware"][0], SHORT)


def test_closed_loop_is_deterministic():
    def run(seed):
        loop = HapticLoop(dataclasses.replace(SHORT, seed=seed), "gateware", record_every=1)
        return loop.run(duration_s=0.03)

    first, second, other = run(1), run(1), run(2)
    for key in ("angle", "current", "po", "pc", "iref"):
        assert np.array_equal(first[key], second[key]), key
    assert not np.array_equal(first["current"], other["current"])


def test_two_axes_each_run_their_own_contact_and_axis_0_is_a_core_of_one():
    # Two independent contacts behind one host link: a stiffer wall and other sensor noise on
    # axis 1. Axis 0 sees its frames at the cycles a core of one axis sees them, so its run is
    # the 1-axis run, bit for bit; axis 1 runs a contact of its own.
    first = ContactScenario(approach_s=0.02, press_s=0.03, hold_s=0.03, withdraw_s=0.02,
                            rest_s=0.01, seed=1)
    second = dataclasses.replace(first, seed=2, wall_over_limit=3.0)
    alone = HapticLoop(first, "gateware+damping", record_every=1).run()
    loop = HapticLoop([first, second], "gateware+damping", record_every=1)
    assert loop.axes == 2
    axis0, axis1 = loop.run()
    for key in ("angle", "current", "po", "pc", "iref", "damping"):
        assert np.array_equal(axis0[key], alone[key]), key
    assert axis0["faults"] == axis1["faults"] == 0
    assert axis1["k_wall"] < axis0["k_wall"]
    # Both reach their walls, and the softer one lets its device in further.
    assert alone["iref"].min() < -0.1 and axis1["iref"].min() < -0.1
    assert axis1["angle"].max() > axis0["angle"].max()
    # configure wrote each axis's bank.
    assert loop.axis_device(1).read("control") == loop.device.read("control") == 0b0011
    # The inputs of a core of one axis only are recorded for a replay.
    with pytest.raises(ValueError, match=r"^Inputs are recorded for a core of one axis, not 2$"):
        loop.emulators.record_inputs(10)


def test_a_loop_of_several_axes_takes_one_core():
    with pytest.raises(ValueError, match=r"^The axes of a closed loop share one core: their "
                                         r"scenarios must have the same core and energy "
                                         r"source$"):
        HapticLoop([SHORT, dataclasses.replace(SHORT, source="edge")], "gateware")
    with pytest.raises(ValueError, match=r"^A closed loop of several axes runs on the cxxrtl "
                                         r"backend, without a VCD or the supply channel$"):
        HapticLoop([SHORT, SHORT], "gateware", backend="amaranth")


def test_replayed_inputs_take_a_fresh_core_through_the_run():
    # The inputs recorded from reset drive a fresh core through the same states with no
    # emulator, plant or host: what `pocore bench sim` times as the loop's core alone.
    loop = HapticLoop(SHORT, "gateware+damping")
    loop.emulators.record_inputs(4_000_000)
    loop.run(duration_s=0.15)                              # into the press
    inputs = loop.emulators.recorded_inputs()
    assert len(inputs) == loop.periods * loop.period_cycles
    assert len(np.unique(inputs)) > 4                      # the lines moved
    fresh = HapticLoop(SHORT, "gateware+damping")
    fresh.emulators.replay_inputs(inputs)
    fields = loop.emulators.probe_fields
    recorded, replayed = (unpack_fields(each.sim.get("probe"), fields) for each in (loop, fresh))
    # The registered fields: the loop's last settle set its next inputs, the replay kept its last.
    for name in ("probe.po", "probe.iref", "probe.faults"):
        assert replayed[name] == recorded[name], name
    assert recorded["probe.po"] != 0 and recorded["probe.iref"] != 0
    # A recording that another core's ended is empty, and ending it leaves the other's alone.
    loop.emulators.record_inputs(10)
    fresh.emulators.record_inputs(10)
    loop.advance(1)
    fresh.advance(1)
    assert len(loop.emulators.recorded_inputs()) == 0
    assert len(fresh.emulators.recorded_inputs()) == 10
    with pytest.raises(ValueError, match=r"^Cycles must be at least 1, not 0$"):
        loop.emulators.record_inputs(0)
