"""`panelnav gs`: the ground station between planner and autopilot.

- AUTO: each fresh planner `Guidance` becomes a `Command` (checked first).
- MANUAL: the pilot's command is sent at 10 Hz of vehicle time; guidance is
  dropped. Takeover and release take effect on the very next command (it is
  sent at once) and are events on the bus.
- Watchdog: in AUTO, when the planner's guidance is more than 1 s older than
  the vehicle's state, or its liveliness token is gone, the station sends a
  safe hold (current heading, level, cruise airspeed) at 10 Hz and raises an
  alarm. Policy back: guidance resumes automatically once the planner is alive
  and its guidance is fresh again (an "info" event says so).
- Emergency: the planner's safety monitor announces an escape manoeuvre with an
  ``emergency`` event; the station shows it in status (``emergency``) and
  as an alarm. Its guidance passes like any other in AUTO, so a pilot
  takeover overrides an escape at once.
- Queryables under ``panelnav/<vehicle>/gs/``: status, takeover, pilot,
  release, goal; JSON in, JSON out.
"""

from __future__ import annotations

import json
import math
import threading
from typing import Any

import zenoh

from bridge.bus import BusConfig, Publisher, Subscriber
from bridge.messages import Command, Event, Goal, Guidance, MessageError, State, encode
from bridge.service import Service
from ground_station.relay import Limits, Mode, Relay

STALE_S = 1.0
FRESH_S = 0.5
COMMAND_PERIOD_S = 0.1


