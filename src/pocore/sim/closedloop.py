# amaranth: UnusedElaboratable=no
# (On CXXRTL a loop loads its core's library, and keeps an SPIMasterEmulator only for its frame
# helpers.)
"""The whole haptic loop, cycle-accurate: :class:`~pocore.top.Top` against the contact plant.

The gateware is a :class:`~pocore.sim.harness.HapticHarness` (``Top`` with emulators of its ADC,
encoder, host SPI master and bridge) on the Amaranth simulator. Through CXXRTL
(:mod:`pocore.sim.cxxrtl`) it is the harness's ``Top`` alone, with the same emulators compiled
at its pins (:class:`~pocore.sim.compiled_plant.CompiledEmulators`), cycle for cycle the same.
Python exchanges the harness's inputs and outputs twice per loop period ``W`` (120 cycles, 5 µs
at 24 MHz):

* in: the Hall sensor's ADC code, the encoder's target count and the cycle of its first new edge;
* out: the cycles each bridge switch was on, and ``Top``'s probe (PC, iref, PO, faults).

The plant is the device and hand of :class:`pocore.plant.contact.ContactPlant`, stepped once
per period on the mean winding voltage that the switch on-times give. A switch pair that is off
conducts through its diodes in the direction of the current at the start of the period. The encoder
shows each count one period after the plant crossed it, at the cycle of the crossing within
the period (a 5 µs transport delay, below the velocity estimator's resolution at contact
speeds). Each period runs in two parts, split at the cycle in which the ADC's CS falls (found
in the first period, a cycle at a time): the plant is stepped to that cycle, and the ADC model
takes the sensor's output there, as the part samples it.

On CXXRTL the periods between host frames run in compiled code (:mod:`pocore.sim.compiled_plant`),
the gateware and the plant together, with the same numbers as the Python steps, bit for bit;
``plant_step="python"`` keeps every period in Python.

The host runs every ``scenario.host_period_s``: it reads the telemetry burst over SPI with
:class:`~pocore.host.Device` on a :class:`HarnessTransport`, renders the wall from the position,
adds its software PO/PC in the ``"software"`` condition, and writes ``f2``. The frames take
simulated time, during which the loop runs on.

Conditions
----------
``off``
    The wall alone; the gateware PO observes, its PC is disabled.
``software``
    The host's conventional PO/PC, added to ``f2``; the gateware PC disabled.
``gateware``
    The gateware PO/PC, with ``scenario.source`` as its energy source.
``damping``
    The gateware's injected damper alone (:mod:`pocore.damping`), in ``scenario.damping_mode``
    with ``scenario.b_inj``; the PO observes, its PC is disabled.
``gateware+damping``
    The gateware PO/PC and the damper.
"""

import ctypes
import dataclasses
import json
import os
import sys

import numpy as np

from .._validate import check_choice, check_int, check_real
from ..damping import damping_mode
from ..host import Device, SoftwarePassivityController
from ..models.base import saturate
from ..plant.contact import (
    CONDITIONS,
    DAMPING_MODES,
    RECORDED,
    ContactPlant,
    ContactScenario,
    contact_metrics,
    record_sample,
    wall_torque,
)
from ..po_pc import SOURCES
from ..regs import MAX_AXES
from ..top import CONTROL
from .compiled_plant import CompiledEmulators, unpack_fields
from .emulators import SPIMasterEmulator
from .harness import (
    HARNESS_MAX_BYTES,
    INJECT_BITS,
    HapticHarness,
    HarnessInputs,
    HarnessOutputs,
    loop_core,
)

__all__ = ["AmaranthBackend", "HarnessTransport", "HapticLoop", "run_closed_loop", "CONDITIONS",
           "BACKENDS", "PLANT_STEPS", "layout_fields", "core_library", "harness_max_bytes"]

BACKENDS = ("cxxrtl", "amaranth")
#: Where :class:`HapticLoop` steps the plant: every period in Python, or the periods between
#: host frames in compiled code with the gateware (CXXRTL only).
PLANT_STEPS = ("python", "compiled")

_DIODE_DROP_V = 0.7                       # plant.HBridge's default
# Sensor noise is drawn this many samples at a time (the generator gives the same values in
# the same order however many it draws at once).
_NOISE_CHUNK = 4096
# Most periods one compiled call runs while a host frame is under way (a frame of 72 bytes
# takes about 40).
_FRAME_PERIODS = 256


# The libraries of the loops' cores converted in this process, by core_library's arguments
# (`_process_key`).
_CORE_LIBRARIES = {}


def _process_key(config, mean_source, supply_channel, axes, cache_dir):
    """The key of a loop's core in :data:`_CORE_LIBRARIES`."""
    return config, mean_source, supply_channel, axes, cache_dir

#: The contact that a loop's core is trained on before its profiled compile
#: (:class:`~pocore.sim.cxxrtl.Training`): the approach, the press against the wall at 5x
#: K_lim, a hold and the withdrawal, 0.09 s in all, with the PO/PC and the damper.
TRAINING_SCENARIO = ContactScenario(approach_s=0.02, press_s=0.02, hold_s=0.02,
                                    withdraw_s=0.02, rest_s=0.01)
