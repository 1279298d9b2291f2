"""Compiled evaluation of the panel closed forms (see `planner.panel_integrals`).

The same formulas as `planner._kernels_numpy`, written as scalar loops over
the packed geometry table, so no (N, m, K) temporaries exist: each
point-panel pair is evaluated in registers and, for the weighted sums,
accumulated at once. Large batches run the point loop in parallel; a single
point stays serial (thread start-up would cost more than the work).

Box faces are rectangles (`planner.panel_geometry.FaceGrid`), and for them the
default path uses the cell kernels at the end of this module (`cell_normal_matrix`,
`cell_flow_velocity`): the same closed forms specialised to a rectangle and
split into a vectorised pass over the panels; the per-panel kernels above serve
any other polygon and are the "before" baseline of `panelnav bench planner`.
Every kernel is ``nogil=True`` (the planner service re-solves on a background
thread while another answers) and ``cache=True``.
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
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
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
# `_rect` is the scalar form (2.1x `_pair` on the P matrix, serial, same run);
# the two-pass cell kernels below use it for their rare cases. A variant
# sharing vertex distances between a subdivided face's panels through scratch
# arrays was slower than the register-only form, and was dropped.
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


# ---------------------------------------------------------------------------
# Two-pass cell kernels (`planner.panel_geometry.face_cells`). The same
# formulas as `_rect`, split per target point into
#   1. a pass over the panels with no branches and no calls (the edge
#      fractions' cases, far and near solid-angle arguments are all computed
#      and selected; log1p and atan2 in arithmetic, `_log1p_vec`, `_atan2_vec`),
#      so the compiler runs several panels per vector instruction;
#   2. a pass that combines, and hands the rare cases to `_rect` (a point on
#      an edge line, a near-field product out of range).
# error_model="numpy": a division by zero in a branch not taken gives inf
# instead of a check and a branch per division.
# ---------------------------------------------------------------------------

@intrinsic
def _f64_bits(typingctx, x):
    """The IEEE bits of a float64 as an int64 (a bitcast: vectorises)."""
    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_f64(typingctx, b):
    """The float64 with the given IEEE bits."""
    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: e * _LN2_HI is exact for |e| < 2^11
_LN2_LO = 1.90821492927058770002e-10


@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _log1p_vec(x):
    """log1p(x) for x >= 0 (finite) in arithmetic only, so a loop calling it
    vectorises (libm's log1p is a scalar call). 1 + x = 2^e f, f in [√½, √2)
    from the bits; log f = 2 atanh(s), s = (f - 1)/(f + 1), |s| <= 0.172, by
    its series to s^25 (last term < 1e-19 of the sum); the rounding of 1 + x
    is corrected by (x - (u - 1)) / u. Within 2 ulp of math.log1p (tested)."""
    u = 1.0 + x
    c = (x - (u - 1.0)) / u
    b = _f64_bits(u)
    e = (b >> 52) - 1023
    f = _bits_f64((b & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)
    big = f > 1.4142135623730951
    f = f * 0.5 if big else f
    e = e + 1 if big else e
    s = (f - 1.0) / (f + 1.0)
    s2 = s * s
    p = 2.0 / 25.0
    p = p * s2 + 2.0 / 23.0
    p = p * s2 + 2.0 / 21.0
    p = p * s2 + 2.0 / 19.0
    p = p * s2 + 2.0 / 17.0
    p = p * s2 + 2.0 / 15.0
    p = p * s2 + 2.0 / 13.0
    p = p * s2 + 2.0 / 11.0
    p = p * s2 + 2.0 / 9.0
    p = p * s2 + 2.0 / 7.0
    p = p * s2 + 2.0 / 5.0
    p = p * s2 + 2.0 / 3.0
    ef = float(e)
    return ef * _LN2_HI + ((2.0 * s + s * s2 * p) + (ef * _LN2_LO + c))


@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _atan2_vec(y, x):
    """atan2(y, x) for finite y, x in arithmetic only (vectorises; see
    `_log1p_vec`). t = min/max(|x|, |y|) in [0, 1], reduced by
    atan t = π/4 + atan((t - 1)/(t + 1)) above tan(π/8) to |t| <= 0.415, whose
    series to t^43 is below 1e-18; then the octant and quadrant, signed like y
    (atan2(±0, -1) = ±π as libm). Within 3 ulp of math.atan2 (tested)."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    hi = ay if swap else ax
    lo = ax if swap else ay
    t = lo / hi if hi > 0.0 else 0.0
    red = t > 0.41421356237309503
    t = (t - 1.0) / (t + 1.0) if red else t
    t2 = t * t
    p = 1.0 / 45.0
    p = -p * t2 + 1.0 / 43.0
    p = -p * t2 + 1.0 / 41.0
    p = -p * t2 + 1.0 / 39.0
    p = -p * t2 + 1.0 / 37.0
    p = -p * t2 + 1.0 / 35.0
    p = -p * t2 + 1.0 / 33.0
    p = -p * t2 + 1.0 / 31.0
    p = -p * t2 + 1.0 / 29.0
    p = -p * t2 + 1.0 / 27.0
    p = -p * t2 + 1.0 / 25.0
    p = -p * t2 + 1.0 / 23.0
    p = -p * t2 + 1.0 / 21.0
    p = -p * t2 + 1.0 / 19.0
    p = -p * t2 + 1.0 / 17.0
    p = -p * t2 + 1.0 / 15.0
    p = -p * t2 + 1.0 / 13.0
    p = -p * t2 + 1.0 / 11.0
    p = -p * t2 + 1.0 / 9.0
    p = -p * t2 + 1.0 / 7.0
    p = -p * t2 + 1.0 / 5.0
    p = -p * t2 + 1.0 / 3.0
    a = t - t * t2 * p
    a = a + 0.25 * math.pi if red else a
    a = 0.5 * math.pi - a if swap else a
    a = math.pi - a if math.copysign(1.0, x) < 0.0 else a
    return math.copysign(a, y)




@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _edge_d_select(ra, a, rb, b, h2):
    """`_edge_d` without branches: all three cases computed, one selected."""
    q_a = rb + b
    p_a = (ra + a) * q_a + h2
    q_b = ra - a
    p_b = h2 + (rb - b) * q_b
    p_c = h2 * (q_a + q_b)
    q_c = q_b * q_a
    p = p_a if a >= 0.0 else (p_b if b <= 0.0 else p_c)
    q = q_a if a >= 0.0 else (q_b if b <= 0.0 else q_c)
    return p, q


@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _log_arg_select(pa, qa, pb, qb, two_s):
    """`_log_ratio`'s log1p argument, signed like the result; and whether the
    floored (on an edge) form is needed instead."""
    diff = pb * qa - pa * qb
    pos = diff >= 0.0
    den = pa * (pb + two_s * qb) if pos else pb * (pa + two_s * qa)
    arg = two_s * abs(diff) / den
    floor = pa < _D_FLOOR * qa or pb < _D_FLOOR * qb
    return (arg if pos else -arg), floor


@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _corner_select(xi, eta, r, c):
    num = xi * eta * (xi * xi + eta * eta)
    rc = r + c
    dh = rc * (eta * eta * r + c * xi * xi)
    dv = rc * (xi * xi * r + c * eta * eta)
    okh = dh > 0.0
    okv = dv > 0.0
    return (dh if okh else 1.0), (num if okh else 0.0), (dv if okv else 1.0), (num if okv else 0.0)


@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _cmul_plain(ar, ai, br, bi):
    return ar * br - ai * bi, ar * bi + ai * br


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _cell_pass(x0, x1, x2, cells, gl_out, gm_out, gn_out, direct):
    """Pass 1 for one point over every panel column of ``cells``: grad phi' in
    each panel's frame, and which panels need `_rect` instead."""
    ox = cells[0]
    oy = cells[1]
    oz = cells[2]
    e1x = cells[3]
    e1y = cells[4]
    e1z = cells[5]
    e2x = cells[6]
    e2y = cells[7]
    e2z = cells[8]
    nx = cells[9]
    ny = cells[10]
    nz = cells[11]
    dus = cells[12]
    dvs = cells[13]
    far2s = cells[14]
    for j in range(cells.shape[1]):
        d0 = x0 - ox[j]
        d1 = x1 - oy[j]
        d2 = x2 - oz[j]
        pu = d0 * e1x[j] + d1 * e1y[j] + d2 * e1z[j]
        pv = d0 * e2x[j] + d1 * e2y[j] + d2 * e2z[j]
        z = d0 * nx[j] + d1 * ny[j] + d2 * nz[j]
        du = dus[j]
        dv = dvs[j]
        zz = z * z
        xa = -pu
        xb = du - pu
        ya = -pv
        yb = dv - pv
        xa2 = xa * xa
        xb2 = xb * xb
        ha = ya * ya + zz
        hb = yb * yb + zz
        va = xa2 + zz
        vb = xb2 + zz
        r00 = math.sqrt(xa2 + ha)
        r10 = math.sqrt(xb2 + ha)
        r01 = math.sqrt(xa2 + hb)
        r11 = math.sqrt(xb2 + hb)
        p_bottom, q_bottom = _edge_d_select(r00, xa, r10, xb, ha)
        p_top, q_top = _edge_d_select(r01, xa, r11, xb, hb)
        p_left, q_left = _edge_d_select(r00, ya, r01, yb, va)
        p_right, q_right = _edge_d_select(r10, ya, r11, yb, vb)
        al, floor_l = _log_arg_select(p_left, q_left, p_right, q_right, 2.0 * dv)
        am, floor_m = _log_arg_select(p_bottom, q_bottom, p_top, q_top, 2.0 * du)
        vl = _log1p_vec(abs(al))
        vm = _log1p_vec(abs(am))
        gl_out[j] = vl if al >= 0.0 else -vl
        gm_out[j] = vm if am >= 0.0 else -vm
        # far: both fan triangles as one atan2
        ac = xa * xb + ya * yb + zz
        den1 = r00 * r10 * r11 + (xa * xb + ha) * r11 + ac * r10 + (xb2 + ya * yb + zz) * r00
        den2 = r00 * r11 * r01 + ac * r01 + (xa2 + ya * yb + zz) * r11 + (xb * xa + hb) * r00
        numf = z * du * dv
        yf = numf * (den1 + den2)
        xf = den1 * den2 - numf * numf
        far_ok = den1 > 0.0 and den2 > 0.0
        # near: the edge-form product
        c = abs(z)
        h00r, h00i, v00r, v00i = _corner_select(xa, ya, r00, c)
        h10r, h10i, v10r, v10i = _corner_select(xb, ya, r10, c)
        h01r, h01i, v01r, v01i = _corner_select(xa, yb, r01, c)
        h11r, h11i, v11r, v11i = _corner_select(xb, yb, r11, c)
        pr, pim = _cmul_plain(h00r, h00i, h11r, h11i)
        pr, pim = _cmul_plain(pr, pim, h10r, -h10i)
        pr, pim = _cmul_plain(pr, pim, h01r, -h01i)
        pr, pim = _cmul_plain(pr, pim, v00r, v00i)
        pr, pim = _cmul_plain(pr, pim, v11r, v11i)
        pr, pim = _cmul_plain(pr, pim, v10r, -v10i)
        pr, pim = _cmul_plain(pr, pim, v01r, -v01i)
        size = max(abs(pr), abs(pim))
        near_ok = size > 1e-280 and size < 1e280
        inside = ya <= 0.0 and xb >= 0.0 and yb >= 0.0 and xa <= 0.0
        cu = xa + 0.5 * du
        cv = ya + 0.5 * dv
        far = cu * cu + cv * cv + zz > far2s[j]
        bad = floor_l or floor_m or (far and not far_ok) or (not far and not near_ok and z != 0.0)
        # one atan2 for either branch: far 2 atan2(yf, xf); near atan2 of the
        # product, unwrapped as in `_pair`, signed like z
        angle = _atan2_vec(yf if far else pim, (xf if far else pr) if not bad else 1.0)
        unwrapped = angle + 2.0 * math.pi if (inside or angle < -0.5 * math.pi) else 0.0
        near_omega = unwrapped if angle < 0.0 else angle
        near_omega = near_omega if z > 0.0 else -near_omega
        omega = 2.0 * angle if far else near_omega
        gn_out[j] = 0.0 if z == 0.0 else -omega
        direct[j] = bad


@nb.njit(cache=True, nogil=True, inline="always", error_model="numpy")
def _cell_finish(j, x0, x1, x2, cells, gl_out, gm_out, gn_out, direct):
    """Pass 2 for panel j: (gl, gm, gn) in the panel frame, by `_rect` where pass 1 could not."""
    if direct[j]:
        d0 = x0 - cells[0, j]
        d1 = x1 - cells[1, j]
        d2 = x2 - cells[2, j]
        pu = d0 * cells[3, j] + d1 * cells[4, j] + d2 * cells[5, j]
        pv = d0 * cells[6, j] + d1 * cells[7, j] + d2 * cells[8, j]
        z = d0 * cells[9, j] + d1 * cells[10, j] + d2 * cells[11, j]
        return _rect(pu, pv, z, cells[12, j], cells[13, j], cells[14, j])
    return gl_out[j], gm_out[j], gn_out[j]


def _make_cell_matrix(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel, error_model="numpy")
    def cell_matrix(out, rows, centres, normals, cells, cols):
        """out[r, cols[j]] = n_r · grad phi'_j(c_r) for r in ``rows`` and every
        panel column j of ``cells``; the self term is -2π."""
        m = cells.shape[1]
        for t in loop(rows.shape[0]):
            r = rows[t]
            gl_out = np.empty(m)
            gm_out = np.empty(m)
            gn_out = np.empty(m)
            direct = np.empty(m, dtype=np.bool_)
            x0 = centres[r, 0]
            x1 = centres[r, 1]
            x2 = centres[r, 2]
            n0 = normals[r, 0]
            n1 = normals[r, 1]
            n2 = normals[r, 2]
            _cell_pass(x0, x1, x2, cells, gl_out, gm_out, gn_out, direct)
            for j in range(m):
                col = cols[j]
                if col == r:
                    out[r, col] = -2.0 * math.pi
                    continue
                gl, gm, gn = _cell_finish(j, x0, x1, x2, cells, gl_out, gm_out, gn_out, direct)
                out[r, col] = (gl * (n0 * cells[3, j] + n1 * cells[4, j] + n2 * cells[5, j])
                               + gm * (n0 * cells[6, j] + n1 * cells[7, j] + n2 * cells[8, j])
                               + gn * (n0 * cells[9, j] + n1 * cells[10, j] + n2 * cells[11, j]))
        return out

    return cell_matrix


_cell_matrix_serial = _make_cell_matrix(False)
_cell_matrix_parallel = _make_cell_matrix(True)


def _make_cell_velocity(parallel: bool):
    loop = nb.prange if parallel else range

    @nb.njit(cache=True, nogil=True, parallel=parallel, error_model="numpy")
    def cell_velocity(pts, w, cells, uniform, goal, lambda_g, chunks):
        """u = uniform - λ_g (x - x_g)/|x - x_g|³ - Σ_j w_j grad phi'_j(x) over panel
        columns; the points in ``chunks`` blocks, each with its own scratch rows
        (allocated once per block: for a small map the allocations cost more
        than the arithmetic)."""
        m = cells.shape[1]
        n = pts.shape[0]
        out = np.empty((n, 3))
        size = (n + chunks - 1) // chunks
        for ch in loop(chunks):
            gl_out = np.empty(m)
            gm_out = np.empty(m)
            gn_out = np.empty(m)
            direct = np.empty(m, dtype=np.bool_)
            for p in range(ch * size, min(n, (ch + 1) * size)):
                x0 = pts[p, 0]
                x1 = pts[p, 1]
                x2 = pts[p, 2]
                _cell_pass(x0, x1, x2, cells, gl_out, gm_out, gn_out, direct)
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                for j in range(m):
                    gl, gm, gn = _cell_finish(j, x0, x1, x2, cells, gl_out, gm_out, gn_out, direct)
                    gl *= w[j]
                    gm *= w[j]
                    gn *= w[j]
                    s0 += gl * cells[3, j] + gm * cells[6, j] + gn * cells[9, j]
                    s1 += gl * cells[4, j] + gm * cells[7, j] + gn * cells[10, j]
                    s2 += gl * cells[5, j] + gm * cells[8, j] + gn * cells[11, j]
                g0 = x0 - goal[0]
                g1 = x1 - goal[1]
                g2 = x2 - goal[2]
                rg = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
                kk = -lambda_g / (rg * rg * rg) if rg > 0.0 else -math.inf
                out[p, 0] = uniform[0] + kk * g0 - s0
                out[p, 1] = uniform[1] + kk * g1 - s1
                out[p, 2] = uniform[2] + kk * g2 - s2
        return out

    return cell_velocity


_cell_velocity_serial = _make_cell_velocity(False)
_cell_velocity_parallel = _make_cell_velocity(True)


@nb.njit(cache=True, nogil=True, parallel=True, fastmath={"reassoc", "contract"})
def _pair_times_transpose(V, A):
    n, k = A.shape
    out = np.empty((2, n))
    for i in nb.prange(n):
        s0 = 0.0
        s1 = 0.0
        for j in range(k):
            a = A[i, j]
            s0 += a * V[0, j]
            s1 += a * V[1, j]
        out[0, i] = s0
        out[1, i] = s1
    return out


def pair_times_transpose(V: FloatArray, A: FloatArray) -> FloatArray:
    """``V @ A.T`` for two rows V (2, k) and A (n, k), both cores over A's rows,
    each element of A read once for both rows. Why not BLAS: GMRES's products
    at 2,700 unknowns took 7.5 ms on one BLAS thread, 3.1 ms on two on a quiet
    machine but six times slower than one when the cores are shared (its
    threads spin); numba's threads wait passively. Why the sums may be
    reassociated (``fastmath`` reassoc, contract): summed strictly in A's row
    order, each addition waits for the one before it, and the product took
    3.0 ms, bound by that latency and not by memory; split over vector lanes,
    1.2 ms (both measured at 2,700 on a quiet machine, 2026-12-25). It agrees
    with BLAS to rounding, not bit for bit, as before; only the iterative solve
    (from `planner.panel_cache.ITERATIVE_MIN_PANELS` unknowns) uses it, and that
    solve's true residual is checked."""
    return _pair_times_transpose(V, A)


def cell_normal_matrix(out: FloatArray, rows: NDArray[np.int64], centres: FloatArray, normals: FloatArray,
                       cells: FloatArray, cols: NDArray[np.int64]) -> FloatArray:
    """Fill ``out[rows][:, cols]`` with P_ij (the panel columns of ``cells``,
    `planner.panel_geometry.face_cells`); parallel over rows from
    `_PARALLEL_MIN_POINTS` rows, where threads pay."""
    kernel = _cell_matrix_parallel if rows.shape[0] >= _PARALLEL_MIN_POINTS else _cell_matrix_serial
    return kernel(out, rows, centres, normals, cells, cols)


def cell_flow_velocity(pts: FloatArray, w: FloatArray, cells: FloatArray, uniform: FloatArray, goal: FloatArray,
                       lambda_g: float) -> FloatArray:
    """The fused flow of `flow_velocity` over panel columns."""
    if pts.shape[0] >= _PARALLEL_MIN_POINTS:
        return _cell_velocity_parallel(pts, w, cells, uniform, goal, lambda_g, min(pts.shape[0], 64))
    return _cell_velocity_serial(pts, w, cells, uniform, goal, lambda_g, 1)
