"""Board support for pocore: each module wraps :class:`pocore.top.Top` for one board.

This folder installs as the ``pocore.boards`` package. A board module defines

* ``RESOURCES``: the peripherals pocore expects, as amaranth-boards resources on the board's
  connectors (the encoder and H-bridge, the ADC, the host SPI link, and optional gate outputs);
* ``PLATFORM``: the amaranth-boards platform class;
* ``CLK_HZ``: the system clock it builds ``Top`` for;
* ``design(clk_hz=CLK_HZ, **options)``: the board's top-level elaboratable.

Every board takes ``bridge_style`` (:data:`BOARD_BRIDGE_STYLES`; ``"en_dir"`` for the PmodHB5 by
default) and passes its other options to :class:`~pocore.top.Top`, whose defaults the boards
keep: ``dead_time_floor=0``, no floor (set it from your bridge's datasheet; pocore has no
datasheet figure for the PmodHB5's bridge), and ``supply_channel=False`` (a PmodAD1 whose D1 is
left unconnected would read as an under-voltage).

``pocore build --board NAME`` builds one of them (:mod:`pocore.tools.build`).
"""

from amaranth.build import Pins, Resource, Subsignal
from amaranth.lib import io, wiring

__all__ = ["BOARDS", "PIN_MAP", "BOARD_BRIDGE_STYLES", "check_bridge_style", "resource",
           "connect_pins", "board_module"]

#: The bridge styles (:data:`pocore.pwm.BRIDGE_STYLES`) that the boards have pins for: the
#: PmodHB5's EN/DIR (each board's default) and the gates of a bridge of the user's own.
BOARD_BRIDGE_STYLES = ("en_dir", "complementary")


def check_bridge_style(board, style):
    """Return ``style`` if ``board`` has pins for it.

    Raises
    ------
    ValueError
        If it is not one of :data:`BOARD_BRIDGE_STYLES`.
    """
    if style not in BOARD_BRIDGE_STYLES:
        raise ValueError(f"The {board} build has pins for the "
                         f"{' and '.join(map(repr, BOARD_BRIDGE_STYLES))} bridge styles, not "
                         f"{style!r}")
    return style

#: Board names accepted by ``pocore build``, with the module that describes each.
BOARDS = {"icebreaker": "pocore.boards.icebreaker", "ulx3s": "pocore.boards.ulx3s"}

#: ``Top`` port for each ``(resource, subsignal)`` of the boards' ``RESOURCES``.
PIN_MAP = {
    ("hb5", "dir"): "hb_dir", ("hb5", "en"): "hb_en",
    ("hb5", "sa"): "enc_a", ("hb5", "sb"): "enc_b",
    ("current_adc", "cs"): "adc_cs", ("current_adc", "sdo"): "adc_sdo",
    ("current_adc", "sclk"): "adc_sclk", ("current_adc", "sdo1"): "adc_sdo1",
    ("host_spi", "cs_n"): "host_cs_n", ("host_spi", "copi"): "host_mosi",
    ("host_spi", "cipo"): "host_miso", ("host_spi", "sclk"): "host_sclk",
    ("gates", "ah"): "gate_ah", ("gates", "al"): "gate_al",
    ("gates", "bh"): "gate_bh", ("gates", "bl"): "gate_bl",
    ("in_in", "in1"): "hb_in1", ("in_in", "in2"): "hb_in2",
}


def resource(name, conn, attrs, **pins):
    """Return resource ``name`` 0 with one subsignal per ``subsignal=(pin, direction)`` on
    connector ``conn``."""
    return Resource(name, 0, *(Subsignal(subsignal, Pins(pin, dir=direction, conn=conn))
                               for subsignal, (pin, direction) in pins.items()), attrs)


def connect_pins(m, platform, top):
    """Request every resource of :data:`PIN_MAP` whose port ``top`` has (its bridge pins
    depend on its style), and connect it to that port through an I/O buffer; the direction
    comes from ``top``'s signature."""
    resources = {}
    for (resource, subsignal), port_name in PIN_MAP.items():
        if port_name not in top.signature.members:
            continue
        if resource not in resources:
            resources[resource] = platform.request(resource, 0, dir="-")
        pins = getattr(resources[resource], subsignal)
        port = getattr(top, port_name)
        flow = top.signature.members[port_name].flow
        name = f"{resource}_{subsignal}"
        if flow == wiring.In:
            m.submodules[name] = buffer = io.Buffer("i", pins)
            m.d.comb += port.eq(buffer.i)
        else:
            m.submodules[name] = buffer = io.Buffer("o", pins)
            m.d.comb += buffer.o.eq(port)


def board_module(name):
    """Return the module of board ``name``."""
    import importlib
    if name not in BOARDS:
        raise ValueError(f"Unknown board {name!r}; the boards are {', '.join(BOARDS)}")
    return importlib.import_module(BOARDS[name])

