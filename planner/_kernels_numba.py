"""Compiled evaluation of the panel closed forms (see `planner.panel_integrals`).

The same formulas as `planner._kernels_numpy`, written as scalar loops so no
(N, m, K) temporaries exist: each point-panel pair is evaluated in registers
and, for the weighted sums, accumulated at once. Large batches run the point
loop in parallel; a single point stays serial (thread start-up would cost more
than the work).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_D_FLOOR = 1e-300
_PARALLEL_MIN_POINTS = 64
_MAX_K = 8  # vertices per panel supported by the fixed-size scratch arrays


@nb.njit(cache=True, inline="always")
def _pair(x0, x1, x2, j, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s, qx, qy, r):  # noqa: ANN001, ANN202
    """phi'_j(x) and its gradient in the panel frame (gl, gm along e1, e2; gn along n)."""
    d0 = x0 - origin[j, 0]
    d1 = x1 - origin[j, 1]
    d2 = x2 - origin[j, 2]
    px = d0 * e1[j, 0] + d1 * e1[j, 1] + d2 * e1[j, 2]
    py = d0 * e2[j, 0] + d1 * e2[j, 1] + d2 * e2[j, 2]
    z = d0 * normal[j, 0] + d1 * normal[j, 1] + d2 * normal[j, 2]
    k = vx.shape[1]
    zz = z * z
    for i in range(k):
        qx[i] = vx[j, i] - px
        qy[i] = vy[j, i] - py
        r[i] = math.sqrt(qx[i] * qx[i] + qy[i] * qy[i] + zz)
    phi = 0.0
    gl = 0.0
    gm = 0.0
    for i in range(k):
        i2 = i + 1 if i + 1 < k else 0
        d = qx[i] * mx[j, i] + qy[i] * my[j, i]
        t = -(qx[i] * tx[j, i] + qy[i] * ty[j, i])
        h2 = d * d + zz
        sk = s[j, i]
        tb = sk - t
        da = h2 / (r[i] + t) if t > 0.0 else r[i] - t
        db = h2 / (r[i2] + tb) if tb > 0.0 else r[i2] - tb
        dd = da + db
        if dd < _D_FLOOR:
            dd = _D_FLOOR
        big_l = math.log1p(2.0 * sk / dd)
        phi += d * big_l
        gl -= big_l * mx[j, i]
        gm -= big_l * my[j, i]
    omega = 0.0
    if z != 0.0:
        ax = qx[0]
        ay = qy[0]
        ra = r[0]
        for i in range(1, k - 1):
            bx = qx[i]
            by = qy[i]
            rb = r[i]
            cx = qx[i + 1]
            cy = qy[i + 1]
            rc = r[i + 1]
            triple = -z * ((ax * by - ay * bx) + (bx * cy - by * cx) + (cx * ay - cy * ax))
            den = (
                ra * rb * rc
                + (ax * bx + ay * by + zz) * rc
                + (ax * cx + ay * cy + zz) * rb
                + (bx * cx + by * cy + zz) * ra
            )
            omega -= 2.0 * math.atan2(triple, den)
    phi -= z * omega
    return phi, gl, gm, -omega


@nb.njit(cache=True)
def _influence(pts, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN202
    n = pts.shape[0]
    m = origin.shape[0]
    phi = np.empty((n, m))
    grad = np.empty((n, m, 3))
    qx = np.empty(_MAX_K)
    qy = np.empty(_MAX_K)
    r = np.empty(_MAX_K)
    for p in range(n):
        for j in range(m):
            f, gl, gm, gn = _pair(pts[p, 0], pts[p, 1], pts[p, 2], j, origin, e1, e2, normal,
                                  vx, vy, tx, ty, mx, my, s, qx, qy, r)
            phi[p, j] = f
            for c in range(3):
                grad[p, j, c] = gl * e1[j, c] + gm * e2[j, c] + gn * normal[j, c]
    return phi, grad


def _make_weighted(parallel: bool):  # noqa: ANN202
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, parallel=parallel)
    def weighted(pts, w, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s, want_grad):  # noqa: ANN001, ANN202
        n = pts.shape[0]
        m = origin.shape[0]
        out = np.zeros((n, 4))
        for p in loop(n):
            qx = np.empty(_MAX_K)
            qy = np.empty(_MAX_K)
            r = np.empty(_MAX_K)
            acc_f = 0.0
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            for j in range(m):
                f, gl, gm, gn = _pair(pts[p, 0], pts[p, 1], pts[p, 2], j, origin, e1, e2, normal,
                                      vx, vy, tx, ty, mx, my, s, qx, qy, r)
                wj = w[j]
                acc_f += wj * f
                if want_grad:
                    acc0 += wj * (gl * e1[j, 0] + gm * e2[j, 0] + gn * normal[j, 0])
                    acc1 += wj * (gl * e1[j, 1] + gm * e2[j, 1] + gn * normal[j, 1])
                    acc2 += wj * (gl * e1[j, 2] + gm * e2[j, 2] + gn * normal[j, 2])
            out[p, 0] = acc_f
            out[p, 1] = acc0
            out[p, 2] = acc1
            out[p, 3] = acc2
        return out

    return weighted


_weighted_serial = _make_weighted(False)
_weighted_parallel = _make_weighted(True)


@nb.njit(cache=True, parallel=True)
def _normal_matrix(centres, origin, e1, e2, normal, vx, vy, tx, ty, mx, my, s):  # noqa: ANN001, ANN202
    m = origin.shape[0]
    out = np.empty((m, m))
    for i in nb.prange(m):
        qx = np.empty(_MAX_K)
        qy = np.empty(_MAX_K)
        r = np.empty(_MAX_K)
        n0 = normal[i, 0]
        n1 = normal[i, 1]
        n2 = normal[i, 2]
        for j in range(m):
            if i == j:
                out[i, j] = -2.0 * math.pi
                continue
            _, gl, gm, gn = _pair(centres[i, 0], centres[i, 1], centres[i, 2], j, origin, e1, e2,
                                  normal, vx, vy, tx, ty, mx, my, s, qx, qy, r)
            out[i, j] = (
                gl * (n0 * e1[j, 0] + n1 * e1[j, 1] + n2 * e1[j, 2])
                + gm * (n0 * e2[j, 0] + n1 * e2[j, 1] + n2 * e2[j, 2])
                + gn * (n0 * normal[j, 0] + n1 * normal[j, 1] + n2 * normal[j, 2])
            )
    return out


def _check_k(vx: np.ndarray) -> None:
    if vx.shape[1] > _MAX_K:
        raise ValueError(f"the compiled kernel supports up to {_MAX_K} vertices per panel")


def _weighted(pts, w, geometry, want_grad):  # noqa: ANN001, ANN202
    _check_k(geometry[4])
    kernel = _weighted_parallel if pts.shape[0] >= _PARALLEL_MIN_POINTS else _weighted_serial
    return kernel(pts, w, *geometry, want_grad)


def influence(pts, *geometry):  # noqa: ANN001, ANN201
    _check_k(geometry[4])
    return _influence(pts, *geometry)


def weighted_potential(pts, w, *geometry):  # noqa: ANN001, ANN201
    return _weighted(pts, w, geometry, False)[:, 0].copy()


def weighted_gradient(pts, w, *geometry):  # noqa: ANN001, ANN201
    return _weighted(pts, w, geometry, True)[:, 1:].copy()


def normal_derivative_matrix(centres, *geometry):  # noqa: ANN001, ANN201
    _check_k(geometry[4])
    return _normal_matrix(centres, *geometry)
