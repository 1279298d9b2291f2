"""The simulated aircraft, autopilot emulator, turbulence and range finder
against the physics and specifications they model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panelnav.scenario import load_aircraft
from planner import Box
from sim_vehicle.aircraft import Aircraft, AircraftState, G
from sim_vehicle.autopilot import AutopilotEmulator, AutopilotMode, Command
from sim_vehicle.range_finder import RangeFinder, SensorParams, beam_directions, ray_box_distances
from sim_vehicle.turbulence import DrydenTurbulence, dryden_parameters
from tests.conftest import ROOT

PARAMS = load_aircraft(ROOT / "configs" / "aircraft" / "antex-x02.yaml")


def make(heading_deg: float = 0.0, altitude: float = 180.0) -> Aircraft:
    return Aircraft(PARAMS, AircraftState(0.0, np.array([0.0, 0.0, altitude]), math.radians(heading_deg), 22.0))


def test_steady_turn_rate_is_g_tan_bank_over_v_at_the_bank_limit():
    ac = make()
    for _ in range(500):  # 10 s with a heading command half a turn away keeps the bank saturated
        ac.step(0.02, math.radians(179.0), 0.0, 22.0, np.zeros(3))
    assert math.degrees(ac.state.bank_rad) == pytest.approx(PARAMS.max_bank_deg, abs=0.5)
    h0 = ac.state.heading_rad
    ac.step(0.02, ac.state.heading_rad + 2.5, 0.0, 22.0, np.zeros(3))
    rate = ((ac.state.heading_rad - h0) % (2 * math.pi)) / 0.02
    assert rate == pytest.approx(G * math.tan(ac.state.bank_rad) / ac.state.airspeed_mps, rel=0.02)
    assert PARAMS.min_turn_radius_m() == pytest.approx(22.0**2 / (G * math.tan(math.radians(30))))


@pytest.mark.parametrize("compiled", [False, True])
def test_an_airframe_that_slips_turns_at_its_efficiency_of_the_coordinated_rate(compiled):
    """turn_efficiency η (ArduPlane SITL's plane flies 0.70): at the bank limit the
    heading rate is η g tan φ / V, and the circle flown (its width, read off the
    track, not from the formula's own terms) is 1/η as wide as the coordinated one."""
    import msgspec

    eta = 0.7
    ac = Aircraft(msgspec.structs.replace(PARAMS, turn_efficiency=eta),
                  AircraftState(0.0, np.array([0.0, 0.0, 180.0]), 0.0, 22.0))
    gust = np.zeros(3)

    def step():
        target = ac.state.heading_rad + 2.5  # always well to the right: the bank stays at its limit
        if compiled:
            ac.step_compiled(0.02, target, 0.0, 22.0, np.zeros(3), gust, ac.state.heading_rad)
        else:
            ac.step(0.02, target, 0.0, 22.0, np.zeros(3))

    for _ in range(500):
        step()
    h0 = ac.state.heading_rad
    step()
    rate = ((ac.state.heading_rad - h0) % (2 * math.pi)) / 0.02
    assert rate == pytest.approx(eta * G * math.tan(ac.state.bank_rad) / ac.state.airspeed_mps, rel=0.02)
    east = []
    for _ in range(int(2 * math.pi / rate / 0.02) + 50):  # a whole circle and a little more
        step()
        east.append(ac.state.position[0])
    width = max(east) - min(east)
    assert width == pytest.approx(2 * PARAMS.min_turn_radius_m() / eta, rel=0.02)


def test_vertical_rate_follows_with_lag_and_saturates():
    ac = make()
    ac.step(1.5, 0.0, 10.0, 22.0, np.zeros(3))  # one time constant
    assert ac.state.vrate_mps == pytest.approx(3.3 * (1 - math.exp(-1)), rel=1e-6)
    for _ in range(1000):
        ac.step(0.02, 0.0, 10.0, 22.0, np.zeros(3))
    assert ac.state.vrate_mps == pytest.approx(3.3, abs=1e-4)
    assert ac.state.vrate_mps <= 3.3


def test_airspeed_held_within_one_mps_in_still_air_while_manoeuvring():
    ac = make()
    speeds = []
    for k in range(3000):
        heading = math.radians(90.0 if (k // 500) % 2 else 270.0)
        ac.step(0.02, heading, 3.3 if k < 1500 else -3.3, 22.0, np.zeros(3))
        speeds.append(ac.state.airspeed_mps)
    assert max(abs(s - 22.0) for s in speeds) <= 1.0


def test_ground_track_drifts_with_the_wind():
    ac = make(heading_deg=0.0)
    for _ in range(500):
        ac.step(0.02, 0.0, 0.0, 22.0, np.array([5.0, 0.0, 0.0]))
    assert ac.state.position[0] == pytest.approx(5.0 * 10.0, rel=1e-6)
    assert ac.state.position[1] == pytest.approx(22.0 * 10.0, rel=1e-6)


def test_autopilot_refuses_bad_commands_and_never_holds_below_stall_margin():
    ap = AutopilotEmulator(PARAMS, Command(0.0, 0.0, 22.0))
    for bad in (Command(float("nan"), 0, 22), Command(0, 5.0, 22), Command(7.0, 0, 22), Command(0, 0, 14.0),
                Command(0, 0, float("inf"))):
        result = ap.submit(bad, 0.0)
        assert not result.accepted and result.reason
    assert ap.rejected == 5 and ap.command == Command(0.0, 0.0, 22.0)
    assert ap.submit(Command(1.0, 1.0, 20.0), 0.0).accepted
    ac = make()
    for _ in range(2000):
        ac.step(0.02, 0.0, 0.0, 5.0, np.zeros(3))  # the inner loop clamps an absurd target too
    assert ac.state.airspeed_mps >= PARAMS.min_airspeed_mps - 1e-6


def test_lost_link_loiters_around_where_it_was():
    ac = make()
    ap = AutopilotEmulator(PARAMS, Command(0.0, 0.0, 22.0), lost_link_s=3.0)
    ap.submit(Command(0.0, 0.0, 22.0), 0.0)
    positions = []
    for _ in range(int(120 / 0.02)):
        cmd = ap.targets(ac.state)
        ac.step(0.02, cmd.heading_rad, cmd.vrate_mps, cmd.airspeed_mps, np.zeros(3))
        positions.append(ac.state.position.copy())
    assert ap.mode is AutopilotMode.LOITER
    late = np.array(positions[-3000:])
    centre = late[:, :2].mean(axis=0)
    assert np.linalg.norm(centre - np.array([0.0, 66.0])) < 120  # near where the link went quiet
    assert np.ptp(late[:, 2]) < 5.0


def test_dryden_variance_and_correlation_match_the_specification():
    lengths, sigmas = dryden_parameters(180.0, 7.7)
    V, dt, n = 22.0, 0.5, 3000
    samples = []
    for seed in range(24):
        turb = DrydenTurbulence(7.7, seed)
        samples.append(np.array([turb.step(dt, 180.0, V) for _ in range(n)]))
    x = np.stack(samples)  # (seeds, n, 3)
    variance = x.var(axis=(0, 1))
    np.testing.assert_allclose(np.sqrt(variance), sigmas, rtol=0.08)
    for axis in range(3):
        T = lengths[axis] / V
        lag = round(T / dt)
        corr = np.mean(x[:, :-lag, axis] * x[:, lag:, axis]) / variance[axis]
        tau = lag * dt
        expected = math.exp(-tau / T) if axis == 0 else (1 - tau / (2 * T)) * math.exp(-tau / T)
        assert corr == pytest.approx(expected, abs=0.05)
    a = DrydenTurbulence(7.7, 3)
    b = DrydenTurbulence(7.7, 3)
    assert all(np.array_equal(a.step(0.02, 180, 22), b.step(0.02, 180, 22)) for _ in range(10))


def _march(origin, direction, boxes, max_range, step=0.05):
    """Brute force: walk along the ray until inside a box."""
    for t in np.arange(0.0, max_range, step):
        p = origin + t * direction
        if any(b.contains(p[None])[0] for b in boxes):
            return t
    return math.inf


def test_ray_box_matches_brute_force_marching(rng):
    boxes = [Box((30, 120), (40, 20), 60, 25), Box((-50, 90), (30, 30), 200, -10), Box((0, 200), (80, 10), 30, 0)]
    origin = np.array([0.0, 0.0, 40.0])
    dirs = beam_directions(0.0, rng.uniform(-0.6, 0.6, 150), rng.uniform(-0.6, 0.6, 150))
    exact = ray_box_distances(origin, dirs, boxes).min(axis=1)
    for d, t in zip(dirs, exact, strict=True):
        brute = _march(origin, d, boxes, 300.0)
        if math.isinf(brute):
            assert math.isinf(t) or t > 299.9
        else:
            assert t == pytest.approx(brute, abs=0.06)


def test_hits_lie_on_a_box_surface_and_nothing_is_seen_through_a_box():
    near = Box((0, -100), (60, 20), 300)
    far = Box((0, -200), (200, 40), 500)  # hidden behind `near` for central beams
    rf = RangeFinder(SensorParams(), [near, far])
    scan = rf.scan(0.0, np.array([0.0, 0.0, 150.0]), math.pi)
    assert scan.count > 0
    dist = np.array([min(near.distance(p[None])[0], far.distance(p[None])[0]) for p in scan.points])
    assert dist.max() < 1e-6
    # beams that meet the near box's face (|az| < 8°, below its top) report it, never the far box behind it
    central = (np.abs(scan.azimuth_rad) < math.radians(8)) & (np.abs(scan.elevation_rad) < 0.5)
    assert central.sum() > 20
    assert near.distance(scan.points[central]).max() < 1e-6


def test_beams_outside_the_fan_never_hit():
    behind = Box((0, 100), (100, 100), 300)  # north of the UAV, which flies south
    side = Box((-250, 0), (40, 40), 300)  # 90° to the right of a southbound UAV's track
    rf = RangeFinder(SensorParams(), [behind, side])
    scan = rf.scan(0.0, np.array([0.0, 0.0, 150.0]), math.pi)
    assert scan.count == 0
    assert np.all(np.abs(rf._az) <= math.radians(30) + 1e-12)
    assert np.all(np.abs(rf._el) <= math.radians(45) + 1e-12)


def test_a_turn_towards_a_reference_behind_keeps_its_direction():
    """A reference flickering around 180° off must not make the aircraft dither
    between left and right (and so fly straight on)."""
    ac = make(heading_deg=0.0)
    flicker = [math.radians(179.0), math.radians(181.0)]
    for k in range(1500):
        ac.step(0.02, flicker[k % 2], 0.0, 22.0, np.zeros(3))
    error = abs(math.degrees((ac.state.heading_rad - math.pi + math.pi) % (2 * math.pi) - math.pi))
    assert error < 10.0  # it completed the turn


def test_compiled_scan_matches_the_numpy_slab_reference(rng):
    boxes = [Box(tuple(rng.uniform(-200, 200, 2)), tuple(rng.uniform(10, 120, 2)), rng.uniform(20, 400),
                 rng.uniform(0, 180)) for _ in range(8)]
    rf = RangeFinder(SensorParams(), boxes)
    for _ in range(10):
        origin = np.array([*rng.uniform(-300, 300, 2), rng.uniform(20, 300)])
        heading = rng.uniform(0, 2 * math.pi)
        if any(b.contains(origin[None])[0] for b in boxes):
            continue
        scan = rf.scan(0.0, origin, heading)
        dirs = beam_directions(heading, rf._az, rf._el)
        ref = ray_box_distances(origin, dirs, boxes).min(axis=1)
        hit = ref <= 300.0
        assert scan.count == int(hit.sum())
        np.testing.assert_allclose(scan.range_m, ref[hit], rtol=1e-12, atol=1e-9)


def test_range_noise_and_dropout_are_seeded_and_have_their_statistics():
    wall = Box((0, -150), (400, 40), 400)
    clean = RangeFinder(SensorParams(), [wall]).scan(0.0, np.array([0.0, 0.0, 100.0]), math.pi)
    noisy_params = SensorParams(range_noise_m=2.0, dropout=0.3)
    a = RangeFinder(noisy_params, [wall], seed=4).scan(0.0, np.array([0.0, 0.0, 100.0]), math.pi)
    b = RangeFinder(noisy_params, [wall], seed=4).scan(0.0, np.array([0.0, 0.0, 100.0]), math.pi)
    np.testing.assert_array_equal(a.range_m, b.range_m)
    assert a.count / clean.count == pytest.approx(0.7, abs=0.05)
    lookup = {(round(x, 9), round(y, 9)): r for x, y, r in zip(clean.azimuth_rad, clean.elevation_rad,
                                                               clean.range_m, strict=True)}
    residual = np.array([r - lookup[(round(x, 9), round(y, 9))]
                         for x, y, r in zip(a.azimuth_rad, a.elevation_rad, a.range_m, strict=True)])
    assert residual.std() == pytest.approx(2.0, rel=0.15)


def test_compiled_vehicle_step_flies_the_python_steps_trajectory(rng):
    """The simulator's compiled step (`Aircraft.step_compiled`, the 50 Hz loop's)
    and the Python `Aircraft.step` fed the same wind plus rotated gust give the
    same trajectory to round-off: turns past 120° (the committed direction),
    climbs, gusts, airspeed changes."""
    wind = np.array([3.0, -2.0, 0.0])
    a, b = make(30.0), make(30.0)
    for k in range(3000):
        if k % 250 == 0:
            heading, vrate, speed = rng.uniform(0, 2 * math.pi), rng.uniform(-5, 5), rng.uniform(15, 35)
        gust = rng.normal(0.0, 2.0, 3)
        s, c = math.sin(b.state.heading_rad), math.cos(b.state.heading_rad)
        gust_enu = np.array([gust[0] * s + gust[1] * c, gust[0] * c - gust[1] * s, gust[2]])
        before = b.state.position.copy()
        flown = a.step_compiled(0.02, heading, vrate, speed, wind, gust, a.state.heading_rad)
        b.step(0.02, heading, vrate, speed, wind + gust_enu, gust_along_mps=float(gust[0]))
        assert flown == pytest.approx(float(np.linalg.norm(b.state.position - before)), abs=1e-9)
    for name in ("heading_rad", "airspeed_mps", "vrate_mps", "bank_rad", "t"):
        assert getattr(a.state, name) == pytest.approx(getattr(b.state, name), abs=1e-9)
    np.testing.assert_allclose(a.state.position, b.state.position, rtol=0, atol=1e-8)


def test_compiled_true_clearance_equals_the_numpy_formula(rng):
    from sim_vehicle.simulation import Clearance

    boxes = [Box((rng.uniform(-200, 200), rng.uniform(-200, 200)), (rng.uniform(10, 80), rng.uniform(10, 80)),
                 rng.uniform(20, 300), rng.uniform(-90, 90)) for _ in range(9)]
    clearance = Clearance(boxes)
    for p in np.column_stack((rng.uniform(-300, 300, 300), rng.uniform(-300, 300, 300), rng.uniform(-5, 400, 300))):
        assert clearance(p) == pytest.approx(clearance.numpy(p), abs=1e-9)


def _reference_gusts(w20: float, seed: int, steps: list[tuple[float, float, float]]) -> list[np.ndarray]:
    """`DrydenTurbulence.step` as it was written in numpy: one draw and three
    products per filter and step."""
    from sim_vehicle.turbulence import _discrete

    rng, states, out = np.random.default_rng(seed), None, []
    for dt, altitude, airspeed in steps:
        h = max(10.0, round(altitude / 10.0) * 10.0)
        v = max(1.0, round(airspeed * 2.0) / 2.0)
        lengths, sigmas = dryden_parameters(h, w20)
        gust, new = np.empty(3), []
        for i, kind in enumerate(("u", "v", "w")):
            Ad, chol_q, C, chol_p = _discrete(kind, float(lengths[i] / v), float(dt))
            x = chol_p @ rng.standard_normal(Ad.shape[0]) if states is None else states[i]
            x = Ad @ x + chol_q @ rng.standard_normal(Ad.shape[0])
            new.append(x)
            gust[i] = sigmas[i] * float((C @ x)[0])
        states = new
        out.append(gust)
    return out


def test_compiled_gusts_equal_the_numpy_filters_bit_for_bit(rng):
    """The compiled filter step (one draw for the three filters, the products
    rounded as numpy's) gives the same gusts as the numpy form, bit for bit,
    through changes of altitude and airspeed bin: the flights stay the same."""
    steps = [(0.1, float(a), float(v)) for a, v in zip(np.cumsum(rng.normal(0, 3, 3000)) + 200,
                                                        np.clip(22 + np.cumsum(rng.normal(0, 0.2, 3000)), 14, 35),
                                                        strict=True)]
    turb = DrydenTurbulence(7.7, 11)
    got = [turb.step(dt, a, v) for dt, a, v in steps]
    np.testing.assert_array_equal(np.array(got), np.array(_reference_gusts(7.7, 11, steps)))


def test_gusts_scale_with_w20_and_a_flight_of_another_intensity_changes_none(rng):
    """The shaping filters depend on altitude and airspeed only (MIL-F-8785C:
    the scale lengths are functions of height), the intensities on W20: the
    same seed with W20 doubled gives every gust exactly doubled, and the
    filters shared across intensities (an evaluation worker's flights each
    have their own) give the same gusts as filters built afresh."""
    from sim_vehicle import turbulence

    steps = [(0.02, float(a), float(v)) for a, v in zip(np.cumsum(rng.normal(0, 3, 1500)) + 150,
                                                         np.clip(22 + np.cumsum(rng.normal(0, 0.2, 1500)), 14, 35),
                                                         strict=True)]

    def gusts(w20: float) -> np.ndarray:
        turb = DrydenTurbulence(w20, 5)
        return np.array([turb.step(dt, a, v) for dt, a, v in steps])

    turbulence._filter_coefficients.cache_clear()
    turbulence._filters.cache_clear()
    fresh = gusts(4.0)
    other = gusts(2.0)  # fills the shared filters from another intensity
    turbulence._filters.cache_clear()
    np.testing.assert_array_equal(gusts(4.0), fresh)
    np.testing.assert_array_equal(fresh, 2.0 * other)
    assert np.abs(fresh).max() > 0.1  # the gusts are there


def test_the_scans_bearing_cull_skips_only_beams_that_cannot_hit(rng):
    """`nearest_hits` skips a beam's slab test for a box whose footprint circle
    its bearing misses: every distance equals the uncull'd test's bit for
    bit, with origins far off, beside, and inside a box's circle, and beams
    grazing boxes at their corners."""
    from sim_vehicle._raycast_numba import nearest_hits

    p = SensorParams(resolution_deg=1.0)
    az, el = p.beam_angles()
    hits = 0
    for _ in range(300):
        boxes = [Box(tuple(rng.uniform(-150, 150, 2)), tuple(rng.uniform(5, 120, 2)), rng.uniform(20, 400),
                     rng.uniform(0, 180)) for _ in range(int(rng.integers(1, 6)))]
        origin = np.array([*rng.uniform(-250, 250, 2), rng.uniform(5, 350)])
        if rng.uniform() < 0.3:  # point the fan's edge beams at a corner
            corner = boxes[0].vertices()[int(rng.integers(4)), :2]
            heading = math.atan2(corner[0] - origin[0], corner[1] - origin[1]) - az[int(rng.integers(len(az)))]
        else:
            heading = rng.uniform(0, 2 * math.pi)
        args = (origin, float(heading), az, np.cos(el), np.sin(el), np.array([b.center for b in boxes]),
                np.cos(np.radians([b.yaw_deg for b in boxes])), np.sin(np.radians([b.yaw_deg for b in boxes])),
                np.array([[b.size[0] / 2, b.size[1] / 2] for b in boxes]), np.array([b.height for b in boxes]))
        dirs, nearest = nearest_hits(*args, True)
        ref_dirs, ref = nearest_hits(*args, False)
        np.testing.assert_array_equal(dirs, ref_dirs)
        np.testing.assert_array_equal(nearest, ref)
        hits += int(np.isfinite(ref).sum())
    assert hits > 1000
