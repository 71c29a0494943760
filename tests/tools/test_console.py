# amaranth: UnusedElaboratable=no
"""The console, headless, against the closed-loop simulation."""

import dataclasses
import json

import pytest
from rich.console import Console

from helpers import ModelTransport, sim_device
from pocore.config import DEFAULT_CONFIG
from pocore.damping import DampingMode
from pocore.sim.closedloop import HapticLoop
from pocore.tools import cli
from pocore.tools.console import F2_STEP_A, ConsoleSession, Reading, plot_history, render
from pocore.tools.demo import DEMO_SCENARIO


@pytest.fixture
def session():
    loop = HapticLoop(DEMO_SCENARIO, "gateware+damping")
    loop.configure()
    return ConsoleSession(loop.device, loop=loop, sim_step_s=5e-4, history_s=0.004)


def test_refresh_reads_the_running_core(session):
    readings = [session.refresh() for _ in range(12)]
    # Each refresh runs the simulation 0.5 ms (100 loop periods of 5 µs), and its own frames
    # (the telemetry burst, the faults, and the supply in a core that has it) take simulated
    # time too, under 0.2 ms.
    steps = [b.t - a.t for a, b in zip(readings, readings[1:])]
    assert all(5e-4 <= step < 7e-4 for step in steps), steps
    assert all(r.faults == () and r.f2 is None for r in readings)
    # The demo's core has no supply channel, as its features register says: no vbus.
    assert session.features == ("m_method", "mean_source", "damping", "differential_encoder")
    assert readings[-1].vbus is None and readings[-1].mode == "contact"
    # The demo's loop selects the mean source, which its core has.
    assert (readings[-1].source, readings[-1].charged) == ("mean", "mean")
    # The history keeps the last 4 ms.
    kept = [r.t for r in readings if r.t >= readings[-1].t - 0.004]
    assert [r.t for r in session.history()] == kept and len(kept) < len(readings)


def test_refresh_reads_the_supply_of_a_core_that_has_the_channel():
    loop = HapticLoop(DEMO_SCENARIO, "gateware+damping", supply_channel=True)
    loop.configure()
    session = ConsoleSession(loop.device, loop=loop, sim_step_s=5e-4)
    lsb = loop.device.config.vbus_lsb_v
    assert session.refresh().vbus == pytest.approx(12.0, abs=lsb)
    loop.supply = 10.0                                 # above uv_level: read, no fault
    session.refresh()
    reading = session.refresh()
    assert reading.vbus == pytest.approx(10.0, abs=lsb) and reading.faults == ()


def test_keys_set_f2_clear_faults_and_set_the_damper(session):
    session.refresh()
    assert session.press("+") and session.press("+")
    assert session.loop.host_stalled                  # the wall's host gave f2 up
    for _ in range(4):
        reading = session.refresh()
    assert reading.f2 == pytest.approx(2 * F2_STEP_A)
    lsb = session.device.current_lsb
    assert session.device.read("f2") == round(2 * F2_STEP_A / lsb)
    # A cut encoder pair shows as a fault until the host clears it.
    session.loop.inject("encoder_a_open")
    assert "encoder_line" in session.refresh().faults
    session.loop.inject("encoder_a_open", False)
    assert "encoder_line" in session.refresh().faults        # sticky
    session.press("c")
    assert session.refresh().faults == ()
    # The damper: b_inj up one step, then the mode cycled from contact to off.
    b_inj = session.b_inj
    session.press("d")
    assert session.device.read("b_inj") == session.device.b_inj_from_si(b_inj + 5e-4)
    session.press("m")
    assert session.device.read("damping_mode") == DampingMode.OFF.value
    session.press("w")
    assert not session.loop.host_stalled and session.refresh().f2 is None
    assert session.press("q") is False
    with pytest.raises(ValueError, match=r"^Unknown key 'x': the keys are c \+ - 0 w d D m p q$"):
        session.press("x")


class _BareCore:
    """A host driver of a core with no optional block: it reads no register but ``features``,
    and records any other call."""
    config = DEFAULT_CONFIG
    current_lsb = DEFAULT_CONFIG.current_lsb

    def __init__(self):
        self.calls = []

    def features(self):
        return ()

    def energy_source(self, features):
        return "mean", "reference"

    def __getattr__(self, name):
        return lambda *args, **kwargs: self.calls.append(name)


