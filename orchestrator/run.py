"""`railcosim run`: one co-simulation of a scenario, recorded to MCAP."""

from __future__ import annotations

import contextlib
import math
import os
import platform
import sys
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from orchestrator.analysis.flange import DerailmentError, flange_monitor
from orchestrator.analysis.flange import format_summary as format_flange
from orchestrator.cosim import native
from orchestrator.cosim.coupling import CoSimulation, DivergenceError, InProcessContact, StepRecord
from orchestrator.cosim.equilibrium import EquilibriumError, static_equilibrium
from orchestrator.cosim.observers import (
    Algorithm,
    LiveStatePublisher,
    PeakTracker,
    RecordingObserver,
    StepObserver,
)
from orchestrator.errors import CommandError
from orchestrator.scenario import MPS_TO_KMH, Scenario, ScenarioError, load_scenario
from orchestrator.stop import Stopped, StopSignals
from orchestrator.stop import describe as describe_stop
from orchestrator.version import package_version
from vehicle_fmu import variables as v
from vehicle_fmu.runtime import VehicleFMU, VehicleFMUError

if TYPE_CHECKING:
    from orchestrator.checkpoint import Checkpoint

BODIES = tuple(body for body, _ in v.BODIES)


@dataclass
class RunOptions:
    scenario: str | Scenario | None = None  # a name, a file, or a loaded Scenario (then no overrides)
    overrides: Sequence[str] = ()
    out: Path | None = None
    force: bool = False
    connect: Sequence[str] = ()
    zenoh_config: Path | None = None
    run_id: str | None = None
    transport: str = "zenoh"  # "zenoh": over Zenoh (in-process service unless connect); "direct"
    progress: bool = True  # on stderr: a bar on a terminal, else a line every few seconds
    record: bool | None = None  # None: as the scenario says
    live_port: int | None = None  # serve the run to Foxglove's WebSocket protocol while recording
    # told of every completed step after railcosim's own (orchestrator/cosim/observers.py)
    observers: Sequence[StepObserver] = ()
    # a checkpoint beside the recording every this many simulated seconds (orchestrator/checkpoint.py)
    checkpoint_every_s: float | None = None
    resume: Path | None = None  # continue the killed run of this checkpoint file
    # SIGINT, SIGTERM and SIGHUP end the run as its last step finishes (orchestrator/stop.py);
    # only in the main thread
    handle_signals: bool = True
    secure: Path | None = None  # secure mode: the folder of `railcosim certs` (orchestrator/secure_run.py)
    identity: str | None = None  # the orchestrator identity in it (None: its only one)
    service_identity: str | None = None  # accept only this service (None: any of the CA's)


@dataclass
class RunResult:
    scenario: Scenario
    recording: Path | None
    steps_done: int
    steps_planned: int
    # "completed", "interrupted" (SIGINT), "terminated" (SIGTERM, SIGHUP), "service-timeout",
    # "forged-reply", "diverged", "derailed", "failed"
    status: str
    message: str = ""
    peaks: dict[str, dict[str, float]] = field(default_factory=dict)
    contact_loss_s: float = 0.0
    indices: dict[str, Any] = field(default_factory=dict)
    flange: dict[str, Any] = field(default_factory=dict)  # FlangeMonitor.summary() (profile contact)
    wall_s: float = 0.0
    loop_s: float = 0.0  # time in the step loop (what µs per exchange divide)
    cpu_s: float = 0.0  # the stepping thread's CPU time from the loop's start to the recording's end
    recording_s: float = 0.0  # the stepping thread's time in the recorder (all of it CPU work)
    resumed_from_step: int | None = None  # a resumed run: the first step it computed
    checkpoint: Path | None = None  # the run's checkpoint file, kept when it did not complete
    service_restarts: int = 0  # restarts of the track service the run continued through

    @property
    def ok(self) -> bool:
        return self.status == "completed"


