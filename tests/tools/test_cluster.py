"""The runner of a sweep's points (:mod:`pocore.tools.cluster`): in this process, on a Dask
``LocalCluster`` on the loopback address, the retry of a failing point and the ``out`` file."""

import dataclasses
import json

import pytest

from pocore.tools import zwidth
from pocore.tools.cluster import SERIAL, PointRunner, PointsFailed, local_cores, point_id


def _runner(messages, **options):
    return PointRunner(progress=False, log=messages.append, **options)


def test_runner_rejects_bad_arguments():
    assert PointRunner(progress=False).workers == local_cores() >= 1
    with pytest.raises(ValueError, match=r"Workers must be at least 1, not 0"):
        PointRunner(workers=0)
    with pytest.raises(TypeError, match=r"Workers must be an integer, not 2.0"):
        PointRunner(workers=2.0)
    with pytest.raises(ValueError, match=r"Scheduler must be 'serial' or an address such as "
                                         r"tcp://HOST:PORT, not 'localhost:8786'"):
        PointRunner(scheduler="localhost:8786")
    with pytest.raises(TypeError, match=r"Scheduler must be a string, not 8786"):
        PointRunner(scheduler=8786)
    with pytest.raises(RuntimeError, match=r"must be called inside 'with PointRunner\(\.\.\.\)'"):
        PointRunner(scheduler=SERIAL, progress=False).run(abs, {1: (-1,)})


def test_a_failing_point_is_reported_and_run_once_more():
    calls = []

    def flaky(name):
        calls.append(name)
        if name == "always" or (name == "once" and calls.count("once") == 1):
            raise RuntimeError(f"{name} broke")
        return name.upper()

    messages = []
    with _runner(messages, scheduler=SERIAL) as runner:
        with pytest.raises(PointsFailed) as info:
            runner.run(flaky, {1: ("fine",), 2: ("once",), 3: ("always",)})
    assert calls == ["fine", "once", "once", "always", "always"]
    assert info.value.results == {1: "FINE", 2: "ONCE"}
    assert info.value.failures == {3: "RuntimeError: always broke"}
    assert str(info.value) == "1 of 3 points failed twice: 3: RuntimeError: always broke"
    assert "point 2 failed (RuntimeError: once broke); running it once more" in messages
    assert "point 3 failed again (RuntimeError: always broke); left out" in messages


def test_out_file_keeps_the_points_and_a_rerun_skips_them(tmp_path):
    out = tmp_path / "points.jsonl"
    calls = []

    def square(x):
        calls.append(x)
        return {"square": x * x}

    points = {("k", x): (x,) for x in range(4)}
    messages = []
    with _runner(messages, scheduler=SERIAL, out=str(out)) as runner:
        first = runner.run(square, points)
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [line["key"] for line in lines] == [["k", x] for x in range(4)]
    assert lines[2] == {"id": point_id(square, (2,)), "key": ["k", 2], "result": {"square": 4}}
    # A run stopped while writing leaves a line cut short: that point runs again.
    out.write_text("\n".join(out.read_text().splitlines()[:3]) + '\n{"id": "ab')
    calls.clear()
    with _runner(messages, scheduler=SERIAL, out=str(out)) as runner:
        second = runner.run(square, {**points, ("k", 9): (9,)})
    assert calls == [3, 9]
    assert second == {**first, ("k", 9): {"square": 81}}
    assert f"{out}, line 4: not a finished point; ignored" in messages
    assert f"3 of 5 points found in {out}; running the other 2" in messages


def _tiny_grid():
    tiny = dataclasses.replace(zwidth.ZWIDTH_SCENARIO, approach_s=0.02, press_s=0.02,
                               hold_s=0.03, withdraw_s=0.02, rest_s=0.01)
    return {(condition, k): (dataclasses.replace(tiny, wall_over_limit=k), condition)
            for condition in ("off", "gateware+damping") for k in (1, 10)}


def test_local_cluster_gives_the_serial_results_bit_for_bit():
    # Two workers on the loopback address, reached through the scheduler's address as a
    # cluster elsewhere would be (the sweep's CLI test covers the runner's own LocalCluster),
    # against this process. A point that cannot run is reported twice and the others still
    # come back.
    import logging

    from dask.distributed import LocalCluster
    points = _tiny_grid()
    bad = dataclasses.replace(next(iter(points.values()))[0], damping_mode="sometimes")
    messages = []
    with _runner(messages, scheduler=SERIAL) as runner:
        serial = runner.run(zwidth._run_point, points)
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as cluster:
        with _runner(messages, scheduler=cluster.scheduler_address) as runner:
            assert not runner.local
            with pytest.raises(PointsFailed) as info:
                runner.run(zwidth._run_point, {**points, "bad": (bad, "gateware")})
    assert info.value.results == serial
    assert list(info.value.failures) == ["bad"]
    assert "Damping mode must be one of" in info.value.failures["bad"]
    assert sum("point 'bad' failed" in message for message in messages) == 2
    assert f"connected to the Dask scheduler at {cluster.scheduler_address}, 2 workers" in \
        messages


def test_an_unreachable_scheduler_says_where_it_looked():
    with pytest.raises(OSError, match=r"Cannot reach the Dask scheduler at tcp://127.0.0.1:9: "):
        with PointRunner(scheduler="tcp://127.0.0.1:9", progress=False, timeout_s=1):
            pass
