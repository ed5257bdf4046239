"""The lead-in ramp: undisturbed track before it, the full irregularity after, smooth between."""

from __future__ import annotations

import numpy as np

from track_service.physics.irregularities import LeadIn, harmonic_vertical
from track_service.physics.model import TrackModel


def test_lead_in_ramps_from_zero_to_the_full_irregularity_with_consistent_derivatives() -> None:
    inner = harmonic_vertical(0.01, 7.5, lag_deg=40.0)
    faded = LeadIn(inner, start_m=8.8, length_m=10.0)
    x = np.linspace(0.0, 40.0, 4001)
    g, full = faded.evaluate(x).data, inner.evaluate(x).data
    before, after = x < 8.8, x > 18.8
    assert np.all(g[:, :, :, before] == 0.0)
    np.testing.assert_allclose(g[:, :, :, after], full[:, :, :, after], rtol=0, atol=1e-15)
    # slope and curvature are the derivatives of the value (central differences)
    h = x[1] - x[0]
    np.testing.assert_allclose(np.gradient(g[0], h, axis=-1)[..., 1:-1], g[1][..., 1:-1], atol=2e-5)
    np.testing.assert_allclose(np.gradient(g[1], h, axis=-1)[..., 1:-1], g[2][..., 1:-1], atol=2e-4)
    # no jump of the curvature where the ramp starts or ends (what a rail interpolation needs)
    assert np.abs(np.diff(g[2], axis=-1)).max() < 5 * np.abs(np.diff(full[2], axis=-1)).max()


def test_track_model_lead_in_starts_at_the_front_wheelset() -> None:
    config = {
        "speed_mps": 10.0,
        "start_position_m": 5.0,
        "track": {"lead_in_m": 10.0, "vertical": {"amplitude_m": 0.01, "wavelength_m": 7.5}},
    }
    model = TrackModel.from_config(config)
    offset, rate = model.rail_motion(0.0)
    assert np.all(offset == 0.0) and np.all(rate == 0.0)  # the whole vehicle on undisturbed track
    offset, _ = model.rail_motion(3.0)  # front wheelset 30 m further: past the ramp
    assert np.abs(offset[0, 0]) > 0
