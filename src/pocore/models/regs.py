"""Model of :class:`pocore.regs.RegisterFile`."""

from ..regs import ALL_AXES, ID_VALUE, LINK_STATUS_BITS, MAX_BURST, READ, WRITE, crc8
from .base import Model

__all__ = ["RegisterFileModel"]


class RegisterFileModel(Model):
    """Frame-level model of a :class:`~pocore.regs.RegisterFile`: what each CS-framed byte
    string does, one step a frame.

    ``values`` holds every register's value by name; the test or host sets ``"r"`` registers in
    it before a frame, as the design would drive them. In a banked register file (``axes``
    above 1), ``banks[k]`` holds axis ``k``'s values and ``values`` is ``banks[0]``; a shared
    register has the same value in every bank.
    """
    STEP = "frame"

    def __init__(self, block):
        self.map = register_map = block.register_map
        self.axes = getattr(block, "axes", 1)
        self.banks = []
        for _ in range(self.axes):
            values = {register.name: register.reset for _, register in register_map}
            values["id"] = ID_VALUE
            self.banks.append(values)
        self.values = self.banks[0]
        self._bytes = {}
        for address, register in register_map:
            for k in range(register.size):
                self._bytes[address + k] = (register, k)

    def _set_shared(self, name, value):
        for bank in self.banks:
            bank[name] = value

    def _byte(self, address, axis=0):
        register, k = self._bytes[address]
        return (self.banks[axis][register.name] >> (8 * k)) & 0xFF

    def _decode_command(self, command):
        """Return ``(operation, axis)``: ``operation`` is :data:`WRITE` or :data:`READ` for a
        command of an axis the file has, and None otherwise."""
        if self.axes == 1:
            return (command if command in (WRITE, READ) else None), 0
        operation, axis = command & 0xF, command >> 4
        if operation not in (WRITE, READ) or not (axis < self.axes or axis == ALL_AXES):
            return None, axis
        return operation, axis

    def _reject(self, complete, bad_command, crc_good, bad_address):
        self._fail(*([] if complete else ["aborted"]) +
                   (["bad_crc"] if complete and not bad_command and not crc_good else []) +
                   (["bad_address"] if bad_address else []) +
                   (["bad_command"] if bad_command else []))

    def _fail(self, *bits):
        self._set_shared("link_errors", min(255, self.values["link_errors"] + 1))
        for bit in bits:
            self._set_shared("link_status", self.values["link_status"] | 1 << LINK_STATUS_BITS[bit])

    def step(self, data, *, bits=None):
        """Apply one frame of ``data`` bytes (``bits``: total bits clocked, if not whole bytes);
        return the bytes the device sent."""
        data = list(data)
        bits = 8 * len(data) if bits is None else bits
        if bits == 0:
            return []
        whole = bits % 8 == 0
        n = bits // 8
        sent = [0] * len(data)
        command, address, length = (data + [0, 0, 0])[:3]
        operation, axis = self._decode_command(command)
        bad_command = n >= 3 and (operation is None or not 1 <= length <= MAX_BURST)
        if n < 3:
            self._fail("aborted")
            return sent
        if operation == WRITE:
            complete = whole and n == length + 4
            bad_address = any(address + j not in self._bytes or
                              self._bytes[address + j][0].access == "r"
                              for j in range(min(length, n - 3)))
            crc_good = n >= length + 4 and crc8(bytes(data[:length + 4])) == 0
            if complete and not bad_command and crc_good and not bad_address:
                axes = range(self.axes) if axis == ALL_AXES else [axis]
                for each in axes:
                    self._commit(address, data[3:3 + length], each)
                self._count_frame()
            else:
                self._reject(complete, bad_command, crc_good, bad_address)
            return sent
        if operation == READ:
            span = length * self.axes if axis == ALL_AXES else length
            complete = whole and n == span + 5
            header_ok = n >= 4 and crc8(bytes(data[:4])) == 0 and not bad_command
            response, bad_address = [], False
            if n >= 4:
                # Byte 3 + j presents data byte j; the first is presented whatever the length.
                # A read of every axis presents each axis's `length` bytes in turn.
                for j in range(max(span, 1)):
                    if n < 4 + j:
                        break
                    offset, burst_axis = (j % length, j // length) if length else (0, j)
                    byte_axis = burst_axis if axis == ALL_AXES else axis
                    mapped = address + offset in self._bytes
                    bad_address |= not mapped
                    response.append(self._byte(address + offset, byte_axis)
                                    if header_ok and mapped else 0xFF)
                crc = crc8(bytes([command, address, length]) + bytes(response))
                sent = [0] * 4 + response + [crc]
                sent = (sent + [0] * len(data))[:len(data)]
            if complete and header_ok and not bad_address:
                self._count_frame()
            else:
                self._reject(complete, bad_command, header_ok, bad_address)
            return sent
        # Any other command: the block takes the read path's notion of a complete frame.
        self._fail(*([] if whole and n == length + 5 else ["aborted"]), "bad_command")
        return sent

    def _count_frame(self):
        self._set_shared("link_frames", (self.values["link_frames"] + 1) & 0xFFFF)

    def _commit(self, address, data, axis=0):
        for j, byte in enumerate(data):
            register, k = self._bytes[address + j]
            value = self.banks[axis][register.name]
            if register.access == "rw":
                value = (value & ~(0xFF << (8 * k))) | (byte << (8 * k))
            else:
                value &= ~(byte << (8 * k))
            value &= (1 << register.width) - 1
            if register.shared:
                self._set_shared(register.name, value)
            else:
                self.banks[axis][register.name] = value
