"""Current-loop benchmark: PWM, ADC reader and current loop in the Amaranth simulator, closed
through the H-bridge, motor, Hall sensor and ADC models.

The plant is a testbench that reads the gate pins every cycle, integrates the motor over each
run of constant gate states, and answers the ADC reader's CS/SCLK as an AD7476A would, checking
the part's timing as it goes. A float model of the same loop (averaged PWM, ideal sensing, the
same one-sample delay and gains) is the reference for the step-response figures.

Metrics
-------
``rise_time_us``
    10–90 % of the step, on the current averaged over a sliding window of one PWM period (which
    removes the ripple: with a centre-aligned carrier the ripple's period is the carrier's, two
    loop periods), from the step command.
``overshoot_pct``
    Largest excursion of that average beyond the target, in % of the step size.
``steady_state_error_pct``
    Mean over the last 30 % of the step window minus the target, in % of ``|target|``.
``ripple_a``
    Mean peak-to-peak of the true current per PWM period over that window.

The report's ``duty_bits`` is the resolution of the average voltage, in bits of the span from
``-V`` to ``+V``: for an EN/DIR bridge, whose EN on-time spans that range by itself, one bit
less than the on-time's.
"""

import dataclasses
import json
import math

import numpy as np

from ... import plant
from ..._validate import check_choice
from ...config import DEFAULT_CONFIG
from ...current_loop import STYLE_GAINS, CurrentChannel, CurrentLoop
from ...models import FloatCurrentLoopModel
from ...pwm import BRIDGE_PINS, BRIDGE_STYLES
from ...sim.testbench import AD7476APins, run_simulation
from ...top import DEAD_TIME_CYCLES
from .._command import JSON_HELP, Command, output_file
from . import progress

__all__ = ["LoopScenario", "simulate_gateware", "simulate_float",
           "step_metrics", "run_benchmark", "format_report", "plot_steps"]

#: Segments over which the PWM's dithered duty resolution is stated (20 µs at the defaults).
DITHER_SEGMENTS = 4

@dataclasses.dataclass(frozen=True)
class LoopScenario:
    """A closed-loop current run.

    Members
    -------
    clk_hz : int
        System clock, in hertz.
    pwm_hz : float
        PWM carrier, in hertz (centre-aligned; the loop runs at twice this).
    sclk_hz : float
        ADC serial clock, in hertz.
    dead_time_cycles : int
        Dead time, in clock cycles.
    style : str
        The bridge's style, one of :data:`~pocore.pwm.BRIDGE_STYLES`.
    gains : dict or None
        Gains in SI units (see :data:`~pocore.current_loop.DEFAULT_GAINS`); ``None`` (default)
        for the style's defaults, :data:`~pocore.current_loop.STYLE_GAINS`.
    trip_a : float
        Over-current trip level, in amperes.
    locked : bool
        Whether the rotor is locked.
    steps : tuple
        ``(time_s, iref_a)`` commands.
    duration_s : float
        Simulated time, in seconds.
    hall_noise_v : float
        RMS Hall sensor noise, in volts.
    seed : int
        Noise seed.
    vref : float
        ADC reference, in volts.
    supply_v : float or None
        The bridge's actual supply, in volts; ``None`` (default) for the nominal 12 V that the
        gains are set for.
    supply_channel : bool
        Read the supply on the ADC's second line and scale the duty by it
        (:class:`~pocore.supply.SupplyCompensation`), as ``Top(supply_channel=True)`` does, through
        a divider of ``DEFAULT_CONFIG.supply_divider``. Default ``False``.
    """
    clk_hz: int = DEFAULT_CONFIG.clk_hz
    pwm_hz: float = DEFAULT_CONFIG.pwm_hz
    sclk_hz: float = 12e6
    dead_time_cycles: int = DEAD_TIME_CYCLES
    style: str = "complementary"
    gains: dict = None
    trip_a: float = 3.0
    locked: bool = False
    steps: tuple = ((50e-6, 0.5), (550e-6, -0.5))
    duration_s: float = 1.05e-3
    hall_noise_v: float = 3.5e-3
    seed: int = 1
    vref: float = 3.3
    supply_v: float = None
    supply_channel: bool = False

    def __post_init__(self):
        check_choice("Bridge style", self.style, BRIDGE_STYLES)

    @property
    def loop_gains(self):
        """The gains in SI units: :attr:`gains`, or the style's defaults."""
        return dict(STYLE_GAINS[self.style] if self.gains is None else self.gains)

    def windows(self):
        """Return ``(start_s, end_s, from_a, to_a)`` for each step command."""
        out, previous = [], 0.0
        times = [t for t, _ in self.steps] + [self.duration_s]
        for (t, target), end in zip(self.steps, times[1:]):
            out.append((t, end, previous, target))
            previous = target
        return out


