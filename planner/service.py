"""`panelnav planner`: the avoidance planner as a process on the bus.

Thin: it feeds `Detections` to the core's local map, and on the freshest
`State` (never a queue of old ones) publishes `Guidance` at the guidance rate
of vehicle time, and the known boxes at 1 Hz. The safety monitor
(`planner.safety`) gates every guidance exactly as in `panelnav fly`; when it
starts, changes or ends an escape manoeuvre it publishes an `Event`
(``emergency``, level alarm, detail "manoeuvre: reason"; ``emergency_cleared``). A new `Goal` replaces the
mission's goals. With ``lockstep`` (the vehicle waits for each answer, see
`sim_vehicle.service`) the scans up to the state's time are folded in before
the guidance, as `panelnav fly` does. Without it (real time, a real
autopilot) scans are folded in and the field re-solved on a thread of its own
(`_map_worker`), and guidance is answered at once from the freshest complete
field: the kernels release the GIL and the interpreter switches threads every
`SWITCH_INTERVAL_S`, so a re-solve never stands between a state and its
answer. Every compiled kernel is loaded before the first message is taken
(`planner.warmup`). (The core modules of `planner` never import the bus; only this one
does.)
"""

from __future__ import annotations

import collections
import sys
import threading
import time

import numpy as np
import zenoh

from bridge.bus import BusConfig, Publisher, Subscriber
from bridge.messages import Detections, Event, Goal, Guidance, KnownBoxes, State
from bridge.scan import Scan
from bridge.service import Service
from planner.mission import AvoidancePlanner
from planner.obstacles import box_spec
from planner.safety import Snapshot
from planner.warmup import warm_up

SCAN_WAIT_S = 0.5
SCAN_QUEUE = 64
"""Scans waiting to be folded in (at 10 Hz, 6 s): the oldest is dropped only if the map worker stalls."""
REANSWER_S = 0.5
SWITCH_INTERVAL_S = 0.0005
"""The interpreter's thread switch interval in the planner process (Python's default is 5 ms: a
map update holding the GIL would make the guidance thread wait that long)."""
SUMMARY_EVERY_S = 10.0
"""Wall seconds between the log's field summary lines (solves are counted, not logged one by one)."""


