"""The FMU's Newmark integration: free vibration, energy, implicit contact Jacobians, rail motion."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import curve_fit

from orchestrator.cosim.newmark import LinearNewmark, period_elongation
from vehicle_fmu import variables as v
from vehicle_fmu.modal import modal_analysis
from vehicle_fmu.runtime import VehicleFMU, VehicleFMUError

W1Z = v.WHEELSET_DOF_INDEX[0]  # wheelset1.z
DAMPERS = ("primary.c", "secondary.c", "lateral_link.c", "longitudinal_link.c")


def _initial(u0: np.ndarray) -> dict[str, float]:
    return {f"initial.{name}": float(x) for name, x in zip(v.DOF_NAMES, u0, strict=True)}


def _free_run(path: Path, params: dict[str, float], n_steps: int, h: float) -> np.ndarray:
    with VehicleFMU(path) as fmu:
        fmu.set_parameters({"gravity": 0.0, **params})
        fmu.initialize()
        out = [fmu.outputs().copy()]
        for k in range(n_steps):
            fmu.do_step(k * h, h)
            out.append(fmu.outputs().copy())
    return np.array(out)


def _damped_cosine(t, amplitude, decay, omega_d, phase):
    return amplitude * np.exp(-decay * t) * np.cos(omega_d * t + phase)


@pytest.mark.parametrize("mode_number", [1, 2, 4, 7])
def test_free_vibration_in_a_mode_shape_has_its_omega_d_and_zeta(
    fmu3_path: Path, vehicle_matrices, mode_number: int
) -> None:
    M, C, K = vehicle_matrices
    mode = modal_analysis(M, C, K).modes[mode_number - 1]
    shape = mode.shape[:, 0]
    u0 = 1e-3 * shape / np.abs(shape).max()
    h = 1e-3
    n_steps = int(6 * 2 * math.pi / mode.omega_d / h)
    out = _free_run(fmu3_path, {**_initial(u0), "substeps": 1}, n_steps, h)
    q = out[:, : v.N_DOF] @ (M @ shape)  # modal coordinate (shape is mass-normalised)
    t = np.arange(len(q)) * h
    guess = (q[0], mode.zeta * mode.omega_n, mode.omega_d, 0.0)
    (_amp, decay, omega_d, _), _ = curve_fit(_damped_cosine, t, q, p0=guess)
    # Newmark average acceleration's period error is of order (ωΔt)²/12 (exactly
    # (ωΔt)/(2 atan(ωΔt/2)) - 1 undamped); allow twice that
    newmark_error = period_elongation(mode.omega_n * h) - 1.0
    assert abs(omega_d / mode.omega_d - 1.0) <= 2 * newmark_error + 1e-7
    assert decay / mode.omega_n == pytest.approx(mode.zeta, rel=5e-3)
    # the motion stays in the mode: other modes are not excited
    residual = out[:, : v.N_DOF] - np.outer(q, shape)
    assert np.abs(residual).max() < 1e-9 * np.abs(u0).max() * 1e3


def test_undamped_free_vibration_conserves_energy(fmu3_path: Path, vehicle_matrices) -> None:
    M, _, K = vehicle_matrices
    rng = np.random.default_rng(7)
    u0 = 1e-3 * rng.standard_normal(v.N_DOF)
    params = {**_initial(u0), **{name: 0.0 for name in DAMPERS}, "substeps": 3}
    out = _free_run(fmu3_path, params, 3000, 2e-3)
    u, vel = out[:, : v.N_DOF], out[:, v.N_DOF : 2 * v.N_DOF]
    energy = 0.5 * np.einsum("ni,ij,nj->n", vel, M, vel) + 0.5 * np.einsum("ni,ij,nj->n", u, K, u)
    assert energy[0] > 0
    assert np.abs(energy / energy[0] - 1).max() < 1e-10


def _spring_run(path: Path, k: float, implicit: bool, h: float, n_steps: int, substeps: int) -> np.ndarray:
    """wheelset1.z held by a spring k to ground that exists only as an input force."""
    u0 = np.zeros(v.N_DOF)
    u0[W1Z] = 1e-4
    z = []
    with VehicleFMU(path) as fmu:
        fmu.set_parameters({"gravity": 0.0, "substeps": substeps, **_initial(u0)})
        fmu.initialize()
        x = fmu.inputs
        for n in range(n_steps):
            y = fmu.outputs()
            z.append(y[W1Z])
            x[v.IN_FORCE] = -k * y[W1Z]
            x[v.IN_DFDU] = -k if implicit else 0.0  # d force_z / d z
            try:
                fmu.set_inputs()
                fmu.do_step(n * h, h)
            except VehicleFMUError:
                z.append(math.inf)
                break
            if abs(y[W1Z]) > 1.0:
                break
    return np.array(z)


def _spring_reference(M, C, K, k: float, t: np.ndarray) -> np.ndarray:
    """Exact solution of the linear system with the spring, by the matrix exponential."""
    K_spring = K.copy()
    K_spring[W1Z, W1Z] += k
    n = v.N_DOF
    Minv = np.diag(1 / np.diag(M))
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K_spring, -Minv @ C]])
    x0 = np.zeros(2 * n)
    x0[W1Z] = 1e-4
    step = scipy.linalg.expm(A * (t[1] - t[0]))
    xs = [x0]
    for _ in t[1:]:
        xs.append(step @ xs[-1])
    return np.array(xs)[:, W1Z]


def test_implicit_jacobian_holds_a_stiff_spring_where_explicit_input_diverges(
    fmu3_path: Path, vehicle_matrices
) -> None:
    M, C, K = vehicle_matrices
    k, h, n = 1e9, 1e-3, 40
    implicit = _spring_run(fmu3_path, k, True, h, n, substeps=10)
    exact = _spring_reference(M, C, K, k, np.arange(n) * h)
    assert len(implicit) == n
    # stable and accurate: within 2 % of the initial amplitude over 40 ms (~5 periods)
    assert np.abs(implicit - exact).max() < 0.02 * 1e-4
    # the same spring as plain explicit input (zero-order hold, no Jacobian) grows without bound
    explicit = _spring_run(fmu3_path, k, False, h, 400, substeps=10)
    assert not np.isfinite(explicit).all() or np.abs(explicit).max() > 1e4 * 1e-4


def test_rail_motion_between_exchanges_is_followed_by_every_substep(
    fmu3_path: Path, vehicle_matrices
) -> None:
    """A stiff spring to a moving rail, the rail given only at the step ends (offset and rate),
    must give what a Newmark run that knows the rail at every substep gives."""
    M, C, K = vehicle_matrices
    k, c = 1.4e9, 0.0
    amplitude_m, omega = 0.01, 2 * math.pi * 16.4 / 7.5  # 7.5 m wave at 59 km/h
    h, substeps, n = 5e-3, 10, 200
    rail = lambda t: amplitude_m * math.sin(omega * t)  # noqa: E731
    rail_rate = lambda t: amplitude_m * omega * math.cos(omega * t)  # noqa: E731

    z = []
    with VehicleFMU(fmu3_path) as fmu:
        fmu.set_parameters({"gravity": 0.0, "substeps": substeps})
        x = fmu.inputs
        x[v.IN_RAIL], x[v.IN_RAIL_RATE] = rail(0.0), rail_rate(0.0)
        fmu.initialize()
        for step in range(n):
            y = fmu.outputs()
            z.append(y[W1Z])
            t_end = (step + 1) * h
            x[v.IN_FORCE] = -k * (y[W1Z] - rail(step * h))
            x[v.IN_DFDU] = -k
            x[v.IN_RAIL], x[v.IN_RAIL_RATE] = rail(t_end), rail_rate(t_end)
            fmu.set_inputs()
            fmu.do_step(step * h, h)
    z = np.array(z)

    K_spring = K.copy()
    K_spring[W1Z, W1Z] += k
    dt = h / substeps
    newmark = LinearNewmark(M, C, K_spring, dt)
    force = lambda t: np.eye(v.N_DOF)[W1Z] * (k * rail(t) + c)  # noqa: E731
    s = newmark.initial_state(np.zeros(v.N_DOF), np.zeros(v.N_DOF), force(0.0))
    reference = [s.u[W1Z]]
    for i in range(1, n * substeps):
        s = newmark.step(s, force(i * dt))
        if i % substeps == 0:
            reference.append(s.u[W1Z])
    reference = np.array(reference)
    assert np.abs(z).max() > 0.5 * amplitude_m
    # cubic Hermite interpolation of the rail: error (ωh)^4/384·A ≈ 1e-7 A here
    assert np.abs(z - reference).max() < 1e-5 * amplitude_m
