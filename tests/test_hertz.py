"""Hertz normal contact: closed-form sphere on plane, the wheel on UIC60 of PHYSICS_NOTES §1.5."""

from __future__ import annotations

import math

import numpy as np
import pytest

from track_service.physics.hertz import (
    approach_from_normal_force,
    curvature_sums_per_m,
    effective_modulus_Pa,
    hertz_contact,
    hertz_shape,
    linearised_normal_stiffness,
    normal_force_from_approach,
    shape_for,
)
from track_service.physics.parameters import ContactParameters

E, NU = 210e9, 0.3


def test_effective_modulus_of_steel() -> None:
    assert effective_modulus_Pa(E, NU) == pytest.approx(115.385e9, rel=1e-5)


def test_sphere_on_plane_matches_the_closed_form() -> None:
    radius, load = 0.01, 100.0
    e_star = effective_modulus_Pa(E, NU)
    shape = hertz_shape(0.5 / radius, 0.5 / radius, E, NU)
    h = hertz_contact(load, shape)
    a = (3 * load * radius / (4 * e_star)) ** (1 / 3)
    assert shape.parameter_m == 0.0
    assert h.semi_axis_a_m == pytest.approx(a, rel=1e-12)
    assert h.semi_axis_b_m == pytest.approx(a, rel=1e-12)
    assert h.approach_m == pytest.approx(a * a / radius, rel=1e-12)
    assert h.peak_pressure_Pa == pytest.approx(3 * load / (2 * math.pi * a * a), rel=1e-12)
    assert shape.stiffness_constant == pytest.approx(4 / 3 * e_star * math.sqrt(radius), rel=1e-12)
    assert h.tangent_stiffness_Npm == pytest.approx(1.5 * load / (a * a / radius), rel=1e-12)
    # PHYSICS_NOTES §1.4
    assert h.semi_axis_a_m * 1e3 == pytest.approx(0.1866, abs=5e-5)
    assert h.approach_m * 1e6 == pytest.approx(3.483, abs=5e-4)
    assert h.tangent_stiffness_Npm == pytest.approx(4.307e7, rel=1e-3)


def test_nearly_circular_contact_is_continuous_with_the_circle() -> None:
    circle = hertz_contact(100.0, hertz_shape(50.0, 50.0, E, NU))
    near = hertz_contact(100.0, hertz_shape(50.0, 50.005, E, NU))
    assert near.approach_m == pytest.approx(circle.approach_m, rel=1e-4)
    assert near.semi_axis_a_m == pytest.approx(circle.semi_axis_a_m, rel=1e-4)
    assert near.semi_axis_a_m > near.semi_axis_b_m  # the major axis lies along the smaller sum (A)


def test_wheel_on_uic60_crown_at_95_kN() -> None:
    params = ContactParameters()
    A, B = curvature_sums_per_m(params)
    assert np.allclose([A, B], [1.0870, 1.6667], rtol=0, atol=1e-4)
    shape = shape_for(params)
    h = hertz_contact(95e3, shape)
    assert shape.auxiliary_angle_deg == pytest.approx(77.85, abs=0.01)
    assert shape.parameter_m == pytest.approx(0.4342, abs=1e-4)
    assert h.semi_axis_a_m * 1e3 == pytest.approx(7.040, abs=5e-4)
    assert h.semi_axis_b_m * 1e3 == pytest.approx(5.296, abs=5e-4)
    assert shape.a_over_b == pytest.approx(1.329, abs=5e-4)
    assert h.approach_m * 1e6 == pytest.approx(100.6, abs=0.05)
    assert h.peak_pressure_Pa / 1e6 == pytest.approx(1217, abs=0.5)
    assert shape.stiffness_constant == pytest.approx(9.41e10, rel=5e-4)
    assert h.tangent_stiffness_Npm == pytest.approx(1.416e9, rel=5e-4)


