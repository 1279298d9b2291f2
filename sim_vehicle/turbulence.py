"""Dryden turbulence, MIL-F-8785C low-altitude form (also MIL-HDBK-1797).

Spectra (ω in rad/s, V airspeed, L scale lengths, σ intensities):

    Φ_u(ω) = σ_u² (2 L_u / π V) / (1 + (L_u ω / V)²)
    Φ_v(ω) = σ_v² (L_v / π V) (1 + 3 (L_v ω / V)²) / (1 + (L_v ω / V)²)²     (Φ_w likewise)

so u is a first-order Gauss–Markov process with correlation time T = L_u / V,
and v, w have the autocorrelation σ² (1 - τ / 2T) e^{-τ/T}. Low altitude
(h in feet, clamped to 10…1000 ft): L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2,
σ_w = 0.1 W20, σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4, with W20 the wind
speed at 20 ft.

Each component is a linear shaping filter driven by white noise, discretised
exactly (matrix exponential, Van Loan for the noise covariance) and started
from its stationary distribution, so the samples have the specified variance
and correlation at any step size. Seeded: the same seed gives the same gusts.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from sim_vehicle._dynamics_numba import dryden_advance_all

FT = 0.3048


def _low_altitude(altitude_m: float) -> tuple[float, float]:
    """(h in feet, clamped to 10…1000 ft; k = 0.177 + 0.000823 h)."""
    h = min(max(altitude_m / FT, 10.0), 1000.0)
    return h, 0.177 + 0.000823 * h


def scale_lengths(altitude_m: float) -> NDArray[np.float64]:
    """Scale lengths (L_u, L_v, L_w) in m: functions of the altitude alone."""
    h, k = _low_altitude(altitude_m)
    l_uv = h / k**1.2 * FT
    return np.array([l_uv, l_uv, h * FT])


def dryden_parameters(altitude_m: float, w20_mps: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Scale lengths (L_u, L_v, L_w) in m and intensities (σ_u, σ_v, σ_w) in m/s."""
    _, k = _low_altitude(altitude_m)
    sigma_w = 0.1 * w20_mps
    sigma_uv = sigma_w / k**0.4
    return scale_lengths(altitude_m), np.array([sigma_uv, sigma_uv, sigma_w])


def _shaping_filter(kind: str, T: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """State-space (A, B, C) of unit-variance Dryden shaping filters, time constant T."""
    if kind == "u":  # 1 / (1 + T s)
        A, B, C = np.array([[-1.0 / T]]), np.array([[1.0 / T]]), np.array([[1.0]])
    else:  # (1 + √3 T s) / (1 + T s)²
        A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
        B = np.array([[0.0], [1.0 / T**2]])
        C = np.array([[1.0, math.sqrt(3.0) * T]])
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    C = C / math.sqrt(float((C @ P @ C.T)[0, 0]))  # unit stationary variance
    return A, B, C


@lru_cache(maxsize=8192)  # every altitude bin x airspeed bin x kind of a worker's flights: an eval reuses them
def _discrete(kind: str, T: float, dt: float) -> tuple[NDArray[np.float64], ...]:
    A, B, C = _shaping_filter(kind, T)
    n = A.shape[0]
    # Van Loan: expm([[-A, BBᵀ], [0, Aᵀ]] dt) gives Ad and Qd at once.
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:], M[n:, n:] = -A, B @ B.T, A.T
    E = scipy.linalg.expm(M * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    P = scipy.linalg.solve_continuous_lyapunov(A, -B @ B.T)
    chol_q = np.linalg.cholesky(Qd + 1e-300 * np.eye(n))
    chol_p = np.linalg.cholesky(P)
    return Ad, chol_q, C, chol_p


_STATES_TOTAL = 5  # u has one state, v and w two each (`_shaping_filter`)


@lru_cache(maxsize=8192)
def _filter_coefficients(altitude_m: float, airspeed_mps: float, dt: float) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """The three unit filters of one altitude and airspeed bin: (Ad, chol Q, C)
    of u, v and w, and the stationary starts' chol P. Why cached apart from
    the intensities: the scale lengths depend on the altitude alone, so an
    evaluation worker, whose flights each have their own turbulence intensity,
    flies the same bins again (the matrix exponentials were about 1 % of its
    time: 2,490 discretisations in 21 evaluation flights, 702 now)."""
    lengths = scale_lengths(altitude_m)
    parts = [_discrete(kind, float(lengths[i] / airspeed_mps), float(dt)) for i, kind in enumerate(("u", "v", "w"))]
    return tuple(a for ad, chol_q, c, _ in parts for a in (ad, chol_q, c)), tuple(p[3] for p in parts)


@lru_cache(maxsize=8192)
def _filters(altitude_m: float, airspeed_mps: float, dt: float, w20_mps: float) -> tuple[Any, ...]:
    """The three filters of one altitude and airspeed bin, as `dryden_advance_all`
    takes them: (Ad, chol Q, C) of u, v and w, then the intensities; and the
    stationary starts' chol P."""
    coefficients, chol_p = _filter_coefficients(altitude_m, airspeed_mps, dt)
    _, sigmas = dryden_parameters(altitude_m, w20_mps)
    return (*coefficients, np.array([float(x) for x in sigmas])), chol_p


class DrydenTurbulence:
    """Gust velocities (u along the flight path, v to the right, w up) in m/s."""

    def __init__(self, w20_mps: float, seed: int, altitude_bin_m: float = 10.0) -> None:
        if not (math.isfinite(w20_mps) and w20_mps >= 0.0):
            raise ValueError(f"w20_mps must be >= 0, got {w20_mps!r}")
        self.w20_mps = w20_mps
        self._rng = np.random.default_rng(seed)
        self._bin = altitude_bin_m
        self._states: list[NDArray[np.float64]] | None = None

    def step(self, dt: float, altitude_m: float, airspeed_mps: float) -> NDArray[np.float64]:
        """Advance by ``dt`` and return (u, v, w). Parameters follow the
        altitude in bins of ``altitude_bin_m`` and the airspeed to 0.5 m/s."""
        if self.w20_mps == 0.0:
            return np.zeros(3)
        h = max(self._bin, round(altitude_m / self._bin) * self._bin)
        v = max(1.0, round(airspeed_mps * 2.0) / 2.0)
        coefficients, chol_p = _filters(h, v, dt, self.w20_mps)
        if self._states is None:  # the stationary start: each filter's start draw, then its first noise draw
            states, noise = [], []
            for c in chol_p:
                states.append(c @ self._rng.standard_normal(c.shape[0]))
                noise.append(self._rng.standard_normal(c.shape[0]))
            z = np.concatenate(noise)
        else:  # one draw for the three filters: the same numbers in the same order as one draw per filter
            states, z = self._states, self._rng.standard_normal(_STATES_TOTAL)
        x_u, x_v, x_w, out = dryden_advance_all(*coefficients, *states, z)
        self._states = [x_u, x_v, x_w]
        return out
