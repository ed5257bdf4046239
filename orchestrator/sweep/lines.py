"""A sweep's results as response-against-speed lines, and the resonance peaks on them.

One line per combination of the grid values other than `run.speed_kmh` (e.g. per wavelength),
with the critical speeds of both modal analyses for the line's wavelength(s). A peak is a local
maximum of a DOF's amplitude along a line; it is set beside the nearest critical speed of the
modes whose dominant DOFs are that DOF.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orchestrator.scenario import Scenario
from orchestrator.sweep.file import SweepSpec, format_value
from orchestrator.sweep.modal import CriticalSpeed, critical_speeds, scenario_wavelengths_m

SPEED_KEY = "run.speed_kmh"
# the DOFs the plots and the resonance table show, per body (the front bogie and wheelset stand
# for their symmetric partners)
SHOWN_DOFS: dict[str, tuple[str, ...]] = {
    "carbody": ("z", "roll", "pitch"),
    "bogie1": ("z", "roll", "pitch"),
    "wheelset1": ("z", "y", "roll", "yaw"),
}
PEAK_SHARE = 0.1  # of the DOF's largest value, and of its own height above the valleys around it
EXCITED_FLOOR = 1e-9  # m or rad: a DOF whose response stays below this is not excited
# nor is a DOF whose response stays below this share of the line's largest one (m, rad taken as
# m per m): what the wavelength filters out (car body pitch at 7.5 m) is transient residue
NOT_EXCITED_SHARE = 1e-3


@dataclass
class Line:
    label: str
    speeds_kmh: np.ndarray
    amplitude: dict[str, np.ndarray]  # "carbody.z" -> per speed, NaN where the case failed
    wavelengths_m: list[float]
    critical: list[CriticalSpeed] = field(default_factory=list)


def _number(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def speed_lines(
    spec: SweepSpec, rows: Mapping[str, Mapping[str, str]], scenarios: Mapping[str, Scenario]
) -> list[Line]:
    """The lines of a sweep over `run.speed_kmh` (none when speed is not a grid key)."""
    if SPEED_KEY not in spec.grid:
        return []
    others = [k for k in spec.grid if k != SPEED_KEY]
    groups: dict[tuple[str, ...], list[Any]] = {}
    for case in spec.cases:
        groups.setdefault(tuple(format_value(case.values[k]) for k in others), []).append(case)
    dofs = [f"{body}.{dof}" for body, names in SHOWN_DOFS.items() for dof in names]
    lines = []
    for values, cases in groups.items():
        cases = sorted(cases, key=lambda c: float(c.values[SPEED_KEY]))
        done = [rows.get(c.id, {}) for c in cases]
        ok = [r.get("status") == "completed" for r in done]
        amplitude = {
            d: np.array(
                [
                    _number(r.get(f"{d}.amplitude")) if good else math.nan
                    for r, good in zip(done, ok, strict=True)
                ]
            )
            for d in dofs
        }
        scenario = scenarios[cases[0].id]
        wavelengths = scenario_wavelengths_m(scenario)
        label = (
            ", ".join(f"{k.rsplit('.', 1)[-1]} {v}" for k, v in zip(others, values, strict=True)) or spec.name
        )
        lines.append(
            Line(
                label,
                np.array([float(c.values[SPEED_KEY]) for c in cases]),
                amplitude,
                wavelengths,
                [cs for w in wavelengths for cs in critical_speeds(scenario, w)],
            )
        )
    return lines


def _fit_peak(x: np.ndarray, y: np.ndarray, i: int) -> float:
    """Vertex of the parabola through the three points around a grid maximum (in log y)."""
    ly = np.log(y[i - 1 : i + 2])
    coeffs = np.polyfit(x[i - 1 : i + 2], ly, 2)
    if coeffs[0] >= 0:
        return float(x[i])
    return float(np.clip(-coeffs[1] / (2 * coeffs[0]), x[i - 1], x[i + 1]))


def _prominence(y: np.ndarray, i: int) -> float:
    """How far y[i] stands above the higher of the two valleys that separate it from higher
    ground (or the ends of the range) on either side."""
    bases = []
    for step in (-1, 1):
        j, low = i, y[i]
        while 0 <= j + step < len(y) and y[j + step] <= y[i]:
            j += step
            low = min(low, y[j])
        bases.append(low)
    return float(y[i] - max(bases))


def peaks(y: np.ndarray, floor: float) -> list[int]:
    """Interior local maxima that are resonances: above `floor`, at least PEAK_SHARE of the
    largest, and standing PEAK_SHARE of their height above the valleys around them (an end of the
    range is no peak: at low speed the response tends to the rail's own, quasi-statically)."""
    top = float(np.max(y)) if len(y) else 0.0
    if top < max(floor, EXCITED_FLOOR):
        return []
    return [
        i
        for i in range(1, len(y) - 1)
        if y[i] > y[i - 1]
        and y[i] >= y[i + 1]
        and y[i] >= PEAK_SHARE * top
        and _prominence(y, i) >= PEAK_SHARE * y[i]
    ]


def _nearest(
    critical: Sequence[CriticalSpeed], analysis: str, body: str, dof: str, speed_kmh: float
) -> CriticalSpeed | None:
    candidates = [c for c in critical if c.analysis == analysis and c.concerns(body, dof)]
    return min(candidates, key=lambda c: abs(c.speed_kmh - speed_kmh), default=None)


def resonances(lines: Sequence[Line]) -> list[dict[str, Any]]:
    """Every peak of every shown DOF on every line, with the nearest critical speeds."""
    out = []
    for line in lines:
        scale = max(
            (float(np.nanmax(y)) for y in line.amplitude.values() if np.isfinite(y).any()), default=0.0
        )
        for name, y_all in line.amplitude.items():
            body, dof = name.split(".")
            good = np.isfinite(y_all)  # failed cases leave gaps; the peaks are sought across them
            x, y = line.speeds_kmh[good], y_all[good]
            for i in peaks(y, NOT_EXCITED_SHARE * scale):
                fit = _fit_peak(x, y, i)
                row: dict[str, Any] = {
                    "line": line.label,
                    "dof": name,
                    "peak_speed_kmh": float(x[i]),
                    "fitted_peak_speed_kmh": fit,
                    "amplitude": float(y[i]),
                }
                for analysis in ("on-track", "free"):
                    near = _nearest(line.critical, analysis, body, dof, fit)
                    row[f"nearest_{analysis}_mode"] = near.label if near else ""
                    row[f"nearest_{analysis}_speed_kmh"] = near.speed_kmh if near else ""
                out.append(row)
    return out


def format_resonances(rows: Sequence[Mapping[str, Any]]) -> str:
    if not rows:
        return ""
    lines = [
        "resonance peaks (local maxima of the amplitude against speed; T = on-track mode, "
        "F = free-vehicle mode, nearest critical speed of a mode with this dominant DOF):"
    ]
    for r in rows:
        unit = "mm" if r["dof"].endswith((".z", ".y")) else "mrad"
        near = "  ".join(
            f"{r[f'nearest_{a}_mode']} {r[f'nearest_{a}_speed_kmh']:.1f}"
            for a in ("on-track", "free")
            if r[f"nearest_{a}_mode"]
        )
        lines.append(
            f"  {r['line']:<24} {r['dof']:<16} {r['peak_speed_kmh']:6.1f} km/h "
            f"(fit {r['fitted_peak_speed_kmh']:6.1f})  {r['amplitude'] * 1e3:9.4f} {unit}"
            f"  {near}"
        )
    return "\n".join(lines)
