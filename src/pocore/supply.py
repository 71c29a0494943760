"""Supply compensation: the duty scaled by the supply actually present.

The current loop's gains are in duty per ampere, and a duty is a fraction of the supply, so the
loop's gain in volts per ampere follows the supply: a sag from 12 V to 9 V takes a quarter of
it. :class:`SupplyCompensation` divides that back out. At every supply reading it computes
``gain = nominal / vbus`` (one division of a :class:`~pocore.divider.SequentialDivider`,
:attr:`SupplyCompensation.latency` cycles), and it multiplies every duty by the last gain, so
the voltage across the motor is the duty times the *nominal* supply, whatever the supply is.

Fixed-point formats
-------------------
``vbus`` and ``nominal``
    Unsigned 12-bit ADC codes of the supply channel (:attr:`pocore.config.CoreConfig.vbus_lsb_v`
    volts).
``gain``
    Unsigned UQ2.14 (:attr:`SupplyCompensation.GAIN_FRAC_BITS`): 1.0 is 16384. It is at most
    :attr:`SupplyCompensation.GAIN_LIMIT` (4.0 less one LSB): below a quarter of the nominal
    supply the duty is scaled by that much and no more (the under-voltage fault is the answer
    there).
``duty``
    Signed Q1.15, as :class:`~pocore.pwm.PWM`'s; the output saturates at ±32767.
"""

from amaranth.hdl import Module, Signal, signed, unsigned
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from ._hdl import saturate
from ._validate import check_int
from .config import ADC_BITS
from .divider import SequentialDivider

__all__ = ["SupplyCompensation"]

class SupplyCompensation(wiring.Component):
    """The duty divided by the supply's fraction of its nominal value.

    Parameters
    ----------
    nominal : int
        The supply channel's code at the nominal supply, the one the loop's gains were set for
        (``CoreConfig.volts_to_vbus_code(CoreConfig.supply_v)``, 1354 at the defaults).

    Members
    -------
    vbus : In(unsigned(12))
        The supply's code, taken with ``vbus_valid``.
    vbus_valid : In(1)
        Strobe with a new ``vbus`` (each current sample's).
    duty : In(signed(16))
        The duty wanted, in Q1.15 of the nominal supply.
    compensated : Out(signed(16))
        The duty for the PWM, in Q1.15 of the supply present: ``duty * gain >> 14``, saturated;
        registered.
    gain : Out(unsigned(16))
        The last gain, UQ2.14; 1.0 after reset, until the first reading.

    Latency
    -------
    ``compensated`` follows ``duty`` by one cycle. A reading changes ``gain``
    :attr:`latency` cycles after ``vbus_valid`` (at once when it is at most a quarter of the
    nominal); a reading that comes while a division is under way is skipped.

    Raises
    ------
    TypeError, ValueError
        If ``nominal`` is not an ``int`` from 1 to 4095.
    """
    #: Fractional bits of the gain.
    GAIN_FRAC_BITS = 14
    #: The largest gain, just under 4.0.
    GAIN_LIMIT = (1 << (GAIN_FRAC_BITS + 2)) - 1

    def __init__(self, *, nominal):
        self._nominal = check_int("Nominal supply code", nominal, minimum=1,
                                  maximum=(1 << ADC_BITS) - 1)
        super().__init__({
            "vbus": In(unsigned(ADC_BITS)),
            "vbus_valid": In(1),
            "duty": In(signed(16)),
            "compensated": Out(signed(16)),
            "gain": Out(unsigned(16), init=1 << self.GAIN_FRAC_BITS),
        })

    @property
    def nominal(self):
        """The code at the nominal supply."""
        return self._nominal

    @property
    def latency(self):
        """Cycles from ``vbus_valid`` to a new ``gain``: one to request the division, the
        division's ``quotient_width + 1``, and one to register the gain."""
        return (self.GAIN_FRAC_BITS + 2) + 3

    def elaborate(self, platform):
        m = Module()
        # The quotient has 16 bits (UQ2.14 below 4.0): nominal << 14 over a 12-bit divisor.
        frac_bits = self.GAIN_FRAC_BITS
        m.submodules.divider = divider = SequentialDivider(ADC_BITS + frac_bits, ADC_BITS,
                                                           frac_bits + 2)
        low = Signal()
        m.d.comb += low.eq(4 * self.vbus <= self._nominal)
        request = divider.request
        with m.If(self.vbus_valid):
            with m.If(low):
                m.d.sync += self.gain.eq(self.GAIN_LIMIT)
            with m.Elif(request.ready):
                m.d.sync += [request.valid.eq(1), request.payload.divisor.eq(self.vbus)]
        with m.If(request.valid & request.ready):
            m.d.sync += request.valid.eq(0)
        m.d.comb += [
            request.payload.dividend.eq(self._nominal << frac_bits),
            divider.result.ready.eq(1),
        ]
        with m.If(divider.result.valid):
            m.d.sync += self.gain.eq(divider.result.payload.quotient)

        product = Signal(signed(34))
        m.d.comb += product.eq(self.duty * self.gain)
        m.d.sync += self.compensated.eq(saturate(product >> frac_bits, 16, symmetric=True))
        return m