class _Plant:
    """Motor, bridge, Hall sensor and ADC, advanced in pieces between gate changes."""
    PIECE_S = 0.25e-6

    def __init__(self, scenario):
        self.scenario = scenario
        self.motor = plant.DCMotor(plant.MotorParams())
        self.motor.locked = scenario.locked
        self.bridge = plant.HBridge(supply_voltage=scenario.supply_v or
                                    self.motor.params.supply_voltage)
        self.hall = plant.HallSensor(noise_v=scenario.hall_noise_v, seed=scenario.seed)
        self.time = 0.0
        self.trace_t = [0.0]
        self.trace_i = [0.0]

    def advance(self, state, until):
        while self.time < until - 1e-15:
            dt = min(self.PIECE_S, until - self.time)
            before = self.motor.current
            self.motor.step(state, dt)
            self.hall.track(0.5 * (before + self.motor.current), dt)
            self.time += dt
            self.trace_t.append(self.time)
            self.trace_i.append(self.motor.current)


def simulate_gateware(scenario, *, gains_raw=None, vcd=None):
    """Run the gateware loop against the plant; return a trace dict.

    Returns
    -------
    dict
        ``t``, ``i`` (true motor current, A), ``samples`` (``(t, code)`` per conversion),
        ``current_lsb``, ``zero_code`` and ``conversions``.

    Raises
    ------
    AD7476ATimingError
        If the ADC interface timing is violated.
    ValueError
        If both switches of a bridge leg are ever on together, or the style is unknown.
    """
    clk_hz = scenario.clk_hz
    supply = plant.MotorParams().supply_voltage
    config = dataclasses.replace(DEFAULT_CONFIG, adc_vref_v=scenario.vref, supply_v=supply)
    harness = CurrentChannel(
        clk_hz=clk_hz, pwm_hz=scenario.pwm_hz, sclk_hz=scenario.sclk_hz, vref=scenario.vref,
        bridge_style=scenario.style, adc_lines=2 if scenario.supply_channel else 1,
        supply_nominal=config.volts_to_vbus_code(supply) if scenario.supply_channel else None)
    bridge_pins = BRIDGE_PINS[scenario.style]
    current_lsb = harness.adc.current_lsb
    if gains_raw is None:
        gains_raw = CurrentLoop.gains_from_si(**scenario.loop_gains, supply_v=supply,
                                              current_lsb=current_lsb,
                                              sample_hz=harness.pwm.loop_hz)
    hall = plant.HallSensor()
    zero_code = plant.adc_code(hall.vcc / 2, vref=scenario.vref)
    model = _Plant(scenario)
    samples = []
    n_cycles = math.ceil(scenario.duration_s * clk_hz)
    steps = sorted((math.ceil(t * clk_hz), round(a / current_lsb)) for t, a in scenario.steps)

    def convert():
        model.advance(run_state, now / clk_hz)
        code = plant.adc_code(model.hall.output(), vref=scenario.vref)
        samples.append((now / clk_hz, code))
        return code

    adc_model = AD7476APins(clk_hz, convert)
    supply_code = config.volts_to_vbus_code(scenario.supply_v or supply)
    supply_adc = AD7476APins(clk_hz, lambda: supply_code)
    run_state = None
    now = 0

    async def testbench(ctx):
        nonlocal run_state, now
        kp, ki, kd, kff = gains_raw
        for port, value in ((harness.kp, kp), (harness.ki, ki), (harness.kd, kd),
                            (harness.kff, kff), (harness.dead_time, scenario.dead_time_cycles),
                            (harness.zero_code, zero_code),
                            (harness.trip_level, round(scenario.trip_a / current_lsb))):
            ctx.set(port, value)
        pending = list(steps)
        pins = [(output, getattr(harness, pin)) for output, pin in bridge_pins.items()]
        for now in range(n_cycles):
            while pending and pending[0][0] <= now:
                ctx.set(harness.iref, pending.pop(0)[1])
            state = model.bridge.from_pins(scenario.style,
                                           {output: ctx.get(pin) for output, pin in pins})
            if state != run_state:
                if run_state is not None:
                    model.advance(run_state, now / clk_hz)
                run_state = state
            cs, sclk = ctx.get(harness.adc_cs), ctx.get(harness.adc_sclk)
            ctx.set(harness.adc_sdo, adc_model.cycle(now, cs, sclk))
            if scenario.supply_channel:
                ctx.set(harness.adc_sdo1, supply_adc.cycle(now, cs, sclk))
            await ctx.tick()
        model.advance(run_state, n_cycles / clk_hz)

    run_simulation(harness, [testbench], clk_hz=clk_hz, vcd=vcd)
    return {"t": np.array(model.trace_t), "i": np.array(model.trace_i), "samples": samples,
            "current_lsb": current_lsb, "zero_code": zero_code, "gains_raw": gains_raw,
            "loop_hz": harness.pwm.loop_hz, "segment_cycles": harness.pwm.segment_cycles}


