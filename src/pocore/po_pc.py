"""Encoder-edge-triggered time-domain passivity observer and controller (Han & Ryu 2008, §4.3).

The sign convention is :class:`PassivityController`'s (and docs/design.md, *Sign conventions*).

Energy, per encoder edge
------------------------
Edges are the only times the position is known, so the observer charges energy edge by edge.
The displacement since the previous edge is one count in the direction of the edge when it
continues the previous direction, and zero when it reverses it (a reversal crosses the same line
again: docs/design.md, *Reversal*; the first edge after reset charges zero as well). With ``d`` that
displacement in counts and ``i`` the current chosen by ``source``::

    po <- po - i * d                         # in current LSBs times counts
    w   = po - i * dir                       # one-step prediction: the next count at the same i

One LSB of ``po`` is ``Kt * current_lsb * 2π / counts_per_rev`` joules (:attr:`energy_lsb`).
The energy source is selectable (:class:`EnergySource`): the measured current at the edge (the
paper), its mean over the interval between edges (sum over count from the current loop, rounded
to nearest; docs/design.md, *Which current*), or the reference current (AIM 2009).
Currents within ``deadband`` of zero count as zero.

Control
-------
When ``w < 0`` the controller must dissipate ``-w`` over the next count. Over one count a
current of ``-w`` LSBs does exactly that, so the PC magnitude is ``min(-w, pc_cap)``: no divider
and no velocity multiply. The PC always opposes the velocity estimate: ``pc = -sign(v) * mag``,
and it is 0 while the estimate is 0 (a reversal, or standstill after the T-method's timeout)
from the cycle after it reaches 0, as well as in any cycle whose estimate has the other sign
than the cycle before.
Between edges the PC follows ``α·v_est(t)`` from below: the T-method's estimate falls as ``m/t``
once ``t`` passes the period ``m`` of the last interval, and the PC halves each time ``t``
doubles past ``m``, so ``|pc(t)| <= mag * min(1, m / t)`` in every cycle. ``pc_cap`` bounds the
overshoot of docs/design.md, *Overshoot*. ``iref = clamp(f2 + pc + damping, ±current_limit)``,
two cycles on, where ``damping`` is an injected damper's current (:mod:`pocore.damping`; 0 when
nothing drives it).

``dissipated`` counts the energy the PC and the injected damping applied: at each edge,
``-(iref - f2) * d`` with the ``iref`` of that edge and the ``f2`` it was computed from. With
the reference current as the source and no dead-band, the bookkeeping is exact in integer
units: every change of ``po`` equals ``-f2 * d`` (the environment's energy) plus the change of
``dissipated``.
"""


from amaranth.hdl import Cat, Module, Mux, Signal, signed, unsigned
from amaranth.lib import enum, wiring
from amaranth.lib.wiring import In, Out

from ._hdl import absolute, clamp, saturate
from ._validate import check_bool, check_int, check_real
from .config import DEFAULT_CONFIG, energy_lsb
from .current_loop import IntervalSum
from .divider import SequentialDivider
from .interfaces import CurrentCommand, EncoderEdges, VelocityEstimate, alias

__all__ = ["EnergySource", "SOURCES", "PassivityController", "energy_lsb", "FILTER_SHIFT",
           "charged_source"]

#: The low-pass of :attr:`EnergySource.FILTERED`: at each sample ``i`` its accumulator ``acc``
#: takes ``acc + i - (acc >> FILTER_SHIFT)``, and it charges ``(acc + 2**(FILTER_SHIFT - 1)) >>
#: FILTER_SHIFT``, saturated to 16 bits: a time constant of ``2**FILTER_SHIFT`` samples (256,
#: 1.28 ms at the core's 200 kHz loop), the value that the fast loop found best
#: (docs/design.md, *Which current*).
FILTER_SHIFT = 8


class EnergySource(enum.Enum, shape=2):
    """Which current the observer charges energy with."""
    EDGE = 0        #: measured current at the edge (Han & Ryu 2008)
    MEAN = 1        #: mean measured current over the interval between edges
    REFERENCE = 2   #: reference current ``iref`` at the edge (AIM 2009 variant)
    FILTERED = 3    #: measured current through a first-order low-pass, at the edge


