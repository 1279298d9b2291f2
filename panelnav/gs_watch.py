"""`panelnav gs watch`: a live terminal view of one vehicle's flight, and the
text of `gs status`.

A bus client like the other `gs` verbs (same endpoints, same identity on a
secured bus). It subscribes to the vehicle's state, guidance, command, map
and events, asks the ground station for its status once a second, and
draws: the station's mode and the autopilot's, links and alarms (from the
status), position, reference against actual heading and vertical rate, the
known boxes, and the events as they arrive. On a terminal the view is
redrawn in place (rich); written to a file or a pipe it prints one plain
frame every two seconds instead, so a log stays readable. Ctrl-C (or
``--duration``) ends it with exit status 0.
"""

from __future__ import annotations

import collections
import contextlib
import json
import math
import sys
import threading
import time
from typing import Any

import zenoh

from bridge.bus import Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Command, Event, Guidance, KnownBoxes, State
from panelnav.bus_client import pilot_client
from panelnav.errors import UserError

__all__ = ["Telemetry", "status_lines", "watch"]

FRAME_S = 2.0  # a plain frame's period when the output is not a terminal
STATUS_S = 1.0  # how often the ground station is asked for its status


def status_lines(reply: dict, flight: bool = True) -> list[str]:
    """`gs status` as text (also the head of `gs watch`, which draws the flight itself: ``flight``
    False leaves out the vehicle and the last command); "alarms: none" only when none is active."""
    ap = reply.get("autopilot") or {}
    engaged = {True: "bridge engaged", False: "bridge NOT commanding", None: ""}[ap.get("bridge_engaged")]
    lines = [f"mode {reply['mode']}" + ("  (HOLDING: planner lost)" if reply.get("holding") else "")
             + (f"  (EMERGENCY since t {reply['emergency']['since_t_s']} s: {reply['emergency']['detail']})"
                if reply.get("emergency") else "")
             + f"   autopilot {ap.get('mode') or '?'}" + ("" if ap.get("armed") in (None, True) else " DISARMED")
             + (f", {engaged}" if engaged else "")]
    since = reply.get("links_since_utc", {})
    links = [f"{role} {state}" + (f" since {since[role]}" if state == "lost" and since.get(role) else "")
             for role, state in reply["links"].items()]
    lines.append("links: " + (", ".join(links) or "none seen yet"))
    if flight and reply.get("vehicle"):
        v = reply["vehicle"]
        lines.append(f"vehicle t {v['t_s']} s  position {v['position_m']}  altitude {v['altitude_m']} m"
                     f"  airspeed {v['airspeed_mps']} m/s  heading {v['heading_deg']} deg")
    if flight and reply.get("last_command"):
        c = reply["last_command"]
        lines.append(f"last command ({c['source']}): heading {c['heading_deg']} deg, vrate {c['vrate_mps']} m/s,"
                     f" airspeed {c['airspeed_mps']} m/s at t {c['t_s']} s")
    alarms = reply.get("alarms", [])
    lines.append(f"alarms ({len(alarms)}):" if alarms else "alarms: none")
    for a in alarms:
        t = "" if a["t_s"] is None else f"t {a['t_s']} s "
        lines.append(f"  {t}{a['utc']}  {a['kind']}: {a['detail']}")
    if any(a["kind"] == "pilot_mode_change" for a in alarms):
        lines.append("  (`panelnav gs ack` acknowledges the autopilot-side mode change)")
    return lines



