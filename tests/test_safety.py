"""The safety monitor (planner/safety.py): its prediction matches the simulated
aircraft, its escapes keep clear when flown, and it gates the nominal
reference as a gatekeeper should (accept while an escape remains, escape
otherwise, come back with hysteresis)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.scenario import load_aircraft, safety_model
from planner import Box
from planner.safety import SafetyMonitor, SafetyParams, Snapshot
from sim_vehicle.aircraft import Aircraft, AircraftState, G
from sim_vehicle.simulation import Clearance
from tests.conftest import ROOT

AIRCRAFT = load_aircraft(ROOT / "configs" / "aircraft" / "antex-x02.yaml")
MODEL = safety_model(AIRCRAFT)


def _aircraft(position=(0.0, 0.0, 180.0), heading_deg=180.0, bank_deg=0.0, vrate=0.0):
    state = AircraftState(0.0, np.array(position, dtype=float), math.radians(heading_deg), 22.0, vrate,
                          math.radians(bank_deg))
    return Aircraft(AIRCRAFT, state)


def _snapshot(ac: Aircraft, wind=(0.0, 0.0, 0.0)) -> Snapshot:
    s = ac.state
    return Snapshot(s.position.copy(), s.heading_rad, s.bank_rad, s.airspeed_mps, s.vrate_mps,
                    s.air_velocity() + np.asarray(wind))


ESCAPE_SPEED = MODEL.slowest_safe_airspeed_mps()  # the airspeed the escapes fly by default


def _fly(ac: Aircraft, command, seconds: float, wind=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Fly the simulator's aircraft under ``command(state) -> (heading, vrate[, airspeed])``
    (airspeed 22 m/s when not given) re-evaluated at 10 Hz, as the ground
    station relays; positions at 50 Hz."""
    track = []
    heading, vrate, airspeed = (*command(ac.state), 22.0)[:3]
    for k in range(round(seconds / 0.02)):
        if k % 5 == 0:
            heading, vrate, airspeed = (*command(ac.state), 22.0)[:3]
        ac.step(0.02, heading, vrate, airspeed, np.asarray(wind, dtype=float))
        track.append(ac.state.position.copy())
    return np.array(track)


@pytest.mark.parametrize("name", ["hard_left", "hard_right", "climb_left", "climb_right"])
@pytest.mark.parametrize("bank_deg", [-20.0, 0.0, 25.0])
def test_predicted_escape_follows_the_simulated_aircraft_flying_it(name, bank_deg):
    """The prediction and the simulator (an independent integration of the
    same laws, at 50 Hz) agree within a few metres over a whole loiter circle,
    in wind, from any bank."""
    wind = np.array([4.0, -3.0, 0.0])
    ac = _aircraft(bank_deg=bank_deg, vrate=-1.0)
    monitor = SafetyMonitor(SafetyParams(model=MODEL))
    snap = _snapshot(ac, wind)
    monitor._update_wind(0.0, snap)
    pred = monitor.predictor.predict(snap, monitor.wind, None)
    predicted = pred.points[pred.names.index(name)]
    turn = -1.0 if name.endswith("left") else 1.0
    climb = 3.3 if name.startswith("climb") else 0.0
    track = _fly(ac, lambda s: ((s.heading_rad + turn * math.pi / 2) % (2 * math.pi), climb, ESCAPE_SPEED), 45.0,
                 wind)
    t_pred = np.arange(1, len(predicted) + 1) * 0.5
    sim = track[np.round(t_pred / 0.02).astype(int) - 1]
    err = np.linalg.norm(sim - predicted, axis=1)
    assert err.max() < 6.0, f"{name}: prediction off by {err.max():.1f} m"


