"""Check that a vehicle FMU named by a scenario has the built-in FMU's interface."""

from __future__ import annotations

from pathlib import Path

from fmpy import read_model_description

from vehicle_fmu import variables as v


class InterfaceError(ValueError):
    """The FMU lacks variables the orchestrator needs, or has them with the wrong kind."""


def expected_variables(fmi_version: int) -> dict[str, tuple[str, str]]:
    """name -> (causality, type) that the orchestrator relies on."""
    real = "Float64" if fmi_version == 3 else "Real"
    integer = "Int32" if fmi_version == 3 else "Integer"
    expected = {name: ("input", real) for name in v.INPUT_NAMES}
    expected.update({name: ("output", real) for name in v.OUTPUT_NAMES})
    expected.update({p.name: ("parameter", real) for p in v.PARAMETERS})
    expected[v.SUBSTEPS_NAME] = ("parameter", integer)
    if fmi_version == 3:
        for name in ("M", "C", "K"):
            expected[name] = ("calculatedParameter", real)
    return expected


def check_vehicle_fmu(path: str | Path) -> list[str]:
    """Problems that keep `path` from standing in for the built-in vehicle FMU (empty: fine)."""
    md = read_model_description(str(path))
    if md.coSimulation is None:
        return ["the FMU does not support co-simulation"]
    version = 3 if md.fmiVersion.startswith("3") else 2
    found = {var.name: var for var in md.modelVariables}
    missing, wrong = [], []
    for name, (causality, kind) in expected_variables(version).items():
        var = found.get(name)
        if var is None:
            missing.append(name)
        elif var.causality != causality or var.type != kind:
            wrong.append(f"{name}: is {var.causality} {var.type}, expected {causality} {kind}")
        elif name in ("M", "C", "K") and [d.start for d in var.dimensions] not in (
                [str(v.N_DOF)] * 2, [v.N_DOF] * 2):
            wrong.append(f"{name}: must be a {v.N_DOF}x{v.N_DOF} array")
    problems = []
    if missing:
        shown = ", ".join(missing[:12]) + (f", … ({len(missing)} in all)" if len(missing) > 12 else "")
        problems.append(f"missing variables: {shown}")
    problems += [f"wrong kind: {w}" for w in wrong]
    if not md.coSimulation.canGetAndSetFMUstate:
        problems.append("cannot get and set its FMU state (needed by the iterative coupling)")
    return problems


def require_vehicle_interface(path: str | Path) -> None:
    problems = check_vehicle_fmu(path)
    if problems:
        raise InterfaceError(f"{path} does not have the vehicle FMU's interface:\n  - "
                             + "\n  - ".join(problems))
