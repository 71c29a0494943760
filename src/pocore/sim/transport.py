"""A :class:`~pocore.host.device.Device` transport into a simulated core."""

import collections
import math

from amaranth.sim import Simulator

from .testbench import SPIMasterPins

__all__ = ["SimTransport"]


class SimTransport:
    """Drives the host SPI pins of a simulated design (a :class:`~pocore.top.Top`).

    Each :meth:`exchange` runs the simulator until the frame has been clocked through. Every
    frame is also appended to ``log`` as ``(sent, received)``.

    Parameters
    ----------
    design : Elaboratable
        The simulated design.
    pins : tuple
        Its ``(cs_n, sclk, mosi, miso)`` signals. Default: those of a ``Top``.
    clk_hz : float
        Clock frequency, in hertz.
    half_period : int
        Clock cycles per SCLK half period. Default 2 (SCLK at clk/4).
    background : iterable
        Extra background testbenches (plant models, the ADC model).
    """
    def __init__(self, design, *, clk_hz, pins=None, half_period=2, background=()):
        if pins is None:
            pins = (design.host_cs_n, design.host_sclk, design.host_mosi, design.host_miso)
        self._spi = SPIMasterPins(*pins, half_period=half_period)
        self._requests = collections.deque()
        self._replies = collections.deque()
        self.log = []
        self.clk_hz = clk_hz
        self._design = design
        self._background = tuple(background)
        self._sim = None

    def _start(self):
        # The simulator is built on first use, so that a transport never used leaves no
        # testbench behind that was never started.
        self._sim = Simulator(self._design)
        self._sim.add_clock(1 / self.clk_hz)

        async def host(ctx):
            while True:
                if self._requests:
                    request = self._requests.popleft()
                    if isinstance(request, int):            # wait that many cycles
                        await ctx.tick().repeat(request)
                        self._replies.append(b"")
                    else:
                        self._replies.append(bytes(await self._spi.frame(ctx, request)))
                else:
                    await ctx.tick()

        self._sim.add_testbench(host, background=True)
        for testbench in self._background:
            self._sim.add_testbench(testbench, background=True)

    def _run(self, request):
        if self._sim is None:
            self._start()
        self._requests.append(request)
        while not self._replies:
            self._sim.advance()
        return self._replies.popleft()

    def exchange(self, data):
        """Clock ``data`` through in one frame; return the received bytes."""
        reply = self._run(bytes(data))
        self.log.append((bytes(data), reply))
        return reply

    def wait(self, seconds):
        """Let the simulation run for ``seconds`` without traffic."""
        self._run(max(1, math.ceil(seconds * self.clk_hz)))
