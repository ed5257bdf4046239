"""`railcosim run`: recordings, equilibrium, bad scenarios, and runs that stop early."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from orchestrator.errors import CommandError
from orchestrator.recording import read_json_metadata, read_recording
from orchestrator.run import RunOptions, execute
from orchestrator.scenario import ScenarioError, load_scenario, packaged_scenarios
from track_service.launch import free_port

TOPICS = (
    {f"/vehicle/{b}" for b in ("carbody", "bogie1", "bogie2")}
    | {f"/vehicle/wheelset{w}" for w in range(1, 5)}
    | {f"/contact/wheelset{w}" for w in range(1, 5)}
    | {f"/track/wheelset{w}" for w in range(1, 5)}
    | {"/cosim/step", "/indices", "/tf", "/scene"}
)


def _read(path: Path) -> tuple[dict[str, list[int]], dict[str, dict[str, np.ndarray]], dict]:
    """Log times by topic (file order), the CDR topics' fields (read_recording), the metadata."""
    times: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for _, channel, message in reader.iter_messages(log_time_order=False):
            times.setdefault(channel.topic, []).append(message.log_time)
    assert summary is not None and summary.statistics.message_count == sum(map(len, times.values()))
    return times, read_recording(path), read_json_metadata(path)


@pytest.mark.integration
def test_run_over_in_process_zenoh_records_every_topic_every_step(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    result = execute(RunOptions("default", ["run.track_length_m=3"], out=out, progress=False))
    assert result.ok, result.message
    step_s = load_scenario("default").run["communication_step_s"]
    assert result.steps_done == result.steps_planned == math.ceil(3.0 / (59 / 3.6) / step_s)
    times, fields, metadata = _read(out)
    assert set(times) == TOPICS
    step_ns = load_scenario("default").step_ns
    for topic, logged in times.items():
        if topic == "/scene":  # constant: once per flush (1 s), the first with the first step
            assert logged[0] == 0 and len(logged) <= math.ceil(result.steps_done * step_s) + 1
            continue
        # every step's state at its start, and the state at the end time
        assert logged == [n * step_ns for n in range(result.steps_done + 1)], topic
    assert fields["/cosim/step"]["iterations"][-1] == 0  # the end state: no doStep
    assert {"scenario", "modal", "versions", "summary", "indices"} <= set(metadata)
    summary = metadata["summary"]
    assert 0.0 < summary["loop_s"] <= summary["wall_s"]
    assert 0.0 < summary["recording_s"] < summary["loop_s"]
    assert not out.with_suffix(".mcap.part").exists()


def test_a_monolithic_run_is_recorded_like_a_cosimulation_and_agrees_with_it(tmp_path: Path) -> None:
    """`run.coupling=monolithic` through `railcosim run` (what `railcosim bench` compares against)."""
    from orchestrator.analysis.compare import relative_errors, trace_from_recording

    overrides = ["run.track_length_m=20"]
    mono = execute(
        RunOptions(
            "default",
            [*overrides, "run.coupling=monolithic"],
            out=tmp_path / "m.mcap",
            transport="direct",
            progress=False,
        )
    )
    cosim = execute(
        RunOptions("default", overrides, out=tmp_path / "c.mcap", transport="direct", progress=False)
    )
    assert mono.ok and cosim.ok, (mono.message, cosim.message)
    assert mono.steps_done == cosim.steps_done == mono.steps_planned
    times, _, _ = _read(tmp_path / "m.mcap")
    assert set(times) == TOPICS
    errors = relative_errors(
        trace_from_recording(tmp_path / "c.mcap"), trace_from_recording(tmp_path / "m.mcap")
    )
    assert 0.0 < max(errors.values()) < 1e-2  # the coupling error, as railcosim bench reports it


def test_no_irregularity_keeps_the_vehicle_in_equilibrium(tmp_path: Path) -> None:
    scenario = tmp_path / "flat.toml"
    scenario.write_text('name = "flat"\n[run]\nspeed_kmh = 80.0\ntrack_length_m = 10.0\n')
    out = tmp_path / "flat.mcap"
    result = execute(RunOptions(str(scenario), out=out, transport="direct", progress=False))
    assert result.ok
    _, fields, _ = _read(out)
    worst = 0.0
    for topic in (t for t in TOPICS if t.startswith("/vehicle/")):
        worst = max(
            worst, *(float(np.abs(v).max()) for k, v in fields[topic].items() if k.endswith("_accel"))
        )
    assert worst < 1e-6


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("run.speed_kmh=-10", "run.speed_kmh"),
        ("run.speeed_kmh=10", "run.speeed_kmh"),
        ('run.coupling="implicitish"', "run.coupling"),
        ('run.track_length_m="long"', "run.track_length_m"),
        ("track.vertical.wavelength_m=-1", "track.vertical.wavelength_m"),
        ("track.verticle.amplitude_m=0.01", "track.verticle"),
        ("contact.friction_coefficient=-0.3", "contact.friction_coefficient"),
        ('vehicle.parameters."carbody.mass"=1.0', "carbody.mass"),
        ("run.communication_step_s=1.5e-10", "run.communication_step_s"),
    ],
)
def test_bad_scenario_values_are_named(override: str, named: str) -> None:
    with pytest.raises(ScenarioError, match=named.replace(".", r"\.")):
        load_scenario("default", [override])


