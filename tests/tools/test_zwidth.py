"""The Z-width map's device-alone bounce: the injected damper moves the boundary as physical
damping would."""

import dataclasses

import pytest

from pocore.sim.fastloop import run_contact
from pocore.tools.zwidth import DEVICE_SCENARIO, bounce_ratio, predicted_k_max

SHORT = dataclasses.replace(DEVICE_SCENARIO, hold_s=0.05)


@pytest.mark.parametrize("b_inj", [0.0, 4e-4])
def test_bounce_gains_energy_only_beyond_the_line(b_inj):
    # Half the line's stiffness bounces back slower than it came in, twice the line faster.
    line = predicted_k_max(SHORT, b_inj) / SHORT.k_lim
    ratios = []
    for multiple in (0.5 * line, 2 * line):
        scenario = dataclasses.replace(SHORT, b_inj=b_inj, wall_over_limit=multiple)
        ratios.append(bounce_ratio(scenario, run_contact(scenario, "damping", record_every=10)))
    assert ratios[0] < 1 < ratios[1]


def test_line():
    assert predicted_k_max(dataclasses.replace(SHORT, wall_damping=5e-5), 2e-4) == \
        pytest.approx(2 * (1e-4 + 2e-4 - 5e-5) / 1e-3)
