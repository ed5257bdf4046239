"""The monolithic reference: no FMU, no Zenoh — the ground truth that validates the co-simulation.

Same matrices (read from the FMU), same contact functions (the `TrackModel`'s compiled contact
kernel), Newmark average acceleration at the FMU's internal step H/substeps, with Newton
iterations on the full nonlinear contact at every step (the rail is where the track model says at
every instant). It runs compiled, BATCH_STEPS communication steps and all their substeps in one
call (reference_kernel.py), the rail under the wheelsets at those substeps computed before, at
once; `step` hands the steps out one by one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from orchestrator.cosim import reference_kernel as rk
from orchestrator.cosim.coupling import WS, StepRecord
from orchestrator.cosim.equilibrium import generalized_contact, gravity_force
from orchestrator.cosim.newmark import BETA, GAMMA
from track_service.physics.model import TrackModel
from track_service.result import BUFFER_SIZE, FIELD_SLICES, ContactResult
from vehicle_fmu import variables as v

BATCH_STEPS = 32  # communication steps per compiled call (reference_kernel.step_kernel: why)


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
        self.M, self.C, self.K = (np.ascontiguousarray(m, dtype=np.float64) for m in (M, C, K))
        self.f_g = gravity_force(M, gravity_mps2)
        self.model = track_model
        self.step_ns, self.substeps = step_ns, substeps
        self.dt = step_ns * 1e-9 / substeps
        self.a0 = 1.0 / (BETA * self.dt**2)
        self.a1 = GAMMA / (BETA * self.dt)
        self.a2 = 1.0 / (BETA * self.dt)
        self.max_newton = max_newton
        self.tol = relative_tolerance * float(np.abs(self.f_g).sum())
        self.base_tangent = self.K + self.a0 * self.M + self.a1 * self.C
        scalars = np.zeros(rk.N_SCALARS)
        scalars[[rk.DT, rk.A0, rk.A1, rk.A2, rk.GAMMA, rk.TOLERANCE_N]] = (
            self.dt,
            self.a0,
            self.a1,
            self.a2,
            GAMMA,
            self.tol,
        )
        self._scalars = scalars
        integers = np.zeros(rk.N_INTEGERS, dtype=np.int64)
        integers[[rk.MAX_NEWTON, rk.SUBSTEPS, rk.WS0, rk.GF, rk.SJ, rk.DJ]] = (
            max_newton,
            substeps,
            WS.start,  # wheelset w's (z, y, roll, yaw) are WS.start + 4 w + (0 … 3): checked below
            FIELD_SLICES["generalized_force"].start,
            FIELD_SLICES["stiffness_jacobian"].start,
            FIELD_SLICES["damping_jacobian"].start,
        )
        if any(v.wheelset_dof_slice(w) != slice(WS.start + 4 * w, WS.start + 4 * w + 4) for w in range(4)):
            raise ValueError("the reference kernel needs each wheelset's 4 DOFs after the previous one's")
        self._integers = integers
        self._step_kernel = rk.step_kernel()
        self._contact_kernel = track_model.contact_model.on_track_kernel()
        # substep k of a step ends at t_n + (k + 1) dt: the same float as t_n + k dt summed in Python
        self._ends_s = np.arange(1, substeps + 1) * self.dt
        self.u = self.v = self.a = np.zeros(v.N_DOF)
        self.newton_updates = 0  # over the substeps computed: 1 per substep on the default scenario
        # steps computed ahead: step → (its end state (3, n), the contact there); the next to take
        self._ahead: dict[int, tuple[np.ndarray, ContactResult]] = {}
        self._next_ahead = -1
        self._failure: tuple[int, str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None

    def initialize(
        self, initial_displacement: np.ndarray, initial_velocity: np.ndarray | None = None, start_ns: int = 0
    ) -> None:
        self.u = initial_displacement.astype(float).copy()
        self.v = np.zeros(v.N_DOF) if initial_velocity is None else initial_velocity.astype(float).copy()
        self.t_s = start_ns * 1e-9
        result = self.model.evaluate(
            0, self.t_s, self.t_s, self.u[WS].reshape(4, 4), self.v[WS].reshape(4, 4)
        )
        self.a = np.linalg.solve(
            self.M, self.f_g + generalized_contact(result) - self.C @ self.v - self.K @ self.u
        )
        self._current = result
        self._ahead, self._next_ahead, self._failure = {}, -1, None

    def _compute(self, n: int) -> None:
        """Steps n … n + BATCH_STEPS − 1 from the current state, in one compiled call, kept for
        `step` to hand out one by one (the rail is known ahead; a wasted tail costs < 20 ms)."""
        count, sub = BATCH_STEPS, self.substeps
        # substep k of step m ends at m H + (k + 1) dt: the same floats as the scalar sums
        ends = (np.arange(n, n + count) * self.step_ns)[:, None] * 1e-9 + self._ends_s
        ends = ends.ravel()
        geometry = self.model.rail_geometry(np.stack((ends, ends), axis=1))
        speeds = self.model.speeds_at_mps(ends)  # V at each substep's end (a ramp's V(t))
        states = np.empty((count, 3, v.N_DOF))
        outs, in_contacts = np.empty((count, BUFFER_SIZE)), np.empty((count, 4, 2), dtype=np.bool_)
        iterations = np.full(count * sub, -1, dtype=np.int64)
        u, vel, a = self.u.copy(), self.v.copy(), self.a.copy()
        worst = self._step_kernel(
            self._contact_kernel,
            self.M,
            self.C,
            self.K,
            self.f_g,
            self.base_tangent,
            self.model.contact_model.constants,
            geometry,
            speeds,
            self._scalars,
            self._integers,
            u,
            vel,
            a,
            states,
            outs,
            in_contacts,
            iterations,
        )
        done = iterations >= 0
        self.newton_updates += int(iterations[done].sum())
        failed = None if done[-1] else int(done.sum())  # the first substep that did not converge
        ready = count if failed is None else failed // sub
        end_s = ends[sub - 1 :: sub]  # each step's end
        self._ahead = {
            n + j: (
                states[j],
                ContactResult.from_buffer(0, float(end_s[j]), float(end_s[j]), outs[j], in_contacts[j]),
            )
            for j in range(ready)
        }
        self._next_ahead = n
        self._failure = None
        if failed is not None:  # raised when its step is taken, with the state before that substep
            message = f"Newton did not converge at t = {ends[failed]:.6f} s (residual {worst:.3g} N)"
            self._failure = (n + ready, message, (u, vel, a))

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
        if n != self._next_ahead:  # the first step, past the batch, or out of order
            self._compute(n)  # from the current state
        if self._failure is not None and self._failure[0] == n:
            _, message, (self.u, self.v, self.a) = self._failure
            self._ahead, self._failure = {}, None
            raise NewtonError(message)
        state, self._current = self._ahead.pop(n)
        self.u, self.v, self.a = state[0], state[1], state[2]
        self._next_ahead = n + 1 if n + 1 in self._ahead or self._failure is not None else -1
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
