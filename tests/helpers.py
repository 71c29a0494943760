# amaranth: UnusedElaboratable=no
# (A core from sim_device is elaborated only once its transport carries a frame.)
"""Simulation helpers for the tests: per-cycle runs, and a host driver on a simulated core."""

from pocore.config import CoreConfig
from pocore.host import Device
from pocore.sim.testbench import AD7476APins, run_simulation
from pocore.sim.transport import SimTransport
from pocore.top import Top

#: The clock of the simulated core of :func:`sim_device`, in hertz, and its configuration.
CLK_HZ = 12_000_000
CONFIG = CoreConfig(clk_hz=CLK_HZ)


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


class ModelTransport:
    """Frames through a register file's model (:class:`~pocore.models.RegisterFileModel`), as a
    transport carries them to a core."""
    def __init__(self, model):
        self.model = model

    def exchange(self, data):
        return bytes(self.model.step(data))


def sim_device(**kwargs):
    """Return ``(device, transport)``: a :class:`~pocore.host.Device` on a simulated ``Top``
    whose ADC reads the zero code plus ``adc_offset``."""
    top = Top(CONFIG)
    adc = AD7476APins(CLK_HZ, lambda: 3103 + kwargs.get("adc_offset", 0))

    async def adc_pins(ctx):
        now = 0
        while True:
            ctx.set(top.adc_sdo, adc.cycle(now, ctx.get(top.adc_cs), ctx.get(top.adc_sclk)))
            now += 1
            await ctx.tick()

    transport = SimTransport(top, clk_hz=CLK_HZ, background=[adc_pins])
    return Device(transport, CONFIG), transport
