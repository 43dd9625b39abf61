"""Analytic solutions the schemes are validated against (tests and benchmarks).

Kept apart from the kernels so that tests, benchmarks and ``moire bench``
share one expression of each solution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.friction import G

__all__ = ["DamBreak", "mangeney_dam_break"]


@dataclass(frozen=True)
class DamBreak:
    """The dam break on an incline with Coulomb friction (Mangeney, Heinrich & Roche 2000).

    An infinitely long reservoir of thickness ``h0`` (m) behind a gate at x = 0,
    released at t = 0 on a plane inclined at ``theta_rad`` with friction angle
    ``delta_rad``; ``K`` is the pressure coefficient of eq. 3.2. With
    ``k = K g cos(theta)``, ``c0 = sqrt(k h0)`` and the acceleration
    ``m = g cos(theta) (tan(theta) - tan(delta))``, in the frame sliding with
    ``x = m t^2 / 2``: ``h = h0`` behind ``-c0 t``,
    ``h = (2 c0 - xi / t)^2 / (9 k)`` up to the front at ``2 c0 t``, dry beyond.

    Valid for ``theta >= delta`` only (``m >= 0``): the similarity solution needs ``u > 0``
    everywhere, and with ``m < 0`` it would slide the reservoir upslope where friction holds it
    (refused, ValueError).
    """

    h0: float
    theta_rad: float
    delta_rad: float
    K: float = 1.0
    g: float = G

    def __post_init__(self):
        if not (self.h0 > 0 and self.K > 0 and 0 <= self.delta_rad < math.pi / 2 and 0 <= self.theta_rad < math.pi / 2):
            raise ValueError(f"DamBreak needs h0 > 0, K > 0 and angles in [0, 90) deg, got h0 = {self.h0}, "
                             f"K = {self.K}, theta = {self.theta_rad} rad, delta = {self.delta_rad} rad")
        if self.theta_rad < self.delta_rad:
            raise ValueError(f"DamBreak holds for theta >= delta only (Mangeney et al. 2000: u > 0 everywhere); "
                             f"theta = {math.degrees(self.theta_rad):.3g} deg < delta = "
                             f"{math.degrees(self.delta_rad):.3g} deg")

    @property
    def k(self) -> float:
        """K g cos(theta), m/s^2."""
        return self.K * self.g * math.cos(self.theta_rad)

    @property
    def c0(self) -> float:
        """Wave speed of the reservoir, m/s."""
        return math.sqrt(self.k * self.h0)

    @property
    def acceleration(self) -> float:
        """Downslope acceleration of the sliding frame, m/s^2."""
        return self.g * math.cos(self.theta_rad) * (math.tan(self.theta_rad) - math.tan(self.delta_rad))

    def rear(self, t: float) -> float:
        """x of the rarefaction's head (where h leaves h0), m."""
        return -self.c0 * t + 0.5 * self.acceleration * t * t

    def front(self, t: float) -> float:
        """x of the dry front, m."""
        return 2 * self.c0 * t + 0.5 * self.acceleration * t * t

    def contour(self, t: float, level_m: float) -> float:
        """x where the thickness falls through ``level_m`` (m), m."""
        return t * (2 * self.c0 + 0.5 * self.acceleration * t - 3 * math.sqrt(self.k * level_m))

    def thickness(self, x: np.ndarray, t: float) -> np.ndarray:
        """h(x, t) in m at positions ``x`` (m, gate at 0) and time ``t`` > 0 (s)."""
        xi = np.asarray(x, dtype=np.float64) - 0.5 * self.acceleration * t * t
        c0 = self.c0
        return np.where(xi < -c0 * t, self.h0,
                        np.where(xi > 2 * c0 * t, 0.0, (2 * c0 - xi / t) ** 2 / (9 * self.k)))


def mangeney_dam_break(x: np.ndarray, t: float, h0: float, theta_rad: float, delta_rad: float,
                       K: float = 1.0, g: float = G) -> np.ndarray:
    """Thickness (m) of :class:`DamBreak` at positions ``x`` (m) and time ``t`` (s)."""
    return DamBreak(h0, theta_rad, delta_rad, K, g).thickness(x, t)
