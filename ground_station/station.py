"""The ground station's decisions (pure core): which reference reaches the
autopilot, when, and what the station says about it.

A clock-driven state machine with no I/O. Its clock is vehicle time, carried
by the states it observes (`Station.observe`), so a sped-up run decides as the
same run in real time. Every input returns an `Output`: the events to publish
(in order) and at most one command to send. `ground_station.service` wires it
to the bus; `panelnav fly` drives the same machine in process.

Modes (`Station.mode`):

- AUTO: each fresh planner guidance becomes a command (checked first).
- HOLD: the watchdog. In AUTO, when the guidance is more than
  ``watchdog_s`` older than the vehicle's state, or the planner's
  liveliness is gone, a safe hold (current heading, level, cruise airspeed)
  is sent every ``command_period_s`` with a ``planner_lost`` alarm
  (``waiting_for_planner`` at start-up, when nothing was lost yet). Fresh
  guidance from a live planner ends it (``planner_resumed``).
- MANUAL: the pilot's command is sent every ``command_period_s``; guidance
  is dropped. Takeover and release take effect on the very next command
  (takeover sends at once) and are events.
- EMERGENCY: an escape manoeuvre (`Station.on_emergency`, the safety
  monitor's) is sent at once and then every ``command_period_s``; guidance
  is dropped until `Station.on_emergency_cleared`. The pilot always wins:
  a takeover leaves EMERGENCY for MANUAL, an emergency never enters MANUAL,
  and while the autopilot reports a mode change made on its own side (the
  bridge's ``pilot_mode_change`` event, until ``engaged``) no emergency is
  entered either.

The watchdog's hold is remembered through a takeover: after a release, fresh
guidance resumes with ``planner_resumed``, stale guidance holds again without
a second alarm.

Every outgoing command is checked to be finite and in range; a bad one is
dropped and counted (`Station.dropped`), never sent.

Outputs are the bus's own `Command` and `Event` messages, addressed to the
station's vehicle and numbered by the sequence it is given (the service's,
which its goals share): the service publishes them as they are.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Annotated, Literal

import msgspec

from bridge.messages import Command, CommandSource, Event
from bridge.params import Params

__all__ = ["Limits", "Mode", "Output", "Station", "StationParams"]

Level = Literal["info", "warning", "alarm"]


class Mode(Enum):
    AUTO = "AUTO"
    MANUAL = "MANUAL"
    HOLD = "HOLD"
    EMERGENCY = "EMERGENCY"


@dataclass(frozen=True)
class Limits:
    """What a command may ask of the aircraft."""

    vrate_limit_mps: float = 3.3
    min_airspeed_mps: float = 16.0
    max_airspeed_mps: float = 41.67

    def valid(self, heading_rad: float, vrate_mps: float, airspeed_mps: float) -> bool:
        return (
            all(math.isfinite(v) for v in (heading_rad, vrate_mps, airspeed_mps))
            and 0.0 <= heading_rad < 2.0 * math.pi
            and abs(vrate_mps) <= self.vrate_limit_mps + 1e-9
            and self.min_airspeed_mps - 1e-9 <= airspeed_mps <= self.max_airspeed_mps
        )


class StationParams(Params, frozen=True):
    """The ``gs`` section of a scenario: the station's timings, in seconds of
    vehicle time (bounds checked when a file is decoded)."""

    watchdog_s: Annotated[float, msgspec.Meta(
        gt=0.0, le=60.0, description="guidance older than this against the vehicle's state is stale: hold")] = 1.0
    command_period_s: Annotated[float, msgspec.Meta(
        gt=0.0, le=1.0, description="hold, pilot and escape commands are repeated at this period")] = 0.1
    startup_grace_s: Annotated[float, msgspec.Meta(
        ge=0.0, le=600.0, description="wall time after start before a process never seen is an alarm "
                                      "(`ground_station.situation`)")] = 10.0


@dataclass
class Output:
    """What one input makes the station do: publish ``events`` in order, then send ``command``
    (checked, and stamped ``t``: the guidance's time for planner commands, so latency and
    freshness trace back to the state it answers; the latest state's time otherwise)."""

    events: list[Event] = field(default_factory=list)
    command: Command | None = None


class Station:
    """The ground station's state machine; see the module docstring."""

    def __init__(self, limits: Limits | None = None, params: StationParams | None = None,
                 cruise_airspeed_mps: float = 22.0, vehicle: str = "uav1",
                 next_seq: Callable[[], int] | None = None) -> None:
        """``cruise_airspeed_mps``: the hold's airspeed, and the pilot's until one is given;
        ``vehicle`` and ``next_seq`` address and number the messages it outputs."""
        self.vehicle = vehicle
        self._next_seq = next_seq or itertools.count(1).__next__
        self.limits = limits or Limits()
        self.params = params or StationParams()
        self.cruise_airspeed_mps = cruise_airspeed_mps
        self.manual = False
        self.holding = False
        self.emergency: tuple[float, float, float] | None = None  # the escape flown (EMERGENCY): heading, vrate, IAS
        self.emergency_detail = ""
        self.autopilot_override = False  # a mode change made on the autopilot side is in force
        self.now: float | None = None  # vehicle time of the latest state; None before the first
        self.heading_rad = 0.0
        self.guidance_t: float | None = None
        self.alive: dict[str, bool] = {}
        self.pilot = (0.0, 0.0, cruise_airspeed_mps)
        self.alarms: list[str] = []
        self.dropped = 0
        self.last_command: Command | None = None
        self._last_command_t = -math.inf

    @property
    def mode(self) -> Mode:
        if self.manual:
            return Mode.MANUAL
        if self.emergency is not None:
            return Mode.EMERGENCY
        return Mode.HOLD if self.holding else Mode.AUTO

    @property
    def authority(self) -> Mode:
        """Who has been given control: MANUAL after a takeover, AUTO otherwise."""
        return Mode.MANUAL if self.manual else Mode.AUTO

    # -- inputs: the vehicle, the planner, the bus ----------------------------
    def observe(self, t: float, heading_rad: float) -> None:
        """The vehicle's state: it advances the clock."""
        self.now, self.heading_rad = t, heading_rad

    def on_liveliness(self, role: str, alive: bool) -> None:
        self.alive[role] = alive

    def on_guidance(self, t: float, heading_rad: float, vrate_mps: float, airspeed_mps: float) -> Output:
        """A planner reference stamped ``t``: a command in AUTO (or HOLD, which it ends when fresh)."""
        out = Output()
        self.guidance_t = t
        if self.manual or self.emergency is not None or self.now is None or self.stale():
            return out
        if self.holding:
            self.holding = False
            self._event(out, "planner_resumed", "guidance fresh again: back to planner guidance", "info")
        if not self.limits.valid(heading_rad, vrate_mps, airspeed_mps):
            self.dropped += 1
            self._event(out, "guidance_dropped", "guidance out of range", "warning")
            return out
        self._send(out, heading_rad, vrate_mps, airspeed_mps, "planner", t)
        return out

    def on_autopilot_event(self, kind: str) -> Output:
        """An event of the MAVLink bridge: ``pilot_mode_change`` (the autopilot
        was switched from its side) holds off emergencies, ``engaged`` ends that."""
        out = Output()
        if kind == "pilot_mode_change":
            self.autopilot_override = True
            if self.emergency is not None:
                self.emergency = None
                self._event(out, "emergency_overridden", "mode changed on the autopilot side", "warning")
        elif kind == "engaged":
            self.autopilot_override = False
        return out

    def on_emergency(self, heading_rad: float, vrate_mps: float, airspeed_mps: float, detail: str = "") -> Output:
        """The safety monitor's escape manoeuvre: flown at once unless the
        pilot has control (on the station or on the autopilot side)."""
        out = Output()
        if self.manual or self.autopilot_override or self.now is None:
            return out
        if not self.limits.valid(heading_rad, vrate_mps, airspeed_mps):
            self.dropped += 1
            return out
        entering = self.emergency is None
        self.emergency = (heading_rad, vrate_mps, airspeed_mps)
        if entering or detail != self.emergency_detail:
            self.emergency_detail = detail
            self._event(out, "emergency", detail or "escape manoeuvre", "alarm")
        self._send(out, heading_rad, vrate_mps, airspeed_mps, "emergency")
        return out

    def on_emergency_cleared(self) -> Output:
        out = Output()
        if self.emergency is not None:
            self.emergency = None
            self._event(out, "emergency_cleared", "back to planner guidance", "info")
            self._last_command_t = -math.inf
        return out

    def tick(self) -> Output:
        """Periodic work (call it often): the repeated pilot, escape or hold command."""
        out = Output()
        if self.now is None or self.now - self._last_command_t < self.params.command_period_s:
            return out
        if self.manual:
            self._send(out, *self.pilot, "pilot")
        elif self.emergency is not None:
            self._send(out, *self.emergency, "emergency")
        elif self.stale():
            if not self.holding:
                self.holding = True
                if self.guidance_t is None:  # start-up: nothing lost yet
                    self._event(out, "waiting_for_planner", "no guidance yet: holding heading and altitude", "info")
                else:
                    why = ("planner liveliness lost" if self.alive.get("planner") is False
                           else f"guidance stale > {self.params.watchdog_s:g} s")
                    self._event(out, "planner_lost", f"{why}: holding heading and altitude", "alarm")
            self._send(out, self.heading_rad % (2 * math.pi), 0.0, self.cruise_airspeed_mps, "hold")
        return out

    # -- inputs: the pilot ----------------------------------------------------
    def pilot_values(self, heading_rad: float | None = None, vrate_mps: float | None = None,
                     airspeed_mps: float | None = None) -> tuple[float, float, float]:
        """The pilot's command with these fields changed (a takeover without a
        heading keeps the aircraft's). Raises ValueError when out of range."""
        heading, vrate, airspeed = self.pilot
        if heading_rad is None and self.now is not None and not self.manual:
            heading = self.heading_rad
        if heading_rad is not None:
            heading = heading_rad
        if vrate_mps is not None:
            vrate = vrate_mps
        if airspeed_mps is not None:
            airspeed = airspeed_mps
        if not self.limits.valid(heading, vrate, airspeed):
            lim = self.limits
            raise ValueError(f"pilot command out of range: |vrate| <= {lim.vrate_limit_mps} m/s, airspeed in "
                             f"[{lim.min_airspeed_mps}, {lim.max_airspeed_mps}] m/s, all finite")
        return heading, vrate, airspeed

    def takeover(self, heading_rad: float | None = None, vrate_mps: float | None = None,
                 airspeed_mps: float | None = None) -> Output:
        """MANUAL, whatever the mode; the pilot's command goes out at once."""
        out = Output()
        self.pilot = self.pilot_values(heading_rad, vrate_mps, airspeed_mps)
        self.manual = True
        self.emergency = None
        self._event(out, "takeover", f"pilot has control: {self.describe_pilot()}", "warning")
        self._send(out, *self.pilot, "pilot")
        return out

    def pilot_command(self, heading_rad: float | None = None, vrate_mps: float | None = None,
                      airspeed_mps: float | None = None) -> Output:
        """A new pilot command in MANUAL (ValueError otherwise), sent at once."""
        if not self.manual:
            raise ValueError("not in MANUAL: take over first (panelnav gs takeover)")
        out = Output()
        self.pilot = self.pilot_values(heading_rad, vrate_mps, airspeed_mps)
        self._send(out, *self.pilot, "pilot")
        return out

    def release(self) -> Output:
        """Back to AUTO; the next tick or guidance sends."""
        out = Output()
        self.manual = False
        self._last_command_t = -math.inf
        self._event(out, "release", "planner guidance passes again", "info")
        return out

    def describe_pilot(self) -> str:
        h, v, a = self.pilot
        return f"heading {math.degrees(h):.0f} deg, vrate {v:+.1f} m/s, airspeed {a:.1f} m/s"

    # -- decisions ------------------------------------------------------------
    def stale(self) -> bool:
        """The watchdog's verdict: planner liveliness gone, or its guidance too old."""
        if self.now is None:
            return False
        if self.alive.get("planner") is False:
            return True
        return self.guidance_t is None or self.now - self.guidance_t > self.params.watchdog_s

    def guidance_age_s(self) -> float | None:
        return None if (self.now is None or self.guidance_t is None) else self.now - self.guidance_t

    def _event(self, out: Output, kind: str, detail: str, level: Level) -> None:
        t = self.now if self.now is not None else 0.0
        if level == "alarm":
            self.alarms.append(f"t={t:.1f}s {kind}: {detail}")
        out.events.append(Event(vehicle=self.vehicle, seq=self._next_seq(), t=t, kind=kind, detail=detail,
                                level=level))

    def _command(self, t: float, heading: float, vrate: float, airspeed: float, source: CommandSource) -> Command:
        return Command(vehicle=self.vehicle, seq=self._next_seq(), t=t, heading_rad=heading, vrate_mps=vrate,
                       airspeed_mps=airspeed, source=source)

    def _send(self, out: Output, heading: float, vrate: float, airspeed: float, source: CommandSource,
              t: float | None = None) -> None:
        if self.now is None:
            return
        if not self.limits.valid(heading, vrate, airspeed):
            self.dropped += 1
            return
        out.command = self._command(self.now if t is None else t, heading, vrate, airspeed, source)
        self.last_command = out.command
        self._last_command_t = self.now