TRAINING_CONDITION = "gateware+damping"


def _core_training(config, core_key, mean_source, supply_channel, axes, cache_dir):
    """Return the :class:`~pocore.sim.cxxrtl.Training` of a loop's core: :func:`train_core` in
    a process of its own. Its key is ``core_key``, the core's own, with the training's
    scenario, so that equal configurations written otherwise have one library."""
    from .cxxrtl import Training
    arguments = json.dumps({"config": dataclasses.asdict(config), "mean_source": mean_source,
                            "supply_channel": supply_channel, "axes": axes,
                            "cache_dir": cache_dir})
    key = repr((core_key, TRAINING_SCENARIO, TRAINING_CONDITION))
    return Training([sys.executable, "-m", "pocore.sim.training", arguments], key)


def train_core(arguments, library):
    """Run :data:`TRAINING_SCENARIO` through the loop's core compiled at ``library``, built from
    ``arguments`` (the JSON of :func:`_core_training`)."""
    from ..config import CoreConfig
    given = json.loads(arguments)
    config = CoreConfig(**given["config"])
    mean_source, supply_channel = given["mean_source"], given["supply_channel"]
    axes, cache_dir = given["axes"], given["cache_dir"]
    # The core's own library: the loop finds it here rather than compiling it, which would
    # wait for the compile that runs this training.
    _CORE_LIBRARIES[_process_key(config, mean_source, supply_channel, axes, cache_dir)] = library
    scenario = dataclasses.replace(TRAINING_SCENARIO, core=config,
                                   source="mean" if mean_source else "edge")
    loop = HapticLoop([scenario] * axes, TRAINING_CONDITION, cache_dir=cache_dir,
                      supply_channel=supply_channel)
    loop.run()


def core_library(config, *, mean_source, supply_channel=False, cache_dir=None, log=None, axes=1):
    """Return the CXXRTL library of the loop's core, ``loop_core(config,
    mean_source=mean_source, supply_channel=supply_channel, axes=axes)``
    (:func:`~pocore.sim.harness.loop_core`), compiled or found in ``cache_dir``
    (:func:`~pocore.sim.cxxrtl.default_cache_dir` if ``None``), with its label ``"loop_core"``
    (``"loop_core_N_axes"`` for several); ``log`` as :func:`~pocore.sim.cxxrtl.compile_design`
    takes it.

    The core is a function of these arguments alone (and pocore's sources), so a core
    compiled before is found in the cache under them (:func:`~pocore.sim.cxxrtl.compile_keyed`)
    without a conversion, and is converted at most once per process (about 3 s) otherwise; a
    library deleted since is compiled again.
    """
    from .cxxrtl import compile_keyed, default_cache_dir
    cache_dir = cache_dir or default_cache_dir()
    key = _process_key(config, mean_source, supply_channel, axes, cache_dir)
    label = "loop_core" if axes == 1 else f"loop_core_{axes}_axes"
    library = _CORE_LIBRARIES.get(key)
    if library is None or not os.path.exists(library):
        # The configuration's members as floats, so that equal configurations written
        # differently (a carrier of 100_000 or 100e3 Hz) have one index in the cache.
        members = tuple((field.name, float(getattr(config, field.name)))
                        for field in dataclasses.fields(config))
        core_key = repr((members, mean_source, supply_channel, axes))
        library = _CORE_LIBRARIES[key] = compile_keyed(
            lambda: loop_core(config, mean_source=mean_source, supply_channel=supply_channel,
                              axes=axes),
            core_key, cache_dir=cache_dir, label=label, log=log,
            training=_core_training(config, core_key, mean_source, supply_channel, axes,
                                    cache_dir))
    elif log is not None:
        log(f"{label}: converted earlier in this process")
    return library


def layout_fields(layout, prefix=""):
    """Return ``{name: (offset, width, signed)}`` of every leaf field of a ``lib.data`` layout,
    nested names joined with dots."""
    from amaranth.hdl import Shape
    from amaranth.lib import data
    fields = {}
    for name, field in layout:
        path = f"{prefix}{name}"
        if isinstance(field.shape, data.Layout):
            for sub, (offset, width, is_signed) in layout_fields(field.shape).items():
                fields[f"{path}.{sub}"] = (field.offset + offset, width, is_signed)
        else:
            shape = Shape.cast(field.shape)
            fields[path] = (field.offset, shape.width, shape.signed)
    return fields


