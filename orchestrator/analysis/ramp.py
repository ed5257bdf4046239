"""The speed-ramp method: the critical speed read from one run at slowly falling speed after a kick.

On the ramp the hunting amplitude A(t) of a wheelset follows, quasi-statically, d ln A/dt = σ(V(t))
(σ = −ζω of the least damped lateral mode): it grows while V > V_crit and decays after, so the
envelope's maximum is where σ = 0, i.e. V(t_max) = V_crit. The envelope is the peaks of |y| (two
a cycle); ln A near its maximum is fitted with a parabola (σ linear in V there), whose vertex
gives t_max and V_crit = V(t_max) (docs/stability.md, "Speed ramp").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import find_peaks

from orchestrator.scenario import KMH_TO_MPS, MPS_TO_KMH


class RampError(ValueError):
    """The run cannot give a ramp critical speed (no ramp, or no envelope maximum inside it)."""


@dataclass(frozen=True)
class RampCriticalSpeed:
    critical_speed_kmh: float  # V at the envelope's fitted maximum
    time_s: float  # where the fitted maximum is
    peak_amplitude_m: float  # the envelope there (fitted)
    start_amplitude_m: float  # the envelope's first peak
    peak_speed_kmh: float  # V at the largest peak itself (no fit)
    fitted_peaks: int  # peaks of |y| in the fit (ln A within `fit_decades_e` of its maximum)

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def ramp_critical_speed(
    time_s: np.ndarray,
    lateral_m: np.ndarray,
    start_speed_mps: float,
    acceleration_mps2: float,
    fit_width: float = 1.0,
) -> RampCriticalSpeed:
    """V_crit from a wheelset's lateral displacement `lateral_m` at `time_s` on a ramp V(t) =
    start_speed_mps + acceleration_mps2 t: the vertex of the parabola fitted to ln(peaks of |y|)
    where ln A ≥ max ln A − `fit_width`. Raises RampError when the maximum is at an end of the run
    (the ramp did not cross V_crit, or started too close to it)."""
    t, y = np.asarray(time_s, dtype=float), np.asarray(lateral_m, dtype=float)
    if acceleration_mps2 == 0.0:
        raise RampError("the run has a constant speed: no speed ramp (run.speed_rate_kmh_per_s)")
    y = y - np.median(y)  # the static offset, if any, is not hunting
    peaks, _ = find_peaks(np.abs(y))
    if peaks.size < 5:
        raise RampError(f"only {peaks.size} peaks of the lateral displacement: no hunting to follow")
    ln_a = np.log(np.abs(y[peaks]))
    top = int(np.argmax(ln_a))
    if top < 2 or top > peaks.size - 3:
        raise RampError(
            f"the hunting envelope peaks at an end of the run (t = {t[peaks[top]]:.3g} s): the ramp "
            "did not cross the critical speed"
        )
    near = ln_a >= ln_a[top] - fit_width
    # the contiguous run of peaks around the maximum (not a later transient's)
    lo, hi = top, top
    while lo > 0 and near[lo - 1]:
        lo -= 1
    while hi < peaks.size - 1 and near[hi + 1]:
        hi += 1
    tp, la = t[peaks[lo : hi + 1]], ln_a[lo : hi + 1]
    c2, c1, c0 = np.polyfit(tp - t[peaks[top]], la, 2)
    if c2 >= 0.0:
        raise RampError("the hunting envelope has no maximum to fit (ln A not concave around it)")
    t_max = t[peaks[top]] - c1 / (2.0 * c2)
    ln_max = c0 - c1 * c1 / (4.0 * c2)

    def speed_kmh(time: float) -> float:
        return (start_speed_mps + acceleration_mps2 * time) * MPS_TO_KMH

    return RampCriticalSpeed(
        critical_speed_kmh=speed_kmh(t_max),
        time_s=float(t_max),
        peak_amplitude_m=float(np.exp(ln_max)),
        start_amplitude_m=float(np.exp(ln_a[0])),
        peak_speed_kmh=speed_kmh(float(t[peaks[top]])),
        fitted_peaks=int(hi - lo + 1),
    )


def ramp_from_recording(
    path: str | Path, wheelset: int = 1, metadata: dict[str, Any] | None = None
) -> RampCriticalSpeed:
    """`ramp_critical_speed` of a recorded run: wheelset `wheelset`'s y from /vehicle/wheelset<n>,
    the ramp from the scenario the recording keeps (run.speed_kmh, speed_rate_kmh_per_s), from its
    `metadata` (`read_json_metadata`) if the caller has read it already."""
    from orchestrator.recording import read_json_metadata, read_recording

    topic = f"/vehicle/wheelset{wheelset}"
    meta = read_json_metadata(path) if metadata is None else metadata
    run: dict[str, Any] = meta.get("scenario", {}).get("run", {})
    if not run.get("speed_rate_kmh_per_s"):
        raise RampError(f"{path}: its scenario has no run.speed_rate_kmh_per_s (not a speed-ramp run)")
    # as the run had them (Scenario.speed_mps, acceleration_mps2)
    v0, a = run["speed_kmh"] * KMH_TO_MPS, run["speed_rate_kmh_per_s"] * KMH_TO_MPS
    data = read_recording(path, [topic]).get(topic)
    if data is None:
        raise RampError(f"{path}: no {topic} topic")
    time_s = data["log_time_ns"] * 1e-9
    return ramp_critical_speed(time_s, data["y"], v0, a)


def format_ramp(result: RampCriticalSpeed, linear_kmh: float | None = None) -> str:
    text = (
        f"speed-ramp critical speed {result.critical_speed_kmh:.2f} km/h (hunting envelope's fitted "
        f"maximum at t = {result.time_s:.2f} s, {result.peak_amplitude_m * 1e3:.3g} mm; largest peak at "
        f"{result.peak_speed_kmh:.2f} km/h; {result.fitted_peaks} peaks fitted)"
    )
    if linear_kmh is not None:
        diff = 100.0 * (result.critical_speed_kmh / linear_kmh - 1.0)
        text += f"\nlinear critical speed {linear_kmh:.2f} km/h: the ramp's is {diff:+.2f} %"
    return text
