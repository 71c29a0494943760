"""Model of :class:`pocore.regs.RegisterFile`."""

from ..regs import ID_VALUE, LINK_STATUS_BITS, MAX_BURST, READ, WRITE, crc8
from .base import Model

__all__ = ["RegisterFileModel"]


class RegisterFileModel(Model):
    """Frame-level model of a :class:`~pocore.regs.RegisterFile`: what each CS-framed byte
    string does, one step a frame.

    ``values`` holds every register's value by name; the test or host sets ``"r"`` registers in
    it before a frame, as the design would drive them.
    """
    STEP = "frame"

    def __init__(self, block):
        self.map = register_map = block.register_map
        self.values = {register.name: register.reset for _, register in register_map}
        self.values["id"] = ID_VALUE
        self._bytes = {}
        for address, register in register_map:
            for k in range(register.size):
                self._bytes[address + k] = (register, k)

    def _byte(self, address):
        register, k = self._bytes[address]
        return (self.values[register.name] >> (8 * k)) & 0xFF

    def _reject(self, complete, bad_command, crc_good, bad_address):
        self._fail(*([] if complete else ["aborted"]) +
                   (["bad_crc"] if complete and not bad_command and not crc_good else []) +
                   (["bad_address"] if bad_address else []) +
                   (["bad_command"] if bad_command else []))

    def _fail(self, *bits):
        self.values["link_errors"] = min(255, self.values["link_errors"] + 1)
        for bit in bits:
            self.values["link_status"] |= 1 << LINK_STATUS_BITS[bit]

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
        bad_command = n >= 3 and (command not in (WRITE, READ) or not 1 <= length <= MAX_BURST)
        if n < 3:
            self._fail("aborted")
            return sent
        if command == WRITE:
            complete = whole and n == length + 4
            bad_address = any(address + j not in self._bytes or
                              self._bytes[address + j][0].access == "r"
                              for j in range(min(length, n - 3)))
            crc_good = n >= length + 4 and crc8(bytes(data[:length + 4])) == 0
            if complete and not bad_command and crc_good and not bad_address:
                self._commit(address, data[3:3 + length])
                self.values["link_frames"] = (self.values["link_frames"] + 1) & 0xFFFF
            else:
                self._reject(complete, bad_command, crc_good, bad_address)
            return sent
        if command == READ:
            complete = whole and n == length + 5
            header_ok = n >= 4 and crc8(bytes(data[:4])) == 0 and not bad_command
            response, bad_address = [], False
            if n >= 4:
                # Byte 3 + j presents data byte j; the first is presented whatever the length.
                for j in range(max(length, 1)):
                    if n < 4 + j:
                        break
                    mapped = address + j in self._bytes
                    bad_address |= not mapped
                    response.append(self._byte(address + j) if header_ok and mapped else 0xFF)
                crc = crc8(bytes([command, address, length]) + bytes(response))
                sent = [0] * 4 + response + [crc]
                sent = (sent + [0] * len(data))[:len(data)]
            if complete and header_ok and not bad_address:
                self.values["link_frames"] = (self.values["link_frames"] + 1) & 0xFFFF
            else:
                self._reject(complete, bad_command, header_ok, bad_address)
            return sent
        # Any other command: the block takes the read path's notion of a complete frame.
        self._fail(*([] if whole and n == length + 5 else ["aborted"]), "bad_command")
        return sent

    def _commit(self, address, data):
        for j, byte in enumerate(data):
            register, k = self._bytes[address + j]
            value = self.values[register.name]
            if register.access == "rw":
                value = (value & ~(0xFF << (8 * k))) | (byte << (8 * k))
            else:
                value &= ~(byte << (8 * k))
            self.values[register.name] = value & ((1 << register.width) - 1)
