"""The Dynamixel XL430-W250-T control table (Protocol 2.0), in one table.

Every address, size, access, initial value, range and unit below is from the ROBOTIS e-manual,
"XL430-W250-T", sections "Control Table of EEPROM Area" and "Control Table of RAM Area"; the bit
fields (Hardware Error Status, Shutdown, Drive Mode), the operating modes and the baud-rate codes
from the same manual's control-table descriptions, and the status-packet error field from the
e-manual's "Protocol 2.0", section "Status Packet". Both the driver (``flightstack.hal.dynamixel``)
and the simulated servo (``sim.devices.xl430_bus``) read this table; the tests check a few of its
rows against the manual independently.

EEPROM items (address < 64) can only be written with Torque Enable(64) = 0 (e-manual, "Control
Table Description", CAUTION). Multi-byte items are little-endian; items marked ``signed`` are
two's complement.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "Item",
    "TABLE",
    "ITEMS",
    "item",
    "MODEL_NUMBER_XL430_W250",
    "TABLE_SIZE",
    "EEPROM_END",
    "OPERATING_MODE",
    "BAUD_RATE_CODE",
    "BAUD_RATES",
    "HW_ERROR_BITS",
    "HWERR_INPUT_VOLTAGE",
    "HWERR_OVERHEATING",
    "HWERR_MOTOR_ENCODER",
    "HWERR_ELECTRICAL_SHOCK",
    "HWERR_OVERLOAD",
    "STATUS_ALERT",
    "STATUS_ERRORS",
    "PULSES_PER_REV",
    "VELOCITY_UNIT_RPM",
    "PWM_FULL_SCALE",
    "PWM_UNIT_PERCENT",
    "VOLTAGE_UNIT_V",
    "LOAD_UNIT_PERCENT",
    "RETURN_DELAY_UNIT_US",
    "BUS_WATCHDOG_UNIT_MS",
    "SHUTDOWN_DEFAULT",
    "decode_hw_error",
]

#: Model Number(0) of the XL430-W250 (e-manual control table, initial value 1,060).
MODEL_NUMBER_XL430_W250 = 1060

#: One past the last address (Indirect Data 56 at 661).
TABLE_SIZE = 662
#: Addresses below this are the EEPROM area (write-locked while torque is on).
EEPROM_END = 64


@dataclass(frozen=True)
class Item:
    """One control-table item.

    name      snake_case of the e-manual's data name
    address   first byte [byte address]
    size      bytes (1, 2 or 4), little-endian
    access    "R" (read only) or "RW"
    initial   initial value (None where the manual gives "-", e.g. device dependent)
    lo, hi    the manual's range (None where it gives none); limits that refer to other items
              (Goal PWM's +-PWM Limit(36), ...) hold the widest value and are checked by the device
    unit      size of one count in ``unit_name`` (1.0 where the item is a plain number)
    unit_name the unit's name as the manual writes it
    signed    two's complement
    """

    name: str
    address: int
    size: int
    access: str
    initial: int | None
    lo: int | None
    hi: int | None
    unit: float = 1.0
    unit_name: str = ""
    signed: bool = False

    @property
    def eeprom(self) -> bool:
        """True in the EEPROM area (address < 64)."""
        return self.address < EEPROM_END

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    def encode(self, value: int) -> bytes:
        """``value`` as the item's little-endian bytes (two's complement if signed)."""
        return int(value).to_bytes(self.size, "little", signed=self.signed)

    def decode(self, raw: bytes | bytearray) -> int:
        """The item's integer from its little-endian bytes."""
        return int.from_bytes(bytes(raw[: self.size]), "little", signed=self.signed)


def _i(name: str, address: int, size: int, access: str, initial: int | None, lo: int | None,
       hi: int | None, unit: float = 1.0, unit_name: str = "", signed: bool = False) -> Item:
    return Item(name, address, size, access, initial, lo, hi, unit, unit_name, signed)


_RPM = 0.229  # [rev/min] per count (Velocity Limit(44), Goal/Present Velocity)
_PWM = 0.113  # [%] per count: 885 counts = 100 % (PWM Limit(36), Goal/Present PWM)