def simulate_float(scenario):
    """Run a float model of the same loop: averaged PWM, ideal sensing, one-sample delay.

    Returns the same ``t``/``i`` trace keys as :func:`simulate_gateware`.
    """
    motor = plant.DCMotor(plant.MotorParams())
    motor.locked = scenario.locked
    supply = motor.params.supply_voltage
    hall = plant.HallSensor(noise_v=0.0)
    period = 1 / (2 * scenario.pwm_hz)
    controller = FloatCurrentLoopModel(scenario.loop_gains, supply_v=supply, sample_s=period)
    t, ts, currents = 0.0, [0.0], [0.0]
    steps = sorted(scenario.steps)
    while t < scenario.duration_s - 1e-12:
        iref = 0.0
        for when, value in steps:
            if when <= t + 1e-12:
                iref = value
        duty = controller.step(iref, hall.filtered)
        for _ in range(20):
            dt = period / 20
            before = motor.current
            motor.step(duty * supply, dt)
            hall.track(0.5 * (before + motor.current), dt)
            t += dt
            ts.append(t)
            currents.append(motor.current)
    return {"t": np.array(ts), "i": np.array(currents)}


def step_metrics(trace, scenario):
    """Return the metrics of each step window of ``trace`` (see the module docstring)."""
    t, i = trace["t"], trace["i"]
    loop_period = 1 / (2 * scenario.pwm_hz)
    grid = np.arange(0, scenario.duration_s, loop_period / 20)
    fine = np.interp(grid, t, i)
    # Average over each PWM period, two loop periods, to remove the ripple.
    kernel = 40
    smooth = np.convolve(fine, np.ones(kernel) / kernel, mode="same")
    rows = []
    for start, end, from_a, to_a in scenario.windows():
        size = to_a - from_a
        mask = (grid >= start) & (grid < end - loop_period)
        tt, ss = grid[mask] - start, smooth[mask]
        progress = (ss - from_a) / size
        t10 = tt[np.argmax(progress >= 0.1)] if np.any(progress >= 0.1) else math.nan
        t90 = tt[np.argmax(progress >= 0.9)] if np.any(progress >= 0.9) else math.nan
        overshoot = max(0.0, float(np.max(progress) - 1)) * 100
        settled = tt >= 0.7 * (end - start)
        steady = float(np.mean(ss[settled]))
        ripple = []
        pwm_period = 1 / scenario.pwm_hz
        for k in np.arange(start + 0.7 * (end - start), end - pwm_period, pwm_period):
            window = (grid >= k) & (grid < k + pwm_period)
            ripple.append(np.ptp(fine[window]))
        rows.append({
            "from_a": from_a,
            "to_a": to_a,
            "rise_time_us": (t90 - t10) * 1e6,
            "overshoot_pct": overshoot,
            "steady_state_error_pct": abs(steady - to_a) / abs(to_a) * 100,
            "ripple_a": float(np.mean(ripple)),
        })
    return rows


