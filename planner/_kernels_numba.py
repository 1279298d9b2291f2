"""Compiled evaluation of the panel closed forms (see `planner.panel_integrals`).

The same formulas as `planner._kernels_numpy`, written as scalar loops over
the packed geometry table, so no (N, m, K) temporaries exist: each
point-panel pair is evaluated in registers and, for the weighted sums,
accumulated at once. Large batches run the point loop in parallel; a single
point stays serial (thread start-up would cost more than the work).
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

# Numba's OpenMP threads spin for a while after every parallel region; on a
# 2-core machine they then starve OpenBLAS's own threads: a 300 x 300 LU right
# after the parallel P matrix took 150 ms instead of 1 ms (measured). Passive
# waiting costs the kernels nothing measurable. Read when libgomp loads (the
# first parallel kernel), so setting it here is early enough; a user's value wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba as nb
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from planner.panel_geometry import PanelGeometry

FloatArray = NDArray[np.float64]

_D_FLOOR = 1e-300
_PARALLEL_MIN_POINTS = 64
_MAX_K = 8  # vertices per panel supported by the fixed-size scratch arrays
_FRAME = 17  # origin, e1, e2, normal, centroid, far2, K
_EDGE = 7  # vx, vy, tx, ty, mx, my, s


@nb.njit(cache=True, nogil=True, inline="always")
def _angle_arg(tau, d, r, c):
    den = (r + c) * (d * d * r + c * tau * tau)
    if den > 0.0:
        return tau * d * (tau * tau + d * d) / den
    return 0.0


@nb.njit(cache=True, nogil=True, inline="always")
def _pair(x0, x1, x2, row, qx, qy, r):
    """phi'(x) of one panel and its gradient in the panel frame (along e1, e2, n)."""
    d0 = x0 - row[0]
    d1 = x1 - row[1]
    d2 = x2 - row[2]
    px = d0 * row[3] + d1 * row[4] + d2 * row[5]
    py = d0 * row[6] + d1 * row[7] + d2 * row[8]
    z = d0 * row[9] + d1 * row[10] + d2 * row[11]
    k = int(row[16])
    zz = z * z
    c = abs(z)
    g0 = x0 - row[12]
    g1 = x1 - row[13]
    g2 = x2 - row[14]
    far = g0 * g0 + g1 * g1 + g2 * g2 > row[15]
    for i in range(k):
        b = _FRAME + _EDGE * i
        qx[i] = row[b] - px
        qy[i] = row[b + 1] - py
        r[i] = math.sqrt(qx[i] * qx[i] + qy[i] * qy[i] + zz)
    phi = 0.0
    gl = 0.0
    gm = 0.0
    omega = 0.0
    # Near the panel Ω = Σ_k atan2(xb - xa, 1 + xa xb) = arg Π_k (1 + i xb)(1 - i xa):
    # one atan2 per pair instead of one per edge; the product is unwrapped below.
    pr = 1.0
    pi = 0.0
    inside = True
    for i in range(k):
        b = _FRAME + _EDGE * i
        i2 = i + 1 if i + 1 < k else 0
        mx = row[b + 4]
        my = row[b + 5]
        sk = row[b + 6]
        d = qx[i] * mx + qy[i] * my
        t = -(qx[i] * row[b + 2] + qy[i] * row[b + 3])
        h2 = d * d + zz
        tb = sk - t
        ra = r[i]
        rb = r[i2]
        da = h2 / (ra + t) if t > 0.0 else ra - t
        db = h2 / (rb + tb) if tb > 0.0 else rb - tb
        dd = da + db
        if dd < _D_FLOOR:
            dd = _D_FLOOR
        big_l = math.log1p(2.0 * sk / dd)
        phi += d * big_l
        gl -= big_l * mx
        gm -= big_l * my
        if not far:
            xb = _angle_arg(tb, d, rb, c)
            xa = _angle_arg(-t, d, ra, c)
            re = 1.0 + xa * xb
            im = xb - xa
            pr, pi = pr * re - pi * im, pr * im + pi * re
            scale = max(abs(pr), abs(pi))
            if scale > 1e150:
                pr /= scale
                pi /= scale
            if d < 0.0:
                inside = False
    if not far:
        # arg is Ω modulo 2π in (-π, π]. Ω is in (0, 2π) when the projection
        # is inside the polygon and in [0, π] outside it, so a negative arg
        # is Ω - 2π inside, and outside either a wrap just past π or rounding below 0.
        omega = math.atan2(pi, pr)
        if omega < 0.0:
            omega = omega + 2.0 * math.pi if (inside or omega < -0.5 * math.pi) else 0.0
    if z == 0.0:
        omega = 0.0
    elif far:  # Van Oosterom–Strackee over the fan (v0, v_i, v_i+1), signed like z
        tri = _FRAME + _EDGE * k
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
            den = (ra * rb * rc + (ax * bx + ay * by + zz) * rc + (ax * cx + ay * cy + zz) * rb
                   + (bx * cx + by * cy + zz) * ra)
            omega -= 2.0 * math.atan2(-z * row[tri + i - 1], den)
    elif z < 0.0:
        omega = -omega
    phi -= z * omega
    return phi, gl, gm, -omega


