"""Coupling accuracy against the monolithic reference, and the linear frequency response.

Every run here is in-process (the track model called directly) on 30 m of track (10 m lead-in
plus 20 m of irregularity): the coupling error shows from the first metres, and the monolithic
reference costs 0.5–1 s per scenario (compiled since 2026-12-18; about 6 s before). The internal
Newmark step is 0.2 ms in every run, so the differences are the coupling's alone.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from orchestrator.analysis import coupling_accuracy as ca
from orchestrator.analysis.compare import relative_errors, simulate
from orchestrator.analysis.frequency_response import harmonic_response, on_track_matrices, vertical_rail_input
from orchestrator.run import wheelset_positions_m
from orchestrator.scenario import packaged_scenarios

pytestmark = pytest.mark.slow

variant = ca.variant
LENGTH_M, DT_S = ca.LENGTH_M, ca.DT_S


def _run(name: str, coupling: str, step_s: float):
    return ca.run_at(name, coupling, step_s)  # cached: the tests share runs


@pytest.fixture(scope="module")
def references() -> dict:
    return {name: ca.reference(name) for name in ("mode2-bounce", "mode4-bogie-roll", "mode1-lateral")}


# what each case excites (the signals the issue names)
EXCITED = {
    "mode2-bounce": {"carbody.z", "normal_force"},
    "mode4-bogie-roll": {"carbody.roll", "normal_force"},
    "mode1-lateral": {"carbody.roll", "wheelset.y", "normal_force"},
}


@pytest.mark.parametrize("name", list(EXCITED))
def test_newmark_coupling_within_one_percent_and_explicit_beside_it(references, name, record_property):
    reference = references[name]
    newmark = relative_errors(_run(name, "newmark", 0.001), reference)
    explicit = relative_errors(_run(name, "explicit", 0.001), reference)
    record_property("newmark_max_rel_error", newmark)
    record_property("explicit_max_rel_error", explicit)
    print(f"\n{name} at H = 1 ms: newmark {newmark}\n{' ' * len(name)}            explicit {explicit}")
    assert EXCITED[name] <= set(newmark)
    assert max(newmark.values()) < 0.01
    # the explicit (zero-order hold) master at the same step is unstable with the Hertz contact
    assert max(explicit.values()) > 1.0


@pytest.mark.parametrize(
    ("name", "expected_order"), [("mode2-bounce", 2), ("mode4-bogie-roll", 2), ("mode1-lateral", 1)]
)
def test_newmark_error_shrinks_with_the_step_at_the_expected_order(references, name, expected_order):
    """On the signals of relative_errors. Under a lateral alignment this was first order (2.6e-2,
    1.3e-2, 6.5e-3 at 4, 2, 1 ms) until the FMU linearised the yaw rate's part of the force in the
    absolute yaw rate the creepages take (rail weights, issue 16): now 1.9e-3, 9.5e-4, 2.6e-4, the
    normal force's 4 -> 2 ms halving still ~1 (at 4 ms it rings with the wheelsets' ~210 Hz Hertz
    bounce, docs/coupling.md), so the bound here stays; every signal's max is second order
    (test_every_signal_converges_at_second_order)."""
    reference = references[name]
    errors = [
        max(relative_errors(_run(name, "newmark", h), reference).values()) for h in (0.004, 0.002, 0.001)
    ]
    orders = ca.orders(errors)  # ca.SERIES_S: 4, 2, 1 ms
    print(f"\n{name}: errors {errors}, observed orders {orders}")
    assert errors[0] > errors[1] > errors[2]
    assert all(order > expected_order - 0.3 for order in orders)


def test_iterative_coupling_is_at_least_as_accurate_as_newmark(references) -> None:
    reference = references["mode4-bogie-roll"]
    iterative = relative_errors(_run("mode4-bogie-roll", "iterative", 0.004), reference)
    newmark = relative_errors(_run("mode4-bogie-roll", "newmark", 0.004), reference)
    assert max(iterative.values()) <= max(newmark.values()) * 1.05


def test_steady_state_matches_the_frequency_response_of_the_linearised_vehicle(vehicle_matrices):
    """1 mm of 7.5 m vertical profile at 59 km/h, 200 m: after the transient has decayed, the
    amplitude and phase of car body and bogie bounce equal the on-track frequency response."""
    scenario = variant("mode2-bounce", ["track.vertical.amplitude_m=0.001"], track_length_m=200.0)
    trace = simulate(scenario)
    speed, wavelength = scenario.speed_mps, 7.5
    omega = 2 * math.pi * speed / wavelength
    M, C, K = vehicle_matrices
    K_total, C_total, k_block, c_block = on_track_matrices(M, C, K, 9.81, speed)
    rail = 0.001 * vertical_rail_input(wavelength, wheelset_positions_m({}))
    Q = harmonic_response(M, C_total, K_total, k_block, c_block, omega, rail)
    t = trace.time_ns * 1e-9
    last = t > t[-1] - 4.0  # the car body bounce decays with 1/(ζω) ≈ 1.8 s; 200 m last 12 s
    basis = np.column_stack([np.sin(omega * t[last]), np.cos(omega * t[last]), np.ones(last.sum())])
    for dof in (0, 3, 6):  # car body, bogie 1, bogie 2 bounce
        (a, b, _), *_ = np.linalg.lstsq(basis, trace.displacement[last, dof], rcond=None)
        measured = complex(a, b)
        assert abs(measured) == pytest.approx(abs(Q[dof]), rel=0.01)
        assert abs(np.angle(measured / Q[dof])) < 0.01


# ---------------------------------------------------------------- issue 16: every scenario, every signal
# ca.every_signal_errors: every DOF and the per-wheel normal and creep forces; the table of
# docs/coupling.md is `python -m orchestrator.analysis.coupling_accuracy`, these numbers.
MET = [name for name in packaged_scenarios() if name not in ca.KNOWN_GAPS]


@pytest.mark.parametrize("name", MET)
def test_every_signal_within_a_tenth_of_a_percent_at_the_scenarios_step(name: str) -> None:
    error, signal = ca.max_error(name, ca.own_step_s(name))
    print(f"\n{name} at its {ca.own_step_s(name) * 1e3:g} ms: {error:.2e} ({signal})")
    assert error <= ca.TARGET, signal


@pytest.mark.parametrize("name", packaged_scenarios())
def test_the_scenarios_step_is_the_longest_that_meets_a_tenth_of_a_percent(name: str) -> None:
    """The default communication step of a packaged scenario is the longest candidate at which it
    (and at every shorter one) is within ca.TARGET; where none is (ca.KNOWN_GAPS) it kept 1 ms."""
    longest = ca.longest_step_s(name)
    at_10_ms = ca.max_error(name, ca.LONG_STEP_S)
    print(f"\n{name}: longest step within {ca.TARGET:g}: {longest}; at 10 ms {at_10_ms}")
    if name in ca.KNOWN_GAPS:
        assert longest is None and ca.own_step_s(name) == 0.001
    else:
        assert ca.own_step_s(name) == longest


@pytest.mark.parametrize("name", MET)
def test_every_signal_converges_at_second_order(name: str) -> None:
    errors = [ca.max_error(name, h)[0] for h in ca.SERIES_S]
    orders = ca.orders(errors)
    print(f"\n{name}: errors {errors}, observed orders {orders}")
    assert all(order > 1.7 for order in orders)


# stability-kick's wheelset yawed at rest instead of rolling along its yaw
AT_REST = tuple(f'vehicle.parameters."initial.wheelset1.{rate}"=0.0' for rate in ("y_rate", "roll_rate"))


def test_a_kick_yawed_at_rest_is_an_impulse_the_rolling_kick_is_not() -> None:
    """Why stability-kick starts rolling along its yaw (docs/coupling.md): yawed at rest, its
    wheelset starts with a 2e-3 lateral creepage, 38 kN of creep force relaxing in ~3 ms
    (m V / 2 f22), which no communication step ≥ 0.4 ms follows to ca.TARGET (measured 2.2e-2 at
    1 ms, 5.4e-3 at 0.4 ms) and the monolithic reference at 0.2 ms resolves only to 2.6e-2 of its
    worst signal (against itself at 0.05 ms). From 100 ms on, past that transient, the same run
    converges at second order (3.4e-2, 4.8e-3, 1.6e-3, 2.6e-4 at 4, 2, 1, 0.4 ms). Started
    rolling (the scenario), the whole run meets ca.TARGET at its 2 ms."""
    name = "stability-kick"
    whole, signal = ca.max_error(name, 0.001, overrides=AT_REST)
    finer = ca.max_error(name, 0.0004, overrides=AT_REST)[0]
    own = ca.reference_own_error(name, 0.00005, AT_REST)
    late = [ca.max_error_from(name, h, 0.1, AT_REST)[0] for h in (0.004, 0.002, 0.001, 0.0004)]
    print(f"\nat rest: {whole:.2e} ({signal}) at 1 ms, {finer:.2e} at 0.4 ms; reference {own[signal]:.2e}")
    print(f"from 100 ms: {late}")
    assert whole > finer > 5 * ca.TARGET
    assert own[signal] > whole  # the reference itself does not resolve the start
    assert late[0] > late[1] > late[2] > late[3] and late[3] <= ca.TARGET
    assert math.log10(late[0] / late[3]) >= 2.0  # over a tenfold step: second order
    assert ca.max_error(name, ca.own_step_s(name))[0] <= ca.TARGET


def _numbers(row: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]\d+)?", row)]


def test_the_table_in_docs_coupling_md_is_the_one_these_numbers_make() -> None:
    """docs/coupling.md shows `python -m orchestrator.analysis.coupling_accuracy`'s table: the same
    rows, every number within the last printed digit's rounding (a BLAS that rounds differently
    may move a 2-digit value by one unit)."""
    text = (Path(__file__).parents[1] / "docs" / "coupling.md").read_text(encoding="utf-8")
    section = text[text.index("After (rail weights") : text.index("Before (the tree of")]
    shown = [row for row in section.splitlines() if row.startswith("|")]
    made = ca.table_rows(packaged_scenarios())
    assert [row.split("|")[1] for row in shown] == [row.split("|")[1] for row in made]
    for got, want in zip(shown[1:], made[1:], strict=True):
        assert re.sub(r"[-\d.e+]+", "#", got) == re.sub(r"[-\d.e+]+", "#", want), (got, want)
        assert _numbers(got) == pytest.approx(_numbers(want), rel=0.06), (got, want)


@pytest.mark.parametrize("label", list(ca.PROFILE_CASES))
def test_the_tread_jump_and_the_flange_converge_at_second_order_below_the_reference_resolution(
    label: str,
) -> None:
    """docs/coupling.md, "The tread's jump and the flange": on S1002/60E1 (internal step 0.05 ms)
    the per-wheel forces converge at second order once the step resolves the contact point's jump
    (mode1-lateral-flange) and the flange impacts (flanging: 14 mm alignment, flange forces to
    ~120 kN; newmark diverges at 2 ms, the flange switching on inside a step linearised with it
    open), yet at 0.1 ms they are still beyond ca.TARGET — and so is the monolithic reference at
    0.05 ms against itself at 0.025 ms: 0.1 % on those forces is below what the reference resolves.
    Every DOF is within ca.TARGET at 0.2 ms."""
    name, overrides = ca.PROFILE_CASES[label]
    steps = (0.0004, 0.0002, 0.0001)
    errors = [ca.max_error(name, h, overrides=overrides, dt_s=ca.FINE_DT_S)[0] for h in steps]
    own = ca.reference_own_error(name, ca.FINE_DT_S / 2, overrides, ca.FINE_DT_S)
    print(f"\n{label}: {errors} at {steps} s; the reference against itself {max(own.values()):.2e}")
    assert all(order >= 1.7 for order in ca.orders(errors, steps))
    assert errors[-1] > ca.TARGET and max(own.values()) > ca.TARGET
    assert ca.dof_error(name, 0.0002, overrides, ca.FINE_DT_S) <= ca.TARGET
    if overrides:  # the flanging case: the flange is hit, and a 2 ms step does not survive it
        assert ca.reference(name, overrides, ca.FINE_DT_S).wheel_force_N["flange_normal_force_N"].max() > 50e3
        assert ca.max_error(name, 0.002, overrides=overrides, dt_s=ca.FINE_DT_S)[0] == math.inf


def test_the_profile_table_in_docs_coupling_md_is_the_one_these_numbers_make() -> None:
    text = (Path(__file__).parents[1] / "docs" / "coupling.md").read_text(encoding="utf-8")
    section = text[text.index("The profile cases at the internal step") :]
    shown = [row for row in section.splitlines() if row.startswith("|")][: len(ca.PROFILE_CASES) + 2]
    made = ca.profile_rows()
    for got, want in zip(shown, made, strict=True):
        assert re.sub(r"[-\d.e+]+", "#", got) == re.sub(r"[-\d.e+]+", "#", want), (got, want)
        assert _numbers(got) == pytest.approx(_numbers(want), rel=0.06), (got, want)