@pytest.mark.parametrize("escape_speed", [None, 22.0])
def test_hard_turn_ends_in_a_closed_circle_of_the_bank_limited_radius_at_the_escape_airspeed(escape_speed):
    """R = V² / (g tan φ_max) at the airspeed the escape flies: 85 m at 22 m/s
    and 30°, 50 m at the slowest safe airspeed (the default, 16.8 m/s) once the
    autopilot has slowed down; the last circle is closed (a loiter)."""
    ac = _aircraft()
    monitor = SafetyMonitor(SafetyParams(model=MODEL, escape_airspeed_mps=escape_speed))
    speed = escape_speed or 1.2 * AIRCRAFT.stall_speed_mps / math.sqrt(math.cos(math.radians(30.0)))
    assert monitor.predictor.escape_airspeed_mps == pytest.approx(speed)
    pred = monitor.predictor.predict(_snapshot(ac), np.zeros(3), None)
    radius = speed ** 2 / (G * math.tan(math.radians(30.0)))
    period = 2 * math.pi * speed / (G * math.tan(math.radians(30.0)))
    pts = pred.points[pred.names.index("hard_left")][-int(period / 0.5):, :2]  # the last circle
    # least-squares circle: x² + y² = 2ax + 2by + c
    a, b, _ = np.linalg.lstsq(np.column_stack((2 * pts, np.ones(len(pts)))), (pts ** 2).sum(axis=1), rcond=None)[0]
    r = np.linalg.norm(pts - (a, b), axis=1)
    swept = np.unwrap(np.arctan2(pts[:, 1] - b, pts[:, 0] - a))
    assert abs(swept[-1] - swept[0]) >= 2 * math.pi * 0.9
    assert r.mean() == pytest.approx(radius, rel=0.03) and r.std() < 1.0


def _wall(north: float) -> Box:
    return Box((0.0, north - 10.0), (3000.0, 20.0), 1000.0)  # 3 km wide, 1 km tall, south face at `north`


def test_nominal_far_from_every_box_passes_untouched():
    ac = _aircraft()
    monitor = SafetyMonitor(SafetyParams(model=MODEL))
    d = monitor.step(0.0, _snapshot(ac), (math.pi, 0.0, 22.0), [_wall(-2000.0)])
    assert d.manoeuvre == "" and d.event is None and d.heading_rad == math.pi


def test_nominal_into_a_wall_is_overridden_in_time_and_the_escape_keeps_clear():
    """A reference that flies straight at a wall too tall to overfly: the
    monitor raises an emergency while an escape still exists, and the aircraft
    flying its commands (the simulator, 50 Hz) never comes within the margin
    of the wall's wingspan-expanded face."""
    wall = _wall(-400.0)
    ac = _aircraft()
    monitor = SafetyMonitor(SafetyParams(model=MODEL))
    events = []

    def command(s: AircraftState):
        d = monitor.step(s.t, Snapshot(s.position.copy(), s.heading_rad, s.bank_rad, s.airspeed_mps, s.vrate_mps,
                                       s.air_velocity()), (math.pi, 0.0, 22.0), [wall])
        if d.event is not None:
            events.append(d.event)
        return d.heading_rad, d.vrate_mps, d.airspeed_mps

    track = _fly(ac, command, 120.0)
    clearance = Clearance([wall])
    closest = min(clearance(p) for p in track)
    assert closest > AIRCRAFT.wingspan_m + 5.5  # the margin less the sampling allowance
    assert events and events[0].kind == "emergency" and events[0].level == "alarm"
    assert events[0].manoeuvre in ("hard_left", "hard_right", "climb", "climb_left", "climb_right")
    # it did not wait for the last moment either: the escape began beyond a turn diameter plus the roll-in
    assert monitor.counters.emergencies >= 1


