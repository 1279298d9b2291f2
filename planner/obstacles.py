"""Box obstacles, their expansion by the wingspan (paper Sec. 3.1, Eq. 23) and
their extension through the ground plane (Sec. 3.2).

A detected obstacle is a rectangular prism standing on the ground. Before it
enters the potential field it is

1. expanded: every vertex A moves to A' = A + b (v/|v| + w/|w| + z/|z|), with
   v, w, z the vectors from A's three neighbours to A (Eq. 23). For a box the
   three unit vectors are orthonormal, so every face moves out by exactly b;
2. mirrored below ground: the prism is extended downward so that it spans
   -(h + b) ... h + b, which keeps the flow from leading the aircraft
   "under" an obstacle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from bridge.messages import BoxSpec
from planner.errors import DegenerateGeometryError

FloatArray = NDArray[np.float64]

# Vertex order of a box: bottom ring 0..3 then top ring 4..7, both
# counter-clockwise seen from above, starting at the (-length/2, -width/2)
# corner of the box frame.
_BOX_NEIGHBOURS: tuple[tuple[int, int, int], ...] = tuple(
    ((i + 1) % 4, (i + 3) % 4, i + 4) for i in range(4)
) + tuple((4 + (i + 1) % 4, 4 + (i + 3) % 4, i) for i in range(4))

# Faces as vertex rings, counter-clockwise seen from outside (right-hand rule
# gives the outward normal). The first edge of each ring is horizontal, so the
# first subdivision count runs along it and the second runs up the face (or
# across the width for top and bottom).
_BOX_FACES: tuple[tuple[int, int, int, int], ...] = (
    (4, 5, 6, 7),  # top      (+Up)
    (0, 3, 2, 1),  # bottom   (-Up)
    (0, 1, 5, 4),  # side     (-width axis)
    (1, 2, 6, 5),  # side     (+length axis)
    (2, 3, 7, 6),  # side     (+width axis)
    (3, 0, 4, 7),  # side     (-length axis)
)


def _pair(value: Sequence[float] | FloatArray, name: str) -> tuple[float, float]:
    if type(value) is tuple and len(value) == 2:  # the common case (the map builds thousands a flight): no array
        try:
            a, b = float(value[0]), float(value[1])
        except (TypeError, ValueError):
            pass
        else:
            if math.isfinite(a) and math.isfinite(b):
                return a, b
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise DegenerateGeometryError(f"Box.{name} must be two finite numbers, got {value!r}")
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class Box:
    """A rectangular obstacle standing on the ground (local ENU, metres).

    Args:
        center: footprint centre (east, north).
        size: (length, width); length runs along the yaw axis.
        height: top of the box above ground.
        yaw_deg: angle of the length axis, degrees counter-clockwise from
            East (right-handed about Up).
    """

    center: tuple[float, float]
    size: tuple[float, float]
    height: float
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _pair(self.center, "center"))
        size = _pair(self.size, "size")
        if min(size) <= 0.0:
            raise DegenerateGeometryError(f"Box.size must be positive, got {size}")
        object.__setattr__(self, "size", size)
        height = float(self.height)
        if not math.isfinite(height) or height <= 0.0:
            raise DegenerateGeometryError(f"Box.height must be positive, got {self.height!r}")
        object.__setattr__(self, "height", height)
        yaw = float(self.yaw_deg)
        if not math.isfinite(yaw):
            raise DegenerateGeometryError(f"Box.yaw_deg must be finite, got {self.yaw_deg!r}")
        object.__setattr__(self, "yaw_deg", yaw)

    def vertices(self) -> FloatArray:
        """The 8 corners, shape (8, 3): bottom ring at 0 then top ring at height."""
        return _prism_vertices(self.center, self.size, self.yaw_deg, 0.0, self.height)

    def contains(self, points: Sequence[Sequence[float]] | FloatArray, margin: float = 0.0) -> NDArray[np.bool_]:
        """True for points inside the box grown by ``margin`` on every face
        (the ground face included, so points below ground are outside)."""
        local = self.to_local(points)
        half_l, half_w = self.size[0] / 2 + margin, self.size[1] / 2 + margin
        return (
            (np.abs(local[:, 0]) < half_l)
            & (np.abs(local[:, 1]) < half_w)
            & (local[:, 2] > -margin)
            & (local[:, 2] < self.height + margin)
        )

    def to_local(self, points: Sequence[Sequence[float]] | FloatArray) -> FloatArray:
        """ENU points (N, 3) in the box frame: x along length, y along width,
        z up, origin at the footprint centre on the ground."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        c, s = _cos_sin(self.yaw_deg)
        de = pts[:, 0] - self.center[0]
        dn = pts[:, 1] - self.center[1]
        return np.column_stack((c * de + s * dn, -s * de + c * dn, pts[:, 2]))

    def distance(self, points: Sequence[Sequence[float]] | FloatArray) -> FloatArray:
        """Euclidean distance from each point to the box (0 inside), shape (N,)."""
        local = self.to_local(points)
        half = np.array([self.size[0] / 2, self.size[1] / 2, self.height / 2])
        q = np.abs(local - np.array([0.0, 0.0, self.height / 2])) - half
        return np.linalg.norm(np.maximum(q, 0.0), axis=1)


