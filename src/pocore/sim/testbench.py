"""Simulation helpers shared by the tests and the benchmarks.

Testbenches here follow Glasgow's pattern of devices written as testbenches: the encoder driver
feeds a design's ``a``/``b`` inputs from an :class:`~pocore.plant.motor.EdgeList`, the ``…Pins``
classes act as the parts on the other end of a design's pins, and recorders collect what the
design reports.
"""

import math
import os

from amaranth.hdl import Module
from amaranth.lib import wiring
from amaranth.lib.wiring import Out
from amaranth.sim import Simulator

__all__ = [
    "CycleCounter", "drive_encoder", "record_updates", "sample_periodically", "run_simulation",
    "strobe", "AD7476APins", "AD7476ATimingError", "SPIMasterPins",
]


class CycleCounter(wiring.Component):
    """Free-running cycle counter, so that testbenches can timestamp events they wait for.

    Members
    -------
    cycle : Out(unsigned(width))
        Clock cycles since reset.
    """
    def __init__(self, width=48):
        super().__init__({"cycle": Out(width)})

    def elaborate(self, platform):
        m = Module()
        m.d.sync += self.cycle.eq(self.cycle + 1)
        return m


def drive_encoder(a, b, rows, *, initial=(0, 0), end_cycle=None):
    """Return a testbench that drives ``a`` and ``b`` from ``(cycle, a, b)`` rows.

    The levels of a row appear in cycle ``cycle``: a flip-flop first samples them at the clock
    edge that ends that cycle, as it would sample an asynchronous input. If ``end_cycle`` is
    given, rows from then on are dropped and the testbench returns in that cycle.
    """
    async def testbench(ctx):
        now = 0
        ctx.set(a, initial[0])
        ctx.set(b, initial[1])
        for cycle, level_a, level_b in rows:
            if end_cycle is not None and cycle >= end_cycle:
                break
            if cycle > now:
                await ctx.tick().repeat(cycle - now)
                now = cycle
            ctx.set(a, level_a)
            ctx.set(b, level_b)
        if end_cycle is not None and end_cycle > now:
            await ctx.tick().repeat(end_cycle - now)
    return testbench


def record_updates(counter, updated, values, log):
    """Return a background testbench that appends ``(cycle, *values)`` to ``log`` on updates.

    ``updated`` must be a registered strobe. The testbench sleeps until it rises, then samples
    settled values at the end of each cycle for as long as it stays high, which is much cheaper
    than sampling every cycle.
    """
    async def testbench(ctx):
        while True:
            await ctx.posedge(updated)
            while True:
                _, _, strobe, cycle, *sampled = await ctx.tick().sample(updated, counter, *values)
                if not strobe:
                    break
                log.append((cycle, *sampled))
    return testbench


def sample_periodically(counter, values, every, log):
    """Return a background testbench that appends ``(cycle, *values)`` to ``log`` every
    ``every`` cycles, as a host polling the design at a fixed rate would see it."""
    async def testbench(ctx):
        while True:
            _, _, cycle, *sampled = await ctx.tick().sample(counter, *values)
            log.append((cycle, *sampled))
            await ctx.tick().repeat(every - 1)
    return testbench


async def strobe(ctx, signals):
    """In a testbench, set every one of ``signals`` to 1 for one cycle (their strobe)."""
    for signal in signals:
        ctx.set(signal, 1)
    await ctx.tick()
    for signal in signals:
        ctx.set(signal, 0)


def run_simulation(design, testbenches, *, clk_hz, background=(), vcd=None):
    """Simulate ``design`` with a clock of ``clk_hz`` until every foreground testbench returns.

    If ``vcd`` is a path (or the environment variable ``POCORE_VCD`` names one), a waveform is
    written there.
    """
    sim = Simulator(design)
    sim.add_clock(1 / clk_hz)
    for testbench in testbenches:
        sim.add_testbench(testbench)
    for testbench in background:
        sim.add_testbench(testbench, background=True)
    vcd = vcd or os.environ.get("POCORE_VCD")
    if vcd:
        with sim.write_vcd(vcd):
            sim.run()
    else:
        sim.run()


class AD7476ATimingError(AssertionError):
    """The design broke the AD7476A's interface timing."""


