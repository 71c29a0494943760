"""The training runs of the profiled compiles, each in a process of its own.

``python -m pocore.sim.training ARGUMENTS LIBRARY`` runs
:data:`~pocore.sim.closedloop.TRAINING_SCENARIO` through the closed loop's core compiled at
``LIBRARY`` with GCC's instrumentation (:func:`~pocore.sim.closedloop.train_core`);
``python -m pocore.sim.training --top-alone LIBRARY`` runs ``Top`` alone with its pins idle
(:func:`train_top_alone`), the workload that ``pocore bench sim`` measures it on. The profile is
written as the process exits, which is why a training is a process of its own.
"""

import sys

__all__ = ["TOP_ALONE_TRAINING_CYCLES", "idle_top", "train_top_alone", "top_alone_training"]

#: Cycles of ``Top`` alone, pins idle, that its library is trained on for its profiled compile.
TOP_ALONE_TRAINING_CYCLES = 1_000_000


def idle_top(sim):
    """Hold the pins of ``Top`` in ``sim`` (a :class:`~pocore.sim.cxxrtl.CxxrtlSimulation`)
    idle; return its ``run(cycles)``."""
    sim.set("host_cs_n", 1)
    return sim.run


def train_top_alone(library):
    """Run :data:`TOP_ALONE_TRAINING_CYCLES` cycles of ``Top`` alone, pins idle, on the library
    at ``library``."""
    from .cxxrtl import CxxrtlSimulation
    idle_top(CxxrtlSimulation(None, library=library))(TOP_ALONE_TRAINING_CYCLES)


def top_alone_training():
    """Return the :class:`~pocore.sim.cxxrtl.Training` of ``Top`` alone: :func:`train_top_alone`
    in a process of its own, keyed by its workload."""
    from .cxxrtl import Training
    return Training([sys.executable, "-m", "pocore.sim.training", "--top-alone"],
                    repr(("top alone, pins idle", TOP_ALONE_TRAINING_CYCLES)))


if __name__ == "__main__":
    if sys.argv[1] == "--top-alone":
        train_top_alone(*sys.argv[2:])
    else:
        from .closedloop import train_core
        train_core(*sys.argv[1:])
