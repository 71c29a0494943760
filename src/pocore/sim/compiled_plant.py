"""The closed loop's emulators and plant in compiled code: many loop periods per call from Python.

:class:`~pocore.sim.closedloop.HapticLoop` runs each loop period in Python by default only on
the Amaranth simulator. On CXXRTL it hands whole stretches of periods, up to the next host
period or the end of a host frame, to ``contact_plant.cc``: that code runs the gateware's
cycles through the design's own library and steps the device, the hand, the winding, the
Hall sensor and ADC, and the encoder's timing between them, as
:meth:`HapticLoop.step <pocore.sim.closedloop.HapticLoop.step>` does. Python is called back
for the host, once per host period (1 ms), and for each host frame.

On CXXRTL the gateware is the loop's core alone (:func:`~pocore.sim.harness.loop_core`), and
the parts at its pins are :class:`CompiledEmulators`: the emulators of a
:class:`~pocore.sim.harness.HapticHarness` (:mod:`pocore.sim.emulators`, and its pin faults)
written again in C++, cycle for cycle. In gateware, CXXRTL evaluates and commits them in every
cycle, busy or not, and they were a fifth of the harness's instructions a cycle; in C++ they
cost a few branches. The Amaranth simulator runs the gateware emulators, and a test compares
the two backends' outputs in every loop period.

The C++ repeats the Python reference operation for operation (``-ffp-contract=off``), and the
sensor's noise is drawn in Python from the same generator, so the two give the same doubles,
bit for bit: the tests compare them step by step and over a whole contact run. The Python plant
(:class:`~pocore.plant.contact.ContactPlant`) stays the reference model; the C++ holds no state
of its own between calls (:class:`PlantState` carries it there and back).

The library is compiled with the system C++ compiler (``$CXX``, else ``c++``) on first use,
in under a second, and cached beside the CXXRTL libraries.
"""

import ctypes
import hashlib
import os

import numpy as np

from .._toolchain import find_compiler
from .._validate import check_int
from ..config import ADC_BITS
from ..regs import MAX_AXES
from .emulators import ENCODER_SPACING, SPI_GAP, SPI_HALF_PERIOD
from .harness import INJECT_BITS

__all__ = ["PlantParams", "PlantState", "FIELDS", "RECORD_COLUMNS", "compile_plant",
           "plant_library", "declarations", "plant_params", "load_state", "store_state",
           "Ports", "HostPorts", "AxisEmulators", "HostEmulator", "Gateware",
           "CompiledEmulators", "HOST_MAX_BYTES", "unpack_fields"]

_SOURCE = os.path.join(os.path.dirname(__file__), "contact_plant.cc")
_FLAGS = ["-O2", "-ffp-contract=off", "-std=c++14", "-shared", "-fPIC"]

#: The fields of the core's probe that the compiled loop records, in the order of the ``F_*``
#: numbers of ``contact_plant.cc`` (``probe.po`` is ``F_probe_po``).
FIELDS = ("probe.po", "probe.pc", "probe.iref", "probe.damping")

#: The columns of a record row, :data:`pocore.plant.contact.RECORDED`'s order; the PO, PC,
#: iref and damping columns hold the probe's raw integers.
RECORD_COLUMNS = 9


class PlantParams(ctypes.Structure):
    """What a call of the compiled loop takes as fixed: the device, the hand, the sensor and
    the harness's field layout. SI units, as :class:`~pocore.plant.contact.ContactScenario`
    and :class:`~pocore.plant.motor.MotorParams` give them.

    ``adc_override`` is -1 for none; ``fields`` holds ``(offset, width, signed)`` of each of
    :data:`FIELDS` in the probe's words; ``split`` is the cycle of the period in which the ADC
    converts.
    """
    _fields_ = [(name, ctypes.c_double) for name in (
        "period_s", "clk_hz", "step_rad", "supply", "diode_drop", "kt", "resistance",
        "inductance", "viscous_damping", "coulomb_friction", "inertia", "sensitivity", "vcc",
        "bandwidth_hz", "adc_vref", "wall_angle", "press_depth", "approach_s", "press_s",
        "hold_s", "withdraw_s", "hand_inertia", "grasp_stiffness", "grasp_damping",
        "muscle_stiffness", "muscle_damping", "launch_velocity")] + \
        [(name, ctypes.c_int64) for name in (
            "window", "split", "record_every", "adc_bits", "adc_override", "home")] + \
        [("fields", ctypes.c_int64 * (3 * len(FIELDS)))]


