"""``pocore console``: a live view of a running core over the host link.

The console is a second host: it reads the telemetry burst, the ``faults`` register and the PO's
energy source (``control``, with the stand-in that a core without that source charges) at every
refresh and shows them, in SI units, in the terminal (rich), with the optional blocks that the
core's ``features`` register names (read once, at the start). Keys clear the faults, set ``f2``
and the injected damper (in a core that has one). It talks to hardware through
:class:`~pocore.host.PyFtdiTransport` (``--ftdi URL``), or, with ``--sim``, to the closed-loop
simulation: the demo's contact through CXXRTL (:class:`~pocore.sim.closedloop.HapticLoop`, the
gateware PO/PC with the damper), whose own host renders the wall until a key sets ``f2`` by hand.

:class:`ConsoleSession` is the console without a terminal: :meth:`~ConsoleSession.refresh` takes
one reading, :meth:`~ConsoleSession.press` acts on one key. The terminal view, the headless run
(``--duration`` without a terminal) and the tests all drive it.

Keys
----
``c`` clear the faults; ``+`` and ``-`` step ``f2`` by :data:`F2_STEP_A`; ``0`` sets ``f2`` to 0;
``w`` gives ``f2`` back to the simulation's wall (``--sim`` only); ``d`` and ``D`` step the
damper's ``b_inj`` by :data:`B_INJ_STEP` up and down; ``m`` cycles its mode; ``p`` saves the plot
of the last ``--plot-seconds``; ``q`` quits.

While ``f2`` is set by hand the console writes it at every refresh, which keeps the core's
watchdog fed only if the refresh comes faster than ``watchdog_ms``: on hardware the console
writes ``watchdog_ms`` = :data:`WATCHDOG_MS` when it takes ``f2`` over (and says so).
"""

import collections
import contextlib
import dataclasses
import json
import sys
import time

from .._validate import check_real
from ..damping import DampingMode, damping_mode
from ..models.base import saturate
from ..top import FAULTS, STATUS
from ._command import (
    JSON_HELP,
    Command,
    non_negative_int,
    output_file,
    positive_float,
    positive_int,
)
from ._progress import stderr_log

__all__ = ["ConsoleSession", "Reading", "F2_STEP_A", "B_INJ_STEP", "WATCHDOG_MS", "render",
           "plot_history", "main", "COMMANDS"]

#: How far ``+`` and ``-`` move ``f2``, in amperes.
F2_STEP_A = 0.05
#: How far ``d`` and ``D`` move ``b_inj``, in N·m·s/rad.
B_INJ_STEP = 5e-4
#: The watchdog the console sets on hardware when it writes ``f2`` itself, in milliseconds.
WATCHDOG_MS = 250
#: The damper's modes in the order ``m`` cycles them.
_MODES = (DampingMode.OFF, DampingMode.ALWAYS, DampingMode.CONTACT)


@dataclasses.dataclass(frozen=True)
class Reading:
    """One refresh of the console, in SI units.

    Members
    -------
    t : float
        Seconds since the console started: wall-clock time on hardware, simulated time with
        ``--sim``.
    position : int
        Encoder position, in counts.
    velocity : float
        T-method velocity, in rad/s.
    current, iref, pc, damping : float
        Measured current, current reference, PC current and injected damping current, in A.
    po, dissipated : float
        Observed and dissipated energy, in mJ.
    vbus : float or None
        The supply, in volts (the ``vbus`` register); ``None`` for a core without the supply
        channel (its ``features`` register).
    faults, status : tuple of str
        The names of the bits set in ``faults`` and ``status``.
    source, charged : str
        The PO's energy source that ``control`` selects, and the one whose current the core
        charges: the same, or a stand-in in a core that lacks it
        (:meth:`~pocore.host.Device.energy_source`).
    f2 : float or None
        The ``f2`` the console writes, in A; ``None`` while the simulation's wall sets it.
    b_inj : float
        The damper's ``b_inj``, in N·m·s/rad, as the console last wrote it.
    mode : str
        The damper's mode, as the console last wrote it.
    """
    t: float
    position: int
    velocity: float
    current: float
    iref: float
    pc: float
    damping: float
    po: float
    dissipated: float
    vbus: float
    faults: tuple
    status: tuple
    source: str
    charged: str
    f2: float
    b_inj: float
    mode: str


