"""`panelnav bridge`: the bus ⇄ a MAVLink autopilot (ArduPlane or PX4).

Telemetry (GLOBAL_POSITION_INT, VFR_HUD, ATTITUDE, HEARTBEAT, SYS_STATUS, and
PX4's CURRENT_MODE at 10 Hz, which shows a mode change at once)
becomes the same `State` the simulator publishes, in the scenario's ENU
frame; each `Command` from the ground station becomes autopilot commands
(`bridge.autopilot_commands`), each one's COMMAND_ACK checked with a timeout.

Policy:
- The bridge asks for GUIDED (ArduPlane) once commands arrive from the
  ground station (it sends them in AUTO and in MANUAL), and says so on the
  bus. A mode change on the autopilot side it did not ask for (RC, another
  GCS) is reported as an alarm and the bridge stops commanding: a human on
  the autopilot side always wins. It commands again when that side selects
  GUIDED itself, or when told to (`panelnav bridge engage`).
- Lost commands: once it has commanded, commands older than
  ``command_timeout_s`` of vehicle time (3 s, as the simulator's lost link;
  the ground station and the planner gone, or the bus cut) → the bridge puts
  the autopilot in LOITER (ArduPlane) or holds it where it is (PX4, a
  DO_REPOSITION to its own position), raises a `command_lost` alarm and stops
  commanding. It engages again by itself only when commands have been fresh
  for ``resume_after_s`` and the autopilot is still in the loiter it chose
  (so nobody on the autopilot side has decided otherwise meanwhile); else
  `panelnav bridge engage`.
- Identity: the bridge is an onboard computer of the aircraft — the
  autopilot's own system id, component MAV_COMP_ID_ONBOARD_COMPUTER, HEARTBEAT
  type ONBOARD_CONTROLLER — not a ground station, so its heartbeats do not
  stand in for a GCS in the autopilot's GCS failsafe.
- Link: HEARTBEAT awaited with a timeout; the bridge's own HEARTBEAT at 1 Hz;
  streams requested with SET_MESSAGE_INTERVAL (REQUEST_DATA_STREAM if refused); nothing from the autopilot for
  ``link_timeout_s`` → "link_lost" (any of its frames counts, so a lossy
  radio that still carries telemetry is not a lost link), and the link is
  reopened until a HEARTBEAT comes back ("link_restored", streams requested
  again).
- Rates (vehicle time), so a shared radio carries few commands and ACKs:
  heading on change (> 0.5°, at most 10 Hz) or every 5 s; the altitude
  target on change (> 0.5 m, at most 4 Hz) or every 5 s; speed on change (at
  most 5 Hz) or every 10 s; PX4's reposition at 2 Hz (its point moves with
  the aircraft); never any of them above 50 Hz of wall time. Nothing non-finite is
  sent. A rejected or
  unanswered command is an event and a counter.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh
from pymavlink import mavutil

from bridge.autopilot_commands import (
    AltitudeRamp,
    CommandInt,
    RateCheck,
    change_altitude,
    change_heading,
    change_speed,
    px4_moves_hold_point,
    reposition_ahead,
)
from bridge.bus import BusConfig, Publisher, Subscriber
from bridge.geodesy import LocalFrame
from bridge.keys import BRIDGE_VERBS
from bridge.mavlink_link import (
    MSG_ID_CURRENT_MODE,
    Identity,
    LinkError,
    LinkSpec,
    identify,
    open_link,
    signature_rejects,
    wait_heartbeat,
)
from bridge.messages import Command, Event, State
from bridge.service import Service

log = logging.getLogger("panelnav.bridge")
mav = mavutil.mavlink

PLANE_MODES = mavutil.mode_mapping_bynumber(mav.MAV_TYPE_FIXED_WING)
PLANE_GUIDED = mav.PLANE_MODE_GUIDED
MIN_WALL_S = 0.02
PX4_HOLD = (4 << 16) | (3 << 24)  # AUTO main mode, LOITER sub mode
STREAM_CHECK_S = 2.0  # autopilot seconds over which the position's rate is judged
STREAM_RETRIES = 10  # streams asked for again at most this many times a connection
STREAMS_HZ = {mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 20.0, mav.MAVLINK_MSG_ID_ATTITUDE: 20.0,
              mav.MAVLINK_MSG_ID_VFR_HUD: 10.0, mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0}
CURRENT_MODE_HZ = 10.0  # PX4's CURRENT_MODE: a pilot's mode change seen within 0.1 s, not a HEARTBEAT's 1 s
LEGACY_STREAMS = ((mav.MAV_DATA_STREAM_POSITION, 20), (mav.MAV_DATA_STREAM_EXTRA1, 20),
                  (mav.MAV_DATA_STREAM_EXTRA2, 10), (mav.MAV_DATA_STREAM_EXTENDED_STATUS, 1))


@dataclass(frozen=True)
class BridgeParams:
    home: LocalFrame
    bank_limit_rad: float = math.radians(30.0)
    vrate_limit_mps: float = 3.3
    heartbeat_timeout_s: float = 30.0
    link_timeout_s: float = 3.0
    ack_timeout_s: float = 1.5
    retry_s: float = 0.3
    """a command not acknowledged this long (vehicle time) is sent again, with the latest value, until
    ``ack_timeout_s`` (wall time) after its first sending: a lost heading that did not change was otherwise
    re-sent only 5 s later (`every_s`), and over a link losing one frame in five an escape's turn began late"""
    allow_any_type: bool = False
    source_system: int | None = None  # None: the autopilot's own, learned from its HEARTBEAT
    source_component: int = mav.MAV_COMP_ID_ONBOARD_COMPUTER
    command_timeout_s: float = 3.0  # vehicle time without a fresh command → loiter, alarm, stop commanding
    resume_after_s: float = 1.0  # fresh commands for this long (vehicle time) re-engage after a command loss
    ramp_lookahead_s: float = 2.0
    px4_lookahead_s: float = 10.0
    signing_key: bytes | None = None  # MAVLink 2 signing: sign everything, accept only valid signatures


