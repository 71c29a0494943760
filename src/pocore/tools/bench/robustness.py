"""Fail-safe behaviour: faults injected into the closed loop, and random host traffic against
the register file. Both run through CXXRTL (:mod:`pocore.sim.cxxrtl`).

Fault injection (:func:`inject_fault`)
    :class:`~pocore.sim.closedloop.HapticLoop`, its core with the supply channel, runs the demo's
    scenario for :data:`SETTLE_S`, then a fault of :data:`FAULTS` is applied. The time to a
    safe state is from the fault to the cycle since which every bridge switch has been off,
    with the fault in ``faults``. The fault is then removed; after :data:`HOLD_S` the switches
    must still be off and the fault still set. The host then clears ``faults``, and within
    :data:`HOLD_S` the bridge must switch again.
Link campaign (:func:`link_campaign`)
    Random frames go through a :class:`~pocore.sim.harness.LinkHarness`: byte strings of random
    lengths, frames cut inside a byte (CS glitches), write frames with one bit flipped, valid
    writes and reads. After each frame every writable register is compared with
    :class:`~pocore.regs.RegisterFileModel`. An *unintended write* is a register that changed
    where the model says no frame wrote it; a *missed write* is the reverse.
"""

import dataclasses
import random

from ..._validate import check_choice
from ...models import RegisterFileModel
from ...regs import MAX_BURST, WRITE, encode_read, encode_write
from ...sim.closedloop import HapticLoop, layout_fields
from ...sim.harness import INJECT_BITS
from ...tmethod import line_fault_latency
from ...top import FAULT_BITS, register_map
from .._command import JSON_HELP, Command, positive_int
from ..demo import DEMO_SCENARIO

__all__ = ["FaultCase", "FAULTS", "SETTLE_S", "HOLD_S", "inject_fault", "link_campaign",
           "random_frame", "run_benchmark", "main"]

#: Time the loop runs before a fault, in seconds.
SETTLE_S = 0.01
#: Time after removing a fault, and after clearing it, that the tests wait, in seconds.
HOLD_S = 1e-3
#: Random frames the link campaign sends by default.
_FRAMES = 100_000


@dataclasses.dataclass(frozen=True)
class FaultCase:
    """One fault to inject.

    Members
    -------
    name : str
    description : str
    fault_bit : str or None
        The :data:`~pocore.top.FAULT_BITS` bit the design sets, or ``None`` if it does not
        detect the fault.
    bound_us : float or None
        The time to a safe state that the design guarantees, in µs (with the harness's one
        period of sensing delay), or ``None``.
    watch_us : float
        Without a bound, how long :func:`inject_fault` waits for the safe state, in µs.
    """
    name: str
    description: str
    fault_bit: str = None
    bound_us: float = None
    watch_us: float = 5000.0


# A line fault is seen once a pair has been equal for the decoder's line filter, after its
# synchronizer.
_LINE_FILTER_US = line_fault_latency() / DEMO_SCENARIO.clk_hz * 1e6
# A fault of the current or the ADC is seen at the next current sample: at most one loop period
# (5 µs), the Hall sensor's lag (2 µs at 80 kHz), the conversion (1.5 µs at 12 MHz SCLK) and
# the trip's two cycles.
_SAMPLE_BOUND_US = 5 + 2 + 1.5 + 0.5
# A supply fault is seen at the next sample too, without the sensor's lag: at most one loop
# period, the conversion and two cycles.
_SUPPLY_BOUND_US = 5 + 1.5 + 0.5

#: The faults, by name.
FAULTS = {case.name: case for case in [
    FaultCase("over_current", "the motor's terminals shorted (0.05 Ω, 2 µH) while it carries "
              "the current limit, 2 A", "over_current", _SAMPLE_BOUND_US),
    FaultCase("adc_sdo_high", "ADC disconnected, its data line pulled high", "adc",
              _SAMPLE_BOUND_US),
    FaultCase("adc_sdo_low", "ADC data line shorted low (code 0, read as -13.5 A)",
              "over_current", _SAMPLE_BOUND_US),
    FaultCase("adc_rail_high", "Hall sensor output at the ADC's top rail (code 4095, +4.3 A)",
              "over_current", _SAMPLE_BOUND_US),
    FaultCase("encoder_storm", "both encoder channels inverted together every 16 cycles",
              "encoder", 2.0),
    FaultCase("host_stall", "the host stops writing f2 (watchdog 5 ms)", "watchdog",
              5000 + 100),
    FaultCase("encoder_a_open", "the encoder's A pair cut: both lines pulled high",
              "encoder_line", 2.0 + _LINE_FILTER_US),
    FaultCase("encoder_a_stuck", "encoder channel A held low, its complement still driven: "
              "seen once the two agree, at once if A would be high, else at A's next edge (no "
              "bound: that wait depends on the motion)", "encoder_line", watch_us=20_000.0),
    FaultCase("under_voltage", "the bridge supply sags from 12 V to 6 V, below uv_level (9 V), "
              "while the motor carries 2 A", "under_voltage", _SUPPLY_BOUND_US),
    FaultCase("over_voltage", "regenerative braking pumps the supply from 12 V to 18 V, above "
              "ov_level (15 V), while the motor carries 2 A", "over_voltage", _SUPPLY_BOUND_US),
    FaultCase("supply_dip", "the bridge supply dips from 12 V to 10 V while the motor carries "
              "2 A: not a fault (above uv_level); the bridge keeps switching"),
]}

