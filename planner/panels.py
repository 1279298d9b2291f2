"""Panels: the planar source sheets that model obstacle faces (paper Sec. 2.3).

A `Panels` value is a flat set of m convex quadrilaterals with their outward
normals, centres (the collocation points of the strength solve) and areas.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner.obstacles import Box, box_faces, expanded_mirrored_vertices, subdivide_quad

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Panels:
    """m planar panels.

    Attributes:
        vertices: (m, 4, 3) corners, counter-clockwise seen from outside.
        centres: (m, 3) area centroids (collocation points).
        normals: (m, 3) outward unit normals.
        areas: (m,) areas in m².
        owner: (m,) index of the obstacle each panel belongs to.
    """

    vertices: FloatArray
    centres: FloatArray
    normals: FloatArray
    areas: FloatArray
    owner: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.areas.shape[0])

    @classmethod
    def from_vertices(cls, vertices: FloatArray, owner: NDArray[np.int64] | None = None) -> Panels:
        """Build panels from (m, K, 3) planar convex polygons, K >= 3, ordered
        counter-clockwise seen from the side the normal should point to."""
        verts = np.ascontiguousarray(vertices, dtype=float)
        if verts.ndim != 3 or verts.shape[2] != 3 or verts.shape[1] < 3:
            raise ValueError(f"panel vertices must have shape (m, K>=3, 3), got {verts.shape}")
        # Fan triangles from vertex 0: their cross products give the normal,
        # the area and the area centroid of any convex polygon.
        a = verts[:, :1, :]
        b, c = verts[:, 1:-1, :], verts[:, 2:, :]
        cross = np.cross(b - a, c - a)
        tri_area = 0.5 * np.linalg.norm(cross, axis=2)
        areas = tri_area.sum(axis=1)
        normal_sum = cross.sum(axis=1)
        normals = normal_sum / np.linalg.norm(normal_sum, axis=1, keepdims=True)
        tri_centroid = (a + b + c) / 3.0
        centres = np.einsum("mt,mtk->mk", tri_area, tri_centroid) / areas[:, None]
        if owner is None:
            owner = np.zeros(len(areas), dtype=np.int64)
        return cls(verts, centres, normals, areas, np.asarray(owner, dtype=np.int64))

    @classmethod
    def empty(cls) -> Panels:
        return cls(
            np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
            np.zeros(0, dtype=np.int64),
        )


def panels_from_boxes(
    boxes: Sequence[Box], wingspan: float, subdivide: tuple[int, int] = (1, 1)
) -> Panels:
    """Expand, mirror and panel every box: 6 * k * l panels per box.

    ``subdivide = (k, l)`` splits each face k times along its horizontal edge
    (the length axis on top and bottom) and l times along the other edge.
    """
    if not boxes:
        return Panels.empty()
    return panels_from_faces(box_faces(expanded_mirrored_vertices(boxes, wingspan)), subdivide)


def panels_from_faces(faces: FloatArray, subdivide: tuple[int, int] = (1, 1)) -> Panels:
    """Panel the (n, 6, 4, 3) face rings of n box prisms (`planner.obstacles.box_faces`),
    k x l panels per face; split out of `panels_from_boxes` so a caller that
    already has the faces (`planner.panel_cache`) does not build them twice."""
    k, l = subdivide
    parts = subdivide_quad(faces, k, l) if (k, l) != (1, 1) else faces[:, :, None]
    owner = np.repeat(np.arange(faces.shape[0]), 6 * k * l)
    return Panels.from_vertices(parts.reshape(-1, 4, 3), owner)
