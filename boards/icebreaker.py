"""pocore on the iCEBreaker (iCE40UP5K-SG48).

Peripherals
-----------
PMOD1A (``pmod`` 0)
    Digilent PmodHB5: pin 1 DIR, 2 EN, 3 SA, 4 SB (the motor's encoder); the core drives it in
    the ``"en_dir"`` style (:mod:`pocore.pwm`). Built with ``bridge_style="complementary"``
    instead, pins 7-10 carry the gates AH, AL, BH, BL for a four-switch bridge of the user's
    own, and pins 1-2 are unused.
PMOD1B (``pmod`` 1)
    Digilent PmodAD1 (AD7476A-class): pin 1 CS, 2 D0 (the current), 3 D1 (the supply through a
    divider, with ``supply_channel=True``), 4 SCK.
PMOD2 (``pmod`` 2)
    Host SPI, mode 0, Pmod SPI order: pin 1 CS, 2 COPI, 3 CIPO, 4 SCK. Use a USB-SPI adapter
    such as an FT232H board (``pocore.host.PyFtdiTransport``). The on-board FT2232H's SPI lines
    are not used: they are wired to the configuration flash, which would answer the host's
    frames as well. The break-off button and LED board therefore cannot sit on PMOD2.

With ``axes=2`` (:data:`MAX_AXES`), PMOD1A carries two PmodHB5s through a 2×6-pin splitter
cable, axis 0 on pins 1-4 and axis 1 on pins 7-10 (DIR, EN, SA, SB each); the PmodAD1 on PMOD1B
reads axis 0's current on D0 and axis 1's on D1; the host stays on PMOD2. There is no room for
gates then, nor for the supply channel. A core of two axes does not fit the UP5K yet: each axis
has a datapath of its own.

Core
----
``Top(m_method=False, mt_method=False, mean_source=False, bridge_style="en_dir")``, with the
injected damper: the
M/T-method estimator is left out, for 2 DSPs and about 600 logic cells, and its ``velocity_mt``
register reads 0; so is the PO/PC's mean-current energy source, for about 540 logic cells, and
source 1 charges the reference current; and so is the M-method estimator, for the damper's room, and
``velocity_m`` reads 0 (the host has it from two ``position`` readings 1 ms apart).

Clock
-----
The 12 MHz oscillator drives an SB_PLL40_PAD to :data:`CLK_HZ` (24 MHz: DIVR 0, DIVF 63, DIVQ 5,
VCO 768 MHz). The design is held in reset until the PLL locks.
"""

from amaranth.build import Attrs
from amaranth.hdl import ClockDomain, ClockSignal, Elaboratable, Instance, Module, Signal
from amaranth.lib.cdc import ResetSynchronizer
from amaranth_boards.icebreaker import ICEBreakerPlatform

from . import check_axes, check_bridge_style, connect_pins, resource

__all__ = ["PLATFORM", "RESOURCES", "CLK_HZ", "MAX_AXES", "resources", "pll_parameters",
           "ICEBreakerCore", "design"]

PLATFORM = ICEBreakerPlatform
CLK_HZ = 24_000_000
REFERENCE_HZ = 12_000_000

#: The most axes the board has pins for.
MAX_AXES = 2

_LVCMOS = Attrs(IO_STANDARD="SB_LVCMOS")


def resources(axes=1):
    """Return the resources of a core of ``axes`` axes (1 or 2).

    Raises
    ------
    TypeError, ValueError
        If ``axes`` is not 1 or 2.
    """
    check_axes("iCEBreaker", axes, MAX_AXES)
    common = [
        resource("hb5", ("pmod", 0), _LVCMOS,
                 dir=("1", "o"), en=("2", "o"), sa=("3", "i"), sb=("4", "i")),
        resource("current_adc", ("pmod", 1), _LVCMOS, cs=("1", "o"), sdo=("2", "i"),
                 sdo1=("3", "i"), sclk=("4", "o")),
        resource("host_spi", ("pmod", 2), _LVCMOS,
                 cs_n=("1", "i"), copi=("2", "i"), cipo=("3", "o"), sclk=("4", "i")),
    ]
    if axes == 1:
        return common + [resource("gates", ("pmod", 0), _LVCMOS,
                                  ah=("7", "o"), al=("8", "o"), bh=("9", "o"), bl=("10", "o"))]
    return common + [resource("hb5", ("pmod", 0), _LVCMOS, number=1,
                              dir=("7", "o"), en=("8", "o"), sa=("9", "i"), sb=("10", "i"))]


