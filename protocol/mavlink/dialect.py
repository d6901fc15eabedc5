"""The one MAVLink dialect: MAVLink 2 framing and ArduPilot's `ardupilotmega` message set.

pymavlink picks MAVLink 1 or 2 from `$MAVLINK20` when a dialect is first imported, so this
module sets it once, before that import, and every other module reaches pymavlink through
here (`from protocol.mavlink.dialect import mavlink2`, `mavutil`) — import order can no longer
choose the protocol version (LIBRARIES.md). The enum values used by name are pymavlink's own,
re-exported with their types; nothing in the project copies a MAVLink number by hand.
"""

from __future__ import annotations

import os
from typing import Any, Final

os.environ["MAVLINK20"] = "1"  # before any pymavlink dialect import: MAVLink 2 everywhere

from pymavlink.dialects.v20 import ardupilotmega as _dialect

mavlink2: Any = _dialect  # the dialect module: MAVLink class, MAVLink_*_message, MAVError

# HEARTBEAT
MAV_TYPE_GCS: Final[int] = _dialect.MAV_TYPE_GCS
MAV_TYPE_SUBMARINE: Final[int] = _dialect.MAV_TYPE_SUBMARINE
MAV_TYPE_ONBOARD_CONTROLLER: Final[int] = _dialect.MAV_TYPE_ONBOARD_CONTROLLER
MAV_AUTOPILOT_INVALID: Final[int] = _dialect.MAV_AUTOPILOT_INVALID
MAV_AUTOPILOT_ARDUPILOTMEGA: Final[int] = _dialect.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final[int] = _dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MAV_MODE_FLAG_SAFETY_ARMED: Final[int] = _dialect.MAV_MODE_FLAG_SAFETY_ARMED
MAV_STATE_STANDBY: Final[int] = _dialect.MAV_STATE_STANDBY
MAV_STATE_ACTIVE: Final[int] = _dialect.MAV_STATE_ACTIVE
MAV_STATE_CRITICAL: Final[int] = _dialect.MAV_STATE_CRITICAL
MAV_COMP_ID_MISSIONPLANNER: Final[int] = _dialect.MAV_COMP_ID_MISSIONPLANNER  # 190

# COMMAND_LONG / COMMAND_INT
MAV_CMD_NAV_WAYPOINT: Final[int] = _dialect.MAV_CMD_NAV_WAYPOINT
MAV_CMD_NAV_LOITER_TIME: Final[int] = _dialect.MAV_CMD_NAV_LOITER_TIME
MAV_CMD_DO_SET_MODE: Final[int] = _dialect.MAV_CMD_DO_SET_MODE
MAV_CMD_DO_CHANGE_ALTITUDE: Final[int] = _dialect.MAV_CMD_DO_CHANGE_ALTITUDE
MAV_CMD_DO_PAUSE_CONTINUE: Final[int] = _dialect.MAV_CMD_DO_PAUSE_CONTINUE
MAV_CMD_DO_SET_MISSION_CURRENT: Final[int] = _dialect.MAV_CMD_DO_SET_MISSION_CURRENT
MAV_CMD_PREFLIGHT_CALIBRATION: Final[int] = _dialect.MAV_CMD_PREFLIGHT_CALIBRATION
MAV_CMD_MISSION_START: Final[int] = _dialect.MAV_CMD_MISSION_START
MAV_CMD_COMPONENT_ARM_DISARM: Final[int] = _dialect.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_SET_MESSAGE_INTERVAL: Final[int] = _dialect.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_USER_1: Final[int] = _dialect.MAV_CMD_USER_1  # Fathom: the identification manoeuvre
MAV_CMD_USER_2: Final[int] = _dialect.MAV_CMD_USER_2  # Fathom: join formation (docs/formation.md)

MAV_RESULT_ACCEPTED: Final[int] = _dialect.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED: Final[int] = _dialect.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_DENIED: Final[int] = _dialect.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED: Final[int] = _dialect.MAV_RESULT_UNSUPPORTED
MAV_RESULT_FAILED: Final[int] = _dialect.MAV_RESULT_FAILED

# frames
MAV_FRAME_GLOBAL: Final[int] = _dialect.MAV_FRAME_GLOBAL
MAV_FRAME_LOCAL_NED: Final[int] = _dialect.MAV_FRAME_LOCAL_NED
MAV_FRAME_GLOBAL_RELATIVE_ALT: Final[int] = _dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT
MAV_FRAME_GLOBAL_INT: Final[int] = _dialect.MAV_FRAME_GLOBAL_INT
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: Final[int] = _dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MAV_FRAME_LOCAL_OFFSET_NED: Final[int] = _dialect.MAV_FRAME_LOCAL_OFFSET_NED
MAV_FRAME_GLOBAL_TERRAIN_ALT: Final[int] = _dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT
MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: Final[int] = _dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT

# SET_POSITION_TARGET_LOCAL_NED.type_mask
POSITION_TARGET_TYPEMASK_Z_IGNORE: Final[int] = _dialect.POSITION_TARGET_TYPEMASK_Z_IGNORE
POSITION_TARGET_TYPEMASK_VZ_IGNORE: Final[int] = _dialect.POSITION_TARGET_TYPEMASK_VZ_IGNORE
POSITION_TARGET_TYPEMASK_AZ_IGNORE: Final[int] = _dialect.POSITION_TARGET_TYPEMASK_AZ_IGNORE
POSITION_TARGET_TYPEMASK_FORCE_SET: Final[int] = _dialect.POSITION_TARGET_TYPEMASK_FORCE_SET

