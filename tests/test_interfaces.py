# amaranth: UnusedElaboratable=no
import pytest
from amaranth.hdl import Module
from amaranth.lib import wiring

from pocore.current_loop import ADCReader, CurrentLoop
from pocore.interfaces import (
    ADCTrigger,
    CurrentCommand,
    CurrentSamples,
    EncoderEdges,
    VelocityEstimate,
    connect,
)
from pocore.po_pc import PassivityController
from pocore.pwm import PWM
from pocore.tmethod import QuadratureDecoder, TMethodVelocity


def test_blocks_join_with_connect():
    m = Module()
    decoder, tmethod = QuadratureDecoder(), TMethodVelocity(clk_hz=24e6)
    pwm, adc = PWM(clk_hz=24e6), ADCReader(clk_hz=24e6)
    loop = CurrentLoop(current_lsb=adc.current_lsb)
    po_pc = PassivityController(velocity_width=tmethod.velocity.shape().width,
                                current_lsb=adc.current_lsb)
    connect(m, decoder.edges, tmethod.edges, po_pc.edges, loop.edges)
    connect(m, tmethod.estimate, po_pc.estimate)
    connect(m, pwm.adc_trigger, adc.trigger)
    connect(m, adc.samples, loop.samples)
    connect(m, po_pc.command, loop.command)
    # The flat names are the interfaces' signals.
    assert po_pc.step is po_pc.edges.step and loop.iref is loop.command.iref
    assert adc.sample is adc.samples.payload and tmethod.velocity is tmethod.estimate.velocity


def test_a_current_scale_mismatch_is_refused():
    adc = ADCReader(clk_hz=24e6, sensitivity=0.1)
    loop = CurrentLoop()                                 # the default sensor, 0.185 V/A
    with pytest.raises(ValueError, match=r"^Cannot connect CurrentSamples\(current_lsb=0\.008"
                                         r".*\) to CurrentSamples\(current_lsb=0\.0043.*\): the "
                                         r"scales differ$"):
        connect(Module(), adc.samples, loop.samples)


def test_a_velocity_width_mismatch_is_refused():
    tmethod = TMethodVelocity(clk_hz=24e6)              # 42 bits
    po_pc = PassivityController(velocity_width=41)
    with pytest.raises(ValueError, match=r"^Cannot connect VelocityEstimate\(width=42\) to "
                                         r"VelocityEstimate\(width=41\): the scales differ$"):
        connect(Module(), tmethod.estimate, po_pc.estimate)


def test_signatures():
    assert EncoderEdges().members.keys() == {"step", "dir"}
    assert ADCTrigger().members.keys() == {"strobe"}
    assert CurrentSamples(0.01) == CurrentSamples(0.01) != CurrentSamples(0.02)
    assert CurrentCommand(0.01) != CurrentSamples(0.01)
    assert VelocityEstimate(42) == VelocityEstimate(42) != VelocityEstimate(41)
    assert repr(CurrentCommand(0.5)) == "CurrentCommand(current_lsb=0.5)"
    with pytest.raises(ValueError, match=r"^Current LSB must be positive, not 0\.0$"):
        CurrentSamples(0)
    with pytest.raises(ValueError, match=r"^Velocity width must be at least 2, not 1$"):
        VelocityEstimate(1)
    assert isinstance(EncoderEdges(), wiring.Signature)
