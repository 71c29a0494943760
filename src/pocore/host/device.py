"""Host driver for pocore's SPI register file.

A transport moves one frame: it lowers CS, exchanges the bytes full duplex, raises CS and returns
what it received. :class:`Device` builds the frames of :mod:`pocore.regs` on top of it, checks
CRCs and retries, and decodes registers and telemetry.
"""

import dataclasses

from .. import regs
from ..config import DEFAULT_CONFIG, check_config
from ..damping import RELEASE_MS, DampingMode, b_inj_from_si, b_inj_lsb
from ..top import VELOCITY_FRAC_BITS, telemetry_span, unpack_telemetry
from ..top import register_map as top_register_map

__all__ = ["Device", "LinkError", "Telemetry"]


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
    current, iref, pc, damping : float
        Measured current, current reference, PC current and injected damping current, in
        amperes.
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
    damping: float
    raw: dict


class Device:
    """Register-level access to a pocore core.

    Parameters
    ----------
    transport : object
        Has ``exchange(data: bytes) -> bytes``, one CS-framed full-duplex transfer.
    config : CoreConfig
        What the core is built for (:mod:`pocore.config`); it gives the register map and the
        scales of :meth:`telemetry`. Default :data:`~pocore.config.DEFAULT_CONFIG`.
    register_map : RegisterMap
        Default: :func:`pocore.top.register_map` of ``config``.
    retries : int
        Attempts per read whose response fails its CRC. Default 3.
    m_window_s : float
        The M-method window, for :meth:`telemetry`. Default 1 ms.
    """
    def __init__(self, transport, config=DEFAULT_CONFIG, *, register_map=None, retries=3,
                 m_window_s=1e-3):
        check_config(config)
        self.transport = transport
        self.config = config
        self.map = register_map if register_map is not None else top_register_map(config)
        self.retries = retries
        self.current_lsb = config.current_lsb
        self.energy_lsb = config.energy_lsb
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
            dissipated=raw["dissipated"] * self.energy_lsb,
            damping=raw["damping"] * self.current_lsb, raw=raw)

    def b_inj_from_si(self, damping):
        """Return the ``b_inj`` register value nearest ``damping`` N·m·s/rad.

        Raises
        ------
        ValueError
            If ``damping`` is negative or beyond what ``b_inj`` holds.
        """
        config = self.config
        return b_inj_from_si(damping, b_inj_lsb(config.kt_n_m_per_a, config.current_lsb,
                                                 config.counts_per_rev))

    def set_damping(self, damping, mode=DampingMode.CONTACT, *, threshold_a=0.0,
                    release_ms=RELEASE_MS):
        """Configure the injected damper: ``damping`` in N·m·s/rad, its :class:`DampingMode`,
        the contact threshold on ``|f2|`` in amperes and the release time in milliseconds.

        Raises
        ------
        ValueError
            If a value does not fit its register.
        """
        mode = DampingMode(mode)
        self.write("b_inj", self.b_inj_from_si(damping))
        self.write("damping_threshold", round(threshold_a / self.current_lsb))
        self.write("damping_release_ms", release_ms)
        self.write("damping_mode", mode.value)