class PlantState(ctypes.Structure):
    """What a call of the compiled loop carries on: the plant's state, the encoder's count,
    the periods run, the bridge monitor's last on-cycle totals and the emulators' inputs that
    the plant drives; and ``gateware_s``, the wall-clock seconds that the call spent running
    the gateware's cycles (axis 0's state counts them), where the benchmarks see how the
    closed loop's time divides."""
    _fields_ = [(name, ctypes.c_double) for name in (
        "angle", "velocity", "current", "hand_angle", "hand_velocity", "true_energy",
        "hall_filtered", "gateware_s")] + \
        [(name, ctypes.c_int64) for name in (
            "count", "periods", "adc_code", "enc_target", "enc_delay")] + \
        [("on_total", ctypes.c_int64 * 4)]


_SCENARIO = ("wall_angle", "press_depth", "approach_s", "press_s", "hold_s", "withdraw_s",
             "hand_inertia", "grasp_stiffness", "grasp_damping", "muscle_stiffness",
             "muscle_damping", "launch_velocity")
_CARRIED = ("angle", "velocity", "current", "hand_angle", "hand_velocity", "true_energy")


def plant_params(plant, *, supply, diode_drop, **loop):
    """Return the :class:`PlantParams` of ``plant`` (a
    :class:`~pocore.plant.contact.ContactPlant`, with its winding as it is now), the bridge's
    ``supply`` and ``diode_drop`` (volts), and ``loop``: ``period_s``, ``clk_hz``, ``step_rad``,
    ``window``, ``split``, ``record_every``, ``adc_override``, ``home`` and ``fields`` (the
    ``(offset, width, signed)`` of each of :data:`FIELDS`). Fields that ``loop`` leaves out are
    0."""
    scenario, motor, hall = plant.scenario, plant.params, plant.hall
    fields = loop.pop("fields", {})
    params = PlantParams(
        supply=supply, diode_drop=diode_drop, kt=motor.torque_constant,
        resistance=motor.resistance, inductance=motor.inductance,
        viscous_damping=motor.viscous_damping, coulomb_friction=motor.coulomb_friction,
        inertia=motor.inertia, sensitivity=hall.sensitivity, vcc=hall.vcc,
        bandwidth_hz=hall.bandwidth_hz, adc_vref=scenario.core.adc_vref_v,
        adc_bits=ADC_BITS, **{name: getattr(scenario, name) for name in _SCENARIO}, **loop)
    for k, name in enumerate(FIELDS if fields else ()):
        params.fields[3 * k:3 * k + 3] = [int(value) for value in fields[name]]
    return params


def load_state(state, plant):
    """Copy ``plant``'s state (a :class:`~pocore.plant.contact.ContactPlant`) into ``state``, a
    :class:`PlantState`."""
    for name in _CARRIED:
        setattr(state, name, getattr(plant, name))
    state.hall_filtered = plant.hall.filtered


def store_state(state, plant):
    """Copy the plant's part of ``state`` back into ``plant``."""
    for name in _CARRIED:
        setattr(plant, name, getattr(state, name))
    plant.hall.filtered = state.hall_filtered


_WORDS = ctypes.POINTER(ctypes.c_uint32)
_INPUTS = ctypes.POINTER(ctypes.c_uint16)

#: Each axis's pins of the loop's core that the emulators drive, then those they read.
_AXIS_INPUTS = ("adc_sdo", "adc_sdo1", "enc_a", "enc_a_n", "enc_b", "enc_b_n")
_AXIS_OUTPUTS = ("gate_ah", "gate_al", "gate_bh", "gate_bl", "probe")
#: The registers behind each axis's ADC CS and SCLK, by their names in the CXXRTL design (after
#: ``axisN_`` in a core of several axes): the emulators read them before the edge that
#: evaluates the output ports.
_ADC_REGISTERS = {"adc_cs_register": "channel adc cs", "adc_sclk_register": "channel adc sclk"}
_HOST_INPUTS, _HOST_OUTPUTS = ("host_cs_n", "host_sclk", "host_mosi"), ("host_miso",)