class GroundStationService(Service):
    role = "gs"

    def __init__(self, bus: BusConfig, vehicle: str, limits: Limits, cruise_airspeed_mps: float = 22.0) -> None:
        super().__init__(bus, vehicle)
        self.relay = Relay(limits)
        self.cruise = cruise_airspeed_mps
        self._lock = threading.RLock()
        self.state: State | None = None
        self.guidance: Guidance | None = None
        self.pilot = (0.0, 0.0, cruise_airspeed_mps)
        self.alive: dict[str, bool] = {}
        self.holding = False
        self.alarms: list[str] = []
        self.emergency: dict[str, Any] | None = None  # the planner's safety monitor, while it flies an escape
        self.last_command: Command | None = None
        self._last_command_t = -math.inf
        self._seq = 0

    # -- wiring ---------------------------------------------------------------
    def setup(self, session: zenoh.Session) -> None:
        self.pub_command = Publisher(session, self.keys.command, reliable=True)
        self.pub_events = Publisher(session, self.keys.events, reliable=True)
        self.pub_goal = Publisher(session, self.keys.goal, reliable=True)
        self.subs = [
            Subscriber(session, self.keys.state, State, self._on_state, self.vehicle),
            Subscriber(session, self.keys.guidance, Guidance, self._on_guidance, self.vehicle),
            Subscriber(session, self.keys.events, Event, self._on_event, self.vehicle),
        ]
        self._alive_sub = session.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive, history=True)
        self._queryables = [session.declare_queryable(self.keys.gs(verb), self._make_handler(verb))
                            for verb in ("status", "takeover", "pilot", "release", "goal")]

    def _on_alive(self, sample: zenoh.Sample) -> None:
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            self.alive[role] = sample.kind == zenoh.SampleKind.PUT

    def _on_state(self, m: State) -> None:
        with self._lock:
            self.state = m

    def _on_event(self, m: Event) -> None:
        """The planner's safety monitor: an escape manoeuvre is an alarm, shown in status."""
        with self._lock:
            if m.kind == "emergency":
                self.emergency = {"since_t_s": round(m.t, 2), "detail": m.detail}
                self.alarms.append(f"t={m.t:.1f}s emergency: {m.detail}")
            elif m.kind == "emergency_cleared":
                self.emergency = None

    def _on_guidance(self, m: Guidance) -> None:
        with self._lock:
            self.guidance = m
            if self.relay.mode is Mode.AUTO and self.state is not None and not self._stale():
                if self.holding:
                    self.holding = False
                    self._event("planner_resumed", "guidance fresh again: back to planner guidance", "info")
                out = self.relay.from_planner(m.heading_rad, m.vrate_mps, m.airspeed_mps)
                if out is None:
                    self._event("guidance_dropped", "guidance out of range", "warning")
                else:
                    self._send(out.heading_rad, out.vrate_mps, out.airspeed_mps, "planner", m.t)

    # -- logic ----------------------------------------------------------------
    def _stale(self) -> bool:
        if self.state is None:
            return False
        if self.alive.get("planner") is False:
            return True
        return self.guidance is None or self.state.t - self.guidance.t > STALE_S

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _event(self, kind: str, detail: str, level: str) -> None:
        t = self.state.t if self.state else 0.0
        if level == "alarm":
            self.alarms.append(f"t={t:.1f}s {kind}: {detail}")
        self.pub_events.publish(Event(vehicle=self.vehicle, seq=self._next_seq(), t=t, kind=kind, detail=detail,
                                      level=level))

    def _send(self, heading: float, vrate: float, airspeed: float, source: str, t: float | None = None) -> None:
        """Publish a checked command stamped ``t`` (the guidance's time for
        planner commands, so latency and freshness trace back to the state
        it answers; the latest state's time otherwise)."""
        if self.state is None:
            return
        if not self.relay.valid(heading, vrate, airspeed):
            self.relay.dropped += 1
            return
        cmd = Command(vehicle=self.vehicle, seq=self._next_seq(), t=self.state.t if t is None else t,
                      heading_rad=heading,
                      vrate_mps=vrate, airspeed_mps=airspeed, source=source)
        self.pub_command.publish(cmd)
        self.last_command = cmd
        self._last_command_t = self.state.t

    def tick(self) -> bool:
        self.stopping.wait(0.02)
        with self._lock:
            st = self.state
            if st is None or st.t - self._last_command_t < COMMAND_PERIOD_S:
                return True
            if self.relay.mode is Mode.MANUAL:
                self._send(*self.pilot, "pilot")
            elif self._stale():
                if not self.holding:
                    self.holding = True
                    if self.guidance is None:  # start-up: nothing lost yet
                        self._event("waiting_for_planner", "no guidance yet: holding heading and altitude", "info")
                    else:
                        why = ("planner liveliness lost" if self.alive.get("planner") is False
                               else "guidance stale > 1 s")
                        self._event("planner_lost", f"{why}: holding heading and altitude", "alarm")
                self._send(st.heading_rad % (2 * math.pi), 0.0, self.cruise, "hold")
        return True

    # -- queryables -----------------------------------------------------------
    def _make_handler(self, verb: str):
        def handler(query: zenoh.Query) -> None:
            try:
                args = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
                if not isinstance(args, dict):
                    raise ValueError("arguments must be a JSON object")
                reply = getattr(self, f"_q_{verb}")(args)
            except (ValueError, TypeError, KeyError, MessageError) as exc:
                reply = {"ok": False, "error": str(exc)}
            query.reply(query.key_expr, json.dumps(reply).encode())
        return handler

    def _pilot_values(self, args: dict[str, Any]) -> tuple[float, float, float]:
        heading, vrate, airspeed = self.pilot
        if self.state is not None and "heading_deg" not in args and self.relay.mode is Mode.AUTO:
            heading = self.state.heading_rad
        if "heading_deg" in args:
            heading = math.radians(float(args["heading_deg"])) % (2 * math.pi)
        if "vrate_mps" in args:
            vrate = float(args["vrate_mps"])
        if "airspeed_mps" in args:
            airspeed = float(args["airspeed_mps"])
        if not self.relay.valid(heading, vrate, airspeed):
            lim = self.relay.limits
            raise ValueError(f"pilot command out of range: |vrate| <= {lim.vrate_limit_mps} m/s, airspeed in "
                             f"[{lim.min_airspeed_mps}, {lim.max_airspeed_mps}] m/s, all finite")
        return heading, vrate, airspeed

    def _q_status(self, _: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            st, cmd = self.state, self.last_command
            return {
                "ok": True, "mode": self.relay.mode.value, "holding": self.holding,
                "links": {role: ("alive" if up else "lost") for role, up in sorted(self.alive.items())},
                "guidance_age_s": None if (st is None or self.guidance is None) else round(st.t - self.guidance.t, 2),
                "last_command": None if cmd is None else {
                    "source": cmd.source, "heading_deg": round(math.degrees(cmd.heading_rad), 1),
                    "vrate_mps": round(cmd.vrate_mps, 2), "airspeed_mps": round(cmd.airspeed_mps, 1),
                    "t_s": round(cmd.t, 2)},
                "vehicle": None if st is None else {
                    "t_s": round(st.t, 2), "position_m": [round(v, 1) for v in st.position_m],
                    "altitude_m": round(st.position_m[2], 1), "airspeed_mps": round(st.airspeed_mps, 1),
                    "heading_deg": round(math.degrees(st.heading_rad), 1)},
                "alarms": self.alarms[-10:],
                "emergency": self.emergency,
            }

    def _q_takeover(self, args: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            self.pilot = self._pilot_values(args)
            self.relay.mode = Mode.MANUAL
            self._event("takeover", f"pilot has control: {self._describe()}", "warning")
            self._send(*self.pilot, "pilot")  # the very next command is the pilot's
            seq = self.last_command.seq if self.last_command else None
            return {"ok": True, "mode": "MANUAL", "pilot": self._describe(), "command_seq": seq}

    def _q_pilot(self, args: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            if self.relay.mode is not Mode.MANUAL:
                raise ValueError("not in MANUAL: take over first (panelnav gs takeover)")
            self.pilot = self._pilot_values(args)
            self._send(*self.pilot, "pilot")
            return {"ok": True, "mode": "MANUAL", "pilot": self._describe()}

    def _q_release(self, _: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            self.relay.mode = Mode.AUTO
            self._last_command_t = -math.inf
            self._event("release", "planner guidance passes again", "info")
            return {"ok": True, "mode": "AUTO"}

    def _q_goal(self, args: dict[str, Any]) -> dict[str, Any]:
        position = [float(args["east_m"]), float(args["north_m"]), float(args["up_m"])]
        t = self.state.t if self.state else 0.0
        goal = Goal(vehicle=self.vehicle, seq=self._next_seq(), t=t, position_m=position)
        encode(goal)  # validates (finite)
        self.pub_goal.publish(goal)
        return {"ok": True, "goal_m": position}

    def _describe(self) -> str:
        h, v, a = self.pilot
        return f"heading {math.degrees(h):.0f} deg, vrate {v:+.1f} m/s, airspeed {a:.1f} m/s"
