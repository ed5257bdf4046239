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
from typing import TYPE_CHECKING, Protocol

import numpy as np

from orchestrator.cosim.native_step import NativeStep
from track_service.result import FIELD_SLICES, ContactResult, ContactValues
from track_service.transport.protocol import ns_to_s
from vehicle_fmu import variables as v
from vehicle_fmu.runtime import VehicleFMU

if TYPE_CHECKING:
    from track_service.physics.model import TrackModel

WS = v.WHEELSET_DOF_SLICE  # wheelset DOFs in the 25-DOF order
# their velocities in the FMU outputs
WS_RATE = slice(v.N_DOF + WS.start, v.N_DOF + WS.stop)
N_IN = v.INPUTS_PER_WHEELSET
_FORCE = FIELD_SLICES["generalized_force"]  # in a contact buffer
# the rail offset and rate, adjacent in a contact buffer (native_step.NativeStep checks it)
_RAIL = slice(FIELD_SLICES["rail_offset"].start, FIELD_SLICES["rail_rate"].stop)
# the stiffness and damping Jacobians, adjacent in a contact buffer (the wire's order)
_JACOBIANS = slice(FIELD_SLICES["stiffness_jacobian"].start, FIELD_SLICES["damping_jacobian"].stop)


# A displacement beyond 1 m or 1 rad is far outside this small-rotation vehicle model: the run
# has diverged (typically the explicit coupling at a step too long for the Hertz contact).
DIVERGENCE_LIMIT = 1.0


class DivergenceError(RuntimeError):
    """The coupled state left the model's range (non-finite or beyond DIVERGENCE_LIMIT)."""


def check_state(outputs: np.ndarray, step: int, time_ns: int, scheme: str) -> None:
    # the common case in three operations: a NaN displacement fails the comparison
    if np.abs(outputs[: v.N_DOF]).max() <= DIVERGENCE_LIMIT and np.isfinite(outputs).all():
        return
    displacement = outputs[: v.N_DOF]
    worst = int(np.argmax(np.where(np.isfinite(displacement), np.abs(displacement), np.inf)))
    raise DivergenceError(
        f"the coupled state diverged at step {step} (t = {time_ns * 1e-9:.6f} s): "
        f"{v.DOF_NAMES[worst]} = {displacement[worst]:.3g}; shorten run.communication_step_s"
        + ("" if scheme == "newmark" else " or use the newmark coupling (run.coupling)")
    )


class ContactSource(Protocol):
    """Where contact comes from: the Zenoh `TrackClient`, or `InProcessContact`. `send` then
    `receive` is `contact` in two halves, so that the master can work while the service computes;
    `receive_values` is `receive` with the ContactResult made later (ContactValues).
    `rail_weights` (2, 4): per wheelset DOF, displacement and velocity, 1 where the contact depends
    on the motion relative to the rail, 0 on the absolute (the configure reply's, docs/protocol.md);
    the FMU linearises the force in that (docs/vehicle_fmu.md "Rail weights")."""

    rail_weights: np.ndarray

    def contact(
        self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray, velocity: np.ndarray
    ) -> ContactResult: ...

    def send(
        self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray, velocity: np.ndarray
    ) -> None: ...

    def receive(self) -> ContactResult: ...

    def receive_values(self) -> ContactValues: ...


class InProcessContact:
    """A `TrackModel` called directly, with the client's signature (times in integer ns)."""

    def __init__(self, model: TrackModel) -> None:
        from track_service.physics.contact import RAIL_WEIGHTS

        self.model = model
        self.rail_weights = np.array(RAIL_WEIGHTS)
        self.last_round_trip_s = float("nan")
        self._result: ContactResult | None = None

    def contact(
        self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray, velocity: np.ndarray
    ) -> ContactResult:
        t0 = time.perf_counter()
        result = self.model.evaluate(
            step,
            ns_to_s(time_ns),
            ns_to_s(end_time_ns),
            displacement,
            velocity,
        )
        self.last_round_trip_s = time.perf_counter() - t0
        return result

    def send(
        self, step: int, time_ns: int, end_time_ns: int, displacement: np.ndarray, velocity: np.ndarray
    ) -> None:
        self._result = self.contact(step, time_ns, end_time_ns, displacement, velocity)

    def receive(self) -> ContactResult:
        if self._result is None:
            raise RuntimeError("receive() without send()")
        result, self._result = self._result, None
        return result

    def receive_values(self) -> ContactValues:
        return ContactValues.of(self.receive())


