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
from orchestrator.sweep_file import SweepSpec, format_value
from orchestrator.sweep_modal import CriticalSpeed, critical_speeds, scenario_wavelengths_m

SPEED_KEY = "run.speed_kmh"
# the DOFs the plots and the resonance table show, per body (the front bogie and wheelset stand
# for their symmetric partners)
SHOWN_DOFS: dict[str, tuple[str, ...]] = {
    "carbody": ("z", "roll", "pitch"),
    "bogie1": ("z", "roll", "pitch"),
    "wheelset1": ("z", "y", "roll", "yaw"),
}
PEAK_SHARE = 0.1  # a local maximum below this share of the line's largest value is not a peak
EXCITED_FLOOR = 1e-9  # m or rad: a DOF whose response stays below this is not excited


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


def speed_lines(spec: SweepSpec, rows: Mapping[str, Mapping[str, str]],
                scenarios: Mapping[str, Scenario]) -> list[Line]:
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
        amplitude = {d: np.array([_number(r.get(f"{d}.amplitude")) if good else math.nan
                                  for r, good in zip(done, ok, strict=True)]) for d in dofs}
        scenario = scenarios[cases[0].id]
        wavelengths = scenario_wavelengths_m(scenario)
        label = ", ".join(f"{k.rsplit('.', 1)[-1]} {v}"
                          for k, v in zip(others, values, strict=True)) or spec.name
        lines.append(Line(label, np.array([float(c.values[SPEED_KEY]) for c in cases]), amplitude,
                          wavelengths, [cs for w in wavelengths for cs in critical_speeds(scenario, w)]))
    return lines


def _fit_peak(x: np.ndarray, y: np.ndarray, i: int) -> float:
    """Vertex of the parabola through the three points around a grid maximum (in log y)."""
    ly = np.log(y[i - 1:i + 2])
    coeffs = np.polyfit(x[i - 1:i + 2], ly, 2)
    if coeffs[0] >= 0:
        return float(x[i])
    return float(np.clip(-coeffs[1] / (2 * coeffs[0]), x[i - 1], x[i + 1]))


def peaks(x: np.ndarray, y: np.ndarray) -> list[int]:
    """Interior local maxima at least PEAK_SHARE of the largest (an end of the speed range is
    no peak: at low speed the response tends to the rail's own, quasi-statically)."""
    good = np.isfinite(y)
    if not good.any() or np.nanmax(y) < EXCITED_FLOOR:
        return []
    top = float(np.nanmax(y))
    out = []
    for i in range(1, len(y) - 1):
        if not good[i - 1:i + 2].all():
            continue
        if y[i] > y[i - 1] and y[i] >= y[i + 1] and y[i] >= PEAK_SHARE * top:
            out.append(i)
    return out


def _nearest(critical: Sequence[CriticalSpeed], analysis: str, body: str, dof: str,
             speed_kmh: float) -> CriticalSpeed | None:
    candidates = [c for c in critical if c.analysis == analysis and c.concerns(body, dof)]
    return min(candidates, key=lambda c: abs(c.speed_kmh - speed_kmh), default=None)


def resonances(lines: Sequence[Line]) -> list[dict[str, Any]]:
    """Every peak of every shown DOF on every line, with the nearest critical speeds."""
    out = []
    for line in lines:
        for name, y in line.amplitude.items():
            body, dof = name.split(".")
            for i in peaks(line.speeds_kmh, y):
                fit = _fit_peak(line.speeds_kmh, y, i)
                row: dict[str, Any] = {"line": line.label, "dof": name,
                                       "peak_speed_kmh": float(line.speeds_kmh[i]),
                                       "fitted_peak_speed_kmh": fit, "amplitude": float(y[i])}
                for analysis in ("on-track", "free"):
                    near = _nearest(line.critical, analysis, body, dof, fit)
                    row[f"nearest_{analysis}_mode"] = near.label if near else ""
                    row[f"nearest_{analysis}_speed_kmh"] = near.speed_kmh if near else ""
                out.append(row)
    return out


def format_resonances(rows: Sequence[Mapping[str, Any]]) -> str:
    if not rows:
        return ""
    lines = ["resonance peaks (local maxima of the amplitude against speed; T = on-track mode, "
             "F = free-vehicle mode, nearest critical speed of a mode with this dominant DOF):"]
    for r in rows:
        unit = "mm" if r["dof"].endswith((".z", ".y")) else "mrad"
        near = "  ".join(f"{r[f'nearest_{a}_mode']} {r[f'nearest_{a}_speed_kmh']:.1f}"
                         for a in ("on-track", "free") if r[f"nearest_{a}_mode"])
        lines.append(f"  {r['line']:<24} {r['dof']:<16} {r['peak_speed_kmh']:6.1f} km/h "
                     f"(fit {r['fitted_peak_speed_kmh']:6.1f})  {r['amplitude'] * 1e3:9.4f} {unit}"
                     f"  {near}")
    return "\n".join(lines)
