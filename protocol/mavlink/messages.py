"""Which MAVLink messages carry what (INTERFACES §2), as pure functions in SI units.

Depth is positive down (SPEC §1). ArduSub reports depth three ways, whose datums differ by
centimetres (LIBRARIES.md): the external pressure sensor `SCALED_PRESSURE2.press_abs` (hPa),
`VFR_HUD.alt` (−depth, m) and `GLOBAL_POSITION_INT.relative_alt` (−depth, mm). Altitude above
the floor comes from a downward `DISTANCE_SENSOR` (orientation 25, cm), tilt-compensated with
`ATTITUDE`. Every function returns None for a reading that is not valid, never raises.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

from config.settings import MavlinkSettings
from protocol.mavlink.dialect import mavlink2

ORIENTATION_DOWN = mavlink2.MAV_SENSOR_ROTATION_PITCH_270  # 25: a downward rangefinder
NO_RETURN_FRACTION = 0.98  # a range this close to max_distance is the sounder's "no echo"
SIGNAL_QUALITY_INVALID = 1  # DISTANCE_SENSOR.signal_quality: 0 unknown, 1 invalid, 100 best

DEPTH_MESSAGES: dict[str, str] = {
    "pressure": "SCALED_PRESSURE2",
    "vfr_hud": "VFR_HUD",
    "global_position": "GLOBAL_POSITION_INT",
}

MSG_ID: dict[str, int] = {
    "HEARTBEAT": mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    "SCALED_PRESSURE2": mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE2,
    "VFR_HUD": mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "DISTANCE_SENSOR": mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "SERVO_OUTPUT_RAW": mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    "RC_CHANNELS": mavlink2.MAVLINK_MSG_ID_RC_CHANNELS,
}
# RC_CHANNELS for the throttle watch (rc_override sink): a report shows whichever override
# came last, so reports in step with the tick sample one instant of its period forever, and a
# second controller's override interleaved with ours is seen in all of them or in none. At a
# rate whose period is a fraction (k + m/n, n ≥ 5) of the tick's, successive reports sample n
# evenly spread instants of it: an override holding the channel for more than 1/n of each
# period shows in one report in n or more. The candidates, first that fits.
THROTTLE_REPORT_HZ = (7.0, 6.0, 9.0, 8.0, 11.0, 13.0)
THROTTLE_REPORT_PHASES = 5  # at least this many distinct instants of the tick's period


def _finite(x: Any) -> float | None:
    """x as a float when it is a finite number, else None."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def pressure_to_depth(press_hpa: float, surface_hpa: float, density: float,
                      gravity: float) -> float:
    """Hydrostatic depth (m) for an absolute pressure: (p − p₀) / (ρ g), hPa → Pa."""
    return (press_hpa - surface_hpa) * 100.0 / (density * gravity)


def depth_to_pressure(depth_m: float, surface_hpa: float, density: float,
                      gravity: float) -> float:
    """Absolute pressure (hPa) at a depth: the inverse of `pressure_to_depth` (the SITL's)."""
    return surface_hpa + depth_m * density * gravity / 100.0


def depth_from_scaled_pressure(msg: Any, surface_hpa: float,
                               settings: MavlinkSettings) -> float | None:
    """Depth from `SCALED_PRESSURE2.press_abs` with the configured density and gravity."""
    press = _finite(getattr(msg, "press_abs", None))
    if press is None or press <= 0.0:
        return None
    return pressure_to_depth(press, surface_hpa, settings.water_density, settings.gravity)


def depth_from_vfr_hud(msg: Any) -> float | None:
    """Depth from `VFR_HUD.alt` (ArduSub reports −depth)."""
    alt = _finite(getattr(msg, "alt", None))
    return None if alt is None else -alt


def depth_from_global_position(msg: Any) -> float | None:
    """Depth from `GLOBAL_POSITION_INT.relative_alt` (mm above the surface, so negated)."""
    rel = _finite(getattr(msg, "relative_alt", None))
    return None if rel is None else -rel / 1000.0


def depth_from(msg: Any, settings: MavlinkSettings, surface_hpa: float) -> float | None:
    """Depth from whichever message the configured `depth_source` names; None otherwise."""
    kind = msg.get_type()
    if kind != DEPTH_MESSAGES[settings.depth_source]:
        return None
    if kind == "SCALED_PRESSURE2":
        return depth_from_scaled_pressure(msg, surface_hpa, settings)
    if kind == "VFR_HUD":
        return depth_from_vfr_hud(msg)
    return depth_from_global_position(msg)