@nb.njit(cache=True, nogil=True)
def _influence(pts, table):
    n = pts.shape[0]
    m = table.shape[0]
    phi = np.empty((n, m))
    grad = np.empty((n, m, 3))
    qx = np.empty(_MAX_K)
    qy = np.empty(_MAX_K)
    r = np.empty(_MAX_K)
    for p in range(n):
        for j in range(m):
            row = table[j]
            f, gl, gm, gn = _pair(pts[p, 0], pts[p, 1], pts[p, 2], row, qx, qy, r)
            phi[p, j] = f
            for c in range(3):
                grad[p, j, c] = gl * row[3 + c] + gm * row[6 + c] + gn * row[9 + c]
    return phi, grad


@nb.njit(cache=True, nogil=True, inline="always")
def _sum_panels(x0, x1, x2, w, table, qx, qy, r):
    """Σ_j w_j phi'_j(x) and Σ_j w_j grad phi'_j(x) (ENU) at one point."""
    acc_f = 0.0
    acc0 = 0.0
    acc1 = 0.0
    acc2 = 0.0
    for j in range(table.shape[0]):
        row = table[j]
        f, gl, gm, gn = _pair(x0, x1, x2, row, qx, qy, r)
        wj = w[j]
        acc_f += wj * f
        acc0 += wj * (gl * row[3] + gm * row[6] + gn * row[9])
        acc1 += wj * (gl * row[4] + gm * row[7] + gn * row[10])
        acc2 += wj * (gl * row[5] + gm * row[8] + gn * row[11])
    return acc_f, acc0, acc1, acc2


def _make_weighted(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel)
    def weighted(pts, w, table):
        out = np.empty((pts.shape[0], 4))
        for p in loop(pts.shape[0]):
            qx = np.empty(_MAX_K)
            qy = np.empty(_MAX_K)
            r = np.empty(_MAX_K)
            f, g0, g1, g2 = _sum_panels(pts[p, 0], pts[p, 1], pts[p, 2], w, table, qx, qy, r)
            out[p, 0] = f
            out[p, 1] = g0
            out[p, 2] = g1
            out[p, 3] = g2
        return out

    return weighted


_weighted_serial = _make_weighted(False)
_weighted_parallel = _make_weighted(True)


def _make_velocity(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel)
    def velocity(pts, w, table, uniform, goal, lambda_g):
        """u = uniform - λ_g (x - x_g)/|x - x_g|³ - Σ_j w_j grad phi'_j(x), fused."""
        out = np.empty((pts.shape[0], 3))
        for p in loop(pts.shape[0]):
            qx = np.empty(_MAX_K)
            qy = np.empty(_MAX_K)
            r = np.empty(_MAX_K)
            x0 = pts[p, 0]
            x1 = pts[p, 1]
            x2 = pts[p, 2]
            g0 = x0 - goal[0]
            g1 = x1 - goal[1]
            g2 = x2 - goal[2]
            rg = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            k = -lambda_g / (rg * rg * rg) if rg > 0.0 else -math.inf
            _, s0, s1, s2 = _sum_panels(x0, x1, x2, w, table, qx, qy, r)
            out[p, 0] = uniform[0] + k * g0 - s0
            out[p, 1] = uniform[1] + k * g1 - s1
            out[p, 2] = uniform[2] + k * g2 - s2
        return out

    return velocity


