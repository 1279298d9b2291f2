"""The local map (paper Sec. 4.1): a square height grid centred on the UAV,
updated from range-finder hits, and the boxes it implies.

- The grid (2,000 m side, 10 m cells by default; the paper's are 20 m) is aligned with world cells and
  scrolls with the UAV: cells that leave the window are forgotten, cells that
  stay keep their value. The paper's window is 600 m; with it a wall 300 m
  behind is forgotten, and an aircraft that turns back in a pocket finds it
  again, turns back, and loops (paper-3 flown by an aircraft turning at 0.70
  of the coordinated rate, as ArduPlane SITL does: 6 of 9 starts timed out;
  with 2,000 m, 1 of 9). The range finder's reach (300 m) is unchanged:
  the window is what the map remembers, not what it sees.
- A cell holds the height of the obstacle column in it.
- Clusters of occupied cells (8-connected) become boxes: the minimum-area
  rectangle around the cluster's cells (GEOS's, as shapely fits it), as tall as the cluster.
  Unlike the paper, a cluster whose rectangle is mostly empty (cells cover
  less than ``min_fill`` of it: an L, a U, two walls joined at a corner) is
  cut in two across the rectangle's longer side, and each connected piece is
  treated again (depth-limited). One rectangle round a U-shaped corridor
  would swallow the corridor, and the aircraft in it.
- Pieces of a cluster joined only through closed gaps are boxes of their
  own where their tallest columns differ by more than ``split_height_m``
  (60 m) and the lower ones' tops were seen: a closed cell takes its tallest
  neighbour's height and a box its tallest cell's, so a low roof beside a
  tall wall was held at the wall's height, over an aircraft flying above the
  roof. Pieces that touch stay one (a wall seen partly to its top and partly
  only to the top of the view), and so do pieces held at the top of the view.
- Re-clustering is cheap, as it runs after nearly every scan that sees an
  obstacle: the gap closing and labelling are compiled (`planner._map_numba`),
  and a cluster whose cells are the cells it had at the last clustering keeps
  its cut pieces and rectangles (only the heights are read again), also when
  the window has scrolled, unless a cut of it passed through cell centres
  (round-off then decides, and the window position with it). A map update
  that changes no cell's height, and a scroll that keeps everything the map
  holds well inside the window, keep the boxes without clustering.

Heights are estimated conservatively. A beam that hits a side face proves
only that the column is at least that tall; the top is *seen* when the next
beam up passes over the hit: it lands farther away (by more than the range
noise), or on a roof no higher than the hit (a roof looked down on), or it
misses while the column is within its range. Then the column's height is
taken as the upper beam's height above the hit (an upper bound: the top lies
between the two beams). If the top is not seen (the upper beam lands on the
same face higher up, or nearer, or the hit is in the top row of the fan), the
column is taken to reach the top of the sensor's view at that distance,
origin height + distance · tan(max elevation) — unless ``unseen_top = "hit"``,
which keeps the highest hit as the paper's sensor did. (Until December 2026 an
upper beam landing within a cell diagonal counted as the same column: a roof
looked down on from close, or the face below a roof's edge, was raised to the
top of the view, and eval seeds 979 and 167 were trapped by such a box.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from shapely import MultiPoint, Polygon

from bridge.params import Params
from bridge.scan import Scan
from planner._map_numba import (
    add_hits,
    cell_corners,
    cells_by_label,
    close_and_label,
    close_and_label_region,
    column_heights,
    held_bounds,
    min_area_rectangle,
    piece_top,
    ring_area,
    split_pieces,
    sweep_fan,
    unswept_run,
)
from planner.obstacles import Box

FloatArray = NDArray[np.float64]


class MapParams(Params, frozen=True):
    """Local map geometry and the height rule."""

    size_m: float = 2000.0  # what the map remembers around the aircraft (the paper: 600 m; see the docstring)
    cell_m: float = 10.0
    """the paper's cells are 20 m; at 20 m `panelnav eval` seed 182 collided (seeds 0-199: 1 collision, none at
    10 m) and a set-3 variant too (README, "Sensitivity")"""
    unseen_top: Literal["sensor_top", "hit"] = "sensor_top"
    min_fill: float = 0.5  # split clusters that fill less of their rectangle (0 = never split)
    max_split_depth: int = 4
    close_cells: int = 1  # gaps of up to 2·close_cells cells between occupied cells are closed (1 = one-cell gaps)
    face_tolerance_m: float = 2.0  # an upper beam landing this much farther passed over the hit (> 3 x range noise)
    split_height_m: float = 60.0
    """occupied pieces joined only by closed gaps are separate boxes where their tallest columns differ by more than
    this and the lower ones' tops were seen (0 = never): a low roof 40 m from a tall wall was one box as tall as the
    wall, over the aircraft flying above the roof (`panelnav eval` seed 1880)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (self.cell_m > 0 and self.size_m >= 2 * self.cell_m):
            raise ValueError("map: need cell_m > 0 and size_m >= 2 * cell_m")
        if not self.face_tolerance_m >= 0.0:
            raise ValueError("map: face_tolerance_m must be >= 0")
        if not self.split_height_m >= 0.0:
            raise ValueError("map: split_height_m must be >= 0")