def _cos_sin(yaw_deg: float) -> tuple[float, float]:
    yaw = math.radians(yaw_deg)
    return math.cos(yaw), math.sin(yaw)


def _prism_vertices(
    center: tuple[float, float], size: tuple[float, float], yaw_deg: float, z0: float, z1: float
) -> FloatArray:
    c, s = _cos_sin(yaw_deg)
    half_l, half_w = size[0] / 2, size[1] / 2
    ring = np.array([[-half_l, -half_w], [half_l, -half_w], [half_l, half_w], [-half_l, half_w]])
    east = center[0] + c * ring[:, 0] - s * ring[:, 1]
    north = center[1] + s * ring[:, 0] + c * ring[:, 1]
    bottom = np.column_stack((east, north, np.full(4, z0)))
    top = np.column_stack((east, north, np.full(4, z1)))
    return np.vstack((bottom, top))


def expand_vertices(
    vertices: FloatArray, neighbours: Sequence[Sequence[int]], wingspan: float
) -> FloatArray:
    """Paper Eq. 23: A' = A + b (v/|v| + w/|w| + z/|z|) for every vertex A.

    ``vertices`` is (..., V, 3), any number of prisms at once; ``neighbours[i]``
    lists the three vertices joined to vertex i by an edge; v, w, z point from
    those neighbours to A.
    """
    verts = np.asarray(vertices, dtype=float)
    towards = verts[..., :, None, :] - verts[..., np.asarray(neighbours), :]  # (..., V, 3, 3)
    unit = towards / np.linalg.norm(towards, axis=-1, keepdims=True)
    return verts + wingspan * unit.sum(axis=-2)


def box_spec(box: Box) -> BoxSpec:
    """``box`` in its bus form (the planner's `KnownBoxes`)."""
    return BoxSpec(list(box.center), list(box.size), box.height, box.yaw_deg)


def box_from_spec(spec: BoxSpec) -> Box:
    """A box received on the bus.

    Raises:
        DegenerateGeometryError: not a box (the message's own bounds make this rare).
    """
    return Box(tuple(spec.center_m), tuple(spec.size_m), spec.height_m, spec.yaw_deg)


def boxes_vertices(boxes: Sequence[Box]) -> FloatArray:
    """Corners of many boxes at once, shape (n, 8, 3), in `Box.vertices` order."""
    centre = np.array([b.center for b in boxes], dtype=float)
    size = np.array([b.size for b in boxes], dtype=float)
    yaw = np.radians([b.yaw_deg for b in boxes])
    height = np.array([b.height for b in boxes], dtype=float)
    ring = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    lx, ly = ring[None, :, 0] * size[:, :1], ring[None, :, 1] * size[:, 1:]  # (n, 4)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    east = centre[:, :1] + c * lx - s * ly
    north = centre[:, 1:] + s * lx + c * ly
    out = np.empty((len(boxes), 8, 3))
    out[:, :4, 0] = out[:, 4:, 0] = east
    out[:, :4, 1] = out[:, 4:, 1] = north
    out[:, :4, 2] = 0.0
    out[:, 4:, 2] = height[:, None]
    return out


def expanded_mirrored_vertices(boxes: Box | Sequence[Box], wingspan: float) -> FloatArray:
    """Boxes expanded by ``wingspan`` (Eq. 23) and extended below ground to
    prisms from -(h + b) to h + b (Sec. 3.2). Shape (8, 3) for one box,
    (n, 8, 3) for a sequence."""
    single = isinstance(boxes, Box)
    verts = boxes_vertices([boxes] if single else boxes)
    expanded = expand_vertices(verts, _BOX_NEIGHBOURS, wingspan)
    expanded[:, :4, 2] = -expanded[:, 4:, 2]
    return expanded[0] if single else expanded


def box_faces(vertices: FloatArray) -> FloatArray:
    """The six faces of box-shaped prisms as vertex rings: (..., 8, 3) ->
    (..., 6, 4, 3), each counter-clockwise seen from outside."""
    return np.asarray(vertices, dtype=float)[..., np.array(_BOX_FACES), :]


def subdivide_quad(quad: FloatArray, k: int, l: int) -> FloatArray:
    """Split planar parallelograms (..., 4, 3) into k x l parallelograms each,
    shape (..., k*l, 4, 3), keeping the vertex orientation. k runs along the
    first edge (v0 -> v1), l along the last (v0 -> v3)."""
    if k < 1 or l < 1:
        raise ValueError(f"subdivision counts must be >= 1, got {(k, l)}")
    quad = np.asarray(quad, dtype=float)
    v0, v1, v3 = quad[..., 0:1, :], quad[..., 1:2, :], quad[..., 3:4, :]
    du, dv = (v1 - v0) / k, (v3 - v0) / l
    i, j = np.meshgrid(np.arange(k), np.arange(l), indexing="ij")
    corner = v0 + i.reshape(-1, 1) * du + j.reshape(-1, 1) * dv  # (..., k*l, 3)
    return np.stack((corner, corner + du, corner + du + dv, corner + dv), axis=-2)
