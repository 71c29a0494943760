# amaranth: UnusedElaboratable=no
import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore.damping import SPEED_MAX, DampingInjector, DampingMode, damping_mode
from pocore.models import DampingModel, damping_current
from pocore.sim.testbench import run_simulation

# A 4 kHz clock: the release timer's millisecond is 4 cycles, so short runs exercise it.
CLK_HZ = 4000


def simulate(dut, cycles, **settings_):
    """Drive ``cycles`` (a list of ``(velocity, f2)``) into the block with ``settings_``,
    compare it with the model in every cycle, check the direction and standstill properties,
    and return the ``damping`` of every cycle."""
    model = DampingModel(dut).configure(**settings_)
    shown = []

    async def testbench(ctx):
        for name, value in settings_.items():
            ctx.set(getattr(dut, name), value)
        for velocity, f2 in cycles:
            ctx.set(dut.velocity, velocity)
            ctx.set(dut.estimate.moving, velocity != 0)
            ctx.set(dut.f2, f2)
            damping, engaged = model.step(velocity=velocity, f2=f2)
            assert (ctx.get(dut.damping), ctx.get(dut.engaged)) == (damping, engaged)
            # It never pushes along the estimate, and it is 0 while the estimate is 0.
            assert damping * velocity <= 0
            assert velocity != 0 or damping == 0
            shown.append(damping)
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=CLK_HZ)
    return shown


velocities = st.one_of(st.integers(-(1 << 20), 1 << 20), st.sampled_from([0, 0, 0]),
                       st.integers(-(1 << 33), (1 << 33) - 1))
cycle_inputs = st.tuples(velocities, st.integers(-400, 400))


@settings(max_examples=40, deadline=None)
@given(st.lists(cycle_inputs, min_size=1, max_size=60),
       st.sampled_from(list(DampingMode)), st.integers(0, (1 << 16) - 1),
       st.integers(0, 300), st.integers(0, 4))
def test_matches_model(cycles, mode, b_inj, threshold, release_ms):
    dut = DampingInjector(clk_hz=CLK_HZ)
    # Hold each input for a few cycles, so that the pipeline shows steady values too.
    held = [inputs for inputs in cycles for _ in range(3)]
    simulate(dut, held, mode=mode, b_inj=b_inj, threshold=threshold, release_ms=release_ms)


def test_steady_velocity_gives_the_damping_law():
    dut = DampingInjector(clk_hz=CLK_HZ)
    b_inj = dut.b_inj_from_si(2e-3)
    for counts_per_s in (300, -300, 5000, -70_000):
        velocity = counts_per_s << dut.frac_bits
        shown = simulate(dut, [(velocity, 0)] * 8, mode=DampingMode.ALWAYS, b_inj=b_inj)
        expected = damping_current(b_inj, velocity, dut.frac_bits)
        assert shown[-1] == expected
        speed = min(abs(counts_per_s), SPEED_MAX)
        assert expected == -math.copysign(b_inj * speed // (1 << 16), counts_per_s)
    # 2e-3 N·m·s/rad against b·ω/Kt, in amperes: below it by less than one current LSB.
    for counts_per_s in (300, 5000):
        omega = counts_per_s * 2 * math.pi / 4096
        amperes = -damping_current(b_inj, counts_per_s << dut.frac_bits, dut.frac_bits) * \
            dut.current_lsb
        exact = dut.b_inj_lsb * b_inj * omega / 23.5e-3
        assert 0 <= exact - amperes < dut.current_lsb


def test_magnitude_saturates():
    dut = DampingInjector(clk_hz=CLK_HZ)
    velocity = ((1 << 33) - 1)
    shown = simulate(dut, [(velocity, 0)] * 6, mode=DampingMode.ALWAYS, b_inj=(1 << 16) - 1)
    assert shown[-1] == -((1 << 15) - 1)


def test_contact_mode_releases_after_release_ms():
    dut = DampingInjector(clk_hz=CLK_HZ)
    velocity = 1000 << dut.frac_bits
    cycles = [(velocity, -200)] * 10 + [(velocity, 0)] * 40
    shown = simulate(dut, cycles, mode=DampingMode.CONTACT, b_inj=1 << 14, threshold=100,
                     release_ms=3)
    assert shown[8] == -250                                # engaged in contact
    # Released 3 ms (12 cycles, to within one millisecond) after contact ends, with the
    # pipeline's latency.
    released = next(n for n in range(10, 50) if shown[n] == 0)
    assert 10 + 2 * 4 <= released <= 10 + 4 * 4 + DampingInjector.LATENCY
    assert all(value == 0 for value in shown[released:])


def test_off_mode_and_contact_threshold():
    dut = DampingInjector(clk_hz=CLK_HZ)
    velocity = -(800 << dut.frac_bits)
    assert set(simulate(dut, [(velocity, -500)] * 10, mode=DampingMode.OFF,
                        b_inj=1 << 15)) == {0}
    # |f2| at the threshold is not contact; one LSB above it is.
    shown = simulate(dut, [(velocity, 40)] * 10 + [(velocity, -41)] * 10,
                     mode=DampingMode.CONTACT, b_inj=1 << 15, threshold=40)
    assert shown[8] == 0 and shown[-1] == 400


@pytest.mark.parametrize("kwargs, error, message", [
    ({"clk_hz": 500}, ValueError, "at least 1000 Hz, not 500"),
    ({"velocity_width": 1}, ValueError, "Velocity width must be at least 2"),
    ({"frac_bits": 40}, ValueError, "Fractional bits must be at most 32"),
    ({"kt": -1.0}, ValueError, "Torque constant must be positive"),
    ({"frac_bits": 2.5}, TypeError, "Fractional bits must be an integer"),
])
def test_parameters_are_validated(kwargs, error, message):
    with pytest.raises(error, match=message):
        DampingInjector(**kwargs)


def test_b_inj_from_si():
    dut = DampingInjector()
    assert dut.b_inj_lsb == pytest.approx(1.018e-6, rel=1e-3)
    assert dut.b_inj_from_si(2e-3) == round(2e-3 / dut.b_inj_lsb)
    with pytest.raises(ValueError, match="Damping must be at least 0"):
        dut.b_inj_from_si(-1e-3)
    with pytest.raises(ValueError, match="beyond the largest b_inj"):
        dut.b_inj_from_si(1.0)


@pytest.mark.parametrize("given, mode", [(DampingMode.ALWAYS, DampingMode.ALWAYS),
                                         (2, DampingMode.CONTACT), ("off", DampingMode.OFF),
                                         ("contact", DampingMode.CONTACT)])
def test_a_damping_mode_by_value_or_name(given, mode):
    assert damping_mode(given) is mode


@pytest.mark.parametrize("given", ["CONTACT", "sometimes", 3, True, None])
def test_no_other_damping_mode(given):
    with pytest.raises(ValueError, match=rf"^Damping mode must be a DampingMode, its value or one "
                                         rf"of 'off', 'always', 'contact', not "
                                         rf"{re.escape(repr(given))}$"):
        damping_mode(given)
