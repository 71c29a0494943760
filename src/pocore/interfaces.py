"""The interfaces between pocore's blocks, as signatures that :func:`connect` joins.

A design composes the blocks the way Amaranth designs do: each block has a member of one of these
signatures, and :func:`connect` wires a producer to its consumers in one call, which reads as the
block diagram::

    connect(m, decoder.edges, tmethod.edges)          # encoder counts
    connect(m, pwm.adc_trigger, adc.trigger)          # a conversion at each carrier peak
    connect(m, adc.samples, loop.samples)             # measured currents
    connect(m, tmethod.estimate, po_pc.estimate)      # the velocity estimate
    connect(m, po_pc.command, loop.command)           # the current reference

Where an interface carries a quantity, its signature carries the quantity's scale, and
:func:`connect` refuses two ends that disagree on it, as :func:`amaranth.lib.wiring.connect`
refuses two ends of different widths.
"""

from amaranth.hdl import signed
from amaranth.lib import wiring
from amaranth.lib.wiring import Out

from ._validate import check_int, check_real

__all__ = ["EncoderEdges", "ADCTrigger", "CurrentSamples", "CurrentCommand", "VelocityEstimate",
           "connect", "alias"]


class EncoderEdges(wiring.Signature):
    """One strobe per encoder count.

    Members
    -------
    step : Out(1)
        Strobe for one cycle per count.
    dir : Out(1)
        Valid with ``step``: 0 when the position increased, 1 when it decreased.
    """
    def __init__(self):
        super().__init__({"step": Out(1), "dir": Out(1)})

    def __repr__(self):
        return "EncoderEdges()"


class ADCTrigger(wiring.Signature):
    """A request for one conversion.

    Members
    -------
    strobe : Out(1)
        Strobe: start a conversion (the sample is taken as CS falls).
    """
    def __init__(self):
        super().__init__({"strobe": Out(1)})

    def __repr__(self):
        return "ADCTrigger()"


class _Scaled:
    """Equality and ``repr`` of a signature that carries a scale."""
    _scale_name = "current_lsb"

    def _scale(self):
        return getattr(self, self._scale_name)

    def __eq__(self, other):
        return type(self) is type(other) and self._scale() == other._scale() and \
            self.members == other.members

    def __hash__(self):
        return hash((type(self), self._scale()))

    def __repr__(self):
        return f"{type(self).__name__}({self._scale_name}={self._scale()!r})"


class CurrentSamples(_Scaled, wiring.Signature):
    """Measured currents, one per conversion: a stream without back-pressure, with the members
    of :class:`amaranth.lib.stream.Signature` less ``ready`` (``lib.stream``'s signature cannot
    carry the current's scale).

    Parameters
    ----------
    current_lsb : float
        Current per LSB of ``payload``, in amperes.

    Members
    -------
    payload : Out(signed(16))
        The current, in current LSBs: positive when it flows from bridge leg A to leg B.
    valid : Out(1)
        Strobe: ``payload`` holds a new measurement.
    """
    def __init__(self, current_lsb):
        self.current_lsb = check_real("Current LSB", current_lsb, positive=True)
        super().__init__({"payload": Out(signed(16)), "valid": Out(1)})


class CurrentCommand(_Scaled, wiring.Signature):
    """The current reference of the current loop.

    Parameters
    ----------
    current_lsb : float
        Current per LSB of ``iref``, in amperes.

    Members
    -------
    iref : Out(signed(16))
        The reference, in current LSBs, with the sign of :class:`CurrentSamples`.
    """
    def __init__(self, current_lsb):
        self.current_lsb = check_real("Current LSB", current_lsb, positive=True)
        super().__init__({"iref": Out(signed(16))})


class VelocityEstimate(_Scaled, wiring.Signature):
    """A velocity estimate, positive when the position increases.

    Parameters
    ----------
    width : int
        Width of ``velocity``, in bits.

    Members
    -------
    velocity : Out(signed(width))
        The estimate, in the producer's ``velocity_lsb``.
    moving : Out(1)
        ``velocity != 0``, in the same cycle. The producer registers it with ``velocity``, so
        that a consumer that must act on a zero estimate at once (the PC and the injected
        damper never push while it is 0) starts its test at a flip-flop rather than at the end
        of a wide reduction of ``velocity``.
    """
    _scale_name = "width"

    def __init__(self, width):
        self.width = check_int("Velocity width", width, minimum=2)
        super().__init__({"velocity": Out(signed(width)), "moving": Out(1)})


def connect(m, source, *sinks):
    """Connect ``source`` to ``sinks`` with :func:`amaranth.lib.wiring.connect`, after checking
    that every end carries the same scale.

    Raises
    ------
    ValueError
        If a sink's signature disagrees with the source's on a scale (a current LSB or a
        velocity width).
    """
    produced = source.signature
    for sink in sinks:
        consumed = sink.signature.flip()
        if isinstance(produced, _Scaled) and produced != consumed:
            raise ValueError(f"Cannot connect {produced!r} to {consumed!r}: the scales differ")
    wiring.connect(m, source, *sinks)


def alias(path):
    """Return a read-only property that is the signal at the dotted ``path`` of members, so
    that a block keeps a flat name for one signal of an interface: ``step = alias("edges.step")``.
    """
    names = path.split(".")

    def get(self):
        value = self
        for name in names:
            value = getattr(value, name)
        return value
    return property(get, doc=f"``{path}``.")
