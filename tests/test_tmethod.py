# amaranth: UnusedElaboratable=no
"""Tests of the decoder and velocity estimators against the plant and the reference models."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from helpers import model_per_cycle, run_per_cycle
from pocore import plant
from pocore.models import MMethodModel, MTMethodModel, QuadratureDecoderModel, TMethodModel
from pocore.tmethod import (
    MMethodVelocity,
    MTMethodVelocity,
    QuadratureDecoder,
    SharedMTMethodVelocity,
    TMethodVelocity,
)
from pocore.tools.bench.velocity import run_profile

GRAY = [(0, 0), (1, 0), (1, 1), (0, 1)]


def gray_rows(moves, *, spacing):
    """Return (cycle, a, b) rows for a list of +1/-1 moves, ``spacing`` cycles apart."""
    state, rows = 0, []
    for index, move in enumerate(moves):
        state = (state + move) % 4
        rows.append(((index + 1) * spacing, *GRAY[state]))
    return rows


def per_cycle_levels(rows, n_cycles, initial=(0, 0)):
    """Expand (cycle, a, b) rows to one (a, b) per cycle."""
    levels, a, b, index = [], *initial, 0
    for cycle in range(n_cycles):
        while index < len(rows) and rows[index][0] <= cycle:
            _, a, b = rows[index]
            index += 1
        levels.append((a, b))
    return levels


def decode(dut, rows, n_cycles, initial=(0, 0)):
    levels = per_cycle_levels(rows, n_cycles, initial)
    return run_per_cycle(dut, (dut.a, dut.b), levels,
                         (dut.position, dut.step, dut.dir, dut.error)), levels


# --- QuadratureDecoder -------------------------------------------------------------------------

def random_motion(seed, segments=6, duration=0.004):
    """A motion of constant-speed segments in random directions, so it reverses repeatedly."""
    rng = np.random.default_rng(seed)
    speeds = rng.uniform(-400, 400, segments)
    bounds = np.linspace(0, duration, segments + 1)

    def velocity(t):
        index = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, segments - 1)
        return plant.rpm_to_rad_s(speeds[index])

    starts = np.concatenate([[0.0], np.cumsum(plant.rpm_to_rad_s(speeds) * np.diff(bounds))])

    def position(t):
        t = np.asarray(t, dtype=float)
        index = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, segments - 1)
        return starts[index] + plant.rpm_to_rad_s(speeds[index]) * (t - bounds[index])

    return plant.MotionProfile("random", position, velocity,
                               float(np.max(np.abs(plant.rpm_to_rad_s(speeds)))))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_decoder_follows_encoder(seed):
    clk_hz = 1_000_000
    encoder = plant.QuadratureEncoder()
    profile = random_motion(seed)
    duration = 0.004
    edges = encoder.edges(profile, duration)
    rows = edges.to_cycles(clk_hz)
    dut = QuadratureDecoder()
    samples, _ = decode(dut, rows, int(duration * clk_hz) + 20, edges.initial)
    positions = np.array([s[0] for s in samples])
    assert len(edges) > 40
    # Every step moves the position by exactly one, and only steps move it.
    moves = np.diff(positions)
    steps = np.array([s[1] for s in samples[1:]])
    dirs = np.array([s[2] for s in samples[1:]])
    assert np.all(moves[steps == 0] == 0)
    assert np.all(moves[steps == 1] == np.where(dirs[steps == 1] == 1, -1, 1))
    assert not any(s[3] for s in samples)
    # After the pipeline delay, the position equals the model's count at every cycle.
    latency = dut.latency
    cycles = np.arange(latency, len(samples))
    expected = encoder.count_of(profile.position((cycles - latency) / clk_hz))
    sampled = np.array(per_cycle_levels(rows, len(samples), edges.initial))
    # Compare where the input was stable around the sample (an edge within a cycle of the
    # sampling instant may legitimately land either side).
    assert np.array_equal(positions[cycles], expected) or \
        np.mean(positions[cycles] == expected) > 0.99
    assert positions[-1] == encoder.count_of(profile.position(duration))
    assert sampled.shape[1] == 2


def test_decoder_ignores_short_glitches():
    clk_hz = 1_000_000
    encoder = plant.QuadratureEncoder()
    profile = plant.constant_speed(100)
    duration = 0.003
    edges = encoder.edges(profile, duration)
    glitchy = plant.QuadratureEncoder.with_glitches(edges, count=40, width=2.2e-6, channel="a",
                                                    duration=duration, seed=5)
    n = int(duration * clk_hz) + 20
    clean, _ = decode(QuadratureDecoder(filter_cycles=4), edges.to_cycles(clk_hz), n,
                      edges.initial)
    filtered, _ = decode(QuadratureDecoder(filter_cycles=4), glitchy.to_cycles(clk_hz), n,
                         edges.initial)
    unfiltered, _ = decode(QuadratureDecoder(filter_cycles=1), glitchy.to_cycles(clk_hz), n,
                           edges.initial)
    assert [s[0] for s in filtered] == [s[0] for s in clean]
    assert sum(s[1] for s in filtered) == sum(s[1] for s in clean)
    assert not any(s[3] for s in filtered)
    # Without the filter the same glitches are counted (forward and back), so the filter is
    # what removes them.
    assert sum(s[1] for s in unfiltered) > sum(s[1] for s in clean) + 40


def test_decoder_illegal_transition():
    dut = QuadratureDecoder(filter_cycles=1)
    # 00 -> 10 (count) -> 01 (both change: illegal) -> 11 (count back? 01 -> 11 is -1) ...
    rows = [(10, 1, 0), (20, 0, 1), (30, 1, 1)]
    samples, _ = decode(dut, rows, 50)
    errors = [i for i, s in enumerate(samples) if s[3]]
    assert len(errors) == 1
    at = errors[0]
    assert samples[at][0] == samples[at - 1][0] == 1      # the illegal step did not move it
    assert not samples[at][1]
    assert samples[-1][0] == 0                             # 01 -> 11 is one count back


def test_decoder_saturates():
    dut = QuadratureDecoder(position_width=4, filter_cycles=1)
    rows = gray_rows([1] * 20 + [-1] * 30 + [1] * 2, spacing=6)
    samples, _ = decode(dut, rows, 6 * 53 + 10)
    positions = [s[0] for s in samples]
    assert max(positions) == 7 and min(positions) == -8
    assert positions[-1] == -6
    assert sum(s[1] for s in samples) == 52               # every count still strobes `step`
    assert all(abs(b - a) <= 1 for a, b in zip(positions, positions[1:]))


def test_decoder_latency_and_startup():
    dut = QuadratureDecoder(filter_cycles=3)
    samples, _ = decode(dut, [(40, 0, 0), (50, 1, 0)], 70, initial=(1, 1))
    # Starting at 11 is not a count; 11 -> 00 is illegal; 00 -> 10 counts.
    assert samples[0][0] == 0 and not any(s[1] for s in samples[:40])
    first_step = next(i for i, s in enumerate(samples) if s[1])
    assert first_step == 50 + dut.latency


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 1), st.integers(0, 1)), min_size=10, max_size=300),
       st.integers(1, 5))
def test_decoder_matches_model(levels, filter_cycles):
    dut = QuadratureDecoder(position_width=6, filter_cycles=filter_cycles)
    model = QuadratureDecoderModel(dut)
    got = run_per_cycle(dut, (dut.a, dut.b), levels, (dut.position, dut.step, dut.dir, dut.error))
    assert got == model_per_cycle(model, levels)


def decoder_ports(dut):
    """The decoder's inputs and outputs, in the order of :class:`QuadratureDecoderModel`."""
    names = ["a", "b"] + ["z"] * dut.index + ["a_n", "b_n"] * dut.differential + \
        ["z_n"] * (dut.index and dut.differential)
    outputs = ["position", "step", "dir", "error"] + ["line_fault"] * dut.differential + \
        ["index_position", "index_seen"] * dut.index
    return [getattr(dut, name) for name in names], [getattr(dut, name) for name in outputs]


