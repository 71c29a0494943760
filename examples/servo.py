"""A user's own 1-axis haptic servo, from the encoder to the bridge, composed with ``connect``.

It is what :class:`pocore.top.Top` does without the host link: the encoder's counts go to the
T-method velocity and to the passivity controller, the PWM triggers the ADC at the carrier's
peaks, the measured currents go to the current loop, and the PO/PC's current reference closes
it. Every interface between the blocks is a signature of :mod:`pocore.interfaces`, so one
``connect`` call wires each, and a block built for another current scale or velocity width is
refused. The scales come from one :class:`~pocore.config.CoreConfig`.

The force command ``f2`` is a port; the run-time settings (gains, limits, the PO/PC's
source and cap) are held at their typical values.

Run it as a script for its Verilog::

    python -m pocore.examples.servo > servo.v
"""

from amaranth.hdl import Module, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from pocore.config import DEFAULT_CONFIG
from pocore.current_loop import DEFAULT_GAINS, ADCReader, CurrentLoop
from pocore.interfaces import connect
from pocore.po_pc import EnergySource, PassivityController
from pocore.pwm import PWM
from pocore.tmethod import QuadratureDecoder, TMethodVelocity

__all__ = ["ServoAxis"]


class ServoAxis(wiring.Component):
    """One haptic axis: encoder, velocity, PO/PC, current loop, ADC and PWM.

    Parameters
    ----------
    config : CoreConfig
        Clock, carrier, current sensor, encoder, torque constant and supply. Default
        :data:`~pocore.config.DEFAULT_CONFIG`.

    Members
    -------
    enc_a, enc_b : In(1)
        Encoder channels.
    adc_cs, adc_sclk : Out(1)
        The ADC's chip select (active low) and clock; ``adc_sdo : In(1)`` its data.
    f2 : In(signed(16))
        The force command, in current LSBs (``config.current_lsb`` amperes).
    gate_ah, gate_al, gate_bh, gate_bl : Out(1)
        Complementary bridge gates, 1 on.
    iref : Out(signed(16))
        The current reference, ``f2`` plus the PC, in current LSBs.
    """
    def __init__(self, config=DEFAULT_CONFIG):
        self._config = config
        super().__init__({
            "enc_a": In(1), "enc_b": In(1),
            "adc_cs": Out(1, init=1), "adc_sclk": Out(1, init=1), "adc_sdo": In(1),
            "f2": In(signed(16)),
            "gate_ah": Out(1), "gate_al": Out(1), "gate_bh": Out(1), "gate_bl": Out(1),
            "iref": Out(signed(16)),
        })

    def elaborate(self, platform):
        config = self._config
        m = Module()
        m.submodules.decoder = decoder = QuadratureDecoder()
        m.submodules.tmethod = tmethod = TMethodVelocity(clk_hz=config.clk_hz,
                                                         counts_per_rev=config.counts_per_rev)
        m.submodules.pwm = pwm = PWM(clk_hz=config.clk_hz, pwm_hz=config.pwm_hz)
        m.submodules.adc = adc = ADCReader(clk_hz=config.clk_hz, vref=config.adc_vref_v,
                                           sensitivity=config.sensor_v_per_a)
        m.submodules.loop = loop = CurrentLoop(current_lsb=adc.current_lsb)
        m.submodules.po_pc = po_pc = PassivityController(
            velocity_width=tmethod.velocity.shape().width, kt=config.kt_n_m_per_a,
            current_lsb=adc.current_lsb, counts_per_rev=config.counts_per_rev)

        # The block diagram.
        connect(m, decoder.edges, tmethod.edges, po_pc.edges, loop.edges)
        connect(m, tmethod.estimate, po_pc.estimate)
        connect(m, pwm.adc_trigger, adc.trigger)
        connect(m, adc.samples, loop.samples)
        connect(m, po_pc.command, loop.command)
        m.d.comb += [
            po_pc.current.eq(loop.current),
            po_pc.interval.eq(loop.interval),
            pwm.duty.eq(loop.duty),
            pwm.fault.eq(loop.fault),
        ]

        # Pins and the command.
        m.d.comb += [
            decoder.a.eq(self.enc_a), decoder.b.eq(self.enc_b),
            self.adc_cs.eq(adc.cs), self.adc_sclk.eq(adc.sclk), adc.sdo.eq(self.adc_sdo),
            self.gate_ah.eq(pwm.a_high), self.gate_al.eq(pwm.a_low),
            self.gate_bh.eq(pwm.b_high), self.gate_bl.eq(pwm.b_low),
            po_pc.f2.eq(self.f2), self.iref.eq(po_pc.iref),
        ]

        # Run-time settings at their typical values.
        kp, ki, kd, kff = CurrentLoop.gains_from_si(
            **DEFAULT_GAINS, supply_v=config.supply_v, current_lsb=adc.current_lsb,
            sample_hz=config.loop_hz)
        zero_code = round(2.5 / config.adc_vref_v * 4096)        # the sensor's VCC/2
        m.d.comb += [
            adc.zero_code.eq(zero_code),
            loop.kp.eq(kp), loop.ki.eq(ki), loop.kd.eq(kd), loop.kff.eq(kff),
            loop.trip_level.eq(config.amperes_to_lsb(3.0)),
            loop.clear_fault.eq(1),
            pwm.dead_time.eq(12),
            po_pc.enable.eq(1), po_pc.source.eq(EnergySource.MEAN),
            po_pc.pc_cap.eq(config.amperes_to_lsb(0.3)),
            po_pc.current_limit.eq(config.amperes_to_lsb(2.0)),
        ]
        return m


if __name__ == "__main__":
    import sys

    from amaranth.back import verilog
    sys.stdout.write(verilog.convert(ServoAxis(), name="servo_axis"))
