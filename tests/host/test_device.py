# amaranth: UnusedElaboratable=no
import pytest

from helpers import ModelTransport, sim_device
from pocore import regs
from pocore.damping import DampingMode
from pocore.host import Device, LinkError, PyFtdiTransport
from pocore.top import FAULT_BITS


def test_device_reads_writes_and_decodes_telemetry():
    device, transport = sim_device(adc_offset=-10)
    assert device.read("id") == 0x504F
    device.write("watchdog_ms", 0)
    device.write("f2", -40)
    assert device.read("f2") == -40                     # signed registers decode as such
    device.write_checked("kp", 2000)
    assert device.read("kp") == 2000
    transport.wait(300e-6)
    telemetry = device.telemetry()
    assert telemetry.iref == pytest.approx(-40 * device.current_lsb)
    assert telemetry.current == pytest.approx(-10 * device.current_lsb)
    assert telemetry.raw["status"] == 0
    assert telemetry.sample_count > 20
    assert device.read("faults") == 0
    assert len(transport.log) >= 8


def test_device_rejects_bad_values():
    device, _ = sim_device()
    with pytest.raises(ValueError, match=r"^Register 'position' is read-only$"):
        device.write("position", 1)
    with pytest.raises(ValueError, match=r"^Value 40000 does not fit register 'f2' "
                                         r"\(-32768 to 32767\)$"):
        device.write("f2", 40000)


def test_device_sets_the_damper():
    device, transport = sim_device()
    device.set_damping(2e-3, DampingMode.ALWAYS, threshold_a=0.1, release_ms=7)
    assert device.read("b_inj") == device.b_inj_from_si(2e-3) == 1965
    assert device.read("damping_mode") == DampingMode.ALWAYS.value
    assert device.read("damping_threshold") == round(0.1 / device.current_lsb)
    assert device.read("damping_release_ms") == 7
    assert device.telemetry().damping == 0.0            # no motion, no damping
    with pytest.raises(ValueError, match="beyond the largest b_inj"):
        device.set_damping(0.1)
    # A bad value leaves the damper as it was: nothing is written before every value is checked.
    frames = len(transport.log)
    with pytest.raises(ValueError, match=r"^Value 256 does not fit register 'damping_release_ms' "
                                         r"\(0 to 255\)$"):
        device.set_damping(1e-3, release_ms=256)
    with pytest.raises(ValueError, match=r"^Contact threshold must be at least 0\.0, not -0\.1$"):
        device.set_damping(1e-3, threshold_a=-0.1)
    with pytest.raises(ValueError, match=r"^Contact threshold must be finite, not nan$"):
        device.set_damping(1e-3, threshold_a=float("nan"))
    with pytest.raises(ValueError, match=r"^Axis must be at most 0, not 1$"):
        device.set_damping(1e-3, axis=1)
    assert len(transport.log) == frames


def test_device_rejects_bad_parameters():
    _, transport = sim_device()
    with pytest.raises(ValueError, match=r"^Retries must be at least 1, not 0$"):
        Device(transport, retries=0)
    with pytest.raises(TypeError, match=r"^Retries must be an integer, not 2\.0$"):
        Device(transport, retries=2.0)
    with pytest.raises(ValueError, match=r"^M-method window must be positive, not 0\.0$"):
        Device(transport, m_window_s=0)


class FlakyTransport:
    """Corrupts the first ``n`` responses."""
    def __init__(self, inner, n):
        self.inner, self.n = inner, n

    def exchange(self, data):
        reply = bytearray(self.inner.exchange(data))
        if self.n and len(reply) > 4:
            self.n -= 1
            reply[-1] ^= 0x5A
        return bytes(reply)


def test_device_retries_bad_responses():
    device, transport = sim_device()
    device.transport = FlakyTransport(transport, 2)
    assert device.read("id") == 0x504F
    device.transport = FlakyTransport(transport, 5)
    with pytest.raises(LinkError, match=r"^Read of 2 bytes at 0x00 failed: Read response has "
                                        r"a bad CRC$"):
        device.read("id")


class RecordingPort:
    """A stand-in for a pyftdi SPI port, backed by the simulation."""
    def __init__(self, transport):
        self.transport = transport
        self.sent = []

    def exchange(self, out, duplex=False):
        assert duplex
        self.sent.append(bytes(out))
        return self.transport.exchange(out)


def test_pyftdi_transport_sends_the_simulation_byte_stream():
    device, sim = sim_device()
    port = RecordingPort(sim)
    ftdi = Device(PyFtdiTransport(port=port))
    ftdi.write("watchdog_ms", 0)
    ftdi.write("f2", 123)
    assert ftdi.read("f2") == 123
    ftdi.telemetry()
    # The same calls on the simulation transport send the same bytes.
    reference, reference_sim = sim_device()
    reference.write("watchdog_ms", 0)
    reference.write("f2", 123)
    reference.read("f2")
    reference.telemetry()
    assert port.sent == [sent for sent, _ in reference_sim.log]
    assert port.sent[1] == regs.encode_write(device.map["f2"][0], (123).to_bytes(2, "little"))