class PlannerService(Service):
    role = "planner"

    def __init__(self, planner: AvoidancePlanner, bus: BusConfig, vehicle: str, guidance_rate_hz: float = 10.0,
                 lockstep: bool = False) -> None:
        super().__init__(bus, vehicle)
        self.lockstep = lockstep
        self.planner = planner
        self.period = 1.0 / guidance_rate_hz
        self._lock = threading.Lock()
        self._scan_arrived = threading.Condition(self._lock)
        self._newest_scan_t = -1.0
        self.scan_waits_timed_out = 0
        self.scans_rejected = 0
        self._wake = threading.Event()
        self._state: State | None = None
        self._scans: collections.deque[Detections] = collections.deque(maxlen=SCAN_QUEUE)
        self._goal: Goal | None = None
        self._next_t = 0.0
        self._next_boxes_t = 0.0
        self._seq = 0
        self._event_seq = 0
        self._last_position: list[float] | None = None
        self._answered_t = -1.0
        self._answered_wall = 0.0
        self._summary_wall = time.monotonic()
        self._summary_counts = (0, 0, 0, 0)  # solves, failures, adaptations, guidance sent at the last line
        self._event_lock = threading.Lock()  # events come from the guidance and the map threads
        self._state_wall = 0.0
        self._answer_s: list[float] = []  # state received -> guidance published, since the last summary line
        self._worker: threading.Thread | None = None

    def describe(self) -> str:
        return f"guidance at {1.0 / self.period:g} Hz{', lockstep' if self.lockstep else ''}"

    def _log_summary(self, force: bool = False) -> None:
        """Every `SUMMARY_EVERY_S`: the field's re-solves, failures and adaptations since the last line."""
        now = time.monotonic()
        if not force and now - self._summary_wall < SUMMARY_EVERY_S:
            return
        p = self.planner
        counts = (p.solves, p.solve_failures, p.field_adaptations, self.pub_guidance.sent)
        d = [a - b for a, b in zip(counts, self._summary_counts, strict=True)]
        answers = np.array(self._answer_s) * 1e3 if self._answer_s else np.zeros(1)
        self._answer_s = []
        self.log.info("field: %d re-solves (%d failed, %d adapted), %d guidance sent in %.0f s; %d known boxes; "
                      "answer p50 %.2f ms, p99 %.2f ms, max %.2f ms", d[0], d[1], d[2], d[3], now - self._summary_wall,
                      len(p.known_boxes), np.percentile(answers, 50), np.percentile(answers, 99), answers.max())
        self._summary_wall, self._summary_counts = now, counts

    def teardown(self) -> None:
        with self._lock:
            self._scan_arrived.notify_all()  # the map worker sees `stopping` and ends
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self._log_summary(force=True)

    def prepare(self) -> None:
        """The warm-up (`planner.warmup`), before anything is subscribed: the first answers cost what the others do."""
        try:
            self.log.info("compiled kernels loaded in %.2f s (warm-up)", warm_up(self.planner))
        except Exception:  # a warm-up that fails costs only the first answers' speed
            self.log.exception("warm-up failed: the first answers may be slow")

    def setup(self, session: zenoh.Session) -> None:
        self.pub_guidance = Publisher(session, self.keys.guidance, reliable=True)
        self.pub_map = Publisher(session, self.keys.map, reliable=True)
        self.pub_events = Publisher(session, self.keys.events, reliable=True)
        self.subs = [
            Subscriber(session, self.keys.state, State, self._on_state, self.vehicle),
            Subscriber(session, self.keys.detections, Detections, self._on_detections, self.vehicle),
            Subscriber(session, self.keys.goal, Goal, self._on_goal, self.vehicle),
        ]
        if not self.lockstep:
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            self._worker = threading.Thread(target=self._map_worker, name="planner-map", daemon=True)
            self._worker.start()

    def _on_state(self, m: State) -> None:
        with self._lock:
            self._state = m
            self._state_wall = time.monotonic()
        self._wake.set()

    def _on_detections(self, m: Detections) -> None:
        with self._lock:
            self._scans.append(m)
            self._newest_scan_t = max(self._newest_scan_t, m.t)
            self._scan_arrived.notify_all()

    def _on_goal(self, m: Goal) -> None:
        with self._lock:
            self._goal = m

    def tick(self) -> bool:
        self._wake.wait(0.1)
        self._wake.clear()
        self._log_summary()
        with self._lock:
            state, self._state = self._state, None
            goal, self._goal = self._goal, None
            received = self._state_wall
            if self.lockstep and state is not None:
                self._await_scan(state)
                early = [m for m in self._scans if m.t <= state.t + 1e-9]
                scans = [m for m in self._scans if m.t > state.t + 1e-9]
                self._scans = collections.deque(scans, maxlen=self._scans.maxlen)
            else:
                early = []  # the map worker takes them
        if goal is not None:
            with self.planner.refresh_lock:
                self.planner.set_goals([goal.position_m])
        for scan in early:
            self._fold_in(scan)
        # a vehicle whose clock stands still is waiting for an answer (before its
        # start, or in lockstep): answer again now and then, in case the first
        # one found no ground station listening yet
        waiting = (state is not None and state.t <= self._answered_t + 1e-9
                   and time.monotonic() - self._answered_wall > REANSWER_S)
        if waiting:
            self._publish_guidance(state)
        elif state is not None and state.t + 1e-9 >= self._next_t:
            # guidance on the freshest state; without lockstep from the field last
            # solved (the map worker folds the scans in and re-solves)
            while self._next_t <= state.t + 1e-9:
                self._next_t += self.period
            self._publish_guidance(state)
            self._answer_s.append(time.monotonic() - received)
        return not self.stopping.is_set()

    def _map_worker(self) -> None:
        """Without lockstep: fold the scans in and re-solve, off the guidance thread.
        Guidance reads the field last committed meanwhile (`AvoidancePlanner.refresh_lock`)."""
        while not self.stopping.is_set():
            with self._lock:
                while not self._scans and not self.stopping.is_set():
                    self._scan_arrived.wait(0.5)
                scans = list(self._scans)
                self._scans.clear()
                position = self._last_position
            if not scans:
                continue
            for scan in scans:
                self._fold_in(scan)
            if position is not None:
                try:
                    self.planner.refresh(position)
                except Exception:  # a planner that cannot re-solve keeps answering from its last field
                    self.log.exception("re-solve at t=%.2f failed; guidance goes on from the last field", scans[-1].t)
            self._publish_field_events(scans[-1].t)

    def _fold_in(self, m: Detections) -> None:
        """One scan into the map. A scan that decodes but the map cannot take
        is counted and dropped: a running planner never dies of a message."""
        try:
            self.planner.on_scan(Scan.from_message(m))
        except Exception:  # whatever it was, it came from the bus; the map stays as it was
            self.scans_rejected += 1
            self.log.exception("scan at t=%.2f dropped: the map could not take it", m.t)

    def _publish_field_events(self, t: float, more: list | None = None) -> None:
        with self._event_lock:
            for ev in [*self.planner.pop_events(), *(more or [])]:
                self._event_seq += 1  # a sequence of its own: guidance and map keep theirs without gaps
                event = Event(vehicle=self.vehicle, seq=self._event_seq, t=t, kind=ev.kind, detail=ev.detail,
                              level=ev.level)
                self.log_event(event)
                self.pub_events.publish(event)

    def _await_scan(self, state: State) -> None:
        """Lockstep: the scan sent just before ``state`` may still be decoding on
        another thread; wait for it (bounded) so the answer includes it."""
        if state.scan_t is None:
            return
        deadline = time.monotonic() + SCAN_WAIT_S
        while self._newest_scan_t < state.scan_t - 1e-9:
            left = deadline - time.monotonic()
            if left <= 0:
                self.scan_waits_timed_out += 1
                return
            self._scan_arrived.wait(left)

    def _publish_guidance(self, state: State) -> None:
        self._last_position = state.position_m
        self._answered_t, self._answered_wall = state.t, time.monotonic()
        aircraft = Snapshot(np.array(state.position_m), state.heading_rad, state.bank_rad, state.airspeed_mps,
                            state.vrate_mps, np.array(state.velocity_mps))
        g = self.planner.guidance(state.t, state.position_m, state.velocity_mps, refresh=self.lockstep,
                                  aircraft=aircraft)
        # field events (adapted parameters, no field) and the safety monitor's (an escape starts, changes, ends)
        self._publish_field_events(state.t, [g.event] if g.event is not None else [])
        self._seq += 1
        self.pub_guidance.publish(Guidance(vehicle=self.vehicle, seq=self._seq, t=state.t, heading_rad=g.heading_rad,
                                           vrate_mps=g.vrate_mps, airspeed_mps=g.airspeed_mps,
                                           goal_index=g.goal_index, known_boxes=g.known_boxes, complete=g.complete))
        if state.t >= self._next_boxes_t:
            self._next_boxes_t = state.t + 1.0
            self._seq += 1
            boxes = [box_spec(b) for b in self.planner.known_boxes]
            self.pub_map.publish(KnownBoxes(vehicle=self.vehicle, seq=self._seq, t=state.t, boxes=boxes))
