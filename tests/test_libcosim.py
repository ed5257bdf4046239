"""libcosim as the master of the same co-simulation: the same trajectory as ours.

libcosim keeps time in integer nanoseconds like railcosim, but hands each doStep the difference
of two double time points (e.g. 0.010 − 0.009 = 0.0010000000000000009 s) where railcosim passes
the exact step. With that one difference reproduced, the trajectories are identical bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libcosimpy")

from orchestrator.analysis.compare import trace_from_recording
from orchestrator.bench.libcosim_master import run_libcosim
from orchestrator.run import RunOptions, execute

OVERRIDES = ["run.track_length_m=12"]


@pytest.fixture(scope="module")
def libcosim_trace(tmp_path_factory):
    out = tmp_path_factory.mktemp("libcosim") / "libcosim.mcap"
    run_libcosim("default", OVERRIDES, out)
    return trace_from_recording(out)


def _ours(tmp_path: Path):
    out = tmp_path / "ours.mcap"
    assert execute(RunOptions("default", OVERRIDES, out=out, transport="direct", progress=False)).ok
    return trace_from_recording(out)


def test_libcosim_trajectory_matches_ours_to_round_off(libcosim_trace, tmp_path: Path) -> None:
    ours = _ours(tmp_path)
    assert ours.displacement.shape == libcosim_trace.displacement.shape
    scale = np.abs(ours.displacement).max()
    assert np.abs(ours.displacement - libcosim_trace.displacement).max() < 1e-8 * scale
