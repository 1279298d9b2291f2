"""Compiled gap closing and 8-connected labelling for the local map
(`planner.local_map.LocalMap._cluster_boxes`).

The map re-clusters after nearly every scan that sees an obstacle; scipy's
``binary_closing`` + ``maximum_filter`` + ``label`` cost a few hundred
microseconds a call on a 30 x 30 grid, almost all of it call overhead. This is
the same morphology (a 3 x 3 structure iterated ``k`` times, outside the grid
empty, as scipy's defaults) and the same labels (numbered in raster order of
each component's first cell, as scipy numbers them), tested against scipy.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def close_and_label_region(h, k):
    """`close_and_label` on the only part of the grid it can change: (heights,
    labels, count, i0, j0), the first two of the region that starts at grid
    cell (i0, j0) -- the occupied cells' bounding box grown by k, clipped to
    the grid (nothing outside it can be reached by k dilations). Cells outside
    the region are free with label 0, and the labels are the whole grid's
    (raster order within the region is the grid's). An empty grid gives a
    0 x 0 region.

    The work arrays are the region's size: a 200 x 200 map holding one wall
    costs what the wall's corner of the grid costs, not five full grids
    allocated and cleared."""
    n0, n1 = h.shape
    i_lo, i_hi, j_lo, j_hi = n0, -1, n1, -1
    for i in range(n0):
        for j in range(n1):
            if h[i, j] > 0.0:
                i_lo, i_hi = min(i_lo, i), max(i_hi, i)
                j_lo, j_hi = min(j_lo, j), max(j_hi, j)
    if i_hi < 0:
        return np.zeros((0, 0)), np.zeros((0, 0), dtype=np.int64), 0, 0, 0
    i0, i1 = max(i_lo - k, 0), min(i_hi + k + 1, n0)  # the region: rows i0..i1-1, columns j0..j1-1
    j0, j1 = max(j_lo - k, 0), min(j_hi + k + 1, n1)
    r0, r1 = i1 - i0, j1 - j0
    occ = np.zeros((r0, r1), dtype=np.bool_)
    for a in range(r0):
        for b in range(r1):
            occ[a, b] = h[i0 + a, j0 + b] > 0.0
    cur = occ.copy()
    for _ in range(k):  # dilation: any cell of the 3 x 3 neighbourhood (it never leaves the region)
        nxt = np.zeros((r0, r1), dtype=np.bool_)
        for a in range(r0):
            for b in range(r1):
                if cur[a, b]:
                    for x in range(max(a - 1, 0), min(a + 2, r0)):
                        for y in range(max(b - 1, 0), min(b + 2, r1)):
                            nxt[x, y] = True
        cur = nxt
    for _ in range(k):  # erosion: every cell of the 3 x 3 neighbourhood; outside the region (and grid) empty
        nxt = np.zeros((r0, r1), dtype=np.bool_)
        for a in range(1, r0 - 1):
            for b in range(1, r1 - 1):
                keep = True
                for x in range(a - 1, a + 2):
                    for y in range(b - 1, b + 2):
                        if not cur[x, y]:
                            keep = False
                nxt[a, b] = keep
        cur = nxt
    out = np.zeros((r0, r1))
    for a in range(r0):
        for b in range(r1):
            i, j = i0 + a, j0 + b
            if occ[a, b]:
                out[a, b] = h[i, j]
            elif cur[a, b]:
                best = 0.0  # heights are >= 0: the clipped window's maximum is the reflected one's
                for x in range(max(i - k, 0), min(i + k + 1, n0)):
                    for y in range(max(j - k, 0), min(j + k + 1, n1)):
                        if h[x, y] > best:
                            best = h[x, y]
                out[a, b] = best
    labels = np.zeros((r0, r1), dtype=np.int64)
    stack = np.empty(r0 * r1 * 2, dtype=np.int64)
    count = 0
    for a in range(r0):
        for b in range(r1):
            if (occ[a, b] or cur[a, b]) and labels[a, b] == 0:
                count += 1
                labels[a, b] = count
                stack[0], stack[1] = a, b
                top = 2
                while top:
                    top -= 2
                    ca, cb = stack[top], stack[top + 1]
                    for x in range(max(ca - 1, 0), min(ca + 2, r0)):
                        for y in range(max(cb - 1, 0), min(cb + 2, r1)):
                            if (occ[x, y] or cur[x, y]) and labels[x, y] == 0:
                                labels[x, y] = count
                                stack[top], stack[top + 1] = x, y
                                top += 2
    return out, labels, count, i0, j0


@nb.njit(cache=True, nogil=True)
def close_and_label(h, k):
    """(heights, labels, count): ``h`` > 0 with gaps of up to 2k cells closed,
    closed cells taking the tallest height within k cells; labels 1..count of
    the 8-connected components (0 = free), numbered in raster order of each
    component's first cell as scipy numbers them. The whole grid's arrays of
    `close_and_label_region`."""
    region, region_labels, count, i0, j0 = close_and_label_region(h, k)
    out = np.zeros(h.shape)
    labels = np.zeros(h.shape, dtype=np.int64)
    r0, r1 = region.shape
    out[i0:i0 + r0, j0:j0 + r1] = region
    labels[i0:i0 + r0, j0:j0 + r1] = region_labels
    return out, labels, count


@nb.njit(cache=True, nogil=True)
def column_heights(seen_top, hit_max, sensor_top, hit_only):
    """`planner.local_map.LocalMap.heights` in one pass: the seen top (or the
    highest hit, if higher) where a top was seen, else the highest hit, or
    with ``hit_only`` False the fan-top bound where there is one."""
    n0, n1 = hit_max.shape
    out = np.empty((n0, n1))
    for i in range(n0):
        for j in range(n1):
            hit = hit_max[i, j]
            if seen_top[i, j] > 0.0:
                top = seen_top[i, j]
                out[i, j] = top if top >= hit or top != top else hit
            elif not hit_only and sensor_top[i, j] > 0.0:
                fan = sensor_top[i, j]
                out[i, j] = fan if fan >= hit or fan != fan else hit
            else:
                out[i, j] = hit
    return out


# -- minimum-area rectangle, as GEOS computes it ---------------------------------------------------------------
# `LocalMap._pieces` fits one rectangle per cluster and per cut piece; through shapely each costs ~100 us of
# object construction for a few microseconds of geometry. The functions below are GEOS 3.12+'s
# MinimumAreaRectangle (rotating calipers over the convex hull, JTS's algorithm) operation by operation, so the
# rectangle comes out with the same corners in the same order, bit for bit: the boxes and the flights stay as
# they were. The hull's vertices are cell corners (integer multiples of the cell size), so the hull itself is
# exact; the line intersections are GEOS's double-double ones, and so are the orientation tests on projected
# points that double precision cannot decide (`_orientation_dd`; about one cluster in a hundred, one cut in
# five). Tested against shapely on random clusters and on clusters recorded in flights.

_DP_SAFE_EPSILON = 1e-15


@nb.njit(cache=True, nogil=True)
def _orientation(ax, ay, bx, by, cx, cy):
    """GEOS's orientation filter: 1 left, -1 right, 0 collinear, 2 undecided in double precision."""
    detleft = (ax - cx) * (by - cy)
    detright = (ay - cy) * (bx - cx)
    det = detleft - detright
    if detleft > 0.0:
        if detright <= 0.0:
            return (det > 0.0) - (det < 0.0)
        detsum = detleft + detright
    elif detleft < 0.0:
        if detright >= 0.0:
            return (det > 0.0) - (det < 0.0)
        detsum = -detleft - detright
    else:
        return (det > 0.0) - (det < 0.0)
    errbound = _DP_SAFE_EPSILON * detsum
    if det >= errbound or -det >= errbound:
        return (det > 0.0) - (det < 0.0)
    return 2


@nb.njit(cache=True, nogil=True)
def _hull_cw(px, py):
    """Convex hull without collinear vertices, clockwise from the lowest (then leftmost) point, as GEOS's
    ConvexHull returns it; exact for the integer-valued corners (monotone chain on exact determinants)."""
    n = px.shape[0]
    xs = px.copy()
    ys = py.copy()
    order = np.argsort(ys, kind="mergesort")  # lexicographic (x, y): stable sorts by y, then by x
    order = order[np.argsort(xs[order], kind="mergesort")]
    hx = np.empty(2 * n + 1)
    hy = np.empty(2 * n + 1)
    k = 0
    last_x, last_y = np.nan, np.nan
    for t in range(n):  # lower chain (counter-clockwise)
        i = order[t]
        x, y = xs[i], ys[i]
        if x == last_x and y == last_y:
            continue
        last_x, last_y = x, y
        while k >= 2 and (hx[k - 1] - hx[k - 2]) * (y - hy[k - 2]) - (hy[k - 1] - hy[k - 2]) * (x - hx[k - 2]) <= 0.0:
            k -= 1
        hx[k], hy[k] = x, y
        k += 1
    lower = k + 1
    last_x, last_y = np.nan, np.nan
    for t in range(n - 2, -1, -1):  # upper chain
        i = order[t]
        x, y = xs[i], ys[i]
        if x == last_x and y == last_y:
            continue
        last_x, last_y = x, y
        while k >= lower and ((hx[k - 1] - hx[k - 2]) * (y - hy[k - 2])
                              - (hy[k - 1] - hy[k - 2]) * (x - hx[k - 2])) <= 0.0:
            k -= 1
        hx[k], hy[k] = x, y
        k += 1
    m = k - 1  # counter-clockwise, first == last
    start = 0
    for t in range(1, m):
        if hy[t] < hy[start] or (hy[t] == hy[start] and hx[t] < hx[start]):
            start = t
    rx = np.empty(m + 1)
    ry = np.empty(m + 1)
    for t in range(m):  # reversed: clockwise, from the start vertex
        s = (start - t) % m
        rx[t], ry[t] = hx[s], hy[s]
    rx[m], ry[m] = rx[0], ry[0]
    return rx, ry


@nb.njit(cache=True, nogil=True)
def _perp(px, py, ax, ay, bx, by):
    """GEOS Distance::pointToLinePerpendicular."""
    s = ((ay - py) * (bx - ax) - (ax - px) * (by - ay)) / ((bx - ax) * (bx - ax) + (by - ay) * (by - ay))
    return abs(s) * np.sqrt((bx - ax) * (bx - ax) + (by - ay) * (by - ay))


@nb.njit(cache=True, nogil=True)
def _oriented(rx, ry, i, ax, ay, bx, by, orient):
    """GEOS MinimumAreaRectangle::orientedDistance of vertex i from segment a-b (the orientation in
    double-double where double precision cannot decide it, as GEOS does)."""
    d = _perp(rx[i], ry[i], ax, ay, bx, by)
    if orient == 0:
        return abs(d)
    o = _orientation(ax, ay, bx, by, rx[i], ry[i])
    if o == 2:
        o = _orientation_dd(ax, ay, bx, by, rx[i], ry[i])
    if o < 0:
        return -d
    return d


@nb.njit(cache=True, nogil=True)
def _furthest(rx, ry, ax, ay, bx, by, start, orient):
    """GEOS MinimumAreaRectangle::findFurthestVertex."""
    m = rx.shape[0] - 1
    max_d = _oriented(rx, ry, start, ax, ay, bx, by, orient)
    next_d = max_d
    max_i = start
    next_i = max_i
    while True:
        if orient == 0:
            further = abs(next_d) >= abs(max_d)
        elif orient == 1:
            further = next_d >= max_d
        else:
            further = next_d <= max_d
        if not further:
            break
        max_d = next_d
        max_i = next_i
        next_i = max_i + 1
        if next_i >= m:
            next_i = 0
        if next_i == start:
            break
        next_d = _oriented(rx, ry, next_i, ax, ay, bx, by, orient)
    return max_i


@nb.njit(cache=True, nogil=True)
def _standard_line(a, b, c):
    """GEOS Rectangle::createLineForStandardEquation: two points of a·x + b·y = c."""
    if abs(b) > abs(a):
        return 0.0, c / b, 1.0, c / b - a / b
    return c / a, 0.0, c / a - b / a, 1.0


_SPLIT = 134217729.0  # 2^27 + 1, Dekker's split (GEOS math::DD)


@nb.njit(cache=True, nogil=True)
def _dd_add(hi, lo, yhi, ylo):
    """GEOS DD::selfAdd(yhi, ylo)."""
    S = hi + yhi
    T = lo + ylo
    e = S - hi
    f = T - lo
    s = S - e
    t = T - f
    s = (yhi - e) + (hi - s)
    t = (ylo - f) + (lo - t)
    e = s + T
    H = S + e
    h = e + (S - H)
    e = t + h
    zhi = H + e
    zlo = e + (H - zhi)
    return zhi, zlo


@nb.njit(cache=True, nogil=True)
def _dd_sub(hi, lo, yhi, ylo):
    """GEOS DD::selfSubtract (an add of the negation)."""
    return _dd_add(hi, lo, -1.0 * yhi, -1.0 * ylo)


@nb.njit(cache=True, nogil=True)
def _dd_mul(hi, lo, yhi, ylo):
    """GEOS DD::selfMultiply."""
    C = _SPLIT * hi
    hx = C - hi
    c = _SPLIT * yhi
    hx = C - hx
    tx = hi - hx
    hy = c - yhi
    C = hi * yhi
    hy = c - hy
    ty = yhi - hy
    c = ((((hx * hy - C) + hx * ty) + tx * hy) + tx * ty) + (hi * ylo + lo * yhi)
    zhi = C + c
    hx = C - zhi
    zlo = c + hx
    return zhi, zlo


@nb.njit(cache=True, nogil=True)
def _dd_div(hi, lo, yhi, ylo):
    """GEOS DD::selfDivide."""
    C = hi / yhi
    c = _SPLIT * C
    hc = c - C
    u = _SPLIT * yhi
    hc = c - hc
    tc = C - hc
    hy = u - yhi
    U = C * yhi
    hy = u - hy
    ty = yhi - hy
    u = (((hc * hy - U) + hc * ty) + tc * hy) + tc * ty
    c = ((((hi - U) - u) + lo) - C * ylo) / yhi
    u = C + c
    return u, (C - u) + c


@nb.njit(cache=True, nogil=True)
def _orientation_dd(ax, ay, bx, by, cx, cy):
    """GEOS CGAlgorithmsDD::orientationIndex past its filter: the sign of the
    determinant of (b - a, c - b) in double-double (1 left, -1 right, 0 collinear)."""
    x1h, x1l = _dd_add(bx, 0.0, -ax, 0.0)
    y1h, y1l = _dd_add(by, 0.0, -ay, 0.0)
    x2h, x2l = _dd_add(cx, 0.0, -bx, 0.0)
    y2h, y2l = _dd_add(cy, 0.0, -by, 0.0)
    ah, al = _dd_mul(x1h, x1l, y2h, y2l)
    bh, bl = _dd_mul(y1h, y1l, x2h, x2l)
    dh, dl = _dd_sub(ah, al, bh, bl)
    if dh < 0.0 or (dh == 0.0 and dl < 0.0):
        return -1
    if dh > 0.0 or (dh == 0.0 and dl > 0.0):
        return 1
    return 0


@nb.njit(cache=True, nogil=True)
def _intersection_dd(p1x, p1y, p2x, p2y, q1x, q1y, q2x, q2y):
    """GEOS CGAlgorithmsDD::intersection of two lines, in double-double."""
    pxh, pxl = _dd_sub(p1y, 0.0, p2y, 0.0)
    pyh, pyl = _dd_sub(p2x, 0.0, p1x, 0.0)
    ah, al = _dd_mul(p1x, 0.0, p2y, 0.0)
    bh, bl = _dd_mul(p2x, 0.0, p1y, 0.0)
    pwh, pwl = _dd_sub(ah, al, bh, bl)
    qxh, qxl = _dd_sub(q1y, 0.0, q2y, 0.0)
    qyh, qyl = _dd_sub(q2x, 0.0, q1x, 0.0)
    ah, al = _dd_mul(q1x, 0.0, q2y, 0.0)
    bh, bl = _dd_mul(q2x, 0.0, q1y, 0.0)
    qwh, qwl = _dd_sub(ah, al, bh, bl)
    ah, al = _dd_mul(pyh, pyl, qwh, qwl)
    bh, bl = _dd_mul(qyh, qyl, pwh, pwl)
    xh, xl = _dd_sub(ah, al, bh, bl)
    ah, al = _dd_mul(qxh, qxl, pwh, pwl)
    bh, bl = _dd_mul(pxh, pxl, qwh, qwl)
    yh, yl = _dd_sub(ah, al, bh, bl)
    ah, al = _dd_mul(pxh, pxl, qyh, qyl)
    bh, bl = _dd_mul(qxh, qxl, pyh, pyl)
    wh, wl = _dd_sub(ah, al, bh, bl)
    rh, rl = _dd_div(xh, xl, wh, wl)
    sh, sl = _dd_div(yh, yl, wh, wl)
    return rh + rl, sh + sl


@nb.njit(cache=True, nogil=True)
def min_area_rectangle(points):
    """The 5 x 2 closed ring GEOS's minimum_rotated_rectangle gives for the points (at least three not on
    one line, integer-valued)."""
    rx, ry = _hull_cw(points[:, 0].copy(), points[:, 1].copy())
    m = rx.shape[0] - 1
    best = np.inf
    b_base, b_diam, b_left, b_right = -1, -1, -1, -1
    diam, left, right = 1, 1, -1
    for i in range(m):
        ax, ay, bx, by = rx[i], ry[i], rx[i + 1], ry[i + 1]
        diam = _furthest(rx, ry, ax, ay, bx, by, diam, 0)
        qx, qy = rx[diam], ry[diam]
        if (qx == ax and qy == ay) or (qx == bx and qy == by):
            sx, sy = qx, qy
        else:
            dx, dy = bx - ax, by - ay
            r = ((qx - ax) * dx + (qy - ay) * dy) / (dx * dx + dy * dy)
            sx, sy = ax + r * (bx - ax), ay + r * (by - ay)
        left = _furthest(rx, ry, sx, sy, qx, qy, left, 1)
        if i == 0:
            right = diam
        right = _furthest(rx, ry, sx, sy, qx, qy, right, -1)
        width = _perp(rx[left], ry[left], sx, sy, qx, qy) + _perp(rx[right], ry[right], sx, sy, qx, qy)
        area = np.sqrt((qx - sx) * (qx - sx) + (qy - sy) * (qy - sy)) * width
        if area < best:
            best = area
            b_base, b_diam, b_left, b_right = i, diam, left, right
    # Rectangle::createFromSidePts
    brx, bry = rx[b_base], ry[b_base]
    blx, bly = rx[b_base + 1], ry[b_base + 1]
    opx, opy = rx[b_diam], ry[b_diam]
    lsx, lsy = rx[b_left], ry[b_left]
    rsx, rsy = rx[b_right], ry[b_right]
    dx, dy = blx - brx, bly - bry
    base_c = dx * bry - dy * brx
    opp_c = dx * opy - dy * opx
    left_c = -dy * lsy - dx * lsx
    right_c = -dy * rsy - dx * rsx
    b0x, b0y, b1x, b1y = _standard_line(-dy, dx, base_c)
    o0x, o0y, o1x, o1y = _standard_line(-dy, dx, opp_c)
    l0x, l0y, l1x, l1y = _standard_line(-dx, -dy, left_c)
    r0x, r0y, r1x, r1y = _standard_line(-dx, -dy, right_c)
    out = np.empty((5, 2))
    if rsx == brx and rsy == bry:
        out[0, 0], out[0, 1] = brx, bry
    else:
        out[0, 0], out[0, 1] = _intersection_dd(b0x, b0y, b1x, b1y, r0x, r0y, r1x, r1y)
    if lsx == blx and lsy == bly:
        out[1, 0], out[1, 1] = blx, bly
    else:
        out[1, 0], out[1, 1] = _intersection_dd(b0x, b0y, b1x, b1y, l0x, l0y, l1x, l1y)
    if lsx == opx and lsy == opy:
        out[2, 0], out[2, 1] = opx, opy
    else:
        out[2, 0], out[2, 1] = _intersection_dd(o0x, o0y, o1x, o1y, l0x, l0y, l1x, l1y)
    if rsx == opx and rsy == opy:
        out[3, 0], out[3, 1] = opx, opy
    else:
        out[3, 0], out[3, 1] = _intersection_dd(o0x, o0y, o1x, o1y, r0x, r0y, r1x, r1y)
    out[4] = out[0]
    return out


@nb.njit(cache=True, nogil=True)
def ring_area(ring):
    """GEOS Area::ofRing (absolute) of a closed ring, as shapely's ``area`` computes it."""
    n = ring.shape[0]
    x0 = ring[0, 0]
    s = 0.0
    for i in range(1, n - 1):
        s += (ring[i, 0] - x0) * (ring[i - 1, 1] - ring[i + 1, 1])
    return abs(s / 2.0)


@nb.njit(cache=True, nogil=True)
def cell_corners(cells, ai, aj, c):
    """The four corners of every cell in world coordinates, as an (4n, 2) array in
    `LocalMap._corners`'s order (all cells' (0, 0) corners, then (0, c), (c, 0), (c, c)): the
    same values, in one call instead of four column stacks and a concatenation per fitted
    rectangle."""
    n = cells.shape[0]
    out = np.empty((4 * n, 2))
    t = 0
    for dx in (0.0, c):
        for dy in (0.0, c):
            for k in range(n):
                out[t, 0] = (ai + cells[k, 0]) * c + dx
                out[t, 1] = (aj + cells[k, 1]) * c + dy
                t += 1
    return out


@nb.njit(cache=True, nogil=True)
def _np_max(a, b):
    """``np.maximum(a, b)`` for two floats (NaN wins)."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@nb.njit(cache=True, nogil=True)
def add_hits(hit_max, seen_top, sensor_top, ie, jn, a0, a1, z_hit, top_seen, z_upper, z_fan):
    """One scan's hits into the three grids (`LocalMap.update`), as its ``np.maximum.at`` calls did it, in one
    pass and without the masks' temporaries; returns whether any cell's value changed (then the boxes must be
    re-read). Hits outside the window (world cell - anchor (a0, a1) off the grid) are dropped."""
    n0, n1 = hit_max.shape
    changed = False
    for k in range(ie.shape[0]):
        i = ie[k] - a0
        j = jn[k] - a1
        if i < 0 or i >= n0 or j < 0 or j >= n1:
            continue
        old = hit_max[i, j]
        new = _np_max(old, z_hit[k])
        if new != old or old != old:
            changed = True
        hit_max[i, j] = new
        if top_seen[k]:
            old = seen_top[i, j]
            new = _np_max(old, _np_max(z_upper[k], z_hit[k]))
            if new != old or old != old:
                changed = True
            seen_top[i, j] = new
        else:
            old = sensor_top[i, j]
            new = _np_max(old, z_fan[k])
            if new != old or old != old:
                changed = True
            sensor_top[i, j] = new
    return changed


@nb.njit(cache=True, nogil=True)
def sweep_fan(swept, anchor_i, anchor_j, cell, east0, north0, heading, az0, res, n_rays, hit_az, hit_horizontal,
              step, max_range):
    """Mark ``swept`` (the window, grid cell [0, 0] at world cell (anchor_i,
    anchor_j)) along rays ``res`` apart from azimuth ``az0`` (relative to
    ``heading``, clockwise), from (east0, north0), every ``step`` metres, while
    one cell short of ``max_range`` or of the nearest hit (horizontal distance)
    of that ray or the rays either side (`planner.local_map.LocalMap._sweep`)."""
    reach = np.full(n_rays, max_range)
    for h in range(hit_az.shape[0]):
        r0 = int(np.rint((hit_az[h] - az0) / res))
        for r in range(max(r0 - 1, 0), min(r0 + 2, n_rays)):
            reach[r] = min(reach[r], hit_horizontal[h])
    n0, n1 = swept.shape
    for r in range(n_rays):
        b = heading + az0 + r * res
        se, ce = np.sin(b), np.cos(b)
        stop = reach[r] - cell
        k = 0
        while step + k * step < stop:
            d = step + k * step
            i = int(np.floor((east0 + d * se) / cell)) - anchor_i
            j = int(np.floor((north0 + d * ce) / cell)) - anchor_j
            if 0 <= i < n0 and 0 <= j < n1:
                swept[i, j] = True
            k += 1


@nb.njit(cache=True, nogil=True)
def unswept_run(swept, anchor_i, anchor_j, cell, centre, u, half, steps, sign):
    """For each box (footprint ``centre``, length axis ``u``, half length ``half``),
    how far its ``sign`` end carries on over cells not swept: the last of
    ``steps`` before the first swept cell along the axis (0 if the first step
    is swept; outside the window counts as not swept): the cells
    `planner.local_map.LocalMap.swept_at` reads, walked one box at a time and
    stopped at the first swept one."""
    n0, n1 = swept.shape
    out = np.zeros(centre.shape[0])
    for b in range(centre.shape[0]):
        end_e = centre[b, 0] + (sign * half[b]) * u[b, 0]
        end_n = centre[b, 1] + (sign * half[b]) * u[b, 1]
        first = steps.shape[0]
        for k in range(steps.shape[0]):
            i = int(np.floor((end_e + (sign * steps[k]) * u[b, 0]) / cell)) - anchor_i
            j = int(np.floor((end_n + (sign * steps[k]) * u[b, 1]) / cell)) - anchor_j
            if 0 <= i < n0 and 0 <= j < n1 and swept[i, j]:
                first = k
                break
        out[b] = steps[first - 1] if first > 0 else 0.0
    return out


@nb.njit(cache=True, nogil=True)
def cells_by_label(labels, count):
    """The labelled cells as (row, column) pairs, grouped by label (1..count) and
    in raster order within each label, and where each label's run ends: what a
    stable sort of the labels' flat indices gives, in one pass."""
    n0, n1 = labels.shape
    runs = np.zeros(count + 1, dtype=np.int64)
    for i in range(n0):
        for j in range(n1):
            if labels[i, j]:
                runs[labels[i, j]] += 1
    ends = np.cumsum(runs[1:])
    fill = np.zeros(count + 1, dtype=np.int64)
    fill[1:] = ends - runs[1:]
    cells = np.empty((ends[-1] if count else 0, 2), dtype=np.int64)
    for i in range(n0):
        for j in range(n1):
            lab = labels[i, j]
            if lab:
                cells[fill[lab], 0] = i
                cells[fill[lab], 1] = j
                fill[lab] += 1
    return cells, ends


@nb.njit(cache=True, nogil=True)
def split_pieces(cells, ai, aj, c, min_fill, max_depth, tie):
    """`planner.local_map.LocalMap._pieces` in one compiled pass, for integral
    cell corners: (cells, ends, rings, tied). ``cells`` come back grouped by
    piece, in the order the recursion yields the pieces, each piece's cells
    in the order they had in the cluster; ``ends`` are where each piece's
    run ends and ``rings`` its 5 x 2 rectangle (`min_area_rectangle`);
    ``tied``: some cut had a cell centre within ``tie`` of it (the pieces
    are then valid only at this window position).

    The cell centres' positions along a cut's axis are the same BLAS product
    as numpy's ``(cells + 0.5) @ axis`` (a plain sum differs in the last bit
    for a quarter of the cells, and a cell on a cut goes to the side that
    last bit says). The recursion is a depth-first stack: a piece's
    sub-pieces, cut side first (below the cut, then at or above it),
    connected components in scipy's label order, come before its next
    sibling, as the recursive form yields them."""
    n = cells.shape[0]
    cap = n * (max_depth + 2)
    buf = np.empty((cap, 2), dtype=np.int64)  # every segment's cells; a cut appends its parts
    buf[:n] = cells
    used = n
    stack = np.empty((cap + 1, 3), dtype=np.int64)  # (start, end, depth) of segments still to visit
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, n, 0
    top = 1
    leaf_start = np.empty(n, dtype=np.int64)
    leaf_end = np.empty(n, dtype=np.int64)
    rings = np.empty((n, 5, 2))
    leaves = 0
    tied = False
    c2 = c * c
    axis = np.empty(2)
    while top:
        top -= 1
        s, e, depth = stack[top, 0], stack[top, 1], stack[top, 2]
        seg = buf[s:e]
        m = e - s
        ring = min_area_rectangle(cell_corners(seg, ai, aj, c))
        if m <= 2 or depth >= max_depth or min_fill <= 0.0 or m * c2 >= min_fill * ring_area(ring):
            leaf_start[leaves], leaf_end[leaves] = s, e
            rings[leaves] = ring
            leaves += 1
            continue
        ax, ay = ring[1, 0] - ring[0, 0], ring[1, 1] - ring[0, 1]
        bx, by = ring[2, 0] - ring[1, 0], ring[2, 1] - ring[1, 1]
        if not np.hypot(ax, ay) >= np.hypot(bx, by):
            ax, ay = bx, by
        length = np.hypot(ax, ay)
        axis[0], axis[1] = ax / length, ay / length
        along = np.dot(seg.astype(np.float64) + 0.5, axis)
        cut = 0.5 * (along.min() + along.max())
        for k in range(m):
            if abs(along[k] - cut) < tie:
                tied = True
        first_child = top
        for side in range(2):
            below = side == 0
            i_lo, i_hi, j_lo, j_hi = seg[0, 0], seg[0, 0], seg[0, 1], seg[0, 1]
            count_side = 0
            for k in range(m):
                if (along[k] < cut) == below:
                    if count_side == 0:
                        i_lo, i_hi, j_lo, j_hi = seg[k, 0], seg[k, 0], seg[k, 1], seg[k, 1]
                    count_side += 1
                    i_lo, i_hi = min(i_lo, seg[k, 0]), max(i_hi, seg[k, 0])
                    j_lo, j_hi = min(j_lo, seg[k, 1]), max(j_hi, seg[k, 1])
            if count_side == 0:
                continue
            grid = np.zeros((i_hi - i_lo + 1, j_hi - j_lo + 1))
            for k in range(m):
                if (along[k] < cut) == below:
                    grid[seg[k, 0] - i_lo, seg[k, 1] - j_lo] = 1.0
            # the grid is the part's bounding box, so the region is all of it: its labels need no copy
            _, labels, count, _, _ = close_and_label_region(grid, 0)
            for lab in range(1, count + 1):  # each component: its cells in the cluster's order
                start = used
                for k in range(m):
                    if (along[k] < cut) == below and labels[seg[k, 0] - i_lo, seg[k, 1] - j_lo] == lab:
                        buf[used, 0], buf[used, 1] = seg[k, 0], seg[k, 1]
                        used += 1
                stack[top, 0], stack[top, 1], stack[top, 2] = start, used, depth + 1
                top += 1
        lo, hi = first_child, top - 1  # pushed in yield order; the stack pops the last first
        while lo < hi:
            for q in range(3):
                stack[lo, q], stack[hi, q] = stack[hi, q], stack[lo, q]
            lo += 1
            hi -= 1
    out = np.empty((n, 2), dtype=np.int64)
    ends = np.empty(leaves, dtype=np.int64)
    t = 0
    for q in range(leaves):
        for k in range(leaf_start[q], leaf_end[q]):
            out[t, 0], out[t, 1] = buf[k, 0], buf[k, 1]
            t += 1
        ends[q] = t
    return out, ends, rings[:leaves].copy(), tied


@nb.njit(cache=True, nogil=True)
def piece_top(h, seen_top, hit_max, cells, a0, a1, h0, h1):
    """(height, seen) of a piece's world ``cells`` in the window anchored at (a0, a1):
    its tallest column of ``h`` (a region of the window starting at its cell
    (h0, h1), as `close_and_label_region` gives it) and the highest seen top
    over it (where a top was seen, the larger of it and the highest hit; 0 if
    none was seen), as `LocalMap._cluster_boxes` read them with fancy indexing."""
    height = 0.0
    seen = 0.0
    for k in range(cells.shape[0]):
        i, j = cells[k, 0] - a0, cells[k, 1] - a1
        if h[i - h0, j - h1] > height:
            height = h[i - h0, j - h1]
        if seen_top[i, j] > 0.0:
            v = max(seen_top[i, j], hit_max[i, j])
            if v > seen:
                seen = v
    return height, seen


@nb.njit(cache=True, nogil=True)
def held_bounds(hit_max, seen_top, sensor_top):
    """(first row, last row, first column, last column) of the cells any of the
    three grids holds (not 0: heights are >= 0, and a NaN counts as held);
    (-1, -1, -1, -1) if none: what a scroll moves (`shift_held_in_place`) and
    `LocalMap._scroll_keeps_boxes` checks, without boolean grids. Each row is
    tested in one branch-free pass; only held rows are searched for their
    first and last held column."""
    n0, n1 = hit_max.shape
    i_lo, i_hi, j_lo, j_hi = -1, -1, n1, -1
    for i in range(n0):
        held = 0
        for j in range(n1):
            held |= (hit_max[i, j] != 0.0) | (seen_top[i, j] != 0.0) | (sensor_top[i, j] != 0.0)
        if not held:
            continue
        if i_lo < 0:
            i_lo = i
        i_hi = i
        for j in range(min(j_lo, n1)):
            if hit_max[i, j] != 0.0 or seen_top[i, j] != 0.0 or sensor_top[i, j] != 0.0:
                j_lo = j
                break
        for j in range(n1 - 1, j_hi, -1):
            if hit_max[i, j] != 0.0 or seen_top[i, j] != 0.0 or sensor_top[i, j] != 0.0:
                j_hi = j
                break
    if i_lo < 0:
        return -1, -1, -1, -1
    return i_lo, i_hi, j_lo, j_hi
