"""The co-simulation master: exchanges between the vehicle FMU and the track/contact side.

One communication step n, t_n → t_n + H (DESIGN.md): read the wheelset kinematics from the FMU
at t_n; ask the contact for t_n (and the rail at t_n + H); set forces, Jacobians and rail motion
as FMU inputs; doStep(H). Schemes:

- ``newmark``: the FMU treats the contact Jacobians implicitly (stable with stiff Hertz contact
  at H of milliseconds);
- ``explicit``: zero-order hold of the forces, Jacobians zero (the classic master, a baseline);
- ``iterative``: the step is repeated from the saved FMU state with the Jacobians replaced by the
  mean of the tangents at the step start and at the latest end-of-step iterate (a trapezoidal
  secant, exact to second order for a smooth force law), until the force the FMU assumed for the
  step end matches the contact evaluated there (the interface residual) within tolerance.

The interface residual of every scheme is the same quantity: the contact force at t_{n+1} minus
the force the FMU assumed for t_{n+1}, max over the wheelsets' (z, y, roll, yaw) components.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from orchestrator import coupling_kernels as kernels
from track_service.protocol import ns_to_s
from track_service.result import ContactResult
from vehicle_fmu import variables as v
from vehicle_fmu.runtime import VehicleFMU

WS = slice(9, 25)  # wheelset DOFs in the 25-DOF order


# A displacement beyond 1 m or 1 rad is far outside this small-rotation vehicle model: the run
# has diverged (typically the explicit coupling at a step too long for the Hertz contact).
DIVERGENCE_LIMIT = 1.0


class DivergenceError(RuntimeError):
    """The coupled state left the model's range (non-finite or beyond DIVERGENCE_LIMIT)."""


def check_state(outputs: np.ndarray, step: int, time_ns: int) -> None:
    _raise_if_fault(kernels.state_fault(outputs, DIVERGENCE_LIMIT), outputs, step, time_ns)


def _raise_if_fault(worst: int, outputs: np.ndarray, step: int, time_ns: int) -> None:
    if worst < 0:
        return
    raise DivergenceError(
        f"the coupled state diverged at step {step} (t = {time_ns * 1e-9:.6f} s): "
        f"{v.DOF_NAMES[worst]} = {outputs[worst]:.3g}; shorten run.communication_step_s or "
        "use the newmark coupling")


class ContactSource(Protocol):
    """Where contact comes from: the Zenoh `TrackClient`, or `InProcessContact`. `send` then
    `receive` is `contact` in two halves, so that the master can work while the service computes."""

    def contact(self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray,
                velocity: np.ndarray) -> ContactResult: ...

    def send(self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray,
             velocity: np.ndarray) -> None: ...

    def receive(self) -> ContactResult: ...


class InProcessContact:
    """A `TrackModel` called directly, with the client's signature (times in integer ns)."""

    def __init__(self, model: object) -> None:
        self.model = model
        self.last_round_trip_s = float("nan")
        self._result: ContactResult | None = None

    def contact(self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray,
                velocity: np.ndarray) -> ContactResult:
        t0 = time.perf_counter()
        result = self.model.evaluate(step, ns_to_s(time_ns), ns_to_s(end_time_ns),  # type: ignore[attr-defined]
                                     displacement, velocity)
        self.last_round_trip_s = time.perf_counter() - t0
        return result

    def send(self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray,
             velocity: np.ndarray) -> None:
        self._result = self.contact(step, time_ns, end_time_ns, displacement, velocity)

    def receive(self) -> ContactResult:
        if self._result is None:
            raise RuntimeError("receive() without send()")
        result, self._result = self._result, None
        return result


def wheelset_kinematics(outputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) displacements and velocities of the wheelsets' (z, y, roll, yaw) from FMU outputs."""
    displacement, velocity = np.empty((4, 4)), np.empty((4, 4))
    kernels.begin_step(outputs, np.inf, displacement, velocity)
    return displacement, velocity


def pack_inputs(inputs: np.ndarray, contact: ContactResult, jacobians: bool,
                stiffness: np.ndarray | None = None, damping: np.ndarray | None = None) -> None:
    """Write the contact into the FMU input vector (layout: vehicle_fmu/variables.py); the
    Jacobians `stiffness`, `damping` (4, 4, 4) instead of the contact's when given."""
    kernels.pack_inputs(inputs, contact.generalized_force,
                        contact.stiffness_jacobian if stiffness is None else stiffness,
                        contact.damping_jacobian if damping is None else damping,
                        contact.rail_offset, contact.rail_rate, jacobians)


@dataclass
class StepRecord:
    """What one communication step produced, for the recording: state and contact at t_n."""

    step: int
    time_ns: int
    outputs: np.ndarray  # (75,) FMU outputs at t_n
    contact: ContactResult  # contact at t_n for that state
    cosim: dict[str, float] = field(default_factory=dict)


