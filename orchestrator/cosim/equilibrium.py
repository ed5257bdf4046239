"""Static equilibrium of the vehicle standing on the track, so a run starts without a settling
transient: solve K u − f_gravity − F_contact(u, 0) = 0 by Newton with the contact Jacobians."""

from __future__ import annotations

import numpy as np

from orchestrator.cosim.coupling import WS, ContactSource
from vehicle_fmu import variables as v

Z_DOFS = (0, 3, 6, 9, 13, 17, 21)  # translational z of every body


class EquilibriumError(RuntimeError):
    """Newton did not find the static equilibrium (e.g. the vehicle does not touch the rails)."""


def gravity_force(M: np.ndarray, gravity_mps2: float) -> np.ndarray:
    f = np.zeros(M.shape[0])
    for i in Z_DOFS:
        f[i] = -M[i, i] * gravity_mps2
    return f


def generalized_contact(result: object) -> np.ndarray:
    """The contact force as a 25-vector (it acts on the wheelset DOFs only)."""
    f = np.zeros(25)
    f[WS] = result.generalized_force.ravel()  # type: ignore[attr-defined]
    return f


def wheelset_blocks(blocks: np.ndarray) -> np.ndarray:
    """(4, 4, 4) per-wheelset (z, y, roll, yaw) blocks as the block-diagonal 25x25 matrix."""
    J = np.zeros((v.N_DOF, v.N_DOF))
    for w in range(v.N_WHEELSETS):
        dofs = v.wheelset_dof_slice(w)
        J[dofs, dofs] = blocks[w]
    return J


def contact_stiffness(result: object) -> np.ndarray:
    """d(contact force)/du as a 25x25 matrix (block diagonal on the wheelsets)."""
    return wheelset_blocks(result.stiffness_jacobian)  # type: ignore[attr-defined]


def static_equilibrium(
    M: np.ndarray,
    K: np.ndarray,
    gravity_mps2: float,
    source: ContactSource,
    start_ns: int = 0,
    relative_tolerance: float = 1e-10,
    max_iterations: int = 60,
    initial_penetration_m: float = 1e-4,
) -> np.ndarray:
    """Displacements (25,) at which the suspension, gravity and contact are in balance."""
    f_g = gravity_force(M, gravity_mps2)
    zero = np.zeros((4, 4))
    weight = float(np.abs(f_g).sum())
    # start on the rails as they are at t_0, every wheel pressed in a little so that the Hertz
    # stiffness (∝ √δ) is not zero
    u = np.zeros(M.shape[0])
    rail = source.contact(0, start_ns, start_ns, zero, zero).rail_offset
    u[WS] = rail.ravel()
    u[[9, 13, 17, 21]] -= initial_penetration_m
    result = source.contact(0, start_ns, start_ns, u[WS].reshape(4, 4), zero)
    for _ in range(max_iterations):
        residual = K @ u - f_g - generalized_contact(result)
        if np.abs(residual).max() <= relative_tolerance * weight:
            return u
        tangent = K - contact_stiffness(result)
        try:
            du = np.linalg.solve(tangent, -residual)
        except np.linalg.LinAlgError:
            raise EquilibriumError(
                "the tangent stiffness is singular: a wheel is out of contact and the vehicle is not held"
            ) from None
        # backtrack while a trial step would lift a wheel off the rail (zero Hertz stiffness)
        for _halving in range(40):
            trial = u + du
            result = source.contact(0, start_ns, start_ns, trial[WS].reshape(4, 4), zero)
            if np.all(result.in_contact):
                break
            du *= 0.5
        u = trial
    raise EquilibriumError(
        f"no static equilibrium after {max_iterations} Newton iterations "
        f"(residual {np.abs(residual).max():.3g} N)"
    )