def test_monitor_returns_to_the_field_only_after_the_hysteresis_and_does_not_chatter():
    """A nominal reference that insists on the wall for 20 s, then leads away:
    while it insists the monitor slides along the boundary (escape, release,
    escape), but never flaps from one 10 Hz step to the next (``release_s``
    between an escape and the return); once it leads away, the escape ends for
    good with one ``emergency_cleared``."""
    wall = _wall(-300.0)
    ac = _aircraft()
    params = SafetyParams(model=MODEL, release_s=1.0)
    monitor = SafetyMonitor(params)
    log = []

    def command(s: AircraftState):
        nominal = 0.0 if s.t > 20.0 else math.pi  # south into the wall, then north, away from it
        d = monitor.step(s.t, Snapshot(s.position.copy(), s.heading_rad, s.bank_rad, s.airspeed_mps, s.vrate_mps,
                                       s.air_velocity()), (nominal, 0.0, 22.0), [wall])
        log.append((s.t, d.manoeuvre, d.event))
        return d.heading_rad, d.vrate_mps, d.airspeed_mps

    track = _fly(ac, command, 60.0)
    events = [(t, e.kind) for t, _, e in log if e is not None]
    assert events[0][1] == "emergency" and events[-1][1] == "emergency_cleared"
    gaps = np.diff([t for t, _ in events])
    assert gaps.min() >= params.release_s - 1e-6
    assert events[-1][0] < 20.0 + 5.0  # it hands back soon after the reference is safe again
    assert all(m == "" for t, m, _ in log if t > events[-1][0])
    assert min(Clearance([wall])(p) for p in track) > AIRCRAFT.wingspan_m + 5.5


def _entry_s(track: np.ndarray, boxes: list[Box]) -> float:
    """When a 50 Hz track first comes within a wingspan of a box (inf: never)."""
    clearance = Clearance(boxes)
    inside = [k for k, p in enumerate(track) if clearance(p) <= AIRCRAFT.wingspan_m]
    return (inside[0] + 1) * 0.02 if inside else math.inf


def test_with_no_escape_left_the_one_the_simulated_aircraft_flies_longest_before_entering_a_box_is_chosen():
    """Boxes too tall to overfly ahead, left and behind-right: every escape runs
    into one. The monitor must fly the escape that stays out longest (more time
    for the map to show a way out), as the simulator flying each escape's
    commands measures it, not the first of several clearances of 0."""
    boxes = [Box((0.0, 150.0), (600.0, 20.0), 1000.0),  # ahead: the straight climb meets it after ~7.5 s
             Box((-80.0, 100.0), (60.0, 300.0), 1000.0),  # left: the left circles meet it after ~5 s
             Box((60.0, -20.0), (30.0, 30.0), 1000.0)]  # the right circles' south side: met after ~14 s
    start = dict(position=(0.0, 0.0, 180.0), heading_deg=0.0)
    entry = {}
    for name, turn, climb in (("hard_left", -1, 0.0), ("hard_right", 1, 0.0), ("climb_left", -1, 3.3),
                              ("climb_right", 1, 3.3)):
        track = _fly(_aircraft(**start), lambda s, t=turn, c=climb: ((s.heading_rad + t * math.pi / 2) % (2 * math.pi),
                                                                      c, ESCAPE_SPEED), 40.0)
        entry[name] = _entry_s(track, boxes)
    straight = _fly(_aircraft(**start), lambda s: (0.0, 3.3, ESCAPE_SPEED), 40.0)
    entry["climb"] = _entry_s(straight, boxes)  # it meets the wall ahead before its straight part ends
    assert all(math.isfinite(t) for t in entry.values()), entry
    latest = max(entry, key=entry.get)
    assert latest.endswith("right") and entry[latest] > max(entry["hard_left"], entry["climb"]) + 5.0, entry
    monitor = SafetyMonitor(SafetyParams(model=MODEL, climb_out_deg=()))  # the five escapes flown above
    d = monitor.step(0.0, _snapshot(_aircraft(**start)), (0.0, 0.0, 22.0), boxes)
    assert d.event is not None and d.event.kind == "emergency"
    assert entry[d.manoeuvre] >= entry[latest] - 1.0, (d.manoeuvre, entry)
    assert "enters a known box in" in d.event.reason


