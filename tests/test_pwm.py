# amaranth: UnusedElaboratable=no
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import run_per_cycle
from pocore.models import PWMModel
from pocore.pwm import BRIDGE_PINS, BRIDGE_STYLES, PWM

COMMON_OUTPUTS = ("pulse", "adc_trigger.strobe", "on_cycles")


def port(dut, path):
    """The port at a dotted ``path`` of members."""
    for name in path.split("."):
        dut = getattr(dut, name)
    return dut


def run_pwm(dut, duties, *, dead_time=3, fault=None, reverse=None):
    """Run with a per-cycle duty list (and, for ``"en_dir"``, ``reverse`` list); return
    per-cycle dicts of the outputs."""
    faults = fault or [0] * len(duties)
    outputs = COMMON_OUTPUTS + tuple(BRIDGE_PINS[dut.style])
    ports = (dut.duty, dut.dead_time, dut.fault)
    rows = [(d & 0xFFFF, dead_time, f) for d, f in zip(duties, faults)]
    if dut.style == "en_dir":
        ports += (dut.reverse,)
        reverse = reverse or [0] * len(duties)
        rows = [row + (r,) for row, r in zip(rows, reverse)]
    samples = run_per_cycle(dut, ports, rows, tuple(port(dut, name) for name in outputs))
    return [dict(zip(outputs, s)) for s in samples]


def pulses(trace, name):
    """Lengths of the runs of 1 in one output."""
    runs, length = [], 0
    for row in trace:
        if row[name]:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    return runs


def test_defaults():
    dut = PWM(clk_hz=24_000_000)
    assert dut.segment_cycles == 120
    assert dut.loop_hz == 200_000
    assert dut.duty_lsb == 2 ** -15


@pytest.mark.parametrize("duty", [8192, 16384, -20000, 32767, -32768, 1000])
def test_on_time_and_period_match_duty(duty):
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3)         # 12-cycle segments keep it short
    segment = dut.segment_cycles
    trace = run_pwm(dut, [duty] * (segment * 40))
    strobes = [i for i, row in enumerate(trace) if row["adc_trigger.strobe"]]
    assert all(b - a == segment for a, b in zip(strobes, strobes[1:]))
    # The latched on-time follows the dithering model, segment by segment.
    model = PWMModel(dut)
    expected = [model.step(duty)[0] for _ in range(40)]
    latched = [trace[s]["on_cycles"] for s in range(segment, len(trace), segment)]
    assert latched == expected[:39]
    # Average on-time over whole periods equals the duty (dithering included).
    full = [row for row in trace[2 * segment:2 * segment + 32 * segment]]
    mean = sum(row["pulse"] for row in full) / len(full)
    assert mean == pytest.approx(min(abs(duty), 32767) / 32768, abs=1 / (32 * segment))
    # While the gaps between pulses are longer than the dead time, the compensated switching
    # leg's high side is on exactly as long as the pulse; near full duty it bridges the gaps.
    leg, other = ("a_high", "b_low") if duty > 0 else ("b_high", "a_low")
    high, on = sum(row[leg] for row in full), sum(row["pulse"] for row in full)
    if abs(duty) <= 20000:
        assert high == on
    else:
        assert on <= high <= len(full)
    assert all(row[other] for row in full)            # the other leg's low side stays on
    if abs(duty) < 32767:
        assert max(pulses(trace, "pulse")) <= 2 * segment


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(-32768, 32767), st.booleans()), min_size=1, max_size=8))
def test_en_dir_pulses_en_with_the_fast_decay_duty(segments):
    # EN's on-time is (1 + s * duty) / 2 of the segment, s the sign `reverse` chooses, as the
    # model has it; DIR follows `reverse`.
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3, style="en_dir")
    segment = dut.segment_cycles
    duties = [d for d, _ in segments for _ in range(segment)] + [0] * segment
    reverse = [r for _, r in segments for _ in range(segment)] + [0] * segment
    trace = run_pwm(dut, duties, reverse=reverse, dead_time=0)
    model = PWMModel(dut)
    for k, (duty, backwards) in enumerate(segments):
        on, positive = model.step(duty, backwards)
        assert positive is not backwards
        # The duty of segment k is latched at the end of segment k (two cycles before it).
        assert trace[(k + 1) * segment]["on_cycles"] == on
        wanted = (1 + (-duty if backwards else duty) / 32768) / 2 * segment
        assert abs(on - wanted) <= 1                   # within the dither's cycle
    final = trace[-1]
    assert final["bridge_dir"] == segments[-1][1]


