"""Shared test configuration: the tests' own helpers (``helpers.py``) import from here.

Tests marked ``slow`` (the board builds, the closed-loop runs through CXXRTL and the pin-by-pin
cross-check of the two simulators) run only with ``--slow``: ``.ci/run`` gives it, the README's
test command does not.
"""


# The longest tests first, as `--durations` measured them (2026-12-21). pytest-xdist hands the
# tests out in this order, one at a time to whichever worker is free, so a long test left near
# the end runs as the run's tail while the other worker sits idle. First the board builds (the
# iCEBreaker's took 462 s of a 16-minute run), then the tests that compile a CXXRTL core of
# their own (on an empty cache each compiles one while the other worker compiles another), then
# the rest of the longest. The sort is stable, so the order is otherwise as collected, the same
# on every xdist worker; a name here that no test has any more only loses its place.
_LONG_FIRST = (
    "tests/tools/test_build.py::test_icebreaker_builds",
    "tests/tools/test_build.py::test_ulx3s_builds",
    "tests/sim/test_closedloop.py::test_two_axes_each_run_their_own_contact_and_axis_0_is_a_"
    "core_of_one",                                           # the 2-axis core
    "tests/sim/test_closedloop.py::test_compiled_emulators_are_the_harness_cycle_for_cycle",
    "tests/tools/test_cli.py::test_bench_sim_report",        # the demo's core and Top alone
    "tests/sim/test_compiled_plant.py::test_two_axes_are_the_python_plants_bit_for_bit",
    "tests/test_po_pc.py::test_contact_experiment_qualitative_results",
    "tests/examples/test_velocity_brake.py::test_brake_pushes_against_the_motion",
    "tests/host/test_device.py::test_watchdog_through_the_driver",
    "tests/sim/test_cxxrtl.py::test_library_is_cached",
    "tests/tools/test_cli.py::test_demo_json_figure_and_vcd",
    "tests/test_regs.py::test_banked_traffic_matches_the_model",
    "tests/tools/test_cli.py::test_bench_velocity_json_and_plot",
    "tests/test_po_pc.py::test_matches_model",
    "tests/test_regs.py::test_random_traffic_matches_the_model",
)


def pytest_addoption(parser):
    parser.addoption("--slow", action="store_true",
                     help="also run the tests marked slow (builds and long closed-loop runs)")


def pytest_collection_modifyitems(session, config, items):
    """Leave out the ``slow`` tests unless ``--slow``; move :data:`_LONG_FIRST` to the front,
    longest first."""
    if not config.getoption("--slow"):
        slow = [item for item in items if item.get_closest_marker("slow")]
        if slow:
            config.hook.pytest_deselected(items=slow)
            items[:] = [item for item in items if not item.get_closest_marker("slow")]
    rank = {nodeid: index for index, nodeid in enumerate(_LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("[")[0], len(rank)))


def pytest_report_header(config):
    if not config.getoption("--slow"):
        return "tests marked slow are left out (deselected); --slow runs them too"
