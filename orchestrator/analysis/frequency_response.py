"""Frequency response of the vehicle on the track, linearised at its static load.

The vehicle's M, C, K (from the FMU) plus, on every wheelset, the contact stiffness and damping
K_c, C_c of the track model at the static pose and the running speed. A rail offset r(t) acts
through the contact: M q̈ + (C + C_c) q̇ + (K + K_c) q = K_c r + C_c ṙ. For a harmonic
irregularity of wavelength l at speed V (ω = 2πV/l) each wheelset j sees its rails with the phase
of its position x_j, and

    (−ω² M + iω (C + C_c) + K + K_c) Q = (K_c + iω C_c) R.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from vehicle_fmu import variables as v

if TYPE_CHECKING:
    from track_service.physics.parameters import ContactParameters

from vehicle_fmu.modal import add_wheelset_blocks


def on_track_matrices(
    M: np.ndarray,
    C: np.ndarray,
    K: np.ndarray,
    gravity_mps2: float,
    speed_mps: float,
    contact: ContactParameters | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(K + K_c, C + C_c, K_c block, C_c block) at the static wheel load and `speed_mps`."""
    from orchestrator.analysis.modal_command import static_wheel_load_N
    from track_service.physics.model import on_track_stiffness
    from track_service.physics.parameters import ContactParameters

    params = contact if contact is not None else ContactParameters()
    k_block, c_block = on_track_stiffness(params, static_wheel_load_N(M, gravity_mps2), speed_mps)
    return add_wheelset_blocks(K, k_block), add_wheelset_blocks(C, c_block), k_block, c_block


def vertical_rail_input(
    wavelength_m: float,
    wheelset_x_m: Sequence[float],
    lag_deg: float = 0.0,
    contact_half_distance_m: float = 0.75,
) -> np.ndarray:
    """Complex rail offsets (4, 4) per metre of amplitude for z_L = sin(Ωx), z_R = sin(Ωx − lag):
    z_rail = mean of the rails, roll_rail = (z_L − z_R) / (2 b0); value = Im(R e^{iωt})."""
    k = 2.0 * math.pi / wavelength_m
    lag = math.radians(lag_deg)
    R = np.zeros((4, 4), dtype=complex)
    for j, x in enumerate(wheelset_x_m):
        left = np.exp(1j * k * x)
        right = np.exp(1j * (k * x - lag))
        R[j, 0] = 0.5 * (left + right)
        R[j, 2] = (left - right) / (2.0 * contact_half_distance_m)
    return R


def harmonic_response(
    M: np.ndarray,
    C_total: np.ndarray,
    K_total: np.ndarray,
    k_block: np.ndarray,
    c_block: np.ndarray,
    omega_radps: float,
    rail: np.ndarray,
) -> np.ndarray:
    """Complex amplitudes (25,) of all DOFs for the complex rail offsets `rail` (4, 4)."""
    forcing = np.zeros(v.N_DOF, dtype=complex)
    for j in range(v.N_WHEELSETS):
        forcing[v.wheelset_dof_slice(j)] = (k_block + 1j * omega_radps * c_block) @ rail[j]
    dynamic = -(omega_radps**2) * M + 1j * omega_radps * C_total + K_total
    return np.linalg.solve(dynamic, forcing)
