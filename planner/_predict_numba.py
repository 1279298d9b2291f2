"""Compiled escape prediction for the safety monitor (`planner.safety.Predictor`).

The monitor predicts the nominal prefix (at the airspeed flown now) and its
escapes (slowing to the escape airspeed) at every guidance step; in Python
that was a per-sample loop (the lateral autopilot at 10 Hz) plus a dozen
small numpy calls per trajectory, the largest share of a flight's wall time.
This kernel is the same arithmetic in the same order, so it gives the same
trajectories to round-off (the Python path, `Predictor(...,
compiled=False)`, stays the reference the tests compare with).

Output layout: ``prefix`` (M, 3); ``points`` (N, 3), the trajectories one
after another, ``sizes[i]`` points each, ``codes[i]`` naming them (see
`CODES`: the four turns, then the hold escapes in the order given, from 4 on;
`planner.safety.Predictor.names` names them all).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

G = 9.80665
TWO_PI = 2.0 * math.pi
CODES = ("hard_left", "climb_left", "hard_right", "climb_right", "climb")


@nb.njit(cache=True, nogil=True)
def _track(bmax, rmax, tau, heading_gain, tol, v, v_target, speed_keep, tol_v, wv, has_target, target, turn, n,
           every, dt, t0, settle, x, y, heading, bank, out_t, out_x, out_y, m, turn_g):
    """`planner.safety.track_heading`'s loop, writing samples from index ``m``;
    returns (t, x, y, heading, bank, airspeed, samples written so far)."""
    t = t0
    for k in range(1, n + 1):
        v += (v_target - v) * (1.0 - speed_keep)
        if has_target:
            err = (target - heading + math.pi) % TWO_PI - math.pi
            cmd = max(-bmax, min(bmax, math.atan(heading_gain * v / G * err)))
        else:
            cmd = turn * bmax
            err = 0.0
        rate = max(-rmax, min(rmax, (cmd - bank) / tau))
        bank += rate * dt
        heading = (heading + turn_g * math.tan(bank) / v * dt) % TWO_PI
        vh = math.sqrt(max(v * v - wv * wv, 0.0))
        x += vh * math.sin(heading) * dt
        y += vh * math.cos(heading) * dt
        t += dt
        if k % every == 0:
            out_t[m] = t
            out_x[m] = x
            out_y[m] = y
            m += 1
            if settle and abs(cmd - bank) < tol and abs(err) < tol and abs(v - v_target) < tol_v:
                break
    return t, x, y, heading, bank, v, m


@nb.njit(cache=True, nogil=True)
def _settled(tan_bmax, v, vh, turn, x, y, heading, t0, sample_s, out_t, out_x, out_y, m, turn_g):
    """`planner.safety._settled_turn` (one circle), written from index ``m``."""
    omega = turn * turn_g * tan_bmax / v
    period = TWO_PI / abs(omega) * 1.0
    count = math.ceil(period / sample_s)
    r = vh / omega
    ch, sh = math.cos(heading), math.sin(heading)
    for i in range(1, count + 1):
        t = t0 + float(i) * sample_s
        psi = heading + omega * (t - t0)
        out_t[m] = t
        out_x[m] = x + r * (ch - math.cos(psi))
        out_y[m] = y + r * (math.sin(psi) - sh)
        m += 1
    return m


@nb.njit(cache=True, nogil=True)
def predict_kernel(bmax, rmax, tau_bank, heading_gain, tol, tan_bmax, vl, tau_h, dt,
                   v, heading0, bank0, z_start, w_start, origin_e, origin_n, wind_e, wind_n,
                   has_nominal, nom_heading, nom_vrate, n_prefix, every_prefix,
                   sample_s, n_roll, every, with_hard_left, with_hard_right, hold_codes, hold_offsets, hold_abs,
                   hold_durations, hold_n, v_escape, speed_keep, tol_v, turn_g):
    """The whole `Predictor.predict`; see the module docstring for the output.
    Each hold escape ``j`` holds ``hold_abs[j]`` (or, NaN, the heading after the
    prefix plus ``hold_offsets[j]``) for ``hold_durations[j]`` s
    (``hold_n[j]`` steps at most to settle), then turns both ways."""
    # -- nominal prefix (at the airspeed flown now)
    pmax = n_prefix // every_prefix + 1 if has_nominal else 0
    pt = np.empty(pmax)
    px = np.empty(pmax)
    py = np.empty(pmax)
    lx, ly, lh, lb = 0.0, 0.0, heading0, bank0
    t0, z0, w0 = 0.0, z_start, w_start
    mp = 0
    vrate = 0.0
    if has_nominal:
        vrate = max(-vl, min(vl, nom_vrate))
        t0, lx, ly, lh, lb, _v, mp = _track(bmax, rmax, tau_bank, heading_gain, tol, v, v, 1.0, tol_v, vrate, True,
                                            nom_heading, 0.0, n_prefix, every_prefix, dt, 0.0, False, lx, ly, lh, lb,
                                            pt, px, py, 0, turn_g)
    prefix = np.empty((mp, 3))
    for i in range(mp):
        decay = math.exp(-pt[i] / tau_h)
        zp = z0 + vrate * pt[i] + (w0 - vrate) * tau_h * (1.0 - decay)
        prefix[i, 0] = origin_e + px[i] + wind_e * pt[i]
        prefix[i, 1] = origin_n + py[i] + wind_n * pt[i]
        prefix[i, 2] = zp
    if mp:
        decay = math.exp(-pt[mp - 1] / tau_h)
        z_last = z0 + vrate * pt[mp - 1] + (w0 - vrate) * tau_h * (1.0 - decay)
        w_last = vrate + (w0 - vrate) * decay
        z0, w0 = z_last, w_last
    # -- trajectories, buffered: at most 4 + 2 per hold escape
    n_holds = hold_codes.shape[0]
    n_max = 4 + 2 * n_holds
    roll_max = n_roll // every + 1
    circle_max = math.ceil(TWO_PI / abs(turn_g * tan_bmax / max(v, v_escape)) / sample_s) + 1
    straight_max = 2
    for j in range(n_holds):
        straight_max = max(straight_max, hold_n[j] // every + math.ceil(hold_durations[j] / sample_s) + 2)
    cap = n_max * (straight_max + roll_max + circle_max)
    tt = np.empty(cap)
    xx = np.empty(cap)
    yy = np.empty(cap)
    target = np.empty(n_max)
    sizes = np.zeros(n_max, dtype=np.int64)
    codes = np.zeros(n_max, dtype=np.int64)
    k_traj = 0
    m = 0
    for side in range(2):
        turn = -1.0 if side == 0 else 1.0
        if (side == 0 and not with_hard_left) or (side == 1 and not with_hard_right):
            continue
        for climbing in range(2):  # the hard turn, then the climbing turn
            wv = vl if climbing else 0.0
            start = m
            t1, sx, sy, sh, sb, sv, m = _track(bmax, rmax, tau_bank, heading_gain, tol, v, v_escape, speed_keep, tol_v,
                                               wv, False, 0.0, turn, n_roll, every, dt, t0, True, lx, ly, lh, lb,
                                               tt, xx, yy, m, turn_g)
            m = _settled(tan_bmax, sv, math.sqrt(max(sv * sv - wv * wv, 0.0)), turn, sx, sy, sh, t1, sample_s,
                         tt, xx, yy, m, turn_g)
            codes[k_traj], sizes[k_traj], target[k_traj] = 2 * side + climbing, m - start, wv
            k_traj += 1
    st = np.empty(straight_max)
    sxs = np.empty(straight_max)
    sys_ = np.empty(straight_max)
    for j in range(n_holds):
        straight = hold_durations[j]
        hold = lh + hold_offsets[j] if math.isnan(hold_abs[j]) else hold_abs[j]
        ms = 0
        sx, sy, sh, sb, sv = lx, ly, lh, lb, v
        t1 = t0
        if straight > 0.0:
            t1, sx, sy, sh, sb, sv, ms = _track(bmax, rmax, tau_bank, heading_gain, tol, v, v_escape, speed_keep,
                                                tol_v, vl, True, hold, 0.0, hold_n[j], every, dt, t0, True,
                                                sx, sy, sh, sb, st, sxs, sys_, 0, turn_g)
            rest = t0 + straight - t1
            if rest > 1e-9:  # settled: straight on at the escape's airspeed
                nk = math.ceil(rest / sample_s - 1e-9)
                vh = math.sqrt(max(sv * sv - vl * vl, 0.0))
                ve = vh * math.sin(sh)
                vn = vh * math.cos(sh)
                for i in range(1, nk + 1):
                    k = float(i) * sample_s
                    st[ms] = t1 + k
                    sxs[ms] = sx + ve * k
                    sys_[ms] = sy + vn * k
                    ms += 1
                sx, sy = sxs[ms - 1], sys_[ms - 1]
                t1 = st[ms - 1]
        for side in range(2):
            turn = -1.0 if side == 0 else 1.0
            start = m
            for i in range(ms):
                tt[m], xx[m], yy[m] = st[i], sxs[i], sys_[i]
                m += 1
            t2, x2, y2, h2, _b2, v2, m = _track(bmax, rmax, tau_bank, heading_gain, tol, sv, v_escape, speed_keep,
                                                tol_v, vl, False, 0.0, turn, n_roll, every, dt, t1, True,
                                                sx, sy, sh, sb, tt, xx, yy, m, turn_g)
            m = _settled(tan_bmax, v2, math.sqrt(max(v2 * v2 - vl * vl, 0.0)), turn, x2, y2, h2, t2, sample_s,
                         tt, xx, yy, m, turn_g)
            codes[k_traj], sizes[k_traj], target[k_traj] = hold_codes[j], m - start, vl
            k_traj += 1
    points = np.empty((m, 3))
    i = 0
    for j in range(k_traj):
        w = target[j]
        for _ in range(sizes[j]):
            ts = tt[i] - t0
            decay = math.exp(-ts / tau_h)
            points[i, 0] = origin_e + xx[i] + wind_e * tt[i]
            points[i, 1] = origin_n + yy[i] + wind_n * tt[i]
            points[i, 2] = z0 + w * ts + (w0 - w) * tau_h * (1.0 - decay)
            i += 1
    return prefix, points, sizes[:k_traj], codes[:k_traj]


@nb.njit(cache=True, nogil=True, inline="always")
def _clearance(points, i, centre, cos, sin, half, top):
    """Distance of point ``i`` to the nearest box (0 inside; inf with no boxes)."""
    best = np.inf
    for j in range(centre.shape[0]):
        de = points[i, 0] - centre[j, 0]
        dn = points[i, 1] - centre[j, 1]
        qx = max(abs(cos[j] * de + sin[j] * dn) - half[j, 0], 0.0)
        qy = max(abs(cos[j] * dn - sin[j] * de) - half[j, 1], 0.0)
        qz = max(points[i, 2] - top[j], 0.0)
        d = qx * qx + qy * qy + qz * qz
        if d < best:
            best = d
    return math.sqrt(best)


@nb.njit(cache=True, nogil=True)
def box_clearance(points, centre, cos, sin, half, top):
    """`planner.safety.BoxArrays.clearance`, one point at a time (no (N, boxes) temporaries)."""
    n = points.shape[0]
    out = np.empty(n)
    for i in range(n):
        out[i] = _clearance(points, i, centre, cos, sin, half, top)
    return out


@nb.njit(cache=True, nogil=True)
def clearance_minima(points, sizes, centre, cos, sin, half, top):
    """For trajectories stored one after another in ``points`` (``sizes[k]``
    points each): each one's smallest clearance (`box_clearance`) and the index
    within it of its first point inside a box (-1: none). What the monitor
    scores an escape by, without the clearances of every point as an array."""
    mins = np.empty(sizes.shape[0])
    firsts = np.full(sizes.shape[0], -1, dtype=np.int64)
    i = 0
    for k in range(sizes.shape[0]):
        best = np.inf
        for q in range(sizes[k]):
            d = _clearance(points, i, centre, cos, sin, half, top)
            if d < best:
                best = d
            if d <= 0.0 and firsts[k] < 0:
                firsts[k] = q
            i += 1
        mins[k] = best
    return mins, firsts


@nb.njit(cache=True, nogil=True)
def conservative_boxes(viewer_e, viewer_n, centre, cos, sin, half, top, depth_m, bridge_m, expand_m):
    """`planner.safety.BoxArrays.conservative` on arrays, operation for
    operation (so bit for bit the same): (centre, half, top) of the boxes with
    each footprint side shorter than ``depth_m`` grown to it away from the
    viewer, each length ``bridge_m`` longer, everything ``expand_m`` larger."""
    n = centre.shape[0]
    c_out = centre.copy()
    h_out = half.copy()
    half_depth = depth_m / 2
    for j in range(n):
        if depth_m > 0.0:
            de = viewer_e - centre[j, 0]
            dn = viewer_n - centre[j, 1]
            along = cos[j] * de + sin[j] * dn
            across = -sin[j] * de + cos[j] * dn
            grow_l = half_depth - half[j, 0] if half[j, 0] < half_depth else 0.0
            grow_w = half_depth - half[j, 1] if half[j, 1] < half_depth else 0.0
            shift_l = -math.copysign(grow_l, along)
            shift_w = -math.copysign(grow_w, across)
            c_out[j, 0] += cos[j] * shift_l - sin[j] * shift_w
            c_out[j, 1] += sin[j] * shift_l + cos[j] * shift_w
            if half[j, 0] < half_depth:
                h_out[j, 0] = half_depth
            if half[j, 1] < half_depth:
                h_out[j, 1] = half_depth
        h_out[j, 0] += bridge_m
        h_out[j, 0] += expand_m
        h_out[j, 1] += expand_m
    return c_out, h_out, top + expand_m