# --- the table (e-manual "Control Table of EEPROM Area" and "... of RAM Area") ------------------
_BASE: tuple[Item, ...] = (
    # EEPROM area
    _i("model_number", 0, 2, "R", 1060, None, None),
    _i("model_information", 2, 4, "R", None, None, None),
    _i("firmware_version", 6, 1, "R", None, None, None),
    _i("id", 7, 1, "RW", 1, 0, 252),
    _i("baud_rate", 8, 1, "RW", 1, 0, 7),
    _i("return_delay_time", 9, 1, "RW", 250, 0, 254, 2.0, "us"),
    _i("drive_mode", 10, 1, "RW", 0, 0, 13),
    _i("operating_mode", 11, 1, "RW", 3, 0, 16),
    _i("secondary_id", 12, 1, "RW", 255, 0, 255),  # manual: 0 ~ 252; 255 (initial) disables it
    _i("protocol_type", 13, 1, "RW", 2, 1, 2),
    _i("homing_offset", 20, 4, "RW", 0, -1_044_479, 1_044_479, 1.0, "pulse", signed=True),
    _i("moving_threshold", 24, 4, "RW", 10, 0, 1023, _RPM, "rev/min"),
    _i("temperature_limit", 31, 1, "RW", 72, 0, 100, 1.0, "degC"),
    _i("max_voltage_limit", 32, 2, "RW", 140, 60, 140, 0.1, "V"),
    _i("min_voltage_limit", 34, 2, "RW", 60, 60, 140, 0.1, "V"),
    _i("pwm_limit", 36, 2, "RW", 885, 0, 885, _PWM, "%"),
    _i("velocity_limit", 44, 4, "RW", 265, 0, 1023, _RPM, "rev/min"),
    _i("max_position_limit", 48, 4, "RW", 4095, 0, 4095, 1.0, "pulse"),
    _i("min_position_limit", 52, 4, "RW", 0, 0, 4095, 1.0, "pulse"),
    _i("startup_configuration", 60, 1, "RW", 0, 0, 3),
    _i("shutdown", 63, 1, "RW", 52, 0, 255),
    # RAM area
    _i("torque_enable", 64, 1, "RW", 0, 0, 1),
    _i("led", 65, 1, "RW", 0, 0, 1),
    _i("status_return_level", 68, 1, "RW", 2, 0, 2),
    _i("registered_instruction", 69, 1, "R", 0, 0, 1),
    _i("hardware_error_status", 70, 1, "R", 0, None, None),
    _i("velocity_i_gain", 76, 2, "RW", 1000, 0, 16383),
    _i("velocity_p_gain", 78, 2, "RW", 100, 0, 16383),
    _i("position_d_gain", 80, 2, "RW", 4000, 0, 16383),
    _i("position_i_gain", 82, 2, "RW", 0, 0, 16383),
    _i("position_p_gain", 84, 2, "RW", 640, 0, 16383),
    _i("feedforward_2nd_gain", 88, 2, "RW", 0, 0, 16383),
    _i("feedforward_1st_gain", 90, 2, "RW", 0, 0, 16383),
    # Bus Watchdog: 0 off (and clears the error), 1 ~ 127 on [20 ms], -1 (read) = watchdog error
    _i("bus_watchdog", 98, 1, "RW", 0, -1, 127, 20.0, "ms", signed=True),
    _i("goal_pwm", 100, 2, "RW", None, -885, 885, _PWM, "%", signed=True),  # +-PWM Limit(36)
    _i("goal_velocity", 104, 4, "RW", None, -1023, 1023, _RPM, "rev/min", signed=True),
    _i("profile_acceleration", 108, 4, "RW", 0, 0, 32767, 214.577, "rev/min^2"),
    _i("profile_velocity", 112, 4, "RW", 0, 0, 32767, _RPM, "rev/min"),
    _i("goal_position", 116, 4, "RW", None, -1_048_575, 1_048_575, 1.0, "pulse", signed=True),
    _i("realtime_tick", 120, 2, "R", None, 0, 32767, 1.0, "ms"),
    _i("moving", 122, 1, "R", 0, 0, 1),
    _i("moving_status", 123, 1, "R", 0, None, None),
    _i("present_pwm", 124, 2, "R", None, None, None, _PWM, "%", signed=True),
    _i("present_load", 126, 2, "R", None, -1000, 1000, 0.1, "%", signed=True),
    _i("present_velocity", 128, 4, "R", None, None, None, _RPM, "rev/min", signed=True),
    _i("present_position", 132, 4, "R", None, None, None, 1.0, "pulse", signed=True),
    _i("velocity_trajectory", 136, 4, "R", None, None, None, _RPM, "rev/min", signed=True),
    _i("position_trajectory", 140, 4, "R", None, None, None, 1.0, "pulse", signed=True),
    _i("present_input_voltage", 144, 2, "R", None, None, None, 0.1, "V"),
    _i("present_temperature", 146, 1, "R", None, None, None, 1.0, "degC"),
    _i("backup_ready", 147, 1, "R", None, 0, 1),
)

