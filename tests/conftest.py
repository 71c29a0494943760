"""Shared test configuration: the tests' own helpers (``helpers.py``) import from here."""

# The board builds first. They are the longest tests (the iCEBreaker's took 462 s of a 16-minute
# run), and tests/tools is collected last: there they ran as the run's tail, one worker building
# while the other sat idle. Started first, they run beside the rest. The sort is stable, so the
# order is otherwise as collected, the same on every xdist worker.
_BUILDS_FIRST = ("tests/tools/test_build.py::test_icebreaker_builds",
                 "tests/tools/test_build.py::test_ulx3s_builds")


def pytest_collection_modifyitems(session, config, items):
    """Move :data:`_BUILDS_FIRST` to the front, longest first."""
    rank = {nodeid: index for index, nodeid in enumerate(_BUILDS_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid, len(rank)))
