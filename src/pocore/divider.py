"""Sequential unsigned integer divider.

The T-method and M/T-method velocity estimators need one division per update, at most once per
encoder edge. A radix-2 restoring divider that produces one quotient bit per clock cycle is the
smallest block that keeps up with that rate: its subtractor is only as wide as the divisor.
"""

from amaranth.hdl import Cat, Module, Mux, Signal, unsigned
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from ._validate import check_int

__all__ = ["DividerRequest", "DividerResult", "SequentialDivider"]


class DividerRequest(data.StructLayout):
    """Layout of a division request.

    Parameters
    ----------
    dividend_width : int
        Width of the unsigned dividend.
    divisor_width : int
        Width of the unsigned divisor.
    """
    def __init__(self, dividend_width, divisor_width):
        super().__init__({
            "dividend": unsigned(dividend_width),
            "divisor": unsigned(divisor_width),
        })


class DividerResult(data.StructLayout):
    """Layout of a division result.

    Parameters
    ----------
    quotient_width : int
        Width of the unsigned quotient.
    divisor_width : int
        Width of the unsigned remainder, which is always smaller than the divisor.
    """
    def __init__(self, quotient_width, divisor_width):
        super().__init__({
            "quotient": unsigned(quotient_width),
            "remainder": unsigned(divisor_width),
        })


class SequentialDivider(wiring.Component):
    """Radix-2 restoring divider for unsigned integers.

    Computes ``quotient = dividend // divisor`` and ``remainder = dividend % divisor``.

    Parameters
    ----------
    dividend_width : int
        Width of the dividend, in bits.
    divisor_width : int
        Width of the divisor, in bits.
    quotient_width : int
        Width of the quotient, in bits, and the number of iterations. Defaults to
        ``dividend_width``.

    Members
    -------
    request : In(stream.Signature(DividerRequest(dividend_width, divisor_width)))
        Division requests. The request is accepted when the divider is idle. The caller must
        guarantee that the divisor is non-zero and that ``dividend >> quotient_width < divisor``
        (the quotient fits); the result is unspecified otherwise.
    result : Out(stream.Signature(DividerResult(quotient_width, divisor_width)))
        Division results. A result is held until it is accepted.
    abort : In(1)
        Drops the division in progress, or the result on hold: the divider is idle in the next
        cycle. A request offered in the same cycle is not accepted.

    Latency
    -------
    A request accepted in cycle *n* makes ``result.valid`` high in cycle *n* + ``latency``, where
    ``latency = quotient_width + 1``. If the result is accepted in the cycle it becomes valid, the
    next request can be accepted in the following cycle, so back-to-back divisions start every
    ``latency + 1`` cycles (:attr:`interval`).

    Raises
    ------
    TypeError
        If a width is not an integer.
    ValueError
        If a width is smaller than 1.
    """
    def __init__(self, dividend_width, divisor_width, quotient_width=None):
        if quotient_width is None:
            quotient_width = dividend_width
        check_int("Dividend width", dividend_width, minimum=1)
        check_int("Divisor width", divisor_width, minimum=1)
        check_int("Quotient width", quotient_width, minimum=1)
        self._dividend_width = dividend_width
        self._divisor_width = divisor_width
        self._quotient_width = quotient_width
        super().__init__({
            "request": In(stream.Signature(DividerRequest(dividend_width, divisor_width))),
            "result": Out(stream.Signature(DividerResult(quotient_width, divisor_width))),
            "abort": In(1),
        })

    @property
    def dividend_width(self):
        """Width of the dividend, in bits."""
        return self._dividend_width

    @property
    def divisor_width(self):
        """Width of the divisor, in bits."""
        return self._divisor_width

    @property
    def quotient_width(self):
        """Width of the quotient, in bits."""
        return self._quotient_width

    @property
    def latency(self):
        """Cycles from an accepted request to a valid result."""
        return self._quotient_width + 1

    @property
    def interval(self):
        """Cycles between the starts of back-to-back divisions."""
        return self.latency + 1

    def elaborate(self, platform):
        m = Module()

        qw, dw = self._quotient_width, self._divisor_width
        # The partial remainder stays below the divisor, so it fits in divisor_width bits; the
        # dividend's low bits shift out of `low` as the quotient bits shift in behind them.
        rem = Signal(dw)
        low = Signal(qw)
        divisor = Signal(dw)
        remaining = Signal(range(qw + 1))

        shifted = Signal(dw + 1)
        trial = Signal(dw + 2)
        m.d.comb += [
            shifted.eq(Cat(low[qw - 1], rem)),
            trial.eq(shifted - divisor),
        ]

        with m.FSM():
            with m.State("Idle"):
                m.d.comb += self.request.ready.eq(~self.abort)
                with m.If(self.request.valid & ~self.abort):
                    dividend = self.request.payload.dividend
                    m.d.sync += [
                        rem.eq(dividend >> qw),
                        low.eq(dividend[:qw]),
                        divisor.eq(self.request.payload.divisor),
                        remaining.eq(qw),
                    ]
                    m.next = "Divide"
            with m.State("Divide"):
                fits = ~trial[dw + 1]
                m.d.sync += [
                    rem.eq(Mux(fits, trial[:dw], shifted[:dw])),
                    low.eq(Cat(fits, low[:qw - 1])),
                    remaining.eq(remaining - 1),
                ]
                with m.If(self.abort):
                    m.next = "Idle"
                with m.Elif(remaining == 1):
                    m.next = "Done"
            with m.State("Done"):
                m.d.comb += [
                    self.result.valid.eq(1),
                    self.result.payload.quotient.eq(low),
                    self.result.payload.remainder.eq(rem),
                ]
                with m.If(self.result.ready | self.abort):
                    m.next = "Idle"
        return m
