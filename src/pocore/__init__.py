"""pocore: gateware time-domain passivity control for haptic interfaces, in Amaranth HDL."""

__version__ = "0.1.0"
