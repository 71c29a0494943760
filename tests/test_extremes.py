# amaranth: UnusedElaboratable=no
# Parameters at and past their limits: every block either elaborates to RTLIL or refuses the
# parameters with TypeError or ValueError; nothing else escapes.
import pytest
from amaranth.back import rtlil
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pocore.current_loop import ADCReader, CurrentChannel
from pocore.po_pc import PassivityController
from pocore.pwm import PWM
from pocore.sim.emulators import EncoderEmulator, SPIMasterEmulator
from pocore.tmethod import MMethodVelocity, MTMethodVelocity, QuadratureDecoder, TMethodVelocity

CLOCKS = st.sampled_from([1, 1_000, 1_000_000, 12_000_000, 24_000_000, 200_000_000, 10 ** 10])
INTS = st.integers(min_value=-2, max_value=70)

BLOCKS = {
    "decoder": (lambda w, f: QuadratureDecoder(position_width=w, filter_cycles=f),
                st.tuples(INTS, INTS)),
    "tmethod": (lambda clk, tw, fb, t: TMethodVelocity(clk_hz=clk, timer_width=tw, frac_bits=fb,
                                                        timeout_s=t),
                st.tuples(CLOCKS, INTS, INTS, st.sampled_from([1e-9, 1e-4, 0.1, 10.0]))),
    "mmethod": (lambda clk, w: MMethodVelocity(clk_hz=clk, window_s=w),
                st.tuples(CLOCKS, st.sampled_from([1e-9, 1e-6, 1e-3, 1.0, 100.0]))),
    "mtmethod": (lambda clk, tw, fb: MTMethodVelocity(clk_hz=clk, timer_width=tw, frac_bits=fb),
                 st.tuples(CLOCKS, INTS, INTS)),
    "po_pc": (lambda pw, vw, tw: PassivityController(po_width=pw, velocity_width=vw,
                                                     timer_width=tw),
              st.tuples(INTS, INTS, INTS)),
    "pwm": (lambda clk, hz, dt: PWM(clk_hz=clk, pwm_hz=hz, dead_time_width=dt),
            st.tuples(CLOCKS, st.sampled_from([1.0, 100e3, 6e6, 1e9]), INTS)),
    "adc": (lambda clk, sclk: ADCReader(clk_hz=clk, sclk_hz=sclk),
            st.tuples(CLOCKS, st.sampled_from([1.0, 1e6, 12e6, 20e6, 21e6]))),
    "channel": (lambda clk, hz: CurrentChannel(clk_hz=clk, pwm_hz=hz),
                st.tuples(CLOCKS, st.sampled_from([1e3, 100e3, 1e6]))),
    "encoder_model": (lambda s: EncoderEmulator(spacing=s), st.tuples(INTS)),
    "spi_model": (lambda n, h, g: SPIMasterEmulator(max_bytes=n, half_period=h, gap=g),
                  st.tuples(INTS, INTS, INTS)),
}


@pytest.mark.parametrize("name", list(BLOCKS))
def test_block_elaborates_or_refuses_its_parameters(name):
    make, strategy = BLOCKS[name]
    outcomes = set()

    @settings(max_examples=12, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(strategy)
    def check(parameters):
        try:
            block = make(*parameters)
        except (TypeError, ValueError) as error:
            assert str(error), "an error without a message"
            outcomes.add("refused")
            return
        rtlil.convert(block)
        outcomes.add("built")

    check()
    assert outcomes, name