#: The supplies of the supply faults, in volts.
_SUPPLIES = {"under_voltage": 6.0, "over_voltage": 18.0, "supply_dip": 10.0}


def _apply(loop, name, active, winding):
    if name in INJECT_BITS:
        loop.inject(name, active)
    elif name == "over_current":
        loop.plant.set_winding(*((0.05, 2e-6) if active else winding))
    elif name == "adc_rail_high":
        loop.adc_override = 4095 if active else None
    elif name == "host_stall":
        loop.host_stalled = active
    elif name in _SUPPLIES:
        loop.supply = _SUPPLIES[name] if active else loop.plant.params.supply_voltage


def _periods(loop, seconds):
    return max(1, round(seconds / loop.period_s))


def inject_fault(name, *, scenario=DEMO_SCENARIO, cache_dir=None):
    """Inject one fault of :data:`FAULTS` into the closed loop; return what happened.

    Returns
    -------
    dict
        ``name``; ``detected`` (the fault's bit set); ``fault_bits`` (the ``faults`` register
        the host read); ``time_to_safe_us`` (``None`` if the bridge did not turn off);
        ``held`` (still off and set, the fault removed, until the host cleared it); and
        ``recovered`` (switching again, ``faults`` 0, after the host cleared it). For faults
        the design does not detect, ``peak_current_a`` during the fault, and
        ``final_current_a`` at its end, as well.

    Raises
    ------
    ValueError
        For an unknown fault.
    """
    case = FAULTS[check_choice("Fault", name, tuple(FAULTS))]
    loop = HapticLoop(scenario, "gateware", cache_dir=cache_dir, supply_channel=True)
    winding = (loop.plant.params.resistance, loop.plant.params.inductance)
    loop.configure()
    loop.advance(_periods(loop, SETTLE_S))
    if name == "host_stall":
        loop.run_to_host_period()           # from the host's last write of f2, as it counts
    elif name == "over_current" or name in _SUPPLIES:
        # Drive the current limit (2 A) first, the host stalled so that it keeps it.
        loop.host_stalled = True
        if name == "supply_dip":
            loop.device.write("watchdog_ms", 0)       # the dip is watched for 6 ms
        loop.device.write("f2", loop.device.read("current_limit"))
        loop.advance(_periods(loop, 1e-3))
    _apply(loop, name, True, winding)
    start = loop.cycle
    window = (case.bound_us or case.watch_us) * 1e-6 + HOLD_S
    safe_at, peak = None, 0.0
    for _ in range(_periods(loop, window)):
        loop.advance(1)
        peak = max(peak, abs(loop.plant.current))
        since = loop.switches_off_since()
        if since is not None and loop.outputs["probe.faults"]:
            safe_at = max(since, start)
            break
    result = {"name": name, "description": case.description,
              "expected_bit": case.fault_bit, "bound_us": case.bound_us}
    loop.host_stalled = False              # the host comes back before it reads the faults
    faults = loop.device.read("faults")
    expected = FAULT_BITS[case.fault_bit] if case.fault_bit else None
    result["fault_bits"] = faults
    result["detected"] = expected is not None and bool(faults >> expected & 1)
    result["time_to_safe_us"] = None if safe_at is None else \
        (safe_at - start) / scenario.clk_hz * 1e6
    _apply(loop, name, False, winding)
    if safe_at is None:
        result.update(held=None, recovered=None, peak_current_a=peak,
                      final_current_a=abs(loop.plant.current))
        return result
    loop.advance(_periods(loop, HOLD_S))
    since = loop.switches_off_since()
    result["held"] = since is not None and since <= safe_at + 1 and \
        loop.outputs["probe.faults"] != 0
    loop.device.write("faults", 0xFF)
    switched = False
    for _ in range(_periods(loop, HOLD_S)):
        loop.advance(1)
        switched |= loop.switches_off_since() is None
    result["recovered"] = switched and loop.outputs["probe.faults"] == 0
    result["shoot_through"] = bool(loop.outputs["shoot_through"])
    return result


