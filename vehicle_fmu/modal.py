"""Modal analysis of the vehicle from the FMU's own M, C, K (Tables 3 and 4 of the paper).

Formulas (PHYSICS_NOTES §8): mass-normalised modes of K φ = ω² M φ; modal damping
ζ_i = φ_iᵀ C φ_i / (2 ω_i) (exact for the paper's classical damping C = 0.02 K, the diagonal
approximation otherwise); ω_d = ω √(1 − ζ²); critical speed V_R = ω_d l / (2π) (paper Eq. 2);
R_D = R_A = 1 / (2ζ√(1 − ζ²)), R_V = 1 / (2ζ) (paper Eq. 3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from vehicle_fmu.variables import DOF_NAMES, N_WHEELSETS, wheelset_dof_slice

DEFAULT_WAVELENGTHS_M = (1.0, 2.0, 2.5, 3.0, 7.5, 10.0, 18.234)
# The wavelength the paper pairs with each of its ten modes in Table 4 (DESIGN.md; mode 5's
# 30 km/h needs 3 m although the text names 18.234 m).
PAPER_WAVELENGTHS_M = (18.234, 7.5, 10.0, 7.5, 3.0, 7.5, 1.0, 2.5, 2.0, 2.0)
DISTINCT_RTOL = 1e-3  # eigenvalues closer than this (relative) are one entry, as in Table 3
ZETA_PEAK_LIMIT = 1.0 / math.sqrt(2.0)  # above it R_D has no peak (PHYSICS_NOTES §8)
MS_TO_KMH = 3.6


@dataclass
class Mode:
    n: int
    omega_n: float
    omega_d: float
    f_n: float
    f_d: float
    T_n: float
    T_d: float
    zeta: float
    multiplicity: int
    dominant_dofs: list[str]
    R_D: float
    R_V: float
    critical_speed_kmh: dict[str, float]
    # the paper computes R_D, R_V from ζ rounded to three decimals
    R_D_rounded_zeta: float
    R_V_rounded_zeta: float
    displacement_peak: bool  # False when ζ > 1/√2: R_D then describes no resonance peak
    shape: np.ndarray = field(repr=False)  # mass-normalised mode shape(s), (25, multiplicity)


@dataclass
class ModalResult:
    rigid_body_modes: int
    rigid_body_dofs: list[str]
    modes: list[Mode]
    wavelengths_m: tuple[float, ...]
    classical_damping: bool

    def to_json(self) -> dict[str, object]:
        modes = []
        for mode in self.modes:
            d = asdict(mode)
            d.pop("shape")
            modes.append(d)
        return {
            "rigid_body_modes": self.rigid_body_modes,
            "classical_damping": self.classical_damping,
            "modes": modes,
        }


def _wavelength_key(wavelength_m: float) -> str:
    return f"{wavelength_m:g}"


def amplification(zeta: float) -> tuple[float, float]:
    """(R_D = R_A, R_V) at resonance, paper Eq. 3."""
    return 1.0 / (2.0 * zeta * math.sqrt(1.0 - zeta * zeta)), 1.0 / (2.0 * zeta)


def dominant_dofs(shape: np.ndarray, mass_diag: np.ndarray, share: float = 0.8) -> list[str]:
    """DOFs carrying `share` of the mode's kinetic energy, largest first.

    For repeated frequencies the energy of the whole eigenspace is used, which does not depend
    on the basis the eigensolver happened to return."""
    energy = (mass_diag[:, None] * shape**2).sum(axis=1)
    energy /= energy.sum()
    order = np.lexsort((np.arange(energy.size), -np.round(energy, 9)))  # ties: DOF order
    names, total = [], 0.0
    for i in order:
        names.append(DOF_NAMES[i])
        total += energy[i]
        if total >= share:
            break
    return names


def generalized_eigh(K: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and mass-normalised eigenvectors (φᵀ M φ = I) of K φ = λ M φ, K
    symmetric, M symmetric positive definite: with M = L Lᵀ (Cholesky) the standard problem
    L⁻¹ K L⁻ᵀ y = λ y, φ = L⁻ᵀ y — the reduction of LAPACK's dsygvd behind scipy.linalg.eigh(K, M),
    in numpy: importing scipy.linalg cost 0.12–0.2 s of every run's start-up (measured
    2026-12-13, docs/startup.md). The modal table's numbers agree with scipy.linalg.eigh's to
    1e-14 relative for the free vehicle and 1e-11 with the contact's stiffness added, both at
    round-off (‖Kφ − λMφ‖/‖K‖ ≈ 1e-16 for either solver). Raises numpy.linalg.LinAlgError when M
    is not positive definite."""
    L = np.linalg.cholesky(M)
    reduced = np.linalg.solve(L, np.linalg.solve(L, K).T)  # L⁻¹ (L⁻¹ K)ᵀ = L⁻¹ K L⁻ᵀ
    eigenvalues, y = np.linalg.eigh(reduced)  # reads the lower triangle, as dsygvd does
    return eigenvalues, np.linalg.solve(L.T, y)


