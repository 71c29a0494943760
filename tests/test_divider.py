# amaranth: UnusedElaboratable=no
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore.divider import SequentialDivider
from pocore.models import DividerModel, divide
from pocore.sim.testbench import run_simulation


def _divide(dut, pairs):
    """Feed requests back to back; return [(cycle_accepted, cycle_valid, quotient, remainder)]."""
    results = []

    async def testbench(ctx):
        cycle = 0
        for dividend, divisor in pairs:
            ctx.set(dut.request.payload.dividend, dividend)
            ctx.set(dut.request.payload.divisor, divisor)
            ctx.set(dut.request.valid, 1)
            ctx.set(dut.result.ready, 1)
            while not ctx.get(dut.request.ready):
                await ctx.tick()
                cycle += 1
            accepted = cycle
            await ctx.tick()
            cycle += 1
            ctx.set(dut.request.valid, 0)
            while not ctx.get(dut.result.valid):
                await ctx.tick()
                cycle += 1
            results.append((accepted, cycle, ctx.get(dut.result.payload.quotient),
                            ctx.get(dut.result.payload.remainder)))

    run_simulation(dut, [testbench], clk_hz=1e6)
    return results


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(0, (1 << 20) - 1), st.integers(1, (1 << 8) - 1)),
                min_size=1, max_size=8))
def test_matches_divmod(pairs):
    # 20-bit dividend, 8-bit divisor, 14-bit quotient: keep only requests whose quotient fits.
    pairs = [(n, d) for n, d in pairs if n >> 14 < d] or [(1000, 7)]
    dut = SequentialDivider(20, 8, 14)
    results = _divide(dut, pairs)
    for (n, d), (accepted, valid, q, r) in zip(pairs, results):
        assert (q, r) == DividerModel(dut).step(n, d) == divmod(n, d)
        assert valid - accepted == dut.latency


def test_extremes():
    dut = SequentialDivider(16, 16)
    results = _divide(dut, [(0xFFFF, 1), (0xFFFF, 0xFFFF), (0, 0xFFFF), (0xFFFE, 0xFFFF)])
    assert [(q, r) for _, _, q, r in results] == [(0xFFFF, 0), (1, 0), (0, 0), (0, 0xFFFE)]


def test_model_rejects_overflow():
    with pytest.raises(ValueError, match=r"^Divisor must be positive, not 0$"):
        divide(1, 0, 8)
    with pytest.raises(ValueError, match=r"^Quotient of 256 / 1 does not fit in 8 bits$"):
        divide(256, 1, 8)


def test_abort_drops_the_division():
    dut = SequentialDivider(16, 8)
    seen = {}

    async def testbench(ctx):
        ctx.set(dut.result.ready, 1)
        ctx.set(dut.request.payload.dividend, 1000)
        ctx.set(dut.request.payload.divisor, 7)
        ctx.set(dut.request.valid, 1)
        await ctx.tick()                                 # accepted
        ctx.set(dut.request.valid, 0)
        await ctx.tick().repeat(5)
        ctx.set(dut.abort, 1)
        ctx.set(dut.request.valid, 1)
        ctx.set(dut.request.payload.dividend, 500)
        seen["ready_while_aborting"] = ctx.get(dut.request.ready)
        await ctx.tick()
        ctx.set(dut.abort, 0)
        seen["ready_after"] = ctx.get(dut.request.ready)
        await ctx.tick()                                 # the new request is accepted
        ctx.set(dut.request.valid, 0)
        valid = []
        for _ in range(2 * dut.latency):
            valid.append(ctx.get(dut.result.valid))
            if valid[-1]:
                seen.setdefault("quotient", ctx.get(dut.result.payload.quotient))
            await ctx.tick()
        seen["results"] = sum(valid)
        seen["latency"] = valid.index(1) + 1

    run_simulation(dut, [testbench], clk_hz=1e6)
    assert seen["ready_while_aborting"] == 0 and seen["ready_after"] == 1
    assert seen["results"] == 1 and seen["quotient"] == 500 // 7      # only the second one
    assert seen["latency"] == dut.latency


def test_interval():
    assert SequentialDivider(40, 24).interval == 42


@pytest.mark.parametrize("kwargs, error, message", [
    ({"dividend_width": 0, "divisor_width": 8}, ValueError,
     r"^Dividend width must be at least 1, not 0$"),
    ({"dividend_width": 8, "divisor_width": "8"}, TypeError,
     r"^Divisor width must be an integer, not '8'$"),
    ({"dividend_width": 8, "divisor_width": 8, "quotient_width": 0}, ValueError,
     r"^Quotient width must be at least 1, not 0$"),
])
def test_validation(kwargs, error, message):
    with pytest.raises(error, match=message):
        SequentialDivider(**kwargs)