@dataclass
class Counters:
    sent: dict[str, int] = field(default_factory=dict)
    accepted: int = 0
    rejected: int = 0
    ack_timeouts: int = 0
    bad_frames: int = 0
    received: int = 0
    reconnects: int = 0
    stream_requests: int = 0  # streams asked for again because the position came slower than asked


def send_own_heartbeat(link: mavutil.mavfile) -> None:
    """HEARTBEAT as an onboard controller (a udpin link that has not heard from
    its peer yet cannot send: that is not an error)."""
    with contextlib.suppress(OSError):
        link.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                mav.MAV_STATE_ACTIVE)


def refusal(who: Identity, device: str) -> str:
    return (f"the autopilot on {device} is not a fixed wing (MAV_TYPE {who.mav_type}); panelnav's guidance is for "
            "fixed-wing aircraft (--allow-any-type to insist)")


PRE_IDENTITY_SYSTEM = 1
"""The system id the bridge speaks with before it has heard the autopilot's."""


def adopt_system(link: mavutil.mavfile, params: BridgeParams, who: Identity) -> None:
    """Speak as part of ``who``'s aircraft from now on (unless told otherwise)."""
    link.mav.srcSystem = params.source_system if params.source_system is not None else who.system


def connect(spec: LinkSpec, params: BridgeParams) -> tuple[mavutil.mavfile, Identity]:
    """Open the link and wait for the autopilot's HEARTBEAT; a wrong URL, no
    autopilot within the timeout or a non-fixed-wing one is a `LinkError`."""
    link = open_link(spec, params.source_system or PRE_IDENTITY_SYSTEM, params.source_component,
                     params.signing_key)
    try:
        who = wait_heartbeat(link, params.heartbeat_timeout_s, lambda: send_own_heartbeat(link))
    except LinkError:
        link.close()
        raise
    if not who.fixed_wing and not params.allow_any_type:
        link.close()
        raise LinkError(refusal(who, spec.device))
    adopt_system(link, params, who)
    return link, who


