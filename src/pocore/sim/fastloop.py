# amaranth: UnusedElaboratable=no
# (The loop builds a PassivityController only to give its models the block's parameters.)
"""The contact experiment as a fast Python closed loop, with the blocks' models in place of the
gateware.

The current loop is the float model of the gateware loop at 200 kHz (averaged PWM, Hall sensor
with noise, 12-bit ADC), stepped every 5 µs. Five conditions share the scenario
(:data:`~pocore.plant.contact.CONDITIONS`):

``off``
    The wall alone.
``software``
    The host's conventional PO/PC
    (:class:`~pocore.host.software_po_pc.SoftwarePassivityController`).
``gateware``
    The bit-exact model of :class:`~pocore.po_pc.PassivityController`, charged at every encoder
    edge from the measured current, its PC force decaying between edges as the block's does,
    on the T-method estimate as :class:`~pocore.top.Top` builds it (with the turnaround
    estimate after a reversal).
``damping``
    The injected damper of :class:`~pocore.damping.DampingInjector` alone, every 5 µs, on the
    T-method estimate as the block shows it between edges (``clk_hz / max(m, t)`` counts per
    second, ``t`` cycles after an edge that ended an interval of ``m``; after a reversal, the
    turnaround estimate, ``m`` twice the interval), in the scenario's damping mode; the PO
    observes.
``gateware+damping``
    Both.
"""

import math

import numpy as np

from .._validate import check_choice
from ..current_loop import DEFAULT_GAINS
from ..damping import DampingInjector, DampingMode, damping_mode
from ..host.software_po_pc import SoftwarePassivityController
from ..models import FloatCurrentLoopModel, LowPassModel, PassivityModel, damping_current
from ..plant import motor
from ..plant.contact import (
    CONDITIONS,
    DAMPING_MODES,
    RECORDED,
    ContactPlant,
    record_sample,
    wall_torque,
)
from ..po_pc import SOURCES, PassivityController

__all__ = ["run_contact"]

_STEP_S = 5e-6


def _decayed(magnitude, elapsed, period):
    """Return the PC magnitude ``elapsed`` cycles after an edge that ended an interval of
    ``period`` cycles, halved each time the time doubles past the period, as the block does."""
    shift = 0
    if period > 0 and elapsed > period:
        shift = min(16, math.floor(math.log2((elapsed - 1) / period)) + 1)
    return 0 if shift == 16 else magnitude >> shift


def _observers(scenario, condition, observers, cap_lsb):
    """Return the PO/PC's model (``None`` unless ``condition`` has the gateware's PO; its PC
    acts only in the ``gateware`` conditions) and the passive observers' models, by energy
    source."""
    config = scenario.core
    block = PassivityController(kt=config.kt_n_m_per_a, current_lsb=config.current_lsb,
                                counts_per_rev=config.counts_per_rev, filtered_source=True)
    acting = None
    if condition in ("gateware", "damping", "gateware+damping"):
        acting = PassivityModel(block).configure(source=SOURCES[scenario.source], pc_cap=cap_lsb,
                                                 enable=condition != "damping",
                                                 deadband=scenario.po_deadband_lsb)
    watchers = {name: PassivityModel(block).configure(source=SOURCES[name], enable=False)
                for name in observers}
    return acting, watchers


