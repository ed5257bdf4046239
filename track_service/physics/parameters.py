"""Wheel–rail contact parameters of one run, with documented defaults and their sources.

Sources: PHYSICS_NOTES.md (§1.5 geometry and material, §3.3 Klingel, §4 friction) and the seed
paper (the 18.234 m kinematic wavelength of its Table 4).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from track_service.physics import validation as v

# The paper's kinematic (hunting) wavelength, Table 4 mode 1.
PAPER_KLINGEL_WAVELENGTH_M = 18.234


def klingel_wavelength_m(conicity: float, wheel_radius_m: float, contact_half_distance_m: float) -> float:
    """Klingel's kinematic wavelength L = 2π √(r0 b0 / λ) of a free wheelset (PHYSICS_NOTES §3.2)."""
    if conicity <= 0.0:
        raise ValueError(f"Klingel's wavelength needs a conicity > 0, got {conicity!r}")
    return 2.0 * math.pi * math.sqrt(wheel_radius_m * contact_half_distance_m / conicity)


def conicity_for_klingel_wavelength(
    wavelength_m: float, wheel_radius_m: float, contact_half_distance_m: float
) -> float:
    """The conicity λ = r0 b0 (2π/L)² whose Klingel wavelength is `wavelength_m`."""
    return wheel_radius_m * contact_half_distance_m * (2.0 * math.pi / wavelength_m) ** 2


# λ such that Klingel's formula with r0 = 0.46 m, b0 = 0.75 m gives the paper's 18.234 m:
# 0.040965 (PHYSICS_NOTES §3.3 rounds it to 0.04097). The paper's own λ is unknown.
DEFAULT_CONICITY = conicity_for_klingel_wavelength(PAPER_KLINGEL_WAVELENGTH_M, 0.46, 0.75)


@dataclass(frozen=True)
class ContactParameters:
    """Wheel and rail geometry, material and friction (SI units; names carry the unit).

    wheel_radius_m             r0, nominal rolling radius: 0.46 m (PHYSICS_NOTES §1.5).
    rail_crown_radius_m        transverse radius of the rail head: 0.30 m, the UIC60 crown (§1.1).
    wheel_transverse_radius_m  transverse radius of the tread, signed (negative = concave, worn);
                               inf = straight conical tread (§1.1). Only the Hertz curvature
                               uses it; the kinematics stay those of a cone.
    conicity                   λ = tan(contact angle) of the conical tread; also the equivalent
                               conicity of the model (see contact.py). Default 0.040965 makes
                               Klingel's wavelength with b0 = 0.75 m, r0 = 0.46 m equal to the
                               paper's 18.234 m (§3.3).
    contact_half_distance_m    b0, half the lateral distance between the two nominal contact
                               points: 0.75 m (§3.3, contact points ≈ 1.50 m apart on 1435 mm).
    gauge_m                    track gauge, 1.435 m (standard gauge); only checked against b0.
    friction_coefficient       μ: 0.35, a common dry-rail simulation value (§4; dry 0.3–0.45).
    youngs_modulus_Pa          E of wheel and rail steel: 210 GPa (§1.5).
    poisson_ratio              ν: 0.3 (§1.5); Kalker's table is interpolated at it (§2.2).
    normal_damping_Nspm        c_n, optional viscous damping of the normal contact
                               (N = C_H δ^1.5 + c_n δ̇, never pulling): 0, i.e. purely elastic Hertz.
    creep_scale                factor on all Kalker coefficients (0.5–0.8 is sometimes used for
                               contaminated rails, §2.2): 1, i.e. Kalker's theory as published.
    """

    wheel_radius_m: float = 0.46
    rail_crown_radius_m: float = 0.30
    wheel_transverse_radius_m: float = math.inf
    conicity: float = DEFAULT_CONICITY
    contact_half_distance_m: float = 0.75
    gauge_m: float = 1.435
    friction_coefficient: float = 0.35
    youngs_modulus_Pa: float = 210e9
    poisson_ratio: float = 0.3
    normal_damping_Nspm: float = 0.0
    creep_scale: float = 1.0

    def __post_init__(self) -> None:  # as the payload's `contact` (from_mapping: checked there)
        v.check_contact({f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None) -> ContactParameters:
        """From a configure payload's `contact` table that `validation.check_configure` returned
        (checked, numbers as floats; TrackModel.from_config), without checking it again."""
        params = object.__new__(cls)
        for f in fields(cls):
            object.__setattr__(params, f.name, (mapping or {}).get(f.name, f.default))
        return params

    @property
    def contact_angle_rad(self) -> float:
        """Contact angle γ0 of the conical tread, tan γ0 = λ."""
        return math.atan(self.conicity)

    @property
    def shear_modulus_Pa(self) -> float:
        """G = E / (2 (1 + ν)), the same steel for wheel and rail."""
        return self.youngs_modulus_Pa / (2.0 * (1.0 + self.poisson_ratio))

    def klingel_wavelength_m(self) -> float:
        """Klingel's wavelength for these r0, b0, λ (18.234 m with the defaults)."""
        return klingel_wavelength_m(self.conicity, self.wheel_radius_m, self.contact_half_distance_m)
