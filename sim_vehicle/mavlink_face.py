"""The simulated aircraft's MAVLink face: it answers like ArduPlane for the
subset panelnav uses, so the bridge is tested end to end against it and
MAVProxy or QGroundControl can watch a simulated flight.

What it emulates (facts from ArduPlane's `GCS_MAVLink_Plane.cpp` and
`mode_guided.cpp`):
- HEARTBEAT as an ArduPilot fixed wing, with ArduPlane's custom mode numbers;
  mode changes by SET_MODE (acknowledged as ArduPilot does, COMMAND_ACK with
  the message id) or MAV_CMD_DO_SET_MODE. Supported modes: MANUAL, FBWA,
  CRUISE (hold heading and altitude; the start mode), LOITER, CIRCLE, RTL
  (loiter over home), GUIDED, TAKEOFF (climb at the climb limit to the
  TKOFF_ALT parameter, then LOITER). Any mode change clears the guided targets.
- MAV_CMD_GUIDED_CHANGE_HEADING / _ALTITUDE / _SPEED as COMMAND_INT:
  FAILED outside GUIDED; heading in [0, 360) else DENIED, heading type 0/1
  (2 cancels the hold), lateral-acceleration limit ``max(param3, 0.05)``
  m/s² bounds the turn rate to a/V (so 0 hardly turns); altitude 0 or -1
  DENIED, frames GLOBAL (AMSL) / RELATIVE_ALT / TERRAIN_ALT (flat ground at
  home); param3 = 0 takes the target at once (approached at up to the
  aircraft's climb limit), param3 > 0 re-slews the target from the current
  altitude at that rate at every step, as ArduPlane V4.7.0-dev does (so a
  climb crawls: measured on SITL); speed type
  other than airspeed or airspeed outside AIRSPEED_MIN..AIRSPEED_MAX DENIED.
  The same three as COMMAND_LONG (z in param7), as ArduPlane converts them.
- GUIDED without a heading target loiters about where it entered GUIDED, or
  about the point of a DO_REPOSITION (COMMAND_INT or _LONG; in GUIDED, or
  with the change-mode flag, which switches to GUIDED) or of a guided-mode
  MISSION_ITEM(_INT) (current = 2, MAVProxy's ``guided LAT LON ALT``).
- DO_CHANGE_SPEED (airspeed, any mode), NAV_RETURN_TO_LAUNCH (RTL),
  NAV_LOITER_UNLIM (LOITER); disarming is refused in flight unless forced
  (param2 21196), arming before the pre-arm checks pass (``prearm_until``).
- The parameter protocol for the parameters it models (`face_params`).
- Streams, per link as ArduPilot's are (a GCS asking for 4 Hz on its link
  does not slow the bridge's): SET_MESSAGE_INTERVAL, REQUEST_MESSAGE and
  REQUEST_DATA_STREAM for GLOBAL_POSITION_INT, VFR_HUD, ATTITUDE, SYS_STATUS,
  GPS_RAW_INT, BATTERY_STATUS (4/4/4/1/1/1 Hz until asked), in vehicle time;
  HOME_POSITION and AUTOPILOT_VERSION on request.
- What it does not do is said, not ignored: a mission upload is refused
  (MISSION_ACK UNSUPPORTED; a download is an empty mission), RC overrides
  and denied modes get a STATUSTEXT saying so.
- GCS failsafe (as ArduPlane with FS_GCS_ENABL=1 and a loiter action; the
  lost-link rule of DESIGN.md): in GUIDED, nothing from a ground station or
  companion (HEARTBEAT or any message of a system that sent one) for
  ``gcs_timeout_s`` of wall time → LOITER. Wall time, because heartbeats are
  1 Hz of wall time at any speed-up.
Bytes that do not parse are counted (``bad_frames``) and ignored.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil

from bridge.geodesy import LocalFrame
from sim_vehicle.autopilot import Command, loiter_command
from sim_vehicle.face_params import BY_NAME, PARAMETERS
from sim_vehicle.simulation import SimulatedVehicle

mav = mavutil.mavlink
G = 9.80665
ALTITUDE_TIME_CONSTANT_S = 2.0  # height error → climb rate, like TECS's height loop
SYSTEM_ID, COMPONENT_ID = 1, mav.MAV_COMP_ID_AUTOPILOT1
FORCE_ARM_DISARM = 21196  # ArduPilot's magic param2: arm or disarm whatever the checks

MODES = {name: number for number, name in mavutil.mode_mapping_bynumber(mav.MAV_TYPE_FIXED_WING).items()}
SUPPORTED_MODES = frozenset(MODES[n] for n in ("MANUAL", "FBWA", "CRUISE", "LOITER", "CIRCLE", "RTL", "GUIDED",
                                                "TAKEOFF"))
LOITERING = frozenset(MODES[n] for n in ("LOITER", "CIRCLE", "RTL"))
TELEMETRY = (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mav.MAVLINK_MSG_ID_VFR_HUD, mav.MAVLINK_MSG_ID_ATTITUDE,
             mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT, mav.MAVLINK_MSG_ID_BATTERY_STATUS)
ON_REQUEST = (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_HOME_POSITION, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
STREAM_GROUPS = {
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTRA3: (mav.MAVLINK_MSG_ID_BATTERY_STATUS,),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_GPS_RAW_INT),
    mav.MAV_DATA_STREAM_ALL: TELEMETRY,
}
DEFAULT_INTERVAL_S = {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25, mav.MAVLINK_MSG_ID_VFR_HUD: 0.25,
                      mav.MAVLINK_MSG_ID_ATTITUDE: 0.25, mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
                      mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0, mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0}
GUIDED_SLEWS = (mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, mav.MAV_CMD_GUIDED_CHANGE_SPEED)
MODE_COMMANDS = {mav.MAV_CMD_NAV_RETURN_TO_LAUNCH: "RTL", mav.MAV_CMD_NAV_LOITER_UNLIM: "LOITER"}
FIRMWARE_VERSION = (4 << 24) | (7 << 16) | (0 << 8)  # reports itself as the ArduPlane 4.7 it follows
FTP_NAK, FTP_UNKNOWN_COMMAND = 129, 7  # MAVLink FTP opcode and error code
NOTICE_EVERY_S = 5.0  # a refusal repeated by a GCS in a loop is said once per this much wall time
ALT_FRAMES_AMSL = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
ALT_FRAMES_RELATIVE = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                 mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


@dataclass
class GuidedTargets:
    """ArduPlane's ``guided_state``: cleared by every mode change."""

    heading_rad: float | None = None
    accel_limit_mps2: float = 0.05
    altitude_m: float | None = None  # ENU up
    location_m: tuple[float, float] | None = None  # east, north of a DO_REPOSITION: loiter there
    slew_mps: float = 0.0  # CHANGE_ALTITUDE's param3: > 0 re-slews from the current altitude every step
    airspeed_mps: float | None = None


