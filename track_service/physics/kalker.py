"""Kalker's linear creep coefficients C_ij(a/b, ν) and f_ij (PHYSICS_NOTES §2).

Table: Kalker's tabulation at ν = 0, 0.25, 0.5 for a/b = 0.1 … 1 and b/a = 0.9 … 0.1 (§2.2).
Interpolation: quadratic (Lagrange) through the three ν columns, as the notes state (the `orvd`
scheme, weights −0.08, 0.96, 0.12 at ν = 0.3), then linear in a/b over the 19 nodes (b/a nodes
converted to a/b), which reproduces the notes' worked example. Ratios outside 0.1 ≤ a/b ≤ 10 are
refused rather than extrapolated.

f11 = G ab C11, f22 = G ab C22, f23 = G (ab)^1.5 C23, f33 = G (ab)² C33  [N, N, N m, N m²].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

POISSON_NODES = np.array([0.0, 0.25, 0.5])

# a/b at the 19 table rows: a/b = 0.1 … 1.0, then b/a = 0.9 … 0.1 (a/b = 1/0.9 … 10).
RATIO_NODES = np.concatenate([np.arange(1, 11) / 10.0, 1.0 / (np.arange(9, 0, -1) / 10.0)])

# rows as RATIO_NODES, columns ν = 0, 0.25, 0.5 (PHYSICS_NOTES §2.2; C23 at b/a = 0.9, ν = 0.25
# is 1.59 as in orvd and JBG_SDITT, OpenVSD has 1.57).
TABLE: dict[str, np.ndarray] = {
    "C11": np.array(
        [
            [2.51, 3.31, 4.85],
            [2.59, 3.37, 4.81],
            [2.68, 3.44, 4.80],
            [2.78, 3.53, 4.82],
            [2.88, 3.62, 4.83],
            [2.98, 3.72, 4.91],
            [3.09, 3.81, 4.97],
            [3.19, 3.91, 5.05],
            [3.29, 4.01, 5.12],
            [3.40, 4.12, 5.20],
            [3.51, 4.22, 5.30],
            [3.65, 4.36, 5.42],
            [3.82, 4.54, 5.58],
            [4.06, 4.78, 5.80],
            [4.37, 5.10, 6.11],
            [4.84, 5.57, 6.57],
            [5.57, 6.34, 7.34],
            [6.96, 7.78, 8.82],
            [10.7, 11.7, 12.9],
        ]
    ),
    "C22": np.array(
        [
            [2.51, 2.52, 2.53],
            [2.59, 2.63, 2.66],
            [2.68, 2.75, 2.81],
            [2.78, 2.88, 2.98],
            [2.88, 3.01, 3.14],
            [2.98, 3.14, 3.31],
            [3.09, 3.28, 3.48],
            [3.19, 3.41, 3.65],
            [3.29, 3.54, 3.82],
            [3.40, 3.67, 3.98],
            [3.51, 3.81, 4.16],
            [3.65, 3.99, 4.39],
            [3.82, 4.21, 4.67],
            [4.06, 4.50, 5.04],
            [4.37, 4.90, 5.56],
            [4.84, 5.48, 6.31],
            [5.57, 6.40, 7.51],
            [6.96, 8.14, 9.79],
            [10.7, 12.8, 16.0],
        ]
    ),
    "C23": np.array(
        [
            [0.334, 0.473, 0.731],
            [0.483, 0.603, 0.809],
            [0.607, 0.715, 0.889],
            [0.720, 0.823, 0.977],
            [0.827, 0.929, 1.07],
            [0.930, 1.03, 1.18],
            [1.03, 1.14, 1.29],
            [1.13, 1.25, 1.40],
            [1.23, 1.36, 1.51],
            [1.33, 1.47, 1.63],
            [1.44, 1.59, 1.77],
            [1.58, 1.75, 1.94],
            [1.76, 1.95, 2.18],
            [2.01, 2.23, 2.50],
            [2.35, 2.62, 2.96],
            [2.88, 3.24, 3.70],
            [3.79, 4.32, 5.01],
            [5.72, 6.63, 7.89],
            [12.2, 14.6, 18.0],
        ]
    ),
    "C33": np.array(
        [
            [6.42, 8.28, 11.7],
            [3.46, 4.27, 5.66],
            [2.49, 2.96, 3.72],
            [2.02, 2.32, 2.77],
            [1.74, 1.93, 2.22],
            [1.56, 1.68, 1.86],
            [1.43, 1.50, 1.60],
            [1.34, 1.37, 1.42],
            [1.27, 1.27, 1.27],
            [1.21, 1.19, 1.16],
            [1.16, 1.11, 1.06],
            [1.10, 1.04, 0.954],
            [1.05, 0.965, 0.852],
            [1.01, 0.892, 0.751],
            [0.958, 0.819, 0.650],
            [0.912, 0.747, 0.549],
            [0.868, 0.674, 0.446],
            [0.828, 0.601, 0.341],
            [0.795, 0.526, 0.228],
        ]
    ),
}


def poisson_weights(poisson_ratio: float) -> np.ndarray:
    """Lagrange weights of the ν = 0, 0.25, 0.5 columns at `poisson_ratio` (sum 1)."""
    if not 0.0 <= poisson_ratio <= 0.5:
        raise ValueError(f"poisson_ratio must be within Kalker's table 0 … 0.5, got {poisson_ratio!r}")
    w = np.ones(3)
    for i in range(3):
        for j in range(3):
            if j != i:
                w[i] *= (poisson_ratio - POISSON_NODES[j]) / (POISSON_NODES[i] - POISSON_NODES[j])
    return w


@dataclass(frozen=True)
class KalkerCoefficients:
    """Dimensionless C11, C22, C23, C33 (arrays of the ratio's shape)."""

    C11: np.ndarray
    C22: np.ndarray
    C23: np.ndarray
    C33: np.ndarray


def kalker_coefficients(a_over_b: ArrayLike, poisson_ratio: float) -> KalkerCoefficients:
    """C_ij at semi-axis ratio a/b (a rolling, b lateral) and ν: quadratic in ν, linear in a/b."""
    ratio = np.asarray(a_over_b, dtype=float)
    lo, hi = RATIO_NODES[0], RATIO_NODES[-1]
    if np.any(~np.isfinite(ratio)) or np.any(ratio < lo * (1 - 1e-12)) or np.any(ratio > hi * (1 + 1e-12)):
        raise ValueError(
            f"a/b = {ratio!r} is outside Kalker's table ({lo:g} … {hi:g}); the contact ellipse is "
            "too slender for the tabulated linear theory"
        )
    w = poisson_weights(poisson_ratio)
    columns = {key: np.interp(ratio, RATIO_NODES, TABLE[key] @ w) for key in TABLE}
    return KalkerCoefficients(**columns)


@dataclass(frozen=True)
class CreepCoefficients:
    """f11, f22 [N], f23 [N m], f33 [N m²] (arrays of the semi-axes' shape)."""

    f11: np.ndarray
    f22: np.ndarray
    f23: np.ndarray
    f33: np.ndarray


def creep_coefficients(
    semi_axis_a_m: ArrayLike, semi_axis_b_m: ArrayLike, shear_modulus_Pa: float, poisson_ratio: float
) -> CreepCoefficients:
    """Kalker's f_ij = G (ab)^k C_ij for the contact ellipse(s) a × b."""
    a = np.asarray(semi_axis_a_m, dtype=float)
    b = np.asarray(semi_axis_b_m, dtype=float)
    c = kalker_coefficients(a / b, poisson_ratio)
    ab = a * b
    g = shear_modulus_Pa
    return CreepCoefficients(g * ab * c.C11, g * ab * c.C22, g * ab * np.sqrt(ab) * c.C23, g * ab**2 * c.C33)
