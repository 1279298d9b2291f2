"""The local map: clusters and rectangles, scrolling, and the conservative
height rule for obstacles whose top the sensor has not seen."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from planner import Box
from planner.local_map import LocalMap, MapParams, rectangle_box
from sim_vehicle.range_finder import RangeFinder, SensorParams


def brute_force_min_rectangle_area(points: np.ndarray) -> float:
    """Smallest bounding-rectangle area over orientations every 0.05°."""
    best = math.inf
    for angle in np.radians(np.arange(0.0, 90.0, 0.05)):
        c, s = math.cos(angle), math.sin(angle)
        x = c * points[:, 0] + s * points[:, 1]
        y = -s * points[:, 0] + c * points[:, 1]
        best = min(best, float(np.ptp(x) * np.ptp(y)))
    return best


def test_cluster_rectangle_is_the_minimum_area_one(rng):
    for _ in range(20):
        a = rng.uniform(0, math.pi)
        turn = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
        pts = (rng.normal(size=(40, 2)) * rng.uniform(10, 200, size=2)) @ turn
        box = rectangle_box(pts, 50.0)
        area = box.size[0] * box.size[1]
        assert area == pytest.approx(brute_force_min_rectangle_area(pts), rel=2e-3)
        local = box.to_local(np.column_stack((pts, np.full(len(pts), 1.0))))
        assert np.all(np.abs(local[:, 0]) <= box.size[0] / 2 + 1e-6)
        assert np.all(np.abs(local[:, 1]) <= box.size[1] / 2 + 1e-6)


def fill(m: LocalMap, cells: list[tuple[int, int]], height: float) -> None:
    for i, j in cells:
        m.hit_max[i, j] = height
        m.seen_top[i, j] = height
    m._boxes = None


def test_eight_connected_clusters_become_separate_boxes_with_their_heights():
    m = LocalMap(MapParams(min_fill=0.0))
    m.recentre(np.array([0.0, 0.0, 100.0]))
    fill(m, [(2, 2), (3, 3), (4, 4)], 80.0)  # diagonal: one 8-connected cluster
    fill(m, [(10, 10), (10, 11), (11, 10), (11, 11)], 120.0)
    fill(m, [(20, 5)], 40.0)
    boxes = sorted(m.boxes(), key=lambda b: b.height)
    _labels, count = ndimage.label(m.heights() > 0, structure=np.ones((3, 3)))
    assert count == 3 and len(boxes) == 3
    assert [b.height for b in boxes] == [40.0, 80.0, 120.0]
    assert boxes[0].size == pytest.approx((20.0, 20.0))
    assert boxes[2].size == pytest.approx((40.0, 40.0))


def test_u_shaped_cluster_is_split_so_its_rectangle_does_not_swallow_the_inside():
    m = LocalMap()
    m.recentre(np.array([0.0, 0.0, 100.0]))
    u_shape = [(5, j) for j in range(5, 20)] + [(15, j) for j in range(5, 20)] + [(i, 5) for i in range(5, 16)]
    fill(m, u_shape, 300.0)
    inside = np.array([[(m.anchor[0] + 10) * 20 + 10, (m.anchor[1] + 12) * 20 + 10, 150.0]])
    boxes = m.boxes()
    assert len(boxes) >= 3
    assert not any(b.contains(inside)[0] for b in boxes)
    whole = LocalMap(MapParams(min_fill=0.0))
    whole.recentre(np.array([0.0, 0.0, 100.0]))
    fill(whole, u_shape, 300.0)
    assert any(b.contains(inside)[0] for b in whole.boxes())  # the paper's single rectangle would


def test_scrolling_keeps_obstacles_that_stay_inside_and_forgets_the_rest():
    obstacle = Box((0.0, -150.0), (40.0, 40.0), 100.0)
    rf = RangeFinder(SensorParams(), [obstacle])
    m = LocalMap()
    pos = np.array([0.0, 0.0, 80.0])
    m.recentre(pos)
    m.update(rf.scan(0.0, pos, math.pi))
    before = m.boxes()
    assert len(before) == 1
    pos2 = pos + np.array([0.0, 100.0, 0.0])  # fly away 100 m: still inside the 600 m window
    m.recentre(pos2)
    after = m.boxes()
    assert len(after) == 1 and after[0].center == pytest.approx(before[0].center)
    m.recentre(pos + np.array([0.0, 600.0, 0.0]))  # now it is out of the window
    assert m.boxes() == []


def approach(boxes: list[Box], rule: str, distance: float) -> LocalMap:
    rf = RangeFinder(SensorParams(), boxes)
    m = LocalMap(MapParams(unseen_top=rule))
    for north in np.arange(0.0, -distance, -2.2 * 5):
        pos = np.array([0.0, north, 180.0])
        m.recentre(pos)
        m.update(rf.scan(0.0, pos, math.pi))
    return m


def test_tall_obstacle_whose_top_is_not_seen_is_taken_as_reaching_the_top_of_the_view():
    tall = Box((0.0, -400.0), (200.0, 40.0), 2000.0)  # far above anything the fan can see
    m = approach([tall], "sensor_top", 100.0)  # stays > 212 m off: range-limited, top row never reaches
    (box,) = m.boxes()
    highest_hit = m.hit_max.max()
    assert box.height > highest_hit + 1.0  # not the highest hit: the fan top at that range
    assert box.height >= 180.0 + 280.0 * math.tan(math.radians(45.0)) - 1e-6
    # the paper's rule would believe the highest hit
    paper_map = approach([tall], "hit", 100.0)
    assert paper_map.boxes()[0].height == pytest.approx(paper_map.hit_max.max())


def test_seen_top_gives_a_height_just_above_the_real_one():
    low = Box((0.0, -250.0), (200.0, 40.0), 120.0)  # below the aircraft: its top is in view
    (box,) = approach([low], "sensor_top", 100.0).boxes()
    assert 120.0 <= box.height <= 120.0 + 300.0 * math.tan(math.radians(2.0)) + 1e-6


def test_the_beam_above_each_hit_is_found_as_a_beam_by_beam_lookup_finds_it(rng):
    """`_upper_beam_range` against the plain route: a dict from (azimuth, elevation)
    beam to range, the last hit of a beam winning, on random fans with repeated beams."""
    import math as m
    from types import SimpleNamespace

    from planner.local_map import _upper_beam_range

    for _ in range(20):
        res = rng.uniform(0.01, 0.1)
        az_min, el_min = -rng.uniform(0.2, 0.6), -rng.uniform(0.2, 0.8)
        n = int(rng.integers(1, 200))
        i, j = rng.integers(0, 12, n), rng.integers(0, 12, n)
        ranges = rng.uniform(1.0, 300.0, n)
        scan = SimpleNamespace(azimuth_rad=az_min + i * res, elevation_rad=el_min + j * res, range_m=ranges,
                               azimuth_min_rad=az_min, elevation_min_rad=el_min, resolution_rad=res)
        beams = {}
        for a, e, r in zip(i, j, ranges, strict=True):
            beams[(a, e)] = r
        expected = [beams.get((a, e + 1), m.inf) for a, e in zip(i, j, strict=True)]
        np.testing.assert_array_equal(_upper_beam_range(scan), expected)