# Indirect Address 1..28 at 168 + 2(k-1) (initial 224 + k-1), Indirect Data 1..28 at 224 + k-1;
# Indirect Address 29..56 at 578 + 2(k-29) (initial 634 + k-29), Indirect Data 29..56 at 634 + k-29.
_INDIRECT: list[Item] = []
for _k in range(1, 57):
    _a = 168 + 2 * (_k - 1) if _k <= 28 else 578 + 2 * (_k - 29)
    _d = 224 + (_k - 1) if _k <= 28 else 634 + (_k - 29)
    _INDIRECT.append(_i(f"indirect_address_{_k}", _a, 2, "RW", _d, 64, 661))
    _INDIRECT.append(_i(f"indirect_data_{_k}", _d, 1, "RW", 0, 0, 255))

#: The whole table, by address.
TABLE: tuple[Item, ...] = tuple(sorted(_BASE + tuple(_INDIRECT), key=lambda it: it.address))
#: Items by name.
ITEMS: dict[str, Item] = {it.name: it for it in TABLE}


def item(name: str) -> Item:
    """The item called ``name`` (KeyError names it if unknown)."""
    try:
        return ITEMS[name]
    except KeyError:
        raise KeyError(f"XL430 control table has no item {name!r}") from None


# --- Operating Mode(11) values (e-manual "Operating Mode(11)", XL430) --------------------------
OPERATING_MODE = {"velocity": 1, "position": 3, "extended_position": 4, "pwm": 16}

# --- Baud Rate(8) codes (e-manual "Baud Rate(8)", X series) -------------------------------------
BAUD_RATE_CODE: dict[int, int] = {
    9600: 0, 57600: 1, 115200: 2, 1_000_000: 3, 2_000_000: 4, 3_000_000: 5, 4_000_000: 6,
    4_500_000: 7,
}
BAUD_RATES: dict[int, int] = {v: k for k, v in BAUD_RATE_CODE.items()}

# --- Hardware Error Status(70) / Shutdown(63) bits (e-manual "Shutdown(63)", X series) ----------
HWERR_INPUT_VOLTAGE = 0x01  # bit 0: input voltage outside Min/Max Voltage Limit(34/32)
HWERR_OVERHEATING = 0x04  # bit 2: internal temperature above Temperature Limit(31)
HWERR_MOTOR_ENCODER = 0x08  # bit 3: motor encoder malfunction
HWERR_ELECTRICAL_SHOCK = 0x10  # bit 4: electrical shock or insufficient power to drive the motor
HWERR_OVERLOAD = 0x20  # bit 5: persistent load above the maximum output
HW_ERROR_BITS: dict[int, str] = {
    HWERR_INPUT_VOLTAGE: "input_voltage",
    HWERR_OVERHEATING: "overheating",
    HWERR_MOTOR_ENCODER: "motor_encoder",
    HWERR_ELECTRICAL_SHOCK: "electrical_shock",
    HWERR_OVERLOAD: "overload",
}
#: Shutdown(63) initial value 52 = overload | electrical shock | overheating.
SHUTDOWN_DEFAULT = HWERR_OVERLOAD | HWERR_ELECTRICAL_SHOCK | HWERR_OVERHEATING

# --- Status packet Error field (e-manual "Protocol 2.0", "Status Packet", "Error") --------------
STATUS_ALERT = 0x80  # bit 7: the device has a hardware error; see Hardware Error Status(70)
STATUS_ERRORS: dict[int, str] = {
    0x01: "result_fail",
    0x02: "instruction_error",
    0x03: "crc_error",
    0x04: "data_range_error",
    0x05: "data_length_error",
    0x06: "data_limit_error",
    0x07: "access_error",
}

# --- Units (e-manual specifications and control table) ------------------------------------------
PULSES_PER_REV = 4096  # Present Position(132): 4096 [pulse/rev] (12-bit absolute encoder)
VELOCITY_UNIT_RPM = 0.229  # Present Velocity(128): 0.229 [rev/min] per count
PWM_FULL_SCALE = 885  # PWM Limit(36) maximum: 885 counts = 100 % (0.113 % per count)
PWM_UNIT_PERCENT = 0.113
VOLTAGE_UNIT_V = 0.1  # Present Input Voltage(144), Min/Max Voltage Limit: 0.1 [V]
LOAD_UNIT_PERCENT = 0.1  # Present Load(126): 0.1 [%] of the maximum output
RETURN_DELAY_UNIT_US = 2.0  # Return Delay Time(9): 2 [us] per count
BUS_WATCHDOG_UNIT_MS = 20.0  # Bus Watchdog(98): 20 [ms] per count


def decode_hw_error(bits: int) -> list[str]:
    """Names of the Hardware Error Status(70) bits set in ``bits``."""
    return [name for bit, name in HW_ERROR_BITS.items() if bits & bit]
