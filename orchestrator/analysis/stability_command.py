"""`railcosim stability`: linear critical speed of the vehicle on tangent track (docs/stability.md)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.analysis.modal_command import json_safe
from orchestrator.analysis.ramp import RampCriticalSpeed, RampError, format_ramp, ramp_from_recording
from orchestrator.analysis.stability import (
    DEFAULT_SPEEDS_KMH,
    Eigen,
    SpeedPoint,
    StabilityAnalysis,
    Vehicle,
    harmonic_response,
    linearise,
)
from orchestrator.errors import CommandError
from orchestrator.recording.reader import RecordingFormatError, read_json_metadata
from orchestrator.scenario import KMH_TO_MPS, MPS_TO_KMH, ScenarioError, load_scenario, validate
from track_service.physics.parameters import ContactParameters
from vehicle_fmu.modal import dominant_dofs, fmu_matrices
from vehicle_fmu.runtime import VehicleFMUError
from vehicle_fmu.variables import DOF_NAMES, N_WHEELSETS, PARAMETERS

GRAVITY_DEFAULT = next(p.default for p in PARAMETERS if p.name == "gravity")


def parse_speeds_kmh(text: str) -> list[float]:
    """`START:STOP:STEP` (inclusive) or a comma list, in km/h; every speed > 0, ascending."""
    try:
        if ":" in text:
            start, stop, step = (float(x) for x in text.split(":"))
            if not step > 0:
                raise ValueError
            speeds = list(np.arange(start, stop + step * 1e-9, step))
        else:
            speeds = [float(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--speeds expects START:STOP:STEP or a comma list in km/h, got '{text}'") from None
    if len(speeds) < 1 or not all(s > 0 and math.isfinite(s) for s in speeds):
        raise ValueError(f"--speeds: every speed must be a positive number of km/h, got '{text}'")
    return sorted(float(s) for s in speeds)


def mode_shape(mode: Eigen, M: np.ndarray) -> dict[str, object]:
    """Per wheelset: lateral amplitude (relative to the largest), its phase, yaw per lateral
    displacement ψ/y (1/m) and the yaw's phase lead over y; the DOFs carrying 80 % of Σ m|x|²."""
    wheelsets = []
    ys = [mode.shape[DOF_NAMES.index(f"wheelset{w + 1}.y")] for w in range(N_WHEELSETS)]
    y_max = max(abs(y) for y in ys)
    reference = ys[int(np.argmax([abs(y) for y in ys]))]
    for w, y in enumerate(ys):
        yaw = mode.shape[DOF_NAMES.index(f"wheelset{w + 1}.yaw")]
        wheelsets.append(
            {
                "wheelset": w + 1,
                "y_relative": abs(y) / y_max,
                "y_phase_deg": math.degrees(np.angle(y / reference)),
                "yaw_per_y_per_m": abs(yaw) / abs(y) if abs(y) > 0 else float("inf"),
                "yaw_lead_over_y_deg": math.degrees(np.angle(yaw / y)) if abs(y) > 0 else float("nan"),
            }
        )
    dominant = dominant_dofs(np.abs(mode.shape)[:, None], np.diag(M))
    return {"dominant_dofs": dominant, "wheelsets": wheelsets}


def _point_json(p: SpeedPoint) -> dict[str, object]:
    m = p.least_damped
    return {
        "speed_kmh": p.speed_mps * MPS_TO_KMH,
        "omega_radps": m.omega_radps,
        "frequency_Hz": m.frequency_Hz,
        "zeta": m.zeta,
        "wavelength_m": p.wavelength_m,
    }


