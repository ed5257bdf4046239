"""Shared fixtures: the vehicle FMUs are built once per session (and cached across sessions)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def fmu3_path() -> Path:
    from vehicle_fmu.build import build_fmu

    return build_fmu(3)


@pytest.fixture(scope="session")
def fmu2_path() -> Path:
    from vehicle_fmu.build import build_fmu

    return build_fmu(2)


@pytest.fixture(scope="session")
def vehicle_matrices(fmu3_path: Path):
    from vehicle_fmu.modal import fmu_matrices

    return fmu_matrices(fmu_path=str(fmu3_path))
