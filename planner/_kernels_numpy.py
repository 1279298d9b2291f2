"""Pure-numpy evaluation of the panel closed forms (see `planner.panel_integrals`).

Vectorised over (points, panels, edges) with broadcasting, in chunks of points
so memory stays bounded. Slower than the compiled kernel, and the reference
the tests compare it with.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_CHUNK_PAIRS = 200_000  # point-panel pairs per chunk (~ 6 MB per (N, m, K) temporary)
_D_FLOOR = 1e-300  # caps L on an edge, where the integral is singular


def _local(pts: FloatArray, origin, e1, e2, normal):  # noqa: ANN001, ANN202
    d = pts[:, None, :] - origin[None, :, :]
    px = np.einsum("nmc,mc->nm", d, e1)
    py = np.einsum("nmc,mc->nm", d, e2)
    z = np.einsum("nmc,mc->nm", d, normal)
    return px, py, z


def _core(pts, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN202
    """Return phi (N, m) and the local gradient components (N, m) x 3."""
    px, py, z = _local(pts, origin, e1, e2, normal)
    qx = vx[None, :, :] - px[:, :, None]  # from the projection to each vertex
    qy = vy[None, :, :] - py[:, :, None]
    zz = z[:, :, None]
    r = np.sqrt(qx * qx + qy * qy + zz * zz)
    r_next = np.roll(r, -1, axis=2)
    d = qx * mx[None] + qy * my[None]
    t = -(qx * tx[None] + qy * ty[None])
    h2 = d * d + zz * zz
    sb = s[None]
    tb = sb - t
    pos_a, pos_b = t > 0, tb > 0
    d_a = np.where(pos_a, h2 / np.where(pos_a, r + t, 1.0), r - t)
    d_b = np.where(pos_b, h2 / np.where(pos_b, r_next + tb, 1.0), r_next - tb)
    big_l = np.log1p(2.0 * sb / np.maximum(d_a + d_b, _D_FLOOR))

    omega = np.zeros_like(z)
    k = vx.shape[1]
    ax, ay, ra = qx[:, :, 0], qy[:, :, 0], r[:, :, 0]
    for i in range(1, k - 1):
        bx, by, rb = qx[:, :, i], qy[:, :, i], r[:, :, i]
        cx, cy, rc = qx[:, :, i + 1], qy[:, :, i + 1], r[:, :, i + 1]
        # vectors from x to the vertices are (q, -z); triple = a · (b x c)
        triple = -z * (bx * cy - by * cx) - z * (cx * ay - cy * ax) - z * (ax * by - ay * bx)
        zz2 = z * z
        den = (
            ra * rb * rc
            + (ax * bx + ay * by + zz2) * rc
            + (ax * cx + ay * cy + zz2) * rb
            + (bx * cx + by * cy + zz2) * ra
        )
        omega -= 2.0 * np.arctan2(triple, den)
    omega = np.where(z == 0.0, 0.0, omega)
    phi = np.sum(d * big_l, axis=2) - z * omega
    gl = -np.sum(big_l * mx[None], axis=2)
    gm = -np.sum(big_l * my[None], axis=2)
    return phi, gl, gm, -omega


def _chunks(n_points: int, n_panels: int):  # noqa: ANN202
    step = max(1, _CHUNK_PAIRS // max(n_panels, 1))
    for start in range(0, n_points, step):
        yield slice(start, min(start + step, n_points))


def influence(pts, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN201
    n, m = pts.shape[0], origin.shape[0]
    phi = np.empty((n, m))
    grad = np.empty((n, m, 3))
    for sl in _chunks(n, m):
        p, gl, gm, gn = _core(pts[sl], origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s)
        phi[sl] = p
        grad[sl] = gl[..., None] * e1[None] + gm[..., None] * e2[None] + gn[..., None] * normal[None]
    return phi, grad


def weighted_potential(pts, w, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN201
    out = np.empty(pts.shape[0])
    for sl in _chunks(pts.shape[0], origin.shape[0]):
        p, _, _, _ = _core(pts[sl], origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s)
        out[sl] = p @ w
    return out


def weighted_gradient(pts, w, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN201
    out = np.empty((pts.shape[0], 3))
    for sl in _chunks(pts.shape[0], origin.shape[0]):
        _, gl, gm, gn = _core(pts[sl], origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s)
        out[sl] = (gl * w) @ e1 + (gm * w) @ e2 + (gn * w) @ normal
    return out


def normal_derivative_matrix(centres, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN201
    m = origin.shape[0]
    out = np.empty((m, m))
    for sl in _chunks(m, m):
        _, gl, gm, gn = _core(centres[sl], origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s)
        ni = normal[sl]
        out[sl] = gl * (ni @ e1.T) + gm * (ni @ e2.T) + gn * (ni @ normal.T)
    np.fill_diagonal(out, -2.0 * np.pi)
    return out