def test_watchdog_through_the_driver():
    device, transport = sim_device()
    device.write("watchdog_ms", 1)
    device.write("f2", 10)
    transport.wait(1.3e-3)
    assert device.read("faults") & (1 << FAULT_BITS["watchdog"])
    device.write("f2", 10)
    device.write("faults", 0xFF)
    assert device.read("faults") == 0


def test_device_addresses_each_axis_and_every_axis():
    from pocore.models import RegisterFileModel
    from pocore.top import register_map
    rm = register_map()
    model = RegisterFileModel(regs.RegisterFile(rm, axes=3))
    for axis in range(3):
        model.banks[axis]["position"] = 1000 * axis - 5
        model.banks[axis]["axis_count"] = 3
        model.banks[axis]["features"] = 0b1001         # bits 0 and 3
    device = Device(ModelTransport(model), axes=3)
    device.write("kp", 1234, axis=2)
    device.write("f2", -7, axis=regs.ALL_AXES)
    assert device.read("kp", axis=2) == 1234 and device.read("kp") != 1234
    assert device.read("f2", axis=regs.ALL_AXES) == [-7, -7, -7]
    assert [t.position for t in device.telemetry_all()] == [-5, 995, 1995]
    assert device.telemetry(axis=1).position == 995
    assert device.read("axis_count", axis=1) == 3
    device.set_damping(1e-3, axis=1)
    assert [bank["b_inj"] for bank in model.banks] == [0, device.b_inj_from_si(1e-3), 0]
    second = device.on_axis(2)
    second.write("kd", 77)
    assert model.banks[2]["kd"] == 77 and second.read("kd") == 77
    assert second.telemetry().position == 1995 and second.current_lsb == device.current_lsb
    assert device.features() == second.features() == ("m_method", "damping")
    for bank in model.banks:
        bank["features"] = 0xFFFF                       # an unmapped address reads so
    with pytest.raises(ValueError, match=r"^The core's features register reads 0xffff, with bits "
                                         r"that name no block: a core built before that "
                                         r"register reads 0xffff there$"):
        device.features()
    with pytest.raises(ValueError, match=r"^Axis must be at most 2, not 5$"):
        device.on_axis(5)
    with pytest.raises(ValueError, match=r"^Axis must be at most 2, not 3$"):
        device.read("kp", axis=3)
    with pytest.raises(ValueError, match=r"^Axes must be at least 1, not 0$"):
        Device(ModelTransport(model), axes=0)
    # A core of one axis takes every axis as axis 0.
    single = RegisterFileModel(regs.RegisterFile(rm))
    one = Device(ModelTransport(single))
    one.write("kp", 99, axis=regs.ALL_AXES)
    assert one.read("kp", axis=regs.ALL_AXES) == [99] and single.values["kp"] == 99


def test_a_register_write_takes_an_integer_and_a_known_name():
    device, _ = sim_device()
    with pytest.raises(KeyError, match=r"No register named 'nope' in the map"):
        device.write("nope", 1)
    with pytest.raises(TypeError, match=r"^Value of register 'f2' must be an integer, not 1\.5$"):
        device.write("f2", 1.5)
    with pytest.raises(TypeError, match=r"^Value of register 'f2' must be an integer, not True$"):
        device.write("f2", True)
    device.write("f2", -5)
    assert device.read("f2") == -5


def test_set_damping_takes_a_mode_by_name():
    device, _ = sim_device()
    device.set_damping(2e-3, "always")
    assert device.read("damping_mode") == DampingMode.ALWAYS.value
    with pytest.raises(ValueError, match=r"^Damping mode must be a DampingMode, its value or "
                                         r"one of 'off', 'always', 'contact', not 'sometimes'$"):
        device.set_damping(2e-3, "sometimes")


def test_energy_source_names_the_selected_source_and_the_charged_one():
    from pocore.models import RegisterFileModel
    from pocore.top import register_map
    device = Device(ModelTransport(RegisterFileModel(regs.RegisterFile(register_map()))))
    # `control` resets to the mean source; a core without it charges a stand-in.
    assert device.energy_source(("mean_source",)) == ("mean", "mean")
    assert device.energy_source(("filtered_source",)) == ("mean", "filtered")
    assert device.energy_source(()) == ("mean", "reference")
    device.write("control", 0b0111)                     # the filtered source, the PC on
    assert device.energy_source(("mean_source",)) == ("filtered", "reference")
    assert device.energy_source(("filtered_source",)) == ("filtered", "filtered")
