"""The panels' frames and edge data, computed once per panel set and read by
both kernels (`planner._kernels_numba`, `planner._kernels_numpy`); the
formulas they evaluate are in `planner.panel_integrals`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["FAR_FACTOR", "FloatArray", "PanelGeometry"]

FloatArray = NDArray[np.float64]

FAR_FACTOR = 4.0  # beyond this many panel diameters the solid angle uses the triangle fan


@dataclass(frozen=True)
class PanelGeometry:
    """Per-panel frames and edge data, computed once per panel set.

    All arrays are C-contiguous float64; K is the number of vertices per panel.
    ``vx, vy`` are the vertices in the panel frame, ordered counter-clockwise
    about ``normal``; ``tx, ty`` the unit edge tangents and ``mx, my`` the
    outward in-plane edge normals in that frame; ``s`` the edge lengths.
    """

    origin: FloatArray  # (m, 3)
    e1: FloatArray  # (m, 3)
    e2: FloatArray  # (m, 3)
    normal: FloatArray  # (m, 3)
    vx: FloatArray  # (m, K)
    vy: FloatArray
    tx: FloatArray
    ty: FloatArray
    mx: FloatArray
    my: FloatArray
    s: FloatArray
    centroid: FloatArray  # (m, 3)
    far2: FloatArray  # (m,) squared distance beyond which the triangle fan is used
    tri2: FloatArray  # (m, K-2) twice the signed area of fan triangle (v0, v_i, v_i+1)
    table: FloatArray  # (m, 17 + 8K - 2) all of the above packed per panel, for the compiled kernel

    @property
    def size(self) -> int:
        return int(self.origin.shape[0])

    @classmethod
    def from_panels(cls, vertices: FloatArray, normals: FloatArray) -> PanelGeometry:
        verts = np.asarray(vertices, dtype=float)
        n = np.asarray(normals, dtype=float)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        origin = verts[:, 0, :]
        first_edge = verts[:, 1, :] - origin
        e1 = first_edge - np.sum(first_edge * n, axis=1, keepdims=True) * n
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(n, e1)
        rel = verts - origin[:, None, :]
        vx = np.einsum("mkc,mc->mk", rel, e1)
        vy = np.einsum("mkc,mc->mk", rel, e2)
        # Shoelace: make every ring counter-clockwise about its normal.
        signed_area = 0.5 * np.sum(vx * np.roll(vy, -1, axis=1) - np.roll(vx, -1, axis=1) * vy, axis=1)
        flip = signed_area < 0
        vx[flip] = vx[flip, ::-1]
        vy[flip] = vy[flip, ::-1]
        ex = np.roll(vx, -1, axis=1) - vx
        ey = np.roll(vy, -1, axis=1) - vy
        s = np.hypot(ex, ey)
        tx, ty = ex / s, ey / s
        mx, my = ty, -tx  # right of the tangent = outside of a counter-clockwise ring
        centroid = verts.mean(axis=1)
        diameter = np.max(np.linalg.norm(verts - centroid[:, None, :], axis=2), axis=1) * 2.0
        far2 = (FAR_FACTOR * diameter) ** 2
        ux, uy = vx[:, 1:-1] - vx[:, :1], vy[:, 1:-1] - vy[:, :1]
        wx, wy = vx[:, 2:] - vx[:, :1], vy[:, 2:] - vy[:, :1]
        tri2 = ux * wy - uy * wx
        arrays = [np.ascontiguousarray(a, dtype=np.float64)
                  for a in (origin, e1, e2, n, vx, vy, tx, ty, mx, my, s, centroid, far2, tri2)]
        # One row per panel: frame (origin, e1, e2, n, centroid, far2, K: 17
        # numbers), then per vertex/edge (vx, vy, tx, ty, mx, my, s), then the
        # fan's doubled areas. One argument and one streamed row per panel
        # for the compiled kernel instead of fourteen arrays.
        per_edge = np.stack(arrays[4:11], axis=2).reshape(len(origin), 7 * verts.shape[1])
        k_col = np.full((len(origin), 1), float(verts.shape[1]))
        table = np.hstack((*arrays[:4], centroid, far2[:, None], k_col, per_edge, tri2))
        return cls(*arrays, np.ascontiguousarray(table))
