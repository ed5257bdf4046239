"""Ride comfort and safety indices against PHYSICS_NOTES.md §6 numbers and hand calculations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic import synthetic_step

from orchestrator.analysis.indices import (
    IndexCalculator,
    SlidingMean,
    nadal_limit,
    prudhomme_limit_N,
    window_samples,
)
from orchestrator.analysis.sperling import SpectralWz, weighting, wz_classic, wz_harmonic_spectral
from track_service.result import ContactResult

Q0 = 94_600.0


def contact_with(
    normal: np.ndarray | None = None,
    lateral: np.ndarray | None = None,
    axle_lateral: np.ndarray | None = None,
) -> ContactResult:
    _, c = synthetic_step(0)
    c.normal_force_N = np.full((4, 2), Q0) if normal is None else np.asarray(normal, float)
    c.lateral_force_N = np.zeros((4, 2)) if lateral is None else np.asarray(lateral, float)
    c.generalized_force = np.zeros((4, 4))
    if axle_lateral is not None:
        c.generalized_force[:, 1] = axle_lateral
    return c


def run_accelerations(
    calc: IndexCalculator, seconds: float, *, z_accel=None, roll_accel=None, pitch_accel=None
) -> None:
    """Feed car body accelerations (functions of t) with a quiet contact."""
    contact = contact_with()
    outputs = np.zeros(75)
    for k in range(round(seconds / calc.dt_s)):
        t = k * calc.dt_s
        outputs[50] = z_accel(t) if z_accel else 0.0
        outputs[51] = roll_accel(t) if roll_accel else 0.0
        outputs[52] = pitch_accel(t) if pitch_accel else 0.0
        calc.step(outputs, contact)


# -- Sperling ----------------------------------------------------------------------------------


def test_classic_and_spectral_numbers_of_the_physics_notes() -> None:
    # 1 m/s² peak at 2 Hz: 3.417 classic, 3.430 spectral with 2G (PHYSICS_NOTES §6.1)
    assert wz_classic(1.0, 2.0) == pytest.approx(3.417, abs=5e-4)
    assert wz_harmonic_spectral(1.0, 2.0) == pytest.approx(3.430, abs=5e-4)
    assert weighting(2.0, "lateral") == pytest.approx(1.25 * weighting(2.0))


@pytest.mark.parametrize("f_hz", [2.0, 8.0, 3.3])
def test_spectral_wz_of_a_harmonic_matches_the_classic_formula(f_hz: float) -> None:
    dt, n = 1e-3, 5000
    t = np.arange(n) * dt
    for peak in (0.3, 1.0):
        wz = SpectralWz(n, dt)(peak * np.sin(2 * np.pi * f_hz * t + 0.4))
        assert wz == pytest.approx(wz_harmonic_spectral(peak, f_hz), rel=2e-3)
        assert wz == pytest.approx(wz_classic(peak, f_hz), rel=0.02)  # smooth B_s vs piecewise F


def test_streaming_sperling_vertical_at_centre_and_over_the_bogies() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0))
    run_accelerations(calc, 4.9, z_accel=lambda t: math.sin(4 * math.pi * t))
    assert all(v is None or math.isnan(v) for v in calc.current()["sperling"].values())
    run_accelerations(calc, 0.2, z_accel=lambda t: math.sin(4 * math.pi * (t + 4.9)))
    wz = calc.current()["sperling"]
    assert wz["vertical"] == pytest.approx(3.430, abs=0.01)
    assert wz["vertical_bogie1"] == pytest.approx(wz["vertical"])  # no pitch: same everywhere
    assert wz["lateral"] == pytest.approx(0.0, abs=1e-6)

    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0))
    pitch_peak = 0.1  # rad/s²: 0.75 m/s² peak above the bogies (x = ±7.5 m), none at the centre
    run_accelerations(calc, 5.0, pitch_accel=lambda t: pitch_peak * math.sin(2 * math.pi * 8 * t))
    wz = calc.current()["sperling"]
    assert wz["vertical_bogie1"] == pytest.approx(wz_harmonic_spectral(0.75, 8.0), rel=2e-3)
    assert wz["vertical_bogie2"] == pytest.approx(wz["vertical_bogie1"], rel=1e-9)
    assert wz["vertical"] == pytest.approx(0.0, abs=1e-6)


def test_lateral_sperling_from_roll_at_floor_height() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0), floor_height_m=-0.5)
    # a_y = −h·roll_accel = 0.5 · 2 sin(2π·2t): 1 m/s² peak lateral at 2 Hz
    run_accelerations(calc, 5.0, roll_accel=lambda t: 2.0 * math.sin(4 * math.pi * t))
    lateral = calc.current()["sperling"]["lateral"]
    assert lateral == pytest.approx(wz_harmonic_spectral(1.0, 2.0, "lateral"), rel=2e-3)
    assert lateral == pytest.approx(wz_classic(1.0, 2.0, "lateral"), rel=0.03)


def test_sperling_is_updated_each_second_over_the_last_window() -> None:
    calc = IndexCalculator(1e-2, 20.0, np.full((4, 2), Q0), sperling_window_s=2.0, sperling_update_s=1.0)
    run_accelerations(calc, 2.0, z_accel=lambda t: math.sin(4 * math.pi * t))
    first = calc.current()["sperling"]["vertical"]
    run_accelerations(calc, 0.9)  # quiet: the value holds until the next update
    assert calc.current()["sperling"]["vertical"] == first
    run_accelerations(calc, 0.1)  # 1 s later: half of the window is quiet
    second = calc.current()["sperling"]["vertical"]
    assert second < first
    run_accelerations(calc, 1.0)  # the window is all quiet now
    assert calc.current()["sperling"]["vertical"] == pytest.approx(0.0, abs=1e-6)
    assert calc.summary()["sperling"]["vertical"]["max"] == pytest.approx(first)
    assert calc.summary()["sperling"]["windows"] == 3


# -- Nadal, ΔQ/Q, Prud'homme ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("gamma", "mu", "limit"),
    [
        (70, 0.36, 1.20),
        (70, 0.30, 1.34),
        (70, 0.50, 0.95),
        (68, 0.25, 1.37),
        (75, 0.50, 1.13),
        (60, 0.36, 0.85),
    ],
)
def test_nadal_limits_of_the_physics_notes(gamma: float, mu: float, limit: float) -> None:
    assert nadal_limit(gamma, mu) == pytest.approx(limit, abs=0.005)
    g = math.radians(gamma)
    assert nadal_limit(gamma, mu) == pytest.approx((math.tan(g) - mu) / (1 + mu * math.tan(g)))


def test_prudhomme_limit_for_a_190_kN_axle() -> None:
    assert prudhomme_limit_N(190e3) == pytest.approx(73.3e3, abs=50)
    assert prudhomme_limit_N(190e3, alpha=0.85) == pytest.approx(62.3e3, abs=50)


def test_windows_in_metres_become_samples() -> None:
    assert window_samples(2.0, 20.0, 1e-3) == 100
    assert window_samples(2.0, 300 / 3.6, 1e-3) == 24
    assert window_samples(2.0, 0.0, 1e-3) == 1
    mean = SlidingMean(3, (2,))
    out = np.empty(2)
    for value, expected in ((1.0, 1.0), (2.0, 1.5), (3.0, 2.0), (7.0, 4.0), (7.0, 17 / 3)):
        mean.push(np.full(2, value), out)
        assert out == pytest.approx(expected)


def test_nadal_y_over_q_is_a_2_m_sliding_mean() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0))  # 2 m = 100 steps
    outputs = np.zeros(75)
    quiet = contact_with()
    lateral = np.zeros((4, 2))
    lateral[0, 0] = -0.6 * 80e3  # magnitude counts: 0.6 against Q = 80 kN
    normal = np.full((4, 2), Q0)
    normal[0, 0] = 80e3
    flanging = contact_with(normal, lateral)
    for _ in range(200):
        calc.step(outputs, quiet)
    for _ in range(50):
        calc.step(outputs, flanging)
    assert calc.current()["wheelset1"]["left"]["y_over_q"] == pytest.approx(0.3)
    for _ in range(50):
        calc.step(outputs, flanging)
    assert calc.current()["wheelset1"]["left"]["y_over_q"] == pytest.approx(0.6)
    assert calc.current()["wheelset1"]["right"]["y_over_q"] == 0.0
    assert calc.current()["wheelset1"]["left"]["delta_q_over_q"] == pytest.approx(1 - 80e3 / Q0)
    s = calc.summary()
    assert s["nadal"]["max"] == pytest.approx(0.6) and s["nadal"]["passed"] is True
    assert s["nadal"]["max_y_over_q"]["wheelset1"]["left"] == pytest.approx(0.6)
    assert s["nadal"]["limit"] == pytest.approx(1.20, abs=0.005)


def test_wheel_unloading_against_the_first_step_or_a_given_static_load() -> None:
    outputs = np.zeros(75)
    q0 = np.full((4, 2), Q0)
    q0[2, 1] = 90e3
    calc = IndexCalculator(1e-3, 20.0)  # static load = first step
    calc.step(outputs, contact_with(q0))
    normal = q0.copy()
    normal[2, 1] = 0.3 * 90e3
    calc.step(outputs, contact_with(normal))
    assert calc.current()["wheelset3"]["right"]["delta_q_over_q"] == pytest.approx(0.7)
    s = calc.summary()
    assert s["wheel_unloading"]["max"] == pytest.approx(0.7)
    assert s["wheel_unloading"]["passed"] is False  # limit 0.6
    assert s["passed"] is None  # no full Sperling window in two steps
    np.testing.assert_array_equal(s["wheel_unloading"]["static_wheel_load_N"], q0)

    given = IndexCalculator(1e-3, 20.0, np.full((4, 2), 100e3))
    given.step(outputs, contact_with(np.full((4, 2), 75e3)))
    assert given.current()["wheelset1"]["left"]["delta_q_over_q"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="positive"):
        IndexCalculator(1e-3, 20.0, np.zeros((4, 2)))


def test_prudhomme_sum_y_per_axle() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), 95e3))  # P0 = 190 kN → 73.3 kN
    outputs = np.zeros(75)
    for _ in range(100):
        calc.step(outputs, contact_with(axle_lateral=np.array([-80e3, 10e3, 0.0, 0.0])))
    current = calc.current()
    assert current["wheelset1"]["sum_y"] == pytest.approx(-80e3)
    assert current["wheelset1"]["sum_y_limit"] == pytest.approx(73.3e3, abs=50)
    s = calc.summary()["prudhomme"]
    assert s["max_abs_sum_y_N"]["wheelset1"] == pytest.approx(80e3)
    assert s["max_abs_sum_y_N"]["wheelset2"] == pytest.approx(10e3)
    assert s["passed"] is False


def test_settle_time_keeps_the_initial_transient_out_of_the_maxima() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0), settle_time_s=0.1)
    outputs = np.zeros(75)
    for _ in range(100):
        calc.step(outputs, contact_with(np.full((4, 2), 0.1 * Q0)))  # settling: 90 % unloaded
    for _ in range(100):
        calc.step(outputs, contact_with(np.full((4, 2), 0.9 * Q0)))
    assert calc.summary()["wheel_unloading"]["max"] == pytest.approx(0.1)


def test_update_returns_the_indices_message() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0))
    outputs, contact = synthetic_step(1)
    msg = calc.update(outputs, contact)
    assert set(msg) == {"distance", "sperling", "wheelset1", "wheelset2", "wheelset3", "wheelset4", "limits"}
    assert set(msg["wheelset2"]) == {"left", "right", "sum_y", "sum_y_limit"}
    assert msg["limits"] == {"sperling": 3.0, "y_over_q": calc.nadal_limit, "delta_q_over_q": 0.6}


def test_static_load_waits_for_every_wheel_to_be_loaded() -> None:
    calc = IndexCalculator(1e-3, 20.0)
    outputs = np.zeros(75)
    calc.step(outputs, contact_with(np.zeros((4, 2))))  # run started with the wheels just touching
    assert calc.static_wheel_load_N is None
    assert math.isnan(calc.current()["wheelset1"]["left"]["delta_q_over_q"])
    assert calc.summary()["wheel_unloading"]["passed"] is None
    calc.step(outputs, contact_with(np.full((4, 2), Q0)))
    calc.step(outputs, contact_with(np.full((4, 2), 0.8 * Q0)))
    np.testing.assert_array_equal(calc.static_wheel_load_N, np.full((4, 2), Q0))
    assert calc.summary()["wheel_unloading"]["max"] == pytest.approx(0.2)


def test_a_run_without_lateral_force_has_a_prudhomme_maximum_of_plus_zero() -> None:
    calc = IndexCalculator(1e-3, 20.0, np.full((4, 2), Q0))
    for _ in range(5):
        calc.step(np.zeros(75), contact_with())
    maxima = calc.summary()["prudhomme"]["max_abs_sum_y_N"].values()
    assert all(v == 0.0 and math.copysign(1.0, v) == 1.0 for v in maxima)  # not -0.0
