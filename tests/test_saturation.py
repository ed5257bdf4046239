"""Vermeulen–Johnson cubic saturation of the resultant (Shen–Hedrick–Elkins), PHYSICS_NOTES §4."""

from __future__ import annotations

import numpy as np
import pytest

from track_service.physics.saturation import factor, factor_slope, saturate, utilisation


def test_linear_for_small_creepage() -> None:
    u = np.array([1e-6, 1e-4, 1e-2])
    # Kalker's slope 1 at the origin; the saturated force falls short of the linear one by < u/3
    deficit = 1 - utilisation(u) / u
    assert np.all((deficit > 0) & (deficit < u / 3))
    assert deficit[0] < 1e-6
    assert factor(0.0) == 1.0


def test_reference_values() -> None:
    assert utilisation([0.5, 1.0, 2.0]) == pytest.approx([0.421, 0.704, 0.963], abs=5e-4)
    assert utilisation(3.0) == 1.0


def test_never_above_the_friction_limit_and_monotonic() -> None:
    u = np.linspace(0.0, 200.0, 200_001)
    g = utilisation(u)
    assert g.max() <= 1.0
    assert np.all(np.diff(g) >= 0.0)
    rng = np.random.default_rng(4)
    fx, fy = rng.normal(0, 5e4, 1000), rng.normal(0, 5e4, 1000)
    mu, load = 0.35, rng.uniform(1e3, 1.5e5, 1000)
    s = saturate(fx, fy, rng.normal(0, 1e2, 1000), load, mu)
    assert np.all(np.hypot(s.longitudinal_N, s.lateral_N) <= mu * load * (1 + 1e-12))


def test_continuous_value_and_slope_at_full_slip() -> None:
    lo, hi = 3.0 - 1e-9, 3.0 + 1e-9
    assert utilisation(lo) == pytest.approx(utilisation(hi), abs=1e-12)
    assert factor(lo) == pytest.approx(factor(hi), abs=1e-9)
    assert factor(3.0) == pytest.approx(1 / 3)
    assert factor_slope(lo) == pytest.approx(factor_slope(hi), abs=1e-8)
    h = 1e-6
    slope_g = (utilisation(3 - h) - utilisation(3 - 2 * h)) / h
    assert abs(float(slope_g)) < 1e-5  # the cubic reaches the limit with zero slope


def test_factor_slope_is_the_derivative_of_the_factor() -> None:
    u = np.array([0.0, 0.3, 1.0, 2.5, 2.999, 3.001, 5.0, 40.0])
    h = 1e-6
    numeric = (factor(u + h) - factor(np.maximum(u - h, 0.0))) / (u + h - np.maximum(u - h, 0.0))
    assert np.allclose(factor_slope(u), numeric, atol=1e-6)


def test_direction_kept_and_spin_moment_scaled_alike() -> None:
    s = saturate(3e4, -4e4, 250.0, 9e4, 0.3)
    assert s.longitudinal_N / s.lateral_N == pytest.approx(3e4 / -4e4)
    assert s.spin_moment_Nm / 250.0 == pytest.approx(float(s.factor))
    assert np.hypot(s.longitudinal_N, s.lateral_N) == pytest.approx(float(utilisation(5e4 / 2.7e4)) * 2.7e4)


def test_no_load_no_tangential_force() -> None:
    s = saturate(1e3, 1e3, 10.0, 0.0, 0.35)
    assert (s.longitudinal_N, s.lateral_N, s.spin_moment_Nm) == (0.0, 0.0, 0.0)
