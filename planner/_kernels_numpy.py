"""Pure-numpy evaluation of the panel closed forms (see `planner.panel_integrals`).

Vectorised over (points, panels, edges) with broadcasting, in chunks of points
so memory stays bounded. Slower than the compiled kernel, and the reference
the tests compare it with.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.panel_geometry import PanelGeometry

FloatArray = NDArray[np.float64]

_CHUNK_PAIRS = 200_000  # point-panel pairs per chunk (~ 6 MB per (N, m, K) temporary)
_D_FLOOR = 1e-300  # caps L on an edge, where the integral is singular


def _edge_angle_arg(tau: FloatArray, d: FloatArray, r: FloatArray, c: FloatArray) -> FloatArray:
    """tan F(τ) = τ d (τ² + d²) / ((R + c)(d² R + c τ²)); 0 where undefined (on the edge line)."""
    num = tau * d * (tau * tau + d * d)
    den = (r + c) * (d * d * r + c * tau * tau)
    ok = den > 0.0
    return np.where(ok, num / np.where(ok, den, 1.0), 0.0)


def _core(pts: FloatArray, g: PanelGeometry) -> tuple[FloatArray, ...]:
    """phi (N, m) and the gradient in each panel frame: along e1, e2, n."""
    rel = pts[:, None, :] - g.origin[None, :, :]
    px = np.einsum("nmc,mc->nm", rel, g.e1)
    py = np.einsum("nmc,mc->nm", rel, g.e2)
    z = np.einsum("nmc,mc->nm", rel, g.normal)
    qx = g.vx[None] - px[:, :, None]  # from the projection p to each vertex
    qy = g.vy[None] - py[:, :, None]
    zz = z[:, :, None]
    c = np.abs(zz)
    r = np.sqrt(qx * qx + qy * qy + zz * zz)
    r_next = np.roll(r, -1, axis=2)
    d = qx * g.mx[None] + qy * g.my[None]
    t = -(qx * g.tx[None] + qy * g.ty[None])
    h2 = d * d + zz * zz
    s = g.s[None]
    tb = s - t
    pos_a, pos_b = t > 0, tb > 0
    d_a = np.where(pos_a, h2 / np.where(pos_a, r + t, 1.0), r - t)
    d_b = np.where(pos_b, h2 / np.where(pos_b, r_next + tb, 1.0), r_next - tb)
    big_l = np.log1p(2.0 * s / np.maximum(d_a + d_b, _D_FLOOR))

    x_b = _edge_angle_arg(tb, d, r_next, c)
    x_a = _edge_angle_arg(-t, d, r, c)
    omega_near = np.sum(np.arctan2(x_b - x_a, 1.0 + x_b * x_a), axis=2) * np.sign(z)
    omega_far = _fan_solid_angle(qx, qy, r, z, g.tri2)
    to_centroid = pts[:, None, :] - g.centroid[None, :, :]
    far = np.einsum("nmc,nmc->nm", to_centroid, to_centroid) > g.far2[None, :]
    omega = np.where(far, omega_far, omega_near)
    phi = np.sum(d * big_l, axis=2) - z * omega
    gl = -np.sum(big_l * g.mx[None], axis=2)
    gm = -np.sum(big_l * g.my[None], axis=2)
    return phi, gl, gm, -omega


def _fan_solid_angle(qx: FloatArray, qy: FloatArray, r: FloatArray, z: FloatArray,
                     tri2: FloatArray) -> FloatArray:
    """Van Oosterom–Strackee over the fan (v0, v_i, v_i+1), signed like z."""
    omega = np.zeros_like(z)
    zz = z * z
    ax, ay, ra = qx[:, :, 0], qy[:, :, 0], r[:, :, 0]
    for i in range(1, qx.shape[2] - 1):
        bx, by, rb = qx[:, :, i], qy[:, :, i], r[:, :, i]
        cx, cy, rc = qx[:, :, i + 1], qy[:, :, i + 1], r[:, :, i + 1]
        triple = -z * tri2[None, :, i - 1]  # a · (b x c) for vectors (q, -z) to the vertices
        den = (ra * rb * rc + (ax * bx + ay * by + zz) * rc + (ax * cx + ay * cy + zz) * rb
               + (bx * cx + by * cy + zz) * ra)
        omega -= 2.0 * np.arctan2(triple, den)
    return np.where(z == 0.0, 0.0, omega)


def _chunks(n_points: int, n_panels: int) -> Iterator[slice]:
    step = max(1, _CHUNK_PAIRS // max(n_panels, 1))
    for start in range(0, n_points, step):
        yield slice(start, min(start + step, n_points))


def influence(pts: FloatArray, g: PanelGeometry) -> tuple[FloatArray, FloatArray]:
    n, m = pts.shape[0], g.size
    phi = np.empty((n, m))
    grad = np.empty((n, m, 3))
    for sl in _chunks(n, m):
        p, gl, gm, gn = _core(pts[sl], g)
        phi[sl] = p
        grad[sl] = gl[..., None] * g.e1[None] + gm[..., None] * g.e2[None] + gn[..., None] * g.normal[None]
    return phi, grad


def weighted_potential(pts: FloatArray, w: FloatArray, g: PanelGeometry) -> FloatArray:
    out = np.empty(pts.shape[0])
    for sl in _chunks(pts.shape[0], g.size):
        out[sl] = _core(pts[sl], g)[0] @ w
    return out


def weighted_gradient(pts: FloatArray, w: FloatArray, g: PanelGeometry) -> FloatArray:
    out = np.empty((pts.shape[0], 3))
    for sl in _chunks(pts.shape[0], g.size):
        _, gl, gm, gn = _core(pts[sl], g)
        out[sl] = (gl * w) @ g.e1 + (gm * w) @ g.e2 + (gn * w) @ g.normal
    return out


def normal_derivative_matrix(centres: FloatArray, g: PanelGeometry) -> FloatArray:
    m = g.size
    out = np.empty((m, m))
    for sl in _chunks(m, m):
        _, gl, gm, gn = _core(centres[sl], g)
        ni = g.normal[sl]
        out[sl] = gl * (ni @ g.e1.T) + gm * (ni @ g.e2.T) + gn * (ni @ g.normal.T)
    np.fill_diagonal(out, -2.0 * np.pi)
    return out


def flow_velocity(pts: FloatArray, w: FloatArray, g: PanelGeometry, uniform: FloatArray, goal: FloatArray,
                  lambda_g: float) -> FloatArray:
    rel = pts - goal
    r = np.sqrt(np.einsum("ij,ij->i", rel, rel))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = uniform + rel * (-lambda_g / (r * r * r))[:, None]
    if g.size:
        u -= weighted_gradient(pts, w, g)
    return u