def test_bad_scenario_writes_nothing_and_exits_2(tmp_path: Path) -> None:
    out = tmp_path / "never.mcap"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            "default",
            "--out",
            str(out),
            "--set",
            "run.coupling=sideways",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "run.coupling" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists() and not list(tmp_path.iterdir())


def test_existing_recording_is_not_overwritten_without_force(tmp_path: Path) -> None:
    out = tmp_path / "keep.mcap"
    out.write_bytes(b"precious")
    with pytest.raises(CommandError, match="--force"):
        execute(RunOptions("default", ["run.track_length_m=1"], out=out, progress=False))
    assert out.read_bytes() == b"precious"


def test_every_packaged_scenario_loads() -> None:
    names = packaged_scenarios()
    expected = {
        "default",
        "mode1-lateral",
        "mode2-bounce",
        "mode3-pitch",
        "mode4-bogie-roll",
        "mode5-yaw",
        "mode6-roll",
        "mode7-bogie-pitch",
    }
    assert expected <= set(names)
    assert any(name.startswith("stochastic") for name in names)
    for name in names:
        scenario = load_scenario(name)
        # stability-ramp needs 2000 m to fall from 170 to 120 km/h slowly (docs/stability.md)
        assert scenario.run["track_length_m"] == (2000.0 if name == "stability-ramp" else 300.0)
    assert load_scenario("mode2-bounce").run["speed_kmh"] == 59.0
    assert load_scenario("mode4-bogie-roll").data["track"]["vertical"]["lag_deg"] == 180.0


def test_diverging_run_stops_with_a_valid_recording(tmp_path: Path) -> None:
    out = tmp_path / "diverge.mcap"
    result = execute(
        RunOptions(
            "default",
            [
                "run.coupling=explicit",
                "run.communication_step_s=0.005",
                "run.substeps=25",
                "run.track_length_m=30",
            ],
            out=out,
            transport="direct",
            progress=False,
        )
    )
    assert result.status == "diverged" and not result.ok
    assert 0 < result.steps_done < result.steps_planned
    assert "diverged" in result.message and "communication_step_s" in result.message
    times, _, metadata = _read(out)
    assert len(times["/cosim/step"]) == result.steps_done  # the step that diverged is not recorded
    assert metadata["summary"]["status"] == "diverged"


@pytest.mark.integration
def test_run_stops_when_the_track_service_stops_answering(tmp_path: Path) -> None:
    from track_service.physics.model import TrackModel, warm_up
    from track_service.transport.service import TrackService
    from track_service.transport.zenoh_config import build_config, open_session

    stop_after, released = 150, threading.Event()

    class StallingModel:
        def __init__(self, config: dict) -> None:
            self.model = TrackModel.from_config(config)

        def evaluate(self, step, time_s, end_time_s, displacement, velocity):
            if step >= stop_after:
                released.wait(10.0)  # the service hangs: no reply
            return self.model.evaluate(step, time_s, end_time_s, displacement, velocity)

    # the service warms up only its own model's kernels; this one's first step would otherwise
    # load them from numba's cache (~1.4 s on this machine, measured) past the 1 s timeout when
    # no earlier test in the process did
    warm_up()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(build_config(listen=[endpoint], connect=[]))
    service = TrackService(session, None, model_factory=StallingModel)
    out = tmp_path / "stalled.mcap"
    try:
        t0 = time.monotonic()
        result = execute(
            RunOptions(
                "default",
                [
                    "run.track_length_m=10",
                    "run.service_timeout_s=1.0",
                    "run.communication_step_s=0.001",
                    "run.substeps=10",
                ],
                out=out,
                connect=[endpoint],
                progress=False,
            )
        )
        elapsed = time.monotonic() - t0
    finally:
        released.set()
        service.close()
        session.close()
    assert result.status == "service-timeout"
    assert "stopped answering" in result.message
    assert result.steps_done == stop_after
    assert elapsed < 30
    times, _, _ = _read(out)
    assert all(len(logged) == stop_after for topic, logged in times.items() if topic != "/scene")


