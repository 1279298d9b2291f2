"""`panelnav sensor`: the simulated range finder alone, driven by the bus.

With a real or SITL autopilot behind `panelnav bridge` there is no simulated
aircraft to carry the range finder; this process plays the paper's
simulated sensor: on each `State` (from the bridge) at the sensor rate of
vehicle time it casts the beam fan against the scenario's true obstacles and
publishes `Detections`, exactly as `panelnav vehicle` does for its own
aircraft.
"""

from __future__ import annotations

import threading

import numpy as np
import zenoh

from bridge.bus import BusConfig, Publisher, Subscriber
from bridge.messages import State
from bridge.service import Service
from sim_vehicle.range_finder import RangeFinder


class SensorService(Service):
    role = "sensor"

    def __init__(self, sensor: RangeFinder, bus: BusConfig, vehicle: str, rate_hz: float) -> None:
        super().__init__(bus, vehicle)
        self.sensor = sensor
        self.period = 1.0 / rate_hz
        self._next_t = -float("inf")
        self._state: State | None = None
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self._seq = 0
        self.scans = 0

    def describe(self) -> str:
        return f"scans at {1.0 / self.period:g} Hz of vehicle time"

    def setup(self, session: zenoh.Session) -> None:
        self.pub = Publisher(session, self.keys.detections, reliable=False)
        self.sub = Subscriber(session, self.keys.state, State, self._on_state, self.vehicle)

    def _on_state(self, m: State) -> None:
        with self._lock:
            self._state = m
        self._wake.set()

    def tick(self) -> bool:
        self._wake.wait(0.1)
        self._wake.clear()
        with self._lock:
            st, self._state = self._state, None
        if st is None or st.t < self._next_t:
            return True
        if self._next_t == -float("inf"):
            self._next_t = st.t  # the first state
        self._next_t += self.period
        scan = self.sensor.scan(st.t, np.array(st.position_m), st.heading_rad)
        self._seq += 1
        self.pub.publish(scan.to_message(self.vehicle, self._seq))
        self.scans += 1
        return True