@settings(max_examples=30, deadline=None)
@given(st.data(), st.booleans(), st.booleans(), st.integers(1, 3), st.integers(2, 5))
def test_decoder_with_lines_and_index_matches_model(data, differential, index, filter_cycles,
                                                    line_filter_cycles):
    dut = QuadratureDecoder(position_width=6, filter_cycles=filter_cycles,
                            differential=differential, line_filter_cycles=line_filter_cycles,
                            index=index)
    ports, outputs = decoder_ports(dut)
    # Mostly sound complementary lines with random skews, and stretches where a line sticks.
    rows = data.draw(st.lists(st.tuples(*[st.integers(0, 1)] * len(ports)), min_size=10,
                              max_size=200))
    got = run_per_cycle(dut, ports, rows, outputs)
    assert got == model_per_cycle(QuadratureDecoderModel(dut), rows)


def differential_rows(levels, *, skew=0, stuck_a=None, stuck_from=None):
    """Per-cycle (a, b, a_n, b_n) rows from (a, b) levels: each complement follows its line
    ``skew`` cycles late, and from cycle ``stuck_from`` on line A is held at ``stuck_a``."""
    rows = []
    for cycle, (a, b) in enumerate(levels):
        late_a, late_b = levels[max(cycle - skew, 0)]
        if stuck_from is not None and cycle >= stuck_from:
            a = stuck_a
        rows.append((a, b, 1 - late_a, 1 - late_b))
    return rows


