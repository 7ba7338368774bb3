"""PX4's custom_mode encoding (px4_custom_mode.h) and the NavState <-> PX4 mode mapping.

custom_mode = main_mode << 16 | sub_mode << 24. Main modes MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4,
ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO sub modes READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5,
LAND 6. base_mode carries MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and the flags PX4 sets for the mode
(pymavlink's px4_map: 81 for position control, 29 for auto and offboard), plus SAFETY_ARMED.
"""

from __future__ import annotations

from flightstack.msg.messages import NavState

__all__ = [
    "MAIN",
    "SUB",
    "custom_mode",
    "decode_custom_mode",
    "heartbeat_mode",
    "mode_name",
    "MODE_BY_NAME",
    "FLAG_CUSTOM",
    "FLAG_ARMED",
]

MAIN = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
    "RATTITUDE": 8,
}
SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
FLAG_CUSTOM = 1
FLAG_AUTO = 4
FLAG_GUIDED = 8
FLAG_STABILIZE = 16
FLAG_MANUAL = 64
FLAG_ARMED = 128
_BASE_AUTO = FLAG_CUSTOM | FLAG_AUTO | FLAG_GUIDED | FLAG_STABILIZE  # 29
_BASE_POS = FLAG_CUSTOM | FLAG_STABILIZE | FLAG_MANUAL  # 81

#: PX4 mode names (pymavlink / MAVProxy spelling) -> (main, sub)
MODE_BY_NAME = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
    "READY": (4, 1),
    "TAKEOFF": (4, 2),
    "LOITER": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
}


def custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode of a main and sub mode."""
    return (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24


def decode_custom_mode(cm: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (int(cm) >> 16) & 0xFF, (int(cm) >> 24) & 0xFF


def mode_name(main: int, sub: int = 0) -> str:
    """PX4 mode name of (main, sub), e.g. 'MISSION'; 'MODE(m,s)' when unknown."""
    for name, (m, s) in MODE_BY_NAME.items():
        if m == main and (m != 4 or s == sub):
            return name
    return f"MODE({main},{sub})"


def heartbeat_mode(nav: NavState, landed: bool, armed: bool) -> tuple[int, int]:
    """(base_mode, custom_mode) of a HEARTBEAT for the commander's nav state.

    IDLE -> POSCTL; HOLD -> AUTO.LOITER in the air, POSCTL on the ground; TAKEOFF, MISSION, LAND, RTL ->
    the AUTO sub modes; OFFBOARD -> OFFBOARD; EMERGENCY -> AUTO.LAND (the failsafe descent).
    """
    nav = NavState(nav)
    if nav == NavState.HOLD and not landed:
        base, cm = _BASE_AUTO, custom_mode(4, 3)
    elif nav in (NavState.IDLE, NavState.HOLD):
        base, cm = _BASE_POS, custom_mode(3)
    elif nav == NavState.OFFBOARD:
        base, cm = _BASE_AUTO, custom_mode(6)
    else:
        sub = {
            NavState.TAKEOFF: 2,
            NavState.MISSION: 4,
            NavState.LAND: 6,
            NavState.RTL: 5,
            NavState.EMERGENCY: 6,
        }[nav]
        base, cm = _BASE_AUTO, custom_mode(4, sub)
    if armed:
        base |= FLAG_ARMED
    return base, cm
