"""`railcosim sweep`: sweep files, a grid on a 2-worker Dask LocalCluster, failures, resume, and the
car body bounce resonance where the on-track frequency response puts it."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from orchestrator.errors import CommandError
from orchestrator.recording import read_json_metadata
from orchestrator.sweep.file import SweepError, load_sweep
from orchestrator.sweep.runner import SweepOptions, run_sweep
from vehicle_fmu.variables import DOF_NAMES

WORKERS = 2
# a short, coarse-stepped track: these tests are about the machinery, not the physics
QUICK_SET = """
[set]
"run.track_length_m" = 24.0
"run.communication_step_s" = 0.004
"run.substeps" = 8
"""
INDEX_COLUMNS = (
    "sperling.vertical.max",
    "sperling.lateral.max",
    "nadal.max",
    "wheel_unloading.max",
    "prudhomme.max_ratio",
    "indices.passed",
)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def read_table(path: Path) -> tuple[list[str], dict[str, dict[str, str]]]:
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        rows = {row["case"]: row for row in reader}
        return list(reader.fieldnames or []), rows


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """A 2-worker LocalCluster shared by the tests that pass --scheduler."""
    from distributed import LocalCluster

    from orchestrator.sweep.runner import LOCAL_CLUSTER_QUIET

    with LocalCluster(
        n_workers=WORKERS, threads_per_worker=1, processes=True, **LOCAL_CLUSTER_QUIET
    ) as cluster:
        yield cluster.scheduler_address


# --- the sweep file -------------------------------------------------------------------------


def test_sweep_file_keys_quoted_nested_and_product(tmp_path: Path) -> None:
    spec = load_sweep(
        str(
            write(
                tmp_path / "s.toml",
                """
scenario = "mode2-bounce"
[set]
'vehicle.parameters."carbody.m"' = 50000.0
[grid]
track.vertical.wavelength_m = [7.5, 10.0]
"run.speed_kmh" = [30, 40, 50]
""",
            )
        )
    )
    assert spec.name == "s" and spec.transport == "direct"
    assert list(spec.fixed) == ['vehicle.parameters."carbody.m"']
    assert list(spec.grid) == ["track.vertical.wavelength_m", "run.speed_kmh"]
    assert [c.id for c in spec.cases] == [f"case-{i:04d}" for i in range(6)]
    assert spec.cases[4].values == {"track.vertical.wavelength_m": 10.0, "run.speed_kmh": 40}
    assert spec.cases[4].overrides == (
        'vehicle.parameters."carbody.m"=50000.0',
        "track.vertical.wavelength_m=10.0",
        "run.speed_kmh=40",
    )


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ('scenario = "default"\nspeed = 3\n[grid]\n"run.speed_kmh" = [30]\n', "speed is not a known key"),
        ('scenario = "default"\n[grid]\n"run.speed_kmh" = []\n', "grid.run.speed_kmh"),
        ('scenario = "default"\n[grid]\n"run.speed_kmh" = 30\n', "grid.run.speed_kmh"),
        ('scenario = "default"\n', "grid is required"),
        ('scenario = "default"\ntransport = "udp"\n[grid]\n"run.speed_kmh" = [30]\n', "transport"),
        (
            'scenario = "default"\n[set]\n"output.path" = "x.mcap"\n[grid]\n"run.speed_kmh" = [30]\n',
            "set.output.path",
        ),
    ],
)
def test_invalid_sweep_file_names_the_key(tmp_path: Path, text: str, names: str) -> None:
    with pytest.raises(SweepError, match=names.replace(".", r"\.")):
        load_sweep(str(write(tmp_path / "bad.toml", text)))


@pytest.mark.parametrize(
    ("grid", "names"),
    [
        ('"run.speedd" = [30, 40]', "grid.run.speedd"),  # a key the scenario does not have
        ('"run.speed_kmh" = [30, 900]', "run.speed_kmh = 900"),  # a value it rejects
        ("'vehicle.parameters.\"carbody.mm\"' = [4e4]", "carbody.mm"),
    ],
)
def test_invalid_grid_fails_before_anything_runs(tmp_path: Path, grid: str, names: str) -> None:
    sweep = write(tmp_path / "bad.toml", f'scenario = "mode2-bounce"\n[grid]\n{grid}\n')
    out = tmp_path / "out"
    with pytest.raises(CommandError, match=names.replace(".", r"\.")):
        run_sweep(SweepOptions(str(sweep), out=out, log=io.StringIO()))
    assert not out.exists()  # nothing written, no cluster started


def test_packaged_sweep_loads_and_every_case_is_valid() -> None:
    from orchestrator.sweep.file import check_cases, packaged_sweeps

    assert "paper-speeds" in packaged_sweeps()
    spec = load_sweep("paper-speeds")
    speeds = spec.grid["run.speed_kmh"]
    assert min(speeds) == 10 and max(speeds) == 150
    assert 7.5 in spec.grid["track.vertical.wavelength_m"]
    assert len(check_cases(spec)) == len(spec.cases)


def test_resonance_peaks_ignore_wiggles_ends_and_unexcited_dofs() -> None:
    from orchestrator.sweep.lines import peaks

    speeds = np.arange(10.0, 80.0, 2.5)
    resonance = 1.0 / np.hypot(1 - (speeds / 32.0) ** 2, 0.15 * speeds / 32.0)  # one at 32 km/h
    assert [speeds[i] for i in peaks(resonance, floor=0.0)] == [32.5]
    wiggle = 1.0 + 0.002 * np.sin(speeds)  # a wheelset riding the rail: no resonance
    assert peaks(wiggle, floor=0.0) == []
    assert peaks(1e-7 * resonance, floor=1e-6) == []  # below the line's excited floor
    assert peaks(-speeds, floor=0.0) == []  # largest at the low-speed end: quasi-static


# --- running on Dask ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    """Speeds x 2 wavelengths on a short track, on a LocalCluster the sweep starts itself."""
    root = tmp_path_factory.mktemp("small")
    sweep = write(
        root / "small.toml",
        'scenario = "mode2-bounce"\n'
        + QUICK_SET
        + """
