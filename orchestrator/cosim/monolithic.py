"""The monolithic reference: no FMU, no Zenoh — the ground truth that validates the co-simulation.

Same matrices (read from the FMU), same contact functions (the `TrackModel`, called in-process),
Newmark average acceleration at the FMU's internal step H/substeps, with Newton iterations on the
full nonlinear contact at every step (the rail is where the track model says at every instant).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from orchestrator.cosim.coupling import WS, StepRecord
from orchestrator.cosim.equilibrium import (
    contact_stiffness,
    generalized_contact,
    gravity_force,
    wheelset_blocks,
)
from orchestrator.cosim.newmark import BETA, GAMMA
from track_service.physics.model import TrackModel
from track_service.result import ContactResult


class NewtonError(RuntimeError):
    """The Newton iteration of the reference did not converge."""


class MonolithicReference:
    def __init__(
        self,
        M: np.ndarray,
        C: np.ndarray,
        K: np.ndarray,
        gravity_mps2: float,
        track_model: TrackModel,
        step_ns: int,
        substeps: int,
        max_newton: int = 30,
        relative_tolerance: float = 1e-10,
    ) -> None:
        self.M, self.C, self.K = M, C, K
        self.f_g = gravity_force(M, gravity_mps2)
        self.model = track_model
        self.step_ns, self.substeps = step_ns, substeps
        self.dt = step_ns * 1e-9 / substeps
        self.a0 = 1.0 / (BETA * self.dt**2)
        self.a1 = GAMMA / (BETA * self.dt)
        self.a2 = 1.0 / (BETA * self.dt)
        self.max_newton = max_newton
        self.tol = relative_tolerance * float(np.abs(self.f_g).sum())
        self.base_tangent = K + self.a0 * M + self.a1 * C
        # imported here, not at the top: every run imports this module (run.make_simulator) and
        # scipy.linalg cost 0.12–0.2 s of its start-up (measured 2026-12-13, docs/startup.md)
        import scipy.linalg

        self._solve = scipy.linalg.solve
        self.u = self.v = self.a = np.zeros(25)
        self.evaluations = 0

    def _contact(self, t_s: float, u: np.ndarray, v: np.ndarray) -> ContactResult:
        self.evaluations += 1
        return self.model.evaluate(0, t_s, t_s, u[WS].reshape(4, 4), v[WS].reshape(4, 4))

    def initialize(self, initial_displacement: np.ndarray, start_ns: int = 0) -> None:
        self.u = initial_displacement.astype(float).copy()
        self.v = np.zeros(25)
        self.t_s = start_ns * 1e-9
        result = self._contact(self.t_s, self.u, self.v)
        self.a = np.linalg.solve(
            self.M, self.f_g + generalized_contact(result) - self.C @ self.v - self.K @ self.u
        )
        self._current = result

    def _substep(self, t_next: float) -> None:
        u_k, v_k, a_k = self.u, self.v, self.a
        u = u_k + self.dt * v_k + 0.5 * self.dt**2 * a_k  # predictor: a_{k+1} = a_k
        at_roundoff = False
        for _ in range(self.max_newton):
            a = self.a0 * (u - u_k) - self.a2 * v_k - a_k
            vel = v_k + self.dt * ((1 - GAMMA) * a_k + GAMMA * a)
            result = self._contact(t_next, u, vel)
            residual = self.M @ a + self.C @ vel + self.K @ u - self.f_g - generalized_contact(result)
            if at_roundoff or np.abs(residual).max() <= self.tol:
                break
            tangent = (
                self.base_tangent
                - contact_stiffness(result)
                - self.a1 * wheelset_blocks(result.damping_jacobian)
            )
            du = self._solve(tangent, residual)
            u = u - du
            # an update at round-off level: one more evaluation at u and done
            at_roundoff = float(np.abs(du).max()) <= 1e-13
        else:
            raise NewtonError(
                f"Newton did not converge at t = {t_next:.6f} s (residual {np.abs(residual).max():.3g} N)"
            )
        self.u, self.v, self.a, self._current = u, vel, a, result

    def step(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """Step n, with CoSimulation.step's signature (`meanwhile` runs first: nothing overlaps)."""
        if meanwhile is not None:
            meanwhile()
        t_ns = n * self.step_ns
        outputs = np.concatenate([self.u, self.v, self.a])
        record = StepRecord(
            n,
            t_ns,
            outputs,
            self._current,
            {"exchange_rtt_us": 0.0, "fmu_step_us": 0.0, "interface_residual": 0.0, "iterations": 1},
        )
        for k in range(1, self.substeps + 1):
            self._substep(t_ns * 1e-9 + k * self.dt)
        return record

    def end_record(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """The state at t_n after n steps, with its contact (CoSimulation.end_record's signature)."""
        if meanwhile is not None:
            meanwhile()
        return StepRecord(
            n,
            n * self.step_ns,
            np.concatenate([self.u, self.v, self.a]),
            self._current,
            {"exchange_rtt_us": 0.0, "fmu_step_us": 0.0, "interface_residual": 0.0, "iterations": 0},
        )

    def close(self) -> None:
        """Nothing to release (the Algorithm interface: a co-simulation frees its FMU state)."""