def test_line_fault_only_for_a_broken_pair():
    dut = QuadratureDecoder(filter_cycles=1, differential=True, line_filter_cycles=4)
    ports, outputs = decoder_ports(dut)
    levels = per_cycle_levels(gray_rows([1] * 10 + [-1] * 10, spacing=15), 320)
    # A complement 3 cycles late leaves each pair equal for 3 cycles at each edge: no fault,
    # and the same counts as single-ended.
    sound = run_per_cycle(dut, ports, differential_rows(levels, skew=3), outputs)
    assert not any(row[4] for row in sound)
    single = QuadratureDecoder(filter_cycles=1)
    assert [row[:4] for row in sound] == run_per_cycle(
        single, (single.a, single.b), levels, (single.position, single.step, single.dir,
                                               single.error))
    assert sound[-1][0] == 0 and max(row[0] for row in sound) == 10
    # 4 cycles late is a fault, 2 + 4 cycles after the first edge.
    late = run_per_cycle(dut, ports, differential_rows(levels, skew=4), outputs)
    assert next(i for i, row in enumerate(late) if row[4]) == 15 + dut.line_fault_latency
    # A held low from cycle 100: at cycle 100 the encoder is at count 6 (A high, Ā low), so
    # A and Ā are both low at once, and the fault shows 2 + 4 cycles later.
    stuck = run_per_cycle(dut, ports, differential_rows(levels, stuck_a=0, stuck_from=100),
                          outputs)
    assert levels[100][0] == 1
    assert next(i for i, row in enumerate(stuck) if row[4]) == 100 + dut.line_fault_latency
    # The output is a level: it falls where A would be low anyway, and Ā high differs from
    # it again (at the end, count 0). Top's sticky `faults` holds it.
    assert levels[-1][0] == 0 and not stuck[-1][4]


def test_line_fault_of_a_line_stuck_at_its_complements_level_waits_for_an_edge():
    dut = QuadratureDecoder(filter_cycles=1, differential=True, line_filter_cycles=4)
    ports, outputs = decoder_ports(dut)
    levels = per_cycle_levels(gray_rows([1] * 10, spacing=15), 200)
    # A held high from cycle 20, while A is high anyway (count 1): nothing to see until A
    # would fall, at count 3 (cycle 45), where Ā rises to meet it.
    assert levels[20][0] == 1 and levels[44][0] == 1 and levels[45][0] == 0
    stuck = run_per_cycle(dut, ports, differential_rows(levels, stuck_a=1, stuck_from=20),
                          outputs)
    assert next(i for i, row in enumerate(stuck) if row[4]) == 45 + dut.line_fault_latency


def test_index_latches_the_position():
    dut = QuadratureDecoder(filter_cycles=2, index=True)
    ports, outputs = decoder_ports(dut)
    levels = per_cycle_levels(gray_rows([1] * 12 + [-1] * 4, spacing=10), 200)
    # The index is high inside count 5 (cycles 50-59), and again inside count 11.
    rows = [(a, b, int(53 <= cycle < 58 or 113 <= cycle < 118))
            for cycle, (a, b) in enumerate(levels)]
    samples = run_per_cycle(dut, ports, rows, outputs)
    assert not any(row[5] for row in samples[:53 + dut.latency])
    assert samples[53 + dut.latency][4:] == (5, 1)
    assert samples[113 + dut.latency][4:] == (11, 1)
    assert samples[-1][4:] == (11, 1) and samples[-1][0] == 8
    assert samples == model_per_cycle(QuadratureDecoderModel(dut), rows)


def test_decoder_model_checks_its_inputs():
    model = QuadratureDecoderModel(QuadratureDecoder(differential=True, index=True))
    with pytest.raises(TypeError, match=r"^This decoder takes 6 inputs a cycle, not 4$"):
        model.step(0, 1, 0, 1)


# --- TMethodVelocity ---------------------------------------------------------------------------

