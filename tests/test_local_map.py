"""The local map: clusters and rectangles, scrolling, and the conservative
height rule for obstacles whose top the sensor has not seen."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from scipy import ndimage

from planner import Box
from planner.local_map import LocalMap, MapParams, _ring_box, rectangle_box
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
    m = LocalMap(MapParams(cell_m=20.0, min_fill=0.0))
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
    m = LocalMap(MapParams(cell_m=20.0))
    m.recentre(np.array([0.0, 0.0, 100.0]))
    u_shape = [(5, j) for j in range(5, 20)] + [(15, j) for j in range(5, 20)] + [(i, 5) for i in range(5, 16)]
    fill(m, u_shape, 300.0)
    inside = np.array([[(m.anchor[0] + 10) * 20 + 10, (m.anchor[1] + 12) * 20 + 10, 150.0]])
    boxes = m.boxes()
    assert len(boxes) >= 3
    assert not any(b.contains(inside)[0] for b in boxes)
    whole = LocalMap(MapParams(cell_m=20.0, min_fill=0.0))
    whole.recentre(np.array([0.0, 0.0, 100.0]))
    fill(whole, u_shape, 300.0)
    assert any(b.contains(inside)[0] for b in whole.boxes())  # the paper's single rectangle would


def test_scrolling_keeps_obstacles_that_stay_inside_and_forgets_the_rest():
    obstacle = Box((0.0, -150.0), (40.0, 40.0), 100.0)
    rf = RangeFinder(SensorParams(), [obstacle])
    m = LocalMap(MapParams(cell_m=20.0))
    pos = np.array([0.0, 0.0, 80.0])
    m.recentre(pos)
    m.update(rf.scan(0.0, pos, math.pi))
    before = m.boxes()
    assert len(before) == 1
    pos2 = pos + np.array([0.0, 100.0, 0.0])  # fly away 100 m: still inside the window
    m.recentre(pos2)
    after = m.boxes()
    assert len(after) == 1 and after[0].center == pytest.approx(before[0].center)
    m.recentre(pos + np.array([0.0, m.params.size_m, 0.0]))  # now it is out of the window
    assert m.boxes() == []


def approach(boxes: list[Box], rule: str, distance: float) -> LocalMap:
    rf = RangeFinder(SensorParams(), boxes)
    m = LocalMap(MapParams(cell_m=20.0, unseen_top=rule))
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


def test_the_map_names_the_boxes_whose_top_it_has_not_seen():
    """A wall taller than the fan can see is a box of unknown height (its height is
    the top of the view); a low box looked over is not."""
    tall = Box((0.0, -400.0), (200.0, 40.0), 2000.0)
    low = Box((0.0, -250.0), (200.0, 40.0), 120.0)
    m = approach([tall], "sensor_top", 100.0)
    assert m.unseen_tops() == frozenset(m.boxes()) and len(m.boxes()) == 1
    m = approach([low], "sensor_top", 100.0)
    assert len(m.boxes()) == 1 and m.unseen_tops() == frozenset()


def test_with_unseen_tops_round_the_field_goes_round_a_wall_of_unknown_height_and_the_monitor_sees_it_as_mapped():
    """``mission.unseen_tops_round``: the field is solved with the box whose top the
    map has not seen made `CLIMB_TALL_M` taller (the flow goes round, not up a
    top that rises with the aircraft); the safety monitor's boxes stay the map's."""
    import msgspec

    from planner.field import FieldParams
    from planner.mission import CLIMB_TALL_M, AvoidancePlanner, MissionParams

    tall = Box((0.0, -450.0), (400.0, 40.0), 2000.0)
    low = Box((0.0, -250.0), (200.0, 40.0), 120.0)
    rf = RangeFinder(SensorParams(), [tall, low])
    planner = AvoidancePlanner([(0.0, -3000.0, 180.0)], FieldParams(wingspan=2.4), MapParams(cell_m=20.0),
                               msgspec.structs.replace(MissionParams(), unseen_tops_round=True))
    for north in np.arange(0.0, -180.0, -11.0):
        pos = np.array([0.0, north, 180.0])
        planner.map.recentre(pos)
        planner.on_scan(rf.scan(0.0, pos, math.pi))
    mapped = planner.refresh(np.array([0.0, -180.0, 180.0]))
    unseen = planner.map.unseen_tops()
    assert unseen and len(unseen) < len(mapped)
    field_heights = sorted(b.height for b in planner._field_boxes)
    expected = sorted(b.height + (CLIMB_TALL_M if b in unseen else 0.0) for b in mapped)
    assert field_heights == pytest.approx(expected)
    assert planner.known_boxes == mapped


def test_a_roof_looked_down_on_from_close_keeps_its_height_not_the_top_of_the_view():
    """Eval seed 979: beams looking down on a roof 60-90 m below land close to their upper neighbours
    on the same roof; that is a seen top, not a face whose top is hidden (the map once raised a 161 m
    box to 404 m there and trapped the aircraft between it and a wall)."""
    roof = Box((0.0, -300.0), (300.0, 300.0), 120.0)  # wide and 60 m below the aircraft
    m = approach([roof], "sensor_top", 320.0)  # over its near half
    assert m.hit_max.max() > 0.0  # the roof was scanned
    (box,) = m.boxes()
    assert 120.0 <= box.height <= 120.0 + 300.0 * math.tan(math.radians(2.0)) + 1e-6


def test_the_beam_above_each_hit_is_found_as_a_beam_by_beam_lookup_finds_it(rng):
    """`_upper_beam_range` against the plain route: a dict from (azimuth, elevation)
    beam to range, the last hit of a beam winning, on random fans with repeated
    beams, and on fans in the range finder's order (one hit per beam, azimuth
    by azimuth, elevation upwards: the lookup without a sort)."""
    import math as m
    from types import SimpleNamespace

    from planner.local_map import _upper_beam_range

    for trial in range(40):
        res = rng.uniform(0.01, 0.1)
        az_min, el_min = -rng.uniform(0.2, 0.6), -rng.uniform(0.2, 0.8)
        n = int(rng.integers(1, 200))
        i, j = rng.integers(0, 12, n), rng.integers(0, 12, n)
        if trial % 2:  # fan order, one hit per beam
            i, j = np.unique(np.column_stack((i, j)), axis=0).T
            n = len(i)
        ranges = rng.uniform(1.0, 300.0, n)
        scan = SimpleNamespace(azimuth_rad=az_min + i * res, elevation_rad=el_min + j * res, range_m=ranges,
                               azimuth_min_rad=az_min, elevation_min_rad=el_min, resolution_rad=res)
        beams = {}
        for a, e, r in zip(i, j, ranges, strict=True):
            beams[(a, e)] = r
        expected = [beams.get((a, e + 1), m.inf) for a, e in zip(i, j, strict=True)]
        np.testing.assert_array_equal(_upper_beam_range(scan), expected)


# -- the compiled clustering against the scipy + shapely implementation it replaced --------------------

_EIGHT = np.ones((3, 3), dtype=bool)


def _reference_pieces(m: LocalMap, cells: np.ndarray, depth: int) -> list[tuple[np.ndarray, object]]:
    """The clustering's cut-and-refit rule as it was written before the cache (scipy, shapely)."""
    from shapely import MultiPoint

    p, c = m.params, m.params.cell_m
    x0, y0 = (m.anchor[0] + cells[:, 0]) * c, (m.anchor[1] + cells[:, 1]) * c
    corners = np.concatenate([np.column_stack((x0 + dx, y0 + dy)) for dx in (0, c) for dy in (0, c)])
    rect = MultiPoint(corners).minimum_rotated_rectangle
    if (len(cells) <= 2 or depth >= p.max_split_depth or p.min_fill <= 0.0
            or len(cells) * c**2 >= p.min_fill * rect.area):
        return [(cells, rect)]
    xy = np.asarray(rect.exterior.coords)[:3]
    edge_a, edge_b = xy[1] - xy[0], xy[2] - xy[1]
    axis = edge_a if np.hypot(*edge_a) >= np.hypot(*edge_b) else edge_b
    axis = axis / np.hypot(*axis)
    along = (cells + 0.5) @ axis
    cut = 0.5 * (along.min() + along.max())
    out = []
    for side in (along < cut, along >= cut):
        part = cells[side]
        if len(part) == 0:
            continue
        lo = part.min(axis=0)
        grid = np.zeros(tuple(part.max(axis=0) - lo + 1), dtype=bool)
        grid[part[:, 0] - lo[0], part[:, 1] - lo[1]] = True
        labels, count = ndimage.label(grid, structure=_EIGHT)
        index = labels[part[:, 0] - lo[0], part[:, 1] - lo[1]]
        for k in range(1, count + 1):
            out.extend(_reference_pieces(m, part[index == k], depth + 1))
    return out


