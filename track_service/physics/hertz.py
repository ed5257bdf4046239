"""Hertz normal contact of wheel and rail through complete elliptic integrals (PHYSICS_NOTES §1).

The gap between the undeformed surfaces is h = A x² + B y² (x rolling, y lateral). The ellipse
*shape* (eccentricity, hence C_H and the ratio a/b) depends only on A and B, not on the load, so it
is solved once per geometry (`hertz_shape`, cached; the only root finding in this module) and every
load-dependent quantity is then a power law of N:

    a, b ∝ N^(1/3),   δ = (N / C_H)^(2/3),   dN/dδ = 1.5 C_H^(2/3) N^(1/3).

Conventions: a is the semi-axis along the rolling direction x, b along the lateral direction y.
The major axis lies along the direction of the smaller curvature sum; when B < A (e.g. a worn,
concave tread) the ellipse is "flipped", a < b. A = B is the circular limit (m = e² = 0).
`ellipk`/`ellipe` take the parameter m = e², not the modulus e; they and the root finder are
track_service.physics.numerics, SciPy's algorithms in plain Python (equal bit for bit, without SciPy's
0.25–0.5 s import at every start-up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from track_service.physics.numerics import brentq, ellipe, ellipk
from track_service.physics.parameters import ContactParameters
from track_service.physics.validation import number

# Below this parameter m the shape equation is 0/0; the series of (K − E)/m is used instead.
_M_SERIES = 1e-6


def effective_modulus_Pa(youngs_modulus_Pa: float, poisson_ratio: float) -> float:
    """Johnson's E*: 1/E* = 2 (1 − ν²)/E for two bodies of the same material (115.4 GPa for steel)."""
    return youngs_modulus_Pa / (2.0 * (1.0 - poisson_ratio**2))


def curvature_sums_per_m(params: ContactParameters) -> tuple[float, float]:
    """(A, B) for a wheel on a tangent rail (§1.1).

    A = ½ (1/r0 + 1/∞): wheel rolling radius, straight rail.
    B = ½ (1/R_wy + 1/R_rail): tread transverse radius (inf for a cone) and rail crown.
    The rolling radius varies by ±λy around r0; that changes A by < 1 % and is neglected, so the
    shape is one constant per run.
    """
    A = 0.5 / params.wheel_radius_m
    B = 0.5 * (1.0 / params.wheel_transverse_radius_m + 1.0 / params.rail_crown_radius_m)
    return A, B


def _k_minus_e_over_m(m: float, K: float, E: float) -> float:
    """(K − E)/m without cancellation near m = 0: (π/4)(1 + 3m/8 + …)."""
    if m < _M_SERIES:
        return math.pi / 4.0 * (1.0 + 3.0 * m / 8.0)
    return (K - E) / m


@dataclass(frozen=True)
class HertzShape:
    """Load-independent part of the Hertz solution for one pair of curvature sums."""

    A_per_m: float  # curvature sum, rolling direction
    B_per_m: float  # curvature sum, lateral direction
    effective_modulus_Pa: float  # E*
    parameter_m: float  # m = e² = 1 − (minor/major)²
    K: float  # complete elliptic integral of the first kind K(m)
    E: float  # complete elliptic integral of the second kind E(m)
    a_per_cbrt_N: float  # a = a_per_cbrt_N · N^(1/3)   [m / N^(1/3)]
    b_per_cbrt_N: float  # b = b_per_cbrt_N · N^(1/3)
    stiffness_constant: float  # C_H in N = C_H δ^(3/2)   [N / m^1.5]

    @property
    def a_over_b(self) -> float:
        """Semi-axis ratio, rolling over lateral (load-independent)."""
        return self.a_per_cbrt_N / self.b_per_cbrt_N

    @property
    def auxiliary_angle_deg(self) -> float:
        """θ with cos θ = |B − A| / (A + B); 90° is a circle (§1.1)."""
        return math.degrees(math.acos(abs(self.B_per_m - self.A_per_m) / (self.A_per_m + self.B_per_m)))