def test_a_core_without_a_damper_refuses_its_keys():
    device = _BareCore()
    session = ConsoleSession(device)
    for key in "dDm":
        assert session.press(key) and session.message == "this core has no damper"
    assert device.calls == [] and session.b_inj == 0.0
    console = Console(record=True, width=80)
    reading = Reading(t=0.0, position=0, velocity=0.0, current=0.0, iref=0.0, pc=0.0,
                      damping=0.0, po=0.0, dissipated=0.0, vbus=None, faults=(), status=(),
                      source="mean", charged="reference", f2=None, b_inj=0.0, mode="contact")
    console.print(render(reading, features=session.features))
    text = console.export_text()
    assert "no optional blocks" in text
    assert "mean, charged as reference: the core has no mean source" in text


def test_view_and_plot(session, tmp_path):
    for _ in range(3):
        session.refresh()
    session.loop.inject("encoder_a_open")
    reading = dataclasses.replace(session.refresh(), f2=0.1)
    console = Console(record=True, width=80)
    console.print(render(reading, rate_hz=31.5, features=session.features))
    text = console.export_text()
    for expected in ("position", "encoder_line", "+0.100 A", "31.5 Hz", "no supply channel",
                     "mean_source, damping"):
        assert expected in text
    console = Console(record=True, width=80)
    console.print(render(dataclasses.replace(reading, vbus=1354 * 3.3 / 4096 * 11)))
    assert "12.00 V" in console.export_text()        # 1354 codes of 8.86 mV
    path = tmp_path / "console.png"
    plot_history(session.history(), path)
    assert path.stat().st_size > 10_000
    session.figure = tmp_path / "p.png"
    assert session.press("p") and session.message == f"plot saved to {session.figure}"
    assert session.figure.stat().st_size > 10_000


def test_headless_command(tmp_path, capsys):
    figure = tmp_path / "console.png"
    assert cli.main(["console", "--sim", "--duration", "1", "--json",
                     "--figure", str(figure)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["refreshes"] > 1 and report["last"]["faults"] == []
    assert "damping" in report["features"]
    assert figure.exists()


def test_without_a_terminal_it_needs_a_duration(capsys):
    assert cli.main(["console", "--sim"]) == 2
    assert "without a terminal, give --duration" in capsys.readouterr().err


def test_on_a_core_without_a_simulated_loop_it_feeds_the_watchdog():
    # As on hardware: a Device over a simulated Top's SPI pins, the console's own clock.
    device, _ = sim_device()
    times = iter([10.0, 10.25, 10.5])
    session = ConsoleSession(device, clock=lambda: next(times))
    assert session.refresh().t == 0.25                   # from the console's start
    session.press("+")
    assert "watchdog set to 250 ms" in session.message
    assert device.read("watchdog_ms") == 250
    reading = session.refresh()
    assert reading.t == 0.5 and reading.f2 == pytest.approx(F2_STEP_A)
    session.press("w")
    assert session.message == "no simulated wall on hardware"


def test_on_hardware_a_core_older_than_its_features_register_is_named(monkeypatch):
    # A core built before the register reads its address as unmapped: 0xffff.
    import pocore.host
    from pocore import regs
    from pocore.models import RegisterFileModel
    from pocore.top import register_map
    model = RegisterFileModel(regs.RegisterFile(register_map()))
    model.banks[0]["features"] = 0xFFFF
    monkeypatch.setattr(pocore.host, "PyFtdiTransport",
                        lambda url, *, frequency: ModelTransport(model))
    with pytest.raises(SystemExit, match=r"^pocore console: The core's features register reads "
                                         r"0xffff, with bits that name no block"):
        cli.main(["console", "--ftdi", "ftdi://old/1", "--duration", "1", "--json"])


def test_console_checks_the_axis_before_opening_the_adapter(capsys):
    from pocore.tools import cli
    with pytest.raises(SystemExit, match=r"^pocore console: --axis must be from 0 to 1, not 2$"):
        cli.main(["console", "--ftdi", "ftdi://nowhere/1", "--axes", "2", "--axis", "2"])
    with pytest.raises(SystemExit, match=r"^pocore console: --axes must be from 1 to 15, not 16$"):
        cli.main(["console", "--ftdi", "ftdi://nowhere/1", "--axes", "16"])
    with pytest.raises(SystemExit):
        cli.main(["console", "--ftdi", "ftdi://nowhere/1", "--axes", "0"])
    assert "argument --axes: must be at least 1: '0'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["console", "--ftdi", "ftdi://nowhere/1", "--axis", "-1"])
    assert "argument --axis: must be at least 0: '-1'" in capsys.readouterr().err


def test_console_refuses_an_axis_for_the_simulation():
    from pocore.tools import cli
    # Refused before the core is compiled, so the test compiles nothing.
    with pytest.raises(SystemExit, match=r"^pocore console: --axes and --axis are for --ftdi; "
                                         r"--sim runs the demo's core of one axis$"):
        cli.main(["console", "--sim", "--axis", "0"])
