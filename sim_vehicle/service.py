"""`panelnav vehicle`: the simulated aircraft as a process on the bus.

It owns the clock: vehicle time advances in 20 ms steps, paced at
``speedup`` times real time. It publishes `State` at 25 Hz and `Detections`
at the sensor rate, and obeys `Command` (validated by the autopilot
emulator; a refused one becomes an event). No command for 3 s of vehicle
time → the autopilot loiters, as DESIGN.md says.

Lockstep (``lockstep=True``, what `panelnav up` uses): at every guidance
tick the vehicle publishes its state and scan, then waits (bounded in wall
time) for the command that answers that very state before it steps on, as
PX4's SITL lockstep does. The chain then sees, in vehicle time, what
`panelnav fly` sees: no planner or bus latency. Without it, a ×10 chain pays
ten times the planner's solve time in vehicle time. A wait that times out
(planner or ground station gone) drops the vehicle back to free running
until a command arrives again, so watchdogs and lost-link behave as without
lockstep.

The clock starts with the first command from the planner or a pilot (a
ground station's hold does not count), or after ``start_timeout_s`` of wall
time without one: until then the aircraft sits at its start state and
publishes it, so a chain whose planner is still loading does not fly its
first seconds blind.
"""

from __future__ import annotations

import contextlib
import threading
import time

import zenoh

from bridge.bus import BusConfig, Publisher, Subscriber
from bridge.messages import Command as CommandMsg
from bridge.messages import Event, State
from bridge.service import Service
from sim_vehicle.autopilot import Command
from sim_vehicle.mavlink_face import MODES, ArduPlaneFace
from sim_vehicle.simulation import DT_S, SimulatedVehicle

STATE_EVERY = 2  # 25 Hz


class VehicleService(Service):
    role = "vehicle"

    def __init__(self, sim: SimulatedVehicle, bus: BusConfig, vehicle: str, speedup: float = 1.0,
                 time_limit_s: float = 600.0, scan_rate_hz: float = 10.0, start_timeout_s: float = 30.0,
                 lockstep: bool = False, guidance_rate_hz: float = 10.0, lockstep_timeout_s: float = 1.0) -> None:
        super().__init__(bus, vehicle)
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup!r}")
        self.sim = sim
        self.speedup = speedup
        self.time_limit_s = time_limit_s
        self.scan_every = max(1, round(1.0 / (scan_rate_hz * DT_S)))
        self._pending: CommandMsg | None = None
        self._lock = threading.Lock()
        self._answered = threading.Condition(self._lock)
        self._last_command_t = -1.0
        self.lockstep = lockstep
        self.in_step = lockstep
        self.guide_every = max(1, round(1.0 / (guidance_rate_hz * DT_S)))
        self.lockstep_timeout_s = lockstep_timeout_s
        self.lockstep_timeouts = 0
        self._seq = 0
        self._scan_t: float | None = None
        self._wall0 = 0.0
        self.commands_applied = 0
        self.start_timeout_s = start_timeout_s
        self.started = False
        self._logged_mode = ""

    def setup(self, session: zenoh.Session) -> None:
        # lockstep is a replay: nothing may be dropped, and state and scan share
        # one (reliable) channel so the scan of a tick arrives before its state
        self.pub_state = Publisher(session, self.keys.state, reliable=self.lockstep)
        self.pub_detections = Publisher(session, self.keys.detections, reliable=self.lockstep)
        self.pub_events = Publisher(session, self.keys.events, reliable=True)
        self.sub_command = Subscriber(session, self.keys.command, CommandMsg, self._on_command, self.vehicle)
        self._wall0 = time.monotonic()

    def _on_command(self, message: CommandMsg) -> None:
        with self._lock:
            self._pending = message
            self._last_command_t = message.t
            if self.lockstep:
                self.in_step = True  # a live link again: wait for answers again
            self._answered.notify_all()

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _publish_event(self, event: Event) -> None:
        self.log_event(event)
        self.pub_events.publish(event)

    def describe(self) -> str:
        return f"x{self.speedup:g}{', lockstep' if self.lockstep else ''}, time limit {self.time_limit_s:g} s"

    def tick(self) -> bool:
        sim = self.sim
        if sim.t >= self.time_limit_s:
            return False
        if not self.started:
            with self._lock:
                commanded = self._pending is not None and self._pending.source != "hold"
            if commanded or time.monotonic() - self._wall0 > self.start_timeout_s:
                self.started = True
                self._wall0 = time.monotonic()
                self.log.info("clock started: %s", "first command" if commanded else
                              f"no command within {self.start_timeout_s:g} s, flying anyway")
            else:
                self._publish(True)
                self.stopping.wait(0.05)
                return True
        tick = sim.steps % self.guide_every == 0
        if self.lockstep and tick:
            self._publish(sim.steps % self.scan_every == 0)
            self._await_answer()
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            result = sim.submit(Command(pending.heading_rad, pending.vrate_mps, pending.airspeed_mps))
            self.commands_applied += result.accepted
            if not result.accepted:
                self._publish_event(Event(vehicle=self.vehicle, seq=self._next_seq(), t=sim.t,
                                          kind="command_refused", detail=result.reason, level="warning"))
        if not (self.lockstep and tick):
            self._publish(sim.steps % self.scan_every == 0, state=sim.steps % STATE_EVERY == 0)
        sim.step()
        lag = self._wall0 + sim.t / self.speedup - time.monotonic()
        if lag > 0:
            self.stopping.wait(min(lag, 0.5))
        return True

    def _await_answer(self) -> None:
        """Lockstep: wait for a command stamped with the state just published."""
        t = self.sim.t
        deadline = time.monotonic() + self.lockstep_timeout_s
        with self._lock:
            if not self.in_step:
                return
            while self._last_command_t < t - 1e-9 and not self.stopping.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    self.in_step = False
                    self.lockstep_timeouts += 1
                    break
                self._answered.wait(min(left, 0.05))
        if not self.in_step:
            self._publish_event(Event(vehicle=self.vehicle, seq=self._next_seq(), t=t, kind="lockstep_lost",
                                      detail=f"no answer within {self.lockstep_timeout_s:g} s: free running "
                                             "until commands arrive again", level="warning"))
        if self.in_step:  # time spent waiting is not made up afterwards in a burst
            self._wall0 = max(self._wall0, time.monotonic() - t / self.speedup)

    def _publish(self, with_scan: bool, state: bool = True) -> None:
        sim = self.sim
        if with_scan:
            self.pub_detections.publish(sim.scan().to_message(self.vehicle, self._next_seq()))
            self._scan_t = sim.t
        if state:
            st = sim.state
            mode = sim.autopilot.mode.value
            if mode != self._logged_mode:
                self.log.info("autopilot mode %s%s (t %.1f s)", f"{self._logged_mode} -> " if self._logged_mode else "",
                              mode, st.t)
                self._logged_mode = mode
            self.pub_state.publish(State(
                vehicle=self.vehicle, seq=self._next_seq(), t=st.t, position_m=st.position.tolist(),
                velocity_mps=sim.ground_velocity().tolist(), heading_rad=st.heading_rad,
                airspeed_mps=sim.indicated_airspeed(), vrate_mps=st.vrate_mps, bank_rad=st.bank_rad,
                mode=sim.autopilot.mode.value, scan_t=self._scan_t))