@lru_cache(maxsize=64)
def hertz_shape(A_per_m: float, B_per_m: float, youngs_modulus_Pa: float, poisson_ratio: float) -> HertzShape:
    """Solve Johnson's shape equation A_min/A_max = (K − E)/(E/g² − K) for m = e² (g = minor/major),
    then the load-independent coefficients of a, b and C_H (§1.2–1.3)."""
    if not (A_per_m > 0.0 and B_per_m > 0.0):
        raise ValueError(f"Hertz contact needs positive curvature sums, got A={A_per_m!r}, B={B_per_m!r}")
    e_star = effective_modulus_Pa(youngs_modulus_Pa, poisson_ratio)
    a_min, a_max = min(A_per_m, B_per_m), max(A_per_m, B_per_m)
    ratio = a_min / a_max

    def residual(m: float) -> float:
        K, E = ellipk(m), ellipe(m)
        return (K - E) / (E / (1.0 - m) - K) - ratio

    lo, hi = 1e-12, 1.0 - 1e-15
    if ratio > 1.0 - 1e-12 or residual(lo) * residual(hi) > 0.0:
        m = 0.0  # (near-)circular: the residual cannot be resolved from zero
    else:
        m = brentq(residual, lo, hi, xtol=1e-16, rtol=1e-15, maxiter=200)
    K, E = ellipk(m), ellipe(m)
    k_e_m = _k_minus_e_over_m(m, K, E)
    g = math.sqrt(1.0 - m)  # minor/major
    # a_maj³ = 3N (K − E)/(2π A_min E* e²)
    major = (3.0 * k_e_m / (2.0 * math.pi * a_min * e_star)) ** (1.0 / 3.0)
    minor = g * major
    # δ = 3NK/(2π a_maj E*)  ⇒  C_H = N/δ^1.5 = 2π E* √((K − E)/e²) / (3 K^1.5 √A_min)
    c_h = 2.0 * math.pi * e_star * math.sqrt(k_e_m) / (3.0 * K**1.5 * math.sqrt(a_min))
    # The major axis lies along the smaller curvature sum.
    a_coef, b_coef = (major, minor) if A_per_m <= B_per_m else (minor, major)
    return HertzShape(A_per_m, B_per_m, e_star, m, K, E, a_coef, b_coef, c_h)


def shape_for(params: ContactParameters) -> HertzShape:
    """The Hertz shape of the wheel–rail pair described by `params`."""
    A, B = curvature_sums_per_m(params)
    return hertz_shape(A, B, params.youngs_modulus_Pa, params.poisson_ratio)


@dataclass(frozen=True)
class HertzContact:
    """Hertz solution at given loads (arrays of the loads' shape)."""

    semi_axis_a_m: np.ndarray  # rolling direction
    semi_axis_b_m: np.ndarray  # lateral direction
    approach_m: np.ndarray  # δ, mutual approach of distant points
    peak_pressure_Pa: np.ndarray  # p0 = 3N/(2π a b)
    tangent_stiffness_Npm: np.ndarray  # dN/dδ = 1.5 N/δ


def hertz_contact(normal_force_N: ArrayLike, shape: HertzShape) -> HertzContact:
    """Semi-axes, approach, peak pressure and tangent stiffness at the loads (N ≥ 0; 0 → all 0)."""
    n = np.asarray(normal_force_N, dtype=float)
    if np.any(n < 0.0):
        raise ValueError("normal_force_N must be >= 0")
    cbrt = np.cbrt(n)
    a = shape.a_per_cbrt_N * cbrt
    b = shape.b_per_cbrt_N * cbrt
    approach = (cbrt / shape.stiffness_constant ** (1.0 / 3.0)) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        p0 = np.where(n > 0.0, 3.0 * n / (2.0 * np.pi * a * b), 0.0)
    k = 1.5 * shape.stiffness_constant ** (2.0 / 3.0) * cbrt
    return HertzContact(a, b, approach, p0, k)


def normal_force_from_approach(approach_m: ArrayLike, shape: HertzShape) -> np.ndarray:
    """Unilateral Hertz law N = C_H ⟨δ⟩^(3/2): no force (and no pull) without penetration."""
    d = np.maximum(np.asarray(approach_m, dtype=float), 0.0)
    return shape.stiffness_constant * d * np.sqrt(d)


def approach_from_normal_force(normal_force_N: ArrayLike, shape: HertzShape) -> np.ndarray:
    """δ = (N / C_H)^(2/3)."""
    n = np.asarray(normal_force_N, dtype=float)
    if np.any(n < 0.0):
        raise ValueError("normal_force_N must be >= 0")
    return (n / shape.stiffness_constant) ** (2.0 / 3.0)


def linearised_normal_stiffness(normal_force_N: float, params: ContactParameters) -> float:
    """Hertz tangent stiffness dN/dδ = 1.5 C_H^(2/3) N^(1/3) [N/m] of one wheel at the static
    normal load `normal_force_N` (1.416e9 N/m at 95 kN for the defaults, PHYSICS_NOTES §1.5).

    It is the stiffness along the contact normal. For the wheelset's vertical DOF it acts through
    cos²γ0 (γ0 = atan λ; 1 − 0.17 % for the default λ), and through the contact geometry it also
    couples lateral and roll — `track_service.physics.model.on_track_stiffness` gives the full 4×4.
    """
    n = number(normal_force_N, "normal_force_N", ge=0.0)
    return float(hertz_contact(n, shape_for(params)).tangent_stiffness_Npm)
