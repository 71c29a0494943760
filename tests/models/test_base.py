# amaranth: UnusedElaboratable=no
"""The one interface of the reference models."""
import pytest

from pocore.current_loop import CurrentLoop
from pocore.divider import SequentialDivider
from pocore.models import (
    CurrentLoopModel,
    DividerModel,
    FloatCurrentLoopModel,
    FloatPassivityModel,
    MMethodModel,
    MTMethodModel,
    PassivityModel,
    PWMModel,
    QuadratureDecoderModel,
    RegisterFileModel,
    TMethodModel,
)
from pocore.po_pc import EnergySource, PassivityController


def test_every_model_names_its_step():
    steps = {model: model.STEP for model in (
        CurrentLoopModel, DividerModel, FloatCurrentLoopModel, FloatPassivityModel, MMethodModel,
        MTMethodModel, PassivityModel, PWMModel, QuadratureDecoderModel, RegisterFileModel,
        TMethodModel)}
    assert set(steps.values()) == {"cycle", "segment", "sample", "edge", "frame", "division"}


def test_settings_are_configured_and_kept_across_reset():
    model = PassivityModel(PassivityController()).configure(source=EnergySource.EDGE, pc_cap=5)
    model.step(dir=0, current=10, iref=0, f2=0, sum=0, count=0)
    model.step(dir=0, current=10, iref=0, f2=0, sum=0, count=0)
    assert model.po == -10 and model.pc_magnitude == 5          # capped
    model.reset()
    assert (model.po, model.last_dir, model.pc_cap, model.source) == (0, None, 5, EnergySource.EDGE)


def test_an_unknown_setting_is_refused():
    model = CurrentLoopModel(CurrentLoop())
    with pytest.raises(TypeError, match=r"^CurrentLoopModel has no setting 'gain'; its settings "
                                        r"are kp, ki, kd, kff, trip_level$"):
        model.configure(gain=1)
    with pytest.raises(TypeError, match=r"^DividerModel has no setting 'x'; its settings are "
                                        r"none$"):
        DividerModel(SequentialDivider(8, 4)).configure(x=1)
    with pytest.raises(AttributeError, match=r"has no attribute 'nothing'"):
        model.nothing
