"""Run a scenario in-process (no Zenoh, no recording) and compare couplings with the reference.

Used by the accuracy tests and by `railcosim bench` for its max-error column. The error of a
signal is max |x − x_ref| over the common time points divided by the reference's response
amplitude, max |x_ref − x_ref(0)| (the run starts in static equilibrium).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.cosim.coupling import StepRecord
from orchestrator.run import RunOptions, execute
from orchestrator.scenario import Scenario
from track_service.result import ARRAY_FIELDS, BUFFER_SIZE, FIELD_SLICES
from vehicle_fmu import variables as v

# the signals the coupling is judged on: name -> DOF indices (normal forces handled apart)
SIGNALS: dict[str, tuple[int, ...]] = {
    "carbody.z": (0,),
    "carbody.pitch": (2,),
    "carbody.roll": (1,),
    "wheelset.y": (10, 14, 18, 22),
}
MIN_AMPLITUDE = {
    "carbody.z": 1e-7,
    "carbody.pitch": 1e-8,
    "carbody.roll": 1e-8,
    "wheelset.y": 1e-7,
    "normal_force": 1.0,
}
# The stricter comparison (`every_signal_errors`, issue 16): every DOF against its own response
# amplitude, floored where a DOF is barely moved (a 1 µm / 1 µrad amplitude is round-off of the
# equilibrium, not a response), and each per-wheel force field over the 8 wheels (floor 1 N).
DOF_FLOOR = 1e-6  # m or rad
FORCE_FLOOR_N = 1.0
# The per-wheel forces judged besides the normal force: every (4, 2) `*_force_N` field of the
# contact result but the normal one — today the longitudinal and lateral creep forces; a flange
# force field (two-point contact, docs/coupling.md) joins by its name, with no change here.
WHEEL_FORCE_FIELDS = tuple(
    name
    for name, shape in ARRAY_FIELDS.items()
    if shape == (4, 2) and name.endswith("_force_N") and name != "normal_force_N"
)


@dataclass
class Trace:
    time_ns: np.ndarray  # (n,)
    displacement: np.ndarray  # (n, 25)
    normal_force_N: np.ndarray  # (n, 4, 2)
    status: str = "completed"  # or "diverged"
    # WHEEL_FORCE_FIELDS name -> (n, 4, 2), where the trace has them (a TraceObserver's has)
    wheel_force_N: dict[str, np.ndarray] = field(default_factory=dict)


class TraceObserver:
    """Collects a run's displacements and per-wheel forces, step by step (a run observer): the
    contact buffer of each step (its ContactResult is never made), cut into fields at the end."""

    def __init__(self) -> None:
        self.time_ns: list[int] = []
        self.displacement: list[np.ndarray] = []
        self.contact: list[np.ndarray] = []  # ContactResult.buffer() of each step (copies)

    def step_finished(self, record: StepRecord) -> None:
        self.time_ns.append(record.time_ns)
        self.displacement.append(record.outputs[: v.N_DOF].copy())
        self.contact.append(record.contact_at_start.buffer().copy())

    def trace(self, status: str) -> Trace:
        buffers = np.array(self.contact).reshape(-1, BUFFER_SIZE)

        def wheel_field(name: str) -> np.ndarray:
            return buffers[:, FIELD_SLICES[name]].reshape(-1, 4, 2)

        return Trace(
            np.array(self.time_ns, dtype=np.int64),
            np.array(self.displacement).reshape(-1, v.N_DOF),
            wheel_field("normal_force_N"),
            status,
            {name: wheel_field(name) for name in WHEEL_FORCE_FIELDS},
        )


def simulate(scenario: Scenario) -> Trace:
    """The scenario's run with its own coupling, the track model called directly, unrecorded:
    `railcosim run` itself, watched by a TraceObserver."""
    observer = TraceObserver()
    result = execute(
        RunOptions(scenario, record=False, transport="direct", progress=False, observers=[observer])
    )
    return observer.trace("completed" if result.ok else "diverged")


def trace_from_recording(path: Path, normal_forces: bool = True) -> Trace:
    """Displacements (and, unless told not to, normal forces) of every step of a recording.

    The one reader of recorded trajectories (the bench, the sweep, the tests), through
    `read_recording`, and only the topics needed, because a sweep reads every case back."""
    from orchestrator.recording import read_recording
    from orchestrator.run import BODIES

    vehicle = [f"/vehicle/{body}" for body in BODIES]
    contact = [f"/contact/wheelset{w + 1}" for w in range(4)] if normal_forces else []
    recording = read_recording(path, [*vehicle, *contact])
    times = recording[vehicle[0]]["log_time_ns"]
    displacement = np.empty((len(times), v.N_DOF))
    for i, name in enumerate(v.DOF_NAMES):
        body, dof = name.split(".")
        displacement[:, i] = recording[f"/vehicle/{body}"][dof]
    forces = np.zeros((len(times), 4, 2))
    for w, topic in enumerate(contact):
        forces[:, w, 0] = recording[topic]["left.normal_force"]
        forces[:, w, 1] = recording[topic]["right.normal_force"]
    return Trace(times - times[0], displacement, forces)


def _complete(trace: Trace, reference: Trace, common_points: int) -> bool:
    """False for a trace that stopped early (diverged) or shares too few time points with the
    reference. A run ends with its track, on its own step's grid: a 0.2 ms trace of a 1.2706 s run
    ends at 1270.6 ms, its 1 ms reference at 1271 ms, so "early" is by more than the longer step."""
    step_ns = max(trace.time_ns[1] - trace.time_ns[0], reference.time_ns[1] - reference.time_ns[0])
    return (
        trace.status == "completed"
        and common_points >= 10
        and trace.time_ns[-1] >= reference.time_ns[-1] - step_ns
    )


def relative_errors(trace: Trace, reference: Trace) -> dict[str, float]:
    """Per signal, max |x − x_ref| / response amplitude of x_ref; inf if the trace diverged."""
    common, i, j = np.intersect1d(trace.time_ns, reference.time_ns, return_indices=True)
    complete = _complete(trace, reference, len(common))
    out: dict[str, float] = {}
    for name, dofs in SIGNALS.items():
        ref = reference.displacement[:, dofs]
        amplitude = float(np.abs(ref - ref[0]).max())
        if amplitude < MIN_AMPLITUDE[name]:
            continue  # not excited by this scenario
        if not complete:
            out[name] = float("inf")
            continue
        err = float(np.abs(trace.displacement[i][:, dofs] - ref[j]).max())
        out[name] = err / amplitude
    ref_n = reference.normal_force_N
    amplitude = float(np.abs(ref_n - ref_n[0]).max())
    if amplitude >= MIN_AMPLITUDE["normal_force"]:
        if not complete:
            out["normal_force"] = float("inf")
        else:
            out["normal_force"] = float(np.abs(trace.normal_force_N[i] - ref_n[j]).max()) / amplitude
    return out


def every_signal_errors(trace: Trace, reference: Trace) -> dict[str, float]:
    """Per DOF (by name) and per wheel force field (normal_force_N and the WHEEL_FORCE_FIELDS, all 8
    wheels together), max |x − x_ref| / max(response amplitude of x_ref, floor); inf for every
    signal if the trace diverged or stopped early. Both traces need the wheel forces."""
    common, i, j = np.intersect1d(trace.time_ns, reference.time_ns, return_indices=True)
    complete = _complete(trace, reference, len(common))
    signals = [
        (name, trace.displacement[:, k], reference.displacement[:, k], DOF_FLOOR)
        for k, name in enumerate(v.DOF_NAMES)
    ]
    signals.append(("normal_force_N", trace.normal_force_N, reference.normal_force_N, FORCE_FLOOR_N))
    signals += [
        (n, trace.wheel_force_N[n], reference.wheel_force_N[n], FORCE_FLOOR_N) for n in WHEEL_FORCE_FIELDS
    ]
    out: dict[str, float] = {}
    for name, x, ref, floor in signals:
        if not complete:
            out[name] = float("inf")
            continue
        scale = max(float(np.abs(ref - ref[0]).max()), floor)
        out[name] = float(np.abs(x[i] - ref[j]).max()) / scale
    return out