class AD7476APins:
    """Pin-level model of an AD7476A for testbenches that step one clock cycle at a time.

    Call :meth:`cycle` once per cycle with the CS and SCLK levels the design drives in that
    cycle; it returns the SDO level to drive in the same cycle. CS falling samples the input
    (``convert()`` returns the 12-bit code) and presents the first leading zero; each SCLK falling
    edge presents the next bit: four zeros, then the code MSB first. The model checks the part's
    timing and raises :class:`AD7476ATimingError` on a violation: SCLK above 20 MHz, SCLK falling
    with CS, CS high for less than t_QUIET (50 ns), or CS rising after other than 16 SCLK falling
    edges.

    Parameters
    ----------
    clk_hz : float
        The design's clock frequency, in hertz.
    convert : callable
        Returns the code of a conversion; called when CS falls.
    """
    def __init__(self, clk_hz, convert):
        self.convert = convert
        self.min_fall_cycles = math.ceil(50e-9 * clk_hz - 1e-9)
        self.quiet_cycles = math.ceil(50e-9 * clk_hz - 1e-9)
        self.conversions = 0
        self._cs, self._sclk = 1, 1
        self._cs_rose = None
        self._cs_fell = None
        self._falls = 0
        self._last_fall = None
        self._bits = [0] * 16
        self._sdo = 0

    def cycle(self, now, cs, sclk):
        """Return SDO for cycle ``now``, given the design's CS and SCLK in that cycle."""
        if self._cs and not cs:
            if self._cs_rose is not None and now - self._cs_rose < self.quiet_cycles:
                raise AD7476ATimingError(
                    f"CS high for {now - self._cs_rose} cycles before cycle {now}, below t_QUIET")
            if self._sclk and not sclk:
                raise AD7476ATimingError(f"SCLK fell with CS in cycle {now}")
            code = self.convert()
            self._bits = [0, 0, 0, 0] + [(code >> k) & 1 for k in range(11, -1, -1)]
            self._falls, self._last_fall, self._cs_fell = 0, None, now
            self._sdo = self._bits[0]
            self.conversions += 1
        elif not cs and self._sclk and not sclk:
            if self._last_fall is not None and now - self._last_fall < self.min_fall_cycles:
                raise AD7476ATimingError(f"SCLK above 20 MHz in cycle {now}")
            self._falls += 1
            self._last_fall = now
            self._sdo = self._bits[self._falls] if self._falls < 16 else 0
        elif not self._cs and cs:
            if self._falls != 16:
                raise AD7476ATimingError(
                    f"CS rose after {self._falls} SCLK falling edges in cycle {now}")
            self._cs_rose = now
            self._sdo = 0
        self._cs, self._sclk = cs, sclk
        return self._sdo


class SPIMasterPins:
    """A mode-0 SPI master in a testbench: drives CS, SCLK and MOSI, samples MISO.

    Parameters
    ----------
    cs_n, sclk, mosi, miso : Signal
        The pins of the design.
    half_period : int
        Clock cycles per SCLK half period (2 gives SCLK at a quarter of the clock).
    """
    def __init__(self, cs_n, sclk, mosi, miso, *, half_period=2):
        self.cs_n, self.sclk, self.mosi, self.miso = cs_n, sclk, mosi, miso
        self.half_period = half_period

    async def frame(self, ctx, data, *, bits=None, gap=4):
        """Clock ``data`` out (``bits`` of it, if given) within one CS low; return the bytes
        read back (a partial last byte is dropped)."""
        bits = 8 * len(data) if bits is None else bits
        received, current = [], 0
        ctx.set(self.cs_n, 0)
        await ctx.tick().repeat(self.half_period)
        for k in range(bits):
            byte = data[k // 8]
            ctx.set(self.mosi, (byte >> (7 - k % 8)) & 1)
            await ctx.tick().repeat(self.half_period)
            current = (current << 1) | ctx.get(self.miso)      # sampled at the rising edge
            ctx.set(self.sclk, 1)
            await ctx.tick().repeat(self.half_period)
            ctx.set(self.sclk, 0)
            if k % 8 == 7:
                received.append(current)
                current = 0
        await ctx.tick().repeat(self.half_period)
        ctx.set(self.cs_n, 1)
        if gap:
            await ctx.tick().repeat(gap)
        return received
