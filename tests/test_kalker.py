"""Kalker's C_ij table, its interpolation and the creep coefficients f_ij (PHYSICS_NOTES §2)."""

from __future__ import annotations

import numpy as np
import pytest

from track_service.physics.hertz import hertz_contact, shape_for
from track_service.physics.kalker import (
    RATIO_NODES,
    TABLE,
    creep_coefficients,
    kalker_coefficients,
    poisson_weights,
)
from track_service.physics.parameters import ContactParameters


def test_table_values_at_the_nodes() -> None:
    """Circular contact, ν = 0.25 (Kalker's table as cross-checked in two codes)."""
    c = kalker_coefficients(1.0, 0.25)
    assert np.allclose([c.C11, c.C22, c.C23, c.C33], [4.12, 3.67, 1.47, 1.19], rtol=0, atol=1e-12)
    c = kalker_coefficients(1.0 / 0.9, 0.25)  # b/a = 0.9, the one entry where sources disagree
    assert float(c.C23) == pytest.approx(1.59, abs=1e-12)


def test_longitudinal_and_lateral_coefficients_coincide_for_nu_zero() -> None:
    """At ν = 0 the elastic problem is isotropic in the contact plane: C11 = C22."""
    ratios = np.geomspace(0.1, 10.0, 41)
    c = kalker_coefficients(ratios, 0.0)
    assert np.allclose(c.C11, c.C22)


def test_lateral_and_spin_coupling_grow_with_the_patch_length_in_rolling_direction() -> None:
    for nu in (0.0, 0.25, 0.3, 0.5):
        c = kalker_coefficients(RATIO_NODES, nu)
        assert np.all(np.diff(c.C22) > 0) and np.all(np.diff(c.C23) > 0), nu
        assert np.all(np.diff(c.C33) < 0), nu  # spin: the opposite trend (C33 ∝ 1/g as a/b → 0)


@pytest.mark.parametrize("nu", [0.0, 0.25, 0.5])
def test_slender_patch_approaches_the_thin_strip_limits(nu: float) -> None:
    """a/b → 0 asymptotes (§2.2): C11 → π²/(4(1−ν)), C22 → π²/4, C33 → π²/(16(1−ν) a/b);
    at the last node, a/b = 0.1, the table is within a few per cent of them."""
    g = 0.1
    c = kalker_coefficients(g, nu)
    assert float(c.C11) == pytest.approx(np.pi**2 / (4 * (1 - nu)), rel=0.06)
    assert float(c.C22) == pytest.approx(np.pi**2 / 4, rel=0.06)
    assert float(c.C33) == pytest.approx(np.pi**2 / (16 * (1 - nu) * g), rel=0.06)


def test_quadratic_interpolation_in_poisson_ratio() -> None:
    assert poisson_weights(0.3) == pytest.approx([-0.08, 0.96, 0.12], abs=1e-15)
    for nu, column in ((0.0, 0), (0.25, 1), (0.5, 2)):  # reproduces the tabulated columns
        c = kalker_coefficients(RATIO_NODES, nu)
        assert np.allclose(c.C11, TABLE["C11"][:, column], atol=1e-12)
    c = kalker_coefficients([0.1, 1.0, 10.0], 0.3)  # the notes' "ν = 0.3 (interp.)" columns
    assert np.allclose(c.C11, [3.559, 4.307, 11.924], rtol=0, atol=5e-4)
    assert np.allclose(c.C22, [2.522, 3.729, 13.352], rtol=0, atol=5e-4)
    assert np.allclose(c.C23, [0.515, 1.500, 15.200], rtol=0, atol=5e-4)
    assert np.allclose(c.C33, [8.839, 1.185, 0.469], rtol=0, atol=5e-4)


def test_worked_example_of_the_notes() -> None:
    """§1.5 patch (a/b = 1.329), ν = 0.3 interpolated, G = 80.77 GPa (§2.2)."""
    params = ContactParameters()
    h = hertz_contact(95e3, shape_for(params))
    c = kalker_coefficients(h.semi_axis_a_m / h.semi_axis_b_m, 0.3)
    assert np.allclose([c.C11, c.C22, c.C23, c.C33], [4.623, 4.168, 1.878, 0.989], rtol=0, atol=5e-4)
    assert params.shear_modulus_Pa == pytest.approx(80.77e9, rel=1e-4)
    f = creep_coefficients(h.semi_axis_a_m, h.semi_axis_b_m, params.shear_modulus_Pa, 0.3)
    assert float(f.f11) == pytest.approx(1.392e7, rel=5e-4)
    assert float(f.f22) == pytest.approx(1.255e7, rel=5e-4)
    assert float(f.f23) == pytest.approx(3.454e4, rel=5e-4)
    assert float(f.f33) == pytest.approx(1.111e2, rel=5e-4)
    f25 = creep_coefficients(h.semi_axis_a_m, h.semi_axis_b_m, params.shear_modulus_Pa, 0.25)
    assert np.allclose([f25.f11, f25.f22], [1.337e7, 1.231e7], rtol=5e-4, atol=0)


def test_creep_coefficients_scale_with_the_load_as_the_patch_does() -> None:
    """a, b ∝ N^(1/3) at fixed a/b, hence f11, f22 ∝ N^(2/3), f23 ∝ N, f33 ∝ N^(4/3)."""
    params = ContactParameters()
    shape = shape_for(params)
    loads = np.array([40e3, 80e3, 160e3])
    h = hertz_contact(loads, shape)
    f = creep_coefficients(h.semi_axis_a_m, h.semi_axis_b_m, params.shear_modulus_Pa, 0.3)
    for values, power in ((f.f11, 2 / 3), (f.f22, 2 / 3), (f.f23, 1.0), (f.f33, 4 / 3)):
        assert np.allclose(values / loads**power, values[0] / loads[0] ** power, rtol=1e-12)


def test_ratios_outside_the_table_are_refused() -> None:
    with pytest.raises(ValueError, match="outside Kalker's table"):
        kalker_coefficients(0.05, 0.3)
    with pytest.raises(ValueError, match="outside Kalker's table"):
        kalker_coefficients(12.0, 0.3)
    with pytest.raises(ValueError, match="poisson_ratio"):
        kalker_coefficients(1.0, 0.6)