class BridgeService(Service):
    role = "bridge"

    def __init__(self, bus: BusConfig, vehicle: str, spec: LinkSpec, params: BridgeParams,
                 link: mavutil.mavfile | None = None, identity: Identity | None = None) -> None:
        """``link`` and ``identity`` from `connect` (so a wrong URL or autopilot fails
        before the bus is opened); without them the service opens the link itself."""
        super().__init__(bus, vehicle)
        self.spec = spec
        self.params = params
        self.counters = Counters()
        self.link = link
        self.identity = identity
        self.connected = False
        self._ever_connected = False
        self.engaged = True  # may command (until a human on the autopilot side takes it)
        self.mode: int | None = None
        self.armed = False
        self._lock = threading.Lock()
        self._command: Command | None = None
        self._requested_mode_wall = -math.inf
        self._mode_accepted = False  # our last mode request was ACCEPTED
        self._in_control = False  # the autopilot has been in the commanding mode since we engaged
        self._pending: dict[int, tuple[float, str, bool, int]] = {}
        """command → (first sent while unanswered, name, UNSUPPORTED is normal, times sent)"""
        self._last_hb_rx = -math.inf
        self._next_own_hb = 0.0
        self._next_open = 0.0
        self._vfr: Any = None
        self._att: Any = None
        self._t_offset = 0.0
        self._last_boot_s = -1.0
        self._state: State | None = None
        self._seq = 0
        self._ramp = AltitudeRamp(params.ramp_lookahead_s)
        self._rate_check = RateCheck()
        self._stream_window: tuple[float, int] | None = None  # (autopilot boot s at its start, positions since)
        self._stream_retries = 0
        self._sent: dict[int, tuple[float, float, tuple[float, ...]]] = {}  # command → (wall, vehicle t, values)
        self._commanded = False  # it has sent the autopilot a command since it last engaged
        self._lost: int | None = None  # the loiter mode it chose when commands were lost
        self._lost_seen = False  # ... and the autopilot has been seen in it
        self._fresh_since: float | None = None  # vehicle time since which commands are fresh again
        self._px4_mode_flag = True  # the next reposition may switch PX4 to Hold (only when engaging)
        self.wire_log: list[tuple[str, float, float]] | None = None  # (kind, wall, vehicle t), for the benchmark

    # -- wiring ---------------------------------------------------------------
    def setup(self, session: zenoh.Session) -> None:
        self._last_hb_rx = time.monotonic()  # the link `connect` opened is alive now
        self.pub_state = Publisher(session, self.keys.state, reliable=False)
        self.pub_events = Publisher(session, self.keys.events, reliable=True)
        self.sub_command = Subscriber(session, self.keys.command, Command, self._on_command, self.vehicle)
        self._queryables = [session.declare_queryable(self.keys.bridge(verb), self._make_handler(verb))
                            for verb in BRIDGE_VERBS]
        if self.identity is not None:
            who = self.identity
            self._event("autopilot_found", f"{who.autopilot} system {who.system} component {who.component}, "
                        f"MAV_TYPE {who.mav_type} on {self.spec.device}")

    def teardown(self) -> None:
        if self.link is not None:
            self.link.close()

    def _on_command(self, m: Command) -> None:
        with self._lock:
            self._command = m

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _event(self, kind: str, detail: str, level: str = "info") -> None:
        t = self._state.t if self._state else 0.0
        log.log(logging.WARNING if level != "info" else logging.INFO, "%s: %s", kind, detail)
        self.pub_events.publish(Event(vehicle=self.vehicle, seq=self._next_seq(), t=t, kind=kind, detail=detail,
                                      level=level))

    # -- the loop -------------------------------------------------------------
    def tick(self) -> bool:
        now = time.monotonic()
        if self.link is None:
            if now >= self._next_open:
                self._open()
            else:
                self.stopping.wait(0.05)
            return True
        if now >= self._next_own_hb:
            self._next_own_hb = now + 1.0
            self._send_heartbeat()
        self._receive()
        now = time.monotonic()
        if self.connected and now - self._last_hb_rx > self.params.link_timeout_s:
            self.connected = False
            self._event("link_lost", f"nothing from the autopilot for {self.params.link_timeout_s:g} s; "
                        "reconnecting", "alarm")
            self._reopen()
            return True
        if not self.connected and self.identity is not None and now - self._last_hb_rx > 3 * self.params.link_timeout_s:
            self._reopen()  # a serial device or socket gone for good: open it again
            return True
        self._expire_acks(now)
        if self.connected:
            self._command_autopilot(now)
        return True

    def _open(self) -> None:
        try:
            self.link = open_link(self.spec, self.params.source_system or PRE_IDENTITY_SYSTEM,
                                  self.params.source_component, self.params.signing_key)
            if self.identity is not None:
                adopt_system(self.link, self.params, self.identity)
            self._last_hb_rx = time.monotonic()
        except LinkError as exc:
            log.warning("%s (retrying in 1 s)", exc)
            self.link = None
            self._next_open = time.monotonic() + 1.0

    def _reopen(self) -> None:
        if self.spec.serial or self.spec.device.startswith(("tcp:", "udpout:")):
            with contextlib.suppress(OSError):
                if self.link is not None:
                    self.link.close()
            self.link = None
            self._next_open = time.monotonic() + 0.5
        self._last_hb_rx = time.monotonic()
        self.counters.reconnects += 1

    def _send_heartbeat(self) -> None:
        assert self.link is not None
        send_own_heartbeat(self.link)

    def _receive(self, budget: int = 200) -> None:
        assert self.link is not None
        for i in range(budget):
            try:
                msg = self.link.recv_match(blocking=(i == 0), timeout=0.002)
            except (OSError, ValueError, mav.MAVError) as exc:
                self.counters.bad_frames += 1
                log.debug("receive error: %s", exc)
                if isinstance(exc, OSError):
                    self._reopen()
                return
            if msg is None:
                return
            self._handle(msg)

    # -- telemetry ------------------------------------------------------------
    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_frames += 1
            return
        self.counters.received += 1
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg)
            return
        if self.identity is None or msg.get_srcSystem() != self.identity.system:
            return
        if self.connected:
            self._last_hb_rx = time.monotonic()  # any frame of the autopilot's shows the link alive
        if kind == "GLOBAL_POSITION_INT":
            self._on_position(msg)
        elif kind == "VFR_HUD":
            self._vfr = msg
        elif kind == "ATTITUDE":
            self._att = msg
        elif kind == "COMMAND_ACK":
            self._on_ack(msg)
        elif kind == "CURRENT_MODE" and self.connected:
            self._set_mode(int(msg.custom_mode))

    def _on_heartbeat(self, msg: Any) -> None:
        who = identify(msg, msg.get_srcSystem(), msg.get_srcComponent())
        if who is None or (self.identity is not None and who.system != self.identity.system):
            return
        if self.identity is None:
            if not who.fixed_wing and not self.params.allow_any_type:
                self._event("not_fixed_wing", refusal(who, self.spec.device), "alarm")
                self.stopping.set()
                return
            self.identity = who
            assert self.link is not None
            adopt_system(self.link, self.params, who)
            self._event("autopilot_found", f"{who.autopilot} system {who.system} component {who.component}, "
                        f"MAV_TYPE {who.mav_type}")
        self._last_hb_rx = time.monotonic()
        if not self.connected:
            self.connected = True
            if self._ever_connected:
                self._event("link_restored", f"HEARTBEAT from {self.identity.autopilot} again")
            self._ever_connected = True
            self._stream_retries, self._stream_window = 0, None
            self._request_streams()
        self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        self._set_mode(int(msg.custom_mode))

    def _set_mode(self, mode: int) -> None:
        """The autopilot's mode, from its HEARTBEAT or (PX4, sooner) its CURRENT_MODE."""
        previous, self.mode = self.mode, mode
        if self._lost is not None and self.mode == self._lost:
            self._lost_seen = True
        if previous != self.mode and previous is not None:
            self._on_mode_change(previous, self.mode)

    def _commanding_mode(self) -> int:
        return PX4_HOLD if self.identity is not None and self.identity.autopilot == "px4" else PLANE_GUIDED

    def mode_name(self, number: int | None) -> str:
        if number is None:
            return "unknown"
        if self.identity is not None and self.identity.autopilot == "px4":
            return "HOLD" if number == PX4_HOLD else f"PX4 mode {number:#x}"
        return PLANE_MODES.get(number, str(number))

    def _on_mode_change(self, previous: int, mode: int) -> None:
        commanding = self._commanding_mode()
        if mode == commanding:
            if not self.engaged:
                self.engaged = True
                self._event("engaged", f"{self.mode_name(mode)} selected on the autopilot side: commanding again")
            else:
                self._event("mode", f"autopilot in {self.mode_name(mode)}")
            self._in_control = True
            return
        requested_recently = time.monotonic() - self._requested_mode_wall < 2.0
        if self.engaged and (self._in_control or (self._mode_accepted and not requested_recently)):
            self.engaged = False
            self._in_control = False
            self._ramp.reset()
            self._event("pilot_mode_change", f"autopilot went {self.mode_name(previous)} -> {self.mode_name(mode)} "
                        f"from its side: not commanding until {self.mode_name(commanding)} is selected there or "
                        "`panelnav bridge engage`", "alarm")
        else:
            self._event("mode", f"autopilot mode {self.mode_name(previous)} -> {self.mode_name(mode)}")

    def _on_position(self, msg: Any) -> None:
        boot_s = msg.time_boot_ms / 1000.0
        self._check_stream_rate(boot_s)
        if boot_s + 1.0 < self._last_boot_s:  # the autopilot rebooted: keep our time monotonic
            self._t_offset += self._last_boot_s
        self._last_boot_s = boot_s
        t = boot_s + self._t_offset
        east, north, up = self.params.home.to_enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
        ve, vn, vu = msg.vy / 100.0, msg.vx / 100.0, -msg.vz / 100.0
        if msg.hdg != 65535:
            heading = math.radians(msg.hdg / 100.0)
        elif self._att is not None:
            heading = self._att.yaw
        else:
            heading = math.atan2(ve, vn)
        heading %= 2 * math.pi
        if heading >= 2 * math.pi:
            heading = 0.0
        airspeed = float(self._vfr.airspeed) if self._vfr is not None else math.hypot(ve, vn)
        bank = float(self._att.roll) if self._att is not None else 0.0
        state = State(vehicle=self.vehicle, seq=self._next_seq(), t=t, position_m=[east, north, up],
                      velocity_mps=[ve, vn, vu], heading_rad=heading, airspeed_mps=max(airspeed, 0.0), vrate_mps=vu,
                      bank_rad=bank, mode=self.mode_name(self.mode), armed=self.armed)
        self._state = state
        if self.wire_log is not None:
            self.wire_log.append(("telemetry_rx", time.monotonic(), t))
        self.pub_state.publish(state)
        with self._lock:
            cmd = self._command
        if cmd is not None and self.engaged and self.mode == self._commanding_mode():
            verdict = self._rate_check.add(t, up, cmd.vrate_mps)
            if verdict is True:
                self._event("vrate_not_followed", "achieved vertical rate differs from the commanded one", "warning")
            elif verdict is False:
                self._event("vrate_followed", "achieved vertical rate follows the command again")

    # -- commands -------------------------------------------------------------
    def _command_autopilot(self, now: float) -> None:
        with self._lock:
            cmd = self._command
        st = self._state
        if cmd is None or st is None or self.identity is None:
            return
        if self._lost_commands(cmd, st) or not self.engaged:
            return
        if not all(math.isfinite(v) for v in (cmd.heading_rad, cmd.vrate_mps, cmd.airspeed_mps)):
            return
        self._commanded = True
        target_mode = self._commanding_mode()
        if self.mode != target_mode:
            if self.identity.autopilot == "px4":
                self._command_px4(cmd, st, now)  # DO_REPOSITION switches to Hold by itself
            elif (now - self._requested_mode_wall > 2.0 and mav.MAV_CMD_DO_SET_MODE not in self._pending
                  and not self._mode_accepted):
                self._requested_mode_wall = now
                self._event("mode_request", f"ground station commanding ({cmd.source}): asking for GUIDED")
                self._send_long(mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                float(target_mode))
            return
        if self.identity.autopilot == "px4":
            self._command_px4(cmd, st, now)
            return
        heading_deg = math.degrees(cmd.heading_rad)
        if self._due(mav.MAV_CMD_GUIDED_CHANGE_HEADING, now, st.t, min_s=0.1, every_s=5.0,
                     changed=lambda old: abs((heading_deg - old[0] + 180.0) % 360.0 - 180.0) > 0.5):
            self._send_int(change_heading(cmd.heading_rad, self.params.bank_limit_rad), st.t, (heading_deg,))
        target = self._ramp.target(st.t, st.position_m[2], cmd.vrate_mps)
        if self._due(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, now, st.t, min_s=0.25, every_s=5.0,
                     changed=lambda old: abs(old[0] - target) > 0.5):
            self._send_int(change_altitude(target), st.t, (target,))
        if self._due(mav.MAV_CMD_GUIDED_CHANGE_SPEED, now, st.t, min_s=0.2, every_s=10.0,
                     changed=lambda old: abs(old[0] - cmd.airspeed_mps) > 0.2):
            self._send_int(change_speed(cmd.airspeed_mps), st.t, (cmd.airspeed_mps,))

    def _command_px4(self, cmd: Command, st: State, now: float) -> None:
        if self._due(mav.MAV_CMD_DO_CHANGE_SPEED, now, st.t, min_s=0.2, every_s=10.0,
                     changed=lambda old: abs(old[0] - cmd.airspeed_mps) > 0.2):
            self._send_long(mav.MAV_CMD_DO_CHANGE_SPEED, 0.0, cmd.airspeed_mps, -1.0, values=(cmd.airspeed_mps,))
        if not self._due(mav.MAV_CMD_DO_REPOSITION, now, st.t, min_s=0.5, every_s=0.5):
            return
        ahead = cmd.airspeed_mps * self.params.px4_lookahead_s
        e = st.position_m[0] + ahead * math.sin(cmd.heading_rad)
        n = st.position_m[1] + ahead * math.cos(cmd.heading_rad)
        u = max(st.position_m[2] + cmd.vrate_mps * self.params.px4_lookahead_s, 5.0)
        lat, lon, alt = self.params.home.to_geodetic(e, n, u)
        # Only the first reposition after engaging may switch PX4 into Hold: re-sending the
        # switch every 0.5 s would undo, within half a second, a mode a pilot chose there
        if self.mode == PX4_HOLD:
            self._in_control = True
        change_mode = self._px4_mode_flag or (self.mode != PX4_HOLD and not self._in_control)
        self._px4_mode_flag = False
        self._send_int(reposition_ahead(lat, lon, alt, change_mode=change_mode), st.t, ())

    # -- lost commands ------------------------------------------------------------
    def _lost_commands(self, cmd: Command, st: State) -> bool:
        """The lost-command failsafe; True while it holds the autopilot."""
        stale = st.t - cmd.t > self.params.command_timeout_s
        if self._lost is None:
            if stale and self.engaged and self._commanded:
                self._enter_lost(st, st.t - cmd.t)
                return True
            return False
        if stale:
            self._fresh_since = None
            return True
        if self._fresh_since is None:
            self._fresh_since = st.t
        if st.t - self._fresh_since < self.params.resume_after_s:
            return True
        if not self._lost_seen:
            return True  # the loiter it asked for has not shown yet
        if self.mode == self._lost:  # nobody on the autopilot side has chosen otherwise meanwhile
            self._lost = None
            self._lost_seen = False
            self._fresh_since = None
            self._engage("commands fresh again after the command loss: commanding")
            return False
        return True  # not there yet, or someone chose another mode there: theirs until `panelnav bridge engage`

    def _enter_lost(self, st: State, age_s: float) -> None:
        assert self.identity is not None
        self.engaged = False
        self._in_control = False
        self._ramp.reset()
        if self.identity.autopilot == "px4":
            self._lost = PX4_HOLD
            lat, lon, alt = self.params.home.to_geodetic(*st.position_m)
            self._send_int(reposition_ahead(lat, lon, alt, change_mode=True), st.t, ())
            action = "holding it where it is (Hold)"
        else:
            self._lost = mav.PLANE_MODE_LOITER
            self._requested_mode_wall = time.monotonic()
            self._send_long(mav.MAV_CMD_DO_SET_MODE, float(mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                            float(mav.PLANE_MODE_LOITER))
            action = "switching the autopilot to LOITER"
        self._event("command_lost", f"no fresh command for {age_s:.1f} s (limit {self.params.command_timeout_s:g} s):"
                    f" {action}; not commanding until the ground station commands again", "alarm")

    def _engage(self, why: str) -> None:
        self.engaged = True
        self._commanded = False
        self._in_control = self.mode == self._commanding_mode()
        self._mode_accepted = False
        self._requested_mode_wall = -math.inf
        self._px4_mode_flag = True
        self._event("engaged", why)

    def _due(self, command: int, now: float, t: float, min_s: float, every_s: float, changed: Any = None) -> bool:
        """Rate limits in vehicle time (``min_s`` between two, ``every_s`` at
        the latest, sooner when ``changed`` or when it is still unacknowledged
        after ``retry_s``), and never more than 50 Hz of wall time whatever the
        speed-up."""
        last = self._sent.get(command)
        if last is None:
            return True
        wall, vt, old = last
        if now - wall < MIN_WALL_S:
            return False
        if t < vt:  # vehicle time went back (autopilot rebooted)
            return True
        if t - vt < min_s:
            return False
        if command in self._pending and t - vt >= self.params.retry_s:
            return True
        return t - vt >= every_s or (changed is not None and changed(old))

    def _send_int(self, c: CommandInt, t: float, values: tuple[float, ...]) -> None:
        assert self.link is not None and self.identity is not None
        if not c.finite() and c.command != mav.MAV_CMD_DO_REPOSITION:
            return
        try:
            self.link.mav.command_int_send(self.identity.system, self.identity.component, c.frame, c.command, 0, 0,
                                           c.param1, c.param2, c.param3, c.param4, c.x, c.y, c.z)
        except OSError as exc:
            log.debug("send failed: %s", exc)
            return
        self._note_sent(c.command, t, values, unsupported_ok=px4_moves_hold_point(c))

    def _send_long(self, command: int, *params: float, values: tuple[float, ...] = ()) -> None:
        assert self.link is not None and self.identity is not None
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        try:
            self.link.mav.command_long_send(self.identity.system, self.identity.component, command, 0, *p)
        except OSError as exc:
            log.debug("send failed: %s", exc)
            return
        self._note_sent(command, self._state.t if self._state else 0.0, values)

    def _note_sent(self, command: int, t: float, values: tuple[float, ...], unsupported_ok: bool = False) -> None:
        """``unsupported_ok``: an UNSUPPORTED answer is this command's normal one (`px4_moves_hold_point`)."""
        now = time.monotonic()
        self._sent[command] = (now, t, values)
        name = self._name(command)
        first, _, _, sent = self._pending.get(command, (now, name, unsupported_ok, 0))
        self._pending[command] = (first, name, unsupported_ok, sent + 1)  # a retry keeps its first time
        self.counters.sent[name] = self.counters.sent.get(name, 0) + 1
        if self.wire_log is not None:
            self.wire_log.append((name, now, t))

    @staticmethod
    def _name(command: int) -> str:
        entry = mav.enums["MAV_CMD"].get(command)
        return entry.name if entry is not None else str(command)

    def _on_ack(self, msg: Any) -> None:
        pending = self._pending.pop(msg.command, None)
        if pending is None:
            return
        if msg.command == mav.MAV_CMD_DO_SET_MODE:
            self._mode_accepted = msg.result == mav.MAV_RESULT_ACCEPTED
        if msg.result == mav.MAV_RESULT_ACCEPTED or (pending[2] and msg.result == mav.MAV_RESULT_UNSUPPORTED):
            self.counters.accepted += 1
            return
        self.counters.rejected += 1
        result = mav.enums["MAV_RESULT"][msg.result].name if msg.result in mav.enums["MAV_RESULT"] else msg.result
        self._event("command_rejected", f"{pending[1]}: {result}", "warning")

    def _expire_acks(self, now: float) -> None:
        for command, (sent, name, _, times) in list(self._pending.items()):
            if now - sent > self.params.ack_timeout_s:
                del self._pending[command]
                self.counters.ack_timeouts += 1
                self._event("ack_timeout", f"{name}: no COMMAND_ACK within {self.params.ack_timeout_s:g} s "
                            f"(sent {times} time{'s' if times != 1 else ''})", "warning")

    def _check_stream_rate(self, boot_s: float) -> None:
        """Ask for the streams again while the position comes at less than half
        the rate asked, over `STREAM_CHECK_S` of the autopilot's own clock (so a
        SITL at any speed-up is judged alike), at most `STREAM_RETRIES` times a
        connection. Why: the requests go once, unacknowledged; over a radio that
        loses one frame in five both of the position's requests were lost in
        about 4 % of connections, and the state then came at the autopilot's
        default 4 Hz for the whole flight (the planner answering at 3 Hz, the
        ground station's guidance going stale)."""
        window = self._stream_window
        if window is None or boot_s < window[0]:
            self._stream_window = (boot_s, 0)
            return
        start, count = window[0], window[1] + 1
        if boot_s - start < STREAM_CHECK_S:
            self._stream_window = (start, count)
            return
        self._stream_window = (boot_s, 0)
        asked = STREAMS_HZ[mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT]
        if count / (boot_s - start) < 0.5 * asked and self._stream_retries < STREAM_RETRIES and self.connected:
            self._stream_retries += 1
            self.counters.stream_requests += 1
            self._request_streams()

    def _request_streams(self) -> None:
        assert self.identity is not None
        for msg_id, hz in STREAMS_HZ.items():
            self._send_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / hz)
        if self.identity.autopilot == "px4":  # its mode on every change, not only in the 1 Hz HEARTBEAT
            self._send_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, float(MSG_ID_CURRENT_MODE), 1e6 / CURRENT_MODE_HZ)
        self._pending.pop(mav.MAV_CMD_SET_MESSAGE_INTERVAL, None)  # one ACK per request; not tracked
        assert self.link is not None
        for stream, hz in LEGACY_STREAMS:  # older firmware; harmless to newer
            with contextlib.suppress(OSError):
                self.link.mav.request_data_stream_send(self.identity.system, self.identity.component, stream, hz, 1)

    # -- queryables -----------------------------------------------------------
    def _make_handler(self, verb: str):
        def handler(query: zenoh.Query) -> None:
            reply = self._q_engage() if verb == "engage" else self._q_status()
            query.reply(query.key_expr, json.dumps(reply).encode())
        return handler

    def _q_status(self) -> dict[str, Any]:
        c = self.counters
        who = self.identity
        return {"ok": True, "link": self.spec.device, "connected": self.connected, "engaged": self.engaged,
                "command_lost": self._lost is not None,
                "autopilot": None if who is None else {"kind": who.autopilot, "system": who.system,
                                                       "fixed_wing": who.fixed_wing},
                "mode": self.mode_name(self.mode), "armed": self.armed,
                "signed": self.params.signing_key is not None,
                "counters": {"sent": c.sent, "accepted": c.accepted, "rejected": c.rejected,
                             "ack_timeouts": c.ack_timeouts, "bad_frames": c.bad_frames, "received": c.received,
                             "reconnects": c.reconnects, "stream_requests": c.stream_requests,
                             "signature_rejects": signature_rejects(self.link) if self.link is not None else 0}}

    def _q_engage(self) -> dict[str, Any]:
        self._lost = None
        self._lost_seen = False
        self._fresh_since = None
        self._engage("told to command again (panelnav bridge engage)")
        return {"ok": True, "engaged": True}