class CoSimulation:
    """Steps the FMU against a contact source with one of the partitioned schemes."""

    def __init__(self, fmu: VehicleFMU, source: ContactSource, scheme: str, step_ns: int,
                 iterations_max: int = 20, tolerance_N: float = 1.0) -> None:
        if scheme not in ("newmark", "explicit", "iterative"):
            raise ValueError(f"unknown coupling scheme {scheme!r}")
        self.fmu, self.source, self.scheme = fmu, source, scheme
        self.step_ns, self.h = step_ns, step_ns * 1e-9
        self.iterations_max, self.tolerance_N = iterations_max, tolerance_N
        self._next: ContactResult | None = None  # contact at t_n already known (iterative)
        self._predicted_end: np.ndarray | None = None  # force the FMU assumed for t_n
        self._rail_start: tuple[np.ndarray, np.ndarray] | None = None  # rail (offset, rate) at t_n
        self._state: object | None = None

    def initialize(self, initial_displacement: np.ndarray, start_ns: int = 0) -> None:
        """Set the initial state, the contact at the start as inputs, and initialise the FMU."""
        params = {f"initial.{n}": float(x) for n, x in zip(v.DOF_NAMES, initial_displacement,
                                                            strict=True)}
        self.fmu.set_parameters(params)
        disp = initial_displacement[WS].reshape(4, 4)
        first = self.source.contact(0, start_ns, start_ns, disp, np.zeros((4, 4)))
        # the rail at t_0 is the step start of the first doStep
        pack_inputs(self.fmu.inputs, first, jacobians=self.scheme != "explicit")
        self._rail_start = (first.rail_offset, first.rail_rate)
        self.fmu.initialize(start_ns * 1e-9)

    def _predicted(self, contact: ContactResult, ku: np.ndarray, cv: np.ndarray,
                   start: np.ndarray, end: np.ndarray) -> np.ndarray:
        """The force the FMU's linearisation gives at the step end (4, 4)."""
        out = np.empty((4, 4))
        kernels.predicted_force(out, contact.generalized_force, ku, cv, start, end, self._rail_start[0],
                                self._rail_start[1], contact.rail_offset, contact.rail_rate,
                                self.scheme != "explicit")
        return out

    def step(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """Communication step n. `meanwhile` is called while the contact at t_n is computed
        (the run records step n − 1 then: that work overlaps the exchange instead of adding to it)."""
        t_ns = n * self.step_ns
        end_ns = t_ns + self.step_ns
        start = self.fmu.outputs().copy()
        disp, vel = np.empty((4, 4)), np.empty((4, 4))
        _raise_if_fault(kernels.begin_step(start, DIVERGENCE_LIMIT, disp, vel), start, n, t_ns)
        t0 = time.perf_counter()
        if self._next is None:
            self.source.send(n, t_ns, end_ns, disp, vel)
            if meanwhile is not None:
                meanwhile()
            contact = self.source.receive()
            rtt_s = time.perf_counter() - t0
        else:  # iterative: the contact at t_n is the previous step's accepted end
            contact, rtt_s = self._next, 0.0
            if meanwhile is not None:
                meanwhile()
        self._next = None
        # interface residual of the previous step: its contact at t_n against what the FMU assumed
        residual = (kernels.max_abs_difference(contact.generalized_force, self._predicted_end)
                    if self._predicted_end is not None else 0.0)
        # the contact's arrays are never written to: the Jacobians are used without copies
        ku, cv = contact.stiffness_jacobian, contact.damping_jacobian
        iterations, fmu_s = 1, 0.0
        if self.scheme == "iterative":
            self._state = self.fmu.get_state() if self._state is None else self._save_state()
        while True:
            pack_inputs(self.fmu.inputs, contact, self.scheme != "explicit", ku, cv)
            t1 = time.perf_counter()
            self.fmu.set_inputs()
            self.fmu.do_step(t_ns * 1e-9, self.h)
            end = self.fmu.outputs()  # reused by the next call: read before any other
            fmu_s += time.perf_counter() - t1
            predicted = self._predicted(contact, ku, cv, start, end)
            if self.scheme != "iterative":
                break
            d_end, v_end = wheelset_kinematics(end)
            after = self.source.contact(n + 1, end_ns, end_ns + self.step_ns, d_end, v_end)
            residual = kernels.max_abs_difference(after.generalized_force, predicted)
            if residual <= self.tolerance_N or iterations >= self.iterations_max:
                self._next = after
                break
            ku = 0.5 * (contact.stiffness_jacobian + after.stiffness_jacobian)
            cv = 0.5 * (contact.damping_jacobian + after.damping_jacobian)
            self.fmu.set_state(self._state)
            iterations += 1
        # the residual recorded for the next step is that of this step's accepted iterate
        self._predicted_end = predicted
        # the rail at this step's end, where the next step starts
        self._rail_start = (contact.rail_offset, contact.rail_rate)
        return StepRecord(n, t_ns, start, contact, {
            "exchange_rtt_us": rtt_s * 1e6, "fmu_step_us": fmu_s / iterations * 1e6,
            "interface_residual": residual, "iterations": iterations,
        })

    def _save_state(self) -> object:
        self.fmu.free_state(self._state)
        return self.fmu.get_state()

    def close(self) -> None:
        if self._state is not None:
            self.fmu.free_state(self._state)
            self._state = None
