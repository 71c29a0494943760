# amaranth: UnusedElaboratable=no
# (On CXXRTL a loop loads its harness's library, and keeps an SPIMasterEmulator only for its
# frame helpers.)
"""The whole haptic loop, cycle-accurate: :class:`~pocore.top.Top` against the contact plant.

The gateware is a :class:`~pocore.sim.harness.HapticHarness` (``Top`` with emulators of its ADC,
encoder, host SPI master and bridge), run through CXXRTL (:mod:`pocore.sim.cxxrtl`) or the
Amaranth simulator. Python exchanges a packed word each way twice per loop period ``W`` (120
cycles, 5 µs at 24 MHz):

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
import os

import numpy as np

from .._validate import check_choice, check_int
from ..damping import DampingMode
from ..host import Device, SoftwarePassivityController
from ..plant.contact import (
    CONDITIONS,
    DAMPING_MODES,
    RECORDED,
    ContactPlant,
    contact_metrics,
    record_sample,
    wall_torque,
)
from ..po_pc import SOURCES
from .emulators import SPIMasterEmulator
from .harness import (
    HARNESS_MAX_BYTES,
    INJECT_BITS,
    HapticHarness,
    HarnessInputs,
    HarnessOutputs,
)

__all__ = ["AmaranthBackend", "HarnessTransport", "HapticLoop", "run_closed_loop", "CONDITIONS",
           "BACKENDS", "PLANT_STEPS", "layout_fields", "harness_library"]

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


# The libraries of the harnesses converted in this process, by harness_library's arguments.
_HARNESS_LIBRARIES = {}


def harness_library(config, *, mean_source, supply_channel=False, cache_dir=None, log=None):
    """Return the CXXRTL library of ``HapticHarness(config, mean_source=mean_source,
    supply_channel=supply_channel)``, compiled or found in ``cache_dir``
    (:func:`~pocore.sim.cxxrtl.default_cache_dir` if ``None``), with its label
    ``"haptic_harness"``; ``log`` as :func:`~pocore.sim.cxxrtl.compile_design` takes it.

    The harness's RTLIL is a function of these arguments alone, so each is converted once per
    process (about 3 s); a library deleted since is compiled again.
    """
    from .cxxrtl import compile_design, default_cache_dir
    cache_dir = cache_dir or default_cache_dir()
    key = (config, mean_source, supply_channel, cache_dir)
    library = _HARNESS_LIBRARIES.get(key)
    if library is None or not os.path.exists(library):
        library = _HARNESS_LIBRARIES[key] = compile_design(
            HapticHarness(config, mean_source=mean_source, supply_channel=supply_channel),
            cache_dir=cache_dir, label="haptic_harness", log=log)
    elif log is not None:
        log("haptic_harness: converted earlier in this process")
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


def _unpack(value, fields):
    out = {}
    for name, (offset, width, is_signed) in fields.items():
        raw = (value >> offset) & ((1 << width) - 1)
        out[name] = raw - (1 << width) if is_signed and raw >> (width - 1) else raw
    return out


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


class HapticLoop:
    """One closed-loop run of a contact scenario with the gateware in the loop.

    Parameters
    ----------
    scenario : ContactScenario
    condition : str
        One of :data:`~pocore.plant.contact.CONDITIONS`.
    backend : str
        ``"cxxrtl"`` (default) or ``"amaranth"``.
    record_every : int
        Record the traces every this many loop periods. Default 20 (100 µs).
    cache_dir : str or None
        CXXRTL's library cache (:func:`pocore.sim.cxxrtl.default_cache_dir` if ``None``).
    vcd : tuple or None
        ``(path, start_s, length_s)``: record every signal of the harness into the VCD file
        ``path`` from ``start_s`` seconds into the run, for ``length_s`` seconds. CXXRTL only.
        The periods of the window run in Python.
    plant_step : str or None
        One of :data:`PLANT_STEPS`; ``None`` (default) is ``"compiled"`` on CXXRTL and
        ``"python"`` on the Amaranth simulator.
    supply_channel : bool
        Build the harness with the core's supply channel
        (:class:`~pocore.sim.harness.HapticHarness`), which :attr:`supply` then feeds. Default
        ``False``.

    Members
    -------
    period_cycles : int
        Clock cycles per loop period.
    device : Device
        The host's driver.
    plant : ContactPlant
    k_wall : float
        The wall's stiffness, in N·m/rad.
    supply : float
        The bridge's supply, in volts: the plant's, and, with ``supply_channel``, what the
        core's supply channel reads.
    adc_override : int or None
        An ADC code that replaces the sensor's (a fault).
    host_stalled : bool
        Whether the host has stopped (a fault): no host periods run while it is set.

    Raises
    ------
    TypeError, ValueError
        For an unknown condition, backend, energy source, damping mode or plant step, a VCD or
        the compiled plant on the Amaranth backend, or a ``record_every`` that is not a
        positive integer.
    """
    def __init__(self, scenario, condition, *, backend="cxxrtl", record_every=20,
                 cache_dir=None, vcd=None, plant_step=None, supply_channel=False):
        check_choice("Condition", condition, CONDITIONS)
        check_choice("Backend", backend, BACKENDS)
        if plant_step is None:
            plant_step = "compiled" if backend == "cxxrtl" else "python"
        check_choice("Plant step", plant_step, PLANT_STEPS)
        if plant_step == "compiled" and backend != "cxxrtl":
            raise ValueError("The compiled plant runs only on the cxxrtl backend")
        check_choice("Energy source", scenario.source, tuple(SOURCES))
        check_choice("Damping mode", scenario.damping_mode, DAMPING_MODES)
        if vcd is not None and backend != "cxxrtl":
            raise ValueError("A VCD is recorded only on the cxxrtl backend")
        self.scenario, self.condition = scenario, condition
        self.record_every = check_int("Record interval", record_every, minimum=1)
        config = scenario.core
        clk_hz = config.clk_hz
        mean_source = scenario.source == "mean"
        if backend == "cxxrtl":
            from .cxxrtl import CxxrtlSimulation, default_cache_dir
            self.sim = CxxrtlSimulation(None, library=harness_library(
                config, mean_source=mean_source, supply_channel=supply_channel,
                cache_dir=cache_dir))
            self._host = SPIMasterEmulator(max_bytes=HARNESS_MAX_BYTES)
        else:
            harness = HapticHarness(config, mean_source=mean_source,
                                    supply_channel=supply_channel)
            self.sim = AmaranthBackend(harness, clk_hz=clk_hz)
            self._host = harness.host
        self._compiled = None
        if plant_step == "compiled":
            from . import compiled_plant
            self._compiled = (compiled_plant,
                              compiled_plant.plant_library(cache_dir or default_cache_dir()),
                              compiled_plant.PlantState())
        self.period_cycles = config.loop_period_cycles         # a PWM segment
        self.period_s = self.period_cycles / clk_hz
        self._inputs = layout_fields(HarnessInputs(self._host.max_bytes))
        self._outputs = layout_fields(HarnessOutputs())
        # The fields that the compiled loop reads and writes, in either packed word.
        self._fields = {name: (self._inputs | self._outputs)[name]
                        for name in (self._compiled[0].FIELDS if self._compiled else ())}

        self.plant = ContactPlant(scenario, self.period_s)
        params = self.plant.params
        self._state = {}
        self.kt, self.supply = params.torque_constant, params.supply_voltage
        self.k_wall = scenario.k_wall
        self.step_rad = config.count_rad
        self.device = Device(HarnessTransport(self), config)
        self.current_lsb = config.current_lsb
        self.joules_per_lsb = config.energy_lsb
        self.software = SoftwarePassivityController(period_s=scenario.host_period_s,
                                                    counts_per_rev=config.counts_per_rev)
        # The host homes the device at the start: the core's position 0 is this count.
        self.home = self.plant.count(self.step_rad)
        self._count = self.home
        self._noise, self._noise_at = np.zeros(0), 0
        self._records = np.zeros(0)
        self._state.update({"adc_code": self.plant.adc_code(self._take_noise(1)[0]),
                            "enc_target": 0, "enc_delay": 0,
                            "spi_bits": 0, "spi_request": 0, "inject": 0})
        self.adc_override = None
        self.host_stalled = False
        self._host_every = round(scenario.host_period_s / self.period_s)
        self._next_host = 0
        self._on_cycles = [0, 0, 0, 0]
        self._sample_offset = None
        self.outputs = None
        self.periods = 0
        self.software_torque = 0.0
        self._host_count = None
        self._vcd = None
        if vcd is not None:
            path, start_s, length_s = vcd
            start = round(start_s / self.period_s)
            self._vcd = (path, start, start + max(1, round(length_s / self.period_s)))
        self.records = {key: [] for key in RECORDED}

    @property
    def supply(self):
        """The bridge's supply, in volts: the plant's, and what the core's supply channel
        reads (from the next loop period). Lower it for a sag, raise it for a pump."""
        return self._supply

    @supply.setter
    def supply(self, volts):
        self._supply = volts
        self._state["vbus_code"] = self.scenario.core.volts_to_vbus_code(volts)

    # --- The loop period ------------------------------------------------------------------------

    def _pack(self):
        value = 0
        for name, (offset, width, _) in self._inputs.items():
            value |= (self._state[name] & ((1 << width) - 1)) << offset
        return value

    def _voltage(self, on, window):
        """Mean winding voltage over ``window`` cycles, from the switches' on-cycles."""
        a_high, a_low, b_high, b_low = on
        supply, current = self.supply, self.plant.current
        direction = 1 if current > 0 else -1 if current < 0 else \
            (1 if a_high + b_low > a_low + b_high else -1 if a_high + b_low < a_low + b_high
             else 0)
        if direction == 0:
            return self.kt * self.plant.velocity          # nothing conducts: no current
        # A leg that is off: the current leaving its node comes up the low diode, entering it
        # comes down the high diode.
        a_off = -_DIODE_DROP_V if direction > 0 else supply + _DIODE_DROP_V
        b_off = supply + _DIODE_DROP_V if direction > 0 else -_DIODE_DROP_V
        v_a = a_high * supply + (window - a_high - a_low) * a_off
        v_b = b_high * supply + (window - b_high - b_low) * b_off
        return (v_a - v_b) / window

    def _run_part(self, cycles):
        """Run ``cycles`` of the gateware; return each switch's on-cycles in them."""
        sim = self.sim
        sim.set("inputs", self._pack())
        sim.run(cycles)
        self.outputs = out = _unpack(sim.get("outputs"), self._outputs)
        on = []
        for k in range(4):
            total = out[f"on_cycles.{k}"]
            on.append((total - self._on_cycles[k]) & 0xFFFF)
            self._on_cycles[k] = total
        return on

    def _plant_part(self, t, on, cycles):
        self.plant.step(t, self._voltage(on, cycles), stop_at_zero=not any(on),
                        dt=cycles / self.scenario.clk_hz)

    def _take_noise(self, samples):
        """Return the sensor's next ``samples`` noise values (volts) and use them up."""
        if self._noise_at + samples > len(self._noise):
            self._noise = np.concatenate([
                self._noise[self._noise_at:],
                self.plant.hall.draw_noise(max(samples, _NOISE_CHUNK))])
            self._noise_at = 0
        noise = self._noise[self._noise_at:self._noise_at + samples]
        self._noise_at += samples
        return noise

    def _sense(self):
        code = self.plant.adc_code(self._take_noise(1)[0])
        self._state["adc_code"] = code if self.adc_override is None else self.adc_override

    def _find_sample_offset(self):
        """Run one period a cycle at a time; return the on-cycles, and the cycle of the period
        in which CS fell (the ADC model takes its code in the next), or ``None``."""
        on, offset = [0, 0, 0, 0], None
        for cycle in range(1, self.period_cycles + 1):
            cs = self.outputs["adc_cs"] if self.outputs is not None else 1
            on = [a + b for a, b in zip(on, self._run_part(1))]
            if offset is None and cs and not self.outputs["adc_cs"]:
                offset = cycle
        return on, offset

    def step(self):
        """Run one loop period: the gateware and the plant, in two parts split where the ADC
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
        plant = self.plant
        before = plant.angle
        split = self._sample_offset
        if split is None:
            # Until the first conversion shows where in the period the ADC converts.
            on, self._sample_offset = self._find_sample_offset()
            self._plant_part(t, on, window)
            self._sense()
        else:
            if split:
                self._plant_part(t, self._run_part(split), split)
            self._sense()
            self._plant_part(t + split / self.scenario.clk_hz, self._run_part(window - split),
                             window - split)
        self.periods += 1

        # The encoder shows the new counts in the next period, from the cycle of the first
        # crossing within this one.
        count = plant.count(self.step_rad)
        delay = 0
        if count != self._count and plant.angle != before:
            towards = self._count + (0.5 if count > self._count else -0.5)
            fraction = (towards * self.step_rad - before) / (plant.angle - before)
            delay = min(window - 1, max(0, int(fraction * window)))
        self._count = count
        self._state.update(enc_target=count - self.home, enc_delay=delay)
        if self.periods % self.record_every == 0:
            self._record(t + self.period_s, self.outputs)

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
        module, lib, state = self._compiled
        sim, window = self.sim, self.period_cycles
        sim.set("inputs", self._pack())
        params = module.plant_params(
            self.plant, supply=self.supply, diode_drop=_DIODE_DROP_V, period_s=self.period_s,
            clk_hz=self.scenario.clk_hz, step_rad=self.step_rad, window=window,
            split=self._sample_offset, record_every=self.record_every,
            adc_override=-1 if self.adc_override is None else self.adc_override,
            home=self.home, fields=self._fields)
        module.load_state(state, self.plant)
        state.count, state.periods = self._count, self.periods
        state.adc_code, state.enc_target, state.enc_delay = (
            self._state[name] for name in ("adc_code", "enc_target", "enc_delay"))
        state.on_total[:] = self._on_cycles
        noise = self._take_noise(periods)
        rows_needed = module.RECORD_COLUMNS * (periods // self.record_every + 1)
        if len(self._records) < rows_needed:
            self._records = np.zeros(rows_needed)
        rows = ctypes.c_uint64(0)
        handle, clk, cycles = sim.native()
        doubles = ctypes.POINTER(ctypes.c_double)
        run = lib.pocore_contact_run(
            ctypes.byref(params), ctypes.byref(state), cycles, handle, clk,
            sim.words("inputs", driven=True), sim.words("outputs"), noise.ctypes.data_as(doubles),
            periods, -1 if served is None else served, self._records.ctypes.data_as(doubles),
            ctypes.byref(rows))
        self._noise_at -= periods - run                # noise the periods not run did not use
        module.store_state(state, self.plant)
        self._count, self.periods = state.count, state.periods
        self._state.update(adc_code=state.adc_code, enc_target=state.enc_target,
                           enc_delay=state.enc_delay)
        self._on_cycles = list(state.on_total)
        sim.count_cycles(run * window)
        self.outputs = _unpack(sim.get("outputs"), self._outputs)
        self._append_records(self._records[:module.RECORD_COLUMNS * rows.value].reshape(
            -1, module.RECORD_COLUMNS))
        return run

    def _append_records(self, rows):
        """Append the compiled loop's record rows (the probe's raw integers in the PO, PC, iref
        and damping columns), scaled as :meth:`_record` scales them."""
        lsb, columns = self.current_lsb, dict(zip(RECORDED, rows.T))
        if self.condition == "software":
            columns["po"] = np.full(len(rows), self.software.energy)
            columns["pc"] = np.full(len(rows), self.software_torque / self.kt)
        else:
            columns["po"] = columns["po"] * self.joules_per_lsb
            columns["pc"] = columns["pc"] * lsb
        columns["iref"] = columns["iref"] * lsb
        columns["damping"] = columns["damping"] * lsb
        for key in RECORDED:
            self.records[key].extend(columns[key].tolist())

    def _record(self, t, out):
        lsb = self.current_lsb
        if self.condition == "software":
            po, pc = self.software.energy, self.software_torque / self.kt
        else:
            po = out["probe.po"] * self.joules_per_lsb
            pc = out["probe.pc"] * lsb
        record_sample(self.records, t, self.plant, po, pc, out["probe.iref"] * lsb,
                      out["probe.damping"] * lsb)

    @property
    def cycle(self):
        """Clock cycles run so far."""
        return self.periods * self.period_cycles

    def inject(self, name, active=True):
        """Set or clear one of the harness's pin faults, :data:`pocore.sim.harness.INJECT_BITS`.

        Raises
        ------
        ValueError
            For an unknown fault.
        """
        bit = 1 << INJECT_BITS[check_choice("Fault", name, tuple(INJECT_BITS))]
        self._state["inject"] = (self._state["inject"] | bit) if active else \
            (self._state["inject"] & ~bit)

    def switches_off_since(self):
        """Return the cycle since which every bridge switch has been off, or ``None`` if one
        was on at the end of the last period. Exact to the cycle for up to 2**16 - 1 cycles."""
        if self.outputs is None:
            return None
        off = self.outputs["off_cycles"]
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
        host = self._host
        self.sim.set("spi_tx", host.pack_frame(data))
        request = (self._state["spi_request"] + 1) & 0xFF
        self._state.update(spi_bits=8 * len(data), spi_request=request)
        while self.outputs is None or self.outputs["spi_served"] != request:
            self.run_periods(_FRAME_PERIODS, served=request)
        return host.received(self.sim.get("spi_rx"), len(data))

    def configure(self):
        """Write the condition's ``control``, the PC cap, the current limit, the observer's dead
        band and the damper."""
        scenario, lsb = self.scenario, self.current_lsb
        control = SOURCES[scenario.source].value << 1
        if self.condition in ("gateware", "gateware+damping"):
            control |= 1
        if self.condition in ("damping", "gateware+damping"):
            self.device.set_damping(scenario.b_inj, DampingMode[scenario.damping_mode.upper()],
                                    threshold_a=scenario.damping_threshold_a,
                                    release_ms=scenario.damping_release_ms)
        self.device.write("control", control)
        self.device.write("pc_cap", min(round(scenario.pc_cap_a / lsb), (1 << 15) - 1))
        self.device.write("current_limit", min(round(scenario.current_limit_a / lsb),
                                               (1 << 15) - 1))
        self.device.write("deadband", scenario.po_deadband_lsb)
        self.device.write("f2", 0)

    def host_period(self):
        """One period of the host: telemetry, the wall, the software PO/PC, ``f2``."""
        telemetry = self.device.telemetry()
        count = telemetry.position + self.home
        last = self._host_count if self._host_count is not None else count
        self._host_count = count
        velocity = (count - last) * self.step_rad / self.scenario.host_period_s
        torque = wall_torque(self.scenario, self.k_wall, count * self.step_rad, velocity)
        if self.condition == "software":
            self.software_torque = self.software.update(count, torque)
            torque += self.software_torque
        f2 = round(torque / self.kt / self.current_lsb)
        self.device.write("f2", max(-(1 << 15), min((1 << 15) - 1, f2)))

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
        """Run the scenario to its end, or for ``duration_s`` seconds; return the traces as
        :func:`pocore.sim.fastloop.run_contact` does, with ``k_wall`` and ``faults`` (the ``faults``
        register at the end).

        ``progress(fraction)`` is called about every 1 % of the run.
        """
        scenario = self.scenario
        duration_s = scenario.duration_s if duration_s is None else duration_s
        total = round(duration_s / self.period_s)
        report_every = max(1, total // 100)
        self.configure()
        while self.periods < total:
            self.advance(min(report_every, total - self.periods))
            if progress is not None:
                progress(min(1.0, self.periods / total))
        if self._vcd is not None and self._vcd[1] < self.periods:
            self.sim.stop_vcd()                    # the run ended inside the window
            self._vcd = None
        out = {key: np.array(value) for key, value in self.records.items()}
        out["k_wall"] = self.k_wall
        out["faults"] = self.outputs["probe.faults"]
        return out


def run_closed_loop(scenario, condition, *, backend="cxxrtl", progress=None, cache_dir=None,
                    record_every=20, vcd=None):
    """Run one condition through :class:`HapticLoop`; return ``(traces, metrics)``, the metrics
    of :func:`pocore.plant.contact.contact_metrics`."""
    loop = HapticLoop(scenario, condition, backend=backend, cache_dir=cache_dir,
                      record_every=record_every, vcd=vcd)
    traces = loop.run(progress=progress)
    return traces, contact_metrics(scenario, traces)
