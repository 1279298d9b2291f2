"""The harmonic potential field of paper Sec. 2, with consistent signs.

    phi = phi_u + phi_g + Σ_j λ_j phi'_j,     u = -grad phi
    phi_u = -U (a · x)                         uniform flow along a = (x_g - x_s)/|x_g - x_s|  (Eq. 2-3)
    phi_g = -λ_g / |x - x_g|                   goal sink, λ_g > 0                            (Eq. 1)
    phi'_j = ∫_{S_j} dS / R                    unit source panel                             (Eq. 4, 11)

Strengths (Eq. 8-19, signs made consistent as in DESIGN.md): the outward
normal velocity at panel centre c_i is V = W - P Λ with

    P_ij = n_i · grad phi'_j(c_i)              (Eq. 14; P_ii = -2π)
    W_i  = U n_i · a - λ_g n_i · (c_i - x_g) / |c_i - x_g|³   (Eq. 13, keeping U)

Choosing V = a A (Eq. 16) gives Λ = P⁻¹(W - a A). The total source strength
λ_0 = Aᵀ Λ falls as a falls; it must stay below λ_g (Eq. 7), so
a_max = (Aᵀ P⁻¹ W - λ_g) / (Aᵀ P⁻¹ A) and a = r_a a_max (Eq. 17-19). A field
with a_max <= 0 cannot push the flow out of every panel and is refused.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property
from typing import Annotated

import msgspec
import numpy as np
from numpy.typing import NDArray

from bridge.params import Params
from planner.errors import (
    DegenerateGeometryError,
    GoalInsideObstacleError,
    InfeasibleFieldError,
)
from planner.obstacles import Box
from planner.panel_cache import PanelMatrixCache
from planner.panel_geometry import FaceGrid
from planner.panel_integrals import (
    Backend,
    PanelGeometry,
    flow_velocity,
    normal_derivative_matrix,
    weighted_potential,
)
from planner.panel_integrals import _kernels_numba as _kn  # None without numba: no field then has a face grid
from planner.panels import Panels

FloatArray = NDArray[np.float64]
PointLike = Sequence[float] | FloatArray


class FieldParams(Params, frozen=True):
    """Tuning of the potential field (paper Sec. 3.3), with the paper's
    defaults. Bounds and sentences are declared once, here: a scenario's
    ``planner`` section decodes into them and `check_bounds` applies them to a
    struct built in code (`bridge.params.Params`)."""

    U: Annotated[float, msgspec.Meta(ge=0.0, description="uniform-flow strength (paper: 900)")] = 900.0
    alpha: Annotated[float, msgspec.Meta(
        gt=0.0, description="sink-strength factor, λ_g = alpha · Σ A_i (Eq. 24; paper: 100)")] = 100.0
    safety_ratio: Annotated[float, msgspec.Meta(
        gt=0.0, lt=1.0, description="r_a = a / a_max; near 1 keeps farther from obstacles (Eq. 18; the paper"
        " gives no value: 0.9, as the paper scenarios; with 0.5 every variant of set 3 collided, README"
        " 'Sensitivity')")] = 0.9
    wingspan: Annotated[float, msgspec.Meta(
        ge=0.0, description="obstacle expansion b in metres (Eq. 23); a scenario takes its aircraft's")] = 2.415
    subdivide: tuple[Annotated[int, msgspec.Meta(ge=1, le=50)], Annotated[int, msgspec.Meta(ge=1, le=50)]] = (1, 1)
    """(k, l) panels per face; (1, 1) is the paper's one panel per face."""
    lambda_g_empty: Annotated[float, msgspec.Meta(
        gt=0.0, description="sink strength when no obstacle is known (paper: 1000)")] = 1000.0
    min_rcond: Annotated[float, msgspec.Meta(
        gt=0.0, lt=1.0, description="reciprocal condition number of P below which P counts as singular")] = 1e-12