[grid]
"track.vertical.wavelength_m" = [7.5, 10.0]
"run.speed_kmh" = [40.0, 60.0, 80.0]
""",
    )
    log = io.StringIO()
    report = run_sweep(SweepOptions(str(sweep), out=root / "out", workers=WORKERS, log=log))
    assert report.ok and report.completed == 6 and report.workers == WORKERS
    return sweep, root / "out", log.getvalue()


@pytest.mark.slow
@pytest.mark.integration
def test_small_sweep_recordings_table_and_plots(small_sweep: tuple[Path, Path, str]) -> None:
    from mcap.reader import make_reader

    _, out, log = small_sweep
    header, rows = read_table(out / "results.csv")
    assert header[:5] == ["case", "status", "error", "track.vertical.wavelength_m", "run.speed_kmh"]
    for name in DOF_NAMES:
        assert f"{name}.amplitude" in header and f"{name}.peak" in header
    assert set(INDEX_COLUMNS) <= set(header)
    assert sorted(rows) == [f"case-{i:04d}" for i in range(6)]
    assert rows["case-0004"]["track.vertical.wavelength_m"] == "10.0"
    assert rows["case-0004"]["run.speed_kmh"] == "60.0"
    for case, row in rows.items():
        assert row["status"] == "completed" and row["error"] == ""
        # the vertical profile moves the car body and every wheelset follows the rail (10 mm)
        assert float(row["carbody.z.amplitude"]) > 1e-4
        assert float(row["wheelset1.z.amplitude"]) == pytest.approx(0.01, rel=0.05)
        assert float(row["carbody.z.peak"]) >= float(row["carbody.z.amplitude"]) * 0.99
        # the table says what the case's recording says (None: not evaluated, an empty cell)
        passed = read_json_metadata(out / f"{case}.mcap")["indices"]["passed"]
        assert row["indices.passed"] == ("" if passed is None else str(passed))
        with (out / f"{case}.mcap").open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count > 0
    for body in ("carbody", "bogie1", "wheelset1"):
        assert (out / f"amplitude-{body}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert log.count("completed in") == 6 and "6 completed" in log


@pytest.mark.slow
@pytest.mark.integration
def test_rerun_skips_done_cases(small_sweep: tuple[Path, Path, str], scheduler: str) -> None:
    sweep, out, _ = small_sweep
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")}
    log = io.StringIO()
    report = run_sweep(SweepOptions(str(sweep), out=out, scheduler=scheduler, log=log))
    assert report.skipped == 6 and report.completed == 6 and "[1/" not in log.getvalue()
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.mcap")} == before

    # a case whose recording is gone is run again, the others are not
    (out / "case-0002.mcap").unlink()
    log = io.StringIO()
    report = run_sweep(SweepOptions(str(sweep), out=out, scheduler=scheduler, log=log))
    assert report.skipped == 5 and report.completed == 6
    assert "[1/1] case-0002" in log.getvalue()
    _, rows = read_table(out / "results.csv")
    assert len(rows) == 6 and rows["case-0002"]["status"] == "completed"


@pytest.mark.slow
@pytest.mark.integration
def test_failing_case_is_reported_and_the_others_complete(
    tmp_path: Path, scheduler: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Explicit coupling at H = 5 ms diverges (the Hertz contact's ~1400 rad/s); over Zenoh."""
    from orchestrator.cli import main

    sweep = write(
        tmp_path / "fail.toml",
        """
scenario = "mode2-bounce"
transport = "zenoh"
[set]
"run.track_length_m" = 20.0
"run.communication_step_s" = 0.005
[grid]
"run.coupling" = ["newmark", "explicit"]
"run.speed_kmh" = [60.0, 80.0]
""",
    )
    code = main(["sweep", str(sweep), "--out", str(tmp_path / "out"), "--scheduler", scheduler])
    assert code == 1
    captured = capsys.readouterr()
    assert "2 completed" in captured.err and "2 failed" in captured.err
    _, rows = read_table(tmp_path / "out" / "results.csv")
    for row in rows.values():
        if row["run.coupling"] == "newmark":
            assert row["status"] == "completed" and row["error"] == ""
        else:
            assert row["status"] == "diverged" and "diverged" in row["error"]
            assert row["carbody.z.amplitude"] == ""