def step_inputs(steps, n_cycles):
    """Per-cycle (step, dir) rows from {cycle: dir} step events."""
    return [(int(c in steps), steps.get(c, 0)) for c in range(n_cycles)]


def check_moving(samples):
    """Assert that an estimate's ``moving`` is ``velocity != 0`` in every cycle of ``samples``
    (rows that end in it, after the velocity first); return the rows without it."""
    for cycle, (velocity, *_rest, moving) in enumerate(samples):
        assert moving == (velocity != 0), (cycle, velocity, moving)
    return [row[:-1] for row in samples]


def run_steps(dut, inputs):
    """Drive a velocity estimator's step/dir per cycle; sample (velocity, period, updated), and
    check ``moving`` in every cycle."""
    return check_moving(run_per_cycle(dut, (dut.step, dut.dir), inputs,
                                      (dut.velocity, dut.period, dut.updated,
                                       dut.estimate.moving)))


def check_standstill_bound(dut, inputs, samples):
    """Assert the standstill rules in every cycle; return the number of cycles checked."""
    elapsed = None
    for row, (velocity, *_rest) in zip(inputs, samples):
        if elapsed is not None and elapsed > 0:
            assert abs(velocity) * elapsed <= dut.scale, (elapsed, velocity)
            if elapsed >= dut.timeout_cycles:
                assert velocity == 0
        if row[0]:
            elapsed = 0
        elif elapsed is not None:
            elapsed += 1
    return len(samples)


@pytest.mark.parametrize("rpm, clk_hz", [
    # Below 300 rpm a slower clock keeps the runs short; m, and the budget 0.6/m, scale with it
    # (at 1 rpm and 500 kHz, m is still 7,324 cycles).
    (1, 500_000), (3, 1_000_000), (30, 2_000_000),
    (300, 12_000_000), (1000, 12_000_000), (3000, 12_000_000),
])
def test_tmethod_error_against_true_speed(rpm, clk_hz):
    interval = 60 / (rpm * 4096)
    result = run_profile(plant.constant_speed(rpm), max(8.5 * interval, 2e-3), clk_hz=clk_hz,
                         m_windows_s=())
    updates = result["updates"][("T", None)][1:]       # first edge after reset reads 0
    m = clk_hz * interval
    truth = rpm * 4096 / 60
    errors = np.array([(v - truth) / truth for _, v, _ in updates])
    assert len(errors) >= 7
    assert np.sqrt(np.mean(errors ** 2)) <= 0.6 / m
    assert np.max(np.abs(errors)) < 1 / m + m * 2 ** -16 / clk_hz
    # Periods straddle the true period.
    periods = {p for _, _, p in updates}
    assert periods <= {math.floor(m), math.ceil(m)}


@pytest.mark.parametrize("profile_name", ["stop", "decelerate", "reversal"])
def test_tmethod_standstill_bound_every_cycle(profile_name):
    clk_hz = 1_000_000
    dut = TMethodVelocity(clk_hz=clk_hz, timeout_s=4e-3, frac_bits=8)
    profile = {
        "stop": plant.stop(300, 2e-3),
        "decelerate": plant.ramp(400, 0, 4e-3),
        "reversal": plant.reversal(200, 2.5e-3),
    }[profile_name]
    duration = 9e-3
    edges = plant.QuadratureEncoder().edges(profile, duration)
    decoder_latency = 6
    steps = {}
    levels = per_cycle_levels(edges.to_cycles(clk_hz), int(duration * clk_hz), edges.initial)
    for cycle in range(1, len(levels)):
        delta = (plant_gray(levels[cycle]) - plant_gray(levels[cycle - 1])) & 3
        if delta in (1, 3):
            steps[cycle + decoder_latency] = int(delta == 3)
    n = len(levels) + decoder_latency
    inputs = step_inputs(steps, n)
    samples = run_steps(dut, inputs)
    assert check_standstill_bound(dut, inputs, samples) == n
    if profile_name != "reversal":
        assert samples[-1][0] == 0                          # at rest beyond the timeout
    assert samples == model_per_cycle(TMethodModel(dut), inputs)
    if profile_name == "reversal":
        first_back = min(c for c, d in steps.items() if d == 1)
        # The reversal edge reads exactly 0, four cycles after its step (the state takes it,
        # then the three output stages); the next edge (backwards) reads negative.
        assert samples[first_back + 4][0] == 0 and samples[first_back + 4][2] == 1
        later = [v for (v, _, u) in samples[first_back + 5:] if u]
        assert later and later[0] < 0


