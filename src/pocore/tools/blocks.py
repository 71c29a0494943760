"""The blocks that the tools build by name, each with its default parameters at one clock:
``pocore verilog BLOCK`` and ``pocore bench size``."""

from ..config import DEFAULT_CONFIG

__all__ = ["BLOCKS", "DEFAULT_CLK_HZ", "block_factories"]

#: The clock the blocks are built for unless a tool is told otherwise: the core's, in hertz.
DEFAULT_CLK_HZ = DEFAULT_CONFIG.clk_hz

#: The block names, in the order the tools list them.
BLOCKS = ("decoder", "tmethod", "mmethod", "mtmethod", "mtmethod_8_axes", "adc", "current_loop",
          "current_loop_2_axes", "current_loop_8_axes", "pwm", "damping", "po_pc", "regs",
          "regs_2_axes", "top", "top_without_damping", "top_2_axes")


def block_factories(clk_hz=DEFAULT_CLK_HZ):
    """Return ``{name: factory}`` for every name of :data:`BLOCKS`; each factory builds the block
    with its default parameters at ``clk_hz``."""
    from ..config import CoreConfig
    from ..current_loop import ADCReader, CurrentLoop, SharedCurrentLoop
    from ..damping import DampingInjector
    from ..po_pc import PassivityController
    from ..pwm import PWM
    from ..regs import RegisterFile
    from ..tmethod import (
        MMethodVelocity,
        MTMethodVelocity,
        QuadratureDecoder,
        SharedMTMethodVelocity,
        TMethodVelocity,
    )
    from ..top import Top, register_map
    return {
        "decoder": QuadratureDecoder,
        "tmethod": lambda: TMethodVelocity(clk_hz=clk_hz),
        "mmethod": lambda: MMethodVelocity(clk_hz=clk_hz),
        "mtmethod": lambda: MTMethodVelocity(clk_hz=clk_hz),
        "mtmethod_8_axes": lambda: SharedMTMethodVelocity(axes=8, clk_hz=clk_hz),
        "adc": lambda: ADCReader(clk_hz=clk_hz),
        "current_loop": CurrentLoop,
        "current_loop_2_axes": lambda: SharedCurrentLoop(axes=2),
        "current_loop_8_axes": lambda: SharedCurrentLoop(axes=8),
        "pwm": lambda: PWM(clk_hz=clk_hz),
        "damping": lambda: DampingInjector(clk_hz=clk_hz),
        "po_pc": PassivityController,
        "regs": lambda: RegisterFile(register_map()),
        "regs_2_axes": lambda: RegisterFile(register_map(), axes=2),
        "top": lambda: Top(CoreConfig(clk_hz=clk_hz)),
        "top_without_damping": lambda: Top(CoreConfig(clk_hz=clk_hz), damping=False),
        "top_2_axes": lambda: Top(CoreConfig(clk_hz=clk_hz), axes=2),
    }
