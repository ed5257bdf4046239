"""Equivalent conicity against the published reference: EN 15302:2008+A1:2010 (= UIC 519:2004),
Annex D's reference profiles, Annex E's Δr functions and conicity curves of the combinations E1–E9,
Annex F's tolerance Δ(tan γe) = ±min(0.05, 0.5 tan γe). Data: tests/data/en15302/ (digitised copies,
sources in the files' headers). Findings and numbers: docs/contact.md, "Equivalent conicity against
EN 15302 Annex E (2026-12-18)".

(a) Annex E's Δr(y) fed to our conicity function; (b) Annex D's profiles through our measured-profile
import and geometry, compared with Annex E's Δr and conicity; (c) whether wheel A / rail A are the
S1002 / 60E1 we generate."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli import main
from track_service.physics import profiles as pr
from track_service.physics import wheel_rail_geometry as wrg
from track_service.physics.conicity import equivalent_conicity_of_delta_r

MM = 1e-3
DATA = Path(__file__).parent / "data" / "en15302"
ROUNDING = 0.0005  # Annex E's values are printed to 3 decimals (mm, and tan γe)
GRID_MM = 0.1  # Annex E tabulates Δr every 0.1 mm: a jump lies somewhere between two samples
# The benchmark's conditions (criogenox/B_ECC README): gauge 1435.16 mm, 920 mm wheels; the wheel
# profiles' back face at −70 mm from the tread datum with back-to-back 1360 mm puts the datums at
# ±750 mm, the origin of rail A's frame (it is given in track coordinates, already inclined).
GAUGE_M = 1.43516
BACK_TO_BACK_M = 1.360
WHEEL_RADIUS_M = 0.46
SMALL_WHEEL_RADIUS_M = 0.459  # E5–E8: the left wheel 918 mm
# Left and right wheel profile, left wheel radius (the right one's is WHEEL_RADIUS_M) of every case
PROFILE_CASES = {
    "E1": ("A", "A", WHEEL_RADIUS_M),
    "E2": ("B", "B", WHEEL_RADIUS_M),
    "E3": ("H", "H", WHEEL_RADIUS_M),
    "E4": ("I", "I", WHEEL_RADIUS_M),
    "E5": ("A", "A", SMALL_WHEEL_RADIUS_M),
    "E6": ("B", "B", SMALL_WHEEL_RADIUS_M),
    "E7": ("H", "H", SMALL_WHEEL_RADIUS_M),
    "E8": ("I", "I", SMALL_WHEEL_RADIUS_M),
    "E9": ("B", "A", WHEEL_RADIUS_M),
}


def _by_case(name: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{case: (x, value)} of a 'case x value' file."""
    out: dict[str, tuple[list[float], list[float]]] = {}
    for line in (DATA / name).read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        case, x, v = line.split()
        xs, vs = out.setdefault(case, ([], []))
        xs.append(float(x))
        vs.append(float(v))
    return {k: (np.array(x), np.array(v)) for k, (x, v) in out.items()}


DELTA_R = _by_case("annex_e_delta_r.txt")  # the source's frame: y to the right, Δr = r_R − r_L (mm)
CONICITY = _by_case("annex_e_conicity.txt")
# Annex D's wheels: s (mm), then z of A, B, H, I (mm; the source's z is minus the radius increment)
WHEELS = np.loadtxt(DATA / "annex_d_wheels.txt")


def annex_f_tolerance(tan_gamma: np.ndarray | float) -> np.ndarray:
    return np.minimum(0.05, 0.5 * np.asarray(tan_gamma))