@pytest.mark.parametrize(
    ("load_N", "a_mm", "b_mm", "delta_um", "k_GNpm"),
    [(50e3, 5.68, 4.28, 65.6, 1.14), (110e3, 7.39, 5.56, 111, 1.49), (150e3, 8.20, 6.17, 136, 1.65)],
)
def test_load_sweep(load_N: float, a_mm: float, b_mm: float, delta_um: float, k_GNpm: float) -> None:
    h = hertz_contact(load_N, shape_for(ContactParameters()))
    assert h.semi_axis_a_m * 1e3 == pytest.approx(a_mm, abs=0.005)
    assert h.semi_axis_b_m * 1e3 == pytest.approx(b_mm, abs=0.005)
    assert h.approach_m * 1e6 == pytest.approx(delta_um, rel=5e-3)
    assert h.tangent_stiffness_Npm / 1e9 == pytest.approx(k_GNpm, abs=0.005)


def test_force_approach_law_has_a_load_independent_constant() -> None:
    shape = shape_for(ContactParameters())
    loads = np.array([1e3, 20e3, 95e3, 300e3])
    h = hertz_contact(loads, shape)
    # a, b ∝ N^(1/3) at a fixed ratio; N = C_H δ^1.5 for every load
    assert np.allclose(h.semi_axis_a_m / h.semi_axis_b_m, shape.a_over_b)
    assert np.allclose(h.semi_axis_a_m / np.cbrt(loads), h.semi_axis_a_m[0] / np.cbrt(loads[0]))
    assert np.allclose(normal_force_from_approach(h.approach_m, shape), loads, rtol=1e-12)
    assert np.allclose(approach_from_normal_force(loads, shape), h.approach_m, rtol=1e-12)
    # secant stiffness N/δ is 2/3 of the tangent one
    assert np.allclose(loads / h.approach_m, 2 / 3 * h.tangent_stiffness_Npm)


def test_flipped_ellipse_for_a_worn_concave_tread() -> None:
    """B < A: the patch turns, its major axis now lateral (PHYSICS_NOTES §1.5 sensitivity)."""
    worn = ContactParameters(wheel_transverse_radius_m=-0.5)
    A, B = curvature_sums_per_m(worn)
    assert B < A
    shape = shape_for(worn)
    h = hertz_contact(95e3, shape)
    assert h.semi_axis_a_m < h.semi_axis_b_m
    assert h.semi_axis_a_m * 1e3 == pytest.approx(6.04, abs=0.005)
    assert h.semi_axis_b_m * 1e3 == pytest.approx(8.36, abs=0.005)
    assert h.approach_m * 1e6 == pytest.approx(86.3, abs=0.05)
    assert shape.stiffness_constant == pytest.approx(1.18e11, rel=5e-3)
    assert h.tangent_stiffness_Npm == pytest.approx(1.65e9, rel=5e-3)
    # swapping the curvature sums swaps the axes and leaves approach and stiffness alone
    swapped = hertz_contact(95e3, hertz_shape(B, A, E, NU))
    assert swapped.semi_axis_a_m == pytest.approx(h.semi_axis_b_m, rel=1e-12)
    assert swapped.semi_axis_b_m == pytest.approx(h.semi_axis_a_m, rel=1e-12)
    assert swapped.approach_m == pytest.approx(h.approach_m, rel=1e-12)


def test_rail_shoulder_radius() -> None:
    h = hertz_contact(95e3, shape_for(ContactParameters(rail_crown_radius_m=0.08)))
    assert h.semi_axis_a_m * 1e3 == pytest.approx(8.40, abs=0.005)
    assert h.semi_axis_b_m * 1e3 == pytest.approx(2.66, abs=0.005)
    assert h.peak_pressure_Pa / 1e9 == pytest.approx(2.03, abs=0.005)
    assert h.approach_m * 1e6 == pytest.approx(121, abs=0.5)


@pytest.mark.parametrize(("theta_deg", "m", "n"), [(30.0, 2.7306, 0.4931), (60.0, 1.4858, 0.7171)])
def test_timoshenko_coefficients(theta_deg: float, m: float, n: float) -> None:
    """a = m [3N/(4E*(A+B))]^(1/3), b = n […]^(1/3), tabulated against cos θ = (B−A)/(A+B)."""
    c = math.cos(math.radians(theta_deg))
    A, B, load = 1 - c, 1 + c, 1000.0
    h = hertz_contact(load, hertz_shape(A, B, E, NU))
    base = (3 * load / (4 * effective_modulus_Pa(E, NU) * (A + B))) ** (1 / 3)
    assert float(h.semi_axis_a_m) / base == pytest.approx(m, abs=1e-4)
    assert float(h.semi_axis_b_m) / base == pytest.approx(n, abs=1e-4)