def run_contact(scenario, condition, *, observers=(), record_every=20):
    """Run one condition of the contact experiment.

    Parameters
    ----------
    scenario : ContactScenario
    condition : str
        One of :data:`~pocore.plant.contact.CONDITIONS`.
    observers : iterable of str
        Energy sources (``"edge"``, ``"mean"``, ``"reference"``, ``"filtered"``) of extra
        passive observers that watch the run without acting, for the observer-faithfulness
        figures.
    record_every : int
        Record the traces every this many 5 µs steps.

    Returns
    -------
    dict
        Traces (:data:`~pocore.plant.contact.RECORDED`) as arrays, ``observer_energy`` per
        observer (joules, at the end and at the minimum of the true energy), and ``k_wall``.
    """
    check_choice("Condition", condition, CONDITIONS)
    check_choice("Damping mode", scenario.damping_mode, DAMPING_MODES)
    device = ContactPlant(scenario, _STEP_S)
    params = device.params
    kt, supply = params.torque_constant, params.supply_voltage
    config = scenario.core
    counts_per_rev = config.counts_per_rev
    step_rad = config.count_rad
    k_wall = scenario.k_wall
    current_lsb = config.current_lsb
    zero_code = motor.adc_code(device.hall.vcc / 2, vref=config.adc_vref_v)
    controller = FloatCurrentLoopModel(DEFAULT_GAINS, supply_v=supply, sample_s=_STEP_S)

    joules_per_lsb = config.energy_lsb
    cap_lsb = config.amperes_to_register(scenario.pc_cap_a, "pc_cap_a")
    acting, watchers = _observers(scenario, condition, observers, cap_lsb)
    software = SoftwarePassivityController(period_s=scenario.host_period_s,
                                           counts_per_rev=counts_per_rev)
    limit_lsb = config.amperes_to_register(scenario.current_limit_a, "current_limit_a")
    damper = DampingInjector(clk_hz=config.clk_hz, kt=config.kt_n_m_per_a,
                             current_lsb=current_lsb, counts_per_rev=counts_per_rev)
    damped = condition in ("damping", "gateware+damping")
    b_inj = damper.b_inj_from_si(scenario.b_inj) if damped else 0
    mode = damping_mode(scenario.damping_mode)
    threshold_lsb = config.amperes_to_lsb(scenario.damping_threshold_a)
    release_s = scenario.damping_release_ms * 1e-3
    last_touch = None

    count = device.count(step_rad)
    host_count = count
    last_edge_time, period_cycles, last_dir, v_sign = None, 0, None, 0
    interval_sum, interval_count = 0, 0
    # The low-pass runs only for an observer that charges it: it is work in every step.
    filtered = "filtered" in watchers or (acting is not None and scenario.source == "filtered")
    low_pass = LowPassModel() if filtered else None
    f2_lsb, software_torque, environment_torque = 0, 0.0, 0.0
    measured_lsb = 0
    iref_lsb = 0
    steps_per_host = round(scenario.host_period_s / _STEP_S)
    n_steps = round(scenario.duration_s / _STEP_S)
    timeout_s = 0.1
    rec = {key: [] for key in RECORDED}
    energy_min = (0.0, {name: 0.0 for name in watchers})

    for n in range(n_steps):
        t = n * _STEP_S
        # Host: render the wall (and the software PO/PC) at the host rate from the count.
        if n % steps_per_host == 0:
            host_velocity = (count - host_count) * step_rad / scenario.host_period_s
            host_count = count
            environment_torque = wall_torque(scenario, k_wall, count * step_rad, host_velocity)
            if condition == "software":
                software_torque = software.update(count, environment_torque)
            f2_lsb = round(environment_torque / kt / current_lsb)
        # PC current now, as the gateware's decays between edges, and the damper's.
        pc_lsb = damping_lsb = 0
        if abs(f2_lsb) > threshold_lsb:
            last_touch = t
        if acting is not None and last_edge_time is not None and v_sign != 0:
            elapsed = (t - last_edge_time) * scenario.clk_hz
            pc_lsb = -_decayed(acting.pc_magnitude, elapsed, period_cycles) * v_sign
            engaged = mode == DampingMode.ALWAYS or (
                mode == DampingMode.CONTACT and last_touch is not None
                and t - last_touch <= release_s)
            if damped and engaged:
                velocity = v_sign * scenario.clk_hz / max(period_cycles, elapsed)
                damping_lsb = damping_current(b_inj, int(velocity * (1 << damper.frac_bits)),
                                              damper.frac_bits)
        if condition == "software":
            iref_a = max(-scenario.current_limit_a, min(scenario.current_limit_a,
                         (environment_torque + software_torque) / kt))
            iref_lsb = round(iref_a / current_lsb)
        else:
            iref_lsb = max(-limit_lsb, min(limit_lsb, f2_lsb + pc_lsb + damping_lsb))
            iref_a = iref_lsb * current_lsb

        # Current loop: sample, control (applied next step), drive the winding and the device.
        measured_lsb = device.adc_code() - zero_code
        measured = measured_lsb * current_lsb
        interval_sum += measured_lsb
        interval_count += 1
        if low_pass is not None:
            low_pass.sample(measured_lsb)
        duty = controller.step(iref_a, measured)
        device.step(t, duty * supply)

        # Encoder edges, and the observers charged at each.
        new_count = device.count(step_rad)
        while new_count != count:
            edge_dir = 0 if new_count > count else 1
            count += 1 if edge_dir == 0 else -1
            edge_time = t + _STEP_S
            if last_edge_time is not None and edge_time - last_edge_time < timeout_s:
                period_cycles = round((edge_time - last_edge_time) * scenario.clk_hz)
                v_sign = 1 if edge_dir == 0 else -1
                if edge_dir != last_dir:
                    # A reversal: the T-method's turnaround estimate, half a count over the
                    # interval (Top builds it with the damper).
                    period_cycles = min(2 * period_cycles, round(timeout_s * scenario.clk_hz))
            else:
                period_cycles, v_sign = 0, 0
            inputs = {"dir": edge_dir, "current": measured_lsb, "iref": iref_lsb, "f2": f2_lsb,
                      "sum": interval_sum, "count": interval_count,
                      "filtered": low_pass.output if low_pass is not None else 0}
            if acting is not None:
                acting.step(**inputs)
            for watcher in watchers.values():
                watcher.step(**inputs)
            interval_sum, interval_count = 0, 0
            last_edge_time, last_dir = edge_time, edge_dir
        if last_edge_time is not None and t - last_edge_time > timeout_s:
            v_sign = 0
        if device.true_energy < energy_min[0]:
            energy_min = (device.true_energy, {name: w.po * joules_per_lsb
                                               for name, w in watchers.items()})

        if n % record_every == 0:
            po = acting.po * joules_per_lsb if acting is not None else software.energy
            pc = software_torque / kt if condition == "software" else pc_lsb * current_lsb
            record_sample(rec, t, device, po if condition != "off" else 0.0, pc, iref_a,
                          damping_lsb * current_lsb)

    out = {key: np.array(value) for key, value in rec.items()}
    out["k_wall"] = k_wall
    out["observer_energy"] = {
        name: {"end": watcher.po * joules_per_lsb, "at_true_min": energy_min[1][name]}
        for name, watcher in watchers.items()}
    out["true_energy_min"] = energy_min[0]
    return out
