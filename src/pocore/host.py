"""Host driver for pocore's SPI register file, with a simulation and an FTDI transport.

A transport moves one frame: it lowers CS, exchanges the bytes full duplex, raises CS and returns
what it received. :class:`Device` builds the frames of :mod:`pocore.regs` on top of it, checks
CRCs and retries, and decodes registers and telemetry.
"""

import collections
import dataclasses
import math

from amaranth.sim import Simulator

from . import regs
from .po_pc import energy_lsb
from .sim import SPIMasterPins
from .top import VELOCITY_FRAC_BITS, telemetry_span, unpack_telemetry
from .top import register_map as top_register_map

__all__ = ["Device", "LinkError", "Telemetry", "SimTransport", "PyFtdiTransport"]


class LinkError(RuntimeError):
    """A transfer kept failing after every retry."""


@dataclasses.dataclass(frozen=True)
class Telemetry:
    """One coherent telemetry burst, in SI units (raw values in ``raw``).

    Members
    -------
    sample_count : int
        Current samples taken (wrapping 16-bit counter).
    status : int
        The ``status`` register.
    position : int
        Encoder position, in counts.
    velocity, velocity_mt : float
        T- and M/T-method velocities, in counts per second.
    velocity_m : float
        M-method velocity, in counts per second.
    period : int
        T-method period, in clock cycles.
    current, iref, pc : float
        Measured current, current reference and PC current, in amperes.
    po, dissipated : float
        Observed and dissipated energy, in joules.
    raw : dict
        Every register's decoded integer value.
    """
    sample_count: int
    status: int
    position: int
    velocity: float
    period: int
    velocity_m: float
    velocity_mt: float
    current: float
    iref: float
    pc: float
    po: float
    dissipated: float
    raw: dict


class Device:
    """Register-level access to a pocore core.

    Parameters
    ----------
    transport : object
        Has ``exchange(data: bytes) -> bytes``, one CS-framed full-duplex transfer.
    register_map : RegisterMap
        Default: :func:`pocore.top.register_map`.
    retries : int
        Attempts per read whose response fails its CRC. Default 3.
    current_lsb, kt, counts_per_rev : float
        Scales for :meth:`telemetry`. Defaults match :class:`~pocore.top.Top`.
    m_window_s : float
        The M-method window, for :meth:`telemetry`. Default 1 ms.
    """
    def __init__(self, transport, register_map=None, *, retries=3, current_lsb=3.3 / 4096 / 0.185,
                 kt=23.5e-3, counts_per_rev=4096, m_window_s=1e-3):
        self.transport = transport
        self.map = register_map if register_map is not None else top_register_map()
        self.retries = retries
        self.current_lsb = current_lsb
        self.energy_lsb = energy_lsb(kt, current_lsb, counts_per_rev)
        self.m_window_s = m_window_s

    def read_bytes(self, address, length):
        """Read ``length`` bytes from ``address`` in one burst, retrying bad responses.

        Raises
        ------
        LinkError
            If every attempt came back with a bad CRC.
        """
        last = None
        for _ in range(self.retries):
            received = self.transport.exchange(regs.encode_read(address, length))
            try:
                return regs.check_read_response(address, length, received)
            except ValueError as error:
                last = error
        raise LinkError(f"Read of {length} bytes at 0x{address:02x} failed: {last}")

    def write_bytes(self, address, data):
        """Write ``data`` at ``address`` in one frame."""
        self.transport.exchange(regs.encode_write(address, bytes(data)))

    def read(self, name):
        """Read one register by name and decode it."""
        address, register = self.map[name]
        raw = int.from_bytes(self.read_bytes(address, register.size), "little")
        return register.decode(raw)

    def write(self, name, value):
        """Write one register by name.

        Raises
        ------
        ValueError
            If the register is read-only or ``value`` does not fit.
        """
        address, register = self.map[name]
        if register.access == "r":
            raise ValueError(f"Register {name!r} is read-only")
        raw = register.encode(value)
        self.write_bytes(address, raw.to_bytes(register.size, "little"))

    def write_checked(self, name, value):
        """Write one register, then confirm from ``link_frames`` that the frame was accepted,
        retrying if it was not.

        Raises
        ------
        LinkError
            If no attempt was accepted.
        """
        for _ in range(self.retries):
            before = self.read("link_frames")
            self.write(name, value)
            after = self.read("link_frames")
            if (after - before) & 0xFFFF == 2:       # the write and the first read
                return
        raise LinkError(f"Write of {name!r} was not accepted")

    def telemetry(self):
        """Read the telemetry block in one burst and decode it."""
        raw = unpack_telemetry(self.map, self.read_bytes(*telemetry_span(self.map)))
        velocity_lsb = 2.0 ** -VELOCITY_FRAC_BITS
        return Telemetry(
            sample_count=raw["sample_count"], status=raw["status"], position=raw["position"],
            velocity=raw["velocity"] * velocity_lsb, period=raw["period"],
            velocity_m=raw["velocity_m"] / self.m_window_s,
            velocity_mt=raw["velocity_mt"] * velocity_lsb,
            current=raw["current"] * self.current_lsb, iref=raw["iref"] * self.current_lsb,
            pc=raw["pc"] * self.current_lsb, po=raw["po"] * self.energy_lsb,
            dissipated=raw["dissipated"] * self.energy_lsb, raw=raw)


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


class PyFtdiTransport:
    """An FTDI MPSSE SPI port through pyftdi (``pip install pocore[ftdi]``).

    Parameters
    ----------
    url : str
        pyftdi device URL. Default ``"ftdi://ftdi:2232h/1"``.
    frequency : float
        SCLK frequency, in hertz; at most a quarter of the core's clock.
    port : object
        An already opened port with pyftdi's ``exchange(out, duplex=True)``; ``url`` and
        ``frequency`` are then unused.
    """
    def __init__(self, url="ftdi://ftdi:2232h/1", *, frequency=1e6, port=None):
        if port is None:
            from pyftdi.spi import SpiController
            controller = SpiController()
            controller.configure(url)
            port = controller.get_port(cs=0, freq=frequency, mode=0)
        self._port = port

    def exchange(self, data):
        """Clock ``data`` through in one frame; return the received bytes."""
        return bytes(self._port.exchange(bytes(data), duplex=True))
