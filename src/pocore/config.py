"""The physical constants that several layers of pocore share, in one place.

A :class:`CoreConfig` says what the core is built for and what it is attached to: its clock, the
PWM carrier, the current sensor and ADC, the encoder, the motor's torque constant and the bridge
supply. :class:`~pocore.top.Top`, :func:`~pocore.top.register_map`,
:class:`~pocore.host.device.Device`, :class:`~pocore.plant.contact.ContactScenario` and, through
its scenario, :class:`~pocore.sim.closedloop.HapticLoop` all take one, so that the gateware, the
host's unit conversions and the simulated plant cannot disagree. Single blocks take the same
quantities as plain parameters, with :data:`DEFAULT_CONFIG`'s values as their defaults.
"""

import dataclasses
import math

from ._validate import check_clock_hz, check_int, check_real

__all__ = ["CoreConfig", "DEFAULT_CONFIG", "ADC_BITS", "energy_lsb", "check_config"]

#: Bits of the ADC's conversion (an AD7476A-class converter).
ADC_BITS = 12


def energy_lsb(kt, current_lsb, counts_per_rev):
    """Return the energy of one current LSB over one count, in joules."""
    return kt * current_lsb * 2 * math.pi / counts_per_rev


@dataclasses.dataclass(frozen=True)
class CoreConfig:
    """What a core is built for, and what it is attached to.

    Members
    -------
    clk_hz : int
        System clock, in hertz. Default 24 MHz.
    pwm_hz : float
        PWM carrier, in hertz. Default 100 kHz. The carrier is centre-aligned, so the current loop
        runs at twice this rate (:attr:`loop_hz`).
    adc_vref_v : float
        The ADC's reference, in volts. Default 3.3.
    sensor_v_per_a : float
        The current sensor's sensitivity, in volts per ampere. Default 0.185 (ACS712-05B).
    counts_per_rev : int
        Encoder counts per revolution (four per line). Default 4096.
    kt_n_m_per_a : float
        The motor's torque constant, in N·m/A. Default 23.5e-3 (an RE25-class motor).
    supply_v : float
        The bridge's supply, in volts. Default 12.
    supply_divider : float
        The ratio of the supply to the voltage at the ADC's second channel (the PmodAD1's D1),
        for the supply reading of :class:`~pocore.top.Top` (``supply_channel=True``): 11 for a
        100 kΩ over 10 kΩ divider (the default), which reads up to 36.3 V at a 3.3 V reference.

    Raises
    ------
    TypeError, ValueError
        If a member has the wrong type or is out of range.
    """
    clk_hz: int = 24_000_000
    pwm_hz: float = 100e3
    adc_vref_v: float = 3.3
    sensor_v_per_a: float = 0.185
    counts_per_rev: int = 4096
    kt_n_m_per_a: float = 23.5e-3
    supply_v: float = 12.0
    supply_divider: float = 11.0

    def __post_init__(self):
        check_clock_hz(self.clk_hz)
        check_real("PWM frequency", self.pwm_hz, positive=True)
        check_real("ADC reference", self.adc_vref_v, positive=True)
        check_real("Sensor sensitivity", self.sensor_v_per_a, positive=True)
        check_int("Counts per revolution", self.counts_per_rev, minimum=1)
        check_real("Torque constant", self.kt_n_m_per_a, positive=True)
        check_real("Supply voltage", self.supply_v, positive=True)
        check_real("Supply divider", self.supply_divider, minimum=1.0)
        segment = self.clk_hz / self.loop_hz
        if segment != int(segment) or segment < 2:
            raise ValueError(f"A PWM carrier of {self.pwm_hz:g} Hz at {self.clk_hz} Hz gives "
                             f"segments of {segment:g} cycles; they must be a whole number of at "
                             f"least 2 cycles")

    @property
    def current_lsb(self):
        """Current per ADC code, in amperes: ``adc_vref_v / 2**12 / sensor_v_per_a``."""
        return self.adc_vref_v / (1 << ADC_BITS) / self.sensor_v_per_a

    @property
    def vbus_lsb_v(self):
        """Supply per ADC code of the supply channel, in volts:
        ``adc_vref_v / 2**12 * supply_divider`` (8.86 mV at the defaults)."""
        return self.adc_vref_v / (1 << ADC_BITS) * self.supply_divider

    def volts_to_vbus_code(self, volts):
        """Return the supply channel's ADC code for a supply of ``volts``, rounded and clamped
        to the 12-bit range."""
        return min(max(round(volts / self.vbus_lsb_v), 0), (1 << ADC_BITS) - 1)

    @property
    def loop_hz(self):
        """Rate of the current loop's samples, in hertz: two per carrier period."""
        return 2 * self.pwm_hz

    @property
    def loop_period_cycles(self):
        """Clock cycles per current-loop sample (a PWM segment)."""
        return int(self.clk_hz / self.loop_hz)

    @property
    def count_rad(self):
        """One encoder count, in radians."""
        return 2 * math.pi / self.counts_per_rev

    @property
    def energy_lsb(self):
        """Energy of one current LSB over one count, in joules: the PO/PC's energy unit."""
        return energy_lsb(self.kt_n_m_per_a, self.current_lsb, self.counts_per_rev)

    def amperes_to_lsb(self, amperes):
        """Return the nearest whole number of current LSBs for a current in amperes."""
        return round(amperes / self.current_lsb)

    def amperes_to_register(self, amperes, name, *, width=15):
        """Return :meth:`amperes_to_lsb` of ``amperes`` for the unsigned ``width``-bit current
        register that ``name`` sets (a limit or a cap).

        Raises
        ------
        ValueError
            If it does not fit the register.
        """
        value = self.amperes_to_lsb(amperes)
        if not 0 <= value < 1 << width:
            raise ValueError(f"{name} of {amperes:g} A does not fit its {width}-bit register: "
                             f"0 to {((1 << width) - 1) * self.current_lsb:.4g} A at "
                             f"{self.current_lsb * 1e3:.3g} mA per LSB")
        return value


#: The reference build: 24 MHz, 100 kHz carrier, ACS712-05B and a 3.3 V ADC, a 1024-line
#: encoder, an RE25-class motor on 12 V.
DEFAULT_CONFIG = CoreConfig()


def check_config(value):
    """Return ``value`` if it is a :class:`CoreConfig`.

    Raises
    ------
    TypeError
        If it is not.
    """
    if not isinstance(value, CoreConfig):
        raise TypeError(f"Configuration must be a CoreConfig, not {value!r}")
    return value
