"""The Pouliquen & Forterre (2002) basal friction law, and constant Coulomb friction.

Section 3.2 of the paper: the friction coefficient of a granular layer of
thickness ``h`` moving at depth-averaged speed ``|u|`` is

* ``Fr > beta``:      ``mu = mu_stop(h beta / Fr)``                          (eq. 3.5)
* ``0 < Fr < beta``:  ``mu = (Fr/beta)**gamma (mu_stop(h) - mu_start(h)) + mu_start(h)``  (eq. 3.6)
* ``Fr = 0``:         ``mu = min(mu_start(h), |tan(theta) e_x - K grad h|)``  (eq. 3.7)

with ``mu_stop(h) = tan d1 + (tan d2 - tan d1) / (h/L + 1)`` and
``mu_start(h) = tan d3 + (tan d2 - tan d1) / (h/L + 1)`` (eqs 3.8-3.9).
``mu_stopstart`` of eq. 3.6 is ``mu_stop(h)``, which makes the law continuous
at ``Fr = beta``.

The Froude number is the paper's ``Fr = |u| / sqrt(g h)`` (no cos(theta);
later papers use ``g cos(theta) h``).

The ``Fr = 0`` branch is not a function of ``(h, Fr)`` alone: it needs the
driving force, so it lives in each scheme, decided from the state at the start
of a time step. :func:`mu_dynamic` gives the moving branches (and its limit
``mu_start(h)`` at ``Fr = 0``, the threshold of that rule).

NumPy functions (:func:`mu_stop`, :func:`mu_start`, :func:`h_stop`,
:func:`h_start`, :func:`mu_dynamic`) serve tests and figures; the Numba
functions (:func:`mu_start_nb`, :func:`mu_dynamic_nb`, :func:`mu_stop_nb`)
take the float64 parameter vector of :func:`friction_params` and are called
from the kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = [
    "G",
    "Material",
    "FRICTION_KINDS",
    "mu_stop",
    "mu_start",
    "h_stop",
    "h_start",
    "mu_dynamic",
    "friction_params",
    "mu_stop_nb",
    "mu_start_nb",
    "mu_dynamic_nb",
    "steady_velocity",
]

#: Gravity, m/s^2.
G = 9.81

FRICTION_KINDS = ("pouliquen", "coulomb")

# Layout of the parameter vector handed to the Numba kernels.
_P_KIND, _P_TAN1, _P_TAN2, _P_TAN3, _P_L, _P_BETA, _P_GAMMA, _P_TANC = range(8)
N_PARAMS = 8


@dataclass(frozen=True)
class Material:
    """Basal friction parameters; defaults are the paper's glass beads (sec. 3.2).

    Parameters
    ----------
    friction : {"pouliquen", "coulomb"}
        The law of sec. 3.2, or a constant coefficient ``tan(coulomb_deg)``.
    delta1_deg, delta2_deg, delta3_deg : float
        Angles of the fits of mu_stop and mu_start (eqs 3.8-3.9), degrees.
    L_m : float
        Length scale of the fits, m.
    beta : float
        Constant of the flow rule ``Fr = beta h / h_stop(theta)`` (eq. 3.4).
    gamma : float
        Power of the low-Froude extrapolation (eq. 3.6).
    coulomb_deg : float
        Friction angle of the constant Coulomb law, degrees.
    """

    friction: str = "pouliquen"
    delta1_deg: float = 21.0
    delta2_deg: float = 30.7
    delta3_deg: float = 22.2
    L_m: float = 0.65e-3
    beta: float = 0.136
    gamma: float = 1e-3
    coulomb_deg: float = 21.0


def _tans(mat: Material) -> tuple[float, float, float]:
    return (math.tan(math.radians(mat.delta1_deg)), math.tan(math.radians(mat.delta2_deg)),
            math.tan(math.radians(mat.delta3_deg)))


def mu_stop(h, mat: Material):
    """Friction coefficient at which a layer of thickness h stops (eq. 3.8).

    Parameters
    ----------
    h : array_like
        Thickness, m (>= 0).
    mat : Material

    Returns
    -------
    ndarray
        tan(theta_stop(h)), dimensionless; ``tan(coulomb_deg)`` for Coulomb friction.
    """
    h = np.asarray(h, dtype=np.float64)
    if mat.friction == "coulomb":
        return np.full_like(h, math.tan(math.radians(mat.coulomb_deg)))
    t1, t2, _ = _tans(mat)
    return t1 + (t2 - t1) / (h / mat.L_m + 1.0)


def mu_start(h, mat: Material):
    """Friction coefficient at which a static layer of thickness h starts (eq. 3.9).

    Parameters
    ----------
    h : array_like
        Thickness, m (>= 0).
    mat : Material

    Returns
    -------
    ndarray
        tan(theta_start(h)); ``tan(coulomb_deg)`` for Coulomb friction.
    """
    h = np.asarray(h, dtype=np.float64)
    if mat.friction == "coulomb":
        return np.full_like(h, math.tan(math.radians(mat.coulomb_deg)))
    t1, t2, t3 = _tans(mat)
    return t3 + (t2 - t1) / (h / mat.L_m + 1.0)


def _invert(theta_rad, t_low: float, t1: float, t2: float, L: float):
    """h such that t_low + (t2 - t1)/(h/L + 1) = tan(theta); inf below, 0 above the range."""
    tt = np.tan(np.asarray(theta_rad, dtype=np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        h = L * ((t2 - t1) / (tt - t_low) - 1.0)
    h = np.where(tt <= t_low, np.inf, h)
    return np.where(h < 0.0, 0.0, h)


def h_stop(theta_rad, mat: Material):
    """Thickness of the deposit left by a steady uniform flow at theta (inverse of eq. 3.8).

    Parameters
    ----------
    theta_rad : array_like
        Plane inclination, rad.
    mat : Material

    Returns
    -------
    ndarray
        h_stop in m: ``inf`` at or below delta1 (no steady flow: every layer
        stops), 0 at or above delta2. h_stop(23 deg) = 2.71 mm for the glass beads.
        For Coulomb friction: inf below the friction angle, 0 above.
    """
    if mat.friction == "coulomb":
        tc = math.tan(math.radians(mat.coulomb_deg))
        tt = np.tan(np.asarray(theta_rad, dtype=np.float64))
        return np.where(tt <= tc, np.inf, 0.0)
    t1, t2, _ = _tans(mat)
    return _invert(theta_rad, t1, t1, t2, mat.L_m)


def h_start(theta_rad, mat: Material):
    """Thickest static layer that stays at rest at theta (inverse of eq. 3.9).

    Parameters
    ----------
    theta_rad : array_like
        Plane inclination, rad.
    mat : Material

    Returns
    -------
    ndarray
        h_start in m (inf at or below delta3, 0 when mu_start(0) <= tan(theta)).
    """
    if mat.friction == "coulomb":
        return h_stop(theta_rad, mat)
    t1, t2, t3 = _tans(mat)
    return _invert(theta_rad, t3, t1, t2, mat.L_m)


def mu_dynamic(h, fr, mat: Material):
    """Friction coefficient of a moving layer, eqs 3.5-3.6 (limit mu_start at Fr = 0).

    Parameters
    ----------
    h : array_like
        Thickness, m.
    fr : array_like
        Froude number |u| / sqrt(g h) (the paper's definition), >= 0.
    mat : Material

    Returns
    -------
    ndarray
        mu(h, Fr). At Fr = 0 this returns mu_start(h), the threshold of the
        static rule (eq. 3.7), which each scheme applies itself.
    """
    h, fr = np.broadcast_arrays(np.asarray(h, dtype=np.float64), np.asarray(fr, dtype=np.float64))
    if mat.friction == "coulomb":
        return np.full(h.shape, math.tan(math.radians(mat.coulomb_deg)))
    beta = mat.beta
    ms = mu_stop(h, mat)
    mst = mu_start(h, mat)
    with np.errstate(divide="ignore", invalid="ignore"):
        high = mu_stop(h * beta / np.where(fr > 0, fr, 1.0), mat)  # eq. 3.5
        low = (fr / beta) ** mat.gamma * (ms - mst) + mst  # eq. 3.6, mu_stopstart = mu_stop(h)
    out = np.where(fr >= beta, high, low)
    return np.where(fr <= 0.0, mst, out)


def steady_velocity(h, theta_rad, mat: Material):
    """Depth-averaged speed of a steady uniform flow (flow rule, eq. 3.4).

    ``u = beta sqrt(g h) h / h_stop(theta)``; valid where ``h >= h_stop(theta)``
    (Fr >= beta); 0 below.

    Parameters
    ----------
    h : array_like
        Thickness, m.
    theta_rad : float
        Inclination, rad.
    mat : Material

    Returns
    -------
    ndarray
        Speed, m/s.
    """
    h = np.asarray(h, dtype=np.float64)
    hs = h_stop(theta_rad, mat)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = mat.beta * np.sqrt(G * h) * h / hs
    return np.where(h >= hs, u, 0.0)


def friction_params(mat: Material) -> np.ndarray:
    """The float64 parameter vector of the Numba friction functions.

    Layout: ``[kind (0 pouliquen, 1 coulomb), tan d1, tan d2, tan d3, L_m, beta,
    gamma, tan(coulomb_deg)]``.
    """
    if mat.friction not in FRICTION_KINDS:
        raise ValueError(f"unknown friction law {mat.friction!r}")
    t1, t2, t3 = _tans(mat)
    p = np.empty(N_PARAMS, dtype=np.float64)
    p[_P_KIND] = 0.0 if mat.friction == "pouliquen" else 1.0
    p[_P_TAN1], p[_P_TAN2], p[_P_TAN3] = t1, t2, t3
    p[_P_L] = mat.L_m
    p[_P_BETA] = mat.beta
    p[_P_GAMMA] = mat.gamma
    p[_P_TANC] = math.tan(math.radians(mat.coulomb_deg))
    return p


@njit(cache=True, inline="always", error_model="numpy")
def mu_stop_nb(h, p):
    """Numba eq. 3.8; ``p`` from :func:`friction_params`; h in m."""
    if p[0] != 0.0:
        return p[7]
    return p[1] + (p[2] - p[1]) / (h / p[4] + 1.0)


@njit(cache=True, inline="always", error_model="numpy")
def mu_start_nb(h, p):
    """Numba eq. 3.9; ``p`` from :func:`friction_params`; h in m."""
    if p[0] != 0.0:
        return p[7]
    return p[3] + (p[2] - p[1]) / (h / p[4] + 1.0)


@njit(cache=True, inline="always", error_model="numpy")
def mu_dynamic_nb(h, fr, p):
    """Numba eqs 3.5-3.6 (mu_start(h) at Fr = 0); h in m, Fr = |u|/sqrt(g h)."""
    if p[0] != 0.0:
        return p[7]
    t1 = p[1]
    dt21 = p[2] - p[1]
    L = p[4]
    beta = p[5]
    if fr >= beta:
        # eq. 3.5: mu_stop(h beta / Fr)
        return t1 + dt21 / (h * beta / (fr * L) + 1.0)
    ms = t1 + dt21 / (h / L + 1.0)
    mst = p[3] + dt21 / (h / L + 1.0)
    if fr <= 0.0:
        return mst
    # eq. 3.6 with mu_stopstart = mu_stop(h)
    return (fr / beta) ** p[6] * (ms - mst) + mst
