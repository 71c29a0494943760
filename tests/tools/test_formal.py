# amaranth: UnusedElaboratable=no
import pytest

from pocore.pwm import PWM, DirectionGuard
from pocore.tools.formal import (
    CHECKS,
    DecoderSpec,
    EnDirPWMSpec,
    FormalError,
    RegisterFileSpec,
    check,
)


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


class EarlyDirectionGuard(DirectionGuard):
    """Changes DIR one cycle before EN has been low for the dead time: the proof must fail."""
    def elaborate(self, platform):
        m = super().elaborate(platform)
        with m.If((self.phase == self.DRAIN) & (self.remaining == 1)):
            m.d.sync += self.direction.eq(self.reverse)
        return m


def test_a_dir_change_too_early_fails_the_en_dir_proof(tmp_path, monkeypatch):
    monkeypatch.setattr(PWM, "direction_guard", property(
        lambda pwm: pwm.__dict__.setdefault("_early", EarlyDirectionGuard(6))))
    with pytest.raises(FormalError, match=r"^EnDirPWMSpec failed its prove check to depth 8:"):
        check(EnDirPWMSpec(), mode="prove", depth=8, workdir=str(tmp_path))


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
