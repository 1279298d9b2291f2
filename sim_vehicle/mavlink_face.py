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
- GUIDED without a heading target loiters about where it entered GUIDED.
- Streams: SET_MESSAGE_INTERVAL, REQUEST_MESSAGE and REQUEST_DATA_STREAM for
  GLOBAL_POSITION_INT, VFR_HUD, ATTITUDE, SYS_STATUS (4/4/4/1 Hz until asked),
  in vehicle time.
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
             mav.MAVLINK_MSG_ID_SYS_STATUS)
STREAM_GROUPS = {
    mav.MAV_DATA_STREAM_POSITION: (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,),
    mav.MAV_DATA_STREAM_EXTRA1: (mav.MAVLINK_MSG_ID_ATTITUDE,),
    mav.MAV_DATA_STREAM_EXTRA2: (mav.MAVLINK_MSG_ID_VFR_HUD,),
    mav.MAV_DATA_STREAM_EXTENDED_STATUS: (mav.MAVLINK_MSG_ID_SYS_STATUS,),
    mav.MAV_DATA_STREAM_ALL: TELEMETRY,
}
DEFAULT_INTERVAL_S = {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25, mav.MAVLINK_MSG_ID_VFR_HUD: 0.25,
                      mav.MAVLINK_MSG_ID_ATTITUDE: 0.25, mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0}
ALT_FRAMES_AMSL = frozenset({mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT})
ALT_FRAMES_RELATIVE = frozenset({mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                 mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})


@dataclass
class GuidedTargets:
    """ArduPlane's ``guided_state``: cleared by every mode change."""

    heading_rad: float | None = None
    accel_limit_mps2: float = 0.05
    altitude_m: float | None = None  # ENU up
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
        self._intervals = dict(DEFAULT_INTERVAL_S)
        self._next_send = {msg_id: 0.0 for msg_id in TELEMETRY}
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
                result = self._set_mode(int(msg.custom_mode), "SET_MODE")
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
        if kind == "PARAM_SET":
            if msg.target_system == SYSTEM_ID and msg.param_id == "TKOFF_ALT" and math.isfinite(msg.param_value):
                self.takeoff_alt_m = float(msg.param_value)
            if msg.param_id == "TKOFF_ALT":
                link.mav.param_value_send(b"TKOFF_ALT", self.takeoff_alt_m, mav.MAV_PARAM_TYPE_REAL32, 1, 0)
            return
        if kind == "REQUEST_DATA_STREAM":
            ids = STREAM_GROUPS.get(int(msg.req_stream_id), ())
            for msg_id in ids:
                self._intervals[msg_id] = 1.0 / msg.req_message_rate if msg.start_stop and msg.req_message_rate else 0.0

    def _command(self, link: mavutil.mavfile, msg: object, kind: str) -> int:
        c = msg.command
        if c == mav.MAV_CMD_DO_SET_MODE:
            if not int(msg.param1) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return mav.MAV_RESULT_DENIED
            return self._set_mode(int(msg.param2), "DO_SET_MODE")
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(msg.param1), msg.param2
            if msg_id not in TELEMETRY and msg_id != mav.MAVLINK_MSG_ID_HEARTBEAT:
                return mav.MAV_RESULT_UNSUPPORTED
            if msg_id in TELEMETRY:
                self._intervals[msg_id] = (0.0 if interval_us < 0 else DEFAULT_INTERVAL_S[msg_id] if interval_us == 0
                                           else interval_us * 1e-6)
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(msg.param1)
            if msg_id not in TELEMETRY and msg_id != mav.MAVLINK_MSG_ID_HEARTBEAT:
                return mav.MAV_RESULT_UNSUPPORTED
            self._send(link, msg_id)
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(link, bool(int(msg.param1)), int(msg.param2) == FORCE_ARM_DISARM)
        if kind == "COMMAND_INT" and c in (mav.MAV_CMD_GUIDED_CHANGE_HEADING, mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE,
                                           mav.MAV_CMD_GUIDED_CHANGE_SPEED):
            return self._guided_slew(msg)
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

    def _guided_slew(self, msg: object) -> int:
        if self.mode != MODES["GUIDED"]:
            return mav.MAV_RESULT_FAILED
        c = msg.command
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
            z = float(msg.z)
            if z == 0.0 or z == -1.0 or not math.isfinite(z):
                return mav.MAV_RESULT_DENIED
            if msg.frame in ALT_FRAMES_AMSL:
                self.guided.altitude_m = z - self.frame.alt_m
            elif msg.frame in ALT_FRAMES_RELATIVE:
                self.guided.altitude_m = z
            else:
                return mav.MAV_RESULT_DENIED
            self.guided.slew_mps = float(msg.param3) if math.isfinite(msg.param3) and msg.param3 > 0 else 0.0
            return mav.MAV_RESULT_ACCEPTED
        if int(msg.param1) != 0:  # only SPEED_TYPE_AIRSPEED
            return mav.MAV_RESULT_DENIED
        if not (self.airspeed_min_mps <= msg.param2 <= self.airspeed_max_mps):
            return mav.MAV_RESULT_DENIED
        self.guided.airspeed_mps = float(msg.param2)
        return mav.MAV_RESULT_ACCEPTED

    def _set_mode(self, number: int, why: str) -> int:
        if number not in SUPPORTED_MODES:
            return mav.MAV_RESULT_UNSUPPORTED if number not in MODES.values() else mav.MAV_RESULT_DENIED
        self._enter(number, why)
        return mav.MAV_RESULT_ACCEPTED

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
        if (self.mode == MODES["GUIDED"] and self._last_gcs_wall is not None
                and time.monotonic() - self._last_gcs_wall > self.gcs_timeout_s):
            self._enter(MODES["LOITER"], "GCS failsafe")
        if self.mode == MODES["TAKEOFF"]:
            if st.position[2] >= self.takeoff_alt_m - 1.0:  # climbed out: loiter, as ArduPlane does
                self._enter(MODES["LOITER"], "take-off complete")
            else:
                return Command(self._hold[0] % (2 * math.pi), p.vrate_limit_mps, p.cruise_airspeed_mps)
        if self.mode in LOITERING or (self.mode == MODES["GUIDED"] and self.guided.heading_rad is None):
            return loiter_command(p, self._loiter_centre, self._climb_target(dt_s), st)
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
        airspeed = self.guided.airspeed_mps if self.guided.airspeed_mps is not None else p.cruise_airspeed_mps
        return Command(heading, vrate, airspeed)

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
            self._next_send = dict.fromkeys(TELEMETRY, 0.0)
        elif clock is None and self._clock_kind != "vehicle":
            self._next_send = dict.fromkeys(TELEMETRY, t)
        self._clock_kind = "wall" if clock is not None else "vehicle"
        for msg_id in TELEMETRY:
            interval = self._intervals[msg_id]
            if interval > 0 and t >= self._next_send[msg_id]:
                self._next_send[msg_id] = max(self._next_send[msg_id] + interval, t - interval)
                for link in self.links:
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


def _cm(v: float) -> int:
    return round(v * 100.0)
