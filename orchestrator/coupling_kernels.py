"""The master's per-step arithmetic, compiled (coupling.py composes it).

Why compiled: the state check, the wheelset kinematics, writing a contact into the FMU inputs and
the force the FMU's linearisation predicts for the step end were ~60 small-array numpy operations
per step, ~95 µs inside a Zenoh-coupled loop on the 2-core bench machine (measured 2026-12-13,
docs/coupling.md); compiled they are four calls.

The layout constants below are copies of vehicle_fmu.variables, checked at import: numba caches a
kernel keyed on the content of the file that defines it, so the values the kernels compile in
must be written in this file (a layout change then changes this file and recompiles).
"""

from __future__ import annotations

import numpy as np

from track_service._jit import kernel
from vehicle_fmu import variables as v

N_DOF = 25
WHEELSET_FIRST_DOF = 9  # wheelset1.z; the wheelsets' (z, y, roll, yaw) follow in order
INPUTS_PER_WHEELSET = 44
IN_FORCE, IN_DFDU, IN_DFDV, IN_RAIL, IN_RAIL_RATE = 0, 4, 20, 36, 40

if ((N_DOF, INPUTS_PER_WHEELSET, IN_FORCE, IN_DFDU, IN_DFDV, IN_RAIL, IN_RAIL_RATE)
        != (v.N_DOF, v.INPUTS_PER_WHEELSET, v.IN_FORCE, v.IN_DFDU, v.IN_DFDV, v.IN_RAIL, v.IN_RAIL_RATE)
        or v.DOF_NAMES[WHEELSET_FIRST_DOF] != "wheelset1.z"
        or v.DOF_NAMES[WHEELSET_FIRST_DOF + 15] != "wheelset4.yaw"):
    raise ImportError("orchestrator/coupling_kernels.py: the FMU layout in vehicle_fmu/variables.py changed")


@kernel
def state_fault(outputs: np.ndarray, limit: float) -> int:
    """−1 when every output is finite and every displacement within ±`limit`; otherwise the index
    of the worst displacement (a non-finite one first; the first of equals)."""
    fine = True
    for k in range(outputs.shape[0]):
        x = outputs[k]
        if not np.isfinite(x) or (k < N_DOF and abs(x) > limit):
            fine = False
            break
    if fine:
        return -1
    worst, worst_value = 0, -1.0
    for k in range(N_DOF):
        x = abs(outputs[k]) if np.isfinite(outputs[k]) else np.inf
        if x > worst_value:
            worst, worst_value = k, x
    return worst


@kernel
def begin_step(outputs: np.ndarray, limit: float, displacement: np.ndarray, velocity: np.ndarray) -> int:
    """`state_fault` of the outputs at t_n; and the wheelsets' (4, 4) (z, y, roll, yaw)
    displacements and velocities from them, into `displacement`, `velocity`."""
    for w in range(4):
        for j in range(4):
            k = WHEELSET_FIRST_DOF + 4 * w + j
            displacement[w, j] = outputs[k]
            velocity[w, j] = outputs[N_DOF + k]
    return state_fault(outputs, limit)


@kernel
def pack_inputs(inputs: np.ndarray, force: np.ndarray, stiffness: np.ndarray, damping: np.ndarray,
                rail: np.ndarray, rail_rate: np.ndarray, jacobians: bool) -> None:
    """Write a contact into the FMU input vector (layout: vehicle_fmu/variables.py): per wheelset
    the generalised force (4), ∂F/∂u and ∂F/∂u̇ row by row (zero when not `jacobians`: the
    explicit scheme), the rail offsets (4) and rates (4) at the step end."""
    for w in range(4):
        base = INPUTS_PER_WHEELSET * w
        for i in range(4):
            inputs[base + IN_FORCE + i] = force[w, i]
            inputs[base + IN_RAIL + i] = rail[w, i]
            inputs[base + IN_RAIL_RATE + i] = rail_rate[w, i]
            for j in range(4):
                inputs[base + IN_DFDU + 4 * i + j] = stiffness[w, i, j] if jacobians else 0.0
                inputs[base + IN_DFDV + 4 * i + j] = damping[w, i, j] if jacobians else 0.0


@kernel
def predicted_force(out: np.ndarray, force: np.ndarray, stiffness: np.ndarray, damping: np.ndarray,
                    start: np.ndarray, end: np.ndarray, rail_start: np.ndarray, rate_start: np.ndarray,
                    rail_end: np.ndarray, rate_end: np.ndarray, linear: bool) -> None:
    """The force (4, 4) the FMU assumed for the step end: F + K (Δu − Δr) + C (Δu̇ − Δṙ), with Δ from
    the step start to its end of the FMU outputs `start`, `end` and of the rail (offset, rate);
    F alone when not `linear` (the explicit scheme holds the force)."""
    for w in range(4):
        for i in range(4):
            total = force[w, i]
            if linear:
                for j in range(4):
                    k = WHEELSET_FIRST_DOF + 4 * w + j
                    du = (end[k] - start[k]) - (rail_end[w, j] - rail_start[w, j])
                    dv = (end[N_DOF + k] - start[N_DOF + k]) - (rate_end[w, j] - rate_start[w, j])
                    total += stiffness[w, i, j] * du + damping[w, i, j] * dv
            out[w, i] = total


@kernel
def max_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b| over two (4, 4) arrays: the interface residual."""
    worst = 0.0
    for w in range(4):
        for i in range(4):
            worst = max(worst, abs(a[w, i] - b[w, i]))
    return worst
