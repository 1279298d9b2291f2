"""`panelnav gs`: the ground station between planner and autopilot, on the bus.

The decisions (AUTO, HOLD, MANUAL, EMERGENCY, the watchdog and its timings)
are `ground_station.station.Station`'s; this module only wires it to Zenoh:
state, guidance, liveliness and the bridge's events in; commands and events
out; queryables under ``panelnav/<vehicle>/gs/``: status, takeover, pilot,
release, ack, goal (JSON in, JSON out). What the pilot is told (the
autopilot's own mode, the bridge's engagement, links, alarms with their
times) is `ground_station.situation.Situation`'s, fed from the same inputs
and from every other process's events.

The planner's safety monitor flies its escape manoeuvres as guidance and
announces each with an ``emergency`` event: the station shows it in status
(``emergency``) and as an alarm until ``emergency_cleared``. The escape's
guidance passes like any other in AUTO, so a pilot takeover overrides it at
once. (The station's own EMERGENCY mode, where the ground station flies an
escape it is given, is kept for a monitor beside the autopilot.)
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from typing import Any

import zenoh

from bridge.bus import BusConfig, Publisher, Subscriber
from bridge.keys import GS_VERBS
from bridge.messages import Event, Goal, Guidance, MessageError, State, encode
from bridge.service import Service
from ground_station.situation import Situation
from ground_station.station import Limits, Output, Station, StationParams

log = logging.getLogger(__name__)


class GroundStationService(Service):
    role = "gs"

    def __init__(self, bus: BusConfig, vehicle: str, limits: Limits, cruise_airspeed_mps: float = 22.0,
                 params: StationParams | None = None) -> None:
        super().__init__(bus, vehicle)
        self.station = Station(limits, params, cruise_airspeed_mps, vehicle, self._next_seq)
        self.situation = Situation(self.station.params.startup_grace_s)
        self._lock = threading.RLock()
        self.state: State | None = None
        self.emergency: dict[str, Any] | None = None  # the planner's safety monitor, while it flies an escape
        self._seq = 0

    # -- wiring ---------------------------------------------------------------
    def setup(self, session: zenoh.Session) -> None:
        self.pub_command = Publisher(session, self.keys.command, reliable=True)
        self.pub_events = Publisher(session, self.keys.events, reliable=True)
        self.pub_goal = Publisher(session, self.keys.goal, reliable=True)
        self.subs = [
            Subscriber(session, self.keys.state, State, self._on_state, self.vehicle),
            Subscriber(session, self.keys.guidance, Guidance, self._on_guidance, self.vehicle),
            Subscriber(session, self.keys.events, Event, self._on_event, self.vehicle, remote_only=True),
        ]
        self._alive_sub = session.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive, history=True)
        self._queryables = [session.declare_queryable(self.keys.gs(verb), self._make_handler(verb))
                            for verb in GS_VERBS]

    def _on_alive(self, sample: zenoh.Sample) -> None:
        role = str(sample.key_expr).rsplit("/", 1)[-1]
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self.station.on_liveliness(role, alive)
            self._tell(lambda: self.situation.on_liveliness(role, alive, time.time()))

    def _on_state(self, m: State) -> None:
        with self._lock:
            self.state = m
            self.station.observe(m.t, m.heading_rad)
            self._tell(lambda: self.situation.on_state(m.t, m.mode, m.armed, time.time()))

    def _on_guidance(self, m: Guidance) -> None:
        with self._lock:
            self._emit(self.station.on_guidance(m.t, m.heading_rad, m.vrate_mps, m.airspeed_mps))

    def _on_event(self, m: Event) -> None:
        """Another process's event: the bridge's autopilot-side events go to the
        station; the planner's safety monitor's escapes are shown in status; all
        of them to the situation (alarms, the event log)."""
        with self._lock:
            self._tell(lambda: self.situation.on_event(m, time.time()))
            if m.kind == "emergency":
                self.emergency = {"since_t_s": round(m.t, 2), "detail": m.detail}
            elif m.kind == "emergency_cleared":
                self.emergency = None
            else:
                self._emit(self.station.on_autopilot_event(m.kind))

    def tick(self) -> bool:
        self.stopping.wait(0.02)
        with self._lock:
            self._emit(self.station.tick())
            self._tell(lambda: self.situation.tick(time.time()))
        return True

    def _tell(self, update) -> None:
        """Update the situation and log the alarms it raised or ended."""
        before = dict(self.situation.active)
        update()
        for kind, alarm in self.situation.active.items():
            if before.get(kind) is None:
                log.warning("ALARM %s: %s", kind, alarm.detail)
        for kind in before.keys() - self.situation.active.keys():
            log.info("alarm ended: %s", kind)

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _emit(self, out: Output) -> None:
        """Publish what the station decided: its events in order, then its command."""
        for ev in out.events:
            if ev.level != "alarm":  # alarms are logged once, by `_tell`, as the situation raises them
                self.log_event(ev)
            self.pub_events.publish(ev)
            self._tell(lambda ev=ev: self.situation.on_event(ev, time.time()))
        if out.command is not None:
            self.pub_command.publish(out.command)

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

    @staticmethod
    def _pilot_args(args: dict[str, Any]) -> dict[str, float]:
        """The CLI's JSON (degrees) as the station's pilot fields (radians)."""
        values: dict[str, float] = {}
        if "heading_deg" in args:
            values["heading_rad"] = math.radians(float(args["heading_deg"])) % (2 * math.pi)
        if "vrate_mps" in args:
            values["vrate_mps"] = float(args["vrate_mps"])
        if "airspeed_mps" in args:
            values["airspeed_mps"] = float(args["airspeed_mps"])
        return values

    def _q_status(self, _: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            st, cmd, station = self.state, self.station.last_command, self.station
            age = station.guidance_age_s()
            return {
                "ok": True, "mode": station.authority.value, "holding": station.holding,
                "links": {role: ("alive" if up else "lost") for role, up in sorted(station.alive.items())},
                "guidance_age_s": None if (st is None or age is None) else round(age, 2),
                "last_command": None if cmd is None else {
                    "source": cmd.source, "heading_deg": round(math.degrees(cmd.heading_rad), 1),
                    "vrate_mps": round(cmd.vrate_mps, 2), "airspeed_mps": round(cmd.airspeed_mps, 1),
                    "t_s": round(cmd.t, 2)},
                "vehicle": None if st is None else {
                    "t_s": round(st.t, 2), "position_m": [round(v, 1) for v in st.position_m],
                    "altitude_m": round(st.position_m[2], 1), "airspeed_mps": round(st.airspeed_mps, 1),
                    "heading_deg": round(math.degrees(st.heading_rad), 1)},
                "emergency": self.emergency,
                **self.situation.status(),
            }

    def _q_takeover(self, args: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            self._emit(self.station.takeover(**self._pilot_args(args)))  # the very next command is the pilot's
            seq = self.station.last_command.seq if self.station.last_command else None
            return {"ok": True, "mode": "MANUAL", "pilot": self.station.describe_pilot(), "command_seq": seq}

    def _q_pilot(self, args: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            values = self._pilot_args(args) if self.station.manual else {}  # "not in MANUAL" comes first
            self._emit(self.station.pilot_command(**values))
            return {"ok": True, "mode": "MANUAL", "pilot": self.station.describe_pilot()}

    def _q_release(self, _: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            self._emit(self.station.release())
            return {"ok": True, "mode": "AUTO"}

    def _q_ack(self, args: dict[str, Any]) -> dict[str, Any]:
        kind = args.get("kind")
        with self._lock:
            cleared = self.situation.acknowledge(None if kind is None else str(kind))
            return {"ok": True, "acknowledged": cleared}

    def _q_goal(self, args: dict[str, Any]) -> dict[str, Any]:
        position = [float(args["east_m"]), float(args["north_m"]), float(args["up_m"])]
        t = self.state.t if self.state else 0.0
        goal = Goal(vehicle=self.vehicle, seq=self._next_seq(), t=t, position_m=position)
        encode(goal)  # validates (finite)
        self.pub_goal.publish(goal)
        return {"ok": True, "goal_m": position}