def _point3(value: PointLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise DegenerateGeometryError(f"{name} must be three finite numbers (east, north, up), got {value!r}")
    return arr


def _points(points: object) -> FloatArray:
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim == 1 and pts.shape[0] == 3:
        pts = pts.reshape(1, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {np.shape(points)}")
    # A few points (the guidance's one-point query) are checked in Python: the
    # ufunc call costs ~2 µs, more than the compiled kernel's work for a small map.
    if pts.shape[0] == 1:
        x, y, z = pts[0].tolist()
        finite = math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    elif pts.shape[0] <= 4:
        finite = all(math.isfinite(v) for row in pts.tolist() for v in row)
    else:
        finite = bool(np.isfinite(pts).all())
    if not finite:
        raise ValueError("points must be finite")
    return pts


def _inside_expanded(box: Box, point: FloatArray, wingspan: float) -> bool:
    """Whether ``point`` is inside ``box`` grown by ``wingspan`` (and mirrored below
    ground). `Box.to_local`'s arithmetic in scalars: a solve asks it for every
    box, and the array form cost 26 us a box (1.3 ms of a 50-box solve)."""
    yaw = math.radians(box.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    de, dn = float(point[0]) - box.center[0], float(point[1]) - box.center[1]
    return (abs(c * de + s * dn) < box.size[0] / 2 + wingspan
            and abs(-s * de + c * dn) < box.size[1] / 2 + wingspan
            and abs(float(point[2])) < box.height + wingspan)


@cache
def _empty_geometry() -> PanelGeometry:
    return PanelGeometry.from_panels(np.zeros((0, 4, 3)), np.zeros((0, 3)))


@dataclass(frozen=True)
class PotentialField:
    """A solved field: geometry, strengths and the means to evaluate u and phi.

    Build it with :meth:`solve`. All evaluation methods take (N, 3) points
    (lists of tuples or arrays) in local ENU metres.
    """

    boxes: tuple[Box, ...]
    start: FloatArray
    goal: FloatArray
    params: FieldParams
    panels: Panels
    strengths: FloatArray
    lambda_g: float
    a_max: float
    a: float
    flow_direction: FloatArray
    faces: FaceGrid | None = field(default=None, repr=False)
    """The box faces as rectangle grids, for the compiled cell kernels
    (`planner._kernels_numba`); None when the per-panel kernels serve (numpy
    backend, non-rectangular faces)."""

    @cached_property
    def geometry(self) -> PanelGeometry:
        """The per-panel frames and edges (`planner.panel_geometry`), built on first
        use: the default path evaluates the face grid (``faces``) and never needs them.
        The field with no boxes (re-pointed at every step while no box is known)
        shares one empty geometry instead of building its own."""
        if len(self.panels) == 0:
            return _empty_geometry()
        return PanelGeometry.from_panels(self.panels.vertices, self.panels.normals)

    @cached_property
    def _uniform(self) -> FloatArray:
        return self.params.U * self.flow_direction

    def _cell_kernels(self, backend: Backend | None) -> bool:
        """Whether the compiled cell kernels evaluate this field: it has a face grid
        (only a solve with the compiled kernels builds one, `planner.panel_cache`)
        and no other backend is asked for. The backend is the one the field was
        solved with, not re-read from the environment at every call: that read
        cost 1.6 µs of the guidance's 22 µs one-point query (measured)."""
        return self.faces is not None and (backend is None or backend == "numba")

    @classmethod
    def solve(
        cls,
        boxes: Sequence[Box],
        start: PointLike,
        goal: PointLike,
        params: FieldParams | None = None,
        cache: PanelMatrixCache | None = None,
    ) -> PotentialField:
        """Solve the panel strengths for ``boxes`` on the leg ``start`` → ``goal``.

        ``cache`` (one per planner) keeps the last box set's panel matrix and
        factorisation: P depends only on the panels, so a solve for the same
        boxes at another goal or α reuses both, and one after a box changed
        computes only that box's rows and columns (`planner.panel_cache`).

        Raises:
            DegenerateGeometryError: start == goal or non-finite input.
            GoalInsideObstacleError: the goal is inside an expanded obstacle.
            SingularPanelMatrixError: P is (numerically) singular (`planner.panel_cache`).
            InfeasibleFieldError: no a > 0 satisfies the convergence condition.
        """
        params = params or FieldParams()
        boxes = tuple(boxes)
        for box in boxes:
            if not isinstance(box, Box):
                raise TypeError(f"obstacles must be planner.Box, got {type(box).__name__}")
        x_s, x_g = _point3(start, "start"), _point3(goal, "goal")
        leg = x_g - x_s
        length = float(np.linalg.norm(leg))
        if length == 0.0:
            raise DegenerateGeometryError("start and goal coincide: the uniform flow has no direction")
        direction = leg / length
        for index, box in enumerate(boxes):
            if _inside_expanded(box, x_g, params.wingspan):
                raise GoalInsideObstacleError(
                    f"goal {x_g.tolist()} lies inside expanded obstacle {index} ({box})",
                    box_index=index,
                )
        system = (cache or PanelMatrixCache()).system(boxes, params.wingspan, params.subdivide)
        panels = system.panels
        if len(panels) == 0:
            return cls(boxes, x_s, x_g, params, panels, np.zeros(0), params.lambda_g_empty,
                       0.0, 0.0, direction)

        lambda_g = params.alpha * float(panels.areas.sum())
        W = sink_uniform_normal_velocity(panels, direction, x_g, params.U, lambda_g)
        A = panels.areas
        y_w, y_a = system.solve(np.column_stack((W, A)), params.min_rcond).T  # SingularPanelMatrixError
        a_max = (float(A @ y_w) - lambda_g) / float(A @ y_a)
        if not (math.isfinite(a_max) and a_max > 0.0):
            raise InfeasibleFieldError(
                f"no outflow speed a > 0 keeps the total source strength below the sink"
                f" (a_max = {a_max:.6g}, lambda_g = {lambda_g:.6g})",
                a_max=a_max,
                lambda_g=lambda_g,
            )
        a = params.safety_ratio * a_max
        strengths = y_w - a * y_a
        return cls(boxes, x_s, x_g, params, panels, strengths, lambda_g, a_max, a, direction,
                   system.faces)

    def velocity(self, points: object, backend: Backend | None = None) -> FloatArray:
        """u = -grad phi at each point, shape (N, 3). Infinite at the goal itself.
        ``backend`` picks the kernel ("numba" or "numpy"); by default the one the
        field was solved with (`planner.panel_integrals.default_backend` then)."""
        if self._cell_kernels(backend):
            assert self.faces is not None and _kn is not None
            return _kn.cell_flow_velocity(_points(points), self.strengths, self.faces.cells, self._uniform,
                                          self.goal, self.lambda_g)
        return flow_velocity(_points(points), self.geometry, self.strengths, self._uniform, self.goal,
                             self.lambda_g, backend)

    def panel_matrix(self, backend: Backend | None = None) -> FloatArray:
        """P_ij = n_i · grad phi'_j(c_i) at the panel centres, shape (m, m) (Eq. 14)."""
        if self._cell_kernels(backend):
            assert self.faces is not None and _kn is not None
            m = len(self.panels)
            return _kn.cell_normal_matrix(np.empty((m, m)), np.arange(m), self.panels.centres,
                                          self.panels.normals, self.faces.cells, np.arange(m))
        return normal_derivative_matrix(self.geometry, self.panels.centres, backend)

    def potential(self, points: object) -> FloatArray:
        """phi at each point, shape (N,). -inf at the goal itself."""
        pts = _points(points)
        with np.errstate(divide="ignore"):
            phi = -self.params.U * (pts @ self.flow_direction) - self.lambda_g / np.linalg.norm(
                pts - self.goal, axis=1
            )
        if len(self.panels):
            phi += weighted_potential(pts, self.geometry, self.strengths)
        return phi

    def normal_outflow(self) -> FloatArray:
        """n_i · u(c_i) at every panel centre, one-sided from outside, shape (m,).

        Equals a · A_i after a solve (the constraint Eq. 16 imposes)."""
        if len(self.panels) == 0:
            return np.zeros(0)
        P = self.panel_matrix()
        W = sink_uniform_normal_velocity(
            self.panels, self.flow_direction, self.goal, self.params.U, self.lambda_g
        )
        return W - P @ self.strengths

    @property
    def total_source_strength(self) -> float:
        """λ_0 = Aᵀ Λ (Eq. 6)."""
        return float(self.panels.areas @ self.strengths)


def sink_velocity(points: FloatArray, goal: FloatArray, lambda_g: float) -> FloatArray:
    """-grad(-λ_g / R_g) = -λ_g (x - x_g) / R_g³: towards the goal."""
    rel = points - goal
    r = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    with np.errstate(divide="ignore", invalid="ignore"):
        return rel * (-lambda_g / (r * r * r))[:, None]


def sink_uniform_normal_velocity(
    panels: Panels, direction: FloatArray, goal: FloatArray, U: float, lambda_g: float
) -> FloatArray:
    """W_i = n_i · (U a - λ_g (c_i - x_g)/|c_i - x_g|³) (Eq. 13, keeping U)."""
    u = U * direction + sink_velocity(panels.centres, goal, lambda_g)
    return np.einsum("ij,ij->i", panels.normals, u)
