"""PX4's conventions as data: the one home for mode encoding, ports, stream rates and parameters.

Everything here was measured on PX4 SITL 1.17.0-dev (SIH quadrotor) on its API/offboard link; see
``docs/px4-conformance.md`` and the captures it cites. The GCS link's streams are PX4's source
(cited where they are defined). Both the emulator (``sim``) and the ground
station (``gcs``) read these values from here and nowhere else.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum, IntFlag
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pymavlink.dialects.v20.common import MAVLink_message

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_AUTOPILOT1 = 1
# A GCS heartbeat: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID (what QGroundControl and MAVSDK send).
MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8


class BaseMode(IntFlag):
    """HEARTBEAT.base_mode bits (MAV_MODE_FLAG)."""

    CUSTOM_MODE_ENABLED = 0x01
    TEST_ENABLED = 0x02
    AUTO_ENABLED = 0x04
    GUIDED_ENABLED = 0x08
    STABILIZE_ENABLED = 0x10
    HIL_ENABLED = 0x20
    MANUAL_INPUT_ENABLED = 0x40
    SAFETY_ARMED = 0x80


class MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


# HEARTBEAT.custom_mode as PX4's px4_custom_mode union: the main mode in bits 16-23, the sub mode
# in bits 24-31 (bits 0-15 reserved).
CUSTOM_MODE_MAIN_SHIFT = 16
CUSTOM_MODE_SUB_SHIFT = 24
CUSTOM_MODE_MAIN_MASK = 0xFF << CUSTOM_MODE_MAIN_SHIFT  # 0x00FF0000
CUSTOM_MODE_SUB_MASK = 0xFF << CUSTOM_MODE_SUB_SHIFT  # 0xFF000000


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode = main << 16 | sub << 24 (PX4's px4_custom_mode union)."""
    return (int(main) << CUSTOM_MODE_MAIN_SHIFT) | (int(sub) << CUSTOM_MODE_SUB_SHIFT)


class Px4Mode(IntEnum):
    """The flight modes a formation mission meets, as their HEARTBEAT.custom_mode value."""

    POSCTL = encode_custom_mode(MainMode.POSCTL)
    OFFBOARD = encode_custom_mode(MainMode.OFFBOARD)
    AUTO_TAKEOFF = encode_custom_mode(MainMode.AUTO, AutoSubMode.TAKEOFF)
    AUTO_LOITER = encode_custom_mode(MainMode.AUTO, AutoSubMode.LOITER)
    AUTO_LAND = encode_custom_mode(MainMode.AUTO, AutoSubMode.LAND)
    AUTO_RTL = encode_custom_mode(MainMode.AUTO, AutoSubMode.RTL)


def is_autopilot_heartbeat(msg: MAVLink_message) -> bool:
    """Whether a decoded message is a flight controller's HEARTBEAT (:func:`is_autopilot`)."""
    return msg.get_type() == "HEARTBEAT" and is_autopilot(msg.get_srcComponent(), msg.autopilot)


def is_autopilot(compid: int, autopilot: int) -> bool:
    """Whether a HEARTBEAT from component ``compid`` with field ``autopilot`` is a flight
    controller's: component AUTOPILOT1 and an autopilot type (a camera, gimbal or another GCS on
    the same system id is not one)."""
    return compid == MAV_COMP_ID_AUTOPILOT1 and autopilot != MAV_AUTOPILOT_INVALID


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT.custom_mode."""
    main = (custom_mode & CUSTOM_MODE_MAIN_MASK) >> CUSTOM_MODE_MAIN_SHIFT
    return main, (custom_mode & CUSTOM_MODE_SUB_MASK) >> CUSTOM_MODE_SUB_SHIFT


def mode_name(custom_mode: int) -> str:
    """'OFFBOARD', 'AUTO.LOITER', ... as QGroundControl names them; 'MODE(0x...)' when unknown."""
    main, sub = decode_custom_mode(custom_mode)
    try:
        name = MainMode(main).name
    except ValueError:
        return f"MODE(0x{custom_mode:08x})"
    if main == MainMode.AUTO:
        try:
            return f"AUTO.{AutoSubMode(sub).name}"
        except ValueError:
            return f"AUTO.{sub}"
    return name


class SystemStatus(IntEnum):
    """HEARTBEAT.system_status (MAV_STATE) values PX4 uses."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6


