"""The panel matrix P of a box set, its solve, and their reuse between solves.

Why: P_ij = n_i · grad phi'_j(c_i) depends only on the panels, not on the
leg, the goal or the sink strength, and it is most of a solve's cost. The
planner re-solves the same boxes at a second α (`planner.mission`), and in
flight the map changes one box at a time. A `PanelMatrixCache` keeps the last
box set's `PanelSystem`:

- the same box set again: P and its LU factorisation are reused, only the
  right-hand side (W, A) is new;
- boxes added, removed or changed: the P blocks between unchanged boxes are
  copied (they are the same numbers: the same geometry through the same
  kernel) and only the rows and columns of the new boxes are computed.

Memory is bounded: one box set (one m x m matrix and its factors). A cache
may be shared between threads (a lock guards the last system and each
system's lazy factorisation), though one solving thread per planner is the
intended use.

Solving: below `ITERATIVE_MIN_PANELS` unknowns a dense LU (scipy), with the
reciprocal condition number checked (dgecon) so overlapping or coincident
panels raise `SingularPanelMatrixError`. From there on the O(m³) LU costs
more than the O(m²) matrix; GMRES with a block-Jacobi preconditioner (each
box's own block inverted) converges in a few tens of matrix products to a
true relative residual of `ITERATIVE_RTOL`, checked after the iteration. A
singular P can still let GMRES converge (a right-hand side in its range), so
the LU path and its rcond check decide whenever two panels coincide, the
iteration does not converge, or its Hessenberg matrix is as ill-conditioned
as ``min_rcond`` refuses.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from planner.errors import SingularPanelMatrixError
from planner.obstacles import Box, box_faces, expanded_mirrored_vertices
from planner.panel_geometry import FACE_FIRST, FaceGrid, FloatArray, PanelGeometry
from planner.panel_integrals import default_backend, normal_derivative_matrix
from planner.panels import Panels, panels_from_faces

__all__ = ["ITERATIVE_MIN_PANELS", "ITERATIVE_RTOL", "PanelMatrixCache", "PanelSystem", "build_system"]

ITERATIVE_MIN_PANELS = 1200  # measured: LU of 540 unknowns ~10 ms, of 2,700 ~230 ms (+60 ms dgecon)
ITERATIVE_RTOL = 1e-13  # relative residual the iteration runs to; accepted if the true one is <= 1e-12
_ACCEPT_RTOL = 1e-12
_MAX_ITERATIONS = 150
_SINGLE_THREAD_MIN, _SINGLE_THREAD_MAX = 1, 1200  # LAPACK on one thread for this many unknowns


_blas: object | None = None


@contextlib.contextmanager
def _one_blas_thread(m: int, force: bool = False) -> Iterator[None]:
    """BLAS/LAPACK on one thread for small systems (or always, ``force``). Why:
    on this 2-core machine shared with other work, OpenBLAS's two threads
    waited on each other: a 300 x 300 LU took 150 ms instead of 0.9 ms on one
    thread, the 19 GMRES products of 2,700 unknowns 1.8 s instead of 0.28 s, and
    even a 6 x 6 lu_solve 4.8 ms (measured). Without threadpoolctl nothing is
    limited."""
    global _blas
    if not (force or _SINGLE_THREAD_MIN <= m < _SINGLE_THREAD_MAX):
        yield
        return
    if _blas is None:
        try:
            import threadpoolctl
        except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
            _blas = False
        else:
            _blas = threadpoolctl.ThreadpoolController().select(user_api="blas")
    if _blas is False:
        yield
        return
    with _blas.limit(limits=1):  # type: ignore[attr-defined]
        yield


@dataclass
class PanelSystem:
    """One box set's panels, face grid, P and (once needed) its factorisation.

    ``faces`` is None when the compiled rectangle kernel is not used (numpy
    backend, or faces that are not rectangles); P then comes from the
    per-panel kernel."""

    tag: tuple
    keys: tuple[bytes, ...]
    panels: Panels
    faces: FaceGrid | None
    P: FloatArray
    lu: tuple[FloatArray, NDArray[np.int32]] | None = field(default=None, repr=False)
    rcond: float | None = None
    iterations: int = 0  # GMRES iterations of the last iterative solve (0: LU)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def solve(self, rhs: FloatArray, min_rcond: float) -> FloatArray:
        """Y with P Y = rhs, (m, q).

        Raises SingularPanelMatrixError when P is numerically singular."""
        with self._lock:
            return self._solve(rhs, min_rcond)

    def _solve(self, rhs: FloatArray, min_rcond: float) -> FloatArray:
        m = self.P.shape[0]
        if (self.lu is None and m >= ITERATIVE_MIN_PANELS and self.faces is not None
                and not _coincident_panels(self.panels)):
            with _one_blas_thread(m, force=True):  # the products are `_row_product`'s; BLAS's two threads waited
                y = self._iterative(rhs, min_rcond)
            if y is not None:
                return y
        with _one_blas_thread(m):
            if self.lu is None:
                lu, piv = scipy.linalg.lu_factor(self.P)
                self.rcond = float(scipy.linalg.lapack.dgecon(lu, np.linalg.norm(self.P, 1), norm="1")[0])
                self.lu = (lu, piv)
            assert self.rcond is not None
            if not self.rcond >= min_rcond:
                raise SingularPanelMatrixError(
                    f"influence matrix P is singular (rcond {self.rcond:.3g} < {min_rcond:g});"
                    " obstacles overlap or panels coincide",
                    rcond=self.rcond,
                )
            self.iterations = 0
            return scipy.linalg.lu_solve(self.lu, rhs)

    def _iterative(self, rhs: FloatArray, min_rcond: float) -> FloatArray | None:
        """Right block-Jacobi preconditioned GMRES, all right-hand sides in lockstep
        (one matrix product serves them all); None when it does not converge or
        the Krylov projection is as ill-conditioned as ``min_rcond`` refuses."""
        assert self.faces is not None
        size = 6 * self.faces.k * self.faces.l  # panels per box, contiguous by owner
        nb = self.P.shape[0] // size
        idx = np.arange(nb)
        blocks = self.P.reshape(nb, size, nb, size)[idx, :, idx, :]
        try:
            inv = np.linalg.inv(blocks)
        except np.linalg.LinAlgError:
            return None

        def precondition(v: FloatArray) -> FloatArray:  # rows are vectors: (q, m); batched BLAS, not einsum's loop
            return np.matmul(inv, v.reshape(v.shape[0], nb, size, 1)).reshape(v.shape)

        product = _row_product(self.P, rhs.shape[1])
        y, iterations, rcond_h = _gmres(product, precondition, np.ascontiguousarray(rhs.T), ITERATIVE_RTOL,
                                        _MAX_ITERATIONS)
        if y is None or not rcond_h >= min_rcond:
            return None
        residual = np.linalg.norm(rhs.T - product(y), axis=1) / np.linalg.norm(rhs, axis=0)
        y = y.T
        if not np.all(residual <= _ACCEPT_RTOL):
            return None
        self.iterations = iterations
        return y


def _row_product(A: FloatArray, q: int) -> Callable[[FloatArray], FloatArray]:
    """``V -> V @ A.T`` for q rows V: the compiled two-row product where it
    serves (`planner._kernels_numba.pair_times_transpose`; the iterative path
    runs only for a system with a face grid, which only the compiled kernels
    build), else BLAS (measured 2-3x faster than ``A @ V`` with V (n, 2), which
    OpenBLAS runs as a narrow GEMM)."""
    if q == 2:
        from planner import _kernels_numba as kn

        A = np.ascontiguousarray(A)
        return lambda V: kn.pair_times_transpose(np.ascontiguousarray(V), A)
    AT = A.T
    return lambda V: V @ AT


def _gmres(product: Callable[[FloatArray], FloatArray], precondition: Callable[[FloatArray], FloatArray],
           B: FloatArray, rtol: float, max_iterations: int) -> tuple[FloatArray | None, int, float]:
    """GMRES on A M⁻¹ u = b, x = M⁻¹ u, for every row b of B (q, n) at once:
    one product with A serves them all (``product(V)`` = V @ A.T, `_row_product`);
    classical Gram-Schmidt twice. Returns (X (q, n), iterations, the smallest
    reciprocal 2-norm condition number of the Hessenberg matrices), or X None
    if the estimated residual of some row is still above ``rtol``."""
    q, n = B.shape
    beta = np.linalg.norm(B, axis=1)
    if np.any(beta == 0.0):
        return None, 0, 0.0
    V = np.zeros((max_iterations + 1, q, n))
    H = np.zeros((q, max_iterations + 1, max_iterations))
    V[0] = B / beta[:, None]
    for j in range(max_iterations):
        w = product(precondition(V[j]))
        for _ in range(2):
            h = np.einsum("kqn,qn->qk", V[: j + 1], w)
            w -= np.einsum("kqn,qk->qn", V[: j + 1], h)
            H[:, : j + 1, j] += h
        hn = np.linalg.norm(w, axis=1)
        H[:, j + 1, j] = hn
        V[j + 1] = w / np.where(hn > 0.0, hn, 1.0)[:, None]
        coefficients = []
        done = True
        for c in range(q):
            e1 = np.zeros(j + 2)
            e1[0] = beta[c]
            yc = np.linalg.lstsq(H[c, : j + 2, : j + 1], e1, rcond=None)[0]
            res = np.linalg.norm(H[c, : j + 2, : j + 1] @ yc - e1) / beta[c]
            done = done and bool(res <= rtol or hn[c] == 0.0)
            coefficients.append(yc)
        if done:
            u = np.stack([coefficients[c] @ V[: j + 1, c, :] for c in range(q)])
            sv = [np.linalg.svd(H[c, : j + 2, : j + 1], compute_uv=False) for c in range(q)]
            return precondition(u), j + 1, float(min(v[-1] / v[0] for v in sv))
    return None, max_iterations, 0.0


def _coincident_panels(panels: Panels) -> bool:
    """Two panels with the same centre (to 1e-6 of the smallest panel's size):
    P is singular, and GMRES may still converge for a right-hand side in its
    range, so such a system goes to the LU path and its rcond check."""
    from scipy.spatial import cKDTree

    radius = 1e-6 * float(np.sqrt(panels.areas.min()))
    return bool(cKDTree(panels.centres).query_pairs(radius))


def _box_keys(vertices: FloatArray) -> tuple[bytes, ...]:
    return tuple(v.tobytes() for v in vertices)


def _panel_index(boxes: NDArray[np.int64], size: int) -> NDArray[np.int64]:
    """Panel indices of the given boxes (each box's panels are contiguous)."""
    return (boxes[:, None] * size + np.arange(size)[None, :]).reshape(-1)


def _kept_boxes(keys: tuple[bytes, ...], previous: PanelSystem | None, tag: tuple) -> tuple[list[int], list[int]]:
    """(indices in ``keys``, indices in ``previous``) of the boxes both share,
    each previous box matched at most once; none unless ``previous`` has a face
    grid built with the same ``tag``."""
    kept_new: list[int] = []
    kept_old: list[int] = []
    if previous is not None and previous.tag == tag and previous.faces is not None:
        old_at: dict[bytes, list[int]] = {}
        for index, key in enumerate(previous.keys):
            old_at.setdefault(key, []).append(index)
        for index, key in enumerate(keys):
            if old_at.get(key):
                kept_new.append(index)
                kept_old.append(old_at[key].pop(0))
    return kept_new, kept_old


def _geometry(vertices: FloatArray, subdivide: tuple[int, int], grid: bool) -> tuple[Panels, FaceGrid | None]:
    """The panels of the expanded, mirrored box prisms ``vertices`` and (with
    ``grid``, when every face is a rectangle) their face grid."""
    k, l = subdivide
    faces = box_faces(vertices)
    panels = panels_from_faces(faces, subdivide)
    if not grid:
        return panels, None
    try:
        return panels, FaceGrid.from_faces(faces.reshape(-1, 4, 3), k, l)
    except ValueError:
        return panels, None


def _geometry_reusing(vertices: FloatArray, subdivide: tuple[int, int], previous: PanelSystem,
                      kept: tuple[list[int], list[int]], fresh: NDArray[np.int64]) -> tuple[Panels, FaceGrid] | None:
    """`_geometry` with the rows of the boxes ``previous`` already has copied
    from it (``kept``: their indices now and there, `_kept_boxes`), and only
    the ``fresh`` boxes' computed; None when one of those has a face that is
    not a rectangle. Why: in flight a map update changes one box
    of several, and the panels and face grid of all of them cost more than that
    box's rows of P. A box's rows depend on its own vertices only, so the copy
    is the same numbers (tested against a build from scratch)."""
    assert previous.faces is not None
    k, l = subdivide
    n = vertices.shape[0]
    size = 6 * k * l
    kept_new, kept_old = (np.asarray(b, dtype=np.int64) for b in kept)
    new_idx, old_idx = _panel_index(kept_new, size), _panel_index(kept_old, size)
    old_p, old_g = previous.panels, previous.faces
    m = n * size
    arrays = (np.empty((m, 4, 3)), np.empty((m, 3)), np.empty((m, 3)), np.empty(m))
    table = np.empty((6 * n, old_g.table.shape[1]))
    cells = np.empty((old_g.cells.shape[0], m))
    for out, src in zip(arrays, (old_p.vertices, old_p.centres, old_p.normals, old_p.areas), strict=True):
        out[new_idx] = src[old_idx]
    table[_panel_index(kept_new, 6)] = old_g.table[_panel_index(kept_old, 6)]
    cells[:, new_idx] = old_g.cells[:, old_idx]
    if fresh.size:
        panels_f, grid_f = _geometry(vertices[fresh], subdivide, True)
        if grid_f is None:
            return None
        fresh_idx = _panel_index(fresh, size)
        for out, src in zip(arrays, (panels_f.vertices, panels_f.centres, panels_f.normals, panels_f.areas),
                            strict=True):
            out[fresh_idx] = src
        table[_panel_index(fresh, 6)] = grid_f.table
        cells[:, fresh_idx] = grid_f.cells
    table[:, FACE_FIRST] = np.arange(6 * n, dtype=float) * (k * l)  # each face's first panel, in the new order
    return Panels(*arrays, np.repeat(np.arange(n), size)), FaceGrid(table, int(k), int(l), cells)


def build_system(boxes: Sequence[Box], wingspan: float, subdivide: tuple[int, int],
                 previous: PanelSystem | None = None) -> tuple[PanelSystem, str]:
    """The `PanelSystem` of ``boxes``, reusing what ``previous`` has in common.

    Returns (system, how): how is "reused" (the same box set: ``previous``
    itself, factorisation included), "incremental" (P blocks of unchanged
    boxes copied) or "built"."""
    backend = default_backend()
    k, l = subdivide
    tag = (float(wingspan), (int(k), int(l)), backend)
    vertices = expanded_mirrored_vertices(list(boxes), wingspan) if boxes else np.zeros((0, 8, 3))
    keys = _box_keys(vertices)
    if previous is not None and previous.tag == tag and previous.keys == keys:
        return previous, "reused"
    if not boxes:
        return PanelSystem(tag, keys, Panels.empty(), None, np.zeros((0, 0))), "built"
    kept_new, kept_old = _kept_boxes(keys, previous, tag)
    kept = set(kept_new)  # the boxes whose geometry and P blocks are copied; the rest are computed, in box order
    fresh = np.array([b for b in range(len(keys)) if b not in kept], dtype=np.int64)
    geometry = None
    if backend == "numba" and kept_new:
        assert previous is not None
        geometry = _geometry_reusing(vertices, (k, l), previous, (kept_new, kept_old), fresh)
    panels, grid = geometry if geometry is not None else _geometry(vertices, (k, l), backend == "numba")
    if grid is None:
        per_panel = PanelGeometry.from_panels(panels.vertices, panels.normals)
        return PanelSystem(tag, keys, panels, None, normal_derivative_matrix(per_panel, panels.centres)), "built"

    from planner import _kernels_numba as kn

    size = 6 * k * l
    m = len(panels)
    P = np.empty((m, m))
    how = "built"
    centres = np.ascontiguousarray(panels.centres)
    normals = np.ascontiguousarray(panels.normals)
    if kept_new:
        assert previous is not None
        how = "incremental"
        new_idx = _panel_index(np.asarray(kept_new, dtype=np.int64), size)
        old_idx = _panel_index(np.asarray(kept_old, dtype=np.int64), size)
        if previous.P.shape == P.shape and np.array_equal(new_idx, old_idx):
            # a box changed in place (the map's usual update): one memcpy, the
            # changed rows and columns are overwritten below
            np.copyto(P, previous.P)
        else:
            P[np.ix_(new_idx, new_idx)] = previous.P[np.ix_(old_idx, old_idx)]
        if fresh.size:
            fresh_cols = _panel_index(fresh, size)
            kn.cell_normal_matrix(P, new_idx, centres, normals, np.ascontiguousarray(grid.cells[:, fresh_cols]),
                                  fresh_cols)
    if fresh.size:
        kn.cell_normal_matrix(P, _panel_index(fresh, size), centres, normals, grid.cells, np.arange(m))
    return PanelSystem(tag, keys, panels, grid, P), how


class PanelMatrixCache:
    """The last box set's `PanelSystem`, for `PotentialField.solve(..., cache=)`.

    One per planner: a solve for the same boxes (another α, goal or leg)
    reuses P and its LU; a solve after boxes changed computes only the new
    boxes' rows and columns. ``counts`` says how often each happened."""

    def __init__(self) -> None:
        self._last: PanelSystem | None = None
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {"reused": 0, "incremental": 0, "built": 0}

    def system(self, boxes: Sequence[Box], wingspan: float, subdivide: tuple[int, int]) -> PanelSystem:
        """The system for ``boxes``, kept as the new last one (an empty box set is
        not kept: the empty-map fallback must not evict the matrix of the boxes)."""
        with self._lock:
            system, how = build_system(boxes, wingspan, subdivide, self._last)
            self.counts[how] += 1
            if system.keys:
                self._last = system
            return system

    def clear(self) -> None:
        """Forget the last box set (frees its matrix)."""
        with self._lock:
            self._last = None