class Telemetry:
    """The newest of each message, and the events as they came (thread-safe:
    subscribers write, the drawing loop reads)."""

    def __init__(self, events: int = 12) -> None:
        self._lock = threading.Lock()
        self.state: State | None = None
        self.guidance: Guidance | None = None
        self.command: Command | None = None
        self.boxes: KnownBoxes | None = None
        self.events: collections.deque[Event] = collections.deque(maxlen=events)
        self.status: dict[str, Any] | None = None
        self.status_error = ""

    def put(self, m: State | Guidance | Command | KnownBoxes | Event) -> None:
        with self._lock:
            if isinstance(m, Event):
                self.events.append(m)
            elif isinstance(m, State):
                self.state = m
            elif isinstance(m, Guidance):
                self.guidance = m
            elif isinstance(m, Command):
                self.command = m
            else:
                self.boxes = m

    def set_status(self, status: dict[str, Any] | None, error: str = "") -> None:
        with self._lock:
            self.status, self.status_error = status, error

    def lines(self) -> list[str]:
        """The view as plain lines: the station's status first, then the flight."""
        with self._lock:
            st, g, c, boxes, events = self.state, self.guidance, self.command, self.boxes, list(self.events)
            status, error = self.status, self.status_error
        out = status_lines(status, flight=False) if status else [f"ground station: {error or 'no answer yet'}"]
        if st is not None:
            e, n, u = st.position_m
            out.append(f"vehicle t {st.t:.1f} s  E {e:.0f} N {n:.0f} U {u:.0f} m  airspeed {st.airspeed_mps:.1f} m/s"
                       f"  autopilot {st.mode or '?'}")

        def deg(x: float | None) -> str:
            return "   -   " if x is None else f"{math.degrees(x):6.1f}°"

        def rate(x: float | None) -> str:
            return "   -   " if x is None else f"{x:+6.2f}"

        out.append(f"heading  actual {deg(st and st.heading_rad)}  reference {deg(g and g.heading_rad)}"
                   f"  command {deg(c and c.heading_rad)}" + (f" ({c.source})" if c else ""))
        out.append(f"vrate    actual {rate(st and st.vrate_mps)}  reference {rate(g and g.vrate_mps)}"
                   f"  command {rate(c and c.vrate_mps)} m/s")
        known = boxes.boxes if boxes else []
        out.append(f"known boxes: {len(known)}" + ("" if not known else "  " + "; ".join(
            f"({b.center_m[0]:.0f}, {b.center_m[1]:.0f}) {b.size_m[0]:.0f}x{b.size_m[1]:.0f} m, {b.height_m:.0f} m"
            for b in known[:6]) + ("; …" if len(known) > 6 else "")))
        out.append("events:" if events else "events: none yet")
        out.extend(f"  t {ev.t:7.1f} s  {ev.level:<7} {ev.kind}: {ev.detail}" for ev in events)
        return out


def watch(vehicle: str, port: int, connect: str | None = None, secure: str | None = None,
          duration_s: float | None = None) -> int:
    """Run the live view until Ctrl-C or ``duration_s``; 0 on a clean end."""
    if duration_s is not None and not duration_s > 0:
        raise UserError(f"--duration must be > 0, got {duration_s}")
    config = pilot_client(port, connect, secure)
    endpoint = config.connect[0]
    keys = Keys(vehicle)
    tele = Telemetry()
    end = math.inf if duration_s is None else time.monotonic() + duration_s
    try:
        with open_session(config, wait_s=10.0) as session:
            subs = [Subscriber(session, key, kind, tele.put, vehicle) for key, kind in (
                (keys.state, State), (keys.guidance, Guidance), (keys.command, Command), (keys.map, KnownBoxes),
                (keys.events, Event))]
            with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a pilot leaves the view
                _draw_until(end, session, keys, tele, f"panelnav gs watch: {vehicle} on {endpoint}")
            for s in subs:
                s.undeclare()
    except zenoh.ZError as exc:
        raise UserError(f"bus error watching {vehicle!r} on {endpoint}: {exc}") from None
    return 0


def _ask_status(session: zenoh.Session, keys: Keys, tele: Telemetry) -> None:
    try:
        for reply in session.get(keys.gs("status"), payload=b"{}", timeout=0.8):
            if reply.ok is not None:
                tele.set_status(json.loads(reply.ok.payload.to_bytes()))
                return
        tele.set_status(None, "no answer (is `panelnav gs` running?)")
    except zenoh.ZError as exc:
        tele.set_status(None, f"bus error: {exc}")


def _draw_until(end: float, session: zenoh.Session, keys: Keys, tele: Telemetry, title: str) -> None:
    next_status = 0.0
    if sys.stdout.isatty():
        from rich.live import Live
        from rich.panel import Panel
        from rich.text import Text

        def frame() -> Panel:
            return Panel(Text("\n".join(tele.lines())), title=title, subtitle="Ctrl-C to quit")

        with Live(frame(), refresh_per_second=4, screen=False) as live:
            while time.monotonic() < end:
                if time.monotonic() >= next_status:
                    _ask_status(session, keys, tele)
                    next_status = time.monotonic() + STATUS_S
                live.update(frame())
                time.sleep(0.25)
        return
    next_frame = 0.0
    while time.monotonic() < end:
        now = time.monotonic()
        if now >= next_status:
            _ask_status(session, keys, tele)
            next_status = now + STATUS_S
        if now >= next_frame:
            print(f"== {title}  {time.strftime('%H:%M:%S', time.gmtime())} UTC", flush=False)
            print("\n".join(tele.lines()), flush=True)
            next_frame = now + FRAME_S
        time.sleep(min(0.25, max(0.0, end - time.monotonic())))
