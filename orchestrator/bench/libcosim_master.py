"""The same co-simulation with libcosim (PyPI `libcosimpy`, the `bench` extra) as the master.

libcosim steps the FMI 2.0 build of the vehicle FMU; our contact is evaluated in the loop and
set through libcosim's override manipulator, so both masters see the same inputs. Used by
`railcosim bench` to compare speed and to check that the trajectories are identical.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.cosim.coupling import InProcessContact, check_state, pack_inputs, wheelset_kinematics
from orchestrator.cosim.equilibrium import static_equilibrium
from orchestrator.recording import Recorder
from orchestrator.run import versions, wheelset_positions_m
from orchestrator.scenario import load_scenario
from vehicle_fmu import variables as v


def run_libcosim(scenario_name: str, overrides: Sequence[str], out: Path) -> dict[str, Any]:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    from track_service.physics.model import TrackModel
    from vehicle_fmu.build import build_fmu
    from vehicle_fmu.modal import fmu_matrices, modal_analysis

    log_output_level(CosimLogLevel.WARNING)
    scenario = load_scenario(scenario_name, overrides)
    if scenario.coupling != "newmark":
        raise ValueError("the libcosim row runs the newmark coupling")
    t0 = time.perf_counter()
    params = scenario.vehicle_parameters
    if any(name.startswith("initial.") for name in params):
        raise ValueError("the libcosim row starts at rest in static equilibrium: no initial.<dof> values")
    M, C, K = fmu_matrices(params)  # FMI 2 has no arrays: the FMI 3 build of the same code
    gravity = params.get("gravity", 9.81)
    model = TrackModel.from_config(scenario.track_config(wheelset_positions_m(params)))
    source = InProcessContact(model)
    u0 = static_equilibrium(M, K, gravity, source)

    fmu2 = build_fmu(2)
    execution = CosimExecution.from_step_size(scenario.step_ns)
    slave = execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmu2), instance_name="vehicle"))
    for i, name in enumerate(v.PARAMETER_NAMES):
        value = params.get(name)
        if name.startswith("initial.") and not name.endswith("_rate"):  # the rates stay 0
            value = float(u0[v.DOF_NAMES.index(name[len("initial.") :])])
        if value is not None:
            execution.real_initial_value(slave, v.VR_PARAM_BASE + i, float(value))
    execution.integer_initial_value(slave, v.VR_SUBSTEPS, int(scenario.run["substeps"]))
    inputs = np.zeros(v.N_INPUTS)
    first = source.contact(0, 0, 0, u0[v.WHEELSET_DOF_SLICE].reshape(4, 4), np.zeros((4, 4)))
    pack_inputs(inputs, first, jacobians=True)
    input_vrs = list(range(v.VR_INPUT_BASE, v.VR_INPUT_BASE + v.N_INPUTS))
    output_vrs = list(range(v.VR_OUTPUT_BASE, v.VR_OUTPUT_BASE + v.N_OUTPUTS))
    for vr, value in zip(input_vrs, inputs, strict=True):
        execution.real_initial_value(slave, vr, float(value))
    override = CosimManipulator.create_override()
    execution.add_manipulator(override)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)

    modal = modal_analysis(M, C, K).to_json()
    # libcosim initialises the FMU on its first step: the state at t_0 is the equilibrium
    outputs = np.concatenate([u0, np.zeros(v.N_DOF), initial_acceleration(M, K, u0, gravity, first)])
    loop_start = time.perf_counter()
    with Recorder(
        out,
        scenario=scenario.data,
        modal=modal,
        versions=versions(fmu2),
        wheelset_x_m=wheelset_positions_m(params),
    ) as recorder:
        for n in range(scenario.n_steps):
            t_ns = n * scenario.step_ns
            check_state(outputs, n, t_ns, "newmark")
            disp, vel = wheelset_kinematics(outputs)
            contact = source.contact(n, t_ns, t_ns + scenario.step_ns, disp, vel)
            recorder.record_step(n, t_ns, outputs, contact, {})
            pack_inputs(inputs, contact, jacobians=True)
            override.slave_real_values(slave, input_vrs, inputs.tolist())
            execution.step(1)
            outputs = np.array(observer.last_real_values(slave, output_vrs))
        # the state at the end time, as a run records it
        t_ns = scenario.n_steps * scenario.step_ns
        disp, vel = wheelset_kinematics(outputs)
        recorder.record_step(
            scenario.n_steps,
            t_ns,
            outputs,
            source.contact(scenario.n_steps, t_ns, t_ns + scenario.step_ns, disp, vel),
            {},
        )
    loop_s = time.perf_counter() - loop_start
    return {
        "wall_s": time.perf_counter() - t0,
        "steps": scenario.n_steps,
        "sim_s": scenario.n_steps * scenario.step_ns * 1e-9,
        "us_per_exchange": loop_s / scenario.n_steps * 1e6,
    }


def initial_acceleration(
    M: np.ndarray, K: np.ndarray, u0: np.ndarray, gravity: float, contact: Any
) -> np.ndarray:
    """The FMU's accelerations at initialisation: gravity, suspension and contact at u0, at rest."""
    from orchestrator.cosim.equilibrium import generalized_contact, gravity_force

    return np.linalg.solve(M, gravity_force(M, gravity) + generalized_contact(contact) - K @ u0)