def _reference_boxes(m: LocalMap) -> list[tuple[Box, int]]:
    """`LocalMap._cluster_boxes` as it was: scipy closing, maximum filter and label, then the pieces."""
    h = m.heights()
    k = max(m.params.close_cells, 1)
    occupied = ndimage.binary_closing(h > 0.0, structure=_EIGHT, iterations=k) | (h > 0.0)
    h = np.where(h > 0.0, h, np.where(occupied, ndimage.maximum_filter(h, size=2 * k + 1), 0.0))
    labels, _ = ndimage.label(occupied, structure=_EIGHT)
    out = []
    for index in range(1, labels.max() + 1):
        for cells in _reference_height_groups(labels == index, m.heights(), m.seen_top, k, m.params.split_height_m):
            for piece, rect in _reference_pieces(m, cells, 0):
                out.append((rectangle_box(rect, float(h[piece[:, 0], piece[:, 1]].max())), len(piece)))
    return out


def _reference_height_groups(cluster: np.ndarray, heights: np.ndarray, seen_top: np.ndarray, k: int,
                             split_m: float) -> list[np.ndarray]:
    """The height split in scipy: the cluster's occupied pieces (labelled apart),
    in bands of tallest columns, if the lowest band's pieces all show a seen
    top, each band with the closed cells its k-fold dilation alone reaches;
    the cells of each connected part in raster order."""
    def cells_of(mask):
        return np.column_stack(np.nonzero(mask))

    pieces, n = ndimage.label(cluster & (heights > 0.0), structure=_EIGHT)
    tops = [heights[pieces == p].max() for p in range(1, n + 1)]
    if split_m <= 0.0 or n < 2 or (cluster == (heights > 0.0) & cluster).all() or max(tops) - min(tops) <= split_m:
        return [cells_of(cluster)]
    bands, low = [], -np.inf
    for top, p in sorted(zip(tops, range(1, n + 1), strict=True)):
        if top - low > split_m:
            bands.append(np.zeros_like(cluster))
            low = top
        bands[-1] |= pieces == p
    low_pieces = np.unique(pieces[bands[0]])
    if not all((seen_top[pieces == p] > 0.0).any() for p in low_pieces):
        return [cells_of(cluster)]
    closed = cluster & ~(heights > 0.0)
    reach = [ndimage.binary_dilation(b, structure=_EIGHT, iterations=k) for b in bands]
    count = np.sum(reach, axis=0)
    out = []
    for band, r in zip(bands, reach, strict=True):
        parts, m = ndimage.label(band | (closed & r & (count == 1)), structure=_EIGHT)
        out.extend(cells_of(parts == q) for q in range(1, m + 1))
    return out