class ConsoleSession:
    """The console's state and actions, without a terminal.

    Parameters
    ----------
    device : Device
        The host driver of the core (:class:`~pocore.host.Device`).
    loop : HapticLoop or None
        With a simulation, the loop that ``device`` talks into: each refresh first runs it for
        ``sim_step_s`` of simulated time, its own host rendering the wall unless the console
        has taken ``f2`` over. ``None`` on hardware.
    sim_step_s : float
        Simulated time per refresh, in seconds. Default 0.5 ms.
    history_s : float
        How much history :meth:`history` keeps, in seconds (simulated with a loop). Default 2.
    figure : str or path-like
        Where ``p`` saves the plot of :meth:`history`. Default ``"pocore-console.png"``.
    clock : callable
        The wall clock, in seconds (for tests). Default :func:`time.monotonic`.

    Raises
    ------
    ValueError
        If ``sim_step_s`` or ``history_s`` is not positive.
    """
    def __init__(self, device, *, loop=None, sim_step_s=5e-4, history_s=2.0,
                 figure="pocore-console.png", clock=time.monotonic):
        self.device = device
        self.loop = loop
        self.sim_step_s = check_real("Simulation step", sim_step_s, positive=True)
        self.history_s = check_real("History", history_s, positive=True)
        self.figure = figure
        self._clock = clock
        self._start = clock()
        self.f2 = None
        self.b_inj = 0.0
        self.mode = DampingMode.CONTACT
        self.refreshes = 0
        self.message = ""
        self._history = collections.deque()
        #: The optional blocks of the core, read once from its ``features`` register.
        self.features = device.features()
        if loop is not None:
            scenario = loop.scenario
            self.b_inj, self.mode = scenario.b_inj, damping_mode(scenario.damping_mode)

    def _now(self):
        if self.loop is not None:
            return self.loop.periods * self.loop.period_s
        return self._clock() - self._start

    def refresh(self):
        """Run the simulation one step (with ``--sim``), write ``f2`` if the console holds it,
        read the telemetry and the faults; return the :class:`Reading`."""
        if self.loop is not None:
            self.loop.advance(max(1, round(self.sim_step_s / self.loop.period_s)))
        if self.f2 is not None:
            self._write_f2()
        telemetry = self.device.telemetry()
        faults = self.device.read("faults")
        source, charged = self.device.energy_source(self.features)
        config = self.device.config
        vbus = None
        if "supply_channel" in self.features:
            vbus = self.device.read("vbus") * config.vbus_lsb_v
        count_rad = config.count_rad
        reading = Reading(
            t=self._now(), position=telemetry.position, velocity=telemetry.velocity * count_rad,
            current=telemetry.current, iref=telemetry.iref, pc=telemetry.pc,
            damping=telemetry.damping, po=telemetry.po * 1e3,
            dissipated=telemetry.dissipated * 1e3,
            vbus=vbus,
            faults=FAULTS.names(faults),
            status=STATUS.names(telemetry.status), source=source, charged=charged,
            f2=self.f2, b_inj=self.b_inj,
            mode=self.mode.name.lower())
        self.refreshes += 1
        self._history.append(reading)
        while self._history and self._history[0].t < reading.t - self.history_s:
            self._history.popleft()
        return reading

    def history(self):
        """Return the readings of the last ``history_s`` seconds, oldest first."""
        return list(self._history)

    def save_plot(self):
        """Plot :meth:`history` into :attr:`figure` (:func:`plot_history`)."""
        plot_history(self.history(), self.figure)

    def _write_f2(self):
        lsb = self.device.current_lsb
        self.device.write("f2", saturate(round(self.f2 / lsb), 16))

    def _take_f2(self):
        if self.f2 is not None:
            return
        self.f2 = 0.0
        if self.loop is not None:
            self.loop.host_stalled = True
        else:
            self.device.write("watchdog_ms", WATCHDOG_MS)
            self.message = f"f2 by hand: watchdog set to {WATCHDOG_MS} ms; "

    def press(self, key):
        """Act on one key (see the module); return ``False`` for ``q``, else ``True``.

        Raises
        ------
        ValueError
            For a key the console does not know.
        """
        self.message = ""
        if key == "q":
            return False
        if key == "c":
            self.device.write("faults", 0xFF)
            self.message = "faults cleared"
        elif key in ("+", "-", "0"):
            self._take_f2()
            self.f2 = 0.0 if key == "0" else self.f2 + (F2_STEP_A if key == "+" else -F2_STEP_A)
            self._write_f2()
            self.message += f"f2 = {self.f2:+.3f} A"
        elif key == "w":
            if self.loop is None:
                self.message = "no simulated wall on hardware"
            else:
                self.f2 = None
                self.loop.host_stalled = False
                self.message = "f2 from the wall"
        elif key in ("d", "D", "m") and "damping" not in self.features:
            self.message = "this core has no damper"
        elif key in ("d", "D"):
            self.b_inj = max(0.0, self.b_inj + (B_INJ_STEP if key == "d" else -B_INJ_STEP))
            self.device.set_damping(self.b_inj, self.mode)
            self.message = f"b_inj = {self.b_inj:g} N·m·s/rad"
        elif key == "m":
            self.mode = _MODES[(_MODES.index(self.mode) + 1) % len(_MODES)]
            self.device.set_damping(self.b_inj, self.mode)
            self.message = f"damping mode {self.mode.name.lower()}"
        elif key == "p":
            self.save_plot()
            self.message = f"plot saved to {self.figure}"
        else:
            raise ValueError(f"Unknown key {key!r}: the keys are c + - 0 w d D m p q")
        return True


