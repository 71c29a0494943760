"""Reference models of the gateware blocks: bit-exact models that the tests compare each block
with, and float models that state each block's algorithm in SI units.

All follow one interface, :class:`Model`: built from the block they describe, one :meth:`step`
per cycle, segment, sample, edge, frame or division, settings through :meth:`configure`, and
:meth:`reset`.
"""

from .base import Model
from .current_loop import CurrentLoopModel, FloatCurrentLoopModel
from .damping import DampingModel, damping_current
from .divider import DividerModel, divide
from .po_pc import FloatPassivityModel, LowPassModel, PassivityModel
from .pwm import PWMModel
from .regs import RegisterFileModel
from .supply import SupplyCompensationModel
from .tmethod import MMethodModel, MTMethodModel, QuadratureDecoderModel, TMethodModel

__all__ = ["Model", "DividerModel", "divide", "QuadratureDecoderModel", "TMethodModel",
           "MMethodModel", "MTMethodModel", "PWMModel", "CurrentLoopModel",
           "FloatCurrentLoopModel", "DampingModel", "damping_current", "PassivityModel",
           "FloatPassivityModel", "LowPassModel", "RegisterFileModel", "SupplyCompensationModel"]