def _random_map(rng, params: MapParams, anchor: tuple[int, int]) -> LocalMap:
    """Walls, L and U shapes and scattered hits: what cuts, closes and splits."""
    m = LocalMap(params)
    m.anchor, m._centred = anchor, True
    n = m.n
    for _ in range(rng.integers(1, 6)):
        i, j = rng.integers(0, n, 2)
        length, width = rng.integers(1, 14), rng.integers(1, 3)
        cells = [(i + a, j + b) for a in range(length) for b in range(width)]
        if rng.uniform() < 0.5:  # an L or a U: a second or third arm
            cells += [(i + a, j + width + b) for a in range(width) for b in range(rng.integers(2, 10))]
        if rng.uniform() < 0.3:
            cells += [(i + length - 1 - a, j + width + b) for a in range(width) for b in range(rng.integers(2, 10))]
        if rng.uniform() < 0.3:  # a grazing face: every other cell
            cells = cells[::2]
        h = rng.uniform(20, 300)
        for a, b in cells:
            if 0 <= a < n and 0 <= b < n:
                m.hit_max[a, b] = max(m.hit_max[a, b], h * rng.uniform(0.8, 1.0))
                if rng.uniform() < 0.5:
                    m.seen_top[a, b] = h
                else:
                    m.sensor_top[a, b] = h * 1.2
    m._boxes = None
    return m


def _assert_closing_equals_scipys(h, k):
    """`close_and_label` of ``h`` against scipy's closing, maximum filter and labels."""
    from planner._map_numba import close_and_label

    closed = (ndimage.binary_closing(h > 0, structure=_EIGHT, iterations=k) if k else h > 0) | (h > 0)
    heights = np.where(h > 0, h, np.where(closed, ndimage.maximum_filter(h, size=2 * k + 1), 0.0))
    labels, count = ndimage.label(closed, structure=_EIGHT)
    ours_h, ours_labels, ours_count = close_and_label(h, k)
    assert ours_count == count
    np.testing.assert_array_equal(ours_labels, labels)
    np.testing.assert_array_equal(ours_h, heights)


def test_compiled_closing_and_labels_equal_scipys(rng):
    for k in (0, 1, 2):  # 0: labels only (the pieces' connected parts)
        for _ in range(60):
            h = np.where(rng.uniform(size=(30, 30)) < rng.uniform(0.05, 0.4), rng.uniform(1, 300, (30, 30)), 0.0)
            _assert_closing_equals_scipys(h, k)


def test_closing_a_large_grid_with_a_few_small_clusters_anywhere_equals_scipys(rng):
    """The compiled closing visits only the occupied cells' bounding box grown
    by k: clusters in corners and on edges of a large grid, where the grid's
    border erodes, give scipy's result all the same."""
    from planner._map_numba import close_and_label

    for k in (1, 2):
        for _ in range(40):
            h = np.zeros((120, 120))
            for _ in range(int(rng.integers(1, 4))):
                i, j = (int(rng.choice([0, 1, 2, 60, 116, 117, 118, 119])) for _ in range(2))
                a, b = (int(rng.integers(1, 5)) for _ in range(2))
                h[i:i + a, j:j + b] = np.where(rng.uniform(size=h[i:i + a, j:j + b].shape) < 0.7,
                                               rng.uniform(1, 300), 0.0)
            _assert_closing_equals_scipys(h, k)
    empty_h, empty_labels, none = close_and_label(np.zeros((50, 50)), 1)
    assert none == 0 and not empty_h.any() and not empty_labels.any()


