"""Track irregularities: harmonic identities, derivatives, stochastic variance, configuration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from track_service.physics.irregularities import (
    LATERAL,
    VERTICAL,
    IrregularitySum,
    StochasticIrregularity,
    from_config,
    harmonic_cross_level,
    harmonic_gauge,
    harmonic_lateral,
    harmonic_vertical,
    hunting,
    spectral_density,
)
from track_service.physics.model import TrackModel
from track_service.physics.parameters import ContactParameters

X = np.linspace(-40.0, 160.0, 4001)


def test_vertical_sine_and_the_right_rail_lag() -> None:
    A, L, lag = 0.01, 7.5, 60.0
    g = harmonic_vertical(A, L, lag_deg=lag).evaluate(X)
    assert np.allclose(g.vertical_m[0], A * np.sin(2 * np.pi * X / L), atol=1e-15)
    # the right rail is the left one shifted forward: a wheel meets each crest there later
    shift = lag / 360.0 * L
    right = harmonic_vertical(A, L, lag_deg=lag).evaluate(X + shift)
    assert np.allclose(right.vertical_m[1], g.vertical_m[0], atol=1e-15)
    assert np.all(g.lateral_m == 0.0)


@pytest.mark.parametrize("lag_deg", [0.0, 45.0, 90.0, 135.0, 180.0])
def test_bounce_roll_decomposition(lag_deg: float) -> None:
    """Mean (bounce) input A cos(φ/2) sin(θ − φ/2), cross-level 2A sin(φ/2) cos(θ − φ/2) (§5.1)."""
    A, L, phase = 0.01, 10.0, 20.0
    g = harmonic_vertical(A, L, lag_deg=lag_deg, phase_deg=phase).evaluate(X)
    lag = math.radians(lag_deg)
    theta = 2 * np.pi * X / L + math.radians(phase)
    mean = 0.5 * (g.vertical_m[0] + g.vertical_m[1])
    cross = g.vertical_m[0] - g.vertical_m[1]
    assert np.allclose(mean, A * math.cos(lag / 2) * np.sin(theta - lag / 2), atol=1e-15)
    assert np.allclose(cross, 2 * A * math.sin(lag / 2) * np.cos(theta - lag / 2), atol=1e-15)
    if lag_deg == 0.0:
        assert np.abs(cross).max() < 1e-18  # pure bounce
    if lag_deg == 180.0:
        assert np.abs(mean).max() < 1e-15  # pure roll
        assert np.abs(cross).max() == pytest.approx(2 * A, rel=1e-4)  # sampled crest


def test_lateral_cross_level_gauge_reach_the_rails_as_defined() -> None:
    A, L = 0.004, 12.0
    s = A * np.sin(2 * np.pi * X / L)
    lat = harmonic_lateral(A, L).evaluate(X)
    assert np.allclose(lat.lateral_m, [s, s], atol=1e-15) and np.all(lat.vertical_m == 0)
    cl = harmonic_cross_level(A, L).evaluate(X)  # c = z_L − z_R split ±c/2
    assert np.allclose(cl.vertical_m[0] - cl.vertical_m[1], s, atol=1e-15)
    assert np.allclose(cl.vertical_m[0] + cl.vertical_m[1], 0.0, atol=1e-15)
    ga = harmonic_gauge(A, L).evaluate(X)  # widening: left rail to +y, right to −y
    assert np.allclose(ga.lateral_m[0] - ga.lateral_m[1], s, atol=1e-15)
    assert np.allclose(ga.lateral_m[0] + ga.lateral_m[1], 0.0, atol=1e-15)


def test_hunting_is_a_cosine_at_klingels_wavelength() -> None:
    h = hunting(0.005)
    assert h.wavelength_m == pytest.approx(18.234, abs=1e-9)  # the default conicity's purpose
    g = h.evaluate([0.0, 18.234 / 4, 18.234 / 2])
    assert np.allclose(g.lateral_m[0], [0.005, 0.0, -0.005], atol=1e-15)
    assert np.allclose(g.lateral_slope[0], [0.0, -0.005 * 2 * np.pi / 18.234, 0.0], atol=1e-15)
    wider = hunting(0.005, contact=ContactParameters(conicity=0.02))
    assert wider.wavelength_m == pytest.approx(18.234 * math.sqrt(ContactParameters().conicity / 0.02))


def _assert_derivatives(model: IrregularitySum | StochasticIrregularity, x: np.ndarray) -> None:
    h = 1e-4
    g, gp, gm = model.evaluate(x), model.evaluate(x + h), model.evaluate(x - h)
    for order in (0, 1):
        fd = (gp.data[order] - gm.data[order]) / (2 * h)
        scale = np.abs(g.data[order + 1]).max()
        assert np.abs(fd - g.data[order + 1]).max() <= 1e-6 * scale + 1e-12, order


def test_slopes_and_curvatures_are_the_derivatives() -> None:
    track = (
        harmonic_vertical(0.01, 7.5, 30.0, 10.0)
        + harmonic_lateral(0.003, 25.0, 40.0)
        + harmonic_cross_level(0.002, 15.0)
        + harmonic_gauge(0.001, 9.0)
        + hunting(0.002)
    )
    _assert_derivatives(track, X[::40])
    _assert_derivatives(StochasticIrregularity("german-high", seed=3), X[::40])


def test_stochastic_variance_equals_the_spectrum_integral() -> None:
    """σ² of a sample over a long track = ∫ S dΩ over the band (§5.3)."""
    x = np.arange(0.0, 20000.0, 0.25)
    band = (2 * np.pi / 100.0, 2 * np.pi / 2.0)
    for spectrum, track_class, sigma_notes_mm in (("fra", 5, 8.6), ("german-low", None, 2.34)):
        sample = StochasticIrregularity(spectrum, track_class, components=("vertical",), seed=7)

        def density(omega: float, spectrum: str = spectrum, track_class: int | None = track_class) -> float:
            return float(spectral_density(spectrum, "vertical", omega, track_class))

        target = quad(density, *band, limit=400)[0]
        assert sample.variance_m2("vertical") == pytest.approx(target, rel=1e-9)  # Σ a_k²/2
        assert math.sqrt(target) * 1e3 == pytest.approx(sigma_notes_mm, abs=0.01)
        z = sample.scalar_profile("vertical", x)
        assert np.std(z) == pytest.approx(math.sqrt(target), rel=0.02)
        assert abs(np.mean(z)) < 0.05 * math.sqrt(target)


def test_stochastic_samples_are_reproducible_from_the_seed() -> None:
    a = StochasticIrregularity("fra", 4, seed=11).evaluate(X).data
    b = StochasticIrregularity("fra", 4, seed=11).evaluate(X).data
    c = StochasticIrregularity("fra", 4, seed=12).evaluate(X).data
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # each component has its own generator: dropping one leaves the others' samples alone
    only_vertical = StochasticIrregularity("fra", 4, components=("vertical",), seed=11, table_dx_m=0)
    both = StochasticIrregularity("fra", 4, components=("vertical", "lateral"), seed=11, table_dx_m=0)
    assert np.array_equal(only_vertical.evaluate(X).vertical_m, both.evaluate(X).vertical_m)


def test_tabulated_sample_matches_the_sum_of_cosines() -> None:
    tabulated = StochasticIrregularity("fra", 6, seed=5)  # default table dx = 0.1 m
    exact = StochasticIrregularity("fra", 6, seed=5, table_dx_m=0.0)
    x = np.random.default_rng(0).uniform(-300.0, 600.0, 500)
    t, e = tabulated.evaluate(x).data, exact.evaluate(x).data
    for order, tol in ((0, 1e-6), (1, 1e-5), (2, 1e-3)):
        assert np.abs(t[order] - e[order]).max() <= tol * np.abs(e[order]).max()


def test_cross_level_and_gauge_of_the_stochastic_tracks_split_between_the_rails() -> None:
    s = StochasticIrregularity("german-low", components=("cross_level", "gauge"), seed=2, table_dx_m=0)
    g = s.evaluate(X)
    assert np.allclose(g.vertical_m[0], -g.vertical_m[1], atol=1e-18)
    assert np.allclose(g.lateral_m[0], -g.lateral_m[1], atol=1e-18)
    assert np.allclose(g.vertical_m[0] - g.vertical_m[1], s.scalar_profile("cross_level", X), atol=1e-15)


# ---------------------------------------------------------------- configuration


def test_config_builds_the_sum_of_its_tables() -> None:
    config = {
        "vertical": {"amplitude_m": 0.01, "wavelength_m": 7.5, "lag_deg": 90},
        "lateral": [
            {"amplitude_m": 0.002, "wavelength_m": 18.234},
            {"amplitude_m": 0.001, "wavelength_m": 3.0, "phase_deg": 45},
        ],
        "cross_level": {"amplitude_m": 0.001, "wavelength_m": 10},
        "gauge": {"amplitude_m": 0.001, "wavelength_m": 12},
        "hunting": {"amplitude_m": 0.003},
        "stochastic": {"spectrum": "fra", "track_class": 6, "seed": 3, "components": ["vertical"]},
    }
    got = from_config(config).evaluate(X).data
    want = (
        (
            harmonic_vertical(0.01, 7.5, 90)
            + harmonic_lateral(0.002, 18.234)
            + harmonic_lateral(0.001, 3.0, 45)
            + harmonic_cross_level(0.001, 10)
            + harmonic_gauge(0.001, 12)
            + hunting(0.003)
            + StochasticIrregularity("fra", 6, ("vertical",), seed=3)
        )
        .evaluate(X)
        .data
    )
    assert np.allclose(got, want, rtol=0, atol=1e-15)
    assert np.all(from_config(None).evaluate(X).data == 0.0)
    assert np.all(from_config({}).evaluate(X).data == 0.0)


def test_hunting_wavelength_from_the_tables_conicity() -> None:
    h = from_config({"hunting": {"amplitude_m": 0.001, "conicity": 0.1}}).components[0]
    assert h.wavelength_m == pytest.approx(2 * np.pi * math.sqrt(0.46 * 0.75 / 0.1))


V = "track.vertical"
S = "track.stochastic"
GOOD = {"amplitude_m": 0.01, "wavelength_m": 5}


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"vertical": {"amplitude_m": 0.01, "wavelength_m": -1}}, f"{V}.wavelength_m must be > 0, got -1"),
        ({"vertical": {"amplitude_m": 0.01}}, f"{V}.wavelength_m is required"),
        ({"vertical": {**GOOD, "amplitude_m": "10 mm"}}, f"{V}.amplitude_m must be a number"),
        ({"vertical": {**GOOD, "amplitude_m": -0.01}}, f"{V}.amplitude_m must be >= 0"),
        ({"vertical": {**GOOD, "lag": 90}}, f"{V}.lag is not a known key"),
        (
            {"lateral": [GOOD, {**GOOD, "amplitude_m": True}]},
            r"track.lateral\[1\].amplitude_m must be a number",
        ),
        ({"lateral": {**GOOD, "lag_deg": 3}}, "track.lateral.lag_deg is not a known key"),
        ({"curvature": {}}, "track.curvature is not a known key"),
        ({"gauge": 3}, "track.gauge must be a table or a list of tables"),
        ({"hunting": {"amplitude_m": 0.01, "conicity": 0}}, "track.hunting.conicity must be > 0"),
        ({"stochastic": {"spectrum": "fra"}}, f"{S}.track_class is required"),
        (
            {"stochastic": {"spectrum": "fra", "track_class": 7}},
            rf"{S}.track_class must be an integer in \[1, 6\], got 7",
        ),
        ({"stochastic": {"spectrum": "german-low", "track_class": 3}}, f"{S}.track_class applies"),
        ({"stochastic": {"spectrum": "uk"}}, f"{S}.spectrum must be one of"),
        (
            {"stochastic": {"spectrum": "german-high", "components": ["twist"]}},
            r"track.stochastic.components\[0\] must be one of",
        ),
        (
            {"stochastic": {"spectrum": "german-high", "wavelength_min_m": 50, "wavelength_max_m": 20}},
            f"{S}.wavelength_max_m must be > 50",
        ),
        (
            {"stochastic": {"spectrum": "german-high", "wavelength_min_m": 8, "table_dx_m": 3}},
            rf"{S}.table_dx_m must be <= 2 \(wavelength_min_m/4\), got 3",
        ),
        ({"stochastic": {"spectrum": "german-high", "seed": 1.5}}, f"{S}.seed must be an integer"),
    ],
)
def test_bad_config_names_the_key(config: dict, message: str) -> None:
    # the configure payload's check (TrackModel.from_config) is the one check of a track table
    with pytest.raises(ValueError, match=message):
        TrackModel.from_config({"speed_mps": 10.0, "track": config})


def test_rail_geometry_layout() -> None:
    g = harmonic_vertical(0.01, 10.0).evaluate([2.5])
    assert g.data.shape == (3, 2, 2, 1)
    assert g.data[0, VERTICAL, 0, 0] == pytest.approx(0.01) and g.data[0, LATERAL].max() == 0.0