def wheelset_kinematics(outputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) displacements and velocities of the wheelsets' (z, y, roll, yaw) from FMU outputs:
    views of `outputs` (copy it first if it is the FMU's reused buffer)."""
    return outputs[WS].reshape(4, 4), outputs[WS_RATE].reshape(4, 4)


def pack_inputs(
    inputs: np.ndarray,
    contact: ContactResult,
    jacobians: bool,
    stiffness: np.ndarray | None = None,
    damping: np.ndarray | None = None,
) -> None:
    """Write the contact into the FMU input vector (layout: vehicle_fmu/variables.py)."""
    block = inputs.reshape(v.N_WHEELSETS, N_IN)
    block[:, v.IN_FORCE : v.IN_FORCE + 4] = contact.generalized_force
    if jacobians:
        ku = contact.stiffness_jacobian if stiffness is None else stiffness
        cv = contact.damping_jacobian if damping is None else damping
        block[:, v.IN_DFDU : v.IN_DFDU + 16] = ku.reshape(4, 16)
        block[:, v.IN_DFDV : v.IN_DFDV + 16] = cv.reshape(4, 16)
    else:
        block[:, v.IN_DFDU : v.IN_DFDV + 16] = 0.0
    block[:, v.IN_RAIL : v.IN_RAIL + 4] = contact.rail_offset
    block[:, v.IN_RAIL_RATE : v.IN_RAIL_RATE + 4] = contact.rail_rate


@dataclass
class StepRecord:
    """What one communication step produced, for the recording: state and contact at t_n."""

    step: int
    time_ns: int
    outputs: np.ndarray  # (75,) FMU outputs at t_n
    # contact at t_n for that state: a ContactResult, or its values until `contact` is asked
    # (a recording takes either: both have `in_contact` and `packed()`)
    contact_at_start: ContactResult | ContactValues
    cosim: dict[str, float] = field(default_factory=dict)
    # (contact force, force the FMU assumed) at t_n: the interface residual, left to `complete`
    residual_of: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def contact(self) -> ContactResult:
        held = self.contact_at_start
        if isinstance(held, ContactValues):
            held = self.contact_at_start = held.result()
        return held

    def complete(self) -> StepRecord:
        """Fill in what was left for later (the interface residual): the run calls it when it
        books the step, while the next contact is being computed, not on the critical path."""
        if self.residual_of is not None:
            force, assumed = self.residual_of
            self.cosim["interface_residual"] = float(np.abs(force - assumed).max())
            self.residual_of = None
        return self


class CoSimulation:
    """Steps the FMU against a contact source with one of the partitioned schemes. Every scheme's
    FMU step is the compiled one (native_step.NativeStep); without the kernels, construction
    raises native.KernelBuildError (a CommandError)."""

    def __init__(
        self,
        fmu: VehicleFMU,
        source: ContactSource,
        scheme: str,
        step_ns: int,
        iterations_max: int = 20,
        tolerance_N: float = 1.0,
    ) -> None:
        if scheme not in ("newmark", "explicit", "iterative"):
            raise ValueError(f"unknown coupling scheme {scheme!r}")
        self.fmu, self.source, self.scheme = fmu, source, scheme
        self.step_ns, self.h = step_ns, step_ns * 1e-9
        self.iterations_max, self.tolerance_N = iterations_max, tolerance_N
        self.rail_weights = np.array(source.rail_weights, dtype=np.float64)
        self._native = NativeStep(fmu, scheme != "explicit", self.h, self.rail_weights)
        self._next: ContactValues | None = None  # contact at t_n already known (iterative)
        self._predicted_end: np.ndarray | None = None  # force the FMU assumed for t_n (not iterative)
        self._rail_start: np.ndarray | None = None  # rail (offset, rate) at t_n: (2, 4, 4)
        self._end: np.ndarray | None = None  # FMU outputs at the end of the last step (= t_n)
        self._state: object | None = None

    def initialize(
        self, initial_displacement: np.ndarray, initial_velocity: np.ndarray | None = None, start_ns: int = 0
    ) -> None:
        """Set the initial state (velocity zero unless given), the contact at the start as
        inputs, and initialise the FMU."""
        velocity = np.zeros(v.N_DOF) if initial_velocity is None else np.asarray(initial_velocity, float)
        params = {f"initial.{n}": float(x) for n, x in zip(v.DOF_NAMES, initial_displacement, strict=True)}
        params.update((f"initial.{n}_rate", float(x)) for n, x in zip(v.DOF_NAMES, velocity, strict=True))
        # the FMU linearises the contact force in what the contact depends on (the source says)
        params.update(zip(v.RAIL_WEIGHT_NAMES, map(float, self.rail_weights.reshape(8)), strict=True))
        self.fmu.set_parameters(params)
        disp = initial_displacement[WS].reshape(4, 4)
        first = self.source.contact(0, start_ns, start_ns, disp, velocity[WS].reshape(4, 4))
        # the rail at t_0 is the step start of the first doStep
        pack_inputs(self.fmu.inputs, first, jacobians=self.scheme != "explicit")
        self._rail_start = np.stack((first.rail_offset, first.rail_rate))
        self.fmu.initialize(start_ns * 1e-9)

    # -- checkpoints (orchestrator/checkpoint.py) ------------------------------------------

    def snapshot(self) -> dict[str, np.ndarray]:
        """Everything the next step starts from, between two steps: the FMU's own state
        (serialised, FMI get/serialize FMU state), the outputs and the rail at t_n, the force the
        FMU assumed for t_n and, iterative, the contact at t_n already known."""
        if self._rail_start is None or self._end is None:
            raise RuntimeError("CoSimulation.snapshot() before the first step")
        state = self.fmu.get_state()
        try:
            fmu_state = np.frombuffer(self.fmu.serialize_state(state), np.uint8)
        finally:
            self.fmu.free_state(state)
        out = {"fmu_state": fmu_state, "end_outputs": self._end, "rail_start": self._rail_start}
        if self._predicted_end is not None:
            out["predicted_end"] = self._predicted_end
        if self._next is not None:
            out["next_values"], out["next_in_contact"] = self._next.values, self._next.in_contact
            out["next_times_s"] = np.array((self._next.time_s, self._next.end_time_s))
        return {k: np.array(a) for k, a in out.items()}  # copies: the buffers are reused

    def restore(self, snapshot: dict[str, np.ndarray], step: int) -> None:
        """`initialize` for a run resumed before step `step`: the FMU initialised, then given
        the saved state, and the master's own state at t_step as `snapshot` saved it."""
        self.fmu.initialize(step * self.step_ns * 1e-9)
        state = self.fmu.deserialize_state(snapshot["fmu_state"].tobytes())
        try:
            self.fmu.set_state(state)
        finally:
            self.fmu.free_state(state)
        self._end = snapshot["end_outputs"].copy()
        self._rail_start = np.ascontiguousarray(snapshot["rail_start"])
        self._predicted_end = snapshot["predicted_end"].copy() if "predicted_end" in snapshot else None
        if "next_values" in snapshot:
            t0, t1 = snapshot["next_times_s"]
            self._next = ContactValues(
                step, float(t0), float(t1), snapshot["next_values"].copy(), snapshot["next_in_contact"].copy()
            )

    def _contact(self, step: int, time_ns: int, state: np.ndarray) -> ContactValues:
        self.source.send(step, time_ns, time_ns + self.step_ns, *wheelset_kinematics(state))
        return self.source.receive_values()

    def step(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """Communication step n. `meanwhile` is called while the contact at t_n is computed
        (the run records step n − 1 then: that work overlaps the exchange instead of adding to it)."""
        if self._rail_start is None:
            raise RuntimeError("CoSimulation.step() before initialize()")
        t_ns = n * self.step_ns
        # the outputs at t_n: those the previous step ended with (the FMU has not moved since)
        start = self._end if self._end is not None else self.fmu.outputs().copy()
        t0 = time.perf_counter()
        contact = self._next  # iterative: the contact at t_n is the previous step's accepted end
        if contact is None:
            try:
                self.source.send(n, t_ns, t_ns + self.step_ns, *wheelset_kinematics(start))
            except Exception:  # a state the request refuses (non-finite): say that it diverged
                check_state(start, n, t_ns, self.scheme)
                raise
        # checked while the contact is computed: a diverged state raises before it is used
        check_state(start, n, t_ns, self.scheme)
        if meanwhile is not None:
            meanwhile()
        rtt_s = 0.0
        if contact is None:
            contact = self.source.receive_values()
            rtt_s = time.perf_counter() - t0
        self._next = None
        residual_of = self._residual_of(contact)
        if self.scheme == "iterative":
            end, fmu_s, residual, iterations = self._iterate(n, t_ns, start, contact)
        else:
            end, self._predicted_end, fmu_s = self._native.step(contact.values, start, self._rail_start, t_ns)
            residual, iterations = 0.0, 1
        # the outputs and the rail at this step's end, where the next step starts (the rail a
        # view of the contact's buffer, no copy)
        self._end, self._rail_start = end, contact.values[_RAIL].reshape(2, 4, 4)
        return StepRecord(
            n,
            t_ns,
            start,
            contact,
            {
                "exchange_rtt_us": rtt_s * 1e6,
                "fmu_step_us": fmu_s / iterations * 1e6,
                "interface_residual": residual,
                "iterations": iterations,
            },
            residual_of,
        )

    def _residual_of(self, contact: ContactValues) -> tuple[np.ndarray, np.ndarray] | None:
        """(contact force at t_n, force the FMU assumed for t_n): the interface residual of the
        step that ended at t_n, computed when the step is booked (StepRecord.complete), off the
        critical path; None before the first step and in the iterative scheme."""
        if self._predicted_end is None:
            return None
        return contact.values[_FORCE].reshape(4, 4), self._predicted_end

    def _iterate(
        self, n: int, t_ns: int, start: np.ndarray, contact: ContactValues
    ) -> tuple[np.ndarray, float, float, int]:
        """The iterative scheme's step n: (end outputs, seconds in the FMU, interface residual of
        the accepted iterate, iterations). Each try is the compiled step from the saved state,
        with the Jacobians of the contact buffer replaced by the trapezoidal secant after the
        first; the accepted iterate's look-ahead contact is the next step's contact."""
        assert self._rail_start is not None
        self._state = self.fmu.get_state() if self._state is None else self._save_state()
        buffer, iterations, fmu_s = contact.values, 1, 0.0
        while True:
            end, predicted, s = self._native.step(buffer, start, self._rail_start, t_ns)
            fmu_s += s
            after = self._contact(n + 1, t_ns + self.step_ns, end)
            residual = float(np.abs(after.values[_FORCE].reshape(4, 4) - predicted).max())
            if residual <= self.tolerance_N or iterations >= self.iterations_max:
                self._next = after
                return end, fmu_s, residual, iterations
            if buffer is contact.values:  # the contact's own buffer stays what was received
                buffer = contact.values.copy()
            buffer[_JACOBIANS] = 0.5 * (contact.values[_JACOBIANS] + after.values[_JACOBIANS])
            self.fmu.set_state(self._state)
            iterations += 1

    def end_record(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """The state at t_n, the end of the last step (n steps done), with its contact and no
        doStep: a run records it, so its recording reaches the end time."""
        t_ns = n * self.step_ns
        start = self._end if self._end is not None else self.fmu.outputs().copy()
        check_state(start, n, t_ns, self.scheme)
        if meanwhile is not None:
            meanwhile()
        t0 = time.perf_counter()
        contact, rtt_s = self._next, 0.0
        if contact is None:
            contact = self._contact(n, t_ns, start)
            rtt_s = time.perf_counter() - t0
        residual_of = self._residual_of(contact)
        return StepRecord(
            n,
            t_ns,
            start,
            contact,
            {"exchange_rtt_us": rtt_s * 1e6, "fmu_step_us": 0.0, "interface_residual": 0.0, "iterations": 0},
            residual_of,
        )

    def _save_state(self) -> object:
        self.fmu.free_state(self._state)
        return self.fmu.get_state()

    def close(self) -> None:
        if self._state is not None:
            self.fmu.free_state(self._state)
            self._state = None