def test_cells_by_label_are_a_stable_sort_of_the_labelled_cells(rng):
    from planner._map_numba import cells_by_label, close_and_label

    for _ in range(60):
        n = int(rng.integers(3, 60))
        h = np.where(rng.uniform(size=(n, n)) < rng.uniform(0.01, 0.5), rng.uniform(1, 300, (n, n)), 0.0)
        _, labels, count = close_and_label(h, int(rng.integers(0, 3)))
        flat = np.flatnonzero(labels)
        flat = flat[np.argsort(labels.ravel()[flat], kind="stable")]  # by label, raster order within each
        cells, ends = cells_by_label(labels, count)
        np.testing.assert_array_equal(cells, np.column_stack((flat // n, flat % n)))
        np.testing.assert_array_equal(ends, np.cumsum(np.bincount(labels.ravel()[flat], minlength=count + 1)[1:]))


@pytest.mark.parametrize("params", [MapParams(cell_m=20.0), MapParams(cell_m=20.0, close_cells=2, min_fill=0.6),
                                    MapParams(cell_m=20.0, min_fill=0.0)])
def test_map_boxes_equal_the_scipy_shapely_implementation_as_the_window_scrolls(rng, params):
    """Random maps, each read at several window positions (the cache of cut
    clusters is reused across scrolls) and with heights changed in between:
    the same boxes, in the same order, as the implementation it replaced."""
    for _ in range(25):
        m = _random_map(rng, params, (int(rng.integers(-200, 200)), int(rng.integers(-200, 200))))
        for step in range(4):
            if step:
                m.recentre(np.array([(m.anchor[0] + m.n // 2 + rng.integers(-2, 3)) * params.cell_m + 1.0,
                                     (m.anchor[1] + m.n // 2 + rng.integers(-2, 3)) * params.cell_m + 1.0, 0.0]))
                m.hit_max *= np.where(rng.uniform(size=m.hit_max.shape) < 0.1, 1.1, 1.0)
                m._boxes = None
            reference = _reference_boxes(m)
            assert m.boxes() == [b for b, _ in reference]  # through the caches: heights, scrolls
            assert [(mb.box, mb.cells) for mb in m._cluster_boxes()] == reference


# recorded in a paper-1 flight (cell_m 10, anchor (-30, -45)): (i, j, highest hit, fan-top bound); a wall seen
# at a grazing angle, whose cut passes through cell centres within round-off
_RECORDED = [(15, 11, 227.8, 480.8), (16, 11, 248.3, 477.0), (16, 12, 268.8, 473.0), (17, 12, 297.3, 477.3),
             (18, 12, 316.0, 477.8), (19, 12, 344.6, 478.4), (20, 12, 354.4, 479.1), (21, 12, 371.4, 479.8),
             (22, 12, 378.4, 464.7), (22, 13, 385.4, 477.8), (23, 13, 396.0, 478.8), (24, 13, 396.0, 477.5),
             (25, 13, 393.4, 479.2), (26, 13, 394.7, 478.6), (27, 13, 392.5, 478.3), (27, 14, 305.9, 449.9),
             (28, 14, 394.6, 478.5), (29, 11, 374.3, 469.6), (29, 12, 390.5, 477.4), (29, 13, 387.8, 431.6),
             (29, 14, 393.1, 442.4), (30, 5, 329.4, 471.5), (30, 6, 355.3, 478.9), (30, 7, 370.5, 476.7),
             (30, 8, 344.5, 462.7), (30, 9, 381.2, 479.0), (30, 10, 394.1, 473.7), (30, 11, 383.3, 470.5),
             (31, 1, 263.4, 474.8), (31, 3, 282.3, 473.3), (31, 4, 291.8, 468.1), (31, 5, 329.4, 470.8)]


def test_a_recorded_cluster_cut_on_a_tie_keeps_the_boxes_of_each_window_position():
    """Where a cut passes through cell centres, which side a cell goes to
    depends (by round-off) on where the window is: the cut clusters cached
    at one window position must not be reused at another, so the boxes
    equal the replaced implementation's at every position."""
    m = LocalMap(MapParams(cell_m=10.0))
    m.anchor, m._centred = (-30, -45), True
    for i, j, hit, top in _RECORDED:
        m.hit_max[i, j], m.sensor_top[i, j] = hit, top
    for di, dj in ((0, 0), (1, 0), (0, 1), (1, 1), (-1, 0), (2, -1), (0, 0)):
        m.recentre(np.array([(m.anchor[0] + m.n // 2 + di) * 10.0 + 1.0, (m.anchor[1] + m.n // 2 + dj) * 10.0 + 1.0]))
        assert [(mb.box, mb.cells) for mb in m._cluster_boxes()] == _reference_boxes(m)


def test_an_update_that_changes_no_height_and_a_scroll_well_inside_the_window_cost_no_clustering(monkeypatch):
    """A rise of a fan-top bound under a seen top changes no height, and a scroll
    that keeps every held cell well inside the window changes no box: both
    keep the boxes without clustering, and they are what clustering gives.
    A scroll that takes a cell near the edge clusters again (a 60-cell window: the cells below are its)."""
    m = LocalMap(MapParams(cell_m=10.0, size_m=600.0))
    m.recentre(np.array([5.0, 5.0, 100.0]))
    fill(m, [(28 + a, 30) for a in range(6)], 120.0)
    first = m.boxes()
    calls = []
    original = LocalMap._cluster_boxes
    monkeypatch.setattr(LocalMap, "_cluster_boxes", lambda self, h=None: calls.append(1) or original(self, h))
    m.sensor_top[29, 30] = 500.0  # below a seen top: the height stays
    m._boxes = None
    assert m.boxes() == first and not calls
    m.recentre(np.array([25.0, -15.0, 100.0]))  # two cells east, two south
    assert m.boxes() == first == [b for b, _ in _reference_boxes(m)] and not calls
    m.recentre(np.array([-235.0, 5.0, 100.0]))  # the wall now 2 cells from the east edge
    assert m.boxes() == [b for b, _ in _reference_boxes(m)] and calls


def test_compiled_cell_corners_equal_the_numpy_construction_bit_for_bit(rng):
    """The rectangles are fitted to these points: any difference would move a box."""
    from planner._map_numba import cell_corners

    for _ in range(200):
        cells = rng.integers(0, 30, (int(rng.integers(1, 40)), 2))
        ai, aj = (int(v) for v in rng.integers(-400, 400, 2))
        c = float(rng.choice([10.0, 20.0, 7.5, 3.3]))
        x0, y0 = (ai + cells[:, 0]) * c, (aj + cells[:, 1]) * c
        expected = np.concatenate([np.column_stack((x0 + dx, y0 + dy)) for dx in (0, c) for dy in (0, c)])
        np.testing.assert_array_equal(cell_corners(cells, ai, aj, c), expected)


def _random_cluster(rng) -> np.ndarray:
    """Single cells, lines at any slope, diagonals, blocks, L and U shapes and scattered cells."""
    kind = rng.integers(0, 6)
    if kind == 0:
        cells = [(0, 0)]
    elif kind == 1:
        n, d = rng.integers(1, 15), rng.integers(0, 4)
        cells = [(a, (a * d) // 3) for a in range(n)]
    elif kind == 2:
        n, sign = rng.integers(1, 15), rng.choice([-1, 1])
        cells = [(a, sign * a) for a in range(n)]
    elif kind == 3:
        length, width = rng.integers(1, 12, 2)
        cells = [(a, b) for a in range(length) for b in range(width)]
    elif kind == 4:
        length, left, right = rng.integers(1, 10, 3)
        cells = [(a, 0) for a in range(length)] + [(0, b) for b in range(left)]
        cells += [(length - 1, b) for b in range(right)]
    else:
        cells = [tuple(c) for c in rng.integers(0, rng.integers(2, 15), (rng.integers(1, 30), 2))]
    return np.unique(np.array(cells, dtype=np.int64), axis=0)


def test_compiled_rectangle_has_shapelys_corners_bit_for_bit(rng):
    """The boxes (and the flights) depend on the rectangle's exact corners and
    their order: the compiled rectangle must be GEOS's, also where GEOS
    decides an orientation in double-double (174 of 20,000 such random
    clusters; more than 1 in 200 of these)."""
    from shapely import MultiPoint

    from planner._map_numba import min_area_rectangle, ring_area

    clusters = [(_random_cluster(rng), (int(rng.integers(-300, 300)), int(rng.integers(-300, 300))),
                 float(rng.choice([10.0, 20.0]))) for _ in range(3000)]
    clusters.append((np.array([(i, j) for i, j, _, _ in _RECORDED]), (-30, -45), 10.0))
    for cells, anchor, c in clusters:
        m = LocalMap(MapParams(cell_m=c))
        m.anchor = anchor
        corners = m._corners(cells)
        ring = min_area_rectangle(corners)
        rect = MultiPoint(corners).minimum_rotated_rectangle
        np.testing.assert_array_equal(ring, np.asarray(rect.exterior.coords))
        assert ring_area(ring) == rect.area
        assert _ring_box(ring, 1.0) == rectangle_box(rect, 1.0)


def test_the_double_double_orientation_decides_what_double_precision_cannot_as_exact_arithmetic_does(rng):
    """`_orientation_dd` where the double filter gives up (nearly collinear
    points off the integer grid, as the calipers' projected points are):
    the sign of the exact determinant (rational arithmetic)."""
    from fractions import Fraction

    from planner._map_numba import _orientation, _orientation_dd

    undecided = 0
    for _ in range(4000):
        a = rng.integers(-500, 500, 2).astype(float)
        b = a + rng.integers(-50, 50, 2)
        t = rng.uniform(-2, 3)
        c = a + t * (b - a) + rng.choice([0.0, 1e-13, -1e-13, 1e-11]) * rng.normal(size=2)
        if _orientation(*a, *b, *c) != 2:
            continue
        undecided += 1
        ax, ay, bx, by, cx, cy = (Fraction(float(v)) for v in (*a, *b, *c))
        det = (bx - ax) * (cy - by) - (by - ay) * (cx - bx)
        assert _orientation_dd(*a, *b, *c) == (det > 0) - (det < 0)
    assert undecided > 100


def test_compiled_hit_accumulation_equals_numpys_maximum_at_and_reports_changes(rng):
    """`LocalMap.update`'s grids and its 'the boxes must be re-read' decision, as
    the ``np.maximum.at`` calls on the masked hits gave them."""
    from planner._map_numba import add_hits

    for _ in range(200):
        grids = [np.where(rng.uniform(size=(12, 12)) < 0.3, rng.uniform(0, 300, (12, 12)), 0.0) for _ in range(3)]
        k = int(rng.integers(1, 60))
        ie, jn = rng.integers(-5, 25, k), rng.integers(-5, 25, k)  # some outside the window
        z_hit, z_upper, z_fan = rng.uniform(0, 300, k), rng.uniform(0, 400, k), rng.uniform(0, 500, k)
        if rng.uniform() < 0.3:  # hits below what the cells hold: nothing changes
            z_hit, z_upper, z_fan = z_hit * 0.0, z_upper * 0.0, z_fan * 0.0
        seen = rng.uniform(size=k) < 0.5
        a0, a1 = int(rng.integers(-3, 4)), int(rng.integers(-3, 4))
        expected = [g.copy() for g in grids]
        i, j = ie - a0, jn - a1
        inside = (i >= 0) & (i < 12) & (j >= 0) & (j < 12)
        i, j, s = i[inside], j[inside], seen[inside]
        np.maximum.at(expected[0], (i, j), z_hit[inside])
        np.maximum.at(expected[1], (i[s], j[s]), np.maximum(z_upper[inside][s], z_hit[inside][s]))
        np.maximum.at(expected[2], (i[~s], j[~s]), z_fan[inside][~s])
        originals = [g.copy() for g in grids]
        changed = add_hits(*grids, ie, jn, a0, a1, z_hit, seen, z_upper, z_fan)
        for ours, theirs in zip(grids, expected, strict=True):
            np.testing.assert_array_equal(ours, theirs)
        assert changed == any(not np.array_equal(g, e) for g, e in zip(originals, expected, strict=True))


def _fly_north(m: LocalMap, rf: RangeFinder, norths) -> None:
    for north in norths:
        pos = np.array([0.0, north, 200.0])
        m.recentre(pos)
        m.update(rf.scan(0.0, pos, 0.0))


def test_a_face_flown_beside_outside_the_fan_is_carried_on_over_cells_the_fan_never_swept():
    """The fan sees ±30° ahead: a wall 120 m to the right of a northbound aircraft enters it
    208 m ahead, so the map holds only that piece, ahead. Abeam, where the wall also stands,
    no beam has passed: there the continuation must cover it (the monitor checks against it)."""
    wall = Box((130.0, 250.0), (20.0, 1500.0), 500.0)  # x 120..140, y -500..1000
    m = LocalMap(MapParams(cell_m=10.0, size_m=1000.0))
    _fly_north(m, RangeFinder(SensorParams(), [wall]), [0.0])
    (held,) = m.boxes()
    abeam = np.array([[121.0, 0.0, 100.0]])
    assert not held.contains(abeam)[0], "the map should not know the wall abeam (the premise)"
    (continued,) = m.continued_into_unswept([held], 300.0)
    assert continued.contains(abeam)[0]
    assert continued.size[0] > held.size[0] + 150.0
    assert m.continued_into_unswept([held], 0.0) == [held]


def test_a_face_whose_ends_the_fan_has_looked_past_is_not_carried_on():
    """A 60 m wide wall straight ahead: the beams either side of it pass free, so its ends are
    where the fan saw them end, and the continuation adds at most a cell's rounding."""
    wall = Box((0.0, 200.0), (60.0, 20.0), 500.0)
    m = LocalMap(MapParams(cell_m=10.0, size_m=1000.0))
    _fly_north(m, RangeFinder(SensorParams(), [wall]), [0.0, 10.0, 20.0])
    (held,) = m.boxes()
    (continued,) = m.continued_into_unswept([held], 300.0)
    assert continued.size[0] <= held.size[0] + 2 * 10.0
    assert not continued.contains(np.array([[0.0, 200.0, 100.0]]) + np.array([[60.0, 0.0, 0.0]]))[0]


def test_swept_at_reads_the_cells_the_fan_has_swept():
    wall = Box((0.0, 300.0), (60.0, 20.0), 500.0)
    m = LocalMap(MapParams(cell_m=10.0, size_m=1000.0))
    _fly_north(m, RangeFinder(SensorParams(), [wall]), [0.0])
    ahead, behind_wall, abeam, outside = [0.0, 150.0], [0.0, 400.0], [200.0, 0.0], [5000.0, 0.0]
    assert m.swept_at(np.array([ahead, behind_wall, abeam, outside])).tolist() == [True, False, False, False]


def test_the_safety_monitor_checks_the_continued_boxes_and_the_field_the_mapped_ones():
    import msgspec

    from planner.field import FieldParams
    from planner.mission import AvoidancePlanner, MissionParams

    wall = Box((130.0, 250.0), (20.0, 1500.0), 500.0)
    rf = RangeFinder(SensorParams(), [wall])
    planner = AvoidancePlanner([(0.0, 3000.0, 200.0)], FieldParams(wingspan=2.4), MapParams(cell_m=10.0),
                               MissionParams())
    planner.on_scan(rf.scan(0.0, np.array([0.0, 0.0, 200.0]), 0.0))
    mapped = planner.refresh(np.array([0.0, 0.0, 200.0]))
    assert planner._field_boxes == mapped
    assert planner._monitor_boxes == planner.map.continued_into_unswept(mapped, 300.0) != mapped
    off = msgspec.structs.replace(MissionParams(), safety=msgspec.structs.replace(MissionParams().safety,
                                                                                 unswept_continuation_m=0.0))
    plain = AvoidancePlanner([(0.0, 3000.0, 200.0)], FieldParams(wingspan=2.4), MapParams(cell_m=10.0), off)
    plain.on_scan(rf.scan(0.0, np.array([0.0, 0.0, 200.0]), 0.0))
    assert plain._monitor_boxes == [] and plain.refresh(np.array([0.0, 0.0, 200.0])) == plain._monitor_boxes


def _swept_numpy(m: LocalMap, scan) -> np.ndarray:
    """`LocalMap._sweep` written out in numpy (the reference for the compiled kernel)."""
    res, az0, c = 0.5 * scan.resolution_rad, scan.azimuth_min_rad, m.params.cell_m
    n_rays = max(1, round(-2.0 * az0 / res) + 1)
    reach = np.full(n_rays, scan.max_range_m)
    ray = np.clip(np.rint((scan.azimuth_rad - az0) / res).astype(np.int64), 0, n_rays - 1)
    for k in (-1, 0, 1):
        np.minimum.at(reach, np.clip(ray + k, 0, n_rays - 1), scan.range_m * np.cos(scan.elevation_rad))
    d = 0.5 * c + 0.5 * c * np.arange(int(scan.max_range_m / (0.5 * c)) + 1)
    bearing = scan.heading_rad + az0 + res * np.arange(n_rays)
    east = scan.origin[0] + np.outer(np.sin(bearing), d)
    north = scan.origin[1] + np.outer(np.cos(bearing), d)
    keep = d[None, :] < (reach - c)[:, None]
    i, j = m.world_cell(east[keep], north[keep])
    i, j = i - m.anchor[0], j - m.anchor[1]
    inside = (i >= 0) & (i < m.n) & (j >= 0) & (j < m.n)
    out = np.zeros_like(m.swept)
    out[i[inside], j[inside]] = True
    return out


def test_the_compiled_sweep_marks_the_cells_the_numpy_reference_marks():
    rng = np.random.default_rng(5)
    boxes = [Box((float(x), float(y)), (80.0, 30.0), 400.0, float(yaw))
             for x, y, yaw in rng.uniform([-400, -400, 0], [400, 400, 180], size=(12, 3))]
    rf = RangeFinder(SensorParams(), boxes)
    for _ in range(20):
        pos = np.array([*rng.uniform(-300, 300, 2), rng.uniform(50, 450)])
        m = LocalMap(MapParams(cell_m=10.0, size_m=1000.0))
        m.recentre(pos)
        scan = rf.scan(0.0, pos, float(rng.uniform(0, 2 * math.pi)))
        m.update(scan)
        assert np.array_equal(m.swept, _swept_numpy(m, scan))


def test_a_scroll_in_place_moves_the_grid_as_the_copying_shift_does(rng):
    """`shift_held_in_place` (the height grids on every scroll: only the block
    of held cells moves) equals `_shift` for moves either way along both
    axes, and moves past the window."""
    from planner._map_numba import held_bounds
    from planner.local_map import _shift, shift_held_in_place

    for _ in range(400):
        n = int(rng.integers(1, 25))
        grid = np.where(rng.uniform(size=(n, n)) < rng.uniform(0.0, 0.5), rng.uniform(1, 300, (n, n)), 0.0)
        di, dj = (int(rng.integers(-n - 2, n + 3)) if rng.uniform() < 0.8 else 0 for _ in range(2))
        block_moved = grid.copy()
        shift_held_in_place(block_moved, di, dj, held_bounds(grid, grid * 0.0, grid * 0.0))
        np.testing.assert_array_equal(block_moved, _shift(grid, di, dj))


@pytest.mark.parametrize("params", [MapParams(cell_m=20.0), MapParams(cell_m=10.0, min_fill=0.6),
                                    MapParams(cell_m=20.0, max_split_depth=1)])
def test_the_compiled_cut_gives_the_recursive_cuts_pieces_in_order_with_their_ties(rng, params):
    """`split_pieces` against `LocalMap._pieces` (the recursion it replaces) on
    the clusters of random maps and the recorded tie: the same pieces in the
    same order, each with the same cells in the same order and the same
    rectangle bit for bit, and a tie reported where the recursion notes one."""
    from planner._map_numba import cells_by_label, close_and_label, split_pieces

    maps = [_random_map(rng, params, (int(rng.integers(-200, 200)), int(rng.integers(-200, 200))))
            for _ in range(30)]
    recorded = LocalMap(MapParams(cell_m=10.0))
    recorded.anchor, recorded._centred = (-30, -45), True
    for i, j, hit, top in _RECORDED:
        recorded.hit_max[i, j], recorded.sensor_top[i, j] = hit, top
    compared = tied = 0
    for m in [*maps, recorded]:
        p = m.params
        _, labels, count = close_and_label(m.heights(), max(p.close_cells, 1))
        labelled, ends = cells_by_label(labels, count)
        for cells in np.split(labelled, ends[:-1]):
            ties: list[bool] = []
            expected = m._pieces(cells, 0, ties)
            got, got_ends, rings, tie = split_pieces(cells, m.anchor[0], m.anchor[1], float(p.cell_m),
                                                     float(p.min_fill), int(p.max_split_depth), 1e-6)
            compared += 1
            tied += tie
            assert tie == any(ties)
            assert len(got_ends) == len(expected)
            for piece, ring, (want_cells, want_ring) in zip(np.split(got, got_ends[:-1]), rings, expected,
                                                            strict=True):
                np.testing.assert_array_equal(piece, want_cells)
                np.testing.assert_array_equal(ring, want_ring)
    assert compared > 20 and tied  # the comparison saw cuts, ties among them


def test_compiled_piece_tops_and_held_bounds_equal_their_numpy_forms(rng):
    """`piece_top` (a piece's tallest column and highest seen top) and
    `held_bounds` (the rows and columns any height grid holds) against the
    fancy-indexing and boolean-grid forms they replace, on random grids."""
    from planner._map_numba import held_bounds, piece_top

    for _ in range(100):
        n = int(rng.integers(2, 40))
        grids = [np.where(rng.uniform(size=(n, n)) < rng.uniform(0.0, 0.2), rng.uniform(1, 300, (n, n)), 0.0)
                 for _ in range(4)]
        h, seen_top, hit_max, sensor_top = grids
        held = (hit_max > 0.0) | (seen_top > 0.0) | (sensor_top > 0.0)
        rows, cols = np.flatnonzero(held.any(axis=1)), np.flatnonzero(held.any(axis=0))
        want = (rows[0], rows[-1], cols[0], cols[-1]) if len(rows) else (-1, -1, -1, -1)
        assert held_bounds(hit_max, seen_top, sensor_top) == want
        a0, a1 = (int(v) for v in rng.integers(-100, 100, 2))
        local = np.column_stack(np.nonzero(rng.uniform(size=(n, n)) < 0.3))
        if not len(local):
            continue
        idx = local[:, 0], local[:, 1]
        seen = np.where(seen_top[idx] > 0.0, np.maximum(seen_top[idx], hit_max[idx]), 0.0)
        assert piece_top(h, seen_top, hit_max, local + np.array([a0, a1]), a0, a1, 0, 0) == (h[idx].max(), seen.max())


def test_the_closing_region_is_the_occupied_bounding_box_grown_by_k_and_holds_all_of_it(rng):
    """`close_and_label_region` (what the map's clustering reads) returns the
    occupied cells' bounding box grown by k and clipped to the grid, and the
    whole grid's result (scipy's, `_assert_closing_equals_scipys`) has
    nothing outside it."""
    from planner._map_numba import close_and_label, close_and_label_region

    for _ in range(200):
        n, k = int(rng.integers(1, 40)), int(rng.integers(0, 3))
        h = np.where(rng.uniform(size=(n, n)) < rng.uniform(0.0, 0.1), rng.uniform(1, 300, (n, n)), 0.0)
        region, labels, count, i0, j0 = close_and_label_region(h, k)
        full_h, full_labels, full_count = close_and_label(h, k)
        assert count == full_count
        rows, cols = np.nonzero(h > 0)
        if not len(rows):
            assert region.shape == (0, 0) and not full_labels.any()
            continue
        assert (i0, j0) == (max(rows.min() - k, 0), max(cols.min() - k, 0))
        assert region.shape == (min(rows.max() + k + 1, n) - i0, min(cols.max() + k + 1, n) - j0)
        inside = np.zeros((n, n), dtype=bool)
        inside[i0:i0 + region.shape[0], j0:j0 + region.shape[1]] = True
        np.testing.assert_array_equal(full_h[i0:i0 + region.shape[0], j0:j0 + region.shape[1]], region)
        np.testing.assert_array_equal(full_labels[i0:i0 + region.shape[0], j0:j0 + region.shape[1]], labels)
        assert not full_h[~inside].any() and not full_labels[~inside].any()
        _assert_closing_equals_scipys(h, k)


def test_a_wall_held_at_the_top_of_the_view_keeps_the_top_seen_where_the_fan_passed_over_it():
    """Paper-2's cross wall, flown at from afar: its ends were hit only from where the
    fan could not see their top, so the wall is held at the view's top, yet near the
    track the beams above passed over it: `seen_tops` keeps that top (300-312 m)."""
    m = approach([Box((0.0, -500.0), (600.0, 60.0), 300.0)], "sensor_top", 300.0)
    (box,) = m.boxes()
    assert box in m.unseen_tops() and box.height > 450.0
    assert 300.0 <= m.seen_tops()[box] <= 300.0 + 300.0 * math.tan(math.radians(2.0)) + 1e-6
    low = approach([Box((0.0, -250.0), (200.0, 40.0), 120.0)], "sensor_top", 100.0)
    (box,) = low.boxes()
    assert low.seen_tops()[box] == pytest.approx(box.height)


def test_a_low_roof_across_a_closed_gap_from_a_tall_wall_is_a_box_at_its_own_height():
    """`panelnav eval` seed 1880: a 316 m roof 40 m from a wall held at 657 m, one
    empty cell apart on the 10 m grid, closed into one cluster and one box 657 m
    tall over the aircraft flying 45 m above the roof; no escape was left. Now
    the roof and the wall are two boxes, each at its own height; pieces closer
    in height (within `split_height_m`) stay one box across the gap, as before."""
    def roof_and_wall(wall_height: float, split_m: float) -> list[Box]:
        m = LocalMap(MapParams(cell_m=10.0, split_height_m=split_m))
        m.recentre(np.array([0.0, 0.0, 100.0]))
        fill(m, [(i, j) for i in range(10, 18) for j in range(10, 26)], 316.0)
        fill(m, [(i, j) for i in (19, 20) for j in range(5, 31)], wall_height)  # row 18 empty: closed
        return sorted(m.boxes(), key=lambda b: b.height)

    above_roof = np.array([[(roof := roof_and_wall(657.0, 60.0))[0].center[0], roof[0].center[1], 361.0]])
    assert [b.height for b in roof] == [316.0, 657.0]
    assert not any(b.contains(above_roof)[0] for b in roof)
    merged = roof_and_wall(657.0, 0.0)  # the split off: one box, as tall as the wall, round the aircraft
    assert len(merged) == 1 and merged[0].height == 657.0 and merged[0].contains(above_roof)[0]
    alike = roof_and_wall(350.0, 60.0)
    assert len(alike) == 1 and alike[0].height == 350.0


def test_pieces_of_unseen_tops_stay_one_box_across_a_closed_gap():
    """A tall wall seen from afar along a grazing face: its pieces held at the top
    of the fan's view, which rises with distance (here 420 m and 560 m), are not
    split: an unseen top may be as tall as the rest, and a split wall leaves
    gaps the flow tries (`panelnav eval` seeds 240, 284 and 607, two tall walls
    round a gap, timed out when they were split)."""
    m = LocalMap(MapParams(cell_m=10.0))
    m.recentre(np.array([0.0, 0.0, 100.0]))
    for rows, held in ((range(10, 18), 420.0), (range(19, 27), 560.0)):
        for i in rows:
            for j in (20, 21):
                m.hit_max[i, j], m.sensor_top[i, j] = 200.0, held
    m._boxes = None
    boxes = m.boxes()
    assert len(boxes) == 1 and boxes[0].height == 560.0


@pytest.mark.parametrize("close_cells", [1, 2])
def test_the_height_split_equals_a_scipy_implementation_on_random_pairs(rng, close_cells):
    """Two pieces a closed gap apart (some of them grazing faces, every other cell),
    at random heights: the map's boxes equal the scipy reference's, split or not."""
    params = MapParams(cell_m=10.0, close_cells=close_cells, min_fill=0.6)
    splits = 0
    for _ in range(40):
        m = LocalMap(params)
        m.anchor, m._centred = (int(rng.integers(-50, 50)), int(rng.integers(-50, 50))), True
        i, j = (int(v) for v in rng.integers(20, 120, 2))
        for _piece in range(2):
            a, b = (int(v) for v in rng.integers(2, 12, 2))
            cells = [(i + x, j + y) for x in range(a) for y in range(b)]
            if rng.uniform() < 0.3:
                cells = cells[::2]
            fill(m, cells, float(rng.uniform(20.0, 900.0)))
            i += a + int(rng.integers(1, 2 * close_cells + 1))  # the next piece this many empty rows on
        boxes = m.boxes()
        assert boxes == [b for b, _ in _reference_boxes(m)]
        splits += len(boxes) > len(_reference_boxes_unsplit(m))
    assert splits >= 5  # the split was exercised


def _reference_boxes_unsplit(m: LocalMap) -> list[tuple[Box, int]]:
    whole = LocalMap(msgspec.structs.replace(m.params, split_height_m=0.0))
    whole.anchor, whole._centred = m.anchor, True
    whole.hit_max, whole.seen_top, whole.sensor_top = m.hit_max, m.seen_top, m.sensor_top
    return _reference_boxes(whole)