def test_linearised_normal_stiffness_is_the_tangent_of_the_force_law() -> None:
    params = ContactParameters()
    shape = shape_for(params)
    k = linearised_normal_stiffness(95e3, params)
    assert k == pytest.approx(1.416e9, rel=5e-4)
    d0 = float(approach_from_normal_force(95e3, shape))
    h = 1e-9
    slope = (normal_force_from_approach(d0 + h, shape) - normal_force_from_approach(d0 - h, shape)) / (2 * h)
    assert k == pytest.approx(float(slope), rel=1e-6)
    assert linearised_normal_stiffness(0.0, params) == 0.0
    with pytest.raises(ValueError, match="normal_force_N"):
        linearised_normal_stiffness(-1.0, params)


# ---------------------------------------------------------------- SciPy's numbers without SciPy


def _samples_of_m() -> np.ndarray:
    """Parameters m in [0, 1): uniform, and logarithmically dense at both ends."""
    rng = np.random.default_rng(20261213)
    return np.concatenate(
        [
            rng.random(20000),
            10.0 ** rng.uniform(-20, 0, 5000),
            1.0 - 10.0 ** rng.uniform(-17, 0, 5000),
            [0.0, 1e-300, 0.5, 1 - 2**-52],
        ]
    )


def test_elliptic_integrals_equal_scipys_bit_for_bit() -> None:
    from scipy.special import ellipe, ellipk

    from track_service.physics import numerics

    ms = _samples_of_m()
    ours_k = np.array([numerics.ellipk(float(m)) for m in ms])
    ours_e = np.array([numerics.ellipe(float(m)) for m in ms])
    assert ours_k.tobytes() == ellipk(ms).tobytes()
    assert ours_e.tobytes() == ellipe(ms).tobytes()
    assert numerics.ellipk(1.0) == math.inf and numerics.ellipe(1.0) == 1.0
    with pytest.raises(ValueError, match="parameter"):
        numerics.ellipk(-0.1)


def test_the_hertz_shape_equals_the_scipy_solution_bit_for_bit() -> None:
    """The shape equation solved with scipy.optimize.brentq and scipy.special (as hertz_shape did
    before track_service.physics.numerics) gives the same m for every axis ratio, hence the same shape."""
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    from track_service.physics import numerics

    rng = np.random.default_rng(7)
    ratios = np.concatenate(
        [rng.random(400), 10.0 ** rng.uniform(-8, 0, 100), 1.0 - 10.0 ** rng.uniform(-12, -1, 100)]
    )
    for ratio in map(float, ratios):

        def scipy_residual(m: float, ratio: float = ratio) -> float:
            K, E = float(ellipk(m)), float(ellipe(m))
            return (K - E) / (E / (1.0 - m) - K) - ratio

        def residual(m: float, ratio: float = ratio) -> float:
            K, E = numerics.ellipk(m), numerics.ellipe(m)
            return (K - E) / (E / (1.0 - m) - K) - ratio

        lo, hi = 1e-12, 1.0 - 1e-15
        if scipy_residual(lo) * scipy_residual(hi) > 0.0:
            continue
        want = float(brentq(scipy_residual, lo, hi, xtol=1e-16, rtol=1e-15, maxiter=200))
        assert numerics.brentq(residual, lo, hi, xtol=1e-16, rtol=1e-15, maxiter=200) == want, ratio
    A, B = curvature_sums_per_m(ContactParameters())
    assert hertz_shape(A, B, E, NU).parameter_m == 0.43416168551681267  # the paper's wheel on UIC60


def test_brentq_refuses_an_unbracketed_or_unconverged_root() -> None:
    from track_service.physics import numerics

    with pytest.raises(ValueError, match="different signs"):
        numerics.brentq(lambda x: x * x + 1.0, -1.0, 1.0, 1e-12, 1e-12, 100)
    with pytest.raises(RuntimeError, match="converge"):
        numerics.brentq(lambda x: x**3 - 0.3, 0.0, 1.0, 1e-300, 1e-15, 2)
    assert numerics.brentq(lambda x: x - 0.25, 0.0, 1.0, 1e-16, 1e-15, 100) == 0.25
