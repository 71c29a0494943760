import json
import re

import pytest

from pocore.tools import cli


@pytest.mark.parametrize("block", cli.BLOCKS)
def test_verilog(block, tmp_path):
    out = tmp_path / f"{block}.v"
    assert cli.main(["verilog", block, "-o", str(out)]) == 0
    text = out.read_text()
    assert f"module {block}(" in text
    assert "endmodule" in text


def test_verilog_rejects_unknown_block(capsys):
    with pytest.raises(SystemExit):
        cli.main(["verilog", "nonsense", "-o", "x.v"])
    assert "invalid choice: 'nonsense'" in capsys.readouterr().err


def test_bench_velocity_json_and_plot(tmp_path, capsys):
    plot = tmp_path / "fig.png"
    assert cli.main(["bench", "velocity", "--quick", "--json", "--plot", str(plot)]) == 0
    captured = capsys.readouterr()
    rows = json.loads(captured.out)
    assert {"method", "rpm", "rms_rel_error", "max_rel_error", "clk_hz",
            "counts_per_rev"} <= set(rows[0])
    assert {row["method"] for row in rows} == {"T", "M", "MT"}
    assert all(row["clk_hz"] == 12_000_000 and row["counts_per_rev"] == 4096 for row in rows)
    m_1ms = [row for row in rows if row["method"] == "M" and row["window_s"] == 1e-3]
    assert m_1ms[0]["lsb_rpm"] == pytest.approx(14.6484375)
    assert "sinusoid" in captured.err                    # progress goes to stderr
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_current_json(capsys, monkeypatch):
    # The command's wiring, on steps a third as long as the benchmark's: the step responses
    # themselves are tests/test_current_loop.py's.
    import functools

    from pocore.tools.bench import current
    monkeypatch.setattr(current, "LoopScenario", functools.partial(
        current.LoopScenario, steps=((20e-6, 0.5), (170e-6, -0.5)), duration_s=320e-6))
    assert cli.main(["bench", "current", "--style", "en_dir", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert {"clk_hz", "loop_hz", "pwm_hz", "duty_bits", "steps", "style"} <= set(report)
    assert report["style"] == "en_dir"
    # EN's on-time spans -V to +V: a bit less than the 8.9 of the other styles.
    assert report["loop_hz"] == 200_000 and report["duty_bits"] == pytest.approx(7.9, abs=0.01)
    assert {(s["from_a"], s["to_a"]) for s in report["steps"]} == {(0.0, 0.5), (0.5, -0.5)}
    for step in report["steps"]:
        assert {"rise_time_us", "overshoot_pct", "steady_state_error_pct", "ripple_a"} <= set(step)


def test_bench_observer_json(capsys, monkeypatch):
    # The command's wiring, on a contact a seventh as long as the benchmark's.
    import dataclasses

    from pocore.tools.bench import observer
    short = dataclasses.replace(observer.SCENARIO, approach_s=0.05, press_s=0.05, hold_s=0.1,
                                withdraw_s=0.1, rest_s=0.02)
    monkeypatch.setattr(observer, "SCENARIO", short)
    assert cli.main(["bench", "observer", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["sources"]) == {"edge", "mean", "reference", "filtered"}
    assert all("energy_ratio" in row for row in report["sources"].values())
    assert set(report["withdrawal"]) == {"software", "gateware"}
    for row in report["withdrawal"].values():
        assert {"pc_sign_flips", "pc_rms_a"} <= set(row)
    assert report["scenario"]["wall_over_limit"] == 5.0


def test_regs_doc_is_up_to_date(capsys):
    import pathlib
    assert cli.main(["regs"]) == 0
    printed = capsys.readouterr().out
    doc = pathlib.Path(__file__).resolve().parents[2] / "docs" / "registers.md"
    assert doc.read_text() == printed          # regenerate with `pocore regs -o docs/registers.md`
    assert "| 0x06 | `f2` | 16 | RW |" in printed


def test_formal_json(capsys):
    assert cli.main(["formal", "--json", "decoder"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert results["decoder"]["passed"] and results["decoder"]["mode"] == "prove"
    assert cli.main(["formal", "nope"]) == 1
    assert "unknown check 'nope'" in capsys.readouterr().err


def test_bench_sim_report():
    import dataclasses

    from pocore.tools.bench.speed import run_benchmark
    from pocore.tools.demo import SWEEP_SCENARIO
    tiny = dataclasses.replace(SWEEP_SCENARIO, approach_s=0.005, press_s=0.005, hold_s=0.01,
                               withdraw_s=0.005, rest_s=0.005)
    # A LocalCluster of one worker: the same report, one worker fewer to start.
    report = run_benchmark(amaranth_s=0.0002, cxxrtl_s=0.002, repeats=2, rounds=3,
                           round_periods=50, sweep_points=1, sweep_scenario=tiny, workers=1)
    # The loop and Top alone ran twice each; each row is the fastest of its runs.
    for row in (report["backends"]["cxxrtl"], report["top_alone_cxxrtl"]):
        assert len(row["cycles_per_s_each"]) == 2
        assert row["cycles_per_s"] == max(row["cycles_per_s_each"])
    assert report["repeats"] == 2
    # Three rounds of short runs: each ratio's median between its quartiles.
    rounds = report["rounds"]
    assert (rounds["rounds"], rounds["periods_each"]) == (3, 50)
    for name in ("loop_over_top_alone", "replay_over_top_alone", "loop_over_replay"):
        low, high = rounds[name]["quartiles"]
        assert 0 < low <= rounds[name]["median"] <= high, name
    with pytest.raises(ValueError, match=r"^Repeats must be at least 1, not 0$"):
        run_benchmark(repeats=0)
    with pytest.raises(ValueError, match=r"^Rounds must be at least 2, not 1$"):
        run_benchmark(rounds=1)
    with pytest.raises(ValueError, match=r"^Periods a round must be at least 1, not 0$"):
        run_benchmark(round_periods=0)
    assert report["clk_hz"] == 24_000_000 and report["plant"].startswith("in the loop")
    for name in ("amaranth", "cxxrtl"):
        row = report["backends"][name]
        assert row["cycles_per_s"] > 0
        assert row["real_time_factor"] == pytest.approx(row["cycles_per_s"] / 24e6, rel=1e-3)
    assert report["top_alone_cxxrtl"]["cycles_per_s"] > 0
    assert report["harness_alone_cxxrtl"]["cycles_per_s"] > 0
    assert report["cxxrtl_python_plant"]["simulated_s"] == 0.002
    # The compiled loop times its gateware: a share of the run, at least as fast as the run.
    loop = report["backends"]["cxxrtl"]
    assert 0 < loop["gateware_share"] < 1
    assert loop["gateware_cycles_per_s"] > loop["cycles_per_s"]
    assert "gateware_share" not in report["cxxrtl_python_plant"]
    assert report["loop_over_top_alone"] == pytest.approx(
        report["backends"]["cxxrtl"]["cycles_per_s"] / report["top_alone_cxxrtl"]["cycles_per_s"])
    sweep = report["sweep"]
    assert sweep["points"] == 1 and sweep["same_results"] is True
    assert sweep["speedup"] == pytest.approx(sweep["local_cluster"]["points_per_hour"]
                                             / sweep["serial"]["points_per_hour"])
    assert report["sweep_points_per_hour"] == {
        name: sweep[name]["points_per_hour"] for name in ("serial", "local_cluster")}
    assert all(rate > 0 for rate in report["sweep_points_per_hour"].values())


def _tiny_contact(monkeypatch):
    import dataclasses

    from pocore.tools import demo
    tiny = dataclasses.replace(demo.DEMO_SCENARIO, approach_s=0.02, press_s=0.02, hold_s=0.03,
                               withdraw_s=0.02, rest_s=0.01)
    monkeypatch.setattr(demo, "DEMO_SCENARIO", tiny)
    monkeypatch.setattr(demo, "SWEEP_SCENARIO", tiny)
    return tiny


def test_demo_json_figure_and_vcd(tmp_path, capsys, monkeypatch):
    # The demo's wiring on a tiny scenario: the report's shape, the figure and the VCD window.
    tiny = _tiny_contact(monkeypatch)
    figure, vcd = tmp_path / "demo.png", tmp_path / "demo.vcd"
    assert cli.main(["demo", "--json", "--figure", str(figure), "--vcd", str(vcd),
                     "--vcd-length", "1e-4", "--grasp", "firm", "--seed", "3",
                     "--wall-over-limit", "10"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert report["wall_stiffness_over_limit"] == 10.0
    assert set(report["conditions"]) == {"off", "software", "gateware", "gateware+damping"}
    for row in report["conditions"].values():
        assert {"bounces", "oscillations", "settle_ms", "hold_position_pp_counts",
                "hold_velocity_rms", "force_chatter_a", "free_drag_mnm", "true_energy_min_mj",
                "true_energy_end_mj", "po_end_mj", "hold_velocity_pp", "pc_sign_flips",
                "pc_rms_a"} <= set(row)
    scenario = report["scenario"]
    assert (scenario["grasp_stiffness"], scenario["coulomb_friction"], scenario["seed"]) == \
        (0.3, 2e-4, 3)
    # The table that the demo prints without --json, from the same report.
    from pocore.tools.demo import format_demo
    table = format_demo(report)
    assert "10x K_lim" in table and "24 MHz" in table and "gateware+damping" in table
    assert "PO source mean" in table and scenario["source"] == "mean"
    assert report["scenario"]["k_lim_n_m_per_rad"] == pytest.approx(2 * 1e-4 / 1e-3)
    assert report["scenario"]["duration_s"] == pytest.approx(tiny.duration_s)
    assert report["vcd"]["start_s"] == pytest.approx(0.04)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert vcd.read_text().startswith("$timescale 1 ps $end")
    assert "100.0 %" in captured.err
    # A window that ends after the run is refused before anything runs.
    end = tiny.duration_s + 1e-4
    with pytest.raises(SystemExit, match=rf"^pocore demo: the VCD window, {tiny.duration_s:g} s "
                                         rf"to {end:g} s, ends after the run, at "
                                         rf"{tiny.duration_s:g} s$"):
        cli.main(["demo", "--vcd", str(vcd), "--vcd-start", str(tiny.duration_s),
                  "--vcd-length", "1e-4"])
    # It says what it is doing before the runs: the loop core's compile, the cache hit, or that
    # this process (a worker of the suite) converted it already.
    first = captured.err.splitlines()[0]
    assert re.search(r"\] loop_core: (converting the design to RTLIL|converted earlier in this "
                     r"process|compiled before, found in the cache \(.+\))$", first), first
    assert "running 4 closed-loop runs, 2 at a time" in captured.err


@pytest.mark.parametrize("command", ["demo", "sweep"])
@pytest.mark.parametrize("source", ["edge", "mean", "reference", "filtered"])
def test_the_source_reaches_the_runs(command, source, monkeypatch):
    # The runs are stopped at their start: each scenario they get has the source given, which
    # picks the core (a core without the mean source for edge and reference).
    from pocore.tools import demo

    class Started(Exception):
        pass

    def start(jobs, **options):
        raise Started({job[0].source for job in jobs.values()})

    class Runner:                      # the sweep's points go to a runner, not run_conditions
        local = False

        def __init__(self, **options):
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exception):
            return False

        def run(self, point, jobs):
            start(jobs)

    monkeypatch.setattr(demo, "run_conditions", start)
    monkeypatch.setattr(demo.cluster, "PointRunner", Runner)
    with pytest.raises(Started) as started:
        cli.main([command, "--source", source, "--figure", ""])
    assert started.value.args[0] == {source}


def test_sweep_json(tmp_path, capsys, monkeypatch):
    # One of the conditions, to keep the test short: the sweep runs whichever the demo has. The
    # two points run on a LocalCluster of two workers, which load the harness that the parent
    # compiled; a rerun with the same --out file, in this process, finds them both there.
    from pocore.tools import demo
    _tiny_contact(monkeypatch)
    monkeypatch.setattr(demo, "DEMO_CONDITIONS", ("gateware+damping",))
    out = tmp_path / "sweep.jsonl"
    command = ["sweep", "--json", "--figure", "", "--multiples", "1,8", "--out", str(out)]
    assert cli.main(command + ["--workers", "2"]) == 0
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert "starting a Dask LocalCluster of 2 worker processes" in captured.err
    assert report["multiples"] == [1.0, 8.0]
    assert [p["over_limit"] for p in report["conditions"]["gateware+damping"]] == [1.0, 8.0]
    assert set(report["largest_stable_over_limit"]) == {"gateware+damping"}
    assert "bounces" in report["conditions"]["gateware+damping"][0]
    assert len(out.read_text().splitlines()) == 2
    assert cli.main(command + ["--serial"]) == 0
    captured = capsys.readouterr()
    assert f"2 of 2 points found in {out}; running the other 0" in captured.err
    again = json.loads(captured.out)
    assert {**again, "wall_s": None} == {**report, "wall_s": None}
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--multiples", "1,-2"])
    assert "multiples must be finite and positive: '1,-2'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--multiples", "1,inf"])
    assert "multiples must be finite and positive: '1,inf'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--multiples", "1,2,1.0"])
    assert "a multiple is repeated: '1,2,1.0'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--serial", "--scheduler", "tcp://127.0.0.1:8786"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_zwidth_json_on_a_tiny_grid(tmp_path, capsys, monkeypatch):
    import dataclasses

    from pocore.tools import zwidth
    tiny = _tiny_contact(monkeypatch)
    monkeypatch.setattr(zwidth, "ZWIDTH_SCENARIO", tiny)
    monkeypatch.setattr(zwidth, "DEVICE_SCENARIO",
                        dataclasses.replace(zwidth.DEVICE_SCENARIO, hold_s=0.05))
    monkeypatch.setitem(zwidth._QUICK, "k", (1,))
    monkeypatch.setitem(zwidth._QUICK, "b_inj", (0.0,))
    monkeypatch.setitem(zwidth._QUICK, "steps", 1)
    figure = tmp_path / "zwidth.png"
    assert cli.main(["zwidth", "--quick", "--serial", "--json", "--figure", str(figure)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report) >= {"max_stable_k_over_lim", "damping_boundary", "points"}
    assert set(report["max_stable_k_over_lim"]["light"]) == {
        "off", "software", "gateware", "damping", "gateware+damping"}
    assert len(report["points"]) == 5
    assert {"grasp", "condition", "k_over_lim", "b_over_device_b", "stable"} <= \
        set(report["points"][0])
    assert {(row["grasp"], row["b_inj"]) for row in report["damping_boundary"]} == \
        {("none", 0.0), ("light", 0.0)}
    for row in report["damping_boundary"]:
        assert {"measured_k_max", "predicted_k_max"} <= set(row)
        assert row["predicted_k_max"] == pytest.approx(2 * 1e-4 / 1e-3)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert report["source"] == "mean"


def test_zwidth_runs_the_source_given(monkeypatch, capsys):
    # Each point stands in for its run: the grasped contacts take the source, the device alone
    # (the damper's boundary, without a PO/PC) keeps its own.
    from pocore.tools import zwidth
    seen = set()

    def point(scenario, condition):
        seen.add((scenario.launch_velocity > 0, scenario.source))
        return {"stable": True}

    monkeypatch.setattr(zwidth, "_run_point", point)
    monkeypatch.setitem(zwidth._QUICK, "steps", 1)
    assert cli.main(["zwidth", "--quick", "--serial", "--json", "--figure", "",
                     "--source", "filtered"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == "filtered"
    assert seen == {(False, "filtered"), (True, zwidth.DEVICE_SCENARIO.source)}


@pytest.mark.slow
def test_bench_axes_runs_two_contacts_through_one_core():
    from pocore.tools.bench.axes import FIGURES, format_report, run_benchmark
    report = run_benchmark(phase_scale=0.15)
    first, second = report["axes"]
    assert first["two_axes"] == first["alone"]           # axis 0 is a core of one, exactly
    assert second["two_axes"]["bounces"] is not None and second["seed"] != first["seed"]
    table = format_report(report)
    assert all(name in table for name in FIGURES) and "axis 1 alone" in table


def test_verilog_of_several_axes(tmp_path, capsys):
    out = tmp_path / "regs.v"
    assert cli.main(["verilog", "regs", "--axes", "3", "-o", str(out)]) == 0
    assert "module regs(" in out.read_text() and "f2__2" in out.read_text()
    assert cli.main(["verilog", "pwm", "--axes", "2", "-o", str(out)]) == 1
    assert "--axes is for top, regs, current_loop, mtmethod, not pwm" in capsys.readouterr().err
    assert cli.main(["verilog", "top", "--axes", "16", "-o", str(out)]) == 1
    assert "Axes must be at most 15, not 16" in capsys.readouterr().err
    # At 12 MHz the PWM segment is 60 cycles and the ADC's conversion 34: 3 axes share a loop.
    assert cli.main(["verilog", "top", "--axes", "4", "--clk-hz", "12000000", "-o",
                     str(out)]) == 1
    error = capsys.readouterr().err
    assert "A current loop shared by 4 axes" in error and "at most 3 axes fit" in error
    assert cli.main(["verilog", "current_loop", "--axes", "3", "-o", str(out)]) == 0
    assert "axis__2__duty" in out.read_text()
    assert cli.main(["verilog", "mtmethod", "--axes", "3", "-o", str(out)]) == 0
    assert "axis__2__updated" in out.read_text()


def test_bench_schedule_measures_the_latencies_that_the_blocks_state():
    from amaranth.hdl import Fragment

    from pocore.current_loop import SharedCurrentLoop
    from pocore.po_pc import PassivityController
    from pocore.tmethod import SharedMTMethodVelocity
    from pocore.tools.bench.schedule import VELOCITY_FRAC_BITS, format_report, run_benchmark
    # A tenth of the core's M/T window: the same latencies, in a tenth of the cycles.
    report = run_benchmark(axes=3, segments=2, windows=1, edges=3, mt_window_s=1e-4)
    loop, mt = report["current_loop"], report["mt_method"]
    assert loop["per_axis"] == [SharedCurrentLoop.latency(k) for k in range(3)]
    assert loop["worst"] <= loop["deadline"] == 82
    # Every axis closes its windows at the same edges: axis k waits for k turns of the others.
    block = SharedMTMethodVelocity(axes=3, clk_hz=report["clk_hz"],
                                   frac_bits=VELOCITY_FRAC_BITS, window_s=1e-4)
    assert mt["per_axis"] == [block.latency + k * block.turn_cycles for k in range(3)]
    assert mt["worst"] == block.worst_latency and mt["estimates_per_axis"] >= 1
    Fragment.get(block, None)                 # built only for its latencies
    assert mt["window_cycles"] == 2_400
    po_pc = PassivityController()
    assert report["po_pc"]["worst"] == po_pc.latency <= report["po_pc"]["tmethod_division"]
    Fragment.get(po_pc, None)                 # built only for its latency
    assert "current loop" in format_report(report)


@pytest.mark.parametrize("command, message", [
    (["demo", "--wall-over-limit", "-1"],
     "argument --wall-over-limit: must be a finite number above 0: '-1'"),
    (["demo", "--wall-over-limit", "nan"],
     "argument --wall-over-limit: must be a finite number above 0: 'nan'"),
    (["demo", "--seed", "-3"], "argument --seed: must be at least 0: '-3'"),
    (["demo", "--vcd-length", "0"], "argument --vcd-length: must be a finite number above 0: '0'"),
    (["demo", "--vcd-start", "-1"],
     "argument --vcd-start: must be a finite number 0 or more: '-1'"),
    (["demo", "--clk-hz", "0"], "argument --clk-hz: must be at least 1: '0'"),
    (["demo", "--source", "x"],
     "argument --source: invalid choice: 'x' (choose from 'edge', 'mean', 'reference', "
     "'filtered')"),
    (["sweep", "--clk-hz", "1000"],
     "argument --clk-hz: A PWM carrier of 100000 Hz at 1000 Hz gives segments of 0.005 cycles; "
     "they must be a whole number of at least 2 cycles"),
    (["bench", "sim", "--clk-hz", "x"], "argument --clk-hz: not an integer: 'x'"),
    (["zwidth", "--quick", "--scheduler", "localhost"],
     "argument --scheduler: Scheduler must be 'serial' or an address such as tcp://HOST:PORT, "
     "not 'localhost'"),
    (["console", "--sim", "--json", "--duration", "0"],
     "argument --duration: must be a finite number above 0: '0'"),
    (["console", "--sim", "--json", "--rate-hz", "-5"],
     "argument --rate-hz: must be a finite number above 0: '-5'"),
    (["console", "--sim", "--json", "--duration", "1", "--figure", "/no/such/dir/c.png"],
     "argument --figure: no such directory: '/no/such/dir'"),
    (["verilog", "top", "--clk-hz", "-1", "-o", "-"],
     "argument --clk-hz: must be at least 1: '-1'"),
    (["zwidth", "--quick", "--figure", "/no/such/dir/z.png"],
     "argument --figure: no such directory: '/no/such/dir'"),
    (["sweep", "--out", "/no/such/dir/points.jsonl"],
     "argument --out: no such directory: '/no/such/dir'"),
    (["verilog", "top", "-o", "/no/such/dir/top.v"],
     "argument -o/--output: no such directory: '/no/such/dir'"),
])
def test_bad_arguments_fail_before_any_run(command, message, capsys):
    # Each is refused by the parser, before a run of minutes would end on it.
    with pytest.raises(SystemExit) as exited:
        cli.main(command)
    assert exited.value.code == 2
    assert capsys.readouterr().err.rstrip().endswith(f"error: {message}")


def test_bench_schedule_refuses_a_core_that_cannot_be_built(capsys):
    assert cli.main(["bench", "schedule", "--axes", "16"]) == 1
    assert capsys.readouterr().err == "pocore bench schedule: Axes must be at most 15, not 16\n"
    from pocore.tools.bench.schedule import run_benchmark
    with pytest.raises(ValueError, match=r"^A current loop shared by 15 axes gives the last its "
                                         r"duty \d+ cycles after its sample"):
        run_benchmark(axes=15, clk_hz=12_000_000)


def test_build_refuses_a_build_directory_it_cannot_make(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert cli.main(["build", "--board", "icebreaker", "--build-dir", str(blocker / "b")]) == 1
    assert capsys.readouterr().err == \
        f"pocore build: cannot make the build directory '{blocker / 'b'}': Not a directory\n"