class LandedState(IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class AckResult(IntEnum):
    """COMMAND_ACK.result (MAV_RESULT)."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


# SYS_STATUS.onboard_control_sensors_health bit PX4 sets when pre-arm checks pass.
SYS_STATUS_PREARM_CHECK = 0x10000000

# --- Ports of PX4 SITL's API/offboard link, instance i (0-based): PX4 binds 14580+i and sends to
# 14540+i; the remote port is capped at 14549 (px4-rc.mavlink: "udp_offboard_port_remote").
API_LOCAL_PORT_BASE = 14580
API_REMOTE_PORT_BASE = 14540
API_REMOTE_PORT_MAX = 14549
# SIH's display link: ground truth (HIL_STATE_QUATERNION, 25 Hz) from 19450 + i to 19410 + i.
TRUTH_REMOTE_PORT_BASE = 19410
# --- PX4 SITL's GCS link, instance i: a second MAVLink instance in normal mode binding 18570+i
# (px4-rc.mavlink: "udp_gcs_port_local") and sending to 127.0.0.1:14550, mavlink's default remote
# port, where QGroundControl listens (also MAVLink routers' default endpoint). Every instance
# sends there: a GCS tells the vehicles apart by system id.
GCS_LINK_LOCAL_PORT_BASE = 18570
GCS_PORT = 14550


def api_remote_port(instance: int) -> int:
    """UDP port a PX4 SITL instance sends its API link to (where a GCS / MAVSDK listens)."""
    return min(API_REMOTE_PORT_BASE + instance, API_REMOTE_PORT_MAX)


def system_id(instance: int) -> int:
    """MAV_SYS_ID of PX4 SITL instance i."""
    return instance + 1


# --- Default streams of the API link while disarmed, Hz (FACTS.md, "Default streams"): PX4's
# onboard mode (mavlink_main.cpp, streams_mode_onboard), as measured.
DEFAULT_STREAM_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "ALTITUDE": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "TIMESYNC": 10.0,
    "VFR_HUD": 10.0,
    "GPS_RAW_INT": 8.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "HEARTBEAT": 1.0,
    "ESTIMATOR_STATUS": 1.0,
    "MISSION_CURRENT": 1.0,
    "PING": 1.0,
    "SCALED_PRESSURE": 1.0,
    "SYSTEM_TIME": 1.0,
    "BATTERY_STATUS": 0.5,
    "CURRENT_MODE": 0.5,
    "HOME_POSITION": 0.5,
    "VIBRATION": 0.5,
}

# --- Default streams of the GCS link, Hz: PX4's normal mode (src/modules/mavlink/mavlink_main.cpp,
# streams_mode_normal; PX4-Autopilot commit 002d0ab4fd), limited to the streams SITL sends on its
# API link above (the others need sensors or state SIH has not: RC, ADSB, gimbal, wind ...), plus
# HEARTBEAT (1 Hz on every link, mavlink_main.cpp) and MISSION_CURRENT (the mission manager of
# every link, 1 Hz).
NORMAL_STREAM_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 5.0,
    "VFR_HUD": 4.0,
    "ATTITUDE_TARGET": 2.0,
    "POSITION_TARGET_LOCAL_NED": 1.5,
    "ALTITUDE": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "LOCAL_POSITION_NED": 1.0,
    "SCALED_PRESSURE": 1.0,
    "SERVO_OUTPUT_RAW": 1.0,
    "SYS_STATUS": 1.0,
    "HEARTBEAT": 1.0,
    "MISSION_CURRENT": 1.0,
    "BATTERY_STATUS": 0.5,
    "CURRENT_MODE": 0.5,
    "ESTIMATOR_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "PING": 0.1,
    "VIBRATION": 0.1,
}
# PX4 SITL raises seven of them on its GCS link right after starting it
# (ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink: "mavlink stream -r 50 -s ... -u
# $udp_gcs_port_local"; its RC_CHANNELS 20 Hz and OPTICAL_FLOW_RAD 10 Hz need an RC and a flow
# sensor SIH has not), so QGroundControl draws smooth tracks.
SITL_GCS_LINK_STREAM_RATES_HZ: dict[str, float] = NORMAL_STREAM_RATES_HZ | dict.fromkeys(
    (
        "POSITION_TARGET_LOCAL_NED",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "ATTITUDE_TARGET",
        "SERVO_OUTPUT_RAW",
    ),
    50.0,
)

# The GCS link's stream sets by name (sim serve --gcs-link-rates): PX4's normal mode, which the
# emulator sends by default (a fleet at --speed 2 stays within one core), or SITL's raises.
GCS_LINK_STREAM_SETS: dict[str, dict[str, float]] = {
    "normal": NORMAL_STREAM_RATES_HZ,
    "sitl": SITL_GCS_LINK_STREAM_RATES_HZ,
}

# What the formation law needs from each vehicle, Hz: requested by the GCS with
# SET_MESSAGE_INTERVAL at connection (at or above the control rate).
CONTROL_STREAM_RATES_HZ: dict[str, float] = {
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE": 50.0,
}

ONE_G = 9.80665  # PX4's CONSTANTS_ONE_G (m/s^2)

# --- Parameters: the documented subset the emulator serves and the GCS reads.
# name -> (MAV_PARAM_TYPE, PX4 default).
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
PARAM_DEFAULTS: dict[str, tuple[int, float]] = {
    "COM_OF_LOSS_T": (MAV_PARAM_TYPE_REAL32, 1.0),
    "COM_OBL_RC_ACT": (MAV_PARAM_TYPE_INT32, 0),
    "COM_DISARM_LAND": (MAV_PARAM_TYPE_REAL32, 2.0),
    "MPC_THR_HOVER": (MAV_PARAM_TYPE_REAL32, 0.5),
    "MPC_TILTMAX_AIR": (MAV_PARAM_TYPE_REAL32, 45.0),
    "MPC_THR_MAX": (MAV_PARAM_TYPE_REAL32, 1.0),
    "MPC_THR_MIN": (MAV_PARAM_TYPE_REAL32, 0.12),
    "MPC_LAND_SPEED": (MAV_PARAM_TYPE_REAL32, 0.7),
    "MIS_TAKEOFF_ALT": (MAV_PARAM_TYPE_REAL32, 2.5),
    "MAV_SYS_ID": (MAV_PARAM_TYPE_INT32, 1),
    # Read by the GCSs of the offboard_loss / offboard_attitude captures; PX4 SITL defaults.
    "COM_FAIL_ACT_T": (MAV_PARAM_TYPE_REAL32, 5.0),
    "NAV_RCL_ACT": (MAV_PARAM_TYPE_INT32, 2),
    "COM_RC_IN_MODE": (MAV_PARAM_TYPE_INT32, 1),
    "NAV_DLL_ACT": (MAV_PARAM_TYPE_INT32, 0),
    "COM_RCL_EXCEPT": (MAV_PARAM_TYPE_INT32, 0),
    "MPC_USE_HTE": (MAV_PARAM_TYPE_INT32, 1),
    # Commander: auto-disarm when armed on the ground without taking off (s).
    "COM_DISARM_PRFLT": (MAV_PARAM_TYPE_REAL32, 10.0),
    # Multicopter position control (mc_pos_control_params.c defaults, PX4 1.17).
    "MPC_XY_P": (MAV_PARAM_TYPE_REAL32, 0.95),
    "MPC_Z_P": (MAV_PARAM_TYPE_REAL32, 1.0),
    "MPC_XY_VEL_P_ACC": (MAV_PARAM_TYPE_REAL32, 1.8),
    "MPC_XY_VEL_I_ACC": (MAV_PARAM_TYPE_REAL32, 0.4),
    "MPC_XY_VEL_D_ACC": (MAV_PARAM_TYPE_REAL32, 0.2),
    "MPC_Z_VEL_P_ACC": (MAV_PARAM_TYPE_REAL32, 4.0),
    "MPC_Z_VEL_I_ACC": (MAV_PARAM_TYPE_REAL32, 2.0),
    "MPC_Z_VEL_D_ACC": (MAV_PARAM_TYPE_REAL32, 0.0),
    "MPC_XY_VEL_MAX": (MAV_PARAM_TYPE_REAL32, 12.0),
    "MPC_Z_VEL_MAX_UP": (MAV_PARAM_TYPE_REAL32, 3.0),
    "MPC_Z_VEL_MAX_DN": (MAV_PARAM_TYPE_REAL32, 1.5),
    "MPC_THR_XY_MARG": (MAV_PARAM_TYPE_REAL32, 0.3),
    "MPC_TKO_SPEED": (MAV_PARAM_TYPE_REAL32, 1.5),
    "MPC_LAND_CRWL": (MAV_PARAM_TYPE_REAL32, 0.3),
    "MPC_LAND_ALT3": (MAV_PARAM_TYPE_REAL32, 1.0),
    "MPC_SPOOLUP_TIME": (MAV_PARAM_TYPE_REAL32, 1.0),
    # Multicopter attitude control (mc_att_control_params.c): P on the angle error (1/s); 4.0
    # since PX4-Autopilot PR #24968 (June 2025, before the captured v1.17 build), 6.5 before.
    # The captured acceleration response fits this: lag 0.20 s (docs/px4-conformance.md).
    "MC_ROLL_P": (MAV_PARAM_TYPE_REAL32, 4.0),
    "MC_PITCH_P": (MAV_PARAM_TYPE_REAL32, 4.0),
}


def param_to_wire(value: float, param_type: int) -> float:
    """PARAM_VALUE.param_value as PX4 sends it: integers bytewise in the float's 4 bytes."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


# PX4 parameters the ground station reads from each vehicle instead of assuming PX4's defaults,
# with the bounds PX4's parameter reference documents (mc_pos_control_params.c, PX4 1.17): the
# hover thrust (attitude setpoints), the velocity loop's P gains (velocity setpoints), the
# velocity limits PX4 clips its setpoints to, the tilt limit and the thrust margin it keeps
# for the horizontal part.
READ_PARAMS: dict[str, tuple[float, float]] = {
    "MPC_THR_HOVER": (0.1, 0.8),
    "MPC_XY_VEL_P_ACC": (1.2, 5.0),
    "MPC_Z_VEL_P_ACC": (2.0, 15.0),
    "MPC_XY_VEL_MAX": (0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": (0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": (0.5, 4.0),
    "MPC_TILTMAX_AIR": (20.0, 89.0),
    "MPC_THR_XY_MARG": (0.0, 0.5),
}


def param_from_wire(wire: float, param_type: int) -> float:
    """Inverse of :func:`param_to_wire`."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


# --- Offboard: COM_OF_LOSS_T measured as 1.09 s from the last setpoint to failsafe (1.0 s + the
# commander's 10 Hz check); PX4's fallback with no RC is POSCTL, which descends and lands.
OFFBOARD_LOSS_CHECK_PERIOD_S = 0.1
FAILSAFE_DESCENT_RATE_MPS = 0.75
BOOT_UNTIL_READY_S = 4.5
# Land detector (MulticopterLandDetector): ground contact held this long = "Landing detected".
LAND_DETECT_HOLD_S = 1.0
# Default home of PX4 SITL (PX4_HOME_LAT/LON/ALT), the fleet's geodetic reference.
DEFAULT_HOME = (47.397742, 8.545594, 488.0)

# --- AUTOPILOT_VERSION: PX4 1.17 sends flight_sw_version 0x01110000 (1.17.0 dev) and
# capabilities 0xE8FF (commands capture). An emulator keeps the capabilities and the PX4 version
# it behaves like, and names itself in the custom version bytes.
AUTOPILOT_CAPABILITIES = 0xE8FF
FLIGHT_SW_VERSION = 0x01110000

# SYS_STATUS sensor words of PX4 SITL (telemetry_idle capture); PREARM_CHECK is in the health
# word only once the vehicle is ready.
SYS_STATUS_SENSORS_PRESENT = 33570863
SYS_STATUS_SENSORS_ENABLED = 33636399
SYS_STATUS_SENSORS_HEALTH = 320915519


class Severity(IntEnum):
    """STATUSTEXT.severity (MAV_SEVERITY)."""

    CRITICAL = 2
    WARNING = 4
    INFO = 6


# STATUSTEXTs PX4 sends on the API link; those duplicating an EVENT end in a tab.
TEXT_ARMING_DENIED = "Arming denied: Resolve system health failures first\t"
TEXT_ARMED = "Armed by external command\t"
TEXT_DISARMED = "Disarmed by external command\t"
TEXT_DISARMED_LANDING = "Disarmed by landing\t"
TEXT_DISARMED_PREFLIGHT = "Disarmed by auto preflight disarming\t"
TEXT_TAKEOFF_DETECTED = "Takeoff detected\t"
TEXT_LANDING_DETECTED = "Landing detected\t"
TEXT_LANDING = "Landing at current position\t"
TEXT_FAILSAFE = "Failsafe activated\t"
TEXT_DISARM_DENIED = "Disarming denied: not landed\t"
STATUSTEXT_CHUNK = 50  # PX4 splits longer texts into 50-char STATUSTEXT chunks (chunk_seq)


def takeoff_altitude_text(alt_m: float) -> str:
    """What PX4 says on NAV_TAKEOFF without an altitude."""
    return f"Using default takeoff altitude: {alt_m:.1f} m\t"


def offboard_frame_unsupported_text(frame: int) -> str:
    """PX4's mavlink_receiver rejection of a SET_POSITION_TARGET_LOCAL_NED frame."""
    return f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported\t"


TEXT_OFFBOARD_FORCE = "SET_POSITION_TARGET_LOCAL_NED force not supported\t"
TEXT_OFFBOARD_INVALID = "SET_POSITION_TARGET_LOCAL_NED invalid\t"
# SET_POSITION_TARGET_LOCAL_NED frames PX4 accepts (mavlink_receiver.cpp); others are rejected.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8

# SET_POSITION_TARGET_LOCAL_NED.type_mask bits (POSITION_TARGET_TYPEMASK).
TYPEMASK_X_IGNORE = 1
TYPEMASK_Y_IGNORE = 2
TYPEMASK_Z_IGNORE = 4
TYPEMASK_VX_IGNORE = 8
TYPEMASK_VY_IGNORE = 16
TYPEMASK_VZ_IGNORE = 32
TYPEMASK_AX_IGNORE = 64
TYPEMASK_AY_IGNORE = 128
TYPEMASK_AZ_IGNORE = 256
TYPEMASK_FORCE_SET = 512
TYPEMASK_YAW_IGNORE = 1024
TYPEMASK_YAW_RATE_IGNORE = 2048
TYPEMASK_POSITION = 7
TYPEMASK_VELOCITY = 56
TYPEMASK_ACCELERATION = 448
# Acceleration only with yaw (measured: 2111 flies), velocity only with yaw (MAVSDK: 2503).
TYPEMASK_ACCEL_ONLY = TYPEMASK_POSITION | TYPEMASK_VELOCITY | TYPEMASK_YAW_RATE_IGNORE
TYPEMASK_VELOCITY_ONLY = TYPEMASK_POSITION | TYPEMASK_ACCELERATION | TYPEMASK_YAW_RATE_IGNORE
TYPEMASK_POSITION_VELOCITY = TYPEMASK_ACCELERATION | TYPEMASK_YAW_RATE_IGNORE  # 2496
# SET_ATTITUDE_TARGET.type_mask (ATTITUDE_TARGET_TYPEMASK): ignore body rates, use attitude and
# thrust; the thrust and attitude ignore bits keep the previous value.
ATTITUDE_TARGET_IGNORE_RATES = 0b0000_0111
ATTITUDE_TARGET_IGNORE_THRUST = 0x40
ATTITUDE_TARGET_IGNORE_ATTITUDE = 0x80

DEG = math.pi / 180.0
