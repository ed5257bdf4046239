"""Critical speeds to mark on the sweep's plots: both modal analyses, for one wavelength.

V = ω_d·l/(2π) (×3.6 for km/h) for every mode of the free vehicle (the paper's Table 4) and of
the vehicle on the track (the wheelsets held by the contact stiffness linearised at the static
load, `orchestrator.analysis.modal_command.on_track_stiffness`).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from orchestrator.scenario import Scenario

DEFAULT_GRAVITY_MPS2 = 9.81
_BODY_NUMBER = re.compile(r"\d+$")


@dataclass(frozen=True)
class CriticalSpeed:
    analysis: str  # "free" | "on-track"
    mode: int  # the mode's number in its analysis (Table 3 order)
    speed_kmh: float
    f_d_Hz: float
    dominant_dofs: tuple[str, ...]

    def concerns(self, body: str, dof: str) -> bool:
        """True when one of the mode's dominant DOFs is `dof` of this kind of body (bogie1 and
        bogie2 are both 'bogie': a mode names the bodies that carry its energy)."""
        kind = _BODY_NUMBER.sub("", body)
        return any(
            _BODY_NUMBER.sub("", d.split(".")[0]) == kind and d.split(".")[1] == dof
            for d in self.dominant_dofs
        )

    @property
    def label(self) -> str:
        return f"{'F' if self.analysis == 'free' else 'T'}{self.mode}"


def scenario_wavelengths_m(scenario: Scenario) -> list[float]:
    """The wavelengths of the scenario's harmonic irregularities, in file order, once each."""
    found: list[float] = []
    for section in scenario.data["track"].values():
        tables = section if isinstance(section, list) else [section]
        for table in tables:
            if isinstance(table, Mapping) and "wavelength_m" in table:
                wavelength = float(table["wavelength_m"])
                if wavelength not in found:
                    found.append(wavelength)
    return found


@functools.lru_cache(maxsize=32)
def _analyses(
    parameters: tuple[tuple[str, float], ...], fmu_path: str | None, wavelength_m: float
) -> tuple[Any, Any]:
    from orchestrator.analysis.modal_command import on_track_stiffness
    from vehicle_fmu.modal import fmu_matrices, modal_analysis

    params = dict(parameters)
    M, C, K = fmu_matrices(params, fmu_path)
    K_track, _ = on_track_stiffness(M, K, params.get("gravity", DEFAULT_GRAVITY_MPS2))
    return (modal_analysis(M, C, K, (wavelength_m,)), modal_analysis(M, C, K_track, (wavelength_m,)))


def critical_speeds(scenario: Scenario, wavelength_m: float) -> list[CriticalSpeed]:
    """Every mode with a resonance peak (ζ < 1/√2), free and on the track, at this wavelength."""
    parameters = tuple(sorted(scenario.vehicle_parameters.items()))
    free, track = _analyses(parameters, scenario.vehicle_fmu or None, wavelength_m)
    key = next(iter(free.modes[0].critical_speed_kmh))
    return [
        CriticalSpeed(analysis, m.n, m.critical_speed_kmh[key], m.f_d, tuple(m.dominant_dofs))
        for analysis, result in (("free", free), ("on-track", track))
        for m in result.modes
        if m.displacement_peak
    ]