_velocity_serial = _make_velocity(False)
_velocity_parallel = _make_velocity(True)


def _make_normal_matrix(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel)
    def normal_matrix(centres, table):
        m = table.shape[0]
        out = np.empty((m, m))
        for i in loop(m):
            qx = np.empty(_MAX_K)
            qy = np.empty(_MAX_K)
            r = np.empty(_MAX_K)
            n0 = table[i, 9]
            n1 = table[i, 10]
            n2 = table[i, 11]
            for j in range(m):
                if i == j:
                    out[i, j] = -2.0 * math.pi
                    continue
                row = table[j]
                _, gl, gm, gn = _pair(centres[i, 0], centres[i, 1], centres[i, 2], row, qx, qy, r)
                out[i, j] = (
                    gl * (n0 * row[3] + n1 * row[4] + n2 * row[5])
                    + gm * (n0 * row[6] + n1 * row[7] + n2 * row[8])
                    + gn * (n0 * row[9] + n1 * row[10] + n2 * row[11])
                )
        return out

    return normal_matrix


_normal_matrix_serial = _make_normal_matrix(False)
_normal_matrix_parallel = _make_normal_matrix(True)


def _table(g: PanelGeometry) -> FloatArray:
    if g.vx.shape[1] > _MAX_K:
        raise ValueError(f"the compiled kernel supports up to {_MAX_K} vertices per panel")
    return g.table


def influence(pts: FloatArray, g: PanelGeometry) -> tuple[FloatArray, FloatArray]:
    return _influence(pts, _table(g))


def _weighted(pts: FloatArray, w: FloatArray, g: PanelGeometry) -> FloatArray:
    kernel = _weighted_parallel if pts.shape[0] >= _PARALLEL_MIN_POINTS else _weighted_serial
    return kernel(pts, w, _table(g))


def weighted_potential(pts: FloatArray, w: FloatArray, g: PanelGeometry) -> FloatArray:
    return _weighted(pts, w, g)[:, 0].copy()


def weighted_gradient(pts: FloatArray, w: FloatArray, g: PanelGeometry) -> FloatArray:
    return _weighted(pts, w, g)[:, 1:].copy()


def normal_derivative_matrix(centres: FloatArray, g: PanelGeometry) -> FloatArray:
    kernel = _normal_matrix_parallel if centres.shape[0] >= _PARALLEL_MIN_POINTS else _normal_matrix_serial
    return kernel(centres, _table(g))


def flow_velocity(pts: FloatArray, w: FloatArray, g: PanelGeometry, uniform: FloatArray, goal: FloatArray,
                  lambda_g: float) -> FloatArray:
    kernel = _velocity_parallel if pts.shape[0] >= _PARALLEL_MIN_POINTS else _velocity_serial
    return kernel(pts, w, _table(g), uniform, goal, lambda_g)


# ---------------------------------------------------------------------------
# Rectangle kernels: rectangular faces split into k x l rectangular panels
# (`planner.panel_geometry.FaceGrid`). The same closed forms as `_pair`,
# specialised to a rectangle in its own frame so every quantity stays in
# registers (no vertex table, no edge loop), with two exact savings:
#   - a rectangle's in-plane gradient is L_left - L_right along e1 and
#     L_bottom - L_top along e2, each one log1p of the ratio (`_log_ratio`),
#     with the edges' r_a + r_b - s kept as fractions (`_edge_d`): 2 log1p and
#     2 divisions per panel, not 4 log1p and 8-12 divisions;
#   - near a panel the edge-form angle's arctangent arguments enter only
#     through the argument of a product, so they are kept as complex numbers
#     num + i den (`_corner`): no division, one atan2 as in `_pair`;
#   - far from a panel the two fan triangles' Van Oosterom–Strackee angles are
#     added as one atan2 (both denominators are positive there): 1, not 2.
# Measured 2.5x faster than `_pair` on the P matrix (serial). A variant sharing
# vertex distances between a subdivided face's panels through scratch arrays
# was slower than this register-only form, and was dropped.
# ---------------------------------------------------------------------------


