"""A single free wheelset on these creep forces runs Klingel's kinematic oscillation (§3.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from track_service.physics.contact import ContactModel
from track_service.physics.model import WHEELSET_MASS_KG, static_wheel_load_N
from track_service.physics.parameters import (
    PAPER_KLINGEL_WAVELENGTH_M,
    ContactParameters,
    klingel_wavelength_m,
)

WHEELSET_YAW_INERTIA_KGM2 = 989.0


def test_default_conicity_gives_the_papers_wavelength() -> None:
    params = ContactParameters()
    assert params.conicity == pytest.approx(0.04097, abs=5e-6)
    assert params.klingel_wavelength_m() == pytest.approx(PAPER_KLINGEL_WAVELENGTH_M, rel=1e-12)
    # L ∝ λ^(−1/2)
    quadrupled = klingel_wavelength_m(4 * params.conicity, 0.46, 0.75)
    assert quadrupled == pytest.approx(PAPER_KLINGEL_WAVELENGTH_M / 2)


def free_wheelset_wavelength_m(params: ContactParameters, speed_mps: float, y0_m: float = 1e-3) -> float:
    """Integrate lateral displacement y and yaw ψ of one wheelset without suspension. Bounce and
    roll follow so that both wheels keep the static load (δ_L = δ_R = δ_static): roll
    φ = λy/(b0 − λ r0), which with the quadratic penetration terms fixes z too. Returns the
    wavelength V·T of y(t) from its upward zero crossings."""
    model = ContactModel(params)
    lam, r0, b0 = params.conicity, params.wheel_radius_m, params.contact_half_distance_m
    kappa, quad = lam / (b0 - lam * r0), r0 + lam * b0
    cos_g = model.cos_gamma
    delta_static = model.approach_for_normal_force(static_wheel_load_N() / cos_g)

    def pose(y: float, psi: float, y_rate: float, psi_rate: float) -> tuple[np.ndarray, np.ndarray]:
        phi, phi_rate = kappa * y, kappa * y_rate
        z = -delta_static / cos_g + y * phi + 0.5 * quad * phi * phi
        z_rate = y_rate * phi + y * phi_rate + quad * phi * phi_rate
        return (np.tile([z, y, phi, psi], (4, 1)), np.tile([z_rate, y_rate, phi_rate, psi_rate], (4, 1)))

    def rhs(t: float, x: np.ndarray) -> list[float]:
        q, qd = pose(*x)
        c = model.evaluate(q, qd, qd[:, 3], speed_mps)
        force = c.generalized_force[0]
        return [x[2], x[3], force[1] / WHEELSET_MASS_KG, force[3] / WHEELSET_YAW_INERTIA_KGM2]

    q, qd = pose(y0_m, 0.0, 0.0, 0.0)
    c = model.evaluate(q, qd, qd[:, 3], speed_mps)
    assert np.allclose(c.normal_force_N * cos_g, static_wheel_load_N(), rtol=1e-9)  # loads held
    periods = 4
    t_end = periods * klingel_wavelength_m(lam, r0, b0) / speed_mps
    sol = solve_ivp(
        rhs,
        (0.0, t_end),
        [y0_m, 0.0, 0.0, 0.0],
        method="Radau",
        rtol=1e-8,
        atol=[1e-10, 1e-10, 1e-9, 1e-9],
        dense_output=True,
    )
    assert sol.success
    t = np.linspace(0.0, t_end, 20001)
    y = sol.sol(t)[0]
    up = np.where((y[:-1] < 0.0) & (y[1:] >= 0.0))[0]
    crossings = t[up] - y[up] * (t[up + 1] - t[up]) / (y[up + 1] - y[up])
    assert len(crossings) >= periods - 1
    assert np.abs(y).max() < 5 * y0_m  # still the small-amplitude, linear-creep regime
    return speed_mps * float(np.mean(np.diff(crossings)))


@pytest.mark.parametrize("speed_mps", [5.0, 10.0])
def test_free_wheelset_oscillates_at_klingels_wavelength(speed_mps: float) -> None:
    params = ContactParameters()
    wavelength = free_wheelset_wavelength_m(params, speed_mps)
    assert wavelength == pytest.approx(params.klingel_wavelength_m(), rel=0.02)


def test_kinematic_wavelength_follows_the_conicity() -> None:
    params = ContactParameters(conicity=0.15)
    wavelength = free_wheelset_wavelength_m(params, 5.0)
    assert wavelength == pytest.approx(2 * math.pi * math.sqrt(0.46 * 0.75 / 0.15), rel=0.02)
