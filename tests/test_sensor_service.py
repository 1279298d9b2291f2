"""`panelnav sensor` casts the scenario's beams from the bus state (what a
bridge publishes for a SITL or real aircraft), at the sensor rate of vehicle
time, and sees the true obstacles."""

from __future__ import annotations

import math
import threading
import time

from bridge.bus import BusConfig, Publisher, Subscriber, open_session
from bridge.keys import Keys
from bridge.messages import Detections, State
from panelnav.scenario import load_scenario
from sim_vehicle.range_finder import RangeFinder
from sim_vehicle.sensor_service import SensorService
from tests.conftest import SCENARIOS
from tests.netutil import free_port, wait_for


def test_sensor_scans_at_its_rate_from_bus_states_and_hits_the_true_boxes():
    sc = load_scenario(SCENARIOS / "paper-1.yaml")
    box = sc.obstacles[0]
    port = free_port()
    service = SensorService(RangeFinder(sc.sensor, sc.boxes()), BusConfig.embedded_listener(port), "uav1",
                            sc.sensor.rate_hz)
    runner = threading.Thread(target=service.run, kwargs={"max_wall_s": 30.0}, daemon=True)
    runner.start()
    got: list[Detections] = []
    try:
        with open_session(BusConfig.embedded_connector(port)) as session:
            keys = Keys("uav1")
            sub = Subscriber(session, keys.detections, Detections, got.append, "uav1")
            pub = Publisher(session, keys.state, reliable=True)
            # 150 m before the first box's centre, level with it, heading at it
            cx, cy = box.center
            start = (cx, cy + box.size[1] / 2 + 150.0, min(box.height / 2, 100.0))
            assert wait_for(lambda: (pub.publish(State(
                vehicle="uav1", seq=0, t=0.0, position_m=list(start), velocity_mps=[0.0, -22.0, 0.0],
                heading_rad=math.pi, airspeed_mps=22.0, vrate_mps=0.0)) or got), 10.0)
            n0 = len(got)
            for k in range(1, 51):  # 2 s of vehicle time at 25 Hz, paced (the sensor takes the freshest)
                pub.publish(State(vehicle="uav1", seq=k, t=k * 0.04, position_m=list(start),
                                  velocity_mps=[0.0, -22.0, 0.0], heading_rad=math.pi, airspeed_mps=22.0,
                                  vrate_mps=0.0))
                time.sleep(0.02)
            assert wait_for(lambda: len(got) >= n0 + 19, 5.0)
            sub.undeclare()
    finally:
        service.stop()
        runner.join(10.0)
    assert 19 <= len(got) - n0 <= 21  # 10 Hz of vehicle time (2 s), not 25 Hz of messages
    assert any(len(d.range_m) > 0 for d in got)
    assert all(min(d.range_m, default=300.0) > 100.0 for d in got)  # the face is 150 m away, the beams oblique