def modal_analysis(
    M: np.ndarray, C: np.ndarray, K: np.ndarray, wavelengths_m: Sequence[float] = DEFAULT_WAVELENGTHS_M
) -> ModalResult:
    omega2, phi = generalized_eigh(K, M)  # phi is mass-normalised
    omega_max = math.sqrt(max(omega2.max(), 0.0))
    rigid = omega2 < (1e-6 * omega_max) ** 2
    modal_c = phi.T @ C @ phi
    off = modal_c - np.diag(np.diag(modal_c))
    classical = bool(np.abs(off).max() <= 1e-8 * np.abs(np.diag(modal_c)).max())
    mass_diag = np.diag(M)

    elastic = np.flatnonzero(~rigid)
    groups: list[list[int]] = []
    for i in map(int, elastic):
        if groups and omega2[i] - omega2[groups[-1][0]] <= 2 * DISTINCT_RTOL * omega2[groups[-1][0]]:
            groups[-1].append(i)
        else:
            groups.append([i])

    modes = []
    for n, group in enumerate(groups, start=1):
        first = group[0]
        w = math.sqrt(omega2[first])
        zeta = float(modal_c[first, first]) / (2.0 * w)
        wd = w * math.sqrt(1.0 - zeta * zeta) if zeta < 1.0 else 0.0
        r_d, r_v = amplification(zeta) if zeta < 1.0 else (float("nan"), 1.0 / (2.0 * zeta))
        r_d3, r_v3 = amplification(round(zeta, 3)) if zeta < 1.0 else (float("nan"), r_v)
        modes.append(
            Mode(
                n=n,
                omega_n=w,
                omega_d=wd,
                f_n=w / (2 * math.pi),
                f_d=wd / (2 * math.pi),
                T_n=2 * math.pi / w,
                T_d=2 * math.pi / wd if wd > 0 else float("inf"),
                zeta=zeta,
                multiplicity=len(group),
                dominant_dofs=dominant_dofs(phi[:, group], mass_diag),
                R_D=r_d,
                R_V=r_v,
                R_D_rounded_zeta=r_d3,
                R_V_rounded_zeta=r_v3,
                critical_speed_kmh={
                    _wavelength_key(l): wd * l / (2 * math.pi) * MS_TO_KMH for l in wavelengths_m
                },
                displacement_peak=zeta < ZETA_PEAK_LIMIT,
                shape=phi[:, group],
            )
        )
    return ModalResult(
        rigid_body_modes=int(rigid.sum()),
        rigid_body_dofs=dominant_dofs(phi[:, rigid], mass_diag) if rigid.any() else [],
        modes=modes,
        wavelengths_m=tuple(wavelengths_m),
        classical_damping=classical,
    )


def add_wheelset_blocks(matrix: np.ndarray, block: np.ndarray) -> np.ndarray:
    """`matrix` (25x25) plus the same 4x4 (z, y, roll, yaw) block on every wheelset."""
    out = matrix.copy()
    for w in range(N_WHEELSETS):
        dofs = wheelset_dof_slice(w)
        out[dofs, dofs] += block
    return out


def mac(a: np.ndarray, b: np.ndarray, M: np.ndarray) -> float:
    """Mass-weighted modal assurance criterion between two (sets of) mode shapes."""
    cross = a.T @ M @ b
    return float(np.linalg.norm(cross) ** 2 / (np.linalg.norm(a.T @ M @ a) * np.linalg.norm(b.T @ M @ b)))


def fmu_matrices(
    parameters: dict[str, float] | None = None, fmu_path: str | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, C, K as the FMI 3 vehicle FMU assembles them, after setting `parameters`."""
    from vehicle_fmu.runtime import VehicleFMU

    with VehicleFMU(fmu_path, fmi_version=3, instance_name="modal") as fmu:
        fmu.set_parameters(parameters or {})
        fmu.initialize()
        return fmu.matrices()
