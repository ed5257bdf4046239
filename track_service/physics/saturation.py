"""Vermeulen–Johnson cubic saturation applied to the resultant (Shen–Hedrick–Elkins), §4.

With F_lin = (F_x, F_y) the linear Kalker force (spin-induced lateral part included) and
u = |F_lin| / (μN):

    |F_sat| / (μN) = g(u) = u − u²/3 + u³/27 = 1 − (1 − u/3)³   (u ≤ 3),   1   (u > 3),

and both components are scaled by the same factor ε = g(u)/u, so the direction is kept.
g is C¹ (value 1 and slope 0 at u = 3), hence ε = 1 − u/3 + u²/27 (u ≤ 3), 1/u (u > 3) is C¹ too.

Spin moment choice: M_z is scaled by the same ε (as JBG_SDITT does; OpenVSD leaves it linear).
Reason: the linear M_z = f23 ξ_y − f33 φ grows without bound while the tangential tractions that
produce it are bounded by μN; scaling by ε bounds it and is the conservative choice against
spin-moment overshoot (PHYSICS_NOTES §4, §10.2). For the tread contact here M_z is small anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

# Smallest friction limit μN used as a divisor: without load (or friction) every force is zero.
_TINY_FORCE_N = 1e-300


def utilisation(u: ArrayLike) -> np.ndarray:
    """g(u) = |F_sat|/(μN) for u = |F_lin|/(μN) ≥ 0: the fraction of the friction limit used."""
    u = np.asarray(u, dtype=float)
    w = np.minimum(u, 3.0)
    return 1.0 - (1.0 - w / 3.0) ** 3


def factor(u: ArrayLike) -> np.ndarray:
    """ε(u) = g(u)/u, the factor on the linear forces (1 at u = 0)."""
    u = np.asarray(u, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):  # u = inf (no load) gives ε = 0
        return np.where(u <= 3.0, 1.0 - u / 3.0 + u * u / 27.0, 1.0 / np.maximum(u, 3.0))


def factor_slope(u: ArrayLike) -> np.ndarray:
    """dε/du: −1/3 + 2u/27 (u ≤ 3), −1/u² (u > 3); continuous (−1/9) at u = 3."""
    u = np.asarray(u, dtype=float)
    with np.errstate(over="ignore"):
        return np.where(u <= 3.0, -1.0 / 3.0 + 2.0 * u / 27.0, -1.0 / np.maximum(u, 3.0) ** 2)


@dataclass(frozen=True)
class SaturatedCreep:
    """Saturated creep forces and the quantities needed for their derivatives."""

    longitudinal_N: np.ndarray
    lateral_N: np.ndarray
    spin_moment_Nm: np.ndarray
    factor: np.ndarray  # ε = F_sat / F_lin
    utilisation: np.ndarray  # |F_sat| / (μN), 0 … 1
    u: np.ndarray  # |F_lin| / (μN)


def saturate(
    longitudinal_lin_N: ArrayLike,
    lateral_lin_N: ArrayLike,
    spin_moment_lin_Nm: ArrayLike,
    normal_force_N: ArrayLike,
    friction_coefficient: float,
) -> SaturatedCreep:
    """Shen–Hedrick–Elkins: saturate the resultant of (F_x, F_y) with the cubic; scale F_x, F_y and
    M_z by the same ε. Zero normal force or zero friction gives zero tangential forces."""
    fx = np.asarray(longitudinal_lin_N, dtype=float)
    fy = np.asarray(lateral_lin_N, dtype=float)
    mz = np.asarray(spin_moment_lin_Nm, dtype=float)
    limit = friction_coefficient * np.asarray(normal_force_N, dtype=float)
    with np.errstate(over="ignore"):
        u = np.hypot(fx, fy) / np.maximum(limit, _TINY_FORCE_N)
    eps = np.where(limit > 0.0, factor(u), 0.0)
    return SaturatedCreep(eps * fx, eps * fy, eps * mz, eps, utilisation(u), u)