# --- physics: the bounce resonance of the car body on the track ------------------------------

WAVELENGTH_M = 7.5
AMPLITUDE_M = 0.001
SPACING_KMH = 1.0


def predicted_bounce(speeds_kmh: np.ndarray) -> np.ndarray:
    """|car body z| per metre of rail amplitude from the on-track frequency response."""
    from orchestrator.analysis.frequency_response import (
        harmonic_response,
        on_track_matrices,
        vertical_rail_input,
    )
    from orchestrator.run import wheelset_positions_m
    from vehicle_fmu.modal import fmu_matrices

    M, C, K = fmu_matrices({})
    rail = vertical_rail_input(WAVELENGTH_M, wheelset_positions_m({}))
    out = []
    for v_kmh in speeds_kmh:
        v_mps = v_kmh / 3.6
        K_total, C_total, k_block, c_block = on_track_matrices(M, C, K, 9.81, v_mps)
        omega = 2 * math.pi * v_mps / WAVELENGTH_M
        out.append(abs(harmonic_response(M, C_total, K_total, k_block, c_block, omega, rail)[0]))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.integration
def test_bounce_resonance_where_the_on_track_response_predicts(tmp_path: Path, scheduler: str) -> None:
    fine = np.arange(15.0, 60.0, 0.05)
    peak_kmh = float(fine[np.argmax(predicted_bounce(fine))])
    assert 28 < peak_kmh < 36  # on-track bounce ≈ 1.18 Hz, not the free vehicle's 59 km/h
    speeds = np.round(peak_kmh) + SPACING_KMH * np.arange(-4, 5)
    # ζ ≈ 0.074 at 7.42 rad/s: the transient decays as e^(-0.55 t); 180 m leaves > 12 s before
    # the last third (where amplitudes are measured) at every speed here, e^(-6.6) ≈ 0.1 %
    sweep = write(
        tmp_path / "bounce.toml",
        f"""
scenario = "mode2-bounce"
[set]
"track.vertical.amplitude_m" = {AMPLITUDE_M}
"track.vertical.wavelength_m" = {WAVELENGTH_M}
"run.track_length_m" = 180.0
"run.communication_step_s" = 0.004
"run.substeps" = 8
[grid]
"run.speed_kmh" = [{", ".join(f"{v:.1f}" for v in speeds)}]
""",
    )
    report = run_sweep(SweepOptions(str(sweep), out=tmp_path / "out", scheduler=scheduler, log=io.StringIO()))
    assert report.ok
    _, rows = read_table(tmp_path / "out" / "results.csv")
    by_speed = sorted((float(r["run.speed_kmh"]), float(r["carbody.z.amplitude"])) for r in rows.values())
    simulated = np.array([a for _, a in by_speed])
    sweep_peak_kmh = by_speed[int(np.argmax(simulated))][0]
    assert abs(sweep_peak_kmh - peak_kmh) <= SPACING_KMH
    np.testing.assert_allclose(simulated, AMPLITUDE_M * predicted_bounce(speeds), rtol=0.05)
    # the resonance table names the on-track car body bounce mode as the nearest one
    bounce = [r for r in report.resonances if r["dof"] == "carbody.z"]
    assert len(bounce) == 1 and bounce[0]["nearest_on-track_mode"] == "T1"
    assert abs(bounce[0]["nearest_on-track_speed_kmh"] - peak_kmh) < 1.0


def test_a_vehicle_fmu_in_a_sweep_file_is_relative_to_it(tmp_path: Path) -> None:
    folder = tmp_path / "study"
    folder.mkdir()
    spec = load_sweep(
        str(
            write(
                folder / "s.toml",
                """
scenario = "mode2-bounce"
[set]
vehicle.fmu = "fmus/mine.fmu"
[grid]
"run.speed_kmh" = [30, 40]
""",
            )
        )
    )
    assert spec.fixed["vehicle.fmu"] == str((folder / "fmus" / "mine.fmu").resolve())