#: The energy sources by the names that scenarios and tools use: ``"edge"``, ``"mean"``,
#: ``"reference"``, ``"filtered"``.
SOURCES = {source.name.lower(): source for source in EnergySource}


def charged_source(source, *, mean_source=True, filtered_source=False):
    """Return the :class:`EnergySource` whose current a :class:`PassivityController` with (or
    without) ``mean_source`` and ``filtered_source`` charges when ``source`` is selected.

    A source that the block lacks charges a stand-in: ``MEAN`` the filtered current, its
    low-pass estimate, if the block has that, else the reference current; ``FILTERED`` the
    reference current. The reference is free of the edge sample's ripple and noise, which drag
    in free motion (docs/design.md, *Which current*).
    """
    source = EnergySource(source)
    if source == EnergySource.MEAN and not mean_source:
        source = EnergySource.FILTERED
    if source == EnergySource.FILTERED and not filtered_source:
        source = EnergySource.REFERENCE
    return source


class PassivityController(wiring.Component):
    """Passivity observer and series passivity controller, updated on every encoder edge.

    Sign convention
    ---------------
    Power is positive when it flows *into* the one-port formed by the virtual environment and
    the controller, that is when the motor's torque opposes the motion: ``P = -Kt * i * ω``, with
    the current ``i`` positive when it drives the position up. The port is passive while
    ``po >= 0``. A virtual wall that stores the energy pushed into it keeps ``po`` at its stored
    energy; one that gives back more than it took drives ``po`` negative. The PC always opposes
    the velocity estimate, ``pc = -sign(velocity) * magnitude``, and is 0 while the estimate is 0.

    Typical run-time inputs
    -----------------------
    ``enable`` 1; ``source`` ``MEAN`` where the block has it; ``pc_cap`` about 0.3 A (69 LSBs at
    the default scale); ``current_limit`` the motor's limit, 2 A (458 LSBs); ``deadband`` 0 with
    a mean source, a few LSBs with ``EDGE``. As ports they reset to 0 (``source`` to ``EDGE``),
    which holds the PC and ``iref`` at 0 until they are driven; :class:`~pocore.top.Top`'s
    registers reset to the typical values.

    Parameters
    ----------
    po_width : int
        Width of ``po``, ``w`` and ``dissipated``, in bits. Default 32 (about 340 J at the
        default scales; a haptic contact moves millijoules).
    velocity_width : int
        Width of the ``velocity`` input. Default 42 (a :class:`~pocore.tmethod.TMethodVelocity`
        at 24 MHz with 16 fractional bits is 42 bits wide).
    timer_width : int
        Width of the interval timer that paces the PC's decay, in bits. Default 24.
    kt, current_lsb, counts_per_rev : float, float, int
        Torque constant (N·m/A), current per LSB (A) and encoder counts per revolution. They
        change no gateware: they set the Python-side scale :attr:`energy_lsb`, and
        ``current_lsb`` is the scale that ``command`` carries, which
        :func:`pocore.interfaces.connect` checks against the current loop's. Defaults those of
        :data:`~pocore.config.DEFAULT_CONFIG` (23.5e-3, 3.3 / 4096 / 0.185, 4096).
    mean_source : bool
        Include :attr:`EnergySource.MEAN` (its 16-bit divider and the ``interval`` input).
        Default ``True``. Without it the block has no ``interval`` port, and ``MEAN`` charges
        the filtered current, as ``FILTERED`` does, if the block has the filtered source, and
        else the reference current, as ``REFERENCE`` does (:func:`charged_source`). The
        filtered current observes most of the energy that the mean does; the reference sees
        almost none of what the loop generates, but does not drag in free motion as the edge
        sample does (docs/design.md, *Which current*).
    filtered_source : bool
        Include :attr:`EnergySource.FILTERED` (the ``sampled`` input and a low-pass of
        ``current``: :data:`FILTER_SHIFT`). Default ``False``; without it ``FILTERED`` charges
        the reference current, as ``REFERENCE`` does.

    Members
    -------
    edges : In(EncoderEdges)
        Counts from :class:`~pocore.tmethod.QuadratureDecoder` (the properties ``step`` and
        ``dir`` are its two signals).
    estimate : In(VelocityEstimate(velocity_width))
        ``velocity``, the estimate of a :class:`~pocore.tmethod.TMethodVelocity`; only its sign,
        and whether it was 0 in the cycle before (``moving``), are used (the property
        ``velocity``).
    current : In(signed(16))
        Last measured current, in current LSBs.
    interval : In(IntervalSum())
        Samples accumulated over the interval that a step ends, from
        :class:`~pocore.current_loop.CurrentLoop`; read in the cycle after ``step`` (with
        ``mean_source``).
    sampled : In(1)
        Strobe in the first cycle in which ``current`` shows a new sample: the low-pass takes
        it (with ``filtered_source``).
    f2 : In(signed(16))
        The virtual environment's force command, in current LSBs.
    damping : In(signed(16))
        An injected damping current, in current LSBs, added to ``iref`` with the PC: the
        ``damping`` of a :class:`~pocore.damping.DampingInjector`, or 0.
    enable : In(1)
        Enables the PC; the PO observes either way.
    po_reset : In(1)
        Sets ``po``, ``w``, ``dissipated`` and the PC to 0.
    source : In(EnergySource)
        Energy source.
    pc_cap : In(unsigned(15))
        Largest PC magnitude, in current LSBs.
    current_limit : In(unsigned(15))
        Largest ``|iref|``, in current LSBs.
    deadband : In(unsigned(15))
        Currents with ``|i| <= deadband`` count as 0 in the energy.
    po : Out(signed(po_width))
        Observed energy, in :attr:`energy_lsb`; saturates.
    w : Out(signed(po_width))
        Predicted energy after the next count, in :attr:`energy_lsb`; saturates.
    pc : Out(signed(16))
        PC current, in current LSBs, against the velocity estimate: ``-sign(velocity)`` times
        the PC magnitude and its decay of the cycle before.
    command : Out(CurrentCommand(current_lsb))
        ``iref``, the current reference ``f2 + pc + damping`` clamped to ``±current_limit``,
        for the current loop: registered, from the ``f2``, ``pc`` and ``damping`` of two
        cycles before and the
        ``current_limit`` of the cycle before (the property ``iref``).
    dissipated : Out(signed(po_width))
        Energy the PC and the injected damping applied, in :attr:`energy_lsb`; saturates.
    pc_active : Out(1)
        The PC is non-zero.
    pc_saturated : Out(1)
        The PC was clamped by ``pc_cap`` at the last edge, or ``iref`` by ``current_limit``.
    updated : Out(1)
        Strobe in the first cycle that shows an edge's ``po`` and ``w``; ``pc`` shows its PC
        from the next cycle.
    overrun : Out(1)
        Strobe when an edge arrived with two already waiting; it is not charged.

    Latency
    -------
    An edge is charged :attr:`latency` cycles after its ``step`` at most (the mean-current
    division, if included, takes most of it); one more edge can wait meanwhile, so edges at least
    :attr:`latency` cycles apart are all charged.

    Raises
    ------
    TypeError
        If a parameter has the wrong type.
    ValueError
        If a parameter is out of range.
    """
    DIVIDER_QUOTIENT_WIDTH = 16

    def __init__(self, *, po_width=32, velocity_width=42, timer_width=24,
                 kt=DEFAULT_CONFIG.kt_n_m_per_a, current_lsb=DEFAULT_CONFIG.current_lsb,
                 counts_per_rev=DEFAULT_CONFIG.counts_per_rev, mean_source=True,
                 filtered_source=False):
        self._po_width = check_int("PO width", po_width, minimum=18, maximum=64)
        self._velocity_width = check_int("Velocity width", velocity_width, minimum=2)
        self._timer_width = check_int("Timer width", timer_width, minimum=2, maximum=48)
        self._kt = check_real("Torque constant", kt, positive=True)
        self._current_lsb = check_real("Current LSB", current_lsb, positive=True)
        self._counts_per_rev = check_int("Counts per revolution", counts_per_rev, minimum=1)
        self._mean_source = check_bool("Mean source", mean_source)
        self._filtered_source = check_bool("Filtered source", filtered_source)
        super().__init__({
            "edges": In(EncoderEdges()),
            "estimate": In(VelocityEstimate(velocity_width)),
            "current": In(signed(16)),
            **({"interval": In(IntervalSum())} if mean_source else {}),
            **({"sampled": In(1)} if filtered_source else {}),
            "f2": In(signed(16)),
            "damping": In(signed(16)),
            "enable": In(1),
            "po_reset": In(1),
            "source": In(EnergySource),
            "pc_cap": In(unsigned(15)),
            "current_limit": In(unsigned(15)),
            "deadband": In(unsigned(15)),
            "po": Out(signed(po_width)),
            "w": Out(signed(po_width)),
            "pc": Out(signed(16)),
            "command": Out(CurrentCommand(self._current_lsb)),
            "dissipated": Out(signed(po_width)),
            "pc_active": Out(1),
            "pc_saturated": Out(1),
            "updated": Out(1),
            "overrun": Out(1),
        })

    @property
    def po_width(self):
        """Width of ``po``, in bits."""
        return self._po_width

    @property
    def timer_width(self):
        """Width of the interval timer, in bits."""
        return self._timer_width

    @property
    def mean_source(self):
        """Whether :attr:`EnergySource.MEAN` is included."""
        return self._mean_source

    @property
    def filtered_source(self):
        """Whether :attr:`EnergySource.FILTERED` is included."""
        return self._filtered_source

    @property
    def current_lsb(self):
        """Current per LSB of ``current``, ``f2``, ``pc`` and ``iref``, in amperes."""
        return self._current_lsb

    step = alias("edges.step")
    dir = alias("edges.dir")
    velocity = alias("estimate.velocity")
    iref = alias("command.iref")

    @property
    def energy_lsb(self):
        """Energy per LSB of ``po``, ``w`` and ``dissipated``, in joules."""
        return energy_lsb(self._kt, self._current_lsb, self._counts_per_rev)

    @property
    def latency(self):
        """Most cycles from a ``step`` to its ``updated`` strobe, with nothing queued: 10, and the
        mean's division besides if it is included."""
        return 10 + (self.DIVIDER_QUOTIENT_WIDTH + 1 if self._mean_source else 0)

    def elaborate(self, platform):
        m = Module()
        pw, tw = self._po_width, self._timer_width

        # Cycles since the last step, saturating: the period of the interval a step ends.
        elapsed = Signal(tw)
        with m.If(self.step):
            m.d.sync += elapsed.eq(1)
        with m.Elif(elapsed != (1 << tw) - 1):
            m.d.sync += elapsed.eq(elapsed + 1)

        # Capture an edge's inputs in the cycle after its step, when the interval sum is ready.
        capture = Signal()
        capture_dir = Signal()
        m.d.sync += capture.eq(self.step)
        with m.If(self.step):
            m.d.sync += capture_dir.eq(self.dir)

        slot_layout = {"dir": 1, "current": signed(16), "iref": signed(16), "f2": signed(16)}
        if self._mean_source:
            slot_layout.update({"sum": signed(32), "count": unsigned(16)})
        if self._filtered_source:
            slot_layout["filtered"] = signed(16)
            # The low-pass's accumulator holds 2**FILTER_SHIFT times the filtered current, and
            # one bit more: the floor of the shift lets it pass 32767 * 2**FILTER_SHIFT.
            accumulator = Signal(signed(16 + FILTER_SHIFT + 1))
            with m.If(self.sampled):
                m.d.sync += accumulator.eq(accumulator + self.current
                                           - (accumulator >> FILTER_SHIFT))
            filtered = saturate((accumulator + (1 << (FILTER_SHIFT - 1))) >> FILTER_SHIFT, 16)
        iref_f2 = Signal(signed(16))         # the `f2` of which `iref` is the sum
        queued = Signal()
        slot = {name: Signal(shape, name=f"slot_{name}") for name, shape in slot_layout.items()}

        m.d.sync += self.overrun.eq(0)
        take = Signal()
        with m.If(capture):
            with m.If(queued & ~take):
                m.d.sync += self.overrun.eq(1)
            with m.Else():
                m.d.sync += [
                    queued.eq(1),
                    slot["dir"].eq(capture_dir),
                    slot["current"].eq(self.current),
                    slot["iref"].eq(self.iref),
                    slot["f2"].eq(iref_f2),
                ]
                if self._mean_source:
                    m.d.sync += [slot["sum"].eq(self.interval.sum),
                                 slot["count"].eq(self.interval.count)]
                if self._filtered_source:
                    m.d.sync += slot["filtered"].eq(filtered)
        with m.Elif(take):
            m.d.sync += queued.eq(0)

        source = Signal(signed(17))
        counted = Signal(signed(17))         # the source, 0 within the dead-band
        last_dir = Signal()
        have_last = Signal()
        pc_magnitude = Signal(unsigned(15))
        cap_hit = Signal()
        shift = Signal(range(17))
        threshold = Signal(tw + 1)           # the time of the next halving, less one
        energy = Signal(signed(17))          # this edge's energy, in energy LSBs
        next_energy = Signal(signed(17))     # the next count's, at the same current
        spent = Signal(signed(18))           # the PC's energy at this edge
        deficit = Signal(signed(17))         # -w, saturated
        wanted = Signal()                    # the PC acts at this edge
        capped = Signal(unsigned(15))        # the PC magnitude: the deficit, capped
        over_cap = Signal()
        load_magnitude = Signal()            # in Control: `capped` is the new magnitude

        # An edge is taken from the slot in one cycle: its source current is chosen (or its
        # mean's division started) there, and only what the later steps need is kept.
        job_dir = Signal()
        job_applied = Signal(signed(17))     # iref - f2, the PC's current at the edge
        job_negative = Signal()              # the sign of the interval sum, for the mean
        if self._mean_source:
            m.submodules.divider = divider = SequentialDivider(32, 16,
                                                               self.DIVIDER_QUOTIENT_WIDTH)
            # The mean is rounded to nearest, so that it does not bias the energy towards zero.
            abs_sum = absolute(slot["sum"])
            m.d.comb += [
                divider.request.payload.dividend.eq(abs_sum + (slot["count"] >> 1)),
                divider.request.payload.divisor.eq(slot["count"]),
                divider.result.ready.eq(1),
            ]

        m.d.sync += [self.updated.eq(0), load_magnitude.eq(0)]
        # The new magnitude feeds the decay's shifter and negation; a flag of its own selects it,
        # off the state decode.
        with m.If(load_magnitude):
            m.d.sync += pc_magnitude.eq(capped)
        with m.FSM():
            with m.State("Idle"):
                with m.If(queued):
                    m.d.comb += take.eq(1)
                    m.d.sync += [
                        job_dir.eq(slot["dir"]),
                        job_applied.eq(slot["iref"] - slot["f2"]),
                    ]
                    m.next = "Deadband"
                    # A source that the block lacks charges a stand-in (`charged_source`).
                    charges = {selected: charged_source(selected, mean_source=self._mean_source,
                                                        filtered_source=self._filtered_source)
                               for selected in EnergySource}
                    charged_as_reference = [selected for selected, charged in charges.items()
                                            if charged == EnergySource.REFERENCE]
                    charged_as_filtered = [selected for selected, charged in charges.items()
                                           if charged == EnergySource.FILTERED]
                    with m.Switch(self.source):
                        with m.Case(*charged_as_reference):
                            m.d.sync += source.eq(slot["iref"])
                        if self._filtered_source:
                            with m.Case(*charged_as_filtered):
                                m.d.sync += source.eq(slot["filtered"])
                        if self._mean_source:
                            with m.Case(EnergySource.MEAN):
                                m.d.sync += job_negative.eq(slot["sum"] < 0)
                                with m.If(slot["count"] == 0):
                                    m.d.sync += source.eq(slot["current"])
                                with m.Else():
                                    m.d.comb += divider.request.valid.eq(1)
                                    m.next = "Divide"
                        with m.Default():
                            m.d.sync += source.eq(slot["current"])
            if self._mean_source:
                with m.State("Divide"):
                    with m.If(divider.result.valid):
                        quotient = divider.result.payload.quotient
                        m.d.sync += source.eq(Mux(job_negative, -quotient, quotient))
                        m.next = "Deadband"
            # Short steps rather than one long one, for the clock rate: the dead-band, the energy
            # of the edge, the new ``po``, the prediction from it, the deficit, its cap, then the
            # PC.
            with m.State("Deadband"):
                m.d.sync += counted.eq(Mux(absolute(source) <= self.deadband, 0, source))
                m.next = "Count"
            with m.State("Count"):
                forward = job_dir == 0
                continues = have_last & (job_dir == last_dir)
                # Energy in: -i * d. Applied PC: iref - f2; its energy -(iref - f2) * d.
                one_count = Mux(forward, -counted, counted)
                m.d.sync += [
                    next_energy.eq(one_count),
                    energy.eq(Mux(continues, one_count, 0)),
                    spent.eq(Mux(continues, Mux(forward, -job_applied, job_applied), 0)),
                    last_dir.eq(job_dir),
                    have_last.eq(1),
                ]
                m.next = "Charge"
            with m.State("Charge"):
                m.d.sync += [
                    self.po.eq(saturate(self.po + energy, pw)),
                    self.dissipated.eq(saturate(self.dissipated + spent, pw)),
                ]
                m.next = "Predict"
            with m.State("Predict"):
                m.d.sync += self.w.eq(saturate(self.po + next_energy, pw))
                m.next = "Deficit"
            with m.State("Deficit"):
                # The deficit, saturated to 17 bits: the cap has 15.
                m.d.sync += [deficit.eq(saturate(-self.w, 17)), wanted.eq(self.enable & self.w[-1])]
                m.next = "Cap"
            with m.State("Cap"):
                m.d.sync += [capped.eq(Mux(wanted, clamp(deficit, 0, self.pc_cap), 0)),
                             over_cap.eq(deficit > self.pc_cap), load_magnitude.eq(1)]
                m.next = "Control"
            with m.State("Control"):
                m.d.sync += [
                    cap_hit.eq(wanted & over_cap),
                    self.updated.eq(1),
                ]
                m.next = "Idle"

        # Decay between edges, from the last step: halve each time the time since it doubles past
        # the period it ended, one cycle early, for the PC shows the state a cycle late. The
        # threshold is kept less one: `2 * t - 1` is `(t - 1) * 2 + 1`, and at a step it is the
        # elapsed time less one (0 when nothing has elapsed, at reset).
        with m.If(self.step):
            m.d.sync += [shift.eq(0), threshold.eq(Mux(elapsed == 0, 0, elapsed - 1))]
        with m.Elif((elapsed >= threshold) & (shift != 16)):
            m.d.sync += [shift.eq(shift + 1),
                         threshold.eq(Mux(threshold[tw], threshold, Cat(1, threshold)))]

        with m.If(self.po_reset):
            m.d.sync += [self.po.eq(0), self.w.eq(0), self.dissipated.eq(0), cap_hit.eq(0)]
            m.d.sync += pc_magnitude.eq(0)

        # The decayed magnitude, and its negation, are registers: the PC follows the magnitude and
        # the shift a cycle later, with the path to `iref` starting at flip-flops and the
        # shifter's and the negation's at the state's. A shift of 15 or 16 leaves nothing of the
        # 15-bit magnitude.
        decayed = Signal(unsigned(15))
        decayed_negated = Signal(signed(16))
        shifted = pc_magnitude >> shift
        m.d.sync += [decayed.eq(shifted), decayed_negated.eq(-shifted)]
        # Whether the velocity was 0 is registered, off the path from the estimator to `iref`;
        # a sign that differs from the registered one turns the PC off, so it never pushes along
        # the estimate.
        moving = Signal()
        negative = Signal()
        m.d.sync += [moving.eq(self.estimate.moving), negative.eq(self.velocity[-1])]
        acting = moving & (negative == self.velocity[-1])
        m.d.comb += self.pc.eq(Mux(acting, Mux(negative, decayed, decayed_negated), 0))
        # `iref` is two registers on: the sum, then the clamp, so that each is a path of its own
        # and every reader of `iref` starts at a flip-flop. The edges take the `f2` it was
        # computed from.
        total = Signal(signed(18))
        total_f2 = Signal(signed(16))
        m.d.sync += [total.eq(self.f2 + self.pc + self.damping), total_f2.eq(self.f2)]
        limit = self.current_limit
        limit_hit = Signal()
        m.d.sync += [
            self.iref.eq(clamp(total, -limit, limit)),
            limit_hit.eq((total > limit) | (total < -limit)),
            iref_f2.eq(total_f2),
        ]
        m.d.comb += [
            self.pc_active.eq(self.pc != 0),
            self.pc_saturated.eq(cap_hit | limit_hit),
        ]
        return m
