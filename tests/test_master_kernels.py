"""The master's compiled per-step kernels (orchestrator/native_step.py, master_kernels.c) give the
Python code's results bit for bit: the whole coupled trajectory (FMI 3 and FMI 2 builds, newmark
and explicit), the interface residuals, and the reply read (tests/test_protocol.py checks the
reader's acceptance against the full decoder for both readers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orchestrator import native, native_step
from orchestrator.coupling import CoSimulation, InProcessContact
from orchestrator.equilibrium import static_equilibrium
from orchestrator.run import wheelset_positions_m
from orchestrator.scenario import load_scenario
from track_service.model import TrackModel
from track_service.result import ARRAY_FIELDS
from vehicle_fmu.runtime import VehicleFMU

pytestmark = pytest.mark.skipif(not native_step.available(),
                                reason=f"master kernels not built: {native.status()}")

STEPS = 120  # 1.2 s: through the lead-in onto the irregularity, both contact states seen


def _trajectory(fmu_path: Path, matrices, scheme: str, native_kernels: bool, step_s: float = 0.01):
    scenario = load_scenario("mode1-lateral", [f"run.communication_step_s={step_s}",
                                               "run.substeps=20"])
    M, _, K = matrices
    with VehicleFMU(fmu_path) as fmu:
        fmu.set_parameters({"substeps": scenario.run["substeps"]})
        gravity = float(fmu.get_float64(["gravity"])[0])
        model = TrackModel.from_config(scenario.track_config(wheelset_positions_m({})))
        source = InProcessContact(model)
        sim = CoSimulation(fmu, source, scheme, scenario.step_ns, native=native_kernels)
        assert (sim._native is not None) == native_kernels
        sim.initialize(static_equilibrium(M, K, gravity, source))
        return [sim.step(n).complete() for n in range(STEPS)]


def _assert_identical(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.outputs.tobytes() == y.outputs.tobytes(), f"state differs at step {x.step}"
        for name in ARRAY_FIELDS:
            assert getattr(x.contact, name).tobytes() == getattr(y.contact, name).tobytes(), name
        assert x.cosim["interface_residual"] == y.cosim["interface_residual"], x.step


@pytest.mark.parametrize("scheme", ["newmark", "explicit"])
def test_compiled_step_gives_the_python_trajectory_bit_for_bit(fmu3_path: Path, vehicle_matrices,
                                                              scheme: str) -> None:
    step_s = 0.01 if scheme == "newmark" else 0.001  # the explicit master is stable only at short H
    compiled = _trajectory(fmu3_path, vehicle_matrices, scheme, True, step_s)
    python = _trajectory(fmu3_path, vehicle_matrices, scheme, False, step_s)
    _assert_identical(compiled, python)
    residuals = [r.cosim["interface_residual"] for r in compiled[1:]]
    assert max(residuals) > 0.0  # a real prediction was compared, not a constant
    lateral = np.array([r.outputs[10] for r in compiled])  # wheelset1.y: the alignment moved it
    assert np.ptp(lateral) > 1e-5


def test_compiled_step_drives_the_fmi2_build_as_the_python_code_does(fmu2_path: Path,
                                                                    vehicle_matrices) -> None:
    _assert_identical(_trajectory(fmu2_path, vehicle_matrices, "newmark", True),
                      _trajectory(fmu2_path, vehicle_matrices, "newmark", False))


def test_native_false_runs_the_python_code_and_iterative_keeps_it(fmu3_path: Path) -> None:
    with VehicleFMU(fmu3_path) as fmu:
        model = TrackModel.from_config(load_scenario("default").track_config(wheelset_positions_m({})))
        assert CoSimulation(fmu, InProcessContact(model), "newmark", 10_000_000, native=False)._native is None
        assert CoSimulation(fmu, InProcessContact(model), "iterative", 10_000_000)._native is None


def test_a_big_endian_machine_runs_the_python_reply_read(monkeypatch: pytest.MonkeyPatch) -> None:
    # the compiled reader copies the wire's little-endian doubles as they are: only where native
    # doubles are little-endian; elsewhere the whole master runs its Python code
    monkeypatch.setattr("sys.byteorder", "big")
    assert not native_step.available()
    with pytest.raises(RuntimeError, match="big-endian"):
        native_step.NativeReplyReader("run")


def test_an_fmu_error_in_the_compiled_step_raises_with_the_fmus_message(fmu3_path: Path) -> None:
    from track_service.result import BUFFER_SIZE, FIELD_SLICES
    from vehicle_fmu.runtime import VehicleFMUError

    with VehicleFMU(fmu3_path) as fmu:
        fmu.initialize()
        step = native_step.NativeStep(fmu, jacobians=True, step_s=1e-3)
        contact = np.zeros(BUFFER_SIZE)
        contact[FIELD_SLICES["generalized_force"].start + 4 + 1] = np.nan  # wheelset2 force_y
        start = fmu.outputs().copy()
        with pytest.raises(VehicleFMUError, match=r"doStep at t = 0 s failed: .*wheelset2\.force_y"):
            step.step(contact, start, np.zeros((2, 4, 4)), 0)


def test_a_recording_takes_the_contact_values_as_it_takes_their_contact_result() -> None:
    from orchestrator.recording.writer import contact_buffer
    from track_service.result import ContactValues

    model = TrackModel.from_config(load_scenario("default").track_config(wheelset_positions_m({})))
    offset, rate = model.rail_motion(0.3)
    q = offset + model.static_relative_displacement()
    q[2, 0] += 1e-3  # wheelset 3 lifted: both contact states
    values = ContactValues.of(model.evaluate(4, 0.3, 0.31, q, rate))
    fresh = ContactValues(values.step, values.time_s, values.end_time_s, values.values.copy(),
                          values.in_contact.copy())  # as the reply reader makes them
    from_values = contact_buffer(fresh).copy()
    assert from_values.tobytes() == contact_buffer(fresh.result()).tobytes()
    assert not fresh.in_contact.all() and fresh.in_contact.any()


@pytest.mark.integration
def test_a_run_over_zenoh_records_the_same_messages_with_and_without_the_kernels(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    from orchestrator.run import RunOptions, execute

    def messages(path: Path) -> list[tuple[str, int, bytes]]:
        with open(path, "rb") as f:
            return [(c.topic, m.log_time, m.data)
                    for _, c, m in make_reader(f).iter_messages(log_time_order=False)
                    if c.topic != "/cosim/step"]  # durations differ from run to run

    overrides = ["run.track_length_m=4"]
    compiled = execute(RunOptions("default", overrides, out=tmp_path / "c.mcap", progress=False))
    with native.python_only():
        python = execute(RunOptions("default", overrides, out=tmp_path / "p.mcap", progress=False))
    assert compiled.ok and python.ok and compiled.steps_done == python.steps_done > 20
    got, want = messages(tmp_path / "c.mcap"), messages(tmp_path / "p.mcap")
    assert len(got) == len(want) and got == want
