"""Shared test configuration: the tests' own helpers (``helpers.py``) import from here.

Tests marked ``slow`` (the board builds, the closed-loop runs through CXXRTL and the pin-by-pin
cross-check of the two simulators) run only with ``--slow``: ``.ci/run`` gives it, the README's
test command does not.
"""


# The board builds first. They are the longest tests (the iCEBreaker's took 462 s of a 16-minute
# run), and tests/tools is collected last: there they ran as the run's tail, one worker building
# while the other sat idle. Started first, they run beside the rest. The sort is stable, so the
# order is otherwise as collected, the same on every xdist worker.
_BUILDS_FIRST = ("tests/tools/test_build.py::test_icebreaker_builds",
                 "tests/tools/test_build.py::test_ulx3s_builds")


def pytest_addoption(parser):
    parser.addoption("--slow", action="store_true",
                     help="also run the tests marked slow (builds and long closed-loop runs)")


def pytest_collection_modifyitems(session, config, items):
    """Leave out the ``slow`` tests unless ``--slow``; move :data:`_BUILDS_FIRST` to the front,
    longest first."""
    if not config.getoption("--slow"):
        slow = [item for item in items if item.get_closest_marker("slow")]
        if slow:
            config.hook.pytest_deselected(items=slow)
            items[:] = [item for item in items if not item.get_closest_marker("slow")]
    rank = {nodeid: index for index, nodeid in enumerate(_BUILDS_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid, len(rank)))


def pytest_report_header(config):
    if not config.getoption("--slow"):
        return "tests marked slow are left out (deselected); --slow runs them too"
