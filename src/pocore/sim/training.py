"""The training runs of the profiled compiles, each in a process of its own.

``python -m pocore.sim.training ARGUMENTS LIBRARY`` runs
:data:`~pocore.sim.closedloop.TRAINING_SCENARIO` through the closed loop's core compiled at
``LIBRARY`` with GCC's instrumentation (:func:`~pocore.sim.closedloop.train_core`);
``python -m pocore.sim.training --top-alone LIBRARY`` runs ``Top`` alone with its pins idle, the
workload that ``pocore bench sim`` measures it on (:func:`~pocore.tools.bench.speed.
train_top_alone`). The profile is written as the process exits, which is why a training is a
process of its own.
"""

import sys

if __name__ == "__main__":
    if sys.argv[1] == "--top-alone":
        from ..tools.bench.speed import train_top_alone
        train_top_alone(*sys.argv[2:])
    else:
        from .closedloop import train_core
        train_core(*sys.argv[1:])