def render(reading, *, rate_hz=None, message="", features=None):
    """Return the terminal view of one :class:`Reading` (a rich ``Table``), with the core's
    optional blocks (:attr:`ConsoleSession.features`) if ``features`` is given."""
    from rich.table import Table

    table = Table(title="pocore console", show_header=False, min_width=46)
    table.add_column(justify="right", style="bold")
    table.add_column(justify="left")
    rows = [
        ("time", f"{reading.t:10.4f} s"),
        ("position", f"{reading.position:10d} counts"),
        ("velocity", f"{reading.velocity:+10.3f} rad/s"),
        ("current", f"{reading.current:+10.3f} A"),
        ("iref", f"{reading.iref:+10.3f} A"),
        ("PC", f"{reading.pc:+10.3f} A"),
        ("damping", f"{reading.damping:+10.3f} A"),
        ("PO", f"{reading.po:+10.4f} mJ"),
        ("dissipated", f"{reading.dissipated:+10.4f} mJ"),
        ("PO source", reading.source if reading.charged == reading.source else
         f"{reading.source}, charged as {reading.charged}: the core has no {reading.source} "
         f"source"),
        ("vbus", "no supply channel" if reading.vbus is None else f"{reading.vbus:10.2f} V"),
        ("faults", ", ".join(reading.faults) or "none"),
        ("status", ", ".join(reading.status) or "-"),
        ("f2", "the wall's" if reading.f2 is None else f"{reading.f2:+10.3f} A"),
        ("damper", f"{reading.b_inj:g} N·m·s/rad, {reading.mode}"),
    ]
    if features is not None:
        rows.append(("core", ", ".join(features) or "no optional blocks"))
    if rate_hz is not None:
        rows.append(("refresh", f"{rate_hz:6.1f} Hz"))
    for name, value in rows:
        table.add_row(name, value)
    table.caption = message or "keys: c clear, + - 0 f2, w wall, d D b_inj, m mode, p plot, q quit"
    return table


def plot_history(readings, path):
    """Plot the position, the currents and the energies of ``readings`` into ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r.t for r in readings]
    figure, (top, middle, bottom) = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    top.plot(t, [r.position for r in readings])
    top.set_ylabel("position (counts)")
    for name in ("current", "iref", "pc", "damping"):
        middle.plot(t, [getattr(r, name) for r in readings], label=name)
    middle.set_ylabel("current (A)")
    middle.legend(loc="upper right")
    bottom.plot(t, [r.po for r in readings], label="PO")
    bottom.plot(t, [r.dissipated for r in readings], label="dissipated")
    bottom.set_ylabel("energy (mJ)")
    bottom.set_xlabel("time (s)")
    bottom.legend(loc="upper right")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


class _Keys:
    """Single keys from a terminal's standard input, without waiting (cbreak mode)."""

    def __enter__(self):
        import termios
        import tty
        self._fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)
        return self

    def read(self):
        """Return the keys typed since the last call. They are read from the descriptor, not
        through ``sys.stdin``, whose buffer would keep a second key out of ``select``'s sight
        until a third arrived."""
        import os
        import select
        data = b""
        while select.select([self._fd], [], [], 0)[0]:
            data += os.read(self._fd, 64)
        return list(data.decode(errors="replace"))

    def __exit__(self, *exc):
        import termios
        termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)


def _session(args):
    from ..host import Device
    if args.sim:
        # The simulation is the demo's core, of one axis: an axis asked for would be ignored.
        if args.axes is not None or args.axis is not None:
            raise SystemExit("pocore console: --axes and --axis are for --ftdi; --sim runs the "
                             "demo's core of one axis")
        from ..sim.closedloop import HapticLoop
        from .demo import DEMO_SCENARIO, compile_loop_cores
        compile_loop_cores([DEMO_SCENARIO], log=stderr_log())
        loop = HapticLoop(DEMO_SCENARIO, "gateware+damping")
        loop.configure()
        return ConsoleSession(loop.device, loop=loop, sim_step_s=args.sim_step_ms * 1e-3,
                              history_s=args.plot_seconds, figure=args.figure)
    from ..host import PyFtdiTransport
    from ..regs import MAX_AXES
    args.axes = 1 if args.axes is None else args.axes
    args.axis = 0 if args.axis is None else args.axis
    # Checked before the adapter is opened, so that a typo costs no USB round.
    if not 1 <= args.axes <= MAX_AXES:
        raise SystemExit(f"pocore console: --axes must be from 1 to {MAX_AXES}, not {args.axes}")
    if not 0 <= args.axis < args.axes:
        raise SystemExit(f"pocore console: --axis must be from 0 to {args.axes - 1}, not "
                         f"{args.axis}")
    try:
        transport = PyFtdiTransport(args.ftdi, frequency=args.sclk_hz)
    except ImportError as error:
        raise SystemExit(f"pocore console: --ftdi needs pyftdi (pip install 'pocore[ftdi]'): "
                         f"{error}") from None
    device = Device(transport, axes=args.axes).on_axis(args.axis)
    try:
        return ConsoleSession(device, history_s=args.plot_seconds, figure=args.figure)
    except ValueError as error:         # a core older than its features register
        raise SystemExit(f"pocore console: {error}") from None