RESOURCES = resources(1)


def pll_parameters(clk_hz, reference_hz=REFERENCE_HZ):
    """Return ``{"DIVR", "DIVF", "DIVQ", "FILTER_RANGE"}`` of an SB_PLL40 in SIMPLE feedback that
    makes exactly ``clk_hz`` from ``reference_hz``.

    Raises
    ------
    ValueError
        If no setting within the PLL's ranges (PFD 10-133 MHz, VCO 533-1066 MHz, output
        16-275 MHz) gives ``clk_hz`` exactly.
    """
    for divr in range(16):
        pfd = reference_hz / (divr + 1)
        if not 10e6 <= pfd <= 133e6:
            continue
        for divq in range(1, 7):
            for divf in range(128):
                vco = pfd * (divf + 1)
                if 533e6 <= vco <= 1066e6 and vco / 2 ** divq == clk_hz and \
                        16e6 <= clk_hz <= 275e6:
                    # Filter range by PFD, as icepll chooses it.
                    bounds = (17e6, 26e6, 44e6, 66e6, 101e6)
                    filter_range = 1 + sum(pfd >= bound for bound in bounds)
                    return {"DIVR": divr, "DIVF": divf, "DIVQ": divq,
                            "FILTER_RANGE": filter_range}
    raise ValueError(f"The iCE40 PLL cannot make exactly {clk_hz} Hz from {reference_hz} Hz")


class ICEBreakerCore(Elaboratable):
    """:class:`pocore.top.Top` (without the M/T-method estimator) on the iCEBreaker, at
    ``clk_hz`` from the PLL.

    Parameters
    ----------
    clk_hz : int
        System clock, in hertz. Default :data:`CLK_HZ`.
    bridge_style : str
        The bridge's style (:data:`pocore.pwm.BRIDGE_STYLES`): ``"en_dir"`` (default) for the
        PmodHB5, or ``"complementary"`` for gates on PMOD1A's pins 7-10.
    axes : int
        1 (default) or 2 (:data:`MAX_AXES`).
    **top_options
        Passed to :class:`~pocore.top.Top`, as :mod:`pocore.boards` describes.

    Raises
    ------
    ValueError
        If the PLL cannot make ``clk_hz`` exactly, the style has no pins on this board, or
        ``axes`` is not 1 or 2.
    """
    def __init__(self, *, clk_hz=CLK_HZ, bridge_style="en_dir", axes=1, **top_options):
        from pocore.config import CoreConfig
        from pocore.top import Top
        check_axes("iCEBreaker", axes, MAX_AXES)
        check_bridge_style("iCEBreaker", bridge_style, axes)
        self.pll = pll_parameters(clk_hz)
        self.clk_hz = clk_hz
        self.top = Top(CoreConfig(clk_hz=clk_hz), m_method=False, mt_method=False,
                       mean_source=False, bridge_style=bridge_style, axes=axes,
                       **top_options)

    def elaborate(self, platform):
        m = Module()
        clk12 = platform.request("clk12", 0, dir="-")
        m.domains.sync = ClockDomain("sync")
        locked = Signal()
        # A named net for the clock constraint: nextpnr finds the PLL's output by it.
        pll_clk = Signal()
        m.submodules.pll = Instance(
            "SB_PLL40_PAD",
            p_FEEDBACK_PATH="SIMPLE",
            p_DIVR=self.pll["DIVR"], p_DIVF=self.pll["DIVF"], p_DIVQ=self.pll["DIVQ"],
            p_FILTER_RANGE=self.pll["FILTER_RANGE"],
            i_PACKAGEPIN=clk12.io,
            i_RESETB=1, i_BYPASS=0,
            o_PLLOUTGLOBAL=pll_clk,
            o_LOCK=locked,
        )
        m.d.comb += ClockSignal("sync").eq(pll_clk)
        platform.add_clock_constraint(pll_clk, self.clk_hz)
        m.submodules.reset = ResetSynchronizer(~locked, domain="sync")
        m.submodules.top = self.top
        connect_pins(m, platform, self.top)
        return m


def design(clk_hz=CLK_HZ, **options):
    """Return the iCEBreaker's top-level elaboratable."""
    return ICEBreakerCore(clk_hz=clk_hz, **options)
