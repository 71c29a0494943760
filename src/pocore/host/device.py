"""Host driver for pocore's SPI register file.

A transport moves one frame: it lowers CS, exchanges the bytes full duplex, raises CS and returns
what it received. :class:`Device` builds the frames of :mod:`pocore.regs` on top of it, checks
CRCs and retries, and decodes registers and telemetry.
"""

import dataclasses
import functools

from .. import regs
from .._validate import check_int, check_real
from ..config import DEFAULT_CONFIG, check_config
from ..damping import RELEASE_MS, DampingMode, b_inj_from_si, b_inj_lsb, damping_mode
from ..po_pc import charged_source
from ..top import CONTROL, FEATURE_FLAGS, VELOCITY_FRAC_BITS, telemetry_span, unpack_telemetry
from ..top import register_map as top_register_map

__all__ = ["Device", "AxisDevice", "LinkError", "Telemetry"]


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
    axes : int
        The core's axes (``Top(axes=N)``), 1 to :data:`~pocore.regs.MAX_AXES`. Default 1.
        Every access takes an ``axis``: 0 to ``axes - 1``, or
        :data:`~pocore.regs.ALL_AXES` for every axis at once (a write to all, or a read that
        returns every axis's bytes in turn). In a core of one axis, ``ALL_AXES`` is axis 0.
    retries : int
        Attempts per read whose response fails its CRC. Default 3.
    m_window_s : float
        The M-method window, for :meth:`telemetry`. Default 1 ms.

    Raises
    ------
    TypeError, ValueError
        If ``axes`` is not an ``int`` from 1 to :data:`~pocore.regs.MAX_AXES`, ``retries`` not
        an ``int`` of at least 1, or ``m_window_s`` not a positive number.
    """
    def __init__(self, transport, config=DEFAULT_CONFIG, *, register_map=None, axes=1,
                 retries=3, m_window_s=1e-3):
        check_config(config)
        self.transport = transport
        self.config = config
        self.map = register_map if register_map is not None else top_register_map(config)
        self.axes = check_int("Axes", axes, minimum=1, maximum=regs.MAX_AXES)
        # With no attempt at all, a read would fail without a frame sent.
        self.retries = check_int("Retries", retries, minimum=1)
        self.current_lsb = config.current_lsb
        self.energy_lsb = config.energy_lsb
        self.m_window_s = check_real("M-method window", m_window_s, positive=True)

    def on_axis(self, axis):
        """Return a view of this driver whose accesses (``read``, ``write``, ``write_checked``,
        ``telemetry``, ``set_damping``, ``read_bytes``, ``write_bytes``) address ``axis`` unless
        told otherwise, for code written for a core of one axis.

        Raises
        ------
        ValueError
            If the core has no such axis.
        """
        return AxisDevice(self, self._frame_axis(axis))

    def _frame_axis(self, axis):
        """The axis field for ``axis``, checked against the core's axes."""
        if axis == regs.ALL_AXES:
            return axis if self.axes > 1 else 0
        return check_int("Axis", axis, minimum=0, maximum=self.axes - 1)

    def read_bytes(self, address, length, *, axis=0):
        """Read ``length`` bytes from ``address`` of ``axis`` in one burst, retrying bad
        responses; for :data:`~pocore.regs.ALL_AXES`, ``axes * length`` bytes, every axis's in
        turn.

        Raises
        ------
        LinkError
            If every attempt came back with a bad CRC.
        ValueError
            If the core has no such axis.
        """
        axis = self._frame_axis(axis)
        last = None
        for _ in range(self.retries):
            received = self.transport.exchange(regs.encode_read(address, length, axis=axis,
                                                                axes=self.axes))
            try:
                return regs.check_read_response(address, length, received, axis=axis,
                                                axes=self.axes)
            except ValueError as error:
                last = error
        raise LinkError(f"Read of {length} bytes at 0x{address:02x} failed: {last}")

    def write_bytes(self, address, data, *, axis=0):
        """Write ``data`` at ``address`` of ``axis`` (of every axis, for
        :data:`~pocore.regs.ALL_AXES`) in one frame."""
        self.transport.exchange(regs.encode_write(address, bytes(data),
                                                  axis=self._frame_axis(axis)))

    def read(self, name, *, axis=0):
        """Read one register of ``axis`` by name and decode it (for
        :data:`~pocore.regs.ALL_AXES`, a list of every axis's value)."""
        address, register = self.map[name]
        data = self.read_bytes(address, register.size, axis=axis)
        values = [register.decode(int.from_bytes(data[k:k + register.size], "little"))
                  for k in range(0, len(data), register.size)]
        return values if axis == regs.ALL_AXES else values[0]

    def write(self, name, value, *, axis=0):
        """Write one register of ``axis`` (of every axis, for :data:`~pocore.regs.ALL_AXES`)
        by name.

        Raises
        ------
        ValueError
            If the register is read-only, ``value`` does not fit, or the core has no such axis.
        """
        address, register = self.map[name]
        if register.access == "r":
            raise ValueError(f"Register {name!r} is read-only")
        raw = register.encode(value)
        self.write_bytes(address, raw.to_bytes(register.size, "little"), axis=axis)

    def write_checked(self, name, value, *, axis=0):
        """Write one register, then confirm from ``link_frames`` that the frame was accepted,
        retrying if it was not.

        Raises
        ------
        LinkError
            If no attempt was accepted.
        """
        for _ in range(self.retries):
            before = self.read("link_frames")
            self.write(name, value, axis=axis)
            after = self.read("link_frames")
            if (after - before) & 0xFFFF == 2:       # the write and the first read
                return
        raise LinkError(f"Write of {name!r} was not accepted")

    def features(self):
        """Read the ``features`` register: return the names of the optional blocks that the
        core has (of :data:`~pocore.top.FEATURES`, in that order), the same for every axis.

        Raises
        ------
        ValueError
            If the register has a bit set that names no block: a core built before the register
            existed reads its address as unmapped, 0xffff.
        """
        bits = self.read("features")
        if bits >> len(FEATURE_FLAGS.bits):
            raise ValueError(f"The core's features register reads 0x{bits:04x}, with bits that "
                             f"name no block: a core built before that register reads 0xffff "
                             f"there")
        return FEATURE_FLAGS.names(bits)

    def energy_source(self, features, *, axis=0):
        """Read the PO's energy source from ``control``; return ``(selected, charged)``: the
        names (of :data:`~pocore.po_pc.SOURCES`) of the source that the register selects and
        of the one whose current a core with ``features`` (:meth:`features`) charges, a
        stand-in where it lacks the selected one (:func:`~pocore.po_pc.charged_source`)."""
        selected = CONTROL.from_bits(self.read("control", axis=axis)).source
        charged = charged_source(selected, mean_source="mean_source" in features,
                                 filtered_source="filtered_source" in features)
        return selected.name.lower(), charged.name.lower()

    def telemetry(self, *, axis=0):
        """Read ``axis``'s telemetry block in one burst and decode it."""
        return self._decode_telemetry(self.read_bytes(*telemetry_span(self.map), axis=axis))

    def telemetry_all(self):
        """Read every axis's telemetry in one burst; return one :class:`Telemetry` per axis.
        Each axis's block is captured as the burst reaches it, one after the other."""
        start, length = telemetry_span(self.map)
        data = self.read_bytes(start, length, axis=regs.ALL_AXES)
        return [self._decode_telemetry(data[k:k + length]) for k in range(0, len(data), length)]

    def _decode_telemetry(self, data):
        raw = unpack_telemetry(self.map, data)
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
                    release_ms=RELEASE_MS, axis=0):
        """Configure ``axis``'s injected damper: ``damping`` in N·m·s/rad, its
        :class:`DampingMode`, the contact threshold on ``|f2|`` in amperes and the release time
        in milliseconds.

        ``mode`` is a :class:`DampingMode` or its name, ``"off"``, ``"always"`` or
        ``"contact"``.

        Raises
        ------
        ValueError
            If a value does not fit its register, ``threshold_a`` is negative or not finite, or
            ``mode`` is no mode. Nothing is written then.
        """
        mode = damping_mode(mode)
        threshold = round(check_real("Contact threshold", threshold_a, minimum=0.0)
                          / self.current_lsb)
        values = {"b_inj": self.b_inj_from_si(damping), "damping_threshold": threshold,
                  "damping_release_ms": release_ms, "damping_mode": mode.value}
        # Every value is checked before the first write, so that a bad one leaves the damper
        # as it was, not half set.
        for name, value in values.items():
            self.map[name][1].encode(value)
        self._frame_axis(axis)
        for name, value in values.items():
            self.write(name, value, axis=axis)


class AxisDevice:
    """A :class:`Device` whose register accesses address one axis by default
    (:meth:`Device.on_axis`); every other attribute is the device's."""
    _BY_AXIS = ("read", "write", "write_checked", "telemetry", "set_damping", "read_bytes",
                "write_bytes")

    def __init__(self, device, axis):
        self.device, self.axis = device, axis

    def __getattr__(self, name):
        attribute = getattr(self.device, name)
        if name in self._BY_AXIS:
            return functools.partial(attribute, axis=self.axis)
        return attribute