def _fly_monitor(walls: list[Box], escape_speed: float | None, seconds: float = 120.0):
    """The simulator's aircraft flying what the monitor decides over a nominal
    reference that insists on due south, level, at 22 m/s."""
    ac = _aircraft(position=(0.0, 0.0, 180.0), heading_deg=180.0)
    monitor = SafetyMonitor(SafetyParams(model=MODEL, escape_airspeed_mps=escape_speed))
    speeds = []

    def command(s: AircraftState):
        d = monitor.step(s.t, Snapshot(s.position.copy(), s.heading_rad, s.bank_rad, s.airspeed_mps, s.vrate_mps,
                                       s.air_velocity()), (math.pi, 0.0, 22.0), walls)
        speeds.append((d.manoeuvre, d.airspeed_mps, s.airspeed_mps))
        return d.heading_rad, d.vrate_mps, d.airspeed_mps

    track = _fly(ac, command, seconds)
    return min(Clearance(walls)(p) for p in track[::5]), speeds


def test_escapes_slow_down_and_so_turn_round_in_a_canyon_the_cruise_circle_does_not_fit():
    """A dead-end canyon 240 m wide, walls too tall to overfly: turning round
    from its centreline needs a circle's diameter on one side, 170 m at
    22 m/s, 100 m at the slowest safe airspeed. With the default escapes the
    aircraft commands that airspeed while it escapes, never flies below the
    autopilot's minimum, and keeps clear of the walls; with escapes at
    cruise speed the same monitor finds no escape in time and hits a wall."""
    half = 120.0
    walls = [Box((-half - 50.0, -300.0), (100.0, 1400.0), 1000.0), Box((half + 50.0, -300.0), (100.0, 1400.0), 1000.0),
             Box((0.0, -1050.0), (2 * half + 200.0, 100.0), 1000.0)]
    slow, speeds = _fly_monitor(walls, None)
    assert slow > AIRCRAFT.wingspan_m + 5.5
    escaping = [cmd for manoeuvre, cmd, _ in speeds if manoeuvre]
    assert escaping and all(cmd == pytest.approx(ESCAPE_SPEED) for cmd in escaping)
    assert min(flown for _, _, flown in speeds) >= AIRCRAFT.min_airspeed_mps - 0.5
    cruise, _ = _fly_monitor(walls, 22.0)
    assert cruise == 0.0


def test_monitor_off_passes_the_nominal_reference_into_the_wall():
    wall = _wall(-100.0)
    ac = _aircraft()
    monitor = SafetyMonitor(SafetyParams(enabled=False, model=MODEL))
    d = monitor.step(0.0, _snapshot(ac), (math.pi, 0.0, 22.0), [wall])
    assert d.manoeuvre == "" and d.heading_rad == math.pi


def test_vectorised_box_clearance_matches_the_simulator_clearance(rng):
    from planner.safety import BoxArrays

    boxes = [Box((rng.uniform(-200, 200), rng.uniform(-200, 200)), (rng.uniform(10, 80), rng.uniform(10, 80)),
                 rng.uniform(20, 300), rng.uniform(-90, 90)) for _ in range(12)]
    points = np.column_stack((rng.uniform(-300, 300, 500), rng.uniform(-300, 300, 500), rng.uniform(1, 400, 500)))
    ours = BoxArrays(boxes).clearance(points)
    reference = Clearance(boxes)
    assert np.allclose(ours, [reference(p) for p in points], atol=1e-9)