#: The longest host frame that :class:`HostEmulator` holds, in bytes.
HOST_MAX_BYTES = 256


class Ports(ctypes.Structure):
    """One axis's pins of the loop's core, as :meth:`CxxrtlSimulation.words
    <pocore.sim.cxxrtl.CxxrtlSimulation.words>` gives their words: the inputs that the
    emulators drive, the outputs that they read (``probe`` is the core's probe, read by the
    compiled loop), and the registers behind the ADC's CS and SCLK. ``adc_sdo1`` is null in a
    core without the supply channel."""
    _fields_ = [(name, _WORDS) for name in _AXIS_INPUTS + _AXIS_OUTPUTS + tuple(_ADC_REGISTERS)]


class HostPorts(ctypes.Structure):
    """The core's host SPI pins, as :class:`Ports` holds an axis's."""
    _fields_ = [(name, _WORDS) for name in _HOST_INPUTS + _HOST_OUTPUTS]


class AxisEmulators(ctypes.Structure):
    """One axis's emulators, as :class:`~pocore.sim.harness.HapticHarness` has them in
    gateware: first their inputs, those of :class:`~pocore.sim.harness.HarnessInputs`
    (``inject`` by :data:`~pocore.sim.harness.INJECT_BITS`), then the registers of the ADC's
    (and the supply ADC's) :class:`~pocore.sim.emulators.ADCEmulator`, of the
    :class:`~pocore.sim.emulators.EncoderEmulator` and its fault storm, and of the
    :class:`~pocore.sim.emulators.BridgeMonitor` (its outputs)."""
    _fields_ = [(name, ctypes.c_int64) for name in (
        "adc_code", "vbus_code", "enc_target", "enc_delay", "inject",
        "adc_previous_cs", "adc_previous_sclk", "adc_shift", "supply_shift",
        "enc_position", "enc_previous_target", "enc_wait", "storm_timer", "storm",
        "off_cycles", "shoot_through")] + [("on_cycles", ctypes.c_int64 * 4)]