# parameter and mission microservices
MAV_PARAM_TYPE_REAL32: Final[int] = _dialect.MAV_PARAM_TYPE_REAL32
MAV_MISSION_TYPE_MISSION: Final[int] = _dialect.MAV_MISSION_TYPE_MISSION
MAV_MISSION_ACCEPTED: Final[int] = _dialect.MAV_MISSION_ACCEPTED
MAV_MISSION_ERROR: Final[int] = _dialect.MAV_MISSION_ERROR
MAV_MISSION_UNSUPPORTED_FRAME: Final[int] = _dialect.MAV_MISSION_UNSUPPORTED_FRAME
MAV_MISSION_UNSUPPORTED: Final[int] = _dialect.MAV_MISSION_UNSUPPORTED
MAV_MISSION_INVALID_PARAM1: Final[int] = _dialect.MAV_MISSION_INVALID_PARAM1
MAV_MISSION_INVALID_PARAM2: Final[int] = _dialect.MAV_MISSION_INVALID_PARAM2
MAV_MISSION_INVALID_PARAM7: Final[int] = _dialect.MAV_MISSION_INVALID_PARAM7
MAV_MISSION_INVALID_SEQUENCE: Final[int] = _dialect.MAV_MISSION_INVALID_SEQUENCE
MAV_MISSION_DENIED: Final[int] = _dialect.MAV_MISSION_DENIED
MAV_MISSION_OPERATION_CANCELLED: Final[int] = _dialect.MAV_MISSION_OPERATION_CANCELLED

# MAVLink FTP (FILE_TRANSFER_PROTOCOL's payload): the opcodes and NAK error codes
MAV_FTP_OPCODE_TERMINATESESSION: Final[int] = _dialect.MAV_FTP_OPCODE_TERMINATESESSION
MAV_FTP_OPCODE_RESETSESSION: Final[int] = _dialect.MAV_FTP_OPCODE_RESETSESSION
MAV_FTP_OPCODE_LISTDIRECTORY: Final[int] = _dialect.MAV_FTP_OPCODE_LISTDIRECTORY
MAV_FTP_OPCODE_OPENFILERO: Final[int] = _dialect.MAV_FTP_OPCODE_OPENFILERO
MAV_FTP_OPCODE_READFILE: Final[int] = _dialect.MAV_FTP_OPCODE_READFILE
MAV_FTP_OPCODE_CREATEFILE: Final[int] = _dialect.MAV_FTP_OPCODE_CREATEFILE
MAV_FTP_OPCODE_WRITEFILE: Final[int] = _dialect.MAV_FTP_OPCODE_WRITEFILE
MAV_FTP_OPCODE_REMOVEFILE: Final[int] = _dialect.MAV_FTP_OPCODE_REMOVEFILE
MAV_FTP_OPCODE_CREATEDIRECTORY: Final[int] = _dialect.MAV_FTP_OPCODE_CREATEDIRECTORY
MAV_FTP_OPCODE_REMOVEDIRECTORY: Final[int] = _dialect.MAV_FTP_OPCODE_REMOVEDIRECTORY
MAV_FTP_OPCODE_OPENFILEWO: Final[int] = _dialect.MAV_FTP_OPCODE_OPENFILEWO
MAV_FTP_OPCODE_TRUNCATEFILE: Final[int] = _dialect.MAV_FTP_OPCODE_TRUNCATEFILE
MAV_FTP_OPCODE_RENAME: Final[int] = _dialect.MAV_FTP_OPCODE_RENAME
MAV_FTP_OPCODE_CALCFILECRC: Final[int] = _dialect.MAV_FTP_OPCODE_CALCFILECRC
MAV_FTP_OPCODE_BURSTREADFILE: Final[int] = _dialect.MAV_FTP_OPCODE_BURSTREADFILE
MAV_FTP_OPCODE_ACK: Final[int] = _dialect.MAV_FTP_OPCODE_ACK
MAV_FTP_OPCODE_NAK: Final[int] = _dialect.MAV_FTP_OPCODE_NAK
MAV_FTP_ERR_INVALIDSESSION: Final[int] = _dialect.MAV_FTP_ERR_INVALIDSESSION
MAV_FTP_ERR_UNKNOWNCOMMAND: Final[int] = _dialect.MAV_FTP_ERR_UNKNOWNCOMMAND
MAV_FTP_ERR_FILEPROTECTED: Final[int] = _dialect.MAV_FTP_ERR_FILEPROTECTED
MAV_FTP_ERR_FILENOTFOUND: Final[int] = _dialect.MAV_FTP_ERR_FILENOTFOUND

# sensors
MAV_SENSOR_ROTATION_PITCH_270: Final[int] = _dialect.MAV_SENSOR_ROTATION_PITCH_270  # down

# ArduSub's custom modes (HEARTBEAT.custom_mode of a submarine)
SUB_MODE_MANUAL: Final[int] = _dialect.SUB_MODE_MANUAL


def __getattr__(name: str) -> Any:
    """`mavutil`, imported on first use (connections for tools and tests: ~60 ms the daemon
    does not need), always after `$MAVLINK20` above."""
    if name == "mavutil":
        from pymavlink import mavutil

        return mavutil
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