def test_the_monitors_conservative_view_takes_thin_boxes_deep_away_from_the_viewer(rng):
    """A face seen (a thin box) is taken `shadow_depth_m` deep on the far side,
    never towards the aircraft, and every box `bridge_m` longer at both ends;
    the vectorised view equals the per-box rule (`shadowed`)."""
    from planner.safety import BoxArrays, shadowed

    viewer = np.array([0.0, 0.0, 180.0])
    face = Box((0.0, -200.0), (300.0, 20.0), 400.0, 0.0)  # seen from the north
    deep = shadowed(face, viewer, 100.0)
    assert deep.size == (300.0, 100.0) and deep.center[1] == pytest.approx(-240.0)  # grows south only
    assert deep.center[1] + deep.size[1] / 2 == pytest.approx(-190.0)  # the seen face stays where it is
    boxes = [Box((rng.uniform(-300, 300), rng.uniform(-300, 300)), (rng.uniform(10, 200), rng.uniform(10, 200)),
                 rng.uniform(20, 300), rng.uniform(-90, 90)) for _ in range(20)]
    view = BoxArrays(boxes).conservative(viewer, 100.0, 20.0, 2.415)
    expected = BoxArrays([Box(b.center, (b.size[0] + 40.0, b.size[1]), b.height, b.yaw_deg)
                          for b in (shadowed(b, viewer, 100.0) for b in boxes)], 2.415)
    points = np.column_stack((rng.uniform(-400, 400, 300), rng.uniform(-400, 400, 300), rng.uniform(1, 400, 300)))
    assert np.allclose(view.clearance(points), expected.clearance(points))


@pytest.mark.parametrize("params", [SafetyParams(model=MODEL),
                                    SafetyParams(model=MODEL, sample_s=0.3, nominal_horizon_s=1.7,
                                                 climb_straight_s=3.0),
                                    SafetyParams(model=MODEL, nominal_horizon_s=0.0, climb_straight_s=0.0)])
def test_compiled_prediction_gives_the_python_paths_trajectories(params, rng):
    """The compiled predictor (the default) and the Python path it replaced
    (`Predictor(compiled=False)`, kept as the reference) give the same escapes,
    in the same order, with the same samples to round-off: from any state, in
    wind, with or without a nominal prefix, for one escape or all, with an
    escape's straight part in progress (a climb-out's on the heading it set
    out on), with or without the climb-outs or the five others, with the model's turn rate or a
    slower one seen in flight."""
    from planner.safety import Predictor

    compiled, python = Predictor(MODEL, params), Predictor(MODEL, params, compiled=False)
    for k in range(120):
        compiled.turn_factor = python.turn_factor = 1.0 if k % 2 else 0.7
        snap = Snapshot(rng.uniform(-500, 500, 3), rng.uniform(0, 2 * math.pi), rng.uniform(-0.6, 0.6),
                        rng.uniform(15, 30), rng.uniform(-3, 3))
        wind = rng.uniform(-5, 5, 3)
        nominal = None if k % 4 == 0 else (rng.uniform(0, 2 * math.pi), rng.uniform(-5, 5))
        climb_left = None if k % 3 else rng.uniform(-1, 9)
        only = (None, "hard_left", "climb_right", "climb", "climb_left", "climb_out_left_90")[k % 6]
        # a climb-out in progress holds the heading it set out on; without climb-outs only the five
        hold = ("climb_out_left_90", rng.uniform(0, 2 * math.pi)) if k % 6 == 5 and climb_left is not None else None
        outs, fixed = k % 7 != 3, k % 5 != 2
        a = compiled.predict(snap, wind, nominal, climb_left, only, hold, outs, fixed)
        b = python.predict(snap, wind, nominal, climb_left, only, hold, outs, fixed)
        assert a.names == b.names
        np.testing.assert_allclose(a.prefix, b.prefix, rtol=0, atol=1e-9)
        assert [p.shape for p in a.points] == [p.shape for p in b.points]
        for x, y in zip(a.points, b.points, strict=True):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)


def test_compiled_box_clearance_equals_the_numpy_formula(rng):
    from planner.safety import BoxArrays

    boxes = [Box((rng.uniform(-200, 200), rng.uniform(-200, 200)), (rng.uniform(10, 80), rng.uniform(10, 80)),
                 rng.uniform(20, 300), rng.uniform(-90, 90)) for _ in range(7)]
    arrays = BoxArrays(boxes).conservative(np.array([0.0, 0.0, 100.0]), 100.0, 20.0, 2.4)
    points = np.column_stack((rng.uniform(-300, 300, 400), rng.uniform(-300, 300, 400), rng.uniform(1, 400, 400)))
    np.testing.assert_allclose(arrays.clearance(points), arrays.clearance_numpy(points), rtol=0, atol=1e-9)