def _conicity_curve(
    conicity_at_m: Callable[[float], float], case: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(amplitudes mm, ours, reference) over Annex E's amplitudes as far as the motion stays in the
    tabulated Δr (the only ValueError accepted)."""
    amplitudes, reference = CONICITY[case]
    ours = []
    for a in amplitudes:
        try:
            ours.append(conicity_at_m(a * MM))
        except ValueError as exc:
            assert "the table" in str(exc)  # the motion leaves the tabulated Δr
            break
    n = len(ours)
    return amplitudes[:n], np.array(ours), reference[:n]


# --- (a) Annex E's Δr through our conicity function ----------------------------------------------


@pytest.mark.parametrize("case", sorted(DELTA_R))
def test_annex_e_delta_r_gives_annex_e_conicity_within_annex_f(case: str) -> None:
    y_mm, dr_mm = DELTA_R[case]
    amplitudes, ours, reference = _conicity_curve(
        lambda a: equivalent_conicity_of_delta_r(y_mm * MM, dr_mm * MM, a), case
    )
    # the motion stays in Annex E's ±6.8 mm up to at least 5 mm (E7, centred at −6.7 mm: 5.1 mm)
    assert amplitudes[-1] >= 5.0
    deviation = np.abs(ours - reference)
    assert np.all(deviation <= annex_f_tolerance(reference) + ROUNDING), (
        case,
        amplitudes[np.argmax(deviation)],
        deviation.max(),
    )
    # measured: at most 0.13 of the tolerance (E5 at 1.5 mm), ≤ 0.015 in the other cases
    assert np.all(deviation <= 0.15 * annex_f_tolerance(reference) + ROUNDING)
    # the mirrored convention (ours: y to the left, Δr = r_L − r_R) is the same motion
    mirrored = equivalent_conicity_of_delta_r(-y_mm[::-1] * MM, -dr_mm[::-1] * MM, amplitudes[0] * MM)
    assert mirrored == pytest.approx(ours[0], rel=1e-9)


def test_a_dead_band_has_zero_conicity_inside_it() -> None:
    # E4 (wheel I): Δr = 0 for |y| ≤ 1.7 mm; no restoring motion, Annex E gives 0 up to 1.7 mm
    y_mm, dr_mm = DELTA_R["E4"]
    assert equivalent_conicity_of_delta_r(y_mm * MM, dr_mm * MM, 1.6 * MM) == 0.0
    assert equivalent_conicity_of_delta_r(y_mm * MM, dr_mm * MM, 2.0 * MM) > 0.25


# --- (b) Annex D's profiles through our import and geometry ---------------------------------------


@pytest.fixture(scope="module")
def reference_wheels(tmp_path_factory: pytest.TempPathFactory) -> dict[str, pr.WheelProfile]:
    """Wheels A, B, H, I as a user would import them: two-column files in our frame (the source's z
    is minus the radius increment), read by wheel_from_file (back face at −70 mm)."""
    columns = WHEELS
    folder = tmp_path_factory.mktemp("annex_d")
    wheels = {}
    for k, name in enumerate("ABHI"):
        path = folder / f"wheel_{name}.txt"
        pr.write_two_columns(path, columns[:, 0] * MM, -columns[:, k + 1] * MM, f"EN 15302 wheel {name}")
        wheels[name] = pr.wheel_from_file(path)
    return wheels


@pytest.fixture(scope="module")
def rail_a() -> pr.RailProfile:
    return pr.rail_from_file(DATA / "annex_d_rail_a.txt")


@pytest.fixture(scope="module")
def reference_tables(
    reference_wheels: dict[str, pr.WheelProfile], rail_a: pr.RailProfile
) -> dict[str, wrg.ContactGeometryTable]:
    """Annex E's Δr is that of a level wheelset: with the roll solved our flange contact comes
    0.3 mm early (E1: Δr > 6 mm at 6.15 against 6.45 mm) and no gauge offset fixes tread and
    flange together (docs/contact.md). Rail A is already inclined: inclination 0."""
    return {
        case: wrg.contact_geometry(
            reference_wheels[left],
            rail_a,
            right_wheel=reference_wheels[right],
            nominal_radius_m=left_radius_m,
            right_nominal_radius_m=WHEEL_RADIUS_M,
            gauge_m=GAUGE_M,
            back_to_back_m=BACK_TO_BACK_M,
            inclination_rad=0.0,
            y_max_m=10e-3,
            roll=False,
        )
        for case, (left, right, left_radius_m) in PROFILE_CASES.items()
    }


def _ours_in_source_frame(table: wrg.ContactGeometryTable, y_mm: np.ndarray) -> np.ndarray:
    """Our Δr (y left, r_L − r_R) at the source's y (to the right, r_R − r_L), mm."""
    return -np.interp(-y_mm * MM, table.y_m, table.delta_r_m) / MM


@pytest.mark.parametrize("case", sorted(PROFILE_CASES))
def test_our_delta_r_from_annex_d_profiles_matches_annex_e(
    case: str, reference_tables: dict[str, wrg.ContactGeometryTable]
) -> None:
    """Tolerance: the Δr of a cone within Annex F's conicity band, |δΔr| ≤ 2|y − y0| min(0.05,
    0.5 tan γ) = min(0.1 |y − y0|, 0.5 |Δr|) (y0: Δr = 0), plus the printed rounding, anywhere within
    ±0.1 mm (a jump lies between two samples). Over |y| ≤ 6 mm: beyond, the flange roots sweep over
    rail A's gauge corner in conformal contact (κw + κr ≈ 4–8 1/m against 77 1/m of each R13), where
    the rigid contact point hops and Δr differs by up to 3.2 mm (E1 at 6.7 mm; docs/contact.md)."""
    y_mm, ref = DELTA_R[case]
    ours = _ours_in_source_frame(reference_tables[case], y_mm)
    y0 = float(np.interp(0.0, ref, y_mm))  # Δr is monotone through its zero in all nine cases
    tol = np.minimum(0.1 * np.abs(y_mm - y0), 0.5 * np.abs(ref)) + ROUNDING
    previous, following = np.r_[ref[0], ref[:-1]], np.r_[ref[1:], ref[-1]]
    low = np.minimum(np.minimum(previous, ref), following) - tol
    high = np.maximum(np.maximum(previous, ref), following) + tol
    tread = np.abs(y_mm) <= 6.0
    outside = tread & ((ours < low) | (ours > high))
    assert not np.any(outside), (case, y_mm[outside], ours[outside], ref[outside])
    # measured without the lateral allowance: ≤ 0.17 mm (E1, E9: the near-conformal tread of
    # wheel A over rail A's crown) away from wheel H's jump at 2.5 mm
    plain = np.abs(ours - ref)[tread & (np.abs(np.abs(y_mm) - 2.5) > GRID_MM)]
    assert plain.max() < 0.2


@pytest.mark.parametrize(
    "case",
    [
        "E1",
        "E2",
        pytest.param(
            "E3",
            marks=pytest.mark.xfail(
                strict=True,
                reason="wheel H: our jump onto the flange root at y = 2.475 mm, Annex E's at about 2.55 "
                "mm (between its 2.5 and 2.6 mm samples): tan γe 0.056 against 0.025 ± 0.0125 at 2.5 mm, "
                "0.129 against 0.075 ± 0.0375 at 2.6 mm; the flank 0.1 mm early as well: 0.384 against "
                "0.328 ± 0.05 at 6.8 mm (docs/contact.md)",
            ),
        ),
        "E4",
        "E5",
        "E6",
        "E7",
        "E8",
        "E9",
    ],
)
def test_our_conicity_from_annex_d_profiles_is_within_annex_f(
    case: str, reference_tables: dict[str, wrg.ContactGeometryTable]
) -> None:
    table = reference_tables[case]
    amplitudes, ours, reference = _conicity_curve(lambda a: wrg.equivalent_conicity(table, a), case)
    assert amplitudes[-1] == 7.5  # all of Annex E's amplitudes, 1–7.5 mm
    deviation = np.abs(ours - reference)
    assert np.all(deviation <= annex_f_tolerance(reference) + ROUNDING), (
        case,
        amplitudes[np.argmax(deviation / (annex_f_tolerance(reference) + ROUNDING))],
    )


@pytest.mark.parametrize("case", ["E1", "E5"])
def test_the_command_on_the_reference_files_as_a_user_runs_it(
    case: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """E1 and E5 (the 918 mm left wheel) end to end: `railcosim contact-geometry` on the two files
    (rail A already inclined)."""
    columns = WHEELS
    wheel = tmp_path / "wheel_A.txt"
    pr.write_two_columns(wheel, columns[:, 0] * MM, -columns[:, 1] * MM, "EN 15302 wheel A")
    argv = ["contact-geometry", "--wheel", str(wheel), "--rail", str(DATA / "annex_d_rail_a.txt")]
    argv += ["--inclination", "0", "--gauge-mm", "1435.16", "--no-roll", "--json"]
    argv += ["--wheel-radius-m", str(PROFILE_CASES[case][2]), "--right-wheel-radius-m", str(WHEEL_RADIUS_M)]
    assert main(argv) == 0
    rows = json.loads(capsys.readouterr().out)["equivalent_conicity"]
    amplitudes, reference = CONICITY[case]
    for row in rows[:7]:  # 1–7 mm
        ref = float(reference[np.argmin(np.abs(amplitudes - row["amplitude_mm"]))])
        assert abs(row["klingel"] - ref) <= float(annex_f_tolerance(ref)) + ROUNDING, row


# --- (c) are wheel A / rail A our S1002 / 60E1? ----------------------------------------------------


def test_wheel_a_has_the_s1002_flange_but_not_its_tread() -> None:
    """At Annex D's points (the source's z is minus the radius increment)."""
    s_mm, rise_mm = WHEELS[:, 0], -WHEELS[:, 1]
    flange = (s_mm >= -62.0) & (s_mm <= -42.0)  # S1002's R12 tip, R20 and 70° flank (sections G, F, E)
    tread = (s_mm >= -35.0) & (s_mm <= 60.0)
    ours, _, _ = pr.S1002_MM.derivatives(s_mm[flange | tread])
    dz_mm = np.abs(rise_mm[flange | tread] - ours)
    on_flange = flange[flange | tread]
    assert dz_mm[on_flange].max() < 1.5e-3  # measured 0.99 µm
    assert dz_mm[~on_flange].max() > 0.5  # measured 0.52 mm at s = −26.7 mm: wheel A is not S1002


def test_rail_a_is_60e1_inclined_1_in_20_not_1_in_40(rail_a: pr.RailProfile) -> None:
    """Both placed by their gauge points (14 mm below the top), the vertical distance over the head."""

    def placed(rail: pr.RailProfile, beta: float) -> tuple[np.ndarray, np.ndarray]:
        c = rail.curve
        y = c.x_m * math.cos(beta) - c.z_m * math.sin(beta)
        z = c.x_m * math.sin(beta) + c.z_m * math.cos(beta)
        z = z - z.max()
        gauge_side = (c.x_m < c.x_m[np.argmax(z)]) & (z >= -14 * MM)
        keep = np.r_[True, np.diff(y) > 0]
        return y[keep] - y[gauge_side].min(), z[keep]

    ya, za = placed(rail_a, 0.0)
    head = np.linspace(1 * MM, 65 * MM, 2000)  # from the gauge point to the field side
    rms = {}
    for n in (20, 40):
        y6, z6 = placed(pr.rail_60e1(), math.atan(1 / n))
        dz = np.interp(head, ya, za) - np.interp(head, y6, z6)
        rms[n] = float(np.sqrt(np.mean(dz**2)))
        if n == 20:
            assert np.abs(dz).max() < 0.12 * MM  # measured 0.109 mm at the gauge face, ≤ 0.05 beyond 2 mm
    assert rms[20] < 0.03 * MM  # measured 0.023 mm
    assert rms[40] > 0.4 * MM  # measured 0.44 mm


def test_e1_on_our_60e1_inclined_1_in_20_is_within_annex_f(
    reference_wheels: dict[str, pr.WheelProfile],
) -> None:
    """Rail A replaced by our generated 60E1, inclined 1:20 by our placement: E1 (wheel A) still
    meets Annex E (measured: at most 0.41 of the tolerance, 0.1888 against 0.188 at 3 mm). Cases
    with a contact jump on the tread (E2–E4) do not: 0.02–0.1 mm of rail shape move their jumps."""
    table = wrg.contact_geometry(
        reference_wheels["A"],
        pr.rail_60e1(),
        nominal_radius_m=WHEEL_RADIUS_M,
        gauge_m=GAUGE_M,
        back_to_back_m=BACK_TO_BACK_M,
        inclination_rad=math.atan(1 / 20),
        y_max_m=10e-3,
        roll=False,
    )
    amplitudes, ours, reference = _conicity_curve(lambda a: wrg.equivalent_conicity(table, a), "E1")
    assert amplitudes[-1] == 7.5
    assert np.all(np.abs(ours - reference) <= annex_f_tolerance(reference) + ROUNDING)