@nb.njit(cache=True, nogil=True, inline="always")
def _edge_d(ra, a, rb, b, h2):
    """d = r_a + r_b - s of an edge as a fraction p / q (q > 0), without
    cancellation: the edge runs from position a to b (a < b) along its line
    measured from the foot of the perpendicular, h2 the squared distance to the
    line; r + a = h2 / (r - a) when a < 0 and r - b = h2 / (r + b) when b > 0
    (`_pair`'s da, db). Kept as a fraction so no division is spent here."""
    if a >= 0.0:  # both ends beyond the foot: r_a + a direct, r_b - b = h2 / (r_b + b)
        q = rb + b
        return (ra + a) * q + h2, q
    if b <= 0.0:  # both before it: r_a + a = h2 / (r_a - a), r_b - b direct
        q = ra - a
        return h2 + (rb - b) * q, q
    qa = ra - a  # the foot on the edge: both by the h2 form
    qb = rb + b
    return h2 * (qa + qb), qa * qb


@nb.njit(cache=True, nogil=True, inline="always")
def _log_ratio(pa, qa, pb, qb, two_s):
    """L_a - L_b for two parallel edges of length s, L = log1p(2s / d) with
    d = p / q = r_a + r_b - s (`_edge_d`): log1p(xa) - log1p(xb) with x = 2s/d is
    log1p((xa - xb) / (1 + xb)) = log1p(2s (pb qa - pa qb) / (pa (pb + 2s qb))),
    one division and one log1p instead of four divisions and two log1p; the
    smaller d (larger argument) on top, so the log1p argument is >= 0. d is
    floored at `_D_FLOOR` as in `_pair` (on an edge the logarithm is capped)."""
    if pa < _D_FLOOR * qa or pb < _D_FLOOR * qb:  # on an edge: `_pair`'s capped form
        return math.log1p(two_s / max(pa / qa, _D_FLOOR)) - math.log1p(two_s / max(pb / qb, _D_FLOOR))
    diff = pb * qa - pa * qb
    if diff >= 0.0:
        return math.log1p(two_s * diff / (pa * (pb + two_s * qb)))
    return -math.log1p(-two_s * diff / (pb * (pa + two_s * qa)))


@nb.njit(cache=True, nogil=True, inline="always")
def _cmul(ar, ai, br, bi):
    """(ar + i ai)(br + i bi), rescaled when large or small: only its argument is used."""
    cr = ar * br - ai * bi
    ci = ar * bi + ai * br
    scale = max(abs(cr), abs(ci))
    if scale > 1e100 or (0.0 < scale < 1e-100):
        cr /= scale
        ci /= scale
    return cr, ci


@nb.njit(cache=True, nogil=True, inline="always")
def _corner(xi, eta, r, c):
    """The vertex's two edge-form angle factors as complex numbers whose
    arguments are `_angle_arg`(xi, eta) and `_angle_arg`(eta, xi): tan F =
    num / den, so 1 + i tan F = (den + i num) / den and, den being positive,
    den + i num has the same argument; (1, 0) where F is undefined (den = 0: F = 0)."""
    num = xi * eta * (xi * xi + eta * eta)
    rc = r + c
    dh = rc * (eta * eta * r + c * xi * xi)
    dv = rc * (xi * xi * r + c * eta * eta)
    nh = num
    nv = num
    if not dh > 0.0:
        dh = 1.0
        nh = 0.0
    if not dv > 0.0:
        dv = 1.0
        nv = 0.0
    return dh, nh, dv, nv