def analyse(
    analysis: StabilityAnalysis, speeds_kmh: Sequence[float], M: np.ndarray
) -> tuple[list[SpeedPoint], dict[str, object]]:
    scan = [analysis.at(s * KMH_TO_MPS) for s in speeds_kmh]
    contact = analysis.contact
    profile = contact.profile
    out: dict[str, object] = {
        "profile": None if profile is None else profile.as_mapping(),
        "conicity": contact.conicity,
        "contact_angle_rad": contact.contact_angle_rad,
        "klingel_wavelength_m": contact.klingel_wavelength_m(),
        "normal_force_N": scan[0].linearisation.normal_force_N,
        "scan": [_point_json(p) for p in scan],
        "lowest_speed_mode": mode_shape(scan[0].least_damped, M),
    }
    critical = analysis.critical_speed_mps(scan)
    if critical is None:
        out["critical_speed_kmh"] = None
        out["critical"] = None
    else:
        point = analysis.at(critical)
        out["critical_speed_kmh"] = critical * MPS_TO_KMH
        out["critical"] = {**_point_json(point), "mode": mode_shape(point.least_damped, M)}
    return scan, out


def harmonic_wavelength_m(track: dict[str, Any], contact: ContactParameters, scenario: str) -> float:
    """The one wavelength of a scenario's harmonic track (a hunting input without one runs at
    Klingel's); a clear error for a stochastic track, several wavelengths or none."""
    wavelengths = set()
    for kind, items in track.items():
        if kind == "lead_in_m":
            continue
        if kind == "stochastic":
            raise CommandError(
                f"--response needs a harmonic track; scenario '{scenario}' has a stochastic one"
            )
        for table in [items] if isinstance(items, dict) else items:
            wavelengths.add(float(table.get("wavelength_m", contact.klingel_wavelength_m())))
    if len(wavelengths) != 1:
        found = ", ".join(f"{w:g} m" for w in sorted(wavelengths)) or "none"
        raise CommandError(
            f"--response needs a track harmonic at one wavelength; scenario '{scenario}' has: {found}"
        )
    return wavelengths.pop()


def response(
    analysis: StabilityAnalysis, track: dict[str, Any], speed_mps: float, wavelength_m: float
) -> dict[str, object]:
    """Steady amplitudes of every wheelset's y and yaw under the scenario's harmonic track."""
    from orchestrator.run import wheelset_positions_m
    from track_service.physics.irregularities import from_config
    from track_service.physics.model import TrackModel

    contact, vehicle = analysis.contact, analysis.vehicle
    model = TrackModel(from_config(track, contact), contact, speed_mps, wheelset_positions_m({}))
    omega = 2.0 * math.pi * speed_mps / wavelength_m
    u, rail = harmonic_response(vehicle, linearise(vehicle, contact, speed_mps), model, omega)
    wheelsets = []
    for w in range(N_WHEELSETS):
        y, yaw = DOF_NAMES.index(f"wheelset{w + 1}.y"), DOF_NAMES.index(f"wheelset{w + 1}.yaw")
        wheelsets.append(
            {
                "wheelset": w + 1,
                "y_mm": abs(u[y]) * 1e3,
                "yaw_mrad": abs(u[yaw]) * 1e3,
                "rail_y_mm": abs(rail[y]) * 1e3,
            }
        )
    zeta = analysis.at(speed_mps).least_damped.zeta
    return {
        "speed_kmh": speed_mps * MPS_TO_KMH,
        "wavelength_m": wavelength_m,
        "omega_radps": omega,
        "zeta": zeta,  # of the least damped lateral mode: ≤ 0 means no steady response exists
        "wheelsets": wheelsets if zeta > 0.0 else None,
    }


