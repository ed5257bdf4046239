"""A scenario's initial velocities (`initial.<dof>_rate`) are the start of every scheme: the FMU's
state, the contact at t_0 the FMU's first step is given, and the monolithic reference's state
(until 2026-12-18 only the FMU had them: the first contact was evaluated at rest, and the
reference started at rest, 1.17 of the response apart on stability-kick)."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.analysis.compare import simulate
from orchestrator.analysis.coupling_accuracy import variant

RATES = ('vehicle.parameters."initial.wheelset1.y_rate"', 'vehicle.parameters."initial.wheelset1.roll_rate"')


def _first_lateral_forces(coupling: str, overrides: list[str]) -> np.ndarray:
    """Wheelset 1's per-wheel lateral creep forces at t_0 (N), stability-kick, 11 m."""
    trace = simulate(
        variant(
            "stability-kick",
            overrides,
            track_length_m=11.0,
            coupling=coupling,
            communication_step_s=0.002,
            substeps=10,
        )
    )
    return trace.wheel_force_N["lateral_force_N"][0, 0]


@pytest.mark.parametrize("coupling", ["newmark", "monolithic"])
def test_the_kicked_wheelset_starts_rolling_along_its_yaw(coupling: str) -> None:
    """stability-kick's wheelset 1 is yawed 2 mrad with ẏ + r0 φ̇ = V ψ: no lateral creepage, so
    its two wheels' lateral forces at t_0 are the spin forces of a centred cone, equal and
    opposite (±2.96 kN), as on the unkicked wheelsets; yawed at rest, the same wheelset starts
    with the creep force of a 2e-3 creepage, near saturation (38 kN). Both schemes evaluate the
    contact at t_0 at the scenario's velocities."""
    rolling = _first_lateral_forces(coupling, [])
    at_rest = _first_lateral_forces(coupling, [f"{key}=0.0" for key in RATES])
    print(f"\n{coupling}: rolling {rolling} N, at rest {at_rest} N")
    assert abs(at_rest.sum()) > 30e3
    assert abs(rolling.sum()) < 0.005 * abs(at_rest.sum())
    assert rolling[0] == pytest.approx(-rolling[1], rel=0.03)


def test_both_schemes_start_from_the_same_contact() -> None:
    """The co-simulation's first contact and the reference's are the same evaluation."""
    overrides = [f"{RATES[0]}=0.03"]  # any velocity: half-way between at rest and rolling
    np.testing.assert_allclose(
        _first_lateral_forces("newmark", overrides),
        _first_lateral_forces("monolithic", overrides),
        rtol=1e-12,
    )
