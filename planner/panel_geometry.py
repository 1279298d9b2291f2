"""The panels' frames and edge data, computed once per panel set and read by
both kernels (`planner._kernels_numba`, `planner._kernels_numpy`); the
formulas they evaluate are in `planner.panel_integrals`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CELL_FIELDS", "FACE_COLUMNS", "FACE_FIRST", "FAR_FACTOR", "FaceGrid", "FloatArray", "PanelGeometry",
           "face_cells"]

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


FACE_COLUMNS = 18  # origin, e1, e2, normal, du, dv, k, l, first panel, far2
FACE_FIRST = 16  # the column of the face's first panel
CELL_FIELDS = 15  # origin (3), e1 (3), e2 (3), normal (3), du, dv, far2


@dataclass(frozen=True)
class FaceGrid:
    """Rectangular faces, each split into a k x l grid of rectangular panels.

    Why: the panels of a subdivided face share their vertices and edges, and a
    rectangle's edge integrals come in opposite pairs, so the compiled grid
    kernel (`planner._kernels_numba`) evaluates each vertex distance and each
    edge once per target point and subtracts opposite edges' logarithms in one
    log1p: the same closed forms as `PanelGeometry`, exact, with fewer
    transcendental calls. ``table`` has one row per face: origin (the face's
    vertex 0), unit e1 (towards vertex 1), e2, the outward normal, the cell
    sizes du, dv, the counts k, l, the index of the face's first panel, and
    the cells' squared far distance (`FAR_FACTOR` diameters). Cell (i, j) is
    panel ``first + i * l + j``, the order of `planner.obstacles.subdivide_quad`.
    """

    table: FloatArray  # (faces, FACE_COLUMNS)
    k: int
    l: int
    cells: FloatArray  # (CELL_FIELDS, panels), see `face_cells`

    @property
    def size(self) -> int:
        """Number of panels."""
        return int(self.table.shape[0]) * self.k * self.l

    @classmethod
    def from_faces(cls, faces: FloatArray, k: int, l: int) -> FaceGrid:
        """Faces (nf, 4, 3), counter-clockwise seen from outside, rectangles.

        Raises ValueError when a face is not a rectangle to 1e-9 (the kernel
        assumes e1 ⟂ e2); callers then use the per-panel kernel."""
        f = np.asarray(faces, dtype=float).reshape(-1, 4, 3)
        origin = f[:, 0]
        side1 = f[:, 1] - origin
        side2 = f[:, 3] - origin
        len1 = _row_norm(side1)
        len2 = _row_norm(side2)
        e1 = side1 / len1[:, None]
        normal = _cross(side1, side2)
        normal /= _row_norm(normal)[:, None]
        e2 = _cross(normal, e1)
        skew = np.abs(np.einsum("ij,ij->i", e1, side2)) / len2
        closure = _row_norm(f[:, 2] - (f[:, 1] + side2)) / np.maximum(len1, len2)
        if f.shape[0] and (skew.max() > 1e-9 or closure.max() > 1e-9):
            raise ValueError("faces are not rectangles")
        du = len1 / k
        dv = len2 / l
        far2 = (FAR_FACTOR * np.hypot(du, dv)) ** 2
        first = np.arange(f.shape[0], dtype=float) * (k * l)
        ones = np.ones(f.shape[0])
        table = np.ascontiguousarray(np.column_stack((origin, e1, e2, normal, du, dv, k * ones, l * ones, first,
                                                      far2)), dtype=np.float64)
        return cls(table, int(k), int(l), face_cells(table, int(k), int(l)))


def _row_norm(a: FloatArray) -> FloatArray:
    """Euclidean norm of each row (np.linalg.norm's argument handling costs more
    than the arithmetic for a few faces)."""
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product of (n, 3) arrays; np.cross costs ~40 µs of axis
    handling per call, more than a small map's whole panel matrix."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out



def face_cells(t: FloatArray, k: int, l: int) -> FloatArray:
    """The panels of a face table (`FaceGrid.table`) as columns, (CELL_FIELDS,
    m): each panel's corner (origin + i du e1 + j dv e2), its face's e1, e2,
    normal, the sizes du, dv and far2; one contiguous row per field, so the
    compiled pass over the panels of one target point streams every field and
    runs several panels per vector instruction (`planner._kernels_numba`)."""
    i, j = np.meshgrid(np.arange(k), np.arange(l), indexing="ij")
    i = i.reshape(-1).astype(float)
    j = j.reshape(-1).astype(float)
    du, dv = t[:, 12:13], t[:, 13:14]
    cells = np.empty((CELL_FIELDS, t.shape[0], k * l))
    for c in range(3):
        cells[c] = t[:, c:c + 1] + (i[None, :] * du) * t[:, 3 + c:4 + c] + (j[None, :] * dv) * t[:, 6 + c:7 + c]
    for c in range(3, 12):
        cells[c] = t[:, c:c + 1]
    cells[12] = du
    cells[13] = dv
    cells[14] = t[:, 17:18]
    return np.ascontiguousarray(cells.reshape(CELL_FIELDS, -1))
