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
def close_and_label(h, k):
    """(heights, labels, count): ``h`` > 0 with gaps of up to 2k cells closed,
    closed cells taking the tallest height within k cells; labels 1..count of
    the 8-connected components (0 = free)."""
    n0, n1 = h.shape
    occ = h > 0.0
    cur = occ.copy()
    for _ in range(k):  # dilation: any cell of the 3 x 3 neighbourhood
        nxt = np.zeros((n0, n1), dtype=np.bool_)
        for i in range(n0):
            for j in range(n1):
                if cur[i, j]:
                    for a in range(max(i - 1, 0), min(i + 2, n0)):
                        for b in range(max(j - 1, 0), min(j + 2, n1)):
                            nxt[a, b] = True
        cur = nxt
    for _ in range(k):  # erosion: every cell of the 3 x 3 neighbourhood, outside the grid empty
        nxt = np.zeros((n0, n1), dtype=np.bool_)
        for i in range(1, n0 - 1):
            for j in range(1, n1 - 1):
                keep = True
                for a in range(i - 1, i + 2):
                    for b in range(j - 1, j + 2):
                        if not cur[a, b]:
                            keep = False
                nxt[i, j] = keep
        cur = nxt
    out = np.zeros((n0, n1))
    for i in range(n0):
        for j in range(n1):
            if occ[i, j]:
                out[i, j] = h[i, j]
            elif cur[i, j]:
                best = 0.0  # heights are >= 0: the clipped window's maximum is the reflected one's
                for a in range(max(i - k, 0), min(i + k + 1, n0)):
                    for b in range(max(j - k, 0), min(j + k + 1, n1)):
                        if h[a, b] > best:
                            best = h[a, b]
                out[i, j] = best
    labels = np.zeros((n0, n1), dtype=np.int64)
    stack = np.empty(n0 * n1 * 2, dtype=np.int64)
    count = 0
    for i in range(n0):
        for j in range(n1):
            if (occ[i, j] or cur[i, j]) and labels[i, j] == 0:
                count += 1
                labels[i, j] = count
                top = 0
                stack[0], stack[1] = i, j
                top = 2
                while top:
                    top -= 2
                    ci, cj = stack[top], stack[top + 1]
                    for a in range(max(ci - 1, 0), min(ci + 2, n0)):
                        for b in range(max(cj - 1, 0), min(cj + 2, n1)):
                            if (occ[a, b] or cur[a, b]) and labels[a, b] == 0:
                                labels[a, b] = count
                                stack[top], stack[top + 1] = a, b
                                top += 2
    return out, labels, count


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
