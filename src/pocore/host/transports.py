"""Transports that carry :class:`~pocore.host.device.Device`'s frames to real hardware.

A transport has one method, ``exchange(data)``: it lowers CS, clocks ``data`` through full
duplex, raises CS and returns the bytes received. :class:`pocore.sim.transport.SimTransport` is
the same for a simulated core.
"""

__all__ = ["PyFtdiTransport"]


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
