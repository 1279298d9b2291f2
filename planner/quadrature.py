"""Adaptive numerical quadrature of the panel integrals: a slow, independent route.

Used as the test oracle for the closed forms and as the "quadrature per
matrix entry" baseline of `panelnav bench planner`; never in the flight path.

The integrand 1/R (and (x - y)/R³) peaks where the panel comes closest to the
point, over a width of about that distance δ. The rectangle is cut at the
closest point, and on each piece the substitution u = c + δ sinh(s) (in both
directions) spreads the peak over a smooth, slowly varying integrand, on which
scipy's adaptive cubature (Gauss–Kronrod product rule) converges quickly.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray
from scipy.integrate import cubature

FloatArray = NDArray[np.float64]


def rectangle_integrals(
    point: FloatArray, rect: FloatArray, rtol: float = 1e-11, atol: float = 0.0
) -> tuple[float, FloatArray]:
    """phi'(x) = ∫ dS/R and grad phi'(x) = -∫ (x - y)/R³ dS over a rectangle.

    Args:
        point: (3,) evaluation point, off the panel.
        rect: (4, 3) rectangle corners in order (v0, v1, v2, v3).

    Returns:
        (phi, grad) with grad of shape (3,).
    """
    x = np.asarray(point, dtype=float)
    v0, v1, v3 = rect[0], rect[1], rect[3]
    len_u, len_v = np.linalg.norm(v1 - v0), np.linalg.norm(v3 - v0)
    eu, ev = (v1 - v0) / len_u, (v3 - v0) / len_v
    pu, pv = float((x - v0) @ eu), float((x - v0) @ ev)
    cu, cv = min(max(pu, 0.0), len_u), min(max(pv, 0.0), len_v)
    closest = v0 + cu * eu + cv * ev
    delta = max(float(np.linalg.norm(x - closest)), 1e-12 * max(len_u, len_v))
    cuts_u = sorted({0.0, cu, len_u})
    cuts_v = sorted({0.0, cv, len_v})

    def integrand(st: FloatArray, u_c: float, v_c: float, su: float, sv: float) -> FloatArray:
        # u = u_c + su·δ·sinh(s), du = δ cosh(s) ds (and likewise v), su, sv = ±1
        u = u_c + su * delta * np.sinh(st[:, 0])
        v = v_c + sv * delta * np.sinh(st[:, 1])
        jac = delta * delta * np.cosh(st[:, 0]) * np.cosh(st[:, 1])
        y = v0 + u[:, None] * eu + v[:, None] * ev
        rel = x - y
        r = np.sqrt(np.sum(rel * rel, axis=1))
        out = np.empty((st.shape[0], 4))
        out[:, 0] = jac / r
        out[:, 1:] = -rel * (jac / r**3)[:, None]
        return out

    total = np.zeros(4)
    # Every piece has the closest point's coordinate (cu, cv) at one end.
    for u0, u1 in itertools.pairwise(cuts_u):
        for w0, w1 in itertools.pairwise(cuts_v):
            su = 1.0 if u0 == cu else -1.0
            sv = 1.0 if w0 == cv else -1.0
            upper = [np.arcsinh((u1 - u0) / delta), np.arcsinh((w1 - w0) / delta)]
            res = cubature(integrand, [0.0, 0.0], upper, args=(cu, cv, su, sv),
                           rtol=rtol, atol=atol, max_subdivisions=20000)
            total += res.estimate
    return float(total[0]), total[1:].copy()

