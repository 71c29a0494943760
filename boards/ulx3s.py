"""pocore on the ULX3S (LFE5U-85F).

Peripherals, on the GPIO header (``gpio`` 0, the pins the board calls GP/GN 0-5):

=========  ==========================================
pins       signal
=========  ==========================================
0+, 0-     PmodHB5 DIR, EN
1+, 1-     PmodHB5 SA, SB (the motor's encoder)
2+, 2-     ADC CS, SCK (PmodAD1)
3+, 3-     ADC D0, D1 (D1: the supply, with ``supply_channel=True``)
4+, 4-     host SPI CS, SCK (mode 0)
5+, 5-     host SPI COPI, CIPO
6+ .. 7-   complementary gates AH, AL, BH, BL
=========  ==========================================

The core drives the PmodHB5 (the ``"en_dir"`` style of :mod:`pocore.pwm`); built with
``bridge_style="complementary"`` it drives the gates instead.

With ``axes`` from 2 to 8 (:data:`MAX_AXES`), axis 0 keeps pins 0-3, with D1 of its PmodAD1
now axis 1's current, and the host pins 4-5; the gates' pins 6-7 are unused. Axis ``k`` from 1
on has its PmodHB5 on pins ``6 + 2k`` (DIR, EN) and ``7 + 2k`` (SA, SB): pins 8-21 for axes
1-7. Axes ``2j`` and ``2j + 1`` from 2 on share a PmodAD1 on pins ``20 + 2j`` (CS, SCK) and
``21 + 2j`` (D0 of the even axis, D1 of the odd one): pins 22-27 for axes 2-7.

Clock
-----
The design runs straight from the 25 MHz oscillator (:data:`CLK_HZ`). The ECP5 PLL cannot make
pocore's 24 MHz default from 25 MHz: the ratio 24/25 needs a reference divider of 25, which puts
the phase detector at 1 MHz, below its 3.125 MHz minimum.
"""

from amaranth.build import Attrs
from amaranth.hdl import Elaboratable, Module
from amaranth_boards.ulx3s import ULX3S_85F_Platform

from . import check_axes, check_bridge_style, connect_pins, resource

__all__ = ["ULX3SPlatform", "PLATFORM", "RESOURCES", "CLK_HZ", "MAX_AXES", "resources",
           "ULX3SCore", "design"]



class ULX3SPlatform(ULX3S_85F_Platform):
    """The ULX3S-85F platform, without openFPGALoader among the tools a build requires (it is
    needed only to program the board)."""

    @property
    def required_tools(self):
        return [tool for tool in super().required_tools if tool != "openFPGALoader"]


PLATFORM = ULX3SPlatform
CLK_HZ = 25_000_000


#: The most axes the board has pins for.
MAX_AXES = 8

_LVCMOS33 = Attrs(IO_TYPE="LVCMOS33")
_GPIO = ("gpio", 0)


def _hb5(pair, number=0):
    return resource("hb5", _GPIO, _LVCMOS33, number=number, dir=(f"{pair}+", "o"),
                    en=(f"{pair}-", "o"), sa=(f"{pair + 1}+", "i"), sb=(f"{pair + 1}-", "i"))


def _adc(pair, number=0):
    return resource("current_adc", _GPIO, _LVCMOS33, number=number, cs=(f"{pair}+", "o"),
                    sclk=(f"{pair}-", "o"), sdo=(f"{pair + 1}+", "i"),
                    sdo1=(f"{pair + 1}-", "i"))


def resources(axes=1):
    """Return the resources of a core of ``axes`` axes (1 to :data:`MAX_AXES`).

    Raises
    ------
    TypeError, ValueError
        If ``axes`` is not an ``int`` from 1 to :data:`MAX_AXES`.
    """
    check_axes("ULX3S", axes, MAX_AXES)
    found = [
        _hb5(0), _adc(2),
        resource("host_spi", _GPIO, _LVCMOS33,
                 cs_n=("4+", "i"), sclk=("4-", "i"), copi=("5+", "i"), cipo=("5-", "o")),
    ]
    if axes == 1:
        return found + [resource("gates", _GPIO, _LVCMOS33,
                                 ah=("6+", "o"), al=("6-", "o"), bh=("7+", "o"), bl=("7-", "o"))]
    found += [_hb5(6 + 2 * axis, axis) for axis in range(1, axes)]
    found += [_adc(20 + 2 * pair, pair) for pair in range(1, (axes + 1) // 2)]
    return found


RESOURCES = resources(1)


class ULX3SCore(Elaboratable):
    """:class:`pocore.top.Top` on the ULX3S, clocked by the 25 MHz oscillator.

    Parameters
    ----------
    clk_hz : int
        System clock, in hertz; only :data:`CLK_HZ` is available.
    bridge_style : str
        ``"en_dir"`` (default) for the PmodHB5, or ``"complementary"`` for the gates.
    axes : int
        1 (default) to :data:`MAX_AXES`.
    **top_options
        Passed to :class:`~pocore.top.Top`, as :mod:`pocore.boards` describes.

    Raises
    ------
    ValueError
        For any other clock, a style without pins on this board, or more axes than it has
        pins for.
    """
    def __init__(self, *, clk_hz=CLK_HZ, bridge_style="en_dir", axes=1, **top_options):
        from pocore.config import CoreConfig
        from pocore.top import Top
        if clk_hz != CLK_HZ:
            raise ValueError(f"The ULX3S build runs at {CLK_HZ} Hz (the oscillator), "
                             f"not {clk_hz} Hz")
        check_axes("ULX3S", axes, MAX_AXES)
        check_bridge_style("ULX3S", bridge_style, axes)
        self.clk_hz = clk_hz
        self.top = Top(CoreConfig(clk_hz=clk_hz), bridge_style=bridge_style, axes=axes,
                       **top_options)

    def elaborate(self, platform):
        m = Module()
        # The platform's default clock (clk25) drives the sync domain.
        m.submodules.top = self.top
        connect_pins(m, platform, self.top)
        return m


def design(clk_hz=CLK_HZ, **options):
    """Return the ULX3S's top-level elaboratable."""
    return ULX3SCore(clk_hz=clk_hz, **options)