def _table(result: dict[str, Any]) -> str:
    lam = result["conicity"]
    profile = result.get("profile")
    tread = (
        f"Conical tread λ = {lam:.6g} (contact angle {result['contact_angle_rad']:.5f} rad), "
        f"Klingel's wavelength {result['klingel_wavelength_m']:.3f} m"
        if profile is None
        else f"Profiles {profile['wheel']} on {profile['rail']} {profile['inclination']} "
        f"(two-point contact from the geometry table, linearised at centred running)"
    )
    lines = [
        f"{tread}, normal force of a wheel {result['normal_force_N'] / 1e3:.2f} kN",
        "least damped lateral mode against speed:",
        f"{'V km/h':>8} {'ω rad/s':>9} {'f Hz':>7} {'ζ':>8} {'V/f m':>8}",
    ]
    for p in result["scan"]:
        lines.append(
            f"{p['speed_kmh']:8.1f} {p['omega_radps']:9.3f} {p['frequency_Hz']:7.3f} "
            f"{p['zeta']:8.4f} {p['wavelength_m']:8.3f}"
        )
    if "response" in result:
        r = result["response"]
        lines.append(
            f"steady response to the scenario's track ({r['wavelength_m']:g} m at {r['speed_kmh']:g} km/h, "
            f"{r['omega_radps']:.3f} rad/s), linearised:"
        )
        if r["zeta"] <= 0.0:
            lines.append(
                f"  none: at {r['speed_kmh']:g} km/h the vehicle is unstable (ζ = {r['zeta']:.4f}), its "
                "motion grows instead (until the flanges, not modelled yet, bound it)"
            )
        for w in r["wheelsets"] if r["zeta"] > 0.0 else []:
            lines.append(
                f"  wheelset{w['wheelset']}: y {w['y_mm']:.2f} mm, yaw {w['yaw_mrad']:.3f} mrad "
                f"(rail alignment {w['rail_y_mm']:.2f} mm)"
            )
    crit = result["critical"]
    if crit is None:
        zetas = [p["zeta"] for p in result["scan"]]
        if max(zetas) <= 0.0:
            lines.append(
                f"no linear critical speed in this range: unstable at every speed, already at "
                f"{result['scan'][0]['speed_kmh']:g} km/h"
            )
        elif min(zetas) > 0.0:
            lines.append("no linear critical speed in this range: the least damped lateral mode stays damped")
        else:  # damped again above an unstable band
            lines.append("no damped-to-unstable crossing in this range")
        return "\n".join(lines)
    assert isinstance(crit, dict)
    lines.append(
        f"linear critical speed {result['critical_speed_kmh']:.2f} km/h: ω = {crit['omega_radps']:.3f} "
        f"rad/s ({crit['frequency_Hz']:.3f} Hz), wavelength {crit['wavelength_m']:.3f} m"
    )
    mode = crit["mode"]
    lines.append("  mode shape, dominant DOFs: " + ", ".join(mode["dominant_dofs"]))
    for w in mode["wheelsets"]:
        lines.append(
            f"  wheelset{w['wheelset']}: |y| {w['y_relative']:.3f}, phase {w['y_phase_deg']:7.1f}°; "
            f"|ψ|/|y| {w['yaw_per_y_per_m']:.4f} 1/m, ψ leads y by {w['yaw_lead_over_y_deg']:6.1f}°"
        )
    return "\n".join(lines)