@dataclass(frozen=True)
class MapBox:
    """A box from the map and the cells it came from."""

    box: Box
    cells: int
    top_seen: bool = True  # its height is a top the range finder saw, not the top of the sensor's view
    seen_top_m: float = 0.0  # the highest top seen over its cells (0: none), whatever its height is held at


class LocalMap:
    """Scrolling height grid; see the module docstring for the rules."""

    def __init__(self, params: MapParams | None = None) -> None:
        self.params = params or MapParams()
        # integral cell size: cell corners are integers, their hull exact, the compiled rectangle GEOS's
        self._exact_corners = float(self.params.cell_m).is_integer() and self.params.cell_m < 2.0**20
        self.n = round(self.params.size_m / self.params.cell_m)
        self.hit_max = np.zeros((self.n, self.n))  # highest hit per cell
        self.seen_top = np.zeros((self.n, self.n))  # upper bound from a seen top (0: none)
        self.sensor_top = np.zeros((self.n, self.n))  # fan-top bound from unseen tops (0: none)
        self.swept = np.zeros((self.n, self.n), dtype=bool)  # a level beam has passed over the cell (see `_sweep`)
        self.anchor = (0, 0)  # world cell index of grid cell [0, 0]
        self._swept_view = (self.anchor, self.swept)  # both at once, for `swept_at` from another thread
        self._centred = False
        self._boxes: list[Box] | None = []
        # cluster (world cells) -> its pieces and their rectangles, for the clusters of the last clustering
        self._piece_cache: dict[bytes | tuple[tuple[int, int], bytes], list[_Piece]] = {}
        # the last clustering: (anchor, heights, boxes), so a map update that changes no height costs nothing
        self._clustered: tuple[tuple[int, int], FloatArray, list[Box]] | None = None
        self._unseen_tops: frozenset[Box] = frozenset()  # boxes of the last clustering whose top was not seen
        self._seen_tops: dict[Box, float] = {}  # the highest top seen over each box of the last clustering
        self._continued: dict[tuple[Box, float, float], Box] = {}  # the last `continued_into_unswept`'s boxes
        self._continued_axes: tuple | None = None  # and the arrays it read them from

    # -- window ---------------------------------------------------------------
    def world_cell(self, east: FloatArray, north: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        c = self.params.cell_m
        return np.floor(np.asarray(east) / c).astype(np.int64), np.floor(np.asarray(north) / c).astype(np.int64)

    def recentre(self, position: FloatArray) -> None:
        """Scroll so the UAV's cell is at the centre; keep what stays inside."""
        c = self.params.cell_m  # scalar `world_cell`: this runs twice per guidance step
        new = (math.floor(float(position[0]) / c) - self.n // 2, math.floor(float(position[1]) / c) - self.n // 2)
        if self._centred and new == self.anchor:
            return
        if self._centred:
            di, dj = new[0] - self.anchor[0], new[1] - self.anchor[1]
            held = held_bounds(self.hit_max, self.seen_top, self.sensor_top)
            keep = self._scroll_keeps_boxes(di, dj, held)
            for grid in (self.hit_max, self.seen_top, self.sensor_top):  # read by the map's own thread only
                shift_held_in_place(grid, di, dj, held)
            self.swept = _shift(self.swept, di, dj)  # a new grid: `swept_at` reads the old one with the old anchor
            if keep and self._clustered is not None:  # its heights are held cells' only
                heights = self._clustered[1].copy()
                shift_held_in_place(heights, di, dj, held)
                self._clustered = (new, heights, self._clustered[2])
            else:
                self._boxes = None
        self.anchor, self._centred = new, True
        self._swept_view = (new, self.swept)

    def _scroll_keeps_boxes(self, di: int, dj: int, held: tuple[int, int, int, int]) -> bool:
        """Whether scrolling by (di, dj) cells leaves the boxes as they are: the
        boxes are of this window's clustering, everything the map holds is at
        least 2k+1 cells (k = ``close_cells``) inside both windows, so no cell
        leaves and the gap closing never meets an edge, and no cluster was cut
        on a tie (see `_pieces`). Then clustering the scrolled window would
        give the same boxes, and the scroll costs no clustering. ``held``: the
        held cells' bounds (`held_bounds`)."""
        if (self._boxes is None or self._clustered is None or self._clustered[0] != self.anchor
                or any(isinstance(k, tuple) for k in self._piece_cache)):
            return False
        i_lo, i_hi, j_lo, j_hi = held
        if i_lo < 0:
            return True
        m, n = 2 * max(self.params.close_cells, 1) + 1, self.n
        return all(lo >= m and hi < n - m and lo - d >= m and hi - d < n - m
                   for lo, hi, d in ((i_lo, i_hi, di), (j_lo, j_hi, dj)))

    # -- update ---------------------------------------------------------------
    def update(self, scan: Scan) -> None:
        """Add one scan's hits (the map must have been centred first)."""
        if not self._centred:
            self.recentre(scan.origin)
        self._sweep(scan)
        if scan.range_m.shape[0] == 0:
            return
        z_hit = scan.points[:, 2]
        horizontal = scan.range_m * np.cos(scan.elevation_rad)
        upper_range = _upper_beam_range(scan)
        upper_el = scan.elevation_rad + scan.resolution_rad
        in_top_row = upper_el > scan.elevation_max_rad + 1e-9
        upper_horizontal = upper_range * np.cos(upper_el)
        # The top is seen where the upper beam passed over the hit: it landed farther away (by more than the
        # range noise, `face_tolerance_m`), or on a roof no higher than this hit; or it missed while the column
        # was within its range. It is hidden where the upper beam lands on the same face higher up (or
        # nearer: something blocked it), and in the fan's top row.
        with np.errstate(invalid="ignore"):
            farther = upper_horizontal - horizontal
            z_upper_hit = scan.origin[2] + upper_range * np.sin(upper_el)
            tol = self.params.face_tolerance_m
            passed_over = np.isfinite(upper_range) & (
                (farther >= tol) | ((farther > -tol) & (z_upper_hit <= z_hit + 0.5 * horizontal * scan.resolution_rad)))
        # A miss by the upper beam proves the top only if that beam could
        # still reach the column within the sensor's range.
        reaches = horizontal / np.maximum(np.cos(upper_el), 1e-9) <= scan.max_range_m
        top_seen = ~in_top_row & (passed_over | (~np.isfinite(upper_range) & reaches))
        z_upper = scan.origin[2] + horizontal * np.tan(np.minimum(upper_el, 0.5 * math.pi - 1e-6))
        z_fan = scan.origin[2] + horizontal * math.tan(scan.elevation_max_rad)

        ie, jn = self.world_cell(scan.points[:, 0], scan.points[:, 1])
        # compiled: the ``np.maximum.at`` of each grid over the hits inside the window, and whether any changed
        if add_hits(self.hit_max, self.seen_top, self.sensor_top, ie, jn, self.anchor[0], self.anchor[1],
                    z_hit, top_seen, z_upper, z_fan):
            self._boxes = None

    def _sweep(self, scan: Scan) -> None:
        """Mark the cells the fan has looked across (`swept`): along each azimuth
        of the fan (at half its resolution; the fan is taken symmetric about
        the heading, as the range finder builds it), from the aircraft to one
        cell short of the nearest hit of that ray or the rays either side, at
        any elevation, or of the sensor's range (compiled:
        `planner._map_numba.sweep_fan`). A face continuing into cells never
        swept may be there; a swept cell with no hit is free at the aircraft's height."""
        res = 0.5 * scan.resolution_rad
        c = float(self.params.cell_m)
        sweep_fan(self.swept, self.anchor[0], self.anchor[1], c, float(scan.origin[0]), float(scan.origin[1]),
                  scan.heading_rad, scan.azimuth_min_rad, res, max(1, round(-2.0 * scan.azimuth_min_rad / res) + 1),
                  scan.azimuth_rad, scan.range_m * np.cos(scan.elevation_rad), 0.5 * c, float(scan.max_range_m))

    def swept_at(self, points: FloatArray) -> NDArray[np.bool_]:
        """Whether the fan has swept the cell under each point (..., 2+) (outside
        the window: no). The window's anchor and grid are read as one pair: the
        safety monitor asks from the guidance thread while the map may scroll."""
        anchor, swept = self._swept_view
        pts = np.asarray(points, dtype=float)
        i, j = self.world_cell(pts[..., 0], pts[..., 1])
        i, j = i - anchor[0], j - anchor[1]
        inside = (i >= 0) & (i < self.n) & (j >= 0) & (j < self.n)
        out = np.zeros(inside.shape, dtype=bool)
        out[inside] = swept[i[inside], j[inside]]
        return out

    def continued_into_unswept(self, boxes: Sequence[Box], max_m: float) -> list[Box]:
        """``boxes`` with each end of its length carried on, up to ``max_m``,
        over cells the fan has not swept (`swept`; outside the window counts
        as not swept): the range finder sees ±30° ahead, so a face the aircraft
        flies beside is held as the piece seen at a grazing angle, and the rest
        of it may stand in the cells no beam has crossed. A continuation stops
        at the first swept cell: where a beam passed, the face is not."""
        if max_m <= 0.0 or not boxes:
            return list(boxes)
        c = self.params.cell_m
        axes = self._continued_axes  # kept while the boxes are the last call's objects (the map did not change)
        if not (axes is not None and axes[0] == max_m and len(axes[1]) == len(boxes)
                and all(a is b for a, b in zip(axes[1], boxes, strict=True))):
            yaw = np.radians([b.yaw_deg for b in boxes])
            axes = (max_m, tuple(boxes), np.arange(0.5 * c, max_m + 1e-9, 0.5 * c),
                    np.array([b.center for b in boxes], dtype=float), np.column_stack((np.cos(yaw), np.sin(yaw))),
                    np.array([b.size[0] for b in boxes], dtype=float) / 2)
            self._continued_axes = axes
        _, _, steps, centre, u, half = axes
        (anchor_i, anchor_j), swept = self._swept_view  # one pair: see `swept_at`
        # compiled, every guidance step: the same points and cells as `swept_at` along each end's axis
        ahead, behind = (unswept_run(swept, anchor_i, anchor_j, float(c), centre, u, half, steps, sign)
                         for sign in (1.0, -1.0))
        out = []
        made: dict[tuple[Box, float, float], Box] = {}  # this call's continued boxes, for the next call
        last = self._continued
        for k, (b, a, r) in enumerate(zip(boxes, ahead.tolist(), behind.tolist(), strict=True)):
            if a == 0.0 and r == 0.0:
                out.append(b)
                continue
            key = (b, a, r)
            grown = last.get(key)
            if grown is None:  # a box carried on as far as in the last call is that call's box
                shift = 0.5 * (a - r)
                grown = Box((float(centre[k, 0] + shift * u[k, 0]), float(centre[k, 1] + shift * u[k, 1])),
                            (b.size[0] + a + r, b.size[1]), b.height, b.yaw_deg)
            made[key] = grown
            out.append(grown)
        self._continued = made
        return out

    # -- read -----------------------------------------------------------------
    def heights(self) -> FloatArray:
        """Column height per cell (0 = free), by the rule in the module docstring
        (compiled: `planner._map_numba.column_heights`, one pass, no temporaries)."""
        return column_heights(self.seen_top, self.hit_max, self.sensor_top, self.params.unseen_top == "hit")

    def cell_origin(self, i: int, j: int) -> tuple[float, float]:
        c = self.params.cell_m
        return (self.anchor[0] + i) * c, (self.anchor[1] + j) * c

    def boxes(self) -> list[Box]:
        """Boxes from the 8-connected clusters of occupied cells (cached until the map changes)."""
        if self._boxes is None:
            h = self.heights()
            last = self._clustered
            if last is not None and last[0] == self.anchor and np.array_equal(last[1], h):
                self._boxes = last[2]  # the cells changed, their heights did not: the same boxes
            else:
                clustered = self._cluster_boxes(h)
                self._boxes = [mb.box for mb in clustered]
                self._unseen_tops = frozenset(mb.box for mb in clustered if not mb.top_seen)
                self._seen_tops = {mb.box: mb.seen_top_m for mb in clustered if mb.seen_top_m > 0.0}
                self._clustered = (self.anchor, h, self._boxes)
        return list(self._boxes)

    def unseen_tops(self) -> frozenset[Box]:
        """The boxes of `boxes` whose height is the top of the sensor's view (no
        beam has passed over them yet): how tall they are is not known."""
        self.boxes()
        return self._unseen_tops

    def seen_tops(self) -> dict[Box, float]:
        """The highest top seen over each box of `boxes` that has one. A box held
        at the top of the sensor's view may still have cells whose top a beam
        passed over: a wall first seen from afar is held at the fan's top along
        most of its length and shows its top only where the aircraft came close
        (paper-2's cross wall: held 466 m, seen 312 m)."""
        self.boxes()
        return self._seen_tops

    def _cluster_boxes(self, heights: FloatArray | None = None) -> list[MapBox]:
        # Close one-cell gaps first: a yawed face seen at a grazing angle leaves
        # its hits in cells that do not touch, and a gap in the map is a gap
        # the flow will try to fly through. Closed cells take the height of
        # their tallest neighbour (compiled: `planner._map_numba`).
        grid = self.heights() if heights is None else heights
        k = max(self.params.close_cells, 1)
        h, labels, count, h0, h1 = close_and_label_region(grid, k)
        labelled, ends = cells_by_label(labels, count)  # by label, raster order within each
        labelled += np.array([h0, h1], dtype=np.int64)  # region -> window cells
        anchor = np.array(self.anchor, dtype=np.int64)
        cache: dict[bytes | tuple[tuple[int, int], bytes], list[_Piece]] = {}
        out: list[MapBox] = []
        start = 0
        clusters: list[NDArray[np.int64]] = []
        for end in ends.tolist():
            clusters.extend(_height_groups(labelled[start:end], grid, self.seen_top, k, self.params.split_height_m))
            start = end
        for cells in clusters:
            world = (cells + anchor).tobytes()
            key: bytes | tuple[tuple[int, int], bytes] = world
            pieces = self._piece_cache.get(world)
            if pieces is None:
                key = (self.anchor, world)
                pieces = self._piece_cache.get(key)
            if pieces is None:  # a cluster not seen as it is now: cut it, fit its rectangles
                ties: list[bool] = []
                pieces = self._cut(cells, anchor, ties)
                key = (self.anchor, world) if any(ties) else world
            cache[key] = pieces
            for piece, b in pieces:  # the seen top: where one was seen, it or the highest hit above it
                height, seen = piece_top(h, self.seen_top, self.hit_max, piece, anchor[0], anchor[1], h0, h1)
                out.append(MapBox(Box(b.center, b.size, height, b.yaw_deg), len(piece), seen >= height - 1e-6, seen))
        self._piece_cache = cache  # only the clusters of this map: memory stays O(clusters)
        return out

    def _cut(self, cells: NDArray[np.int64], anchor: NDArray[np.int64], ties: list[bool]) -> list[_Piece]:
        """The cluster's pieces (world cells) and their boxes, as `_pieces` cuts them:
        compiled (`planner._map_numba.split_pieces`) where the cell corners are
        integers, else `_pieces` (shapely). A cut with a cell on it (a tie) is
        noted in ``ties``."""
        if not self._exact_corners:
            return [(piece + anchor, _ring_box(ring, 1.0)) for piece, ring in self._pieces(cells, 0, ties)]
        p = self.params
        grouped, ends, rings, tied = split_pieces(cells, self.anchor[0], self.anchor[1], float(p.cell_m),
                                                  float(p.min_fill), int(p.max_split_depth), _TIE)
        ties.append(tied)
        world = grouped + anchor
        starts = [0, *ends[:-1].tolist()]
        return [(world[s:e], _ring_box(ring, 1.0)) for s, e, ring in zip(starts, ends.tolist(), rings, strict=True)]

    def _corners(self, cells: NDArray[np.int64]) -> FloatArray:
        """Every cell's four corners (world coordinates): the points its rectangle is fitted to."""
        return cell_corners(cells, self.anchor[0], self.anchor[1], float(self.params.cell_m))

    def _rectangle(self, cells: NDArray[np.int64]) -> tuple[FloatArray, float]:
        """The cells' minimum-area rectangle as GEOS (shapely) fits it: its closed 5-corner ring and its area.

        Compiled (`planner._map_numba.min_area_rectangle`, the same corners bit for bit) where the corners are
        integers, so the hull is exact; shapely where they are not."""
        corners = self._corners(cells)
        if self._exact_corners:
            ring = min_area_rectangle(corners)
            return ring, float(ring_area(ring))
        rect = MultiPoint(corners).minimum_rotated_rectangle
        return np.asarray(rect.exterior.coords), float(rect.area)

    def _pieces(self, cells: NDArray[np.int64], depth: int, ties: list[bool] | None = None
                ) -> list[tuple[NDArray[np.int64], FloatArray]]:
        """The cluster, or its connected pieces after cuts where it fills its
        rectangle poorly; each with its minimum-area rectangle.

        The rectangles are fitted in world coordinates, but a cut compares cell
        centres in window coordinates: where a cell lies on the cut within
        round-off, which side it goes depends on where the window is, and a
        True is appended to ``ties`` (the result may then be reused only at
        this window position)."""
        p = self.params
        ring, area = self._rectangle(cells)
        if (len(cells) <= 2 or depth >= p.max_split_depth or p.min_fill <= 0.0
                or len(cells) * p.cell_m**2 >= p.min_fill * area):
            return [(cells, ring)]
        xy = ring[:3]
        edge_a, edge_b = xy[1] - xy[0], xy[2] - xy[1]
        axis = edge_a if np.hypot(*edge_a) >= np.hypot(*edge_b) else edge_b
        axis = axis / np.hypot(*axis)
        along = (cells + 0.5) @ axis
        cut = 0.5 * (along.min() + along.max())
        if ties is not None:
            ties.append(bool(np.any(np.abs(along - cut) < _TIE)))
        out: list[tuple[NDArray[np.int64], FloatArray]] = []
        for side in (along < cut, along >= cut):
            part = cells[side]
            if len(part) == 0:
                continue
            for piece in connected_cells(part):
                out.extend(self._pieces(piece, depth + 1, ties))
        return out


_Piece = tuple[NDArray[np.int64], Box]  # a piece's world cells and its box (height 1: the map's heights change)
_TIE = 1e-6  # cells: a cell centre this close to a cut goes to a side decided by round-off


def _height_groups(cells: NDArray[np.int64], heights: FloatArray, seen_top: FloatArray, k: int, split_m: float
                   ) -> list[NDArray[np.int64]]:
    """A cluster (window ``cells``, occupied and closed), or its parts where
    occupied pieces joined only through closed cells differ in height and the
    lower ones show a ``seen_top``: the pieces in bands of tallest columns (a
    band: within ``split_m`` of its lowest), each band with the closed cells
    within ``k`` cells of it and of no other band, as its connected parts. A
    closed cell takes its tallest neighbour's height, and a box its tallest
    cell's: one cluster round a low roof and a tall wall beside it held the
    roof at the wall's height. Pieces that touch are one (a wall seen partly
    to its top and partly to the top of the view stays one wall), and so are
    pieces whose lower ones are held at the top of the fan's view (their top
    may be as tall as the rest: split, a tall wall seen along a grazing face
    left gaps the flow tried, and three `panelnav eval` flights timed out)."""
    column = heights[cells[:, 0], cells[:, 1]]
    occupied = column > 0.0
    if split_m <= 0.0 or occupied.all():
        return [cells]  # nearly every cluster: nothing closed in it
    if column.max() - column[occupied].min() <= split_m:
        return [cells]  # no two pieces' tops can differ by more: no labelling needed
    pieces = connected_cells(cells[occupied])
    tops = [float(heights[p[:, 0], p[:, 1]].max()) for p in pieces]
    if len(pieces) < 2 or max(tops) - min(tops) <= split_m:
        return [cells]
    bands: list[list[NDArray[np.int64]]] = []
    low = -math.inf
    for top, piece in sorted(zip(tops, pieces, strict=True), key=lambda tp: tp[0]):
        if top - low > split_m:
            bands.append([])
            low = top
        bands[-1].append(piece)
    if not all(seen_top[p[:, 0], p[:, 1]].max() > 0.0 for p in bands[0]):
        return [cells]  # the low part's top unseen: it may be as tall as the rest (one wall, held at the fan's top)
    banded = [np.vstack(band) for band in bands]
    closed = cells[~occupied]
    lo = cells.min(axis=0) - k
    owner = np.zeros(tuple(cells.max(axis=0) - lo + k + 1), dtype=np.int64)  # band number + 1 at its cells
    for b, band_cells in enumerate(banded):
        at = band_cells - lo
        owner[at[:, 0], at[:, 1]] = b + 1
    offsets = np.array([(x, y) for x in range(-k, k + 1) for y in range(-k, k + 1)])
    around = owner[(closed - lo)[:, None, 0] + offsets[:, 0], (closed - lo)[:, None, 1] + offsets[:, 1]]
    near = np.stack([(around == b + 1).any(axis=1) for b in range(len(bands))], axis=1)  # within k of band b
    out: list[NDArray[np.int64]] = []
    for b, band_cells in enumerate(banded):
        alone = near[:, b] & (near.sum(axis=1) == 1)
        for part in connected_cells(np.vstack((band_cells, closed[alone]))):
            out.append(part[np.lexsort((part[:, 1], part[:, 0]))])  # raster order, as every cluster's cells
    return out


def connected_cells(cells: NDArray[np.int64]) -> list[NDArray[np.int64]]:
    """8-connected components of a set of grid cells."""
    lo = cells.min(axis=0)
    grid = np.zeros(tuple(cells.max(axis=0) - lo + 1), dtype=bool)
    grid[cells[:, 0] - lo[0], cells[:, 1] - lo[1]] = True
    _, labels, count = close_and_label(grid.astype(float), 0)  # k = 0: labels only, numbered as scipy's
    index = labels[cells[:, 0] - lo[0], cells[:, 1] - lo[1]]
    return [cells[index == k] for k in range(1, count + 1)]


def rectangle_box(points: FloatArray | Polygon, height: float) -> Box:
    """The minimum-area rectangle around 2D points (or that rectangle itself),
    as a `Box` of that height."""
    rect = points if isinstance(points, Polygon) else MultiPoint(points).minimum_rotated_rectangle
    return _ring_box(np.asarray(rect.exterior.coords), height)


def _ring_box(ring: FloatArray, height: float) -> Box:
    """`rectangle_box` of a rectangle given as its closed ring of corners (first corner repeated)."""
    xy = ring[:4]
    edge_a, edge_b = xy[1] - xy[0], xy[2] - xy[1]
    la, lb = float(np.hypot(*edge_a)), float(np.hypot(*edge_b))
    length_edge = edge_a if la >= lb else edge_b
    yaw = math.degrees(math.atan2(length_edge[1], length_edge[0])) % 180.0
    centre = xy.mean(axis=0)
    return Box((float(centre[0]), float(centre[1])), (max(la, lb), min(la, lb)), height, yaw)


def _shift(grid: FloatArray, di: int, dj: int) -> FloatArray:
    """Content moved by (-di, -dj) cells; cells that come in are empty."""
    n = grid.shape[0]
    out = np.zeros_like(grid)
    if abs(di) >= n or abs(dj) >= n:
        return out
    src_i = slice(max(di, 0), n + min(di, 0))
    dst_i = slice(max(-di, 0), n + min(-di, 0))
    src_j = slice(max(dj, 0), n + min(dj, 0))
    dst_j = slice(max(-dj, 0), n + min(-dj, 0))
    out[dst_i, dst_j] = grid[src_i, src_j]
    return out


def shift_held_in_place(grid: NDArray[Any], di: int, dj: int, held: tuple[int, int, int, int]) -> None:
    """``grid``'s content moved by (-di, -dj) cells in place, the cells that come
    in emptied (`_shift` without a new grid), for a grid whose non-zero cells
    all lie within ``held`` (first row, last row, first column, last column;
    first row -1: none, as `held_bounds` gives them): only that block is
    moved and its old place emptied, so a scroll costs what the mapped
    obstacles cover, not the window (a 2,000 m map of 10 m cells is
    200 x 200; the whole grid moved cell by cell, compiled, took 52-160 us)."""
    i0, i1, j0, j1 = held
    if i0 < 0:
        return
    n0, n1 = grid.shape
    block = grid[i0:i1 + 1, j0:j1 + 1].copy()
    grid[i0:i1 + 1, j0:j1 + 1] = 0
    a0, b0 = i0 - di, j0 - dj  # where the block's first cell goes
    r0, r1 = max(a0, 0), min(a0 + block.shape[0], n0)
    c0, c1 = max(b0, 0), min(b0 + block.shape[1], n1)
    if r0 < r1 and c0 < c1:
        grid[r0:r1, c0:c1] = block[r0 - a0:r1 - a0, c0 - b0:c1 - b0]


def _upper_beam_range(scan: Scan) -> FloatArray:
    """For each hit, the range returned by the beam one resolution step above
    it at the same azimuth (inf when that beam returned nothing)."""
    res = scan.resolution_rad
    # beam indices on the fan's grid (offset from its first beam, so no two round alike)
    key_az = np.rint((scan.azimuth_rad - scan.azimuth_min_rad) / res).astype(np.int64)
    key_el = np.rint((scan.elevation_rad - scan.elevation_min_rad) / res).astype(np.int64)
    if key_az.size == 0:
        return np.empty(0)
    # sparse: one key per beam, memory O(hits) whatever the fan's geometry says;
    # of hits on one beam the last counts (as a dense grid written in order would)
    key = (key_az - key_az.min()) * (int(key_el.max() - key_el.min()) + 2) + (key_el - key_el.min())
    out = np.full(key.shape, math.inf)
    if key.size == 1 or bool(np.all(key[1:] > key[:-1])):
        # the hits in fan order, one per beam (a range finder's scan): the beam above a hit, if it returned,
        # is the next hit -- what the sorted lookup below finds, without the sort
        above = key[1:] == key[:-1] + 1
        out[:-1][above] = scan.range_m[1:][above]
        return out
    order = np.argsort(key, kind="stable")
    sorted_key, sorted_range = key[order], scan.range_m[order]
    above = np.searchsorted(sorted_key, key + 1, side="right") - 1
    found = (above >= 0) & (sorted_key[np.maximum(above, 0)] == key + 1)
    out[found] = sorted_range[above[found]]
    return out