class HostEmulator(ctypes.Structure):
    """The host's :class:`~pocore.sim.emulators.SPIMasterEmulator`: its inputs ``bits`` and
    ``request``, its state (``phase`` is Idle, Lead, Low, High, Trail, Gap from 0), the frame's
    width in bits (its ``8 * max_bytes``), and ``tx`` and ``rx`` as 32-bit words, least
    significant first."""
    _fields_ = [(name, ctypes.c_int64) for name in (
        "bits", "request", "served", "phase", "index", "bits_left", "timer", "cs_n", "sclk",
        "mosi", "width")] + \
        [(name, ctypes.c_uint32 * (HOST_MAX_BYTES // 4)) for name in ("tx", "rx")]


class Gateware(ctypes.Structure):
    """What the compiled code needs to run the core and its emulators: the core's edge function
    and its context (:meth:`CxxrtlSimulation.edge
    <pocore.sim.cxxrtl.CxxrtlSimulation.edge>`), its clock, the pins and emulators of each
    axis and the host's, and a VCD to sample, if any (:meth:`CxxrtlSimulation.vcd_sampler
    <pocore.sim.cxxrtl.CxxrtlSimulation.vcd_sampler>`)."""
    _fields_ = [("edge", ctypes.c_void_p), ("context", ctypes.c_void_p), ("clk", _WORDS),
                ("ports", ctypes.POINTER(Ports)), ("emulators", ctypes.POINTER(AxisEmulators)),
                ("host_ports", ctypes.POINTER(HostPorts)),
                ("host", ctypes.POINTER(HostEmulator)), ("sample", ctypes.c_void_p),
                ("vcd", ctypes.c_void_p), ("time", ctypes.c_uint64), ("half", ctypes.c_uint64)]


_C_TYPES = {ctypes.c_double: "double", ctypes.c_int64: "int64_t", ctypes.c_uint64: "uint64_t",
            ctypes.c_uint32: "uint32_t"}


# The C++ names of the structures that are not their own.
_NAMES = {PlantParams: "Params", PlantState: "State"}


def _declaration(structure, name=None):
    lines = [f"struct {name or structure.__name__} {{"]
    for field, kind in structure._fields_:
        if kind is ctypes.c_void_p:
            lines.append(f"    void *{field};")
        elif kind in _C_TYPES:
            lines.append(f"    {_C_TYPES[kind]} {field};")
        elif hasattr(kind, "_length_"):                 # an array
            lines.append(f"    {_C_TYPES[kind._type_]} {field}[{kind._length_}];")
        else:                                           # a pointer
            target = kind._type_
            name = _C_TYPES.get(target, getattr(target, "__name__", None))
            lines.append(f"    {name} *{field};")
    return "\n".join(lines + ["};"])


#: What ``pocore_contact_run`` returns, instead of the periods run, for an axis count outside
#: 1 to ``MAX_AXES``: it runs nothing then (no count of periods is this large).
BAD_AXES = (1 << 64) - 1


def declarations():
    """Return the C++ declarations that ``contact_plant.cc`` is compiled with: ``Params`` and
    ``State`` from :class:`PlantParams` and :class:`PlantState`, the structures of the
    emulators (:class:`Ports` to :class:`Gateware`), the field numbers, ``MAX_AXES``
    (:data:`pocore.regs.MAX_AXES`), the most axes a call runs, :data:`BAD_AXES`, the
    emulators' timing (:mod:`pocore.sim.emulators`) and the bits of
    :data:`~pocore.sim.harness.INJECT_BITS` (``INJECT_ENCODER_STORM`` and so on)."""
    numbers = ", ".join(f"F_{name.replace('.', '_')} = {k}" for k, name in enumerate(FIELDS))
    injected = ", ".join(f"INJECT_{name.upper()} = {bit}" for name, bit in INJECT_BITS.items())
    structures = (PlantParams, PlantState, Ports, HostPorts, AxisEmulators, HostEmulator,
                  Gateware)
    return "\n".join(["#include <cstdint>",
                      *(_declaration(structure, _NAMES.get(structure))
                        for structure in structures),
                      f"enum {{ {numbers} }};", f"enum {{ MAX_AXES = {MAX_AXES} }};",
                      f"constexpr uint64_t BAD_AXES = {BAD_AXES}u;",
                      f"enum {{ ENCODER_SPACING = {ENCODER_SPACING}, "
                      f"SPI_HALF_PERIOD = {SPI_HALF_PERIOD}, SPI_GAP = {SPI_GAP} }};",
                      f"enum {{ {injected} }};", ""])


def compile_plant(cache_dir, log=None):
    """Compile ``contact_plant.cc`` (or find it in ``cache_dir``); return the library's path.

    Raises
    ------
    pocore.sim.cxxrtl.CxxrtlError
        If the compiler is missing or the compile fails.
    """
    from .cxxrtl import _run, cached_file
    log = log or (lambda message: None)
    with open(_SOURCE) as f:
        text = declarations() + f.read()
    compiler = find_compiler()
    key = hashlib.sha256("\0".join([text, " ".join(compiler + _FLAGS)]).encode())
    library = os.path.join(cache_dir, f"contact_plant-{key.hexdigest()[:20]}.so")

    def make(work):
        log("contact plant: compiling its C++ (first run only, under a second)")
        with open(os.path.join(work, "contact_plant.cc"), "w") as f:
            f.write(text)
        _run(compiler + _FLAGS + ["-o", "plant.so", "contact_plant.cc"], work,
             "Compiling the contact plant")
        return os.path.join(work, "plant.so")

    cached_file(library, make, label="contact plant", log=log)
    return library


_LIBRARIES = {}


def plant_library(cache_dir):
    """Return the compiled plant loaded with :mod:`ctypes` (compiling it if need be), its
    functions' types declared."""
    path = compile_plant(cache_dir)
    lib = _LIBRARIES.get(path)
    if lib is None:
        lib = _LIBRARIES[path] = ctypes.CDLL(path)
        params, state = ctypes.POINTER(PlantParams), ctypes.POINTER(PlantState)
        lib.pocore_plant_step.argtypes = [params, state, ctypes.c_double, ctypes.c_double,
                                          ctypes.c_int, ctypes.c_double]
        lib.pocore_plant_step.restype = None
        gateware = ctypes.POINTER(Gateware)
        lib.pocore_contact_run.argtypes = [
            params, state, ctypes.c_int64, gateware, ctypes.POINTER(ctypes.c_double),
            ctypes.c_uint64, ctypes.c_int64, ctypes.POINTER(ctypes.c_double),
            ctypes.POINTER(ctypes.c_uint64)]
        lib.pocore_contact_run.restype = ctypes.c_uint64
        lib.pocore_gateware_run.argtypes = [gateware, ctypes.c_int64, ctypes.c_uint64]
        lib.pocore_gateware_run.restype = ctypes.c_uint64
        lib.pocore_record_inputs.argtypes = [gateware, _INPUTS, ctypes.c_uint64]
        lib.pocore_record_inputs.restype = ctypes.c_uint64
        lib.pocore_replay_inputs.argtypes = [gateware, _INPUTS, ctypes.c_uint64]
        lib.pocore_replay_inputs.restype = None
    return lib


def unpack_fields(value, fields):
    """Return ``{name: value}`` of the fields of a packed ``value``, ``fields`` as
    :func:`pocore.sim.closedloop.layout_fields` gives them, signed ones as two's complement."""
    out = {}
    for name, (offset, width, is_signed) in fields.items():
        raw = (value >> offset) & ((1 << width) - 1)
        out[name] = raw - (1 << width) if is_signed and raw >> (width - 1) else raw
    return out


class CompiledEmulators:
    """The emulators of a :class:`~pocore.sim.harness.HapticHarness`, compiled, at the pins of a
    CXXRTL simulation of its core (:func:`~pocore.sim.harness.loop_core`).

    Set each axis's inputs in :attr:`axes` (an :class:`AxisEmulators` each) and the host's
    frame with :meth:`send`, run cycles with :meth:`run` (or hand :attr:`gateware` to
    ``pocore_contact_run`` between :meth:`prepare` and :meth:`finish`), and read what a
    :class:`~pocore.sim.harness.HapticHarness` would show with :meth:`outputs`.

    Parameters
    ----------
    sim : CxxrtlSimulation
        The core, of ``axes`` axes.
    axes : int
    max_bytes : int
        The SPI master's longest frame, in bytes (its ``tx`` is ``8 * max_bytes`` bits).
    supply_channel : bool
        Whether the core reads its supply (``adc_sdo1``), which ``vbus_code`` then feeds.
    cache_dir : str
        Where the compiled library is kept.

    Raises
    ------
    ValueError
        If ``max_bytes`` is more than :data:`HOST_MAX_BYTES`.
    """
    def __init__(self, sim, *, axes, max_bytes, supply_channel, cache_dir):
        from ..top import Probe
        from .closedloop import layout_fields
        if max_bytes > HOST_MAX_BYTES:
            raise ValueError(f"The compiled SPI master takes frames of up to {HOST_MAX_BYTES} "
                             f"bytes, not {max_bytes}")
        self._sim, self._lib = sim, plant_library(cache_dir)
        self._count = axes
        self._recording = None
        self.axes = (AxisEmulators * axes)()
        for emulators in self.axes:                 # the ADC emulator's registers' reset
            emulators.adc_previous_cs = emulators.adc_previous_sclk = 1
        self.host = HostEmulator(cs_n=1, width=8 * max_bytes)
        self._ports = (Ports * axes)()
        # Each axis's probe and CS register, by name, for outputs().
        self._names = []
        for axis, ports in enumerate(self._ports):
            suffix, prefix = ("", "") if axes == 1 else (f"__{axis}", f"axis{axis}_")
            for name in _AXIS_INPUTS + _AXIS_OUTPUTS:
                if name != "adc_sdo1" or supply_channel:
                    setattr(ports, name, sim.words(name + suffix, driven=name in _AXIS_INPUTS))
            for field, name in _ADC_REGISTERS.items():
                setattr(ports, field, sim.words(prefix + name))
            self._names.append(("probe" + suffix, prefix + _ADC_REGISTERS["adc_cs_register"]))
        self._host_ports = HostPorts(**{name: sim.words(name, driven=name in _HOST_INPUTS)
                                        for name in _HOST_INPUTS + _HOST_OUTPUTS})
        context, edge = sim.edge()
        self.gateware = Gateware(edge=edge, context=context, clk=sim.native()[1],
                                 ports=self._ports, emulators=self.axes,
                                 host_ports=ctypes.pointer(self._host_ports),
                                 host=ctypes.pointer(self.host))
        #: The probe's fields, by their names in :meth:`outputs`, as
        #: :func:`~pocore.sim.closedloop.layout_fields` gives them.
        self.probe_fields = layout_fields(Probe(), "probe.")

    def send(self, value, bits, request):
        """Start a host frame: ``tx`` (as the SPI master's ``tx`` takes it), ``bits`` and a
        new ``request``."""
        # The words in one copy, not one ctypes store each: two frames a host period.
        words = np.frombuffer(value.to_bytes(ctypes.sizeof(self.host.tx), "little"),
                              dtype="<u4").astype(np.uint32)
        ctypes.memmove(self.host.tx, words.ctypes.data, words.nbytes)
        self.host.bits, self.host.request = bits, request

    def received(self):
        """Return the SPI master's ``rx``, as an int."""
        words = np.frombuffer(bytes(self.host.rx), dtype=np.uint32).astype("<u4")
        return int.from_bytes(words.tobytes(), "little")

    def prepare(self):
        """Return :attr:`gateware` for a run from the present cycle, with the VCD to sample."""
        vcd, sample, time, half = self._sim.vcd_sampler()
        gateware = self.gateware
        gateware.vcd, gateware.sample, gateware.time, gateware.half = vcd, sample, time, half
        return gateware

    def finish(self, cycles):
        """Count ``cycles`` run through :attr:`gateware`, and write the VCD's samples out."""
        self._sim.count_cycles(cycles)
        if self.gateware.vcd:
            self._sim.drain_vcd()

    def run(self, cycles):
        """Run ``cycles`` cycles of the core and its emulators."""
        self._lib.pocore_gateware_run(ctypes.byref(self.prepare()), self._count, cycles)
        self.finish(cycles)

    def record_inputs(self, cycles):
        """Record the core's inputs in each of the next ``cycles`` cycles that the emulators run
        (through :meth:`run` or ``pocore_contact_run``), for :meth:`replay_inputs`. One core in a
        process records at a time: a recording started on another ends this one.

        Raises
        ------
        ValueError
            If the core has more than one axis, or ``cycles`` is less than 1.
        """
        self._check_one_axis("recorded")
        check_int("Cycles", cycles, minimum=1)
        self._recording = np.zeros(cycles, dtype=np.uint16)
        self._lib.pocore_record_inputs(ctypes.byref(self.gateware),
                                       self._recording.ctypes.data_as(_INPUTS), cycles)

    def recorded_inputs(self):
        """End the recording that :meth:`record_inputs` started; return its inputs, a
        ``numpy.uint16`` a cycle: from bit 0, the host's CS, SCLK and MOSI, the ADC's two data
        lines, and the encoder's A, A inverted, B and B inverted. A recording that another core's
        ended is empty."""
        recording, self._recording = self._recording, None
        if recording is None:
            return np.zeros(0, dtype=np.uint16)
        count = self._lib.pocore_record_inputs(ctypes.byref(self.gateware), None, 0)
        return recording[:count]

    def replay_inputs(self, inputs):
        """Drive the core with ``inputs``, as :meth:`recorded_inputs` gives them, one a cycle,
        and nothing else: the emulators neither drive nor follow it. From the same reset, the
        core goes through the states of the run recorded; ``pocore bench sim`` times it so.

        Raises
        ------
        ValueError
            If the core has more than one axis.
        """
        self._check_one_axis("replayed")
        inputs = np.ascontiguousarray(inputs, dtype=np.uint16)
        self._lib.pocore_replay_inputs(ctypes.byref(self.prepare()),
                                       inputs.ctypes.data_as(_INPUTS), len(inputs))
        self.finish(len(inputs))

    def _check_one_axis(self, what):
        if self._count != 1:
            raise ValueError(f"Inputs are {what} for a core of one axis, not {self._count}")

    def outputs(self, axis):
        """Return axis ``axis``'s :class:`~pocore.sim.harness.HarnessOutputs`, by field name, as
        a :class:`~pocore.sim.harness.HapticHarness` would show them now."""
        emulators, (probe, cs) = self.axes[axis], self._names[axis]
        out = {f"on_cycles.{k}": emulators.on_cycles[k] for k in range(4)}
        out.update(off_cycles=emulators.off_cycles, shoot_through=emulators.shoot_through,
                   adc_cs=self._sim.get(cs), spi_served=self.host.served)
        out.update(unpack_fields(self._sim.get(probe), self.probe_fields))
        return out
