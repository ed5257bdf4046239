"""Newmark's average-acceleration method (β = 1/4, γ = 1/2) for M ü + C u̇ + K u = f(t).

The Python reference integrator: the monolithic reference run and the tests use it to check the
vehicle FMU's C implementation (PHYSICS_NOTES §7.1, effective-stiffness form).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BETA, GAMMA = 0.25, 0.5


@dataclass
class NewmarkState:
    u: np.ndarray
    v: np.ndarray
    a: np.ndarray


class LinearNewmark:
    """Fixed-step Newmark for a linear system; K̂ is factorised once."""

    def __init__(self, M: np.ndarray, C: np.ndarray, K: np.ndarray, dt_s: float) -> None:
        self.M, self.C, self.K, self.dt = M, C, K, dt_s
        self.a0 = 1.0 / (BETA * dt_s**2)
        self.a1 = GAMMA / (BETA * dt_s)
        self.a2 = 1.0 / (BETA * dt_s)
        # imported here, not at the top: every run imports this module (through monolithic) and
        # scipy.linalg cost 0.12–0.2 s of its start-up (measured 2026-12-13, docs/startup.md)
        import scipy.linalg

        self._lu = scipy.linalg.lu_factor(K + self.a0 * M + self.a1 * C)
        self._lu_solve = scipy.linalg.lu_solve

    def initial_state(self, u0: np.ndarray, v0: np.ndarray, f0: np.ndarray) -> NewmarkState:
        a0 = np.linalg.solve(self.M, f0 - self.C @ v0 - self.K @ u0)
        return NewmarkState(u0.copy(), v0.copy(), a0)

    def step(self, s: NewmarkState, f_next: np.ndarray) -> NewmarkState:
        rhs = f_next + self.M @ (self.a0 * s.u + self.a2 * s.v + s.a) + self.C @ (self.a1 * s.u + s.v)
        u = self._lu_solve(self._lu, rhs)
        a = self.a0 * (u - s.u) - self.a2 * s.v - s.a
        v = s.v + self.dt * ((1 - GAMMA) * s.a + GAMMA * a)
        return NewmarkState(u, v, a)


def period_elongation(omega_dt: float) -> float:
    """T̄/T of undamped Newmark average acceleration: (ωΔt) / (2 arctan(ωΔt/2))."""
    return omega_dt / (2.0 * np.arctan(omega_dt / 2.0))
