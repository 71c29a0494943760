# amaranth: UnusedElaboratable=no
"""Board files and bitstream builds (the yowasp toolchains are pip dependencies)."""

import json
import os
import re
import time

import pytest

from pocore import _toolchain
from pocore.boards import BOARD_BRIDGE_STYLES, BOARDS, board_module
from pocore.boards.icebreaker import ICEBreakerCore, pll_parameters
from pocore.boards.ulx3s import ULX3SCore
from pocore.examples import velocity_brake
from pocore.tools import build as build_module
from pocore.tools.build import PlacementError, build, build_design, build_step, format_report


def test_pll_makes_24_mhz_as_icepll_does():
    # icepll -i 12 -o 24: DIVR 0, DIVF 63, DIVQ 5, FILTER_RANGE 1 (VCO 768 MHz).
    assert pll_parameters(24_000_000) == {"DIVR": 0, "DIVF": 63, "DIVQ": 5, "FILTER_RANGE": 1}
    for clk_hz in (30_000_000, 36_000_000, 48_000_000):
        p = pll_parameters(clk_hz)
        assert 12e6 / (p["DIVR"] + 1) * (p["DIVF"] + 1) / 2 ** p["DIVQ"] == clk_hz


def test_pll_rejects_a_clock_it_cannot_make():
    with pytest.raises(ValueError, match=r"^The iCE40 PLL cannot make exactly 24000001 Hz "
                                         r"from 12000000 Hz$"):
        ICEBreakerCore(clk_hz=24_000_001)


def test_bad_board_and_clock():
    with pytest.raises(ValueError, match=r"^Unknown board 'arty'; the boards are "
                                         r"icebreaker, ulx3s$"):
        board_module("arty")
    with pytest.raises(ValueError, match=r"^The ULX3S build runs at 25000000 Hz \(the "
                                         r"oscillator\), not 24000000 Hz$"):
        ULX3SCore(clk_hz=24_000_000)


@pytest.mark.parametrize("board", list(BOARDS))
@pytest.mark.parametrize("style", BOARD_BRIDGE_STYLES)
def test_board_pins(board, style):
    # Every Top pin reaches a constrained package pin, and the PLL is instantiated on the
    # iCEBreaker.
    module = board_module(board)
    platform = module.PLATFORM()
    platform.add_resources(module.RESOURCES)
    design = module.design(bridge_style=style)
    plan = platform.prepare(design, name="top")
    assert design.top.features == {"icebreaker": ("damping",),
                                   "ulx3s": ("m_method", "mt_method", "mean_source",
                                             "damping")}[board]
    constraints = next(text for name, text in plan.files.items()
                       if name.endswith((".pcf", ".lpf")))
    bridge = {"en_dir": ("hb5_0__dir", "hb5_0__en"),
              "complementary": ("gates_0__ah", "gates_0__al", "gates_0__bh", "gates_0__bl")}
    for resource in ("hb5_0__sa", "hb5_0__sb", "current_adc_0__cs",
                     "current_adc_0__sdo", "current_adc_0__sclk", "host_spi_0__cs_n",
                     "host_spi_0__copi", "host_spi_0__cipo", "host_spi_0__sclk") + bridge[style]:
        assert resource in constraints
    if style == "en_dir":
        assert "gates_0__ah" not in constraints
    if board == "icebreaker":
        assert "SB_PLL40_PAD" in plan.files["top.il"]


# An odd count (3: the last ADC has one channel in use) and the most the ULX3S has pins for.
@pytest.mark.parametrize("board, axes", [("icebreaker", 2), ("ulx3s", 2), ("ulx3s", 3),
                                         ("ulx3s", 8)])
