# amaranth: UnusedElaboratable=no
import pytest

from pocore.tools.formal import CHECKS, DecoderSpec, FormalError, RegisterFileSpec, check


@pytest.mark.parametrize("name", sorted(CHECKS))
def test_property_holds(name, tmp_path):
    spec, mode, depth = CHECKS[name]
    result = check(spec(), mode=mode, depth=depth, workdir=str(tmp_path))
    assert result["mode"] == mode and result["depth"] == depth


class WrongSpec(DecoderSpec):
    """Claims that the position never changes: false, so the checker must find the motion."""
    @staticmethod
    def holds(change, step):
        return change == 0


@pytest.mark.parametrize("mode", ["bmc", "prove"])
def test_a_false_property_fails(mode, tmp_path):
    with pytest.raises(FormalError, match=r"^WrongSpec failed its .* check to depth 12:"):
        check(WrongSpec(), mode=mode, depth=12, workdir=str(tmp_path))


def test_bad_arguments():
    with pytest.raises(ValueError, match=r"^Mode must be 'prove' or 'bmc', not 'sim'$"):
        check(WrongSpec(), mode="sim", depth=4)
    with pytest.raises(ValueError, match=r"^Depth must be a positive integer, not 0$"):
        check(WrongSpec(), mode="bmc", depth=0)


def test_register_file_window_that_is_too_short_fails(tmp_path):
    # A write's replay takes up to MAX_BURST + 8 cycles: claiming 2 must fail.
    with pytest.raises(FormalError, match=r"^RegisterFileSpec failed its prove check to depth 4:"):
        check(RegisterFileSpec(window=2), mode="prove", depth=4, workdir=str(tmp_path))


def test_register_file_observe_must_be_a_bool():
    from pocore.regs import RegisterFile
    from pocore.top import register_map
    with pytest.raises(TypeError, match=r"^Observe must be a bool, not 1$"):
        RegisterFile(register_map(), observe=1)
