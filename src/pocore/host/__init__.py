"""The host side of the link: the driver (:mod:`.device`), transports to hardware
(:mod:`.transports`) and the host's software PO/PC (:mod:`.software_po_pc`)."""

from .device import AxisDevice, Device, LinkError, Telemetry
from .software_po_pc import SoftwarePassivityController
from .transports import PyFtdiTransport

__all__ = ["Device", "AxisDevice", "LinkError", "Telemetry", "PyFtdiTransport",
           "SoftwarePassivityController"]