def _arguments(parser):
    target = parser.add_mutually_exclusive_group(required=True)
    target.add_argument("--sim", action="store_true",
                        help="watch the closed-loop simulation of the demo's contact (CXXRTL)")
    target.add_argument("--ftdi", metavar="URL",
                        help="watch a core on hardware through pyftdi, e.g. ftdi://ftdi:232h/1")
    parser.add_argument("--sclk-hz", type=positive_float, default=1e6, metavar="HZ",
                        help="SPI clock on hardware, in Hz (default 1 MHz)")
    parser.add_argument("--axes", type=positive_int, default=None, metavar="N",
                        help="with --ftdi: the core's axes (default 1)")
    parser.add_argument("--axis", type=non_negative_int, default=None, metavar="K",
                        help="with --ftdi: the axis to watch and drive (default 0)")
    parser.add_argument("--sim-step-ms", type=positive_float, default=0.5, metavar="MS",
                        help="simulated time per refresh with --sim, in ms (default 0.5)")
    parser.add_argument("--duration", type=positive_float, default=None, metavar="S",
                        help="stop after this many seconds of wall-clock time")
    parser.add_argument("--rate-hz", type=positive_float, default=50.0, metavar="HZ",
                        help="the most refreshes per second (default 50)")
    parser.add_argument("--plot-seconds", type=positive_float, default=2.0, metavar="S",
                        help="seconds of history that the plot shows (default 2)")
    parser.add_argument("--figure", type=output_file, default="pocore-console.png", metavar="FILE",
                        help="where p and the end of the run save the plot")
    parser.add_argument("--json", action="store_true",
                        help=JSON_HELP + " (refreshes and rate) at the end, with no live view")


def _run(args):
    for name in ("sim_step_ms", "rate_hz", "plot_seconds"):
        check_real(name.replace("_", " ").capitalize(), getattr(args, name), positive=True)
    session = _session(args)
    interactive = sys.stdin.isatty() and sys.stdout.isatty() and not args.json
    if not interactive and args.duration is None:
        print("pocore console: without a terminal, give --duration", file=sys.stderr)
        return 2
    period = 1 / args.rate_hz
    start = time.monotonic()

    def finished():
        return args.duration is not None and time.monotonic() - start >= args.duration

    reading = None
    with contextlib.ExitStack() as stack:
        keys = live = None
        if interactive:
            try:
                from rich.live import Live
            except ImportError as error:
                raise SystemExit(f"pocore console: the live view needs rich (pip install "
                                 f"'pocore[console]'): {error}") from None
            keys = stack.enter_context(_Keys())
            live = stack.enter_context(Live(auto_refresh=False))
        running = True
        while running and not finished():
            began = time.monotonic()
            reading = session.refresh()
            for key in keys.read() if keys else ():
                try:
                    running = session.press(key) and running
                except ValueError as error:
                    session.message = str(error)
            if live:
                rate = session.refreshes / max(time.monotonic() - start, 1e-9)
                live.update(render(reading, rate_hz=rate, message=session.message,
                                   features=session.features),
                            refresh=True)
            time.sleep(max(0.0, period - (time.monotonic() - began)))
    elapsed = time.monotonic() - start
    if session.history():
        session.save_plot()
    report = {"features": list(session.features), "refreshes": session.refreshes,
              "wall_s": elapsed,
              "rate_hz": session.refreshes / elapsed if elapsed > 0 else 0.0,
              "last": dataclasses.asdict(reading) if reading else None, "figure": args.figure}
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"pocore console: {report['refreshes']} refreshes in {elapsed:.1f} s, "
              f"{report['rate_hz']:.1f} Hz; plot in {args.figure}", file=sys.stderr)
    return 0


def main(argv=None):
    """Run ``pocore console`` with ``argv``."""
    import argparse
    parser = argparse.ArgumentParser(prog="pocore console", description=__doc__.splitlines()[0])
    _arguments(parser)
    return _run(parser.parse_args(argv))


COMMANDS = [Command("console", "a live view of a core, on hardware or in the simulation",
                    _arguments, _run)]