@nb.njit(cache=True, nogil=True, inline="always")
def _rect(pu, pv, z, du, dv, far2):
    """grad phi' of the rectangle [0, du] x [0, dv] at (pu, pv, z) in its frame,
    all in registers: (along e1, along e2, along n). Two divisions per panel."""
    zz = z * z
    xa = -pu
    xb = du - pu
    ya = -pv
    yb = dv - pv
    xa2 = xa * xa
    xb2 = xb * xb
    ha = ya * ya + zz  # to the lines v = 0 and v = dv
    hb = yb * yb + zz
    va = xa2 + zz  # to the lines u = 0 and u = du
    vb = xb2 + zz
    r00 = math.sqrt(xa2 + ha)
    r10 = math.sqrt(xb2 + ha)
    r01 = math.sqrt(xa2 + hb)
    r11 = math.sqrt(xb2 + hb)
    # the edges' ends relative to the foot of the perpendicular: xa, xb along
    # the bottom and top edges, ya, yb along the left and right ones
    p_bottom, q_bottom = _edge_d(r00, xa, r10, xb, ha)
    p_top, q_top = _edge_d(r01, xa, r11, xb, hb)
    p_left, q_left = _edge_d(r00, ya, r01, yb, va)
    p_right, q_right = _edge_d(r10, ya, r11, yb, vb)
    gl = _log_ratio(p_left, q_left, p_right, q_right, 2.0 * dv)
    gm = _log_ratio(p_bottom, q_bottom, p_top, q_top, 2.0 * du)
    omega = 0.0
    if z != 0.0:
        cu = xa + 0.5 * du
        cv = ya + 0.5 * dv
        if cu * cu + cv * cv + zz > far2:
            # Van Oosterom–Strackee, fan (v00, v10, v11), (v00, v11, v01),
            # each tan(Ω_t / 2) = z · area / D_t; added as one atan2.
            ac = xa * xb + ya * yb + zz
            den1 = r00 * r10 * r11 + (xa * xb + ha) * r11 + ac * r10 + (xb2 + ya * yb + zz) * r00
            den2 = r00 * r11 * r01 + ac * r01 + (xa2 + ya * yb + zz) * r11 + (xb * xa + hb) * r00
            num = z * du * dv
            if den1 > 0.0 and den2 > 0.0:
                omega = 2.0 * math.atan2(num * (den1 + den2), den1 * den2 - num * num)
            else:
                omega = 2.0 * (math.atan2(num, den1) + math.atan2(num, den2))
        else:
            # `_pair`'s product over the edges Π (1 + i x_b)(1 - i x_a), with each
            # factor a vertex's corner factor or its conjugate (F is odd in both
            # arguments): H00 H11 conj(H10 H01) V00 V11 conj(V10 V01).
            c = abs(z)
            h00r, h00i, v00r, v00i = _corner(xa, ya, r00, c)
            h10r, h10i, v10r, v10i = _corner(xb, ya, r10, c)
            h01r, h01i, v01r, v01i = _corner(xa, yb, r01, c)
            h11r, h11i, v11r, v11i = _corner(xb, yb, r11, c)
            pr, pim = _cmul(h00r, h00i, h11r, h11i)
            pr, pim = _cmul(pr, pim, h10r, -h10i)
            pr, pim = _cmul(pr, pim, h01r, -h01i)
            pr, pim = _cmul(pr, pim, v00r, v00i)
            pr, pim = _cmul(pr, pim, v11r, v11i)
            pr, pim = _cmul(pr, pim, v10r, -v10i)
            pr, pim = _cmul(pr, pim, v01r, -v01i)
            inside = ya <= 0.0 and xb >= 0.0 and yb >= 0.0 and xa <= 0.0
            omega = math.atan2(pim, pr)
            if omega < 0.0:
                omega = omega + 2.0 * math.pi if (inside or omega < -0.5 * math.pi) else 0.0
            if z < 0.0:
                omega = -omega
    return gl, gm, -omega