def wheelset_positions_m(parameters: dict[str, float]) -> list[float]:
    """x of wheelsets 1..4 relative to the car body centre, from the FMU geometry parameters."""
    from vehicle_fmu.variables import PHYSICAL_PARAMETERS

    defaults = {p.name: p.default for p in PHYSICAL_PARAMETERS}
    half_bogie = 0.5 * parameters.get("geometry.bogie_distance", defaults["geometry.bogie_distance"])
    half_axle = 0.5 * parameters.get("geometry.axle_distance", defaults["geometry.axle_distance"])
    return [half_bogie + half_axle, half_bogie - half_axle, -half_bogie + half_axle, -half_bogie - half_axle]


def versions(fmu_path: Path) -> dict[str, str]:
    import fmpy
    import mcap

    from vehicle_fmu.build import source_hash

    out = {
        "railcosim": package_version(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy": np.__version__,
        "fmpy": fmpy.__version__,
        "mcap": getattr(mcap, "__version__", "unknown"),
        "vehicle_fmu": str(fmu_path),
        "vehicle_fmu_source_sha256": source_hash(3),
    }
    # SciPy computes only in the monolithic reference: named when this run used it (importing
    # it for its version string cost ~0.1 s of every run's start-up)
    if "scipy" in sys.modules:
        out["scipy"] = sys.modules["scipy"].__version__
    with contextlib.suppress(Exception):
        import zenoh

        out["eclipse-zenoh"] = getattr(zenoh, "__version__", "unknown")
    return out


def resolve_output(scenario: Scenario, options: RunOptions) -> Path:
    out = options.out or (
        Path(scenario.data["output"]["path"])
        if scenario.data["output"]["path"]
        else Path("recordings") / f"{scenario.name}.mcap"
    )
    return check_recording_path(out, options.force)


def check_recording_path(out: Path, force: bool, leftover_part: bool = True) -> Path:
    """A recording to be written: a .mcap file, not overwritten without --force, nor the `.part`
    a killed run left there (`leftover_part`: the only copy of that run's data)."""
    from orchestrator.checkpoint import checkpoint_path
    from orchestrator.recording.writer import part_path

    if out.suffix != ".mcap":
        raise CommandError(f"the recording must be a .mcap file, got {out}")
    if out.exists() and not force:
        raise CommandError(f"{out} exists; pass --force to overwrite it or --out to choose another file")
    part = part_path(out)
    if leftover_part and part.exists() and not force:
        checkpoint = checkpoint_path(out)
        resume = f" or `railcosim run --resume {checkpoint}`" if checkpoint.exists() else ""
        raise CommandError(
            f"{part} is what a killed run left (its only copy); keep it with `railcosim recover "
            f"{part}`{resume}, or pass --force to overwrite it or --out to choose another file"
        )
    return out


class _Progress:
    """Progress on stderr: on a terminal a bar redrawn at most 5 times a second; otherwise (a log
    file, a pipe) one line every `LINE_EVERY_S`, so a long redirected run shows it is alive."""

    LINE_EVERY_S = 5.0

    def __init__(self, total_steps: int, step_s: float, enabled: bool, terminal: bool) -> None:
        self.total, self.step_s, self.enabled, self.terminal = total_steps, step_s, enabled, terminal
        self.t0 = self.last = time.perf_counter()
        self.first = 0  # the step a resumed run starts at: its speed is of what it computes
        self.finished = False

    def update(self, done: int) -> None:
        if not self.enabled or self.finished:
            return
        now = time.perf_counter()
        if now - self.last < (0.2 if self.terminal else self.LINE_EVERY_S) and done < self.total:
            return
        self.last, self.finished = now, done >= self.total
        frac = done / self.total
        sim_s = done * self.step_s
        rtf = (done - self.first) * self.step_s / max(now - self.t0, 1e-9)
        if self.terminal:
            sys.stderr.write(
                f"\r[{'#' * int(30 * frac):<30}] {100 * frac:5.1f}%  {sim_s:7.2f} of "
                f"{self.total * self.step_s:.2f} s simulated  {rtf:6.1f}x real time"
                + ("\n" if self.finished else "")
            )
        else:
            sys.stderr.write(
                f"railcosim run: {100 * frac:.1f} % ({sim_s:.2f} of "
                f"{self.total * self.step_s:.2f} s simulated, {rtf:.1f}x real time)\n"
            )
        sys.stderr.flush()

    def step_finished(self, record: StepRecord) -> None:
        self.update(min(record.step + 1, self.total))

    def note(self, text: str) -> None:
        """A line of its own (what the run is doing before its first step)."""
        if self.enabled:
            sys.stderr.write(f"railcosim run: {text}\n")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.terminal and not self.finished:
            sys.stderr.write("\n")


@contextlib.contextmanager
def _contact_source(
    scenario: Scenario, options: RunOptions, track_config: dict[str, Any], run_id: str
) -> Iterator[Any]:
    """The track side: in-process model, an in-process service over Zenoh, or a remote one."""
    from track_service.physics.model import TrackModel

    if scenario.coupling == "monolithic" or options.transport == "direct":
        yield InProcessContact(TrackModel.from_config(track_config)), None
        return
    import zenoh

    from track_service.transport.client import TrackClient, TrackServiceError
    from track_service.transport.zenoh_config import ZenohConfigError, build_config, error_text, open_session

    timeout_s = scenario.run["service_timeout_s"]
    secure = None
    if options.secure is not None:
        from orchestrator.secure_run import secure_run

        secure = secure_run(
            options.secure, options.identity, options.connect, options.zenoh_config, options.service_identity
        )
    if options.connect or options.zenoh_config:
        try:
            config = (
                secure.config
                if secure is not None
                else build_config(
                    listen=None,
                    connect=list(options.connect) or None,
                    config_file=options.zenoh_config,
                    config_option="--zenoh-config",
                )
            )
        except ZenohConfigError as exc:
            raise CommandError(str(exc)) from None
        where = ", ".join(options.connect) or str(options.zenoh_config)
        try:
            opened = open_session(config)
        except zenoh.ZError as exc:  # e.g. nothing listens at a --connect endpoint
            raise CommandError(
                f"track service at {where}: cannot open a Zenoh session: {error_text(exc)}"
            ) from None
        with (
            opened as session,
            TrackClient(
                session,
                run_id,
                timeout_s,
                busy_wait=scenario.run["busy_wait"],
                identity=None if secure is None else secure.identity,
                expect_service=None if secure is None else secure.expect_service,
            ) as client,
        ):
            try:
                client.wait_until_alive(timeout_s)
                client.configure(track_config)
            except TrackServiceError as exc:
                raise CommandError(f"track service at {where}: {exc}") from None
            yield client, session
        return
    from track_service.transport.service import TrackService

    # one session shared by the service and the client: Zenoh delivers within it, no sockets
    config = build_config(listen=[], connect=[])
    with (
        open_session(config) as session,
        TrackService(session, [run_id]),
        TrackClient(session, run_id, timeout_s) as client,
    ):
        client.wait_until_alive(timeout_s)
        client.configure(track_config)
        yield client, session


class _Notifier:
    """Tells the run's observers of each finished step. `settle()` tells them of the pending
    step; the loop passes it to the next step as the work to do while that step's contact is
    computed (over Zenoh that hides it in the exchange's wait)."""

    def __init__(self, observers: Sequence[StepObserver], result: RunResult) -> None:
        self.pending: StepRecord | None = None  # the last step done, not yet told
        self._observers, self._result = tuple(observers), result

    def settle(self) -> None:
        rec, self.pending = self.pending, None
        if rec is None:
            return
        rec.complete()
        for observer in self._observers:
            observer.step_finished(rec)
        # record n is the state at t_n, told once step n is done; the last, at the end time,
        # comes after the last step
        self._result.steps_done = min(rec.step + 1, self._result.steps_planned)


def execute(options: RunOptions) -> RunResult:
    """Run a scenario; errors before the first step raise CommandError and write nothing."""
    every_s = options.checkpoint_every_s
    if every_s is not None and not (every_s > 0 and math.isfinite(every_s)):
        raise CommandError(
            f"--checkpoint-every must be a positive number of simulated seconds, got {every_s:g}"
        )
    stop = StopSignals()
    with stop.installed() if options.handle_signals else contextlib.nullcontext(stop):
        try:
            if options.resume is not None:
                resumed, recording, resume = _resume_point(options)
                return _run_scenario(resumed, options, recording, stop, resume)
            scenario, out = _prepare(options)
            return _run_scenario(scenario, options, out, stop, None)
        except KeyboardInterrupt as exc:  # before the first step: say which signal it was
            if stop.signum is None or isinstance(exc, Stopped):
                raise
            raise Stopped(stop.signum) from None


def _prepare(options: RunOptions) -> tuple[Scenario, Path | None]:
    if isinstance(options.scenario, Scenario):  # loaded already (the Python API)
        scenario = options.scenario
    else:
        try:
            scenario = load_scenario(options.scenario, options.overrides)
        except ScenarioError as exc:
            raise CommandError(f"scenario: {exc}") from None
    if options.secure is None and (options.identity or options.service_identity):
        flag = "--identity" if options.identity else "--service-identity"
        raise CommandError(f"{flag} needs --secure DIR")
    record = scenario.data["output"]["record"] if options.record is None else options.record
    if options.live_port is not None and not record:
        raise CommandError("--live serves what is recorded: it cannot be combined with --no-record")
    out = resolve_output(scenario, options) if record else None
    if out is not None:
        _check_size(scenario, out)
    if options.checkpoint_every_s is not None and out is None:
        raise CommandError("--checkpoint-every needs the recording: a checkpoint says how far it got")
    return scenario, out


def _resume_point(options: RunOptions) -> tuple[Scenario, Path, tuple[Checkpoint, Path]]:
    from orchestrator.checkpoint import resume_point

    assert options.resume is not None
    if (
        options.scenario is not None
        or options.overrides
        or options.out is not None
        or options.record is False
    ):
        raise CommandError(
            "--resume continues the run of its checkpoint, with that run's scenario and recording: "
            "drop SCENARIO, --set, --out and --no-record"
        )
    scenario, out, checkpoint, source = resume_point(options.resume)
    return scenario, out, (checkpoint, source)


def _check_size(scenario: Scenario, out: Path) -> None:
    """Refuse a recording larger than output.max_size_mb, or than the disk has room for."""
    import shutil

    from orchestrator.recording.writer import expected_size_bytes

    size_mb = expected_size_bytes(scenario.n_steps + 1) / 1e6
    limit_mb = scenario.data["output"]["max_size_mb"]
    if size_mb > limit_mb:
        raise CommandError(
            f"the recording would take ~{size_mb:,.0f} MB ({scenario.n_steps:,} steps), "
            f"more than output.max_size_mb = {limit_mb:g}; shorten run.track_length_m "
            "or raise the limit (--set output.max_size_mb=...)"
        )
    # the disk's room, for runs that could fill it (a small one fails to write, if at all, with
    # the writer's own error)
    where = next((d for d in (out.parent, *out.parent.parents) if d.exists()), Path("."))
    free_mb = shutil.disk_usage(where).free / 1e6
    if size_mb > max(free_mb, 10.0):
        raise CommandError(
            f"the recording would take ~{size_mb:,.0f} MB, and {where} has {free_mb:,.0f} MB free"
        )


def _run_scenario(
    scenario: Scenario,
    options: RunOptions,
    out: Path | None,
    stop: StopSignals,
    resume: tuple[Checkpoint, Path] | None,
) -> RunResult:
    from orchestrator import checkpoint as cp
    from orchestrator.cosim.interface_check import InterfaceError, require_vehicle_interface
    from orchestrator.recording import Recorder, RecordingError
    from orchestrator.recording.writer import expected_size_bytes, part_path
    from track_service.transport.client import ForgedReplyError, TrackServiceError, TrackServiceTimeout
    from vehicle_fmu.build import build_fmu, cache_dir, default_fmu_path
    from vehicle_fmu.modal import modal_analysis

    progress = _Progress(scenario.n_steps, scenario.step_ns * 1e-9, options.progress, sys.stderr.isatty())
    checkpoint = resume[0] if resume is not None else None
    every_s = options.checkpoint_every_s
    if every_s is None and checkpoint is not None:
        every_s = checkpoint.header["checkpoint_every_s"]  # a resumed run goes on taking them
    if (every_s is not None or checkpoint is not None) and scenario.coupling == "monolithic":
        raise CommandError("the monolithic reference takes no checkpoints (run.coupling=monolithic)")

    if scenario.vehicle_fmu:
        try:
            require_vehicle_interface(scenario.vehicle_fmu, scenario.coupling, scenario.vehicle_parameters)
        except InterfaceError as exc:
            raise CommandError(str(exc)) from None
        fmu_path = Path(scenario.vehicle_fmu)
    else:
        if not default_fmu_path(3).exists():
            progress.note(f"building the vehicle FMU from its C sources (once; cached in {cache_dir()}) …")
        fmu_path = build_fmu(3)
    params = scenario.vehicle_parameters
    run_id = options.run_id or f"{scenario.name}-{uuid.uuid4().hex[:8]}"
    if options.secure is not None:  # the orchestrator's name first: what the router's ACL allows
        from orchestrator.secure_run import secure_run_id

        run_id = secure_run_id(options, f"{scenario.name}-{uuid.uuid4().hex[:8]}")
    step_ns, n_steps = scenario.step_ns, scenario.n_steps
    track_config = scenario.track_config(wheelset_positions_m(params))
    started = time.perf_counter()

    try:
        loaded = VehicleFMU(fmu_path, instance_name=run_id)
    except VehicleFMUError as exc:  # e.g. a custom FMU's binary that will not load
        raise CommandError(f"vehicle FMU: {exc}") from None
    with loaded as fmu:
        if scenario.vehicle_fmu and (every_s is not None or checkpoint is not None):
            cp.require_serializable_state(fmu.model_description, fmu_path)
        try:
            fmu.set_parameters({**params, v.SUBSTEPS_NAME: scenario.run["substeps"]})
            M, C, K = fmu.matrices()
            gravity = float(fmu.get_float64(["gravity"])[0])
        except VehicleFMUError as exc:
            raise CommandError(f"vehicle FMU: {exc}") from None
        modal = modal_analysis(M, C, K).to_json()
        # (the client's reply reader and the co-simulation both need it)
        if scenario.coupling != "monolithic" and not native.library_path().exists():
            progress.note("compiling the orchestrator's master kernel (once) …")
        with _contact_source(scenario, options, track_config, run_id) as (source, session):
            sim, u0 = make_simulator(scenario, fmu, source, M, C, K, gravity, checkpoint)
            live = LiveStatePublisher(session, run_id) if session is not None else None
            stop.deferred = True  # from here a signal ends the run with its recording closed
            aside = None
            if resume is not None and out is not None:
                # the recording so far, out of the way of the one this run writes
                aside = out.with_name(out.name + ".resume-source")
                os.replace(resume[1], aside)
            try:
                recorder = (
                    Recorder(
                        out,
                        scenario=scenario.data,
                        modal=modal,
                        versions=versions(fmu_path),
                        wheelset_x_m=wheelset_positions_m(params),
                        live_port=options.live_port,
                        resume=None
                        if checkpoint is None or aside is None
                        else checkpoint.recording_resume(aside),
                    )
                    if out
                    else None
                )
            except RecordingError as exc:
                if aside is not None and resume is not None and out is not None:
                    # the killed run's file back where it was, the new one's start gone
                    part_path(out).unlink(missing_ok=True)
                    os.replace(aside, resume[1])
                    raise CommandError(str(exc).replace(str(aside), str(resume[1]))) from None
                raise CommandError(str(exc)) from None
            if aside is not None:
                aside.unlink()  # its messages up to the checkpoint are in the new .part, flushed
            elif out is not None:
                cp.checkpoint_path(out).unlink(missing_ok=True)  # an older run's, not this one's
            if out is not None:
                progress.note(f"recording to {out} (~{expected_size_bytes(n_steps + 1) / 1e6:.1f} MB)")
            result = RunResult(scenario, out, 0, n_steps, "completed")
            checkpointer = None
            if every_s is not None and out is not None:
                checkpointer = cp.Checkpointer(
                    cp.checkpoint_path(out),
                    every_s,
                    step_ns,
                    {
                        "scenario": scenario.data,
                        "source": scenario.source,
                        "recording": str(out),
                        "steps_planned": n_steps,
                        "step_ns": step_ns,
                    },
                )
                result.checkpoint = checkpointer.path
            peaks = PeakTracker(u0)
            observers: list[StepObserver] = [peaks]
            if live is not None:
                observers.append(live)
            if recorder is not None:
                observers.append(
                    RecordingObserver(
                        recorder,
                        scenario.run["start_position_m"],
                        scenario.speed_mps,
                        scenario.acceleration_mps2,
                    )
                )
            flange = flange_monitor(scenario)  # after the recorder: a derailing step is recorded
            if flange is not None and checkpoint is not None:  # its counts of the steps before
                flange = checkpoint.flange_monitor() or flange
            if flange is not None:
                observers.append(flange)
            book = _Notifier([*observers, progress, *options.observers], result)
            first = 0
            if checkpoint is not None:
                first = checkpoint.next_step
                peaks.restore(checkpoint.arrays["peak"], checkpoint.header["loss_steps"])
                book.pending = checkpoint.pending_record()
                result.steps_done, result.resumed_from_step = book.pending.step, first
                if checkpointer is not None:
                    checkpointer.resumed_at(checkpoint.header["recording_position"]["last_time_ns"])
                progress.first = first
                progress.note(f"resumed from {options.resume} at {cp.describe(checkpoint)}")
            loop_start, loop_cpu_start = time.perf_counter(), time.thread_time()
            try:
                for n in range(first, n_steps):
                    # step n − 1 is booked while the contact of step n is computed
                    book.pending = sim.step(n, meanwhile=book.settle)
                    stop.check()
                    if checkpointer and recorder and checkpointer.due(recorder.last_flush_ns):
                        checkpointer.take(n + 1, sim, u0, peaks, recorder, book.pending, flange)
                # the state at the end time, so the recording covers the whole run
                book.pending = sim.end_record(n_steps, meanwhile=book.settle)
                book.settle()
            except KeyboardInterrupt:
                result.status, result.message = describe_stop(stop.signum)
            except TrackServiceTimeout as exc:
                result.status, result.message = "service-timeout", str(exc)
            except ForgedReplyError as exc:  # secure mode: never completed on forged data
                result.status, result.message = "forged-reply", str(exc)
            except TrackServiceError as exc:
                result.status, result.message = "failed", f"track service: {exc}"
            except DivergenceError as exc:
                result.status, result.message = "diverged", str(exc)
            except DerailmentError as exc:
                result.status, result.message = "derailed", str(exc)
            except VehicleFMUError as exc:
                result.status, result.message = "diverged", f"vehicle FMU: {exc}"
            finally:
                try:
                    book.settle()  # a step finished before the run stopped is booked too
                except DerailmentError as exc:  # it derailed, and the next step stopped the run
                    result.status, result.message = "derailed", str(exc)
                progress.close()
                sim.close()
                if live is not None:
                    live.close()
                result.loop_s = time.perf_counter() - loop_start
                result.wall_s = time.perf_counter() - started
                result.peaks = peaks.peaks()
                result.contact_loss_s = peaks.loss_steps * step_ns * 1e-9
                result.service_restarts = getattr(source, "restarts", 0)
                if flange is not None:
                    result.flange = flange.summary()
                if recorder is not None:
                    result.indices = recorder.indices_summary()
                    result.recording_s = recorder.busy_s
                    recorder.close(summary=summary_dict(result))
                if checkpointer is not None and result.ok:
                    checkpointer.discard()  # the recording is complete: nothing to resume
                    result.checkpoint = None
                elif checkpointer is not None and not checkpointer.path.exists():
                    result.checkpoint = None
                result.cpu_s = time.thread_time() - loop_cpu_start
    return result


def initial_offset(parameters: dict[str, float]) -> np.ndarray:
    """A scenario's `initial.<dof>` displacements (25,): a run starts displaced by them from the
    static equilibrium (e.g. a wheelset's yaw, to kick its hunting: docs/stability.md)."""
    return _initial(parameters, "")


def initial_velocity(parameters: dict[str, float]) -> np.ndarray:
    """A scenario's `initial.<dof>_rate` velocities (25,): the FMU, the contact at t_0 and the
    monolithic reference all start from them."""
    return _initial(parameters, "_rate")


def _initial(parameters: dict[str, float], suffix: str) -> np.ndarray:
    return np.array([parameters.get(f"initial.{dof}{suffix}", 0.0) for dof in v.DOF_NAMES])


def make_simulator(
    scenario: Scenario,
    fmu: VehicleFMU,
    source: Any,
    M: np.ndarray,
    C: np.ndarray,
    K: np.ndarray,
    gravity_mps2: float,
    checkpoint: Checkpoint | None = None,
) -> tuple[Algorithm, np.ndarray]:
    """The stepping object of the scenario's coupling, initialised in static equilibrium (displaced
    by the scenario's `initial.<dof>` values) or, resumed, in the state of `checkpoint`; and that
    equilibrium."""
    from orchestrator.cosim.monolithic import MonolithicReference
    from track_service.transport.client import TrackServiceError

    def cosimulation() -> CoSimulation:
        run = scenario.run
        return CoSimulation(
            fmu, source, scenario.coupling, scenario.step_ns, run["iterations_max"], run["tolerance_N"]
        )

    if checkpoint is not None:
        resumed = cosimulation()
        resumed.restore(checkpoint.simulation_state(), checkpoint.next_step)
        return resumed, checkpoint.arrays["u0"]
    try:
        u0 = static_equilibrium(M, K, gravity_mps2, source)
    except (EquilibriumError, TrackServiceError) as exc:
        raise CommandError(f"static equilibrium: {exc}") from None
    if scenario.coupling == "monolithic":
        sim: Algorithm = MonolithicReference(
            M, C, K, gravity_mps2, source.model, scenario.step_ns, scenario.run["substeps"]
        )
    else:
        sim = cosimulation()
    params = scenario.vehicle_parameters
    sim.initialize(u0 + initial_offset(params), initial_velocity(params))
    return sim, u0


def summary_dict(result: RunResult) -> dict[str, Any]:
    return {
        "status": result.status,
        "message": result.message,
        "steps_done": result.steps_done,
        "steps_planned": result.steps_planned,
        "wall_s": result.wall_s,
        "loop_s": result.loop_s,
        "recording_s": result.recording_s,
        "peaks_from_equilibrium": result.peaks,
        "contact_loss_s": result.contact_loss_s,
        "indices": result.indices,
        "resumed_from_step": result.resumed_from_step,
        "service_restarts": result.service_restarts,
        "flange": result.flange,
    }


def _verdict(passed: bool | None) -> str:
    return {True: "within the limit", False: "EXCEEDS the limit", None: "not evaluated"}[passed]


def _number(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None else f"{x:.{digits}g}"


def _format_indices(ix: dict[str, Any]) -> list[str]:
    """The ride and safety indices of the recording, one line each."""
    if not ix:
        return []
    lines = ["ride comfort and running safety:"]
    sp = ix["sperling"]
    names = ("vertical", "vertical_bogie1", "vertical_bogie2", "lateral")
    channels = ", ".join(f"{c} {_number(sp[c]['max'])}" for c in names)
    over = [c for c in names if sp[c]["max"] is not None and sp[c]["max"] > sp["limit"]]
    verdict = f"{_verdict(False)}: {', '.join(over)}" if over else _verdict(sp["passed"])
    lines.append(
        f"  Sperling W_z max ({sp['window_s']:g} s windows; limit {sp['limit']:g}): {channels} — {verdict}"
    )
    na = ix["nadal"]
    lines.append(
        f"  Nadal Y/Q max {_number(na['max'])} against {na['limit']:.3f} "
        f"({na['flange_angle_deg']:g}°, μ {na['friction']:g}): {_verdict(na['passed'])}"
    )
    wu = ix["wheel_unloading"]
    lines.append(
        f"  wheel unloading ΔQ/Q max {_number(wu['max'])} against {wu['limit']:g}: {_verdict(wu['passed'])}"
    )
    pr = ix["prudhomme"]
    worst = max((v for v in pr["max_abs_sum_y_N"].values() if v is not None), default=None)
    limit = min(v for v in pr["limit_N"].values() if v is not None) if worst is not None else None
    lines.append(
        f"  Prud'homme ΣY max {_number(None if worst is None else abs(worst) / 1e3)} kN against "
        f"{_number(None if limit is None else limit / 1e3)} kN: {_verdict(pr['passed'])}"
    )
    return lines


def format_summary(result: RunResult) -> str:
    s = result.scenario
    sim_s = result.steps_done * s.step_ns * 1e-9
    resumed_s = (result.resumed_from_step or 0) * s.step_ns * 1e-9  # what this process did not do
    lines = [
        f"{s.name}: {s.run['speed_kmh']:g}"
        + (f" → {s.final_speed_mps * MPS_TO_KMH:.1f}" if s.acceleration_mps2 != 0.0 else "")
        + f" km/h over {s.run['track_length_m']:g} m, "
        f"coupling {s.coupling}, H = {s.run['communication_step_s'] * 1e3:g} ms "
        f"x {s.run['substeps']} substeps",
        f"{result.status}: {result.steps_done} of {result.steps_planned} steps "
        f"({sim_s:.3f} s simulated) in {result.wall_s:.2f} s wall "
        f"({(sim_s - resumed_s) / max(result.wall_s, 1e-9):.1f}x real time)",
    ]
    if result.message:
        lines.append(result.message)
    if result.resumed_from_step is not None:
        at_s = result.resumed_from_step * s.step_ns * 1e-9
        lines.append(
            f"resumed from its checkpoint at step {result.resumed_from_step} ({at_s:.3f} s simulated)"
        )
    if result.service_restarts:
        lines.append(f"the track service restarted {result.service_restarts} time(s); the run went on")
    lines.append("peak response from static equilibrium:")
    for body in BODIES:
        dofs = result.peaks.get(body, {})
        parts = []
        for dof, value in dofs.items():
            unit, scale = ("mrad", 1e3) if dof in ("roll", "pitch", "yaw") else ("mm", 1e3)
            parts.append(f"{dof} {value * scale:.3f} {unit}")
        lines.append(f"  {body:<10} " + ", ".join(parts))
    lines.append(f"contact loss: {result.contact_loss_s:.3f} s (any wheel)")
    lines += format_flange(result.flange)
    lines += _format_indices(result.indices)
    if result.recording is not None:
        lines.append(f"recording: {result.recording}")
    if result.checkpoint is not None:
        lines.append(f"checkpoint: {result.checkpoint} (go on: railcosim run --resume {result.checkpoint})")
    return "\n".join(lines)