def tilt_compensate(distance_m: float, roll: float, pitch: float) -> float:
    """Vertical height under a body-fixed downward beam: h = d·cos(roll)·cos(pitch)."""
    return distance_m * math.cos(roll) * math.cos(pitch)


def altitude_from_distance_sensor(msg: Any, roll: float = 0.0,
                                  pitch: float = 0.0) -> float | None:
    """Altitude above the floor (m) from a downward `DISTANCE_SENSOR`, or None if invalid.

    Valid only for orientation 25, `min_distance ≤ current_distance` below
    `NO_RETURN_FRACTION` of `max_distance` (sounders report their range, or just under it,
    when no echo came back: 4999 cm on a 50 m sounder, 65535) and `signal_quality != 1`;
    roll/pitch (rad, from ATTITUDE) tilt-compensate the slant range.
    """
    if getattr(msg, "orientation", None) != ORIENTATION_DOWN:
        return None
    if getattr(msg, "signal_quality", 0) == SIGNAL_QUALITY_INVALID:
        return None
    d = _finite(getattr(msg, "current_distance", None))
    lo = _finite(getattr(msg, "min_distance", None))
    hi = _finite(getattr(msg, "max_distance", None))
    if d is None or lo is None or hi is None or not lo <= d < NO_RETURN_FRACTION * hi:
        return None
    r, p = _finite(roll), _finite(pitch)
    if r is None or p is None or abs(r) >= math.pi / 2 or abs(p) >= math.pi / 2:
        return None
    return tilt_compensate(d / 100.0, r, p)


def attitude_from(msg: Any) -> tuple[float, float] | None:
    """(roll, pitch) in rad from ATTITUDE, or None when not finite."""
    r, p = _finite(getattr(msg, "roll", None)), _finite(getattr(msg, "pitch", None))
    return None if r is None or p is None else (r, p)


def is_armed(heartbeat: Any) -> bool:
    """The autopilot's armed flag from its HEARTBEAT base_mode."""
    return bool(int(heartbeat.base_mode) & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)


def is_autopilot_heartbeat(msg: Any, settings: MavlinkSettings) -> bool:
    """A HEARTBEAT from the configured autopilot (our system id, autopilot component)."""
    return bool(msg.get_type() == "HEARTBEAT"
            and msg.get_srcSystem() == settings.system_id
            and msg.get_srcComponent() == settings.autopilot_component_id
            and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID)


def report_phases(report_hz: float, tick_hz: float) -> int:
    """How many distinct instants of the tick's period successive reports at `report_hz`
    fall on: the denominator of the report period in tick periods (k + m/n → n; to a
    thousandth), 1 when the two rates are in step."""
    return Fraction(tick_hz / report_hz).limit_denominator(1000).denominator


def throttle_report_hz(tick_hz: float) -> float:
    """The RC_CHANNELS rate for the throttle watch: the first of `THROTTLE_REPORT_HZ` whose
    reports sample at least `THROTTLE_REPORT_PHASES` instants of the tick's period."""
    for hz in THROTTLE_REPORT_HZ:
        if report_phases(hz, tick_hz) >= THROTTLE_REPORT_PHASES:
            return hz
    return THROTTLE_REPORT_HZ[0]  # not reached for tick_hz in its range (tested)


def sensor_intervals_us(settings: MavlinkSettings) -> dict[int, int]:
    """Message id → interval (µs) to ask with MAV_CMD_SET_MESSAGE_INTERVAL at start/reboot:
    the sensors at `sensor_rate_hz`, and with the rc_override sink RC_CHANNELS for the
    throttle watch at `throttle_report_hz`."""
    interval = round(1e6 / settings.sensor_rate_hz)
    names = [DEPTH_MESSAGES[settings.depth_source], "ATTITUDE", "DISTANCE_SENSOR"]
    out = {MSG_ID[name]: interval for name in names}
    if settings.sink == "rc_override":
        out[MSG_ID["RC_CHANNELS"]] = round(1e6 / throttle_report_hz(settings.tick_hz))
    return out
