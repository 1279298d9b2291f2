"""Messages and the bus: the codec rejects what it must, peers on loopback
deliver, subscribers count rejects and go on, liveliness comes and goes."""

from __future__ import annotations

import math
import threading
import time

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.bus import BusConfig, Publisher, Subscriber, open_session
from bridge.keys import Keys, check_vehicle_id
from bridge.messages import Command, Detections, Event, Guidance, MessageError, State, decode, encode
from bridge.scan import Scan
from tests.netutil import free_port, wait_for


def state(**kw) -> State:
    base = {"vehicle": "uav1", "seq": 1, "t": 2.5, "position_m": [0.0, 0.0, 180.0],
            "velocity_mps": [0.0, -22.0, 0.0], "heading_rad": math.pi, "airspeed_mps": 22.0, "vrate_mps": 0.0}
    base.update(kw)
    return State(**base)


def test_round_trip_of_every_message_type():
    msgs = [
        state(),
        Guidance(vehicle="uav1", seq=2, t=3.0, heading_rad=1.0, vrate_mps=3.3, airspeed_mps=22.0),
        Command(vehicle="uav1", seq=3, t=3.0, heading_rad=1.0, vrate_mps=-1.0, airspeed_mps=22.0, source="pilot"),
        Detections(vehicle="uav1", seq=4, t=3.0, origin_m=[0, 0, 100], heading_rad=0.0, azimuth_rad=[0.1],
                   elevation_rad=[0.0], range_m=[120.0], points_m=[[12.0, 119.0, 100.0]], max_range_m=300.0,
                   elevation_min_rad=-0.78, elevation_max_rad=0.78, azimuth_min_rad=-0.52, resolution_rad=0.035),
        Event(vehicle="uav1", seq=5, t=3.0, kind="takeover", level="warning"),
    ]
    for m in msgs:
        assert decode(encode(m)) == m
        assert decode(encode(m), type(m)) == m


def test_a_sensor_scan_crosses_the_bus_and_arrives_as_the_same_scan():
    import numpy as np

    from planner import Box
    from sim_vehicle.range_finder import RangeFinder, SensorParams

    scan = RangeFinder(SensorParams(), [Box((0.0, -150.0), (80.0, 40.0), 120.0)]).scan(4.2, [0.0, 0.0, 100.0], math.pi)
    assert scan.count > 0
    back = Scan.from_message(decode(encode(scan.to_message("uav1", 7)), Detections))
    for name in ("origin", "azimuth_rad", "elevation_rad", "range_m", "points"):
        np.testing.assert_array_equal(getattr(back, name), getattr(scan, name))
    for name in ("t", "heading_rad", "max_range_m", "elevation_min_rad", "elevation_max_rad", "azimuth_min_rad",
                 "resolution_rad"):
        assert getattr(back, name) == getattr(scan, name)


@pytest.mark.parametrize("bad", [
    state(position_m=[0.0, float("nan"), 1.0]), state(airspeed_mps=float("inf")), state(heading_rad=7.0),
    state(schema=2), state(seq=-1), state(position_m=[1.0, 2.0]),
])
def test_invalid_messages_never_leave_and_are_rejected_on_arrival(bad):
    with pytest.raises(MessageError):
        encode(bad)
    raw = msgspec.msgpack.encode(bad)  # forged by someone else
    with pytest.raises(MessageError):
        decode(raw, State)


def test_wrong_type_on_a_key_is_rejected():
    g = Guidance(vehicle="uav1", seq=2, t=3.0, heading_rad=1.0, vrate_mps=0.0, airspeed_mps=22.0)
    with pytest.raises(MessageError):
        decode(encode(g), Command)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_payloads_raise_message_error_only(payload):
    for kind in (None, State, Command, Detections):
        try:
            message = decode(payload, kind)
        except MessageError as exc:
            assert exc.reason  # a typed error with a reason, never another exception
        else:
            assert isinstance(message, msgspec.Struct) and message.schema == 1


def test_keys_are_per_vehicle_and_refuse_wildcards():
    k = Keys("uav-1")
    assert k.state == "panelnav/uav-1/state" and k.alive("planner") == "panelnav/uav-1/alive/planner"
    for bad in ("", "a/b", "*", "x" * 65, "uav 1"):
        with pytest.raises(ValueError):
            check_vehicle_id(bad)
    with pytest.raises(ValueError):
        k.topic("nonsense")




def test_peers_on_loopback_deliver_reliably_and_count_rejects():
    port = free_port()
    keys = Keys("uav1")
    with open_session(BusConfig.embedded_listener(port)) as a, open_session(BusConfig.embedded_connector(port)) as b:
        got: list[State] = []
        lock = threading.Lock()

        def handler(m):
            with lock:
                got.append(m)

        sub = Subscriber(b, keys.state, State, handler, vehicle="uav1")
        time.sleep(0.3)
        pub = Publisher(a, keys.state, reliable=True)
        for i in range(200):
            pub.publish(state(seq=i))
        raw = a.declare_publisher(keys.state)
        raw.put(b"garbage")
        raw.put(msgspec.msgpack.encode(state(position_m=[0.0, float("inf"), 0.0])))
        raw.put(encode(state(vehicle="intruder")))
        assert wait_for(lambda: sub.received == 200 and sub.rejected == 3)
        assert [m.seq for m in got] == list(range(200))
        pub.publish(state(seq=200))  # still alive after the rejects
        assert wait_for(lambda: sub.received == 201)


def test_liveliness_token_appears_and_disappears():
    port = free_port()
    keys = Keys("uav1")
    with open_session(BusConfig.embedded_listener(port)) as a, open_session(BusConfig.embedded_connector(port)) as b:
        seen: list[tuple[str, str]] = []
        b.liveliness().declare_subscriber(keys.alive_all, lambda s: seen.append((str(s.key_expr), str(s.kind))),
                                          history=True)
        token = a.liveliness().declare_token(keys.alive("planner"))
        assert wait_for(lambda: any(k.endswith("planner") and "PUT" in kind for k, kind in seen))
        token.undeclare()
        assert wait_for(lambda: any("DELETE" in kind for _, kind in seen))


def _scan(**kw) -> Detections:
    base = {"vehicle": "uav1", "seq": 4, "t": 3.0, "origin_m": [0, 0, 100], "heading_rad": 0.0,
            "azimuth_rad": [0.1], "elevation_rad": [0.0], "range_m": [120.0], "points_m": [[12.0, 119.0, 100.0]],
            "max_range_m": 300.0, "elevation_min_rad": -0.78, "elevation_max_rad": 0.78, "azimuth_min_rad": -0.52,
            "resolution_rad": 0.035}
    base.update(kw)
    return Detections(**base)


@pytest.mark.parametrize("bad", [
    {"resolution_rad": 1.0},  # coarser than any fan
    {"elevation_min_rad": 0.5, "elevation_max_rad": 0.4},  # not a fan
    {"azimuth_min_rad": 0.3},
    {"azimuth_rad": [-1.5]},  # a hit outside the fan it claims
    {"elevation_rad": [1.2]},
])
def test_a_scan_whose_geometry_does_not_hold_together_is_rejected(bad):
    with pytest.raises(MessageError):
        encode(_scan(**bad))
    assert decode(encode(_scan()), Detections) == _scan()