class MavlinkVehicleService(VehicleService):
    """The simulated vehicle with a MAVLink face instead of bus state and commands.

    State and commands go over MAVLink (`sim_vehicle.mavlink_face`), through
    `panelnav bridge` like a real autopilot's; the range finder still
    publishes its detections on the bus (a real sensor would too). The clock
    starts when a ground station changes the face's mode (GUIDED, TAKEOFF, ...)
    or after the start timeout; until then telemetry repeats the start state
    at wall-clock rates.
    """

    def __init__(self, sim: SimulatedVehicle, face: ArduPlaneFace, bus: BusConfig, vehicle: str,
                 speedup: float = 1.0, time_limit_s: float = 600.0, scan_rate_hz: float = 10.0,
                 start_timeout_s: float = 60.0) -> None:
        super().__init__(sim, bus, vehicle, speedup, time_limit_s, scan_rate_hz, start_timeout_s)
        self.face = face
        self._reported_modes = 0

    def setup(self, session: zenoh.Session) -> None:
        self.pub_detections = Publisher(session, self.keys.detections, reliable=False)
        self.pub_events = Publisher(session, self.keys.events, reliable=True)
        self._wall0 = time.monotonic()

    def teardown(self) -> None:
        for link in self.face.links:
            with contextlib.suppress(OSError):
                link.close()

    def tick(self) -> bool:
        sim, face = self.sim, self.face
        if sim.t >= self.time_limit_s:
            return False
        face.poll()
        self._report_modes()
        if not self.started:
            if face.mode != MODES["CRUISE"] or time.monotonic() - self._wall0 > self.start_timeout_s:
                self.started = True
                self._wall0 = time.monotonic()
            else:
                face.send_due(clock=time.monotonic() - self._wall0)
                if sim.steps == 0 and self._scan_t is None:
                    self._publish(True, state=False)
                self.stopping.wait(0.02)
                return True
        sim.submit(face.command(DT_S))
        if sim.steps % self.scan_every == 0:
            self._publish(True, state=False)
        face.send_due(clock=None)
        sim.step()
        lag = self._wall0 + sim.t / self.speedup - time.monotonic()
        if lag > 0:
            self.stopping.wait(min(lag, 0.5))
        return True

    def _report_modes(self) -> None:
        changes = self.face.mode_changes
        while self._reported_modes < len(changes):
            t, name, why = changes[self._reported_modes]
            self._reported_modes += 1
            self._publish_event(Event(vehicle=self.vehicle, seq=self._next_seq(), t=t, kind="autopilot_mode",
                                      detail=f"{name} ({why})", level="info"))