def run_benchmark(scenario=LoopScenario(), *, progress=None, keep_traces=False):
    """Run the gateware and float loops, free and locked; return the JSON-ready report.

    With ``keep_traces``, return ``(report, traces)``, ``traces`` mapping ``(rotor, model)`` to
    the simulated current traces.
    """
    traces = {}
    report = {"clk_hz": scenario.clk_hz, "loop_hz": 2 * scenario.pwm_hz,
              "pwm_hz": scenario.pwm_hz}
    steps = []
    for locked in (False, True):
        run = dataclasses.replace(scenario, locked=locked)
        gateware = simulate_gateware(run)
        reference = simulate_float(run)
        rotor = "locked" if locked else "free"
        traces[(rotor, "gateware")], traces[(rotor, "float")] = gateware, reference
        segment = gateware["segment_cycles"]
        # An EN/DIR bridge spans -V to +V with EN's on-time: one cycle is twice the voltage.
        lost = 1 if scenario.style == "en_dir" else 0
        report["duty_bits"] = math.log2(DITHER_SEGMENTS * segment) - lost
        report["duty_bits_per_segment"] = math.log2(segment) - lost
        report["duty_dither_segments"] = DITHER_SEGMENTS
        for rotor_row, float_row in zip(step_metrics(gateware, run), step_metrics(reference, run)):
            rotor_row["rotor"] = "locked" if locked else "free"
            rotor_row["float_model"] = {k: float_row[k] for k in
                                        ("rise_time_us", "overshoot_pct",
                                         "steady_state_error_pct", "ripple_a")}
            steps.append(rotor_row)
        if progress:
            progress(f"{'locked' if locked else 'free'} rotor: "
                     f"{len(gateware['samples'])} conversions")
    report["steps"] = steps
    report["gains"] = scenario.loop_gains
    report["dead_time_cycles"] = scenario.dead_time_cycles
    report["style"] = scenario.style
    return (report, traces) if keep_traces else report


def plot_steps(traces, scenario, path):
    """Plot the current step responses, gateware against the float model, as a PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, rotor in zip(axes, ("free", "locked")):
        for model, style in (("gateware", "-"), ("float", "--")):
            trace = traces[(rotor, model)]
            ax.plot(trace["t"] * 1e6, trace["i"], style, lw=0.8, label=model)
        reference = [(0.0, 0.0)] + list(scenario.steps) + [(scenario.duration_s, None)]
        for (t0, a), (t1, _) in zip(reference, reference[1:]):
            ax.hlines(a, t0 * 1e6, t1 * 1e6, colors="0.5", lw=0.8)
        ax.set_title(f"{rotor} rotor", fontsize=10)
        ax.set_ylabel("current (A)")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (µs)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def format_report(report):
    """Return the report as a text table."""
    lines = [f"current loop at {report['clk_hz'] / 1e6:g} MHz, {report['style']} bridge: loop "
             f"{report['loop_hz'] / 1e3:g} kHz, PWM {report['pwm_hz'] / 1e3:g} kHz "
             f"centre-aligned; duty resolution "
             f"{report['duty_bits_per_segment']:.1f} bits per segment, "
             f"{report['duty_bits']:.1f} bits over {report['duty_dither_segments']} dithered "
             f"segments",
             f"{'rotor':<7} {'step':>13} {'rise us':>8} {'overshoot%':>10} {'sse%':>6} "
             f"{'ripple A':>9}   float model: rise, overshoot%, sse%"]
    for row in report["steps"]:
        f = row["float_model"]
        lines.append(
            f"{row['rotor']:<7} {row['from_a']:>5.2f}->{row['to_a']:>5.2f} A "
            f"{row['rise_time_us']:>8.1f} {row['overshoot_pct']:>10.1f} "
            f"{row['steady_state_error_pct']:>6.2f} {row['ripple_a']:>9.4f}   "
            f"{f['rise_time_us']:.1f}, {f['overshoot_pct']:.1f}, {f['steady_state_error_pct']:.2f}")
    return "\n".join(lines)


def main(args):
    """Run the benchmark from the command line (``pocore bench current``)."""
    scenario = LoopScenario(style=args.style)
    report, traces = run_benchmark(scenario, progress=progress, keep_traces=True)
    if args.plot:
        plot_steps(traces, scenario, args.plot)
        progress(f"wrote {args.plot}")
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(format_report(report))
    return 0


def _arguments(parser):
    parser.add_argument("--json", action="store_true", help=JSON_HELP)
    parser.add_argument("--plot", type=output_file, metavar="FILE",
                        help="write the step responses as a PNG")
    parser.add_argument("--style", choices=BRIDGE_STYLES, default="complementary",
                        help="the bridge's style (default complementary)")


COMMAND = Command("current", "current-loop step responses against the motor model", _arguments,
                  main)
