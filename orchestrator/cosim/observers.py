"""Observers of a run: each is told of every completed step, in order.

The structure libcosim and FMPy use (an algorithm steps, observers watch): the co-simulation
schemes and the monolithic reference are the algorithms (`initialize`, `step`, `end_record`),
and what a run does with each step — record it, serve it live, track its peaks, show progress —
is an observer of this one interface. A user's own observer is passed as
`RunOptions(observers=[...])` (README, "Your own observer").

A `StepRecord` (orchestrator.cosim.coupling) holds the step index, its time t_n in ns, the FMU's 75
outputs at t_n (vehicle_fmu.variables.OUTPUT_NAMES), the contact at t_n and the /cosim/step
values. A run tells its observers of step n − 1 while the contact of step n is computed, so an
observer's work overlaps the exchange; the last record is the state at the end time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from orchestrator.cosim.coupling import StepRecord
from track_service.physics.model import travelled_m
from vehicle_fmu import variables as v


class Algorithm(Protocol):
    """What steps a run: a co-simulation scheme (coupling.CoSimulation) or the monolithic
    reference (monolithic.MonolithicReference)."""

    def initialize(
        self, initial_displacement: np.ndarray, initial_velocity: np.ndarray | None = None, start_ns: int = 0
    ) -> None:
        """The state at t_0 (velocity zero unless given), the contact there, its acceleration."""

    def step(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """Communication step n; `meanwhile` runs while its contact is computed."""

    def end_record(self, n: int, meanwhile: Callable[[], None] | None = None) -> StepRecord:
        """The state after n steps, with its contact, no step taken."""

    def close(self) -> None: ...


class StepObserver(Protocol):
    def step_finished(self, record: StepRecord) -> None:
        """Step `record.step` is complete (its state at t_n and the contact there)."""


class PeakTracker:
    """Peak |displacement − equilibrium| per DOF, and the steps with any wheel off its rail."""

    def __init__(self, equilibrium: np.ndarray) -> None:
        self.peak = np.zeros(v.N_DOF)
        self.loss_steps = 0
        self._u0 = equilibrium

    def step_finished(self, record: StepRecord) -> None:
        np.maximum(self.peak, np.abs(record.outputs[: v.N_DOF] - self._u0), out=self.peak)
        # the values are enough: no ContactResult is made for this (~11 µs)
        self.loss_steps += int(not record.contact_at_start.in_contact.all())

    def snapshot(self) -> tuple[np.ndarray, int]:
        """(peaks, steps with contact loss) so far: what a checkpoint keeps."""
        return self.peak.copy(), self.loss_steps

    def restore(self, peak: np.ndarray, loss_steps: int) -> None:
        self.peak[:], self.loss_steps = peak, int(loss_steps)

    def peaks(self) -> dict[str, dict[str, float]]:
        """body → DOF → peak (m or rad)."""
        out: dict[str, dict[str, float]] = {}
        for i, name in enumerate(v.DOF_NAMES):
            body, dof = name.split(".")
            out.setdefault(body, {})[dof] = float(self.peak[i])
        return out


class RecordingObserver:
    """Each step into the run's recording (orchestrator.recording.Recorder)."""

    def __init__(
        self, recorder: Any, start_position_m: float, speed_mps: float, acceleration_mps2: float = 0.0
    ) -> None:
        self.recorder = recorder
        self._start_m, self._speed_mps, self._accel = start_position_m, speed_mps, acceleration_mps2

    def step_finished(self, record: StepRecord) -> None:
        self.recorder.record_step(
            record.step,
            record.time_ns,
            record.outputs,
            record.contact_at_start,
            record.cosim,
            # the track model's formula (x0 + V t + a t²/2), so a ramp's scene moves as the run did
            track_position_m=self._start_m + travelled_m(record.time_ns * 1e-9, self._speed_mps, self._accel),
        )


class LiveStatePublisher:
    """The vehicle state of every step on railcosim/<run_id>/vehicle/state, for live watchers.

    A live view, not a record (the MCAP file is the record): dropped under congestion rather
    than slowing the run, and batched (not express): an express put writes to the socket in the
    stepping thread, measured ~100 µs more per step over TCP."""

    def __init__(self, session: Any, run_id: str) -> None:
        import zenoh

        from track_service.transport import keys
        from track_service.transport.protocol import VehicleStateEncoder
        from track_service.transport.zenoh_config import MatchingFlag

        self._encoder = VehicleStateEncoder(run_id)
        self._pub = session.declare_publisher(
            keys.vehicle_state_key(run_id), express=False, congestion_control=zenoh.CongestionControl.DROP
        )
        self._watch = MatchingFlag(self._pub)  # nobody watching: nothing to encode or send

    def step_finished(self, record: StepRecord) -> None:
        if self._watch.matching:
            self._pub.put(bytes(self._encoder.encode(record.step, record.time_ns, record.outputs)))

    def close(self) -> None:
        self._watch.undeclare()
        self._pub.undeclare()
