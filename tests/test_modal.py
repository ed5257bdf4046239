"""Modal analysis from the FMU's matrices reproduces the paper's Tables 3 and 4."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

from vehicle_fmu.modal import PAPER_WAVELENGTHS_M, fmu_matrices, modal_analysis

# Table 3 as printed (ω_n, ω_d, f_n, f_d, T_n, T_d, ζ); "14,84" and "49,97" are printed with
# two decimals, so they are compared at that precision.
TABLE3 = [
    ("8.165", "8.138", "1.300", "1.295", "0.770", "0.772", "0.082"),
    ("13.923", "13.787", "2.216", "2.194", "0.451", "0.456", "0.139"),
    ("14.84", "14.676", "2.362", "2.336", "0.423", "0.428", "0.148"),
    ("15.896", "15.694", "2.530", "2.498", "0.395", "0.400", "0.159"),
    ("17.776", "17.493", "2.829", "2.784", "0.353", "0.359", "0.178"),
    ("18.365", "18.053", "2.923", "2.873", "0.342", "0.348", "0.184"),
    ("52.107", "44.474", "8.293", "7.078", "0.121", "0.141", "0.521"),
    ("53.057", "44.975", "8.444", "7.158", "0.118", "0.140", "0.531"),
    ("71.926", "49.97", "11.447", "7.953", "0.087", "0.126", "0.719"),
    ("80.018", "47.991", "12.735", "7.638", "0.079", "0.131", "0.800"),
]
TABLE4_KMH = [85, 59, 84, 67, 30, 78, 25, 64, 57, 55]
TABLE4_RD = [6.118, 3.632, 3.416, 3.185, 2.855, 2.765, 1.124, 1.111, 1.001, 1.042]
TABLE4_RV = [6.098, 3.597, 3.378, 3.145, 2.809, 2.717, 0.960, 0.942, 0.695, 0.625]
FIELDS = ("omega_n", "omega_d", "f_n", "f_d", "T_n", "T_d", "zeta")


def _printed(value: float, like: str) -> str:
    decimals = len(like.split(".")[1])
    return f"{value:.{decimals}f}"


@pytest.fixture(scope="module")
def free(vehicle_matrices):
    return modal_analysis(*vehicle_matrices)


def test_free_vehicle_has_five_rigid_body_modes_and_ten_distinct_frequencies(free) -> None:
    assert free.rigid_body_modes == 5
    assert len(free.modes) == 10
    assert [m.multiplicity for m in free.modes] == [4, 1, 1, 1, 4, 1, 2, 2, 2, 2]
    assert free.classical_damping


def test_table3_to_every_printed_digit(free, vehicle_matrices) -> None:
    mismatches = []
    for mode, row in zip(free.modes, TABLE3, strict=True):
        for name, printed in zip(FIELDS, row, strict=True):
            if _printed(getattr(mode, name), printed) != printed:
                mismatches.append((mode.n, name))
    # Two entries of the paper come from its own rounding chain, checked here for what they are:
    # f_n of mode 1 is 8.165/(2π) with ω_n rounded first (1.29951 -> 1.300; unrounded 1.29949);
    # ω_d of mode 8 belongs to the pair's other eigenvalue, 53.061 rad/s.
    assert mismatches == [(1, "f_n"), (8, "omega_d")]
    assert _printed(round(free.modes[0].omega_n, 3) / (2 * math.pi), "1.300") == "1.300"
    M, _, K = vehicle_matrices
    omega = np.sqrt(np.clip(scipy.linalg.eigh(K, M, eigvals_only=True), 0, None))
    pair = omega[(omega > 53.0) & (omega < 53.1)]
    assert [f"{w:.3f}" for w in pair] == ["53.057", "53.061"]
    zeta = 0.01 * pair[1]
    assert f"{pair[1] * math.sqrt(1 - zeta**2):.3f}" == "44.975"


def test_table4_critical_speeds_and_amplification(free) -> None:
    for mode, wavelength, kmh, rd, rv in zip(
        free.modes, PAPER_WAVELENGTHS_M, TABLE4_KMH, TABLE4_RD, TABLE4_RV, strict=True
    ):
        assert round(mode.critical_speed_kmh[f"{wavelength:g}"]) == kmh
        assert f"{mode.R_D_rounded_zeta:.3f}" == f"{rd:.3f}"
        assert f"{mode.R_V_rounded_zeta:.3f}" == f"{rv:.3f}"
    # the paper's rounding of ζ matters: mode 1 from the unrounded ζ = 0.08165
    assert f"{free.modes[0].R_D:.3f}" == "6.144"


def test_displacement_peak_flagged_where_zeta_exceeds_one_over_root_two(free) -> None:
    flagged = [m.n for m in free.modes if not m.displacement_peak]
    assert flagged == [9, 10]
    assert all(m.zeta > 1 / math.sqrt(2) for m in free.modes if m.n in flagged)


def test_dominant_dofs_name_the_bodies_the_paper_names(free) -> None:
    modes = {m.n: set(m.dominant_dofs) for m in free.modes}
    assert modes[1] == {f"wheelset{w}.y" for w in range(1, 5)}  # lateral of the wheelsets
    assert {"carbody.z"} <= modes[2]  # bounce
    assert "carbody.pitch" in modes[3]
    assert modes[5] == {f"wheelset{w}.yaw" for w in range(1, 5)}
    assert "carbody.roll" in modes[6]


def test_stiffness_proportional_damping_gives_zeta_proportional_to_omega(free) -> None:
    for m in free.modes:
        assert m.zeta == pytest.approx(0.01 * m.omega_n, rel=1e-9)


def test_changing_a_parameter_moves_the_wheelset_lateral_mode_as_k_over_m() -> None:
    M, C, K = fmu_matrices({"lateral_link.k": 2.4e5, "wheelset.m": 1900.0})
    result = modal_analysis(M, C, K)
    lateral = [m for m in result.modes if set(m.dominant_dofs) == {f"wheelset{w}.y" for w in range(1, 5)}]
    assert len(lateral) == 1 and lateral[0].multiplicity == 4
    assert lateral[0].omega_n == pytest.approx(math.sqrt(2.4e5 / 1900.0), rel=1e-12)


def test_heavier_car_body_lowers_its_bounce_frequency(free) -> None:
    M, C, K = fmu_matrices({"carbody.m": 2 * 49120.0})
    heavy = modal_analysis(M, C, K)
    bounce = next(m for m in heavy.modes if "carbody.z" in m.dominant_dofs)
    assert bounce.omega_n < free.modes[1].omega_n


def test_modal_json_command_prints_the_design_object() -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "modal",
            "--json",
            "--wavelength",
            "7.5",
            "--wavelength",
            "12",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    data = json.loads(out)
    assert data["rigid_body_modes"] == 5
    assert len(data["modes"]) == 10
    keys = {
        "n",
        "omega_n",
        "omega_d",
        "f_n",
        "f_d",
        "T_n",
        "T_d",
        "zeta",
        "multiplicity",
        "dominant_dofs",
        "R_D",
        "R_V",
        "critical_speed_kmh",
    }
    for mode in data["modes"]:
        assert keys <= set(mode)
        assert set(mode["critical_speed_kmh"]) == {"7.5", "12"}
        assert mode["critical_speed_kmh"]["12"] == pytest.approx(mode["omega_d"] * 12 / (2 * math.pi) * 3.6)


def test_modal_text_tables_look_like_the_paper() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "orchestrator", "modal"], capture_output=True, text=True, check=True
    ).stdout
    assert "Table 3" in out and "Table 4" in out
    assert "13.923" in out and "6.118" in out
    assert "5 rigid-body modes" in out
    assert "1/√2" in out


def test_modal_bad_parameter_is_a_clear_error() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "orchestrator", "modal", "--param", "secondary.k=-5"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "'secondary.k'" in proc.stderr and "Traceback" not in proc.stderr


def test_on_track_contact_removes_rigid_modes_and_sets_wheelset_bounce() -> None:
    from orchestrator.analysis.modal_command import on_track_stiffness, static_wheel_load_N
    from track_service.physics.hertz import linearised_normal_stiffness
    from track_service.physics.parameters import ContactParameters

    M, C, K = fmu_matrices()
    K_track, info = on_track_stiffness(M, K, 9.81)
    track = modal_analysis(M, C, K_track)
    assert track.rigid_body_modes == 0
    # the static load is an eighth of the vehicle's weight on each wheel
    assert static_wheel_load_N(M, 9.81) == pytest.approx((49120 + 2 * 11000 + 4 * 1500) * 9.81 / 8)
    k_hertz = linearised_normal_stiffness(info["static_wheel_load_N"], ContactParameters())
    # wheelset bounce: two Hertz springs and two primary springs against the wheelset mass
    bounce = next(
        m
        for m in track.modes
        if m.dominant_dofs[0].endswith(".z") and m.dominant_dofs[0].startswith("wheelset")
    )
    assert bounce.omega_n == pytest.approx(math.sqrt((2 * k_hertz + 2 * 1637275) / 1500), rel=2e-3)
    # car body bounce: secondary and primary stages in series under the car body (bogies light)
    series = 1 / (1 / (4 * 875655) + 1 / (8 * 1637275))
    body = track.modes[0]
    assert body.dominant_dofs == ["carbody.z"]
    assert body.omega_n == pytest.approx(math.sqrt(series / 49120), rel=0.02)


def test_modal_on_track_json_reports_both_analyses() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "orchestrator", "modal", "--json", "--on-track"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    data = json.loads(out)
    assert data["rigid_body_modes"] == 5 and data["on_track"]["rigid_body_modes"] == 0
    assert data["on_track"]["hertz_stiffness_N_per_m"] == pytest.approx(1.416e9, rel=0.01)


def test_the_numpy_eigensolver_agrees_with_scipys(vehicle_matrices) -> None:
    """modal_analysis solves K φ = λ M φ in numpy (no scipy.linalg import at a run's start-up):
    the eigenvalues of scipy.linalg.eigh to round-off, mass-normalised, free and on track."""
    from orchestrator.analysis.modal_command import on_track_stiffness
    from vehicle_fmu.modal import generalized_eigh

    M, _, K = vehicle_matrices
    K_track, _ = on_track_stiffness(M, K, 9.81)
    for stiffness in (K, K_track):
        want = scipy.linalg.eigh(stiffness, M, eigvals_only=True)
        got, phi = generalized_eigh(stiffness, M)
        scale = np.abs(want).max()
        assert np.abs(got - want).max() <= 1e-13 * scale
        elastic = want > 1e-9 * scale
        assert np.allclose(got[elastic], want[elastic], rtol=1e-10, atol=0)
        assert np.abs(phi.T @ M @ phi - np.eye(25)).max() < 1e-13
        assert np.abs(stiffness @ phi - M @ phi * got).max() < 1e-14 * np.abs(stiffness).max()
    with pytest.raises(np.linalg.LinAlgError):
        generalized_eigh(K, -M)