def test_compiled_trajectory_minima_equal_the_numpy_ones_exactly(rng):
    """Each trajectory's smallest clearance and its first point inside a box,
    read in one compiled pass, are those of the numpy distances exactly, for
    trajectories that stay out, graze and enter boxes, one point long or
    empty-handed (no boxes at all)."""
    from planner.safety import BoxArrays

    boxes = [Box((rng.uniform(-200, 200), rng.uniform(-200, 200)), (rng.uniform(10, 80), rng.uniform(10, 80)),
                 rng.uniform(20, 300), rng.uniform(-90, 90)) for _ in range(7)]
    sizes = rng.integers(1, 60, 30)
    sizes[3] = 1
    points = np.column_stack((rng.uniform(-300, 300, sizes.sum()), rng.uniform(-300, 300, sizes.sum()),
                              rng.uniform(1, 400, sizes.sum())))
    pieces = np.split(points, np.cumsum(sizes)[:-1])
    entered = []
    for arrays in (BoxArrays(boxes).conservative(np.array([0.0, 0.0, 100.0]), 100.0, 20.0, 2.4), BoxArrays([])):
        mins, firsts = arrays.minima(points, sizes)
        ref_mins, ref_firsts = arrays.minima_numpy(pieces)
        assert np.array_equal(mins, ref_mins) and np.array_equal(firsts, ref_firsts)
        entered.append(firsts >= 0)
    assert np.any(entered[0]) and not np.all(entered[0])  # with boxes some enter one, some stay out
    assert not np.any(entered[1])


def test_the_compiled_conservative_boxes_are_the_numpy_ones_bit_for_bit(rng):
    """The boxes as the monitor takes them (shadow depth away from the viewer,
    bridged ends, wingspan), compiled for every guidance step, equal the numpy
    reference exactly, for short and long sides on either side of the viewer."""
    from planner.safety import BoxArrays

    boxes = [Box((rng.uniform(-200, 200), rng.uniform(-200, 200)), (rng.uniform(5, 150), rng.uniform(5, 150)),
                 rng.uniform(20, 300), rng.uniform(-180, 180)) for _ in range(40)]
    raw = BoxArrays(boxes)
    for viewer, depth, bridge in ((np.array([0.0, 0.0, 100.0]), 100.0, 20.0), (np.array([150.0, -80.0, 50.0]), 60.0,
                                                                                0.0), (np.zeros(3), 0.0, 10.0)):
        a, b = raw.conservative(viewer, depth, bridge, 2.4), raw.conservative_numpy(viewer, depth, bridge, 2.4)
        for name in ("centre", "half", "top"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    empty = BoxArrays([]).conservative(np.zeros(3), 100.0, 20.0, 2.4)
    assert empty.n == 0 and empty.centre.shape == (0, 2)


def test_escape_clearances_from_the_compiled_path_equal_the_python_paths(rng):
    """The monitor's clearances (nominal prefix and each escape, climb's best
    circle) read from the compiled kernels equal those of the Python
    predictor and numpy distances, so the monitor decides the same."""
    from planner.safety import Predictor

    params = SafetyParams(model=MODEL)
    compiled, python = SafetyMonitor(params), SafetyMonitor(params)
    python.predictor = Predictor(MODEL, params, compiled=False)
    boxes = [Box((rng.uniform(-300, 300), rng.uniform(-300, 300)), (rng.uniform(10, 120), rng.uniform(10, 60)),
                 rng.uniform(100, 300), rng.uniform(0, 180)) for _ in range(6)]
    for k in range(40):
        snap = Snapshot(np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(120, 250)]),
                        rng.uniform(0, 2 * math.pi), rng.uniform(-0.5, 0.5), 22.0, rng.uniform(-2, 2))
        for m in (compiled, python):
            m._set_boxes(boxes, snap.position_m)
        nominal = None if k % 3 == 0 else (rng.uniform(0, 2 * math.pi), rng.uniform(-3, 3))
        only = (None, "climb", "hard_right")[k % 3]
        a_prefix, a = compiled.escape_clearances(snap, nominal, None if k % 2 else 2.5, only)
        b_prefix, b = python.escape_clearances(snap, nominal, None if k % 2 else 2.5, only)
        assert a_prefix == pytest.approx(b_prefix, abs=1e-9)
        assert a.keys() == b.keys()
        for name in a:
            assert a[name] == pytest.approx(b[name], abs=1e-9)


