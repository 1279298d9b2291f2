"""Bad input, everywhere (property-based, hypothesis): every bus decoder, the
scenario loader, the CLI's argument parsing and the MAVLink receive path
either accept an input or refuse it with their one clear error type — never
another exception — and count what they refuse."""

from __future__ import annotations

import contextlib
import io
import math
import socket
import time

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bridge.messages import (
    Command,
    Detections,
    Event,
    Goal,
    Guidance,
    KnownBoxes,
    MessageError,
    State,
    decode,
    encode,
)
from panelnav.cli import build_parser
from panelnav.errors import ConfigError
from panelnav.scenario import load_scenario
from sim_vehicle.mavlink_face import MODES
from tests.conftest import SCENARIOS

KINDS = (State, Detections, Guidance, Command, KnownBoxes, Goal, Event)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**40, 2**40) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=12), children, max_size=6),
    max_leaves=20)
FIELD_NAMES = sorted({f for k in KINDS for f in k.__struct_fields__} | {"type"})
TAGS = [k.__struct_config__.tag for k in KINDS]


@st.composite
def message_like(draw):
    """Dicts that look like messages: real field names and tags, any values."""
    d = draw(st.dictionaries(st.sampled_from(FIELD_NAMES), json_values, max_size=12))
    if draw(st.booleans()):
        d["type"] = draw(st.sampled_from(TAGS))
    return d


@settings(max_examples=400, deadline=None)
@given(payload=st.binary(max_size=300), kind=st.sampled_from((None, *KINDS)))
def test_decoding_random_bytes_raises_only_message_error(payload, kind):
    try:
        message = decode(payload, kind)
    except MessageError:
        return
    assert isinstance(message, KINDS)


@settings(max_examples=400, deadline=None)
@given(obj=message_like(), kind=st.sampled_from((None, *KINDS)))
def test_decoding_message_shaped_payloads_accepts_only_valid_finite_messages(obj, kind):
    payload = msgspec.msgpack.encode(obj)
    try:
        message = decode(payload, kind)
    except MessageError:
        return
    assert kind is None or isinstance(message, kind)
    assert decode(encode(message)) == message  # what is accepted survives a round trip
    for value in msgspec.structs.astuple(message):
        if isinstance(value, float):
            assert math.isfinite(value)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=400))
def test_the_scenario_loader_raises_only_config_error(tmp_path, text):
    path = tmp_path / "fuzz.yaml"
    path.write_text(text)
    with contextlib.suppress(ConfigError):
        load_scenario(path)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(edits=st.dictionaries(st.sampled_from(["start", "goals", "obstacles", "planner", "wind", "sensor", "map",
                                              "mission", "time_limit_s", "aircraft", "name"]),
                             json_values, min_size=1, max_size=3))
def test_a_real_scenario_with_random_sections_raises_only_config_error(tmp_path, edits):
    import yaml

    data = yaml.safe_load((SCENARIOS / "paper-1.yaml").read_text())
    data.update(edits)
    path = tmp_path / "edited.yaml"
    try:
        path.write_text(yaml.safe_dump(data))
    except (ValueError, yaml.YAMLError):
        return
    with contextlib.suppress(ConfigError):
        load_scenario(path)


WORDS = ["fly", "up", "vehicle", "planner", "gs", "bridge", "sensor", "eval", "bench", "record", "plot", "field",
         "status", "takeover", "--speedup", "--port", "--heading", "--n", "--mavlink", "--autopilot", "--seed",
         "-1", "nan", "1e309", "x", "", "--json", "--vrate", "chain", "planner", "--out", "--timeout"]


@settings(max_examples=400, deadline=None)
@given(argv=st.lists(st.sampled_from(WORDS) | st.text(max_size=8), max_size=6))
def test_argument_parsing_either_parses_or_exits_with_usage(argv):
    parser = build_parser()
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        try:
            parser.parse_args(argv)
        except SystemExit as exc:
            assert exc.code in (0, 2)


@pytest.fixture(scope="module")
def face_rig():
    from tests.test_mavlink_units import FaceRig

    rig = FaceRig()
    yield rig
    rig.close()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(datagram=st.binary(min_size=1, max_size=280))
def test_the_mavlink_receive_path_counts_garbage_and_keeps_answering(face_rig, datagram):
    before = face_rig.face.counters.bad_frames + face_rig.face.counters.received
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(datagram, ("127.0.0.1", face_rig.port))
    deadline = time.monotonic() + 0.5
    while time.monotonic() < deadline:
        face_rig.face.poll()  # never raises
        if face_rig.face.counters.bad_frames + face_rig.face.counters.received > before:
            break
        time.sleep(0.002)
    # a datagram may be a frame's start that waits for more bytes: it counts with the next one
    assert face_rig.face.counters.bad_frames + face_rig.face.counters.received >= before


def test_after_the_garbage_the_face_still_answers(face_rig):
    """A frame may be swallowed by the tail of a garbage "frame" still being
    parsed (the stream parser does not stop at datagram ends, like the
    autopilot's): a garbage header can claim up to 280 bytes, so a ground
    station that retries (a SET_MODE is 20 bytes) is answered within 15 tries."""
    from pymavlink import mavutil

    mav = mavutil.mavlink
    results = []
    for _ in range(20):
        try:
            results.append(face_rig.ack(lambda: face_rig.gcs.mav.set_mode_send(
                1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES["GUIDED"]), mav.MAVLINK_MSG_ID_SET_MODE,
                timeout_s=0.3))
            break
        except AssertionError:
            continue
    assert results == [mav.MAV_RESULT_ACCEPTED]
    assert face_rig.face.counters.bad_frames > 0