def plot(results: list[tuple[list[SpeedPoint], dict[str, object]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_z, ax_f) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    for scan, result in results:
        v = [p.speed_mps * MPS_TO_KMH for p in scan]
        label = f"λ = {result['conicity']:.4g}"
        ax_z.plot(v, [p.least_damped.zeta for p in scan], marker=".", label=label)
        ax_f.plot(v, [p.least_damped.frequency_Hz for p in scan], marker=".", label=label)
        if result["critical_speed_kmh"] is not None:
            ax_z.axvline(float(result["critical_speed_kmh"]), ls=":", color=ax_z.lines[-1].get_color())  # type: ignore[arg-type]
    ax_z.axhline(0.0, color="k", lw=0.8)
    ax_z.set_ylabel("ζ, least damped lateral mode")
    ax_f.set_ylabel("its frequency f, Hz")
    ax_f.set_xlabel("speed, km/h")
    ax_z.legend()
    ax_z.grid(True, alpha=0.3)
    ax_f.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_stability(
    scenario_name: str | None,
    conicities: Sequence[float],
    speeds_kmh: Sequence[float] | None,
    plot_path: Path | None,
    as_json: bool,
    with_response: bool = False,
    ramp_path: Path | None = None,
) -> int:
    ramp, recorded = (None, None) if ramp_path is None else _ramp(ramp_path)
    try:
        if recorded is not None and scenario_name is None:  # the recorded run's own vehicle and contact
            scenario = validate(recorded["scenario"], str(ramp_path))
        else:
            scenario = load_scenario(scenario_name)
    except ScenarioError as exc:
        raise CommandError(f"scenario: {exc}") from None
    if plot_path is not None and plot_path.suffix.lower() != ".png":
        raise CommandError(f"--plot writes a PNG file: give a name ending in .png, got {plot_path}")
    params = scenario.vehicle_parameters
    try:
        M, C, K = fmu_matrices(params, scenario.vehicle_fmu or None)
    except VehicleFMUError as exc:
        raise CommandError(f"vehicle FMU: {exc}") from None
    vehicle = Vehicle(M, C, K, params.get("gravity", GRAVITY_DEFAULT))
    base = ContactParameters.from_mapping(scenario.data["contact"])
    if conicities and base.profile is not None:
        raise CommandError(
            f"--conicity applies to the conical tread; scenario '{scenario.name}' runs on profiles "
            '(set contact.profile="conical" to analyse a cone)'
        )
    try:
        contacts = [base] + [replace(base, conicity=lam) for lam in conicities if lam != base.conicity]
    except ValueError as exc:  # the contact's own bounds, named by its validation
        raise CommandError(f"--conicity: {exc}") from None
    speeds = list(speeds_kmh or DEFAULT_SPEEDS_KMH)
    analyses = [StabilityAnalysis(vehicle, c) for c in contacts]
    try:
        results = [analyse(a, speeds, M) for a in analyses]
    except RuntimeError as exc:  # no equilibrium on the rails, or no lateral mode to follow
        raise CommandError(str(exc)) from None
    if with_response:
        track = scenario.data["track"]
        for a, (_, result) in zip(analyses, results, strict=True):
            # (a hunting input without a wavelength runs at the analysed conicity's Klingel's)
            wavelength = harmonic_wavelength_m(track, a.contact, scenario.name)
            result["response"] = response(a, track, scenario.speed_mps, wavelength)
    if plot_path is not None:
        plot(results, plot_path)
    if as_json:
        tread = "conical" if base.profile is None else "profile"
        doc: dict[str, Any] = {"scenario": scenario.name, "tread": tread, "results": [r for _, r in results]}
        if ramp is not None:
            doc["ramp"] = ramp.as_dict()
        print(json.dumps(json_safe(doc), indent=2, allow_nan=False))
        return 0
    print(
        f"Linear stability of the vehicle of scenario '{scenario.name}' on perfect tangent track "
        "(centred running, Kalker's linear creep at the static load, gravitational stiffness):"
    )
    for _, result in results:
        print()
        print(_table(result))
    if plot_path is not None:
        print(f"\nplot: {plot_path}")
    if ramp is not None:
        linear = results[0][1]["critical_speed_kmh"]
        print(f"\n{ramp_path}: " + format_ramp(ramp, linear if isinstance(linear, float) else None))
    return 0


def _ramp(path: Path) -> tuple[RampCriticalSpeed, dict[str, Any]]:
    """The speed-ramp critical speed of a recorded run (orchestrator/analysis/ramp.py), and the
    recording's metadata (read once)."""
    if not path.is_file():
        raise CommandError(f"--ramp: no such recording: {path}")
    try:
        metadata = read_json_metadata(path)
        return ramp_from_recording(path, metadata=metadata), metadata
    except (RampError, RecordingFormatError) as exc:
        raise CommandError(f"--ramp: {exc}") from None