def test_board_pins_of_several_axes(board, axes):
    # Every axis's bridge and encoder reach pins of their own, an ADC serves each two axes
    # (D1 the odd one's current), and no package pin is used twice.
    module = board_module(board)
    platform = module.PLATFORM()
    platform.add_resources(module.resources(axes))
    design = module.design(axes=axes)
    plan = platform.prepare(design, name="top")
    assert design.top.axes == axes
    constraints = next(text for name, text in plan.files.items()
                       if name.endswith((".pcf", ".lpf")))
    for axis in range(axes):
        for subsignal in ("dir", "en", "sa", "sb"):
            assert f"hb5_{axis}__{subsignal}" in constraints
    for pair in range((axes + 1) // 2):
        for subsignal in ("cs", "sclk", "sdo"):
            assert f"current_adc_{pair}__{subsignal}" in constraints
        assert (f"current_adc_{pair}__sdo1" in constraints) == (2 * pair + 1 < axes)
    assert "gates_0" not in constraints and f"hb5_{axes}__" not in constraints
    # One constraint line per pin, each on a package pin of its own.
    located = re.findall(r"(?:set_io|LOCATE COMP) \"?((?:hb5|current_adc|host_spi)_\w+)\"? "
                         r"(?:SITE )?\"?(\w+)\"?", constraints)
    sites = [site for _, site in located]
    assert len(sites) == len(set(sites)) == 4 * axes + 4 + 4 * ((axes + 1) // 2) - (axes % 2)


def test_board_axes_are_checked():
    with pytest.raises(ValueError, match=r"^The iCEBreaker has pins for 1 to 2 axes, not 3$"):
        ICEBreakerCore(axes=3)
    with pytest.raises(ValueError, match=r"^The ULX3S has pins for 1 to 8 axes, not 9$"):
        board_module("ulx3s").resources(9)
    with pytest.raises(ValueError, match=r"^The ULX3S build of 2 axes has pins for the "
                                         r"'en_dir' bridge style only, not 'complementary'$"):
        ULX3SCore(axes=2, bridge_style="complementary")


def test_boards_refuse_a_bridge_style_without_pins():
    with pytest.raises(ValueError, match=r"^The ULX3S build has pins for the 'en_dir' and "
                                         r"'complementary' bridge styles, not 'in_in'$"):
        ULX3SCore(bridge_style="in_in")


def test_report_table():
    report = {"board": "icebreaker", "device": "iCE40UP5K", "clk_mhz": 24.0, "fmax_mhz": 30.0,
              "logic_used": 2640, "logic_total": 5280, "dsp_used": 4, "dsp_total": 8,
              "ff_used": 1000, "ram_used": 0, "ram_total": 30, "timing_met": True,
              "bitstream": "build/top.bin"}
    table = format_report(report)
    assert "logic cells  2640 / 5280 (50 %)" in table
    assert "axes" not in table
    table = format_report({**report, "axes": 2, "features": ["mt_method", "damping"]})
    assert "axes         2" in table and "features     mt_method, damping" in table
    assert "30.0 MHz against 24.0 MHz (met, slack 20 % of the period)" in table
    assert "critical path" not in table
    path = {"from": "top.a_FF", "to": "top.b_FF", "logic_ns": 3.07, "routing_ns": 11.39,
            "longest_net": "top.n", "longest_net_ns": 7.14}
    table = format_report({**report, "critical_path": path})
    assert ("critical path  top.a_FF to top.b_FF: 3.07 ns in cells, 11.39 ns in routing (its "
            "longest net 7.14 ns)") in table
    assert "seed" not in table and "seed" not in format_report({**report, "seed": None})
    assert "placement seed  0" in format_report({**report, "seed": 0})


def _step(kind, delay, cell, to_cell=None, net=None):
    step = {"type": kind, "delay": delay, "from": {"cell": cell, "port": "Q", "loc": [1, 1]},
            "to": {"cell": to_cell or cell, "port": "D", "loc": [2, 2]}}
    return {**step, "net": net} if net else step


def test_critical_path_of_the_slowest_clock():
    from pocore.tools.build import _critical_path
    # nextpnr's JSON report: two clocks, a path of each and a cross-domain one; the slower
    # clock's path is the one reported, its cells' and routing's delays summed.
    slow = [_step("clk-to-q", 0.5, "top.x.q"), _step("routing", 4.0, "top.x.q", "top.l", "n1"),
            _step("logic", 0.25, "top.l"), _step("routing", 1.5, "top.l", "top.y.d", "n2"),
            _step("setup", 0.4, "top.y.d")]
    fast = [_step("clk-to-q", 0.5, "top.f"), _step("setup", 0.4, "top.g")]
    report = {
        "fmax": {"fast_clk": {"achieved": 400.0}, "slow_clk": {"achieved": 150.0}},
        "critical_paths": [
            {"from": "posedge fast_clk", "to": "posedge fast_clk", "path": fast},
            {"from": "<async>", "to": "posedge slow_clk", "path": fast},
            {"from": "posedge slow_clk", "to": "posedge slow_clk", "path": slow},
        ],
    }
    assert _critical_path(report) == {
        "from": "top.x.q", "to": "top.y.d", "logic_ns": 1.15, "routing_ns": 5.5,
        "longest_net": "n1", "longest_net_ns": 4.0}
    # No path within the slowest clock's domain: nothing to report.
    others = report["critical_paths"][:2]
    assert _critical_path({"fmax": report["fmax"], "critical_paths": others}) is None
    assert _critical_path({"fmax": {}, "critical_paths": []}) is None


def check_report(report, board, device):
    assert report["board"] == board and report["device"] == device
    assert 0 < report["logic_used"] <= report["logic_total"]
    assert 0 < report["ff_used"] and report["fmax_mhz"] > 0
    # The critical path's delays add up to the period at Fmax (nextpnr's rounding and clock
    # skew aside), and its longest net is one of its routes.
    path = report["critical_path"]
    total = path["logic_ns"] + path["routing_ns"]
    assert 0.95 < total * report["fmax_mhz"] / 1e3 < 1.05
    assert 0 < path["longest_net_ns"] <= path["routing_ns"] and path["from"] and path["to"]
    assert os.path.getsize(report["bitstream"]) > 100_000


@pytest.mark.slow
def test_ulx3s_builds(tmp_path):
    report = build("ulx3s", build_dir=str(tmp_path / "ulx3s"))
    check_report(report, "ulx3s", "LFE5U-85F")
    assert report["dsp_used"] >= 1
    assert report["axes"] == 1
    assert report["features"] == ["m_method", "mt_method", "mean_source", "damping"]


@pytest.mark.slow
def test_icebreaker_builds(tmp_path, monkeypatch):
    # It says where it builds, then every heartbeat what it does: synthesis, then place and
    # route. The heartbeat is 1 s here, for on a fast hour the synthesis is over within 15 s.
    monkeypatch.setattr(_toolchain, "HEARTBEAT_S", 1.0)
    messages = []
    build_dir = str(tmp_path / "icebreaker")
    report = build("icebreaker", build_dir=build_dir, log=messages.append)
    check_report(report, "icebreaker", "iCE40UP5K")
    assert report["axes"] == 1 and report["features"] == ["damping"]
    assert messages[0] == f"icebreaker: building in {build_dir} with the yowasp tools"
    steps = [re.fullmatch(r"icebreaker: (.*), \d+ s", message).group(1)
             for message in messages[1:]]
    assert "yosys is synthesizing" in steps and "nextpnr is placing and routing" in steps
    assert steps.index("yosys is synthesizing") < steps.index("nextpnr is placing and routing")


def test_build_step_is_the_latest_log_written_since_the_start(tmp_path):
    # A log left by an earlier build in the same directory does not count.
    rpt, tim = tmp_path / "top.rpt", tmp_path / "top.tim"
    tim.write_text("an earlier build's")
    os.utime(tim, (1000, 1000))
    assert build_step(str(tmp_path), "top", since=2000) is None
    rpt.write_text("")
    os.utime(rpt, (2000, 2000))
    assert build_step(str(tmp_path), "top", since=2000) == "yosys is synthesizing"
    os.utime(tim, (2500, 2500))
    assert build_step(str(tmp_path), "top", since=2000) == "nextpnr is placing and routing"


def test_a_build_describes_its_progress(tmp_path):
    # What the heartbeat says while Amaranth writes the design, before any tool's log.
    since = time.time()
    describe = build_module._describe_progress(str(tmp_path), "top", "board", since)
    assert [describe(seconds) for seconds in (15.2, 30.0)] == [
        "board: Amaranth is writing the design, 15 s",
        "board: Amaranth is writing the design, 30 s"]
    (tmp_path / "top.rpt").write_text("")
    os.utime(tmp_path / "top.rpt", (since + 1, since + 1))   # the file system's clock is coarse
    assert describe(45.0) == "board: yosys is synthesizing, 45 s"


@pytest.mark.slow
def test_example_builds_for_the_icebreaker(tmp_path):
    # The example user design through plain amaranth-boards, with the yowasp tools.
    from amaranth_boards.icebreaker import ICEBreakerPlatform
    platform = ICEBreakerPlatform()
    report = build_design(platform, velocity_brake.ICEBreakerBrake(),
                          clk_hz=platform.default_clk_frequency,
                          build_dir=str(tmp_path / "example"), label="example")
    check_report(report, "example", "iCE40UP5K")


def test_a_build_that_overfills_the_device_says_by_how_much(tmp_path):
    from pocore.tools.build import ToolchainError, _failure
    log = tmp_path / "top.tim"
    log.write_text("Info: Device utilisation:\n"
                   "Info: \t         ICESTORM_LC:   10015/   5280   189%\n"
                   "Info: \t        ICESTORM_RAM:       3/     30    10%\n")
    assert _failure(str(log), None) == \
        ("the design needs 10015 ICESTORM_LC of the 5280 the device has", ToolchainError)
    assert _failure(str(tmp_path / "missing.tim"), None)[0] is None


def test_a_build_that_finds_no_placement_says_so_and_names_the_seed(tmp_path):
    # nextpnr's log when a design that fits the counts cannot be placed (the iCEBreaker's core
    # at seed 3 on 2026-12-22), and a log that says neither that nor an overflow.
    from pocore.tools.build import ToolchainError, _failure
    log = tmp_path / "top.tim"
    log.write_text("Info: Device utilisation:\n"
                   "Info: \t         ICESTORM_LC:    5198/   5280    98%\n"
                   "Info: \t        ICESTORM_RAM:       3/     30    10%\n"
                   "ERROR: Unable to find legal placement for all cells, design is probably at "
                   "utilisation limit.\n")
    assert _failure(str(log), 3)[0] == (
        "nextpnr found no legal placement at seed 3, with 5198 of the 5280 ICESTORM_LC in use; "
        "the placement of a design so near full depends on the seed, and another --seed may "
        "place it (or --seeds N tries N of them)")
    assert _failure(str(log), None)[0].startswith(
        "nextpnr found no legal placement at the default seed, with 5198")
    assert _failure(str(log), 3)[1] is PlacementError
    log.write_text("Info: \t         ICESTORM_LC:    4000/   5280    75%\nERROR: something\n")
    assert _failure(str(log), None) == (None, ToolchainError)
    assert _failure(str(tmp_path / "missing.tim"), None)[0] is None


def test_a_seed_reaches_nextpnr_and_the_report(tmp_path, monkeypatch):
    # A platform that records nextpnr's options and writes the files that a build leaves.
    class RecordingPlatform:
        family, device = "ice40", "iCE40UP5K"

        def build(self, design, *, name, build_dir, do_program, **options):
            self.options = options
            os.makedirs(build_dir, exist_ok=True)
            with open(os.path.join(build_dir, f"{name}.report.json"), "w") as f:
                json.dump({"utilization": {}, "fmax": {"clk": {"achieved": 30.0}},
                           "critical_paths": []}, f)
            with open(os.path.join(build_dir, f"{name}.json"), "w") as f:
                json.dump({"modules": {}}, f)

    monkeypatch.setattr(build_module, "toolchain_environment", dict)
    for seed, option in ((None, None), (0, "--seed 0"), (7, "--seed 7")):
        platform = RecordingPlatform()
        report = build_design(platform, None, clk_hz=24e6, build_dir=str(tmp_path), seed=seed)
        options = platform.options["nextpnr_opts"].split(" --seed")
        assert options[0] == "--report top.report.json --timing-allow-fail"
        assert (f"--seed{options[1]}" if len(options) > 1 else None) == option
        assert report["seed"] == seed and report["fmax_mhz"] == 30.0
        # Synthesis maps the logic against the UP5K's own timing.
        assert platform.options["synth_opts"] == "-dsp -device u"


def test_ice40_synthesis_follows_the_device_family():
    from pocore.tools.build import ice40_synth_options
    assert ice40_synth_options("iCE40UP5K") == "-dsp -device u"
    assert ice40_synth_options("iCE5LP4K") == "-dsp -device u"
    assert ice40_synth_options("iCE40HX8K") == "-dsp -device hx"
    assert ice40_synth_options("iCE40LP1K") == "-dsp -device lp"
    assert ice40_synth_options("iCE40LM4K") == "-dsp -device lp"
    with pytest.raises(ValueError, match=r"^Device 'LFE5U-85F' is not an iCE40 of a family "
                                         r"that Yosys has timing for \(iCE40UP, iCE5LP, "
                                         r"iCE40HX, iCE40LP, iCE40LM\)$"):
        ice40_synth_options("LFE5U-85F")
    with pytest.raises(ValueError, match=r"^Device None is not an iCE40"):
        ice40_synth_options(None)


def test_a_bad_seed_is_refused_before_the_build(tmp_path):
    with pytest.raises(ValueError, match=r"^seed must be at least 0, not -1$"):
        build("icebreaker", build_dir=str(tmp_path), seed=-1)
    with pytest.raises(TypeError, match=r"^seed must be an integer, not '3'$"):
        build_design(None, None, clk_hz=24e6, build_dir=str(tmp_path), seed="3")
    assert not os.listdir(tmp_path)


_UNPLACED_LOG = ("Info: \t         ICESTORM_LC:    5206/   5280    98%\n"
                 "ERROR: Unable to find legal placement for all cells, design is probably at "
                 "utilisation limit.\n")


def test_a_build_that_finds_no_placement_raises_a_placement_error(tmp_path, monkeypatch):
    # A platform whose nextpnr fails as it did on the iCEBreaker's core with the readback.
    import subprocess

    class UnplacedPlatform:
        family, device = "ice40", "iCE40UP5K"

        def build(self, design, *, name, build_dir, do_program, **options):
            with open(os.path.join(build_dir, f"{name}.tim"), "w") as f:
                f.write(log_text)
            raise subprocess.CalledProcessError(1, "nextpnr-ice40")

    monkeypatch.setattr(build_module, "toolchain_environment", dict)
    log_text = _UNPLACED_LOG
    with pytest.raises(PlacementError, match=r"^The UnplacedPlatform build failed \(nextpnr found "
                                             r"no legal placement at seed 4, with 5206 of"):
        build_design(UnplacedPlatform(), None, clk_hz=24e6, build_dir=str(tmp_path), seed=4)
    # Any other failure is a ToolchainError, not a PlacementError.
    log_text = "ERROR: something else\n"
    with pytest.raises(build_module.ToolchainError) as raised:
        build_design(UnplacedPlatform(), None, clk_hz=24e6, build_dir=str(tmp_path))
    assert not isinstance(raised.value, PlacementError)


def test_seeds_are_tried_in_turn_until_one_places(tmp_path, monkeypatch):
    tried, messages = [], []

    def fake_build_design(platform, design, *, clk_hz, build_dir, label, seed, log):
        tried.append(seed)
        if seed in placed:
            return {"seed": seed, "timing_met": True}
        raise PlacementError(f"The {label} build failed (nextpnr found no legal placement at "
                             f"seed {seed})")

    # The design is never elaborated here: a stand-in with the features the report reads.
    import types
    stand_in = types.SimpleNamespace(top=types.SimpleNamespace(features=("damping",)))
    monkeypatch.setattr(board_module("icebreaker"), "design", lambda **options: stand_in)
    monkeypatch.setattr(build_module, "build_design", fake_build_design)
    placed = {3}
    report = build("icebreaker", build_dir=str(tmp_path), seeds=4, log=messages.append)
    assert tried == [1, 2, 3] and report["seed"] == 3 and report["unplaced_seeds"] == [1, 2]
    assert report["axes"] == 1 and report["features"] == ["damping"]
    assert messages == ["icebreaker: no placement at seed 1; trying seed 2",
                        "icebreaker: no placement at seed 2; trying seed 3"]
    assert "unplaced seeds  1, 2" in format_report({
        "board": "icebreaker", "device": "iCE40UP5K", "clk_mhz": 24.0, "fmax_mhz": 30.0,
        "logic_used": 5200, "logic_total": 5280, "dsp_used": 3, "dsp_total": 8, "ff_used": 1,
        "ram_used": 3, "ram_total": 30, "timing_met": True, "critical_path": None,
        "bitstream": "top.bin", "seed": 3, "unplaced_seeds": [1, 2]})
    tried.clear()
    placed = set()
    with pytest.raises(PlacementError, match=r"at seed 2\); nextpnr placed it at none of the "
                                             r"seeds 1 to 2$"):
        build("icebreaker", build_dir=str(tmp_path), seeds=2)
    assert tried == [1, 2]
    # One seed, or nextpnr's default, is tried once, and its error is the build's.
    tried.clear()
    with pytest.raises(PlacementError, match=r"at seed None\)$"):
        build("icebreaker", build_dir=str(tmp_path))
    assert tried == [None]


@pytest.mark.parametrize("options, error, message", [
    ({"seeds": 0}, ValueError, r"^Seeds to try must be at least 1, not 0$"),
    ({"seeds": "2"}, TypeError, r"^Seeds to try must be an integer, not '2'$"),
    ({"seeds": 2, "seed": 5}, ValueError,
     r"^Give a seed or a number of seeds to try, not both \(seed 5, seeds 2\)$"),
])
def test_bad_seeds_are_refused_before_the_build(tmp_path, options, error, message):
    with pytest.raises(error, match=message):
        build("icebreaker", build_dir=str(tmp_path), **options)
    assert not os.listdir(tmp_path)


def test_seed_and_seeds_exclude_each_other_on_the_command_line(capsys):
    from pocore.tools import cli
    with pytest.raises(SystemExit):
        cli.main(["build", "--board", "icebreaker", "--seed", "1", "--seeds", "3"])
    assert "not allowed with argument" in capsys.readouterr().err
