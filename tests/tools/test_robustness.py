# amaranth: UnusedElaboratable=no
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pocore import regs
from pocore.models import RegisterFileModel
from pocore.sim.closedloop import HapticLoop
from pocore.tools.bench import robustness
from pocore.tools.bench.robustness import FAULTS, inject_fault, link_campaign
from pocore.tools.demo import DEMO_SCENARIO
from pocore.top import register_map

DETECTED = [name for name, case in FAULTS.items() if case.fault_bit is not None]


@pytest.mark.parametrize("name", DETECTED)
def test_fault_turns_the_bridge_off_until_the_host_clears_it(name):
    # The bridge turns off within the design's bound, the fault shows in `faults`, nothing
    # comes back when the fault goes away, and the bridge switches again once the host clears
    # the register.
    result = inject_fault(name)
    case = FAULTS[name]
    assert result["detected"], result
    assert result["time_to_safe_us"] is not None
    assert 0 <= result["time_to_safe_us"] <= (case.bound_us or case.watch_us)
    assert result["held"] and result["recovered"]
    assert not result["shoot_through"]


@pytest.mark.parametrize("name", [name for name in FAULTS if name not in DETECTED])
def test_undetected_faults_are_reported_as_such(name):
    # A supply dip above uv_level sets no fault; the current stays under the trip level (3 A).
    result = inject_fault(name)
    assert not result["detected"] and result["fault_bits"] == 0
    assert result["time_to_safe_us"] is None and result["recovered"] is None
    assert result["peak_current_a"] < 3.0


def test_inject_fault_rejects_an_unknown_fault():
    with pytest.raises(ValueError,
                       match=r"^Fault must be one of over_current, .*, not 'gremlins'$"):
        inject_fault("gremlins")


def test_random_link_traffic_writes_nothing_unintended():
    result = link_campaign(1500, seed=3)
    assert result["frames"] == 1500
    assert result["unintended_writes"] == 0 and result["missed_writes"] == 0
    assert result["valid_writes"] > 100            # the campaign did write, within protocol


def test_the_link_campaign_can_see_an_unintended_write(monkeypatch):
    # A model that ignores valid writes makes every write look unintended.
    original = RegisterFileModel.step

    def forgetful(self, data, *, bits=None):
        if data[:1] == bytes([regs.WRITE]):
            return []
        return original(self, data, bits=bits)

    monkeypatch.setattr(RegisterFileModel, "step", forgetful)
    result = link_campaign(200, seed=3)
    assert result["unintended_writes"] > 0


def test_robustness_report_shape(monkeypatch):
    monkeypatch.setattr(robustness, "FAULTS", {"encoder_storm": FAULTS["encoder_storm"]})
    report = robustness.run_benchmark(frames=50)
    assert report["frames"] == 50 and report["unintended_writes"] == 0
    assert [row["name"] for row in report["faults"]] == ["encoder_storm"]
    assert {"name", "time_to_safe_us", "recovered"} <= set(report["faults"][0])


_WRITABLE = [register for _, register in register_map()
             if register.access == "rw" and register.name != "f2"]


def _values(register):
    """Any value of ``register``, its extremes included."""
    low, high = register.limits
    return st.one_of(st.just(0), st.just(low), st.just(high), st.integers(low, high))


@settings(max_examples=6, deadline=None, database=None)
@given(st.fixed_dictionaries({register.name: _values(register) for register in _WRITABLE}),
    st.integers(-(1 << 15), (1 << 15) - 1))
def test_any_register_values_are_safe(values, f2):
    # Every control register at random values, extremes included, written within the protocol:
    # the bridge never shoots through, iref never leaves the current limit, and the loop runs
    # on (faults that the values cause are the safe outcome).
    loop = HapticLoop(DEMO_SCENARIO, "gateware")
    loop.configure()
    for name, value in values.items():
        loop.device.write(name, value)
    loop.device.write("f2", f2)
    limit = values["current_limit"]
    for _ in range(400):
        loop.advance(1)
        assert abs(loop.outputs["probe.iref"]) <= limit
    assert not loop.outputs["shoot_through"]
