"""Board support for pocore: each module wraps :class:`pocore.top.Top` for one board.

This folder installs as the ``pocore.boards`` package. A board module defines

* ``RESOURCES``: the peripherals pocore expects, as amaranth-boards resources on the board's
  connectors (the encoder and H-bridge, the ADC, the host SPI link, and optional gate outputs);
* ``PLATFORM``: the amaranth-boards platform class;
* ``CLK_HZ``: the system clock it builds ``Top`` for;
* ``design(clk_hz=CLK_HZ, **options)``: the board's top-level elaboratable.

* ``resources(axes)``: the resources of a core of ``axes`` axes (``RESOURCES`` is that of one);
* ``MAX_AXES``: the most axes it has pins for.

Every board takes ``bridge_style`` (:data:`BOARD_BRIDGE_STYLES`; ``"en_dir"`` for the PmodHB5 by
default) and ``axes`` (default 1), and passes its other options to :class:`~pocore.top.Top`,
whose defaults the boards keep: ``dead_time_floor=0``, no floor (set it from your bridge's
datasheet; pocore has no datasheet figure for the PmodHB5's bridge), and
``supply_channel=False`` (a PmodAD1 whose D1 is left unconnected would read as an
under-voltage).

A core of several axes drives a PmodHB5 per axis (the EN/DIR style only: the boards have no
room for four gates per axis) on resources numbered by axis, and a PmodAD1 per two axes: an
even axis reads its current on D0 and gives the ADC its CS and SCLK, the next odd axis reads
D1 (:data:`AXIS_PIN_MAP`). That is sound because every axis's ADC chip select and clock are the
same in every cycle (``tests/test_axes.py`` checks it); the supply channel is then left out.

``pocore build --board NAME [--axes N]`` builds one of them (:mod:`pocore.tools.build`).
"""

from amaranth.build import Pins, Resource, Subsignal
from amaranth.lib import io, wiring

__all__ = ["BOARDS", "PIN_MAP", "AXIS_PIN_MAP", "BOARD_BRIDGE_STYLES", "check_bridge_style",
           "check_axes", "resource", "connect_pins", "board_module"]

#: The bridge styles (:data:`pocore.pwm.BRIDGE_STYLES`) that the boards have pins for: the
#: PmodHB5's EN/DIR (each board's default) and the gates of a bridge of the user's own.
BOARD_BRIDGE_STYLES = ("en_dir", "complementary")


def check_bridge_style(board, style, axes=1):
    """Return ``style`` if ``board`` has pins for it in a core of ``axes`` axes.

    Raises
    ------
    ValueError
        If it is not one of :data:`BOARD_BRIDGE_STYLES`, or not ``"en_dir"`` for several axes.
    """
    if style not in BOARD_BRIDGE_STYLES:
        raise ValueError(f"The {board} build has pins for the "
                         f"{' and '.join(map(repr, BOARD_BRIDGE_STYLES))} bridge styles, not "
                         f"{style!r}")
    if axes > 1 and style != "en_dir":
        raise ValueError(f"The {board} build of {axes} axes has pins for the 'en_dir' bridge "
                         f"style only, not {style!r}")
    return style


def check_axes(board, axes, most):
    """Return ``axes`` if ``board`` has pins for that many (at most ``most``).

    Raises
    ------
    TypeError, ValueError
        If ``axes`` is not an ``int`` from 1 to ``most``.
    """
    if not isinstance(axes, int) or isinstance(axes, bool):
        raise TypeError(f"Axes must be an integer, not {axes!r}")
    if not 1 <= axes <= most:
        raise ValueError(f"The {board} has pins for 1 to {most} axes, not {axes}")
    return axes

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


# The PmodHB5's pins, the same on every axis.
_BRIDGE_AND_ENCODER = {key: port for key, port in PIN_MAP.items() if key[0] == "hb5"}
#: In a core of several axes, axis ``k``'s port for each ``(resource, subsignal)``: of resource
#: number ``k`` for the bridge and encoder, of ADC resource number ``k // 2`` for the ADC (an
#: even axis has CS, SCLK and D0, an odd one D1).
AXIS_PIN_MAP = {
    "even": {**_BRIDGE_AND_ENCODER, ("current_adc", "cs"): "adc_cs",
             ("current_adc", "sclk"): "adc_sclk", ("current_adc", "sdo"): "adc_sdo"},
    "odd": {**_BRIDGE_AND_ENCODER, ("current_adc", "sdo1"): "adc_sdo"},
}


def resource(name, conn, attrs, *, number=0, **pins):
    """Return resource ``name`` ``number`` with one subsignal per ``subsignal=(pin,
    direction)`` on connector ``conn``."""
    return Resource(name, number, *(Subsignal(subsignal, Pins(pin, dir=direction, conn=conn))
                                    for subsignal, (pin, direction) in pins.items()), attrs)


def _pin_assignments(top):
    """Yield ``(resource, number, subsignal, port name, port)`` for every pin of ``top``."""
    if top.axes == 1:
        for (resource, subsignal), port_name in PIN_MAP.items():
            if port_name in top.signature.members:
                yield resource, 0, subsignal, port_name, getattr(top, port_name)
        return
    for (resource, subsignal), port_name in PIN_MAP.items():
        if resource == "host_spi":
            yield resource, 0, subsignal, port_name, getattr(top, port_name)
    for axis in range(top.axes):
        for (resource, subsignal), port_name in AXIS_PIN_MAP[("even", "odd")[axis % 2]].items():
            number = axis // 2 if resource == "current_adc" else axis
            yield resource, number, subsignal, port_name, getattr(top, port_name)[axis]


def connect_pins(m, platform, top):
    """Request every resource that ``top``'s ports need (:data:`PIN_MAP` for one axis, with
    the bridge pins of its style; :data:`AXIS_PIN_MAP` for several), and connect each pin to
    its port through an I/O buffer; the direction comes from ``top``'s signature."""
    resources = {}
    for resource, number, subsignal, port_name, port in _pin_assignments(top):
        if (resource, number) not in resources:
            resources[resource, number] = platform.request(resource, number, dir="-")
        pins = getattr(resources[resource, number], subsignal)
        flow = top.signature.members[port_name].flow
        name = f"{resource}_{subsignal}" if top.axes == 1 else \
            f"{resource}{number}_{subsignal}"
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