def test_en_dir_holds_en_at_half_for_zero_duty():
    # Zero volts wanted: EN pulses half of the time, so +V and -V alternate equally.
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3, style="en_dir")
    segment = dut.segment_cycles
    trace = run_pwm(dut, [0] * (segment * 20))
    window = trace[4 * segment:20 * segment]
    assert sum(row["en"] for row in window) / len(window) == pytest.approx(0.5, abs=1 / segment)
    assert not any(row["bridge_dir"] for row in trace)


@pytest.mark.parametrize("duty", [12000, -12000, 0])
def test_in_in_pulses_drive_against_brake(duty):
    # DRV8871/DRV8833 truth table: 1 0 forward, 0 1 reverse, 1 1 brake. A positive duty keeps
    # IN1 high and pulses IN2 low; a negative one the other way round; zero brakes.
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3, style="in_in")
    segment = dut.segment_cycles
    trace = run_pwm(dut, [duty] * (segment * 36))
    window = trace[4 * segment:36 * segment]                 # 16 whole carrier periods
    held, pulsed = ("in1", "in2") if duty >= 0 else ("in2", "in1")
    assert all(row[held] for row in window)
    # The outputs are registered: each follows the pulse by one cycle.
    assert all(window[i][pulsed] == (not window[i - 1]["pulse"]) for i in range(1, len(window)))
    if duty == 0:
        assert all(row["in1"] and row["in2"] for row in window)
    else:
        driven = sum(not row[pulsed] for row in window) / len(window)
        assert driven == pytest.approx(abs(duty) / 32768, abs=1 / (32 * segment))


def test_dithered_resolution_at_the_default_clock():
    # First-order dithering: over 4 segments the on-time sums to floor(4 * |duty| * H), so the
    # 480 duties k/480 give 480 distinct sums: 8.9 bits at 24 MHz and 100 kHz.
    dut = PWM(clk_hz=24_000_000)
    segment = dut.segment_cycles
    sums = []
    for k in range(4 * segment):
        duty = -(-k * 32768 // (4 * segment))            # the least Q1.15 duty >= k / 480
        model = PWMModel(dut)
        total = sum(model.step(duty)[0] for _ in range(4))
        assert total == (4 * duty * segment) >> 15
        sums.append(total)
    assert sums == list(range(4 * segment))


def test_centre_aligned_pulses_are_centred_on_the_peak():
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3)
    segment = dut.segment_cycles
    trace = run_pwm(dut, [12288] * (segment * 10), dead_time=0)
    starts = [i for i in range(1, len(trace)) if trace[i]["pulse"] and not trace[i - 1]["pulse"]]
    ends = [i for i in range(1, len(trace)) if not trace[i]["pulse"] and trace[i - 1]["pulse"]]
    strobes = [i for i, row in enumerate(trace) if row["adc_trigger.strobe"]]
    # The pulse that straddles the first latch is half-empty; look at the ones after it.
    for start, end in list(zip(starts, ends))[1:]:
        centre = (start + end) / 2
        assert min(abs(centre - s) for s in strobes) <= 0.5