def random_frame(rng, writable):
    """Return ``(data, bits)`` of one random frame, of a mix of kinds (see the module)."""
    kind = rng.random()
    if kind < 0.3:                                  # bytes of random length
        data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 24)))
        return data, 8 * len(data)
    address, register = rng.choice(writable)
    length = rng.randint(1, min(8, MAX_BURST))
    if kind < 0.5:                                  # a write with one bit flipped
        data = bytearray(encode_write(address, bytes(rng.getrandbits(8) for _ in range(length))))
        bit = rng.randrange(8 * len(data))
        data[bit // 8] ^= 0x80 >> (bit % 8)
        return bytes(data), 8 * len(data)
    if kind < 0.7:                                  # a frame cut inside a byte
        data = encode_write(address, bytes(rng.getrandbits(8) for _ in range(length)))
        return data, rng.randrange(1, 8 * len(data))
    if kind < 0.9:                                  # a valid write
        data = encode_write(address, bytes(rng.getrandbits(8) for _ in range(length)))
        return data, 8 * len(data)
    data = encode_read(address, length)
    return data, 8 * len(data)


def link_campaign(frames, *, seed=0, cache_dir=None, progress=None):
    """Run ``frames`` random frames through a :class:`~pocore.sim.harness.LinkHarness`; return
    ``{"frames", "unintended_writes", "missed_writes", "valid_writes", "seed"}``."""
    from ...sim.cxxrtl import CxxrtlSimulation
    from ...sim.harness import LinkHarness
    rm = register_map()
    harness = LinkHarness(rm)
    sim = CxxrtlSimulation(harness, cache_dir=cache_dir, label="link_harness")
    fields = layout_fields(harness.registers.shape())
    model = RegisterFileModel(harness.register_file)
    for name in model.values:
        if rm[name][1].access == "r" and name != "id":
            model.values[name] = 0
    writable = [(address, register) for address, register in rm
                if register.access != "r" and register.name in fields]
    rng = random.Random(seed)
    unintended = missed = valid = 0
    request = 0
    before = {name: model.values[name] for name in fields}
    for n in range(frames):
        data, bits = random_frame(rng, writable)
        sim.set("spi_tx", harness.host.pack_frame(data))
        sim.set("spi_bits", bits)
        request = (request + 1) & 0xFF
        sim.set("spi_request", request)
        # The frame, its gap and the register file's commit.
        sim.run(harness.host.frame_cycles(bits) + harness.commit_cycles + 8)
        if sim.get("spi_served") != request:
            raise RuntimeError(f"Frame {n} was not served in time")
        accepted = model.values["link_frames"]
        model.step(data, bits=bits)
        if data[:1] == bytes([WRITE]) and model.values["link_frames"] != accepted:
            valid += 1
        raw = sim.get("registers")
        for name, (offset, width, _) in fields.items():
            got = (raw >> offset) & ((1 << width) - 1)
            expected = model.values[name]
            if got != expected:
                if got != before[name]:
                    unintended += 1
                else:
                    missed += 1
                model.values[name] = got      # count each divergence once
            before[name] = got
        if progress is not None and (n + 1) % max(1, frames // 10) == 0:
            progress(f"{n + 1} frames, {unintended} unintended writes")
    return {"frames": frames, "unintended_writes": unintended, "missed_writes": missed,
            "valid_writes": valid, "seed": seed}


def run_benchmark(*, frames=_FRAMES, seed=0, cache_dir=None, progress=None):
    """Return the robustness report: ``{"frames", "unintended_writes", "missed_writes",
    "faults": [...]}``."""
    say = progress or (lambda text: None)
    say(f"link campaign: {frames} random frames")
    link = link_campaign(frames, seed=seed, cache_dir=cache_dir, progress=say)
    faults = []
    for name in FAULTS:
        say(f"fault: {name}")
        faults.append(inject_fault(name, cache_dir=cache_dir))
    return {**link, "faults": faults}


def main(args):
    import json
    import sys
    report = run_benchmark(frames=args.frames, seed=args.seed,
                           progress=lambda text: print(text, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(report, indent=1))
        return 0
    print(f"link: {report['frames']} random frames ({report['valid_writes']} valid writes), "
          f"{report['unintended_writes']} unintended writes, {report['missed_writes']} missed")
    print(f"{'fault':<16} {'bit':<13} {'detected':>8} {'safe after':>11} {'bound':>9} "
          f"{'held':>5} {'recovered':>9}")
    for row in report["faults"]:
        safe = "-" if row["time_to_safe_us"] is None else f"{row['time_to_safe_us']:.2f} µs"
        bound = "-" if row["bound_us"] is None else f"{row['bound_us']:g} µs"
        print(f"{row['name']:<16} {row['expected_bit'] or '-':<13} {str(row['detected']):>8} "
              f"{safe:>11} {bound:>9} {str(row['held']):>5} {str(row['recovered']):>9}")
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--frames", type=positive_int, default=_FRAMES, metavar="N",
                        help=f"random frames for the register file (default {_FRAMES})")
    parser.add_argument("--seed", type=int, default=0, help="the frames' seed (default 0)")


COMMAND = Command("robustness", "fault injection in the closed loop and random link traffic",
                  _arguments, main)
