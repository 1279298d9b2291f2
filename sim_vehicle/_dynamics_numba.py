"""Compiled dynamics step and true-obstacle clearance for the simulated vehicle.

`panelnav fly` steps the aircraft 50 times a simulated second and measures
its clearance from the true boxes at every step; in Python each step was a
few dozen scalar operations plus half a dozen three-element numpy arrays, a
large share of a flight's wall time. These kernels are the same arithmetic
in the same order (`sim_vehicle.aircraft.Aircraft.step`, the gust rotation of
`SimulatedVehicle`, `Clearance`), so the trajectory is the same to round-off;
the Python forms stay as the references the tests compare with.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

G = 9.80665


@nb.njit(cache=True, nogil=True)
def aircraft_step(dt, heading_cmd, vrate_cmd, airspeed_cmd, wind, gust, gust_heading, position, heading, airspeed,
                  vrate, bank, turn_sign, limits):
    """One `Aircraft.step` in wind ``wind`` (ENU) plus gust ``gust`` (u along
    the flight path, v right, w up) rotated by ``gust_heading``.

    ``limits``: heading gain, max bank, max roll rate, τ_φ, ḣ_max, τ_h, min and
    max airspeed, τ_V, 90° and 120° in radians, turn efficiency. Returns the new position (a
    new array) and (heading, airspeed, vrate, bank, turn_sign, distance flown)."""
    gain, bank_max, roll_max, tau_bank = limits[0], limits[1], limits[2], limits[3]
    vrate_limit, tau_vrate, speed_min, speed_max, tau_speed = limits[4], limits[5], limits[6], limits[7], limits[8]
    deg90, deg120, turn_efficiency = limits[9], limits[10], limits[11]
    s, c = math.sin(gust_heading), math.cos(gust_heading)
    we = wind[0] + (gust[0] * s + gust[1] * c)
    wn = wind[1] + (gust[0] * c - gust[1] * s)
    wu = wind[2] + gust[2]
    v = max(airspeed, 1.0)
    error = (heading_cmd - heading + math.pi) % (2.0 * math.pi) - math.pi
    if abs(error) < deg90:
        turn_sign = 0.0
    elif abs(error) > deg120:
        if turn_sign == 0.0:
            turn_sign = math.copysign(1.0, error)
        elif math.copysign(1.0, error) != turn_sign:
            error += turn_sign * 2.0 * math.pi
    bank_cmd = max(-bank_max, min(bank_max, math.atan(gain * error * v / G)))
    bank_rate = (bank_cmd - bank) / tau_bank
    bank_rate = max(-roll_max, min(roll_max, bank_rate))
    bank += bank_rate * dt
    heading = (heading + turn_efficiency * G * math.tan(bank) / v * dt) % (2.0 * math.pi)
    target_vrate = max(-vrate_limit, min(vrate_limit, vrate_cmd))
    vrate += (target_vrate - vrate) * (1.0 - math.exp(-dt / tau_vrate))
    target_speed = max(speed_min, min(speed_max, airspeed_cmd))
    indicated = airspeed - gust[0]
    airspeed += (target_speed - indicated) * (1.0 - math.exp(-dt / tau_speed))
    horizontal = math.sqrt(max(airspeed * airspeed - vrate * vrate, 0.0))
    out = np.empty(3)
    out[0] = position[0] + (horizontal * math.sin(heading) + we) * dt
    out[1] = position[1] + (horizontal * math.cos(heading) + wn) * dt
    out[2] = position[2] + (vrate + wu) * dt
    d0, d1, d2 = out[0] - position[0], out[1] - position[1], out[2] - position[2]
    return out, heading, airspeed, vrate, bank, turn_sign, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@nb.njit(cache=True, nogil=True)
def true_clearance(p, centre, cos, sin, half):
    """`sim_vehicle.simulation.Clearance`: distance from ``p`` to the nearest box (0 inside)."""
    best = np.inf
    for j in range(centre.shape[0]):
        de, dn, du = p[0] - centre[j, 0], p[1] - centre[j, 1], p[2] - centre[j, 2]
        qx = max(abs(cos[j] * de + sin[j] * dn) - half[j, 0], 0.0)
        qy = max(abs(cos[j] * dn - sin[j] * de) - half[j, 1], 0.0)
        qz = max(abs(du) - half[j, 2], 0.0)
        d = qx * qx + qy * qy + qz * qz
        if d < best:
            best = d
    return math.sqrt(best)


@nb.njit(cache=True, nogil=True)
def _matvec_in_order(a, x):
    """``a @ x`` summed left to right in plain double arithmetic, as numpy's own
    loop does where it does not call BLAS."""
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        s = a[i, 0] * x[0]
        for k in range(1, a.shape[1]):
            s += a[i, k] * x[k]
        out[i] = s
    return out


@nb.njit(cache=True, nogil=True)
def dryden_advance(ad, chol_q, c, x, z):
    """One exact-discretisation step of a Dryden shaping filter
    (`sim_vehicle.turbulence.DrydenTurbulence.step`): the new state
    Ad x + chol(Q) z and its unit-variance output C x, each product rounded
    as numpy's ``@`` rounds it, so the gusts are the same bit for bit: numpy
    sums the transposed view Ad and the single row C in its own loop, and
    sends the square contiguous chol(Q) to BLAS (fused multiply-adds), as
    ``np.dot`` here does (measured, and tested)."""
    x_new = _matvec_in_order(ad, x) + np.dot(chol_q, z)
    return x_new, _matvec_in_order(c, x_new)[0]


@nb.njit(cache=True, nogil=True)
def dryden_advance_all(ad_u, q_u, c_u, ad_v, q_v, c_v, ad_w, q_w, c_w, sigmas, x_u, x_v, x_w, z):
    """`dryden_advance` for the u, v and w filters in one call, from one draw
    ``z`` of their five normals (u's one, then v's two, then w's two: the order
    of three separate draws): the new states and the gusts sigma * C x. Why one
    call: in a profile of 20 evaluation flights the turbulence step took 5.6 %
    of the time, 1.3 % of it splitting the draw for three calls."""
    xu, gu = dryden_advance(ad_u, q_u, c_u, x_u, z[0:1].copy())
    xv, gv = dryden_advance(ad_v, q_v, c_v, x_v, z[1:3].copy())
    xw, gw = dryden_advance(ad_w, q_w, c_w, x_w, z[3:5].copy())
    out = np.empty(3)
    out[0] = sigmas[0] * gu
    out[1] = sigmas[1] * gv
    out[2] = sigmas[2] * gw
    return xu, xv, xw, out