def _make_rect_matrix(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel)
    def rect_matrix(out, rows, centres, normals, faces):
        """out[r, panel] = n_r · grad phi'_panel(c_r) for r in ``rows`` and
        every cell of every face; the self term is -2π."""
        for t in loop(rows.shape[0]):
            r = rows[t]
            x0 = centres[r, 0]
            x1 = centres[r, 1]
            x2 = centres[r, 2]
            n0 = normals[r, 0]
            n1 = normals[r, 1]
            n2 = normals[r, 2]
            for f in range(faces.shape[0]):
                face = faces[f]
                d0 = x0 - face[0]
                d1 = x1 - face[1]
                d2 = x2 - face[2]
                pu = d0 * face[3] + d1 * face[4] + d2 * face[5]
                pv = d0 * face[6] + d1 * face[7] + d2 * face[8]
                z = d0 * face[9] + d1 * face[10] + d2 * face[11]
                du = face[12]
                dv = face[13]
                k = int(face[14])
                l = int(face[15])
                far2 = face[17]
                a1 = n0 * face[3] + n1 * face[4] + n2 * face[5]
                a2 = n0 * face[6] + n1 * face[7] + n2 * face[8]
                a3 = n0 * face[9] + n1 * face[10] + n2 * face[11]
                col = int(face[16])
                for i in range(k):
                    for j in range(l):
                        if col == r:
                            out[r, col] = -2.0 * math.pi
                        else:
                            gl, gm, gn = _rect(pu - i * du, pv - j * dv, z, du, dv, far2)
                            out[r, col] = gl * a1 + gm * a2 + gn * a3
                        col += 1
        return out

    return rect_matrix


_rect_matrix_serial = _make_rect_matrix(False)
_rect_matrix_parallel = _make_rect_matrix(True)


def _make_rect_velocity(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel)
    def rect_velocity(pts, w, faces, uniform, goal, lambda_g):
        """u = uniform - λ_g (x - x_g)/|x - x_g|³ - Σ_j w_j grad phi'_j(x) over a face grid."""
        out = np.empty((pts.shape[0], 3))
        for p in loop(pts.shape[0]):
            x0 = pts[p, 0]
            x1 = pts[p, 1]
            x2 = pts[p, 2]
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for f in range(faces.shape[0]):
                face = faces[f]
                d0 = x0 - face[0]
                d1 = x1 - face[1]
                d2 = x2 - face[2]
                pu = d0 * face[3] + d1 * face[4] + d2 * face[5]
                pv = d0 * face[6] + d1 * face[7] + d2 * face[8]
                z = d0 * face[9] + d1 * face[10] + d2 * face[11]
                du = face[12]
                dv = face[13]
                k = int(face[14])
                l = int(face[15])
                far2 = face[17]
                col = int(face[16])
                sl = 0.0
                sm = 0.0
                sn = 0.0
                for i in range(k):
                    for j in range(l):
                        gl, gm, gn = _rect(pu - i * du, pv - j * dv, z, du, dv, far2)
                        wc = w[col]
                        sl += wc * gl
                        sm += wc * gm
                        sn += wc * gn
                        col += 1
                s0 += sl * face[3] + sm * face[6] + sn * face[9]
                s1 += sl * face[4] + sm * face[7] + sn * face[10]
                s2 += sl * face[5] + sm * face[8] + sn * face[11]
            g0 = x0 - goal[0]
            g1 = x1 - goal[1]
            g2 = x2 - goal[2]
            rg = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
            kk = -lambda_g / (rg * rg * rg) if rg > 0.0 else -math.inf
            out[p, 0] = uniform[0] + kk * g0 - s0
            out[p, 1] = uniform[1] + kk * g1 - s1
            out[p, 2] = uniform[2] + kk * g2 - s2
        return out

    return rect_velocity


_rect_velocity_serial = _make_rect_velocity(False)
_rect_velocity_parallel = _make_rect_velocity(True)


def rect_normal_matrix(out: FloatArray, rows: NDArray[np.int64], centres: FloatArray, normals: FloatArray,
                       faces: FloatArray) -> FloatArray:
    """Fill ``out[rows, :]`` (the columns of every panel of ``faces``) with P_ij;
    parallel over rows above `_PARALLEL_MIN_POINTS`, where threads pay."""
    kernel = _rect_matrix_parallel if rows.shape[0] >= _PARALLEL_MIN_POINTS else _rect_matrix_serial
    return kernel(out, rows, centres, normals, faces)


def rect_flow_velocity(pts: FloatArray, w: FloatArray, faces: FloatArray, uniform: FloatArray, goal: FloatArray,
                       lambda_g: float) -> FloatArray:
    """The fused flow of `flow_velocity` over a face grid."""
    kernel = _rect_velocity_parallel if pts.shape[0] >= _PARALLEL_MIN_POINTS else _rect_velocity_serial
    return kernel(pts, w, faces, uniform, goal, lambda_g)
