"""The training run of a closed loop's core, in a process of its own, for its profiled compile.

``python -m pocore.sim.training ARGUMENTS LIBRARY`` runs
:data:`~pocore.sim.closedloop.TRAINING_SCENARIO` through the core compiled at ``LIBRARY`` with
GCC's instrumentation (:func:`~pocore.sim.closedloop.train_core`); the profile is written as the
process exits, which is why the training is a process of its own.
"""

import sys

from .closedloop import train_core

if __name__ == "__main__":
    train_core(*sys.argv[1:])