@dataclass
class FaceCounters:
    received: int = 0
    bad_frames: int = 0
    signature_rejects: int = 0
    commands: dict[str, int] = field(default_factory=dict)


class ArduPlaneFace:
    """MAVLink links ↔ one `SimulatedVehicle`, on the vehicle's clock."""

    def __init__(self, sim: SimulatedVehicle, links: Sequence[mavutil.mavfile], frame: LocalFrame,
                 gcs_timeout_s: float = 3.0, airspeed_max_mps: float | None = None) -> None:
        """``airspeed_max_mps`` is ArduPlane's AIRSPEED_MAX, a tuning limit below
        the structural maximum: cruise + 8 m/s unless given; AIRSPEED_MIN is
        the aircraft's stall + margin."""
        self.sim = sim
        self.airspeed_min_mps = sim.params.min_airspeed_mps
        self.airspeed_max_mps = (min(sim.params.cruise_airspeed_mps + 8.0, sim.params.max_speed_mps)
                                 if airspeed_max_mps is None else airspeed_max_mps)
        self.links = list(links)
        self.frame = frame
        self.gcs_timeout_s = gcs_timeout_s
        self.gcs_failsafe = True  # FS_GCS_ENABL
        self.target_airspeed_mps: float | None = None  # DO_CHANGE_SPEED, kept across modes
        self.mode = MODES["CRUISE"]
        self.armed = True
        self.prearm_until = -math.inf  # wall-clock time before which arming is refused (pre-arm checks)
        self.takeoff_alt_m = 50.0
        self.guided = GuidedTargets()
        self.counters = FaceCounters()
        self.mode_changes: list[tuple[float, str, str]] = []  # (t, mode name, why)
        self._hold = self._capture()
        self._loiter_centre = sim.state.position[:2].copy()
        self._loiter_alt = float(sim.state.position[2])
        self._cmd_heading = sim.state.heading_rad
        self._last_gcs_wall: float | None = None
        self._gcs_systems: set[int] = set()
        self._intervals = {id(link): dict(DEFAULT_INTERVAL_S) for link in self.links}
        self._next_send = {id(link): dict.fromkeys(TELEMETRY, 0.0) for link in self.links}
        self._noticed: dict[str, float] = {}
        self._next_heartbeat = 0.0
        self._clock_kind = ""

    # -- receiving ------------------------------------------------------------
    def poll(self, max_messages: int = 500) -> None:
        """Handle what every link has received (never blocks)."""
        for link in self.links:
            for _ in range(max_messages):
                try:
                    msg = link.recv_match(blocking=False)
                except (OSError, ValueError, mav.MAVError):
                    self.counters.bad_frames += 1
                    break
                if msg is None:
                    break
                self._handle(link, msg)

    def _handle(self, link: mavutil.mavfile, msg: object) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                self.counters.signature_rejects += 1
            else:
                self.counters.bad_frames += 1
            return
        self.counters.received += 1
        if kind == "HEARTBEAT":
            if msg.type in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
                self._gcs_systems.add(msg.get_srcSystem())
                self._last_gcs_wall = time.monotonic()
            return
        if msg.get_srcSystem() in self._gcs_systems:
            self._last_gcs_wall = time.monotonic()
        if kind == "SET_MODE":
            if msg.target_system == SYSTEM_ID:
                result = self._set_mode(int(msg.custom_mode), "SET_MODE", link)
                link.mav.command_ack_send(mav.MAVLINK_MSG_ID_SET_MODE, result)
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, SYSTEM_ID):
                return
            result = self._command(link, msg, kind)
            name = mav.enums["MAV_CMD"][msg.command].name if msg.command in mav.enums["MAV_CMD"] else str(msg.command)
            self.counters.commands[name] = self.counters.commands.get(name, 0) + 1
            link.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
            return
        if kind in ("PARAM_SET", "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST"):
            if msg.target_system in (0, SYSTEM_ID):
                self._parameters(link, msg, kind)
            return
        if kind == "FILE_TRANSFER_PROTOCOL":
            if msg.target_system in (0, SYSTEM_ID):
                self._ftp_nak(link, msg)
            return
        if kind.startswith("MISSION_") or kind == "RC_CHANNELS_OVERRIDE":
            if getattr(msg, "target_system", SYSTEM_ID) in (0, SYSTEM_ID):
                self._mission_or_rc(link, msg, kind)
            return
        if kind == "REQUEST_DATA_STREAM":
            ids = STREAM_GROUPS.get(int(msg.req_stream_id), ())
            intervals = self._intervals[id(link)]
            for msg_id in ids:
                intervals[msg_id] = 1.0 / msg.req_message_rate if msg.start_stop and msg.req_message_rate else 0.0

    def _command(self, link: mavutil.mavfile, msg: object, kind: str) -> int:
        c = msg.command
        if c == mav.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return mav.MAV_RESULT_DENIED
            return self._set_mode(int(msg.param2), "DO_SET_MODE", link)
        if c in MODE_COMMANDS:
            return self._set_mode(MODES[MODE_COMMANDS[c]], mav.enums["MAV_CMD"][c].name, link)
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), msg.param2
            if msg_id not in TELEMETRY and msg_id != mav.MAVLINK_MSG_ID_HEARTBEAT:
                return mav.MAV_RESULT_UNSUPPORTED
            if msg_id in TELEMETRY:
                self._intervals[id(link)][msg_id] = (0.0 if interval_us < 0 else DEFAULT_INTERVAL_S[msg_id]
                                                     if interval_us == 0 else interval_us * 1e-6)
            return mav.MAV_RESULT_ACCEPTED
        if c in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_GET_HOME_POSITION,
                 mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            msg_id = {mav.MAV_CMD_GET_HOME_POSITION: mav.MAVLINK_MSG_ID_HOME_POSITION,
                      mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION}.get(
                          c, int(msg.param1))
            if msg_id not in TELEMETRY and msg_id not in ON_REQUEST:
                return mav.MAV_RESULT_UNSUPPORTED
            self._send(link, msg_id)
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_DO_CHANGE_SPEED:
            if int(msg.param1) not in (0, 1) or not (msg.param2 == -1 or self.airspeed_min_mps <= msg.param2
                                                     <= self.airspeed_max_mps):
                return mav.MAV_RESULT_DENIED  # ground speed, or outside AIRSPEED_MIN..MAX
            if msg.param2 != -1:
                self.target_airspeed_mps = float(msg.param2)
                self.guided.airspeed_mps = None
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_DO_REPOSITION:
            x, y, z = (msg.x * 1e-7, msg.y * 1e-7, msg.z) if kind == "COMMAND_INT" else (msg.param5, msg.param6,
                                                                                         msg.param7)
            return self._reposition(x, y, z, int(msg.param2) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE != 0,
                                    getattr(msg, "frame", mav.MAV_FRAME_GLOBAL_RELATIVE_ALT))
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(link, bool(int(msg.param1)), int(msg.param2) == FORCE_ARM_DISARM)
        if c in GUIDED_SLEWS:
            return self._guided_slew(msg, kind)
        return mav.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, link: mavutil.mavfile, arm: bool, force: bool) -> int:
        """ArduPlane: arming waits for its pre-arm checks (``prearm_until``, a
        wall-clock time a test may set); disarming in flight is refused unless forced."""
        if arm and not self.armed and time.monotonic() < self.prearm_until and not force:
            self._statustext(link, "PreArm: GPS 1: Bad fix", mav.MAV_SEVERITY_CRITICAL)
            return mav.MAV_RESULT_FAILED
        if not arm and self.armed and self.flying and not force:
            self._statustext(link, "Disarm: not while flying", mav.MAV_SEVERITY_WARNING)
            return mav.MAV_RESULT_FAILED
        self.armed = arm
        return mav.MAV_RESULT_ACCEPTED

    @property
    def flying(self) -> bool:
        return self.sim.indicated_airspeed() > self.airspeed_min_mps * 0.5 and float(self.sim.state.position[2]) > 2.0

    def _statustext(self, link: mavutil.mavfile, text: str, severity: int) -> None:
        with contextlib.suppress(OSError):
            link.mav.statustext_send(severity, text.encode()[:50])

    def _guided_slew(self, msg: object, kind: str = "COMMAND_INT") -> int:
        if self.mode != MODES["GUIDED"]:
            return mav.MAV_RESULT_FAILED
        c = msg.command
        frame = msg.frame if kind == "COMMAND_INT" else mav.MAV_FRAME_GLOBAL_RELATIVE_ALT
        if c == mav.MAV_CMD_GUIDED_CHANGE_HEADING:
            if not (0.0 <= msg.param2 < 360.0):
                return mav.MAV_RESULT_DENIED
            kind = int(msg.param1)
            if kind == 2:  # HEADING_TYPE_DEFAULT: cancel the hold
                self.guided.heading_rad = None
                return mav.MAV_RESULT_ACCEPTED
            if kind not in (0, 1):
                return mav.MAV_RESULT_DENIED
            self.guided.heading_rad = math.radians(msg.param2)
            self.guided.accel_limit_mps2 = max(float(msg.param3), 0.05)
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE:
            z = float(msg.z if kind == "COMMAND_INT" else msg.param7)
            if z == 0.0 or z == -1.0 or not math.isfinite(z):
                return mav.MAV_RESULT_DENIED
            up = self._up(z, frame)
            if up is None:
                return mav.MAV_RESULT_DENIED
            self.guided.altitude_m = up
            self.guided.slew_mps = float(msg.param3) if math.isfinite(msg.param3) and msg.param3 > 0 else 0.0
            return mav.MAV_RESULT_ACCEPTED
        if int(msg.param1) != 0:  # only SPEED_TYPE_AIRSPEED
            return mav.MAV_RESULT_DENIED
        if not (self.airspeed_min_mps <= msg.param2 <= self.airspeed_max_mps):
            return mav.MAV_RESULT_DENIED
        self.guided.airspeed_mps = float(msg.param2)
        return mav.MAV_RESULT_ACCEPTED

    def _up(self, z: float, frame: int) -> float | None:
        """An altitude of ``frame`` as ENU up (flat ground at home), or None for a frame it does not take."""
        if frame in ALT_FRAMES_AMSL:
            return z - self.frame.alt_m
        if frame in ALT_FRAMES_RELATIVE:
            return z
        return None

    def _reposition(self, lat_deg: float, lon_deg: float, z: float, change_mode: bool, frame: int) -> int:
        """Fly to a point and loiter there (ArduPlane's GUIDED location target)."""
        if self.mode != MODES["GUIDED"] and not change_mode:
            return mav.MAV_RESULT_FAILED
        if not all(math.isfinite(v) for v in (lat_deg, lon_deg)) or not (-90 <= lat_deg <= 90):
            return mav.MAV_RESULT_DENIED
        up = self._up(z, frame) if math.isfinite(z) else float(self.sim.state.position[2])
        if up is None:
            return mav.MAV_RESULT_DENIED
        if self.mode != MODES["GUIDED"]:
            self._enter(MODES["GUIDED"], "DO_REPOSITION")
        east, north, _ = self.frame.to_enu(lat_deg, lon_deg, self.frame.alt_m)
        self.guided = GuidedTargets(location_m=(east, north), altitude_m=up)
        self._loiter_centre = np.array([east, north])
        return mav.MAV_RESULT_ACCEPTED

    def _set_mode(self, number: int, why: str, link: mavutil.mavfile | None = None) -> int:
        if number not in SUPPORTED_MODES:
            name = mavutil.mode_mapping_bynumber(mav.MAV_TYPE_FIXED_WING).get(number, str(number))
            if link is not None:
                self._notice(link, f"Mode {name} not available in the sim face")
            return mav.MAV_RESULT_UNSUPPORTED if number not in MODES.values() else mav.MAV_RESULT_DENIED
        self._enter(number, why)
        return mav.MAV_RESULT_ACCEPTED

    def _notice(self, link: mavutil.mavfile, text: str, severity: int = mav.MAV_SEVERITY_WARNING) -> None:
        """A STATUSTEXT, once per `NOTICE_EVERY_S` for the same text."""
        now = time.monotonic()
        if now - self._noticed.get(text, -math.inf) >= NOTICE_EVERY_S:
            self._noticed[text] = now
            self._statustext(link, text, severity)

    # -- parameters, missions, RC ------------------------------------------------
    def _param_value(self, link: mavutil.mavfile, index: int) -> None:
        p = PARAMETERS[index]
        with contextlib.suppress(OSError):
            link.mav.param_value_send(p.name.encode(), float(p.get(self)), mav.MAV_PARAM_TYPE_REAL32,
                                      len(PARAMETERS), index)

    def _parameters(self, link: mavutil.mavfile, msg: object, kind: str) -> None:
        if kind == "PARAM_REQUEST_LIST":
            for index in range(len(PARAMETERS)):
                self._param_value(link, index)
            return
        name = str(msg.param_id)
        if kind == "PARAM_REQUEST_READ" and msg.param_index >= 0:
            if msg.param_index < len(PARAMETERS):
                self._param_value(link, int(msg.param_index))
            return
        param = BY_NAME.get(name)
        if param is None:
            return  # ArduPilot stays silent about a name it does not have
        if kind == "PARAM_SET" and param.set is not None and math.isfinite(msg.param_value) \
                and param.low <= msg.param_value <= param.high:
            param.set(self, float(msg.param_value))
        self._param_value(link, PARAMETERS.index(param))

    def _ftp_nak(self, link: mavutil.mavfile, msg: object) -> None:
        """MAVLink FTP is not offered: a NAK (UnknownCommand) at once, so a GCS
        falls back to the parameter protocol instead of timing out."""
        request = bytes(msg.payload)
        seq = int.from_bytes(request[0:2], "little")
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = request[2]  # session
        reply[3] = FTP_NAK
        reply[4] = 1  # size of the data: the error code
        reply[5] = request[3]  # the opcode refused
        reply[12] = FTP_UNKNOWN_COMMAND
        with contextlib.suppress(OSError):
            link.mav.file_transfer_protocol_send(0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply))

    def _mission_or_rc(self, link: mavutil.mavfile, msg: object, kind: str) -> None:
        if kind == "RC_CHANNELS_OVERRIDE":
            self._notice(link, "RC override ignored: the sim face has no RC")
            return
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
        if kind in ("MISSION_ITEM", "MISSION_ITEM_INT") and msg.current == 2:  # a guided-mode waypoint
            scale = 1e-7 if kind == "MISSION_ITEM_INT" else 1.0
            result = self._reposition(msg.x * scale, msg.y * scale, msg.z, True, msg.frame)
            link.mav.mission_ack_send(*source, mav.MAV_MISSION_ACCEPTED if result == mav.MAV_RESULT_ACCEPTED
                                      else mav.MAV_MISSION_ERROR, mission_type)
        elif kind == "MISSION_REQUEST_LIST":
            link.mav.mission_count_send(*source, 0, mission_type)  # no mission on board
        elif kind == "MISSION_CLEAR_ALL":
            link.mav.mission_ack_send(*source, mav.MAV_MISSION_ACCEPTED, mission_type)
        elif kind in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_SET_CURRENT"):
            self._notice(link, "Missions not supported by the sim face")
            link.mav.mission_ack_send(*source, mav.MAV_MISSION_UNSUPPORTED, mission_type)

    def _enter(self, number: int, why: str) -> None:
        st = self.sim.state
        self.mode = number
        self.guided = GuidedTargets()
        self._hold = self._capture()
        self._cmd_heading = st.heading_rad
        self._loiter_centre = np.zeros(2) if number == MODES["RTL"] else st.position[:2].copy()
        self._loiter_alt = float(st.position[2])
        self.mode_changes.append((st.t, self.mode_name, why))

    def _capture(self) -> tuple[float, float]:
        st = self.sim.state
        return st.heading_rad, float(st.position[2])

    @property
    def mode_name(self) -> str:
        return mavutil.mode_mapping_bynumber(mav.MAV_TYPE_FIXED_WING).get(self.mode, str(self.mode))

    # -- flying ---------------------------------------------------------------
    def command(self, dt_s: float) -> Command:
        """What the autopilot emulator tracks for the next step of ``dt_s``."""
        st, p = self.sim.state, self.sim.params
        if (self.mode == MODES["GUIDED"] and self.gcs_failsafe and self._last_gcs_wall is not None
                and time.monotonic() - self._last_gcs_wall > self.gcs_timeout_s):
            self._enter(MODES["LOITER"], "GCS failsafe")
        if self.mode == MODES["TAKEOFF"]:
            if st.position[2] >= self.takeoff_alt_m - 1.0:  # climbed out: loiter, as ArduPlane does
                self._enter(MODES["LOITER"], "take-off complete")
            else:
                return Command(self._hold[0] % (2 * math.pi), p.vrate_limit_mps, p.cruise_airspeed_mps)
        if self.mode in LOITERING or (self.mode == MODES["GUIDED"] and self.guided.heading_rad is None):
            c = loiter_command(p, self._loiter_centre, self._climb_target(dt_s), st)
            return Command(c.heading_rad, c.vrate_mps, self._airspeed())
        if self.mode == MODES["GUIDED"]:
            assert self.guided.heading_rad is not None
            # the lateral-acceleration limit bounds the turn rate to a / V
            max_step = self.guided.accel_limit_mps2 / max(st.airspeed_mps, 1.0) * dt_s
            error = (self.guided.heading_rad - self._cmd_heading + math.pi) % (2 * math.pi) - math.pi
            self._cmd_heading = (self._cmd_heading + max(-max_step, min(max_step, error))) % (2 * math.pi)
            heading = self._cmd_heading
        else:
            heading = self._hold[0] % (2 * math.pi)
        error_m = self._climb_target(dt_s) - float(st.position[2])
        vrate = max(-p.vrate_limit_mps, min(p.vrate_limit_mps, error_m / ALTITUDE_TIME_CONSTANT_S))
        return Command(heading, vrate, self._airspeed())

    def _airspeed(self) -> float:
        if self.guided.airspeed_mps is not None:
            return self.guided.airspeed_mps
        return self.target_airspeed_mps if self.target_airspeed_mps is not None else self.sim.params.cruise_airspeed_mps

    def _climb_target(self, dt_s: float) -> float:
        if self.mode == MODES["GUIDED"] and self.guided.altitude_m is not None:
            if self.guided.slew_mps > 0.0:  # re-slewed from where the aircraft is: one step of the rate away
                here = float(self.sim.state.position[2])
                step = self.guided.slew_mps * dt_s
                return here + max(-step, min(step, self.guided.altitude_m - here))
            return self.guided.altitude_m
        return self._loiter_alt if self.mode in LOITERING or self.mode == MODES["GUIDED"] else self._hold[1]

    # -- sending --------------------------------------------------------------
    def send_due(self, clock: float | None = None) -> None:
        """Send the HEARTBEAT (1 Hz of wall time, like a real autopilot's, so a
        link is judged alive the same at any speed-up) and each stream whose
        interval has passed on ``clock`` (vehicle time unless given: before
        the flight starts the clock stands, and telemetry runs on wall time)."""
        wall = time.monotonic()
        if wall >= self._next_heartbeat:
            self._next_heartbeat = wall + 1.0
            for link in self.links:
                self._send(link, mav.MAVLINK_MSG_ID_HEARTBEAT)
        t = self.sim.t if clock is None else clock
        if clock is not None and self._clock_kind != "wall":
            self._next_send = {id(link): dict.fromkeys(TELEMETRY, 0.0) for link in self.links}
        elif clock is None and self._clock_kind != "vehicle":
            self._next_send = {id(link): dict.fromkeys(TELEMETRY, t) for link in self.links}
        self._clock_kind = "wall" if clock is not None else "vehicle"
        for link in self.links:
            intervals, next_send = self._intervals[id(link)], self._next_send[id(link)]
            for msg_id in TELEMETRY:
                interval = intervals[msg_id]
                if interval > 0 and t >= next_send[msg_id]:
                    next_send[msg_id] = max(next_send[msg_id] + interval, t - interval)
                    self._send(link, msg_id)

    def _send(self, link: mavutil.mavfile, msg_id: int) -> None:
        with contextlib.suppress(OSError):  # a peer not known yet, a pty nobody reads: next time
            self._send_one(link, msg_id)

    def _send_one(self, link: mavutil.mavfile, msg_id: int) -> None:
        sim, st = self.sim, self.sim.state
        boot_ms = round(st.t * 1000.0)
        m = link.mav
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            if self.mode in (MODES["GUIDED"], *LOITERING):
                base |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
            if self.armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            m.heartbeat_send(mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode,
                             mav.MAV_STATE_ACTIVE)
            return
        ground = sim.ground_velocity()
        if msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.frame.to_geodetic(*st.position)
            m.global_position_int_send(boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                                       round(st.position[2] * 1000), _cm(ground[1]), _cm(ground[0]),
                                       _cm(-ground[2]), round(math.degrees(st.heading_rad) * 100) % 36000)
        elif msg_id == mav.MAVLINK_MSG_ID_VFR_HUD:
            m.vfr_hud_send(sim.indicated_airspeed(), float(np.hypot(ground[0], ground[1])),
                           round(math.degrees(st.heading_rad)) % 360, 50, float(st.position[2] + self.frame.alt_m),
                           st.vrate_mps)
        elif msg_id == mav.MAVLINK_MSG_ID_ATTITUDE:
            pitch = math.asin(max(-1.0, min(1.0, st.vrate_mps / max(st.airspeed_mps, 1.0))))
            yaw = (st.heading_rad + math.pi) % (2 * math.pi) - math.pi
            m.attitude_send(boot_ms, st.bank_rad, pitch, yaw, 0.0, 0.0, 0.0)
        elif msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_GPS
                       | mav.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE)
            m.sys_status_send(sensors, sensors, sensors, 200, 12600, 800, 90, 0, 0, 0, 0, 0, 0)
        elif msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = self.frame.to_geodetic(*st.position)
            cog = round(math.degrees(math.atan2(ground[0], ground[1])) * 100) % 36000
            m.gps_raw_int_send(round(st.t * 1e6), mav.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7), round(lon * 1e7),
                               round(alt * 1000), 80, 120, _cm(float(np.hypot(ground[0], ground[1]))), cog, 14)
        elif msg_id == mav.MAVLINK_MSG_ID_BATTERY_STATUS:
            cells = [4200, 4200, 4200] + [65535] * 7
            m.battery_status_send(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, 2500, cells, 800, -1,
                                  -1, 90)
        elif msg_id == mav.MAVLINK_MSG_ID_HOME_POSITION:
            q = [1.0, 0.0, 0.0, 0.0]
            m.home_position_send(round(self.frame.lat_deg * 1e7), round(self.frame.lon_deg * 1e7),
                                 round(self.frame.alt_m * 1000), 0.0, 0.0, 0.0, q, 0.0, 0.0, 0.0)
        elif msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
            m.autopilot_version_send(caps, FIRMWARE_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)


def _cm(v: float) -> int:
    return round(v * 100.0)