def test_duty_changes_only_at_segment_boundaries():
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3)
    segment = dut.segment_cycles
    duties = [4000] * (segment * 4 + 5) + [30000] * (segment * 4)
    trace = run_pwm(dut, duties)
    changes = [i for i in range(1, len(trace))
               if trace[i]["on_cycles"] != trace[i - 1]["on_cycles"]]
    assert changes and all(i % segment == 0 for i in changes)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(-32768, 32767), st.integers(5, 40)), min_size=2,
                max_size=12),
       st.integers(0, 7), st.booleans())
def test_dead_time_never_violated(changes, dead_time, centre):
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3 if centre else 200e3, centre_aligned=centre,
              dead_time_width=3)
    duties = [d for d, hold in changes for _ in range(hold)]
    trace = run_pwm(dut, duties, dead_time=dead_time)
    for leg in ("a", "b"):
        off_since = 0
        last_on = None
        for row in trace:
            high, low = row[f"{leg}_high"], row[f"{leg}_low"]
            assert not (high and low)
            on = "high" if high else "low" if low else None
            if on is None:
                off_since += 1
            else:
                if last_on is not None and on != last_on:
                    assert off_since >= dead_time + 1
                off_since = 0
                last_on = on


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(-32768, 32767), st.booleans(), st.integers(5, 40)),
                min_size=2, max_size=12),
       st.integers(0, 7))
def test_en_dir_changes_dir_only_with_en_low(changes, dead_time):
    # The PmodHB5's rule: DIR changes only with EN low for the dead time either side.
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3, dead_time_width=3, style="en_dir")
    duties = [d for d, _, hold in changes for _ in range(hold)]
    reverse = [r for _, r, hold in changes for _ in range(hold)]
    trace = run_pwm(dut, duties, reverse=reverse, dead_time=dead_time)
    for i in range(1, len(trace)):
        if trace[i]["bridge_dir"] != trace[i - 1]["bridge_dir"]:
            window = trace[max(0, i - dead_time - 1):i + dead_time + 1]
            assert not any(row["en"] for row in window)


@pytest.mark.parametrize("style", BRIDGE_STYLES)
def test_fault_turns_everything_off_in_the_same_cycle(style):
    dut = PWM(clk_hz=2_400_000, pwm_hz=100e3, style=style)
    n = dut.segment_cycles * 8
    fault = [1 if n // 2 <= i < n // 2 + 30 else 0 for i in range(n)]
    trace = run_pwm(dut, [20000] * n, fault=fault)
    switches = tuple(BRIDGE_PINS[style])
    for row, f in zip(trace, fault):
        if f:
            assert not any(row[s] for s in switches)       # for IN/IN, coast
    driving = {"complementary": "a_high", "en_dir": "en", "in_in": "in1"}[style]
    assert any(row[driving] for row in trace[:n // 2])
    assert any(row[driving] for row in trace[n // 2 + 30:])


@pytest.mark.parametrize("kwargs, error, message", [
    ({"clk_hz": 24e6, "pwm_hz": 7e6}, ValueError,
     r"^PWM frequency of 7000000\.0 Hz gives segments of 1\.71429 cycles at 24000000 Hz; "
     r"they must be a whole number of at least 2 cycles$"),
    ({"clk_hz": 24e6, "pwm_hz": 70e3}, ValueError, r"gives segments of 171\.429 cycles"),
    ({"clk_hz": 24e6, "pwm_hz": 0}, ValueError, r"^PWM frequency must be positive, not 0\.0$"),
    ({"clk_hz": 24e6, "centre_aligned": 1}, TypeError, r"^Centre-aligned must be a bool, not 1$"),
    ({"clk_hz": 24e6, "dead_time_width": 0}, ValueError,
     r"^Dead time width must be at least 1, not 0$"),
    ({"clk_hz": 24.5}, ValueError, r"^Clock frequency must be a whole number of hertz"),
    ({"clk_hz": 24e6, "style": "half"}, ValueError,
     r"^Bridge style must be one of complementary, en_dir, in_in, not 'half'$"),
])
def test_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        PWM(**kwargs)
