"""The closed loop's plant in compiled code: many loop periods per call from Python.

:class:`~pocore.sim.closedloop.HapticLoop` runs each loop period in Python by default only on
the Amaranth simulator. On CXXRTL it hands whole stretches of periods, up to the next host
period or the end of a host frame, to ``contact_plant.cc``: that code runs the gateware's
cycles through the design's own library and steps the device, the hand, the winding, the
Hall sensor and ADC, and the encoder's timing between them, as
:meth:`HapticLoop.step <pocore.sim.closedloop.HapticLoop.step>` does. Python is called back
for the host, once per host period (1 ms), and for each host frame.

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

from .._toolchain import find_compiler
from ..config import ADC_BITS
from ..regs import MAX_AXES

__all__ = ["PlantParams", "PlantState", "FIELDS", "RECORD_COLUMNS", "compile_plant",
           "plant_library", "declarations", "plant_params", "load_state", "store_state"]

_SOURCE = os.path.join(os.path.dirname(__file__), "contact_plant.cc")
_FLAGS = ["-O2", "-ffp-contract=off", "-std=c++14", "-shared", "-fPIC"]

#: The harness's packed fields that the compiled loop reads or writes, in the order of the
#: ``F_*`` numbers of ``contact_plant.cc`` (``on_cycles.0`` is ``F_on_cycles_0``).
FIELDS = ("adc_code", "enc_target", "enc_delay", "on_cycles.0", "on_cycles.1", "on_cycles.2",
          "on_cycles.3", "spi_served", "probe.po", "probe.pc", "probe.iref", "probe.damping")

#: The columns of a record row, :data:`pocore.plant.contact.RECORDED`'s order; the PO, PC,
#: iref and damping columns hold the probe's raw integers.
RECORD_COLUMNS = 9


class PlantParams(ctypes.Structure):
    """What a call of the compiled loop takes as fixed: the device, the hand, the sensor and
    the harness's field layout. SI units, as :class:`~pocore.plant.contact.ContactScenario`
    and :class:`~pocore.plant.motor.MotorParams` give them.

    ``adc_override`` is -1 for none; ``fields`` holds ``(offset, width, signed)`` of each of
    :data:`FIELDS`; ``split`` is the cycle of the period in which the ADC converts.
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
    the periods run, the bridge monitor's last on-cycle totals and the harness inputs that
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


def _declaration(structure, name):
    lines = [f"struct {name} {{"]
    for field, kind in structure._fields_:
        if kind is ctypes.c_double:
            lines.append(f"    double {field};")
        elif kind is ctypes.c_int64:
            lines.append(f"    int64_t {field};")
        else:                                       # an array of int64
            lines.append(f"    int64_t {field}[{kind._length_}];")
    return "\n".join(lines + ["};"])


#: What ``pocore_contact_run`` returns, instead of the periods run, for an axis count outside
#: 1 to ``MAX_AXES``: it runs nothing then (no count of periods is this large).
BAD_AXES = (1 << 64) - 1


def declarations():
    """Return the C++ declarations that ``contact_plant.cc`` is compiled with: ``Params`` and
    ``State`` from :class:`PlantParams` and :class:`PlantState`, the field numbers,
    ``MAX_AXES`` (:data:`pocore.regs.MAX_AXES`), the most axes a call runs, and
    :data:`BAD_AXES`."""
    numbers = ", ".join(f"F_{name.replace('.', '_')} = {k}" for k, name in enumerate(FIELDS))
    return "\n".join(["#include <cstdint>", _declaration(PlantParams, "Params"),
                      _declaration(PlantState, "State"), f"enum {{ {numbers} }};",
                      f"enum {{ MAX_AXES = {MAX_AXES} }};",
                      f"constexpr uint64_t BAD_AXES = {BAD_AXES}u;", ""])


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
        words = ctypes.POINTER(ctypes.c_uint32)
        lib.pocore_plant_step.argtypes = [params, state, ctypes.c_double, ctypes.c_double,
                                          ctypes.c_int, ctypes.c_double]
        lib.pocore_plant_step.restype = None
        word_lists = ctypes.POINTER(words)
        lib.pocore_contact_run.argtypes = [
            params, state, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, words, word_lists,
            word_lists, ctypes.POINTER(ctypes.c_double), ctypes.c_uint64, ctypes.c_int64,
            ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_uint64)]
        lib.pocore_contact_run.restype = ctypes.c_uint64
    return lib