@pytest.mark.integration
def test_ctrl_c_stops_the_run_and_keeps_the_recording(tmp_path: Path) -> None:
    out = tmp_path / "interrupted.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator", "run", "default", "--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    part = out.with_suffix(".mcap.part")
    deadline = time.monotonic() + 60
    while not (part.exists() and part.stat().st_size > 200_000) and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 1, stderr
    # the status line, not the file name (which says "interrupted" too); a Ctrl-C that landed in
    # the in-process service's callback once ended the run as "service-timeout" (orchestrator/stop.py)
    status = stdout.splitlines()[1]
    assert status.startswith("interrupted: "), stdout
    assert "interrupted by the user (Ctrl-C, SIGINT)" in stdout
    times, _, metadata = _read(out)
    steps = len(times["/cosim/step"])
    assert steps > 0 and all(len(logged) == steps for topic, logged in times.items() if topic != "/scene")
    assert steps == int(status.split()[1])
    assert metadata["summary"]["status"] == "interrupted"


def test_a_vehicle_fmu_without_the_interface_is_refused_with_what_is_missing(tmp_path: Path) -> None:
    fmu = tmp_path / "other.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr(
            "modelDescription.xml",
            """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="other" instantiationToken="{x}">
  <CoSimulation modelIdentifier="other"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
    <Float64 name="carbody.z" valueReference="1" causality="input" variability="continuous" start="0"/>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>""",
        )
    with pytest.raises(CommandError) as err:
        execute(
            RunOptions(
                "default",
                [f'vehicle.fmu="{fmu}"', "run.track_length_m=1"],
                out=tmp_path / "x.mcap",
                progress=False,
            )
        )
    text = str(err.value)
    assert "missing variables" in text and "wheelset1.force_z" in text
    assert "carbody.z: is input Float64, expected output Float64" in text
    assert not (tmp_path / "x.mcap").exists()


def test_another_fmu_with_the_interface_runs(tmp_path: Path, fmu3_path: Path) -> None:
    copy = tmp_path / "my_vehicle.fmu"
    copy.write_bytes(fmu3_path.read_bytes())
    result = execute(
        RunOptions(
            "default",
            [f'vehicle.fmu="{copy}"', "run.track_length_m=1"],
            out=tmp_path / "mine.mcap",
            transport="direct",
            progress=False,
        )
    )
    assert result.ok


def test_plugin_network_serves_exactly_the_direct_model(railcosim_network) -> None:
    from track_service.physics.model import TrackModel

    config = load_scenario("mode4-bogie-roll").track_config()
    client = railcosim_network.client("plugin-check", config)
    model = TrackModel.from_config(config)
    displacement = np.zeros((4, 4))
    displacement[:, 0] = -1e-4
    velocity = np.full((4, 4), 1e-3)
    remote = client.contact(0, 0, 1_000_000, displacement, velocity)
    direct = model.evaluate(0, 0.0, 1e-3, displacement, velocity)
    for name, value in direct.array_fields().items():
        np.testing.assert_array_equal(getattr(remote, name), value)


def _live_children() -> set[int]:
    """Live (not zombie) child processes of this process (forked ones have its command line)."""
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if int(ppid) == os.getpid() and state != "Z":
            pids.add(int(entry.name))
    return pids


@pytest.mark.integration
def test_a_run_failing_in_its_set_up_leaves_no_file_and_no_child_process(tmp_path: Path) -> None:
    # a set-up failure (here: no track service where --connect points) writes nothing — no
    # recording, no directory for it — and leaves no process behind
    port = free_port()  # nothing listens there once closed
    out = tmp_path / "new-dir" / "never.mcap"
    before = _live_children()
    with pytest.raises(CommandError, match="track service at"):
        execute(
            RunOptions(
                "default",
                ["run.service_timeout_s=0.5"],
                out=out,
                progress=False,
                connect=[f"tcp/127.0.0.1:{port}"],
            )
        )
    assert not list(tmp_path.iterdir())
    assert _live_children() - before == set()  # no recorder process left, forked or spawned


def test_a_users_observer_is_told_of_every_recorded_step(tmp_path: Path) -> None:
    """RunOptions(observers=[...]): the README's own-observer example, against the recording."""
    from orchestrator.cosim.coupling import StepRecord
    from vehicle_fmu.variables import OUTPUT_NAMES

    class CarbodyAcceleration:
        def __init__(self) -> None:
            self.steps: list[int] = []
            self.z_accel: list[float] = []

        def step_finished(self, record: StepRecord) -> None:
            self.steps.append(record.step)
            self.z_accel.append(float(record.outputs[OUTPUT_NAMES.index("carbody.z_accel")]))

    mine = CarbodyAcceleration()
    out = tmp_path / "watched.mcap"
    result = execute(
        RunOptions(
            "default", ["run.track_length_m=5"], out=out, transport="direct", progress=False, observers=[mine]
        )
    )
    assert result.ok
    assert mine.steps == list(range(result.steps_done + 1))  # every step and the end state
    np.testing.assert_array_equal(mine.z_accel, read_recording(out)["/vehicle/carbody"]["z_accel"])