class AmaranthBackend:
    """:class:`~pocore.sim.cxxrtl.CxxrtlSimulation`'s ``set``/``get``/``run`` on the Amaranth
    simulator, for the same design and the same Python code.

    Inputs set between runs are applied just after the last clock edge, as CXXRTL applies
    them; ``get`` returns the outputs as they were after the last run.

    Parameters
    ----------
    design : wiring.Component
        The design; its ports are reached by name.
    clk_hz : float
        Clock frequency, in hertz (for the simulator's time base).
    """
    def __init__(self, design, *, clk_hz):
        from amaranth.sim import Simulator
        self._design = design
        self._pending = {}
        self._snapshot = {}
        self._command = None
        self._done = False
        self.cycles = 0
        self._sim = Simulator(design)
        self._sim.add_clock(1 / clk_hz)
        outputs = [name for name, member in design.signature.members.items()
                   if member.flow.name == "Out"]

        async def testbench(ctx):
            while True:
                if self._command is None:
                    await ctx.delay(0)
                    continue
                for name, value in self._pending.items():
                    ctx.set(self._port(name), value)
                self._pending.clear()
                await ctx.tick().repeat(self._command)
                self._snapshot = {name: ctx.get(self._port(name)) for name in outputs}
                self._command = None
                self._done = True

        self._sim.add_testbench(testbench, background=True)

    def _port(self, name):
        port = getattr(self._design, name)
        return port.as_value() if hasattr(port, "as_value") else port

    def set(self, name, value):
        """Drive input ``name`` from the next cycle on (a negative value as two's
        complement)."""
        self._pending[name] = value & ((1 << len(self._port(name))) - 1)

    def get(self, name):
        """Return output ``name`` as it was after the last run, unsigned."""
        return self._snapshot[name]

    def run(self, cycles):
        """Run ``cycles`` clock cycles (at least 1)."""
        self._command, self._done = cycles, False
        while not self._done:
            self._sim.advance()
        self.cycles += cycles


class HarnessTransport:
    """A :class:`~pocore.host.Device` transport through a :class:`HapticLoop`'s SPI master:
    each exchange runs the closed loop until the frame has been clocked through."""
    def __init__(self, loop):
        self._loop = loop

    def exchange(self, data):
        """Clock ``data`` through in one frame; return the received bytes."""
        return self._loop.exchange_frame(bytes(data))


class _LoopAxis:
    """One axis of a :class:`HapticLoop`: its plant, its ports' state and its traces."""
    def __init__(self, loop, scenario, index):
        config = scenario.core
        self.index = index
        self.scenario = scenario
        self.plant = ContactPlant(scenario, loop.period_s)
        self.k_wall = scenario.k_wall
        self.software = SoftwarePassivityController(period_s=scenario.host_period_s,
                                                    counts_per_rev=config.counts_per_rev)
        # The host homes the device at the start: the core's position 0 is this count.
        self.home = self.plant.count(loop.step_rad)
        self.count = self.home
        self.noise, self.noise_at = np.zeros(0), 0
        self.state = {"enc_target": 0, "enc_delay": 0, "spi_bits": 0, "spi_request": 0,
                      "inject": 0}
        self.state["adc_code"] = self.plant.adc_code(self.take_noise(1)[0])
        self.adc_override = None
        self.on_cycles = [0, 0, 0, 0]
        self.outputs = None
        self.software_torque = 0.0
        self.host_count = None
        self.records = {key: [] for key in RECORDED}

    def take_noise(self, samples):
        """Return the sensor's next ``samples`` noise values (volts) and use them up."""
        if self.noise_at + samples > len(self.noise):
            self.noise = np.concatenate([
                self.noise[self.noise_at:],
                self.plant.hall.draw_noise(max(samples, _NOISE_CHUNK))])
            self.noise_at = 0
        noise = self.noise[self.noise_at:self.noise_at + samples]
        self.noise_at += samples
        return noise

    def sense(self):
        code = self.plant.adc_code(self.take_noise(1)[0])
        self.state["adc_code"] = code if self.adc_override is None else self.adc_override


