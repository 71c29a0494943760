"""Per-cycle simulation helpers for the tests."""

from pocore.sim.testbench import run_simulation


def run_per_cycle(dut, ports, rows, outputs, *, clk_hz=1e6):
    """Drive ``dut`` one cycle at a time and sample its outputs in every cycle.

    ``rows`` has one tuple per cycle, holding the values of ``ports`` in that cycle. Returns a
    list with one tuple per cycle: the values of ``outputs`` shown in that cycle.
    """
    samples = []

    async def testbench(ctx):
        for values in rows:
            for port, value in zip(ports, values):
                ctx.set(port, value)
            samples.append(tuple(ctx.get(port) for port in outputs))
            await ctx.tick()

    run_simulation(dut, [testbench], clk_hz=clk_hz)
    return samples


def model_per_cycle(model, inputs):
    """Run a cycle-exact model over the same per-cycle input rows as :func:`run_per_cycle`."""
    return [model.step(*row) for row in inputs]