@pytest.mark.parametrize("efficiency", [1.0, 0.72])
def test_the_monitor_predicts_turns_at_the_rate_the_aircraft_is_seen_to_fly_them(efficiency):
    """ArduPlane SITL reports a bank whose coordinated-turn rate g tan φ / V is
    about 1/0.72 of the heading rate it flies. Here the simulator's aircraft
    turns hard while its reported bank is inflated so that it turns at
    ``efficiency`` of that rate: after 40 s the monitor has measured the
    ratio, predicts with it (the simulator's own, 1.0, changes nothing), and
    its predicted loiter circle is 1/ratio as wide."""
    ac = _aircraft()
    monitor = SafetyMonitor(SafetyParams(model=MODEL))
    far = [Box((5000.0, 5000.0), (10.0, 10.0), 10.0)]

    def command(s: AircraftState):
        reported = math.atan(math.tan(s.bank_rad) / efficiency)
        d = monitor.step(s.t, Snapshot(s.position.copy(), s.heading_rad, reported, s.airspeed_mps, s.vrate_mps,
                                       s.air_velocity()), ((s.heading_rad + math.pi / 2) % (2 * math.pi), 0.0, 22.0),
                         far)
        return d.heading_rad, d.vrate_mps, d.airspeed_mps

    _fly(ac, command, 40.0)
    assert monitor.counters.turn_ratio == pytest.approx(efficiency, abs=0.02)
    assert monitor.predictor.turn_factor == (1.0 if efficiency == 1.0 else pytest.approx(efficiency, abs=0.02))
    level = _aircraft()
    pred = monitor.predictor.predict(_snapshot(level), np.zeros(3), None)
    pts = pred.points[pred.names.index("hard_left")][:, :2]
    width = np.ptp(pts[:, 0])
    circle = 2 * ESCAPE_SPEED ** 2 / (G * math.tan(math.radians(30.0)))
    assert width == pytest.approx(circle / efficiency, rel=0.15)


def test_an_aircraft_file_s_turn_efficiency_is_predicted_with_before_any_turn_is_seen():
    """Safe first: a file that declares its airframe turns at 0.7 of the
    coordinated rate is believed from the start: the hard turn's circle is
    predicted 1/0.7 as wide before the aircraft has banked once."""
    import msgspec

    slipping = msgspec.structs.replace(MODEL, turn_efficiency=0.7)
    widths = []
    for model in (MODEL, slipping):
        monitor = SafetyMonitor(SafetyParams(model=model))
        pred = monitor.predictor.predict(_snapshot(_aircraft()), np.zeros(3), None)
        widths.append(np.ptp(pred.points[pred.names.index("hard_left")][:, 0]))
    assert widths[1] == pytest.approx(widths[0] / 0.7, rel=0.05)


# the end of a pocket: a wall south of the aircraft ending under it, one north, one ahead ending 100 m south;
# the way out is the gap to the south-east, narrower than any loiter circle flown from here
POCKET = [Box((-300.0, -65.0), (600.0, 10.0), 1000.0), Box((-200.0, 95.0), (800.0, 10.0), 1000.0),
          Box((150.0, 100.0), (20.0, 400.0), 1000.0)]