class HapticLoop:
    """One closed-loop run of a contact scenario with the gateware in the loop.

    Parameters
    ----------
    scenario : ContactScenario or sequence of ContactScenario
        The contact; a sequence of several runs a core of as many axes
        (``Top(axes=N)``), each axis against a contact plant of its own: independent
        one-degree-of-freedom contacts behind one host link. Their cores must be the same.
    condition : str
        One of :data:`~pocore.plant.contact.CONDITIONS`.
    backend : str
        ``"cxxrtl"`` (default) or ``"amaranth"``.
    record_every : int
        Record the traces every this many loop periods. Default 20 (100 µs).
    cache_dir : str or None
        CXXRTL's library cache (:func:`pocore.sim.cxxrtl.default_cache_dir` if ``None``).
    vcd : tuple or None
        ``(path, start_s, length_s)``: record every signal of the core into the VCD file
        ``path`` from ``start_s`` seconds into the run, for ``length_s`` seconds. CXXRTL only.
        The periods of the window run in Python. A run that ends inside the window ends the
        file there, and one that ends before it writes none.
    plant_step : str or None
        One of :data:`PLANT_STEPS`; ``None`` (default) is ``"compiled"`` on CXXRTL and
        ``"python"`` on the Amaranth simulator.
    supply_channel : bool
        Build the harness with the core's supply channel
        (:class:`~pocore.sim.harness.HapticHarness`), which :attr:`supply` then feeds. Default
        ``False``.

    Several axes
    ------------
    Each host period reads and writes the axes in turn, axis 0 first, each with its own
    telemetry burst and ``f2`` write, so that axis 0 sees its frames at the cycles a core of
    one axis sees them. :attr:`device` addresses axis 0; :meth:`axis_device` any axis.
    :meth:`run` returns a list of the axes' traces. Several axes run on CXXRTL, without a VCD
    or the supply channel. The compiled plant steps every axis's plant in one call, axis by
    axis in the order that Python steps them, so that each axis's numbers are the same.

    Members
    -------
    period_cycles : int
        Clock cycles per loop period.
    axes : int
        The core's axes.
    device : Device
        The host's driver, addressing axis 0.
    plant : ContactPlant
        Axis 0's plant.
    k_wall : float
        Axis 0's wall's stiffness, in N·m/rad.
    supply : float
        The bridge's supply, in volts: the plant's, and, with ``supply_channel``, what the
        core's supply channel reads.
    adc_override : int or None
        An ADC code that replaces axis 0's sensor's (a fault).
    host_stalled : bool
        Whether the host has stopped (a fault): no host periods run while it is set.
    gateware_s : float
        Wall-clock seconds that the compiled plant's calls spent running the gateware's cycles
        (0 with the plant stepped in Python): the rest of a run's time is the plant's and
        Python's.

    Raises
    ------
    TypeError, ValueError
        For an unknown condition, backend, energy source, damping mode or plant step, a VCD or
        the compiled plant on the Amaranth backend, or a ``record_every`` that is not a
        positive integer; for several axes, scenarios of different cores or energy sources, the
        Amaranth backend, a VCD or the supply channel.
    """
    def __init__(self, scenario, condition, *, backend="cxxrtl", record_every=20,
                 cache_dir=None, vcd=None, plant_step=None, supply_channel=False):
        scenarios = list(scenario) if isinstance(scenario, (list, tuple)) else [scenario]
        if not scenarios:
            raise ValueError("A closed loop needs at least one scenario")
        self.axes = check_int("Axes", len(scenarios), minimum=1, maximum=MAX_AXES)
        scenario = scenarios[0]
        check_choice("Condition", condition, CONDITIONS)
        check_choice("Backend", backend, BACKENDS)
        if plant_step is None:
            plant_step = "compiled" if backend == "cxxrtl" else "python"
        check_choice("Plant step", plant_step, PLANT_STEPS)
        if plant_step == "compiled" and backend != "cxxrtl":
            raise ValueError("The compiled plant runs only on the cxxrtl backend")
        for each in scenarios:
            check_choice("Energy source", each.source, tuple(SOURCES))
            check_choice("Damping mode", each.damping_mode, DAMPING_MODES)
        if vcd is not None and backend != "cxxrtl":
            raise ValueError("A VCD is recorded only on the cxxrtl backend")
        if vcd is not None:
            check_real("VCD start", vcd[1], minimum=0.0)
            check_real("VCD length", vcd[2], positive=True)
        if self.axes > 1:
            if any(each.core != scenario.core or each.source != scenario.source
                   for each in scenarios):
                raise ValueError("The axes of a closed loop share one core: their scenarios "
                                 "must have the same core and energy source")
            if backend != "cxxrtl" or vcd is not None or supply_channel:
                raise ValueError("A closed loop of several axes runs on the cxxrtl backend, "
                                 "without a VCD or the supply channel")
        self.scenario, self.condition = scenario, condition
        self.record_every = check_int("Record interval", record_every, minimum=1)
        config = scenario.core
        clk_hz = config.clk_hz
        mean_source = scenario.source == "mean"
        max_bytes = harness_max_bytes(config, self.axes)
        self._emulators = self._compiled = None
        if backend == "cxxrtl":
            from . import compiled_plant
            from .cxxrtl import CxxrtlSimulation, default_cache_dir
            cache_dir = cache_dir or default_cache_dir()
            self.sim = CxxrtlSimulation(None, library=core_library(
                config, mean_source=mean_source, supply_channel=supply_channel,
                cache_dir=cache_dir, axes=self.axes))
            self._host = SPIMasterEmulator(max_bytes=max_bytes)
            self._emulators = CompiledEmulators(self.sim, axes=self.axes, max_bytes=max_bytes,
                                                supply_channel=supply_channel,
                                                cache_dir=cache_dir)
            if plant_step == "compiled":
                self._compiled = (compiled_plant, compiled_plant.plant_library(cache_dir))
        else:
            harness = HapticHarness(config, mean_source=mean_source,
                                    supply_channel=supply_channel)
            self.sim = AmaranthBackend(harness, clk_hz=clk_hz)
            self._host = harness.host
        self.period_cycles = config.loop_period_cycles         # a PWM segment
        self.period_s = self.period_cycles / clk_hz
        self._inputs = layout_fields(HarnessInputs(self._host.max_bytes))
        self._outputs = layout_fields(HarnessOutputs())
        # The probe's fields that the compiled loop records, in the probe's words.
        self._fields = {name: self._emulators.probe_fields[name]
                        for name in (self._compiled[0].FIELDS if self._compiled else ())}

        self.step_rad = config.count_rad
        self._axes = [_LoopAxis(self, each, index) for index, each in enumerate(scenarios)]
        params = self.plant.params
        self.kt = params.torque_constant
        self.supply = params.supply_voltage
        self.device = Device(HarnessTransport(self), config, axes=self.axes)
        self.current_lsb = config.current_lsb
        self.joules_per_lsb = config.energy_lsb
        self._records = np.zeros(0)
        self.host_stalled = False
        self._host_every = round(scenario.host_period_s / self.period_s)
        self._next_host = 0
        self._configured = False
        self._params = self._params_key = None       # the compiled plant's, see _plant_params
        self._sample_offset = None
        self.periods = 0
        self.gateware_s = 0.0
        self._vcd = None
        if vcd is not None:
            path, start_s, length_s = vcd
            start = round(start_s / self.period_s)
            self._vcd = (path, start, start + max(1, round(length_s / self.period_s)))

    @property
    def emulators(self):
        """The compiled emulators at the core's pins
        (:class:`~pocore.sim.compiled_plant.CompiledEmulators`) on CXXRTL, or ``None`` on the
        Amaranth simulator, which runs the harness's own."""
        return self._emulators

    # --- Axis 0, as a loop of one axis shows it -------------------------------------------------

    @property
    def plant(self):
        """Axis 0's :class:`~pocore.plant.contact.ContactPlant`."""
        return self._axes[0].plant

    @property
    def k_wall(self):
        """Axis 0's wall stiffness, in N·m/rad."""
        return self._axes[0].k_wall

    @property
    def home(self):
        """Axis 0's count at the core's position 0."""
        return self._axes[0].home

    @property
    def software(self):
        """Axis 0's software PO/PC."""
        return self._axes[0].software

    @property
    def records(self):
        """Axis 0's traces so far, by :data:`~pocore.plant.contact.RECORDED` name."""
        return self._axes[0].records

    @property
    def outputs(self):
        """Axis 0's harness outputs after the last period, by field name (``None`` before)."""
        return self._axes[0].outputs

    @property
    def adc_override(self):
        """An ADC code that replaces axis 0's sensor's (a fault), or ``None``."""
        return self._axes[0].adc_override

    @adc_override.setter
    def adc_override(self, code):
        self._axes[0].adc_override = code

    def axis_device(self, axis):
        """Return the host's driver for ``axis`` (:meth:`~pocore.host.Device.on_axis`)."""
        return self.device.on_axis(axis)

    @property
    def supply(self):
        """The bridge's supply, in volts: the plant's, and what the core's supply channel
        reads (from the next loop period). Lower it for a sag, raise it for a pump."""
        return self._supply

    @supply.setter
    def supply(self, volts):
        self._supply = volts
        self._axes[0].state["vbus_code"] = self.scenario.core.volts_to_vbus_code(volts)

    # --- The loop period ------------------------------------------------------------------------

    def _pack(self, axis):
        value = 0
        state = axis.state
        for name, (offset, width, _) in self._inputs.items():
            value |= (state.get(name, 0) & ((1 << width) - 1)) << offset
        return value

    def _voltage(self, axis, on, window):
        """Mean winding voltage of ``axis`` over ``window`` cycles, from the switches'
        on-cycles."""
        a_high, a_low, b_high, b_low = on
        supply, current = self.supply, axis.plant.current
        direction = 1 if current > 0 else -1 if current < 0 else \
            (1 if a_high + b_low > a_low + b_high else -1 if a_high + b_low < a_low + b_high
             else 0)
        if direction == 0:
            return self.kt * axis.plant.velocity          # nothing conducts: no current
        # A leg that is off: the current leaving its node comes up the low diode, entering it
        # comes down the high diode.
        a_off = -_DIODE_DROP_V if direction > 0 else supply + _DIODE_DROP_V
        b_off = supply + _DIODE_DROP_V if direction > 0 else -_DIODE_DROP_V
        v_a = a_high * supply + (window - a_high - a_low) * a_off
        v_b = b_high * supply + (window - b_high - b_low) * b_off
        return (v_a - v_b) / window

    def _load_emulators(self):
        """Set each axis's compiled emulators' inputs from its state, as the harness's packed
        inputs take them (each wrapped to its field's width)."""
        for axis, emulators in zip(self._axes, self._emulators.axes):
            inputs = unpack_fields(self._pack(axis), self._inputs)
            for name in ("adc_code", "vbus_code", "enc_target", "enc_delay", "inject"):
                setattr(emulators, name, inputs[name])

    def _run_part(self, cycles):
        """Run ``cycles`` of the gateware; return each axis's switches' on-cycles in them."""
        sim, emulators = self.sim, self._emulators
        if emulators is None:                   # the Amaranth simulator's harness, one axis
            sim.set("inputs", self._pack(self._axes[0]))
            sim.run(cycles)
        else:
            self._load_emulators()
            emulators.run(cycles)
        every = []
        for axis in self._axes:
            axis.outputs = out = unpack_fields(sim.get("outputs"), self._outputs) \
                if emulators is None else emulators.outputs(axis.index)
            on = []
            for k in range(4):
                total = out[f"on_cycles.{k}"]
                on.append((total - axis.on_cycles[k]) & 0xFFFF)
                axis.on_cycles[k] = total
            every.append(on)
        return every

    def _plant_part(self, t, on, cycles):
        for axis, axis_on in zip(self._axes, on):
            axis.plant.step(t, self._voltage(axis, axis_on, cycles),
                            stop_at_zero=not any(axis_on), dt=cycles / self.scenario.clk_hz)

    def _find_sample_offset(self):
        """Run one period a cycle at a time; return the on-cycles, and the cycle of the period
        in which CS fell (the ADC model takes its code in the next), or ``None``. Every axis's
        ADC converts in the same cycle (their chip selects are the same)."""
        on, offset = [[0, 0, 0, 0] for _ in self._axes], None
        first = self._axes[0]
        for cycle in range(1, self.period_cycles + 1):
            cs = first.outputs["adc_cs"] if first.outputs is not None else 1
            part = self._run_part(1)
            on = [[a + b for a, b in zip(total, new)] for total, new in zip(on, part)]
            if offset is None and cs and not first.outputs["adc_cs"]:
                offset = cycle
        return on, offset

    def step(self):
        """Run one loop period: the gateware and the plants, in two parts split where the ADC
        converts, so that it converts the sensor's output at that cycle."""
        sim, window = self.sim, self.period_cycles
        if self._vcd is not None:
            path, start, end = self._vcd
            if self.periods == start:
                sim.start_vcd(path, clk_hz=self.scenario.clk_hz)
            elif self.periods == end:
                sim.stop_vcd()
                self._vcd = None
        t = self.periods * self.period_s
        before = [axis.plant.angle for axis in self._axes]
        split = self._sample_offset
        if split is None:
            # Until the first conversion shows where in the period the ADC converts.
            on, self._sample_offset = self._find_sample_offset()
            self._plant_part(t, on, window)
            for axis in self._axes:
                axis.sense()
        else:
            if split:
                self._plant_part(t, self._run_part(split), split)
            for axis in self._axes:
                axis.sense()
            self._plant_part(t + split / self.scenario.clk_hz, self._run_part(window - split),
                             window - split)
        self.periods += 1

        # The encoder shows the new counts in the next period, from the cycle of the first
        # crossing within this one.
        for axis, angle_before in zip(self._axes, before):
            plant = axis.plant
            count = plant.count(self.step_rad)
            delay = 0
            if count != axis.count and plant.angle != angle_before:
                towards = axis.count + (0.5 if count > axis.count else -0.5)
                fraction = (towards * self.step_rad - angle_before) / \
                    (plant.angle - angle_before)
                delay = min(window - 1, max(0, int(fraction * window)))
            axis.count = count
            axis.state.update(enc_target=count - axis.home, enc_delay=delay)
            if self.periods % self.record_every == 0:
                self._record(axis, t + self.period_s)

    def run_periods(self, periods, *, served=None):
        """Run up to ``periods`` loop periods (at least 1) without the host; stop early after a
        period in which the SPI master's ``served`` counter reads ``served``, if given. Return
        the periods run.

        With the compiled plant they run in one call of compiled code, once the first period
        has found where the ADC converts and unless a VCD window is pending; else one
        :meth:`step`.
        """
        if self._compiled is None or self._sample_offset is None or self._vcd is not None:
            self.step()
            return 1
        module, lib = self._compiled
        window, axes, emulators = self.period_cycles, self._axes, self._emulators
        params = self._plant_params(module)
        states = (module.PlantState * len(axes))()
        self._load_emulators()
        for axis, state in zip(axes, states):
            module.load_state(state, axis.plant)
            state.count, state.periods = axis.count, self.periods
            state.adc_code, state.enc_target, state.enc_delay = (
                axis.state[name] for name in ("adc_code", "enc_target", "enc_delay"))
            state.on_total[:] = axis.on_cycles
        noise = np.concatenate([axis.take_noise(periods) for axis in axes])
        rows_needed = len(axes) * module.RECORD_COLUMNS * (periods // self.record_every + 1)
        if len(self._records) < rows_needed:
            self._records = np.zeros(rows_needed)
        rows = ctypes.c_uint64(0)
        doubles = ctypes.POINTER(ctypes.c_double)
        run = lib.pocore_contact_run(
            params, states, len(axes), ctypes.byref(emulators.prepare()),
            noise.ctypes.data_as(doubles), periods, -1 if served is None else served,
            self._records.ctypes.data_as(doubles), ctypes.byref(rows))
        if run == module.BAD_AXES:
            raise ValueError(f"The compiled plant runs 1 to {MAX_AXES} axes, not "
                             f"{len(axes)}")
        records = self._records[:len(axes) * module.RECORD_COLUMNS * rows.value].reshape(
            -1, len(axes), module.RECORD_COLUMNS)
        for index, (axis, state) in enumerate(zip(axes, states)):
            axis.noise_at -= periods - run            # noise the periods not run did not use
            module.store_state(state, axis.plant)
            axis.count = state.count
            axis.state.update(adc_code=state.adc_code, enc_target=state.enc_target,
                              enc_delay=state.enc_delay)
            axis.on_cycles = list(state.on_total)
            axis.outputs = emulators.outputs(index)
            self._append_records(axis, records[:, index])
        self.periods = states[0].periods
        self.gateware_s += states[0].gateware_s
        emulators.finish(run * window)
        return run

    def _plant_params(self, module):
        """Return the compiled plant's parameters of every axis, built again only when what
        they are built from has changed: a host period runs the compiled plant three times, and
        building them was a tenth of the host's Python (cProfile)."""
        key = [(self.supply, axis.adc_override, axis.home, axis.plant.params, self._sample_offset,
                self.record_every) for axis in self._axes]
        if key != self._params_key:
            params = (module.PlantParams * len(self._axes))()
            for index, axis in enumerate(self._axes):
                params[index] = module.plant_params(
                    axis.plant, supply=self.supply, diode_drop=_DIODE_DROP_V,
                    period_s=self.period_s, clk_hz=self.scenario.clk_hz, step_rad=self.step_rad,
                    window=self.period_cycles, split=self._sample_offset,
                    record_every=self.record_every,
                    adc_override=-1 if axis.adc_override is None else axis.adc_override,
                    home=axis.home, fields=self._fields)
            self._params, self._params_key = params, key
        return self._params

    def _append_records(self, axis, rows):
        """Append the compiled loop's record rows (the probe's raw integers in the PO, PC, iref
        and damping columns), scaled as :meth:`_record` scales them."""
        lsb, columns = self.current_lsb, dict(zip(RECORDED, rows.T))
        if self.condition == "software":
            columns["po"] = np.full(len(rows), axis.software.energy)
            columns["pc"] = np.full(len(rows), axis.software_torque / self.kt)
        else:
            columns["po"] = columns["po"] * self.joules_per_lsb
            columns["pc"] = columns["pc"] * lsb
        columns["iref"] = columns["iref"] * lsb
        columns["damping"] = columns["damping"] * lsb
        for key in RECORDED:
            axis.records[key].extend(columns[key].tolist())

    def _record(self, axis, t):
        lsb, out = self.current_lsb, axis.outputs
        if self.condition == "software":
            po, pc = axis.software.energy, axis.software_torque / self.kt
        else:
            po = out["probe.po"] * self.joules_per_lsb
            pc = out["probe.pc"] * lsb
        record_sample(axis.records, t, axis.plant, po, pc, out["probe.iref"] * lsb,
                      out["probe.damping"] * lsb)

    @property
    def cycle(self):
        """Clock cycles run so far."""
        return self.periods * self.period_cycles

    def inject(self, name, active=True, *, axis=0):
        """Set or clear one of the harness's pin faults, :data:`pocore.sim.harness.INJECT_BITS`,
        on ``axis``.

        Raises
        ------
        ValueError
            For an unknown fault.
        """
        bit = 1 << INJECT_BITS[check_choice("Fault", name, tuple(INJECT_BITS))]
        state = self._axes[axis].state
        state["inject"] = (state["inject"] | bit) if active else (state["inject"] & ~bit)

    def switches_off_since(self, *, axis=0):
        """Return the cycle since which every bridge switch of ``axis`` has been off, or
        ``None`` if one was on at the end of the last period. Exact to the cycle for up to
        2**16 - 1 cycles."""
        outputs = self._axes[axis].outputs
        if outputs is None:
            return None
        off = outputs["off_cycles"]
        return None if off == 0 else self.cycle - off

    # --- The host -------------------------------------------------------------------------------

    def exchange_frame(self, data):
        """Send one host frame through the SPI master, running the loop until it is done;
        return the bytes received.

        Raises
        ------
        ValueError
            If the frame is longer than the harness's SPI master takes.
        """
        host, first, emulators = self._host, self._axes[0], self._emulators
        tx = host.pack_frame(data)
        request = (first.state["spi_request"] + 1) & 0xFF
        first.state.update(spi_bits=8 * len(data), spi_request=request)
        if emulators is None:
            self.sim.set("spi_tx", tx)
        else:
            emulators.send(tx, 8 * len(data), request)
        while first.outputs is None or first.outputs["spi_served"] != request:
            self.run_periods(_FRAME_PERIODS, served=request)
        rx = self.sim.get("spi_rx") if emulators is None else emulators.received()
        return host.received(rx, len(data))

    def configure(self):
        """Write each axis's condition's ``control``, the PC cap, the current limit, the
        observer's dead band and the damper (:meth:`run` does it first, once).

        Raises
        ------
        ValueError
            If a scenario's cap, limit or damper does not fit its register.
        """
        for index, axis in enumerate(self._axes):
            scenario, device = axis.scenario, self.axis_device(index)
            control = CONTROL.const({
                "source": SOURCES[scenario.source],
                "pc_enable": self.condition in ("gateware", "gateware+damping")}).as_bits()
            if self.condition in ("damping", "gateware+damping"):
                device.set_damping(scenario.b_inj, damping_mode(scenario.damping_mode),
                                   threshold_a=scenario.damping_threshold_a,
                                   release_ms=scenario.damping_release_ms)
            device.write("control", control)
            core = scenario.core
            device.write("pc_cap", core.amperes_to_register(scenario.pc_cap_a, "pc_cap_a"))
            device.write("current_limit", core.amperes_to_register(scenario.current_limit_a,
                                                                   "current_limit_a"))
            device.write("deadband", scenario.po_deadband_lsb)
            device.write("f2", 0)
        self._configured = True

    def host_period(self):
        """One period of the host, axis by axis: telemetry, the wall, the software PO/PC,
        ``f2``."""
        for index, axis in enumerate(self._axes):
            device = self.axis_device(index)
            telemetry = device.telemetry()
            count = telemetry.position + axis.home
            last = axis.host_count if axis.host_count is not None else count
            axis.host_count = count
            velocity = (count - last) * self.step_rad / axis.scenario.host_period_s
            torque = wall_torque(axis.scenario, axis.k_wall, count * self.step_rad, velocity)
            if self.condition == "software":
                axis.software_torque = axis.software.update(count, torque)
                torque += axis.software_torque
            f2 = round(torque / self.kt / self.current_lsb)
            device.write("f2", saturate(f2, 16))

    # --- A whole run ----------------------------------------------------------------------------

    def advance(self, periods):
        """Run ``periods`` loop periods (a few more if a host frame is under way at the end),
        with the host's periods in between unless :attr:`host_stalled`."""
        end = self.periods + periods
        while self.periods < end:
            if self.periods >= self._next_host:
                self._next_host += self._host_every
                if not self.host_stalled:
                    self.host_period()
                    continue
            self.run_periods(max(1, min(end, self._next_host) - self.periods))

    def run_to_host_period(self):
        """Run to the next host period, and run it."""
        while self.periods < self._next_host:
            self.run_periods(self._next_host - self.periods)
        self._next_host += self._host_every
        self.host_period()

    def run(self, *, progress=None, duration_s=None):
        """Run the scenario to its end, or until ``duration_s`` seconds from its start; return
        the traces from the start, as :func:`pocore.sim.fastloop.run_contact` does, with
        ``k_wall`` and ``faults`` (the ``faults`` register at the end); for several axes, a list
        of each axis's.

        The first run writes the configuration (:meth:`configure`) unless it has been written;
        a later one carries on from where the last stopped, so that runs to 10 ms and then to
        20 ms give the traces of one run to 20 ms.

        ``progress(fraction)`` is called about every 1 % of the run.

        Raises
        ------
        TypeError, ValueError
            If ``duration_s`` is not a finite number of seconds above 0.
        """
        scenario = self.scenario
        duration_s = scenario.duration_s if duration_s is None else \
            check_real("Duration", duration_s, positive=True)
        total = round(duration_s / self.period_s)
        report_every = max(1, total // 100)
        if not self._configured:
            self.configure()
        while self.periods < total:
            self.advance(min(report_every, total - self.periods))
            if progress is not None:
                progress(min(1.0, self.periods / total))
        if self._vcd is not None and self._vcd[1] < self.periods:
            self.sim.stop_vcd()                    # the run ended inside the window
            self._vcd = None
        traces = []
        for axis in self._axes:
            out = {key: np.array(value) for key, value in axis.records.items()}
            out["k_wall"] = axis.k_wall
            out["faults"] = axis.outputs["probe.faults"]
            traces.append(out)
        return traces[0] if self.axes == 1 else traces


def harness_max_bytes(config, axes):
    """Return the longest frame, in bytes, that the loop's host sends to a core of ``config``
    with ``axes`` axes: :data:`HARNESS_MAX_BYTES`, or a telemetry burst of one axis with its
    header and CRC if that is longer."""
    from ..top import register_map, telemetry_span
    _, length = telemetry_span(register_map(config))
    return max(HARNESS_MAX_BYTES, length + 5)


def run_closed_loop(scenario, condition, *, backend="cxxrtl", progress=None, cache_dir=None,
                    record_every=20, vcd=None):
    """Run one condition through :class:`HapticLoop`; return ``(traces, metrics)``, the metrics
    of :func:`pocore.plant.contact.contact_metrics`."""
    loop = HapticLoop(scenario, condition, backend=backend, cache_dir=cache_dir,
                      record_every=record_every, vcd=vcd)
    traces = loop.run(progress=progress)
    return traces, contact_metrics(scenario, traces)
