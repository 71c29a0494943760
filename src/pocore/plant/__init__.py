"""The physical world around the core, in numpy: the DC motor with its handle, the H-bridge, the
Hall sensor and ADC, the quadrature encoder and test motions (:mod:`.motor`), and the contact
experiment's device, hand and wall (:mod:`.contact`)."""

from .contact import *  # noqa: F403
from .contact import __all__ as _contact
from .motor import *  # noqa: F403
from .motor import __all__ as _motor

__all__ = _motor + _contact