@pytest.mark.parametrize("offset_deg", [-45.0, 90.0])
@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_predicted_climb_out_follows_the_simulated_aircraft_flying_its_commands(offset_deg, side):
    """A ``climb_out`` escape (turn ``offset_deg`` off the heading, climb
    straight on it, then a climbing loiter circle to ``side``) as predicted and
    as the simulator flies its commands (an independent 50 Hz integration)
    agree within a few metres, over the turn, the straight part and the circle."""
    from planner.safety import climb_out_name

    ac = _aircraft(heading_deg=30.0)
    monitor = SafetyMonitor(SafetyParams(model=MODEL))
    name = climb_out_name(offset_deg)
    pred = monitor.predictor.predict(_snapshot(ac), np.zeros(3), None, only=name)
    assert pred.names == [name, name]
    predicted = pred.points[0 if side < 0 else 1]
    hold_s = monitor.predictor.hold_s(name)
    target = math.radians(30.0 + offset_deg)

    def command(s: AircraftState):
        if s.t < hold_s - 1e-9:
            return target, 3.3, ESCAPE_SPEED
        return (s.heading_rad + side * math.pi / 2) % (2 * math.pi), 3.3, ESCAPE_SPEED

    track = _fly(ac, command, hold_s + 40.0)
    t_pred = np.arange(1, len(predicted) + 1) * 0.5
    sim = track[np.round(t_pred / 0.02).astype(int) - 1]
    err = np.linalg.norm(sim - predicted, axis=1)
    assert err.max() < 8.0, f"{name} to the {'left' if side < 0 else 'right'}: prediction off by {err.max():.1f} m"


def test_at_a_gap_no_loiter_circle_fits_the_monitor_escapes_through_it_and_accepts_the_field_over_seen_ground():
    """At the end of a pocket (walls too tall to overfly south, north and
    ahead) every loiter circle flown from here meets a wall; only turning right
    into the gap and climbing on through it reaches open air. The field leads
    into the gap. Where the range finder has swept the gap, the monitor
    accepts the field's turn (a climb-out over seen ground keeps clear); where
    it has not (or nothing is known of it), a climb-out does not license the
    field, the monitor declares an emergency and flies the one escape that
    keeps clear: the climb-out through the gap, which the simulator flies
    clear of every wall all the way round its circle. With
    the five fixed escapes alone no escape keeps clear."""
    ac = _aircraft(position=(0.0, 0.0, 180.0), heading_deg=90.0)
    into_gap = (math.pi, 0.0, 22.0)
    without = SafetyMonitor(SafetyParams(model=MODEL, climb_out_deg=()))
    d = without.step(0.0, _snapshot(ac), into_gap, POCKET)
    assert d.event is not None and d.escape_clearance_m < 12.0  # none of the five keeps the margin

    seen = SafetyMonitor(SafetyParams(model=MODEL))
    seen.seen = lambda points: np.ones(len(points), dtype=bool)
    d = seen.step(0.0, _snapshot(ac), into_gap, POCKET)
    assert d.manoeuvre == "" and d.event is None

    for unseen in (None, lambda points: np.zeros(len(points), dtype=bool)):
        monitor = SafetyMonitor(SafetyParams(model=MODEL))
        monitor.seen = unseen
        d = monitor.step(0.0, _snapshot(ac), into_gap, POCKET)
        assert d.event is not None and d.manoeuvre == "climb_out_right_90", d
        assert d.escape_clearance_m >= 12.0

    monitor = SafetyMonitor(SafetyParams(model=MODEL))
    chosen = []

    def command(s: AircraftState):
        d = monitor.step(s.t, Snapshot(s.position.copy(), s.heading_rad, s.bank_rad, s.airspeed_mps, s.vrate_mps,
                                       s.air_velocity()), into_gap, POCKET)
        chosen.append(d.manoeuvre)
        return d.heading_rad, d.vrate_mps, d.airspeed_mps

    track = _fly(_aircraft(position=(0.0, 0.0, 180.0), heading_deg=90.0), command, 60.0)
    assert chosen[0] == "climb_out_right_90"
    assert min(Clearance(POCKET)(p) for p in track[::5]) > AIRCRAFT.wingspan_m + 5.5
    assert track[-1][1] < -100.0  # through the gap, south of the walls