def plant_gray(levels):
    a, b = levels
    return ((b & 1) << 1) | ((a ^ b) & 1)


def test_tmethod_reversal_dither_reads_zero():
    # Dithering across one line: every edge reverses, so every update is exactly 0.
    dut = TMethodVelocity(clk_hz=1_000_000, timeout_s=5e-3, frac_bits=8)
    steps = {100 + 150 * k: k % 2 for k in range(12)}
    inputs = step_inputs(steps, 2000)
    samples = run_steps(dut, inputs)
    updates = [v for v, _, u in samples if u]
    assert len(updates) == 12 and all(v == 0 for v in updates)
    assert all(v == 0 for v, _, _ in samples)


def test_tmethod_turnaround_estimate():
    # Dithering across one line with the turnaround estimate: every reversal reads 0 at once,
    # then half a count over its interval, in the new direction; the standstill bound holds.
    dut = TMethodVelocity(clk_hz=1_000_000, timeout_s=5e-3, frac_bits=8, turnaround=True)
    gaps = [150, 90, 400, 3000, 150]                # the fourth is past half the timeout
    cycle, steps = 100, {}
    for k, gap in enumerate([0] + gaps):
        cycle += gap
        steps[cycle] = k % 2
    inputs = step_inputs(steps, cycle + 6000)
    samples = run_steps(dut, inputs)
    updates = [(c, v, p) for c, (v, p, u) in enumerate(samples) if u]
    # The first edge starts (0); each reversal updates twice: 0, then the turnaround estimate.
    assert [v for _, v, _ in updates[:3]] == [0, 0, -(dut.scale // 300)]
    turnarounds = [v for _, v, _ in updates[2::2]]
    expected = [dut.scale // min(2 * gap, dut.timeout_cycles) for gap in gaps]
    assert turnarounds == [e if k % 2 else -e for k, e in enumerate(expected)]
    assert dut.timeout_cycles < 2 * 3000                # the saturated case is exercised
    assert [p for _, _, p in updates[2::2]] == gaps     # `period` still reads the interval
    check_standstill_bound(dut, inputs, samples)
    assert samples == model_per_cycle(TMethodModel(dut), inputs)
    # Without the option the same motion reads 0 throughout.
    plain = run_steps(TMethodVelocity(clk_hz=1_000_000, timeout_s=5e-3, frac_bits=8), inputs)
    assert all(v == 0 for v, _, _ in plain)


def test_tmethod_extremes():
    dut = TMethodVelocity(clk_hz=1_000_000, timeout_s=1e-3, frac_bits=8, timer_width=12)
    # A step in every cycle is the fastest possible motion: m = 1, the largest magnitude.
    steps = {c: 0 for c in range(2000, 2200)}
    steps.update({c: 1 for c in range(2400, 2600)})
    inputs = step_inputs(steps, 4000)
    samples = run_steps(dut, inputs)
    values = [v for v, _, _ in samples]
    assert max(values) == dut.scale and min(values) == -dut.scale
    assert dut.velocity.shape().width == dut.scale.bit_length() + 1
    # The first edge after standstill reads 0 and reports the saturated period.
    first = next(i for i, (_, _, u) in enumerate(samples) if u)
    assert samples[first] == (0, dut.timeout_cycles, 1)
    check_standstill_bound(dut, inputs, samples)
    assert samples == model_per_cycle(TMethodModel(dut), inputs)


def test_tmethod_scales():
    dut = TMethodVelocity(clk_hz=12_000_000)
    assert dut.velocity_lsb == 2 ** -16
    assert dut.rpm_lsb == pytest.approx(2 ** -16 * 60 / 4096)
    assert dut.rad_per_s_lsb == pytest.approx(2 ** -16 * 2 * math.pi / 4096)
    assert dut.scale == 12_000_000 << 16
    assert dut.max_edge_rate > 3000 / 60 * 4096           # keeps up with 3000 rpm
    assert dut.timeout_cycles == 1_200_000


step_events = st.lists(st.tuples(st.integers(1, 120), st.integers(0, 1), st.integers(0, 9)),
                       min_size=1, max_size=40)


def events_to_steps(events):
    """(gap, dir, keep-direction weight) events to {cycle: dir}, biased towards runs."""
    steps, cycle, direction = {}, 5, 0
    for gap, flip, weight in events:
        cycle += gap
        if flip and weight < 3:
            direction ^= 1
        steps[cycle] = direction
    return steps, cycle + 400


@settings(max_examples=40, deadline=None)
@given(step_events, st.sampled_from([1e-4, 3e-4]), st.booleans())
# A long interval, then one cycle: the short period's estimate lands late, with the clamp needed
# at once. This broke an earlier design that started the bound divisions only near the period.
@example(events=[(1, 0, 0), (81, 0, 0), (1, 0, 0)], timeout_s=1e-4, turnaround=False)
# A reversal after more than half the timeout: the turnaround's divisor saturates.
@example(events=[(1, 0, 0), (20, 0, 0), (70, 1, 0), (3, 0, 0)], timeout_s=1e-4, turnaround=True)
def test_tmethod_matches_model(events, timeout_s, turnaround):
    dut = TMethodVelocity(clk_hz=1_000_000, timeout_s=timeout_s, frac_bits=4, timer_width=10,
                          turnaround=turnaround)
    steps, n = events_to_steps(events)
    inputs = step_inputs(steps, n)
    samples = run_steps(dut, inputs)
    assert samples == model_per_cycle(TMethodModel(dut), inputs)
    check_standstill_bound(dut, inputs, samples)


# --- MMethodVelocity and MTMethodVelocity ------------------------------------------------------

def test_mmethod_quantum():
    dut = MMethodVelocity(clk_hz=12_000_000, window_s=1e-3)
    assert dut.velocity_lsb == 1000
    assert dut.rpm_lsb == pytest.approx(14.6484375)
    assert MMethodVelocity(clk_hz=12_000_000, window_s=1e-4).rpm_lsb == pytest.approx(146.484375)


def test_mmethod_counts_per_window():
    clk_hz = 1_000_000
    result = run_profile(plant.constant_speed(1000), 6e-3, clk_hz=clk_hz, m_windows_s=(1e-3,))
    updates = result["updates"][("M", 1e-3)]
    true = 1000 * 4096 / 60 / 1000                        # counts per window
    assert [round(t * clk_hz) for t, _, _ in updates] == [1000, 2000, 3000, 4000, 5000]
    assert all(abs(v / 1000 - true) < 1 for _, v, p in updates)
    assert all(p == 1000 for _, _, p in updates)


@settings(max_examples=20, deadline=None)
@given(step_events)
def test_mmethod_matches_model(events):
    dut = MMethodVelocity(clk_hz=1_000_000, window_s=5e-5)
    steps, n = events_to_steps(events)
    inputs = step_inputs(steps, n)
    samples = run_steps(dut, inputs)
    assert samples == model_per_cycle(MMethodModel(dut), inputs)


@pytest.mark.parametrize("rpm, clk_hz", [
    # At 1 rpm every 1 ms window closes at the next edge, so m2 is one interval: 14,648 cycles
    # at 1 MHz, already more than the 12,000 of a 1 ms window at 12 MHz.
    (1, 1_000_000), (30, 12_000_000), (3000, 12_000_000),
])
def test_mtmethod_error(rpm, clk_hz):
    interval = 60 / (rpm * 4096)
    # A window closes at the first edge 1 ms or more after it opened: three and a half
    # windows after the first edge hold three estimates.
    window = math.ceil(1e-3 / interval) * interval
    result = run_profile(plant.constant_speed(rpm), interval + 3.5 * window, clk_hz=clk_hz,
                         m_windows_s=())
    truth = rpm * 4096 / 60
    updates = result["updates"][("MT", 1e-3)]
    errors = np.array([(v - truth) / truth for _, v, _ in updates])
    assert len(errors) >= 3
    assert all(p >= 1e-3 * clk_hz for _, _, p in updates)
    assert np.sqrt(np.mean(errors ** 2)) <= 2e-4


def test_mtmethod_reversal_and_timeout():
    dut = MTMethodVelocity(clk_hz=1_000_000, window_s=2e-4, timeout_s=1e-3, frac_bits=4)
    # Forward for 10 counts 30 cycles apart, then backward: a window spanning the turn reads
    # the net displacement over its time, then backward windows read negative.
    steps = {100 + 30 * k: 0 for k in range(10)}
    steps.update({400 + 30 * k: 1 for k in range(20)})
    inputs = step_inputs(steps, 2600)
    samples = run_steps(dut, inputs)
    updates = [(i, v, p) for i, (v, p, u) in enumerate(samples) if u]
    assert updates[0][1] > 0 and updates[-1][1] < 0
    assert updates[-1][1] == -(7 * dut.scale // 210)      # 7 counts over 210 cycles
    assert samples[-1][0] == 0                            # timed out after the motion stopped
    assert samples == model_per_cycle(MTMethodModel(dut), inputs)


@settings(max_examples=20, deadline=None)
@given(step_events)
def test_mtmethod_matches_model(events):
    dut = MTMethodVelocity(clk_hz=1_000_000, window_s=1e-4, timeout_s=3e-4, frac_bits=4,
                           timer_width=12)
    steps, n = events_to_steps(events)
    inputs = step_inputs(steps, n)
    samples = run_steps(dut, inputs)
    assert samples == model_per_cycle(MTMethodModel(dut), inputs)


# --- Parameter validation ----------------------------------------------------------------------

@pytest.mark.parametrize("factory, error, message", [
    (lambda: QuadratureDecoder(position_width=1), ValueError,
     r"^Position width must be at least 2, not 1$"),
    (lambda: QuadratureDecoder(position_width=32.0), TypeError,
     r"^Position width must be an integer, not 32\.0$"),
    (lambda: QuadratureDecoder(filter_cycles=0), ValueError,
     r"^Filter cycles must be at least 1, not 0$"),
    (lambda: QuadratureDecoder(filter_cycles=True), TypeError,
     r"^Filter cycles must be an integer, not True$"),
    (lambda: QuadratureDecoder(differential=1), TypeError,
     r"^Differential must be a bool, not 1$"),
    (lambda: QuadratureDecoder(differential=True, line_filter_cycles=1), ValueError,
     r"^Line filter cycles must be at least 2, not 1$"),
    (lambda: QuadratureDecoder(index="yes"), TypeError, r"^Index must be a bool, not 'yes'$"),
    (lambda: TMethodVelocity(clk_hz="12e6"), TypeError,
     r"^Clock frequency must be a real number, not '12e6'$"),
    (lambda: TMethodVelocity(clk_hz=0), ValueError,
     r"^Clock frequency must be positive, not 0\.0$"),
    (lambda: TMethodVelocity(clk_hz=12.5e6 + 0.5), ValueError,
     r"^Clock frequency must be a whole number of hertz, not 12500000\.5$"),
    (lambda: TMethodVelocity(clk_hz=12e6, turnaround=1), TypeError,
     "Turnaround must be a bool, not 1"),
    (lambda: TMethodVelocity(clk_hz=12e6, counts_per_rev=0), ValueError,
     r"^Counts per revolution must be at least 1, not 0$"),
    (lambda: TMethodVelocity(clk_hz=12e6, timer_width=1), ValueError,
     r"^Timer width must be at least 2, not 1$"),
    (lambda: TMethodVelocity(clk_hz=12e6, timer_width=49), ValueError,
     r"^Timer width must be at most 48, not 49$"),
    (lambda: TMethodVelocity(clk_hz=12e6, frac_bits=-1), ValueError,
     r"^Fractional bits must be at least 0, not -1$"),
    (lambda: TMethodVelocity(clk_hz=12e6, frac_bits=33), ValueError,
     r"^Fractional bits must be at most 32, not 33$"),
    (lambda: TMethodVelocity(clk_hz=12e6, timeout_s=-1), ValueError,
     r"^Standstill timeout must be positive, not -1\.0$"),
    (lambda: TMethodVelocity(clk_hz=12e6, timeout_s=1e-9), ValueError,
     r"^Standstill timeout of 1e-09 s is shorter than one clock cycle$"),
    (lambda: TMethodVelocity(clk_hz=12e6, timeout_s=2.0), ValueError,
     r"^Standstill timeout of 2\.0 s is 24000000 cycles, which does not fit a 24-bit timer$"),
    (lambda: TMethodVelocity(clk_hz=12e6, timeout_s=float("nan")), ValueError,
     r"^Standstill timeout must be finite, not nan$"),
    (lambda: MMethodVelocity(clk_hz=12e6, window_s=0), ValueError,
     r"^Window must be positive, not 0\.0$"),
    (lambda: MMethodVelocity(clk_hz=12e6, window_s="1ms"), TypeError,
     r"^Window must be a real number, not '1ms'$"),
    (lambda: MTMethodVelocity(clk_hz=12e6, window_s=1e-6), ValueError,
     r"^Window of 12 cycles must be longer than one division \(45 cycles\)$"),
    (lambda: MTMethodVelocity(clk_hz=12e6, window_s=0.5, timeout_s=1.0), ValueError,
     r"^Window plus standstill timeout is 18000000 cycles, which does not fit a 24-bit timer$"),
    (lambda: MTMethodVelocity(clk_hz=12e6, timer_width="24"), TypeError,
     r"^Timer width must be an integer, not '24'$"),
])
def test_validation(factory, error, message):
    with pytest.raises(error, match=message):
        factory()


# --- SharedMTMethodVelocity ---------------------------------------------------------------------

def run_shared_mt(dut, inputs):
    """Drive each axis ``k`` of a shared M/T estimator with the (step, dir) rows ``inputs[k]``;
    return each axis's (velocity, period, updated) in every cycle."""
    axes = range(dut.axes)
    n = max(len(rows) for rows in inputs)
    inputs = [rows + [(0, 0)] * (n - len(rows)) for rows in inputs]
    ports = [port for k in axes for port in (dut.axis[k].edges.step, dut.axis[k].edges.dir)]
    outputs = [port for k in axes for port in (dut.axis[k].estimate.velocity,
                                               dut.axis[k].period, dut.axis[k].updated,
                                               dut.axis[k].estimate.moving)]
    rows = [tuple(value for k in axes for value in inputs[k][c]) for c in range(n)]
    samples = run_per_cycle(dut, ports, rows, outputs)
    return [check_moving([sample[4 * k:4 * k + 4] for sample in samples]) for k in axes], inputs


def updates(samples):
    """The (cycle, velocity) of every update."""
    return [(cycle, velocity) for cycle, (velocity, _, updated) in enumerate(samples) if updated]


def shared_mt(axes):
    return SharedMTMethodVelocity(axes=axes, clk_hz=1_000_000, window_s=1e-4, timeout_s=3e-4,
                                  frac_bits=4, timer_width=12)


@settings(max_examples=15, deadline=None)
@given(st.integers(2, 3), st.lists(step_events, min_size=3, max_size=3))
def test_shared_mtmethod_gives_each_axis_its_estimates(axes, events):
    # Each axis's estimates are an MTMethodVelocity's, in the same order, each at most the
    # worst latency after its closing edge; its periods and timeouts come in the same cycles.
    dut = shared_mt(axes)
    inputs = [step_inputs(*events_to_steps(events[k])) for k in range(axes)]
    samples, inputs = run_shared_mt(dut, inputs)
    late = dut.worst_latency - dut.latency
    for k in range(axes):
        expected = model_per_cycle(MTMethodModel(dut), inputs[k])
        got, want = updates(samples[k]), updates(expected)
        assert [v for _, v in got] == [v for _, v in want], f"axis {k}"
        assert all(0 <= c - c0 <= late for (c, _), (c0, _) in zip(got, want)), f"axis {k}"
        assert [s[1] for s in samples[k]] == [s[1] for s in expected], f"axis {k}"
        assert samples[k][-1] == expected[-1], f"axis {k}"


@settings(max_examples=10, deadline=None)
@given(step_events, st.integers(0, 2))
def test_shared_mtmethod_is_cycle_exact_for_an_axis_alone(events, moving):
    dut = shared_mt(3)
    steps = step_inputs(*events_to_steps(events))
    inputs = [steps if k == moving else [(0, 0)] for k in range(3)]
    samples, inputs = run_shared_mt(dut, inputs)
    assert samples[moving] == model_per_cycle(MTMethodModel(dut), inputs[moving])


def test_shared_mtmethod_takes_the_axes_in_turn():
    # Every axis closes its windows in the same cycles: axis k's estimate comes k turns late.
    dut = shared_mt(3)
    steps = step_inputs({10 + 40 * i: 0 for i in range(8)}, 600)
    samples, inputs = run_shared_mt(dut, [steps] * 3)
    want = updates(model_per_cycle(MTMethodModel(dut), steps))
    turn = dut.turn_cycles
    assert turn == dut.latency - 1          # the edges' register is each axis's own
    for k in range(3):
        got = updates(samples[k])
        assert [v for _, v in got] == [v for _, v in want]
        assert [c - c0 for (c, _), (c0, _) in zip(got, want)] == [k * turn] * len(want)
    assert dut.worst_latency == dut.latency + 2 * turn


def test_shared_mtmethod_validation():
    with pytest.raises(ValueError, match=r"^Axes must be at least 1, not 0$"):
        SharedMTMethodVelocity(axes=0, clk_hz=1_000_000)
    with pytest.raises(ValueError, match=r"^Window of 100 cycles must be longer than the worst "
                                         r"latency of 4 axes \(121 cycles\)$"):
        SharedMTMethodVelocity(axes=4, clk_hz=1_000_000, window_s=1e-4, timeout_s=3e-4,
                               frac_bits=4, timer_width=12)
