# amaranth: UnusedElaboratable=no
import pytest

from pocore.formal import CHECKS, DecoderSpec, FormalError, check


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
