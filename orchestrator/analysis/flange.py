"""Flange contact of a run on real profiles: when and how hard the flanges touched, Nadal's Y/Q at
the flange's own contact angle, and the stop of a run whose wheelset climbs past its flanks.

A step observer (orchestrator.cosim.observers) reading the contact values the run already has
(no ContactResult made). Per wheel, the rail's force on the wheel in the track frame from both
points p (tread, flange), γ_p the contact angle, s = +1 left, −1 right (contact.py's frames):

    Y = Σ_p (−s sinγ_p N_p + cosγ_p F_y,p),   Q = Σ_p (cosγ_p N_p + s sinγ_p F_y,p)

and while its flange point touches, Y/Q against Nadal's limit (tanγ_f − μ)/(1 + μ tanγ_f) at that
step's flange contact angle γ_f (PHYSICS_NOTES §6; the ratio's maximum is reported, a sliding mean
is the recording's /indices). Derailment: a wheelset's lateral displacement relative to the track
beyond the flange's reach (the displacement at which the rigid flange contact passes the flank, its
contact angle falling below 45° again: S1002/60E1 1:40 10.3 mm) — past it nothing holds the
wheelset on the rails; the run stops with status "derailed" after recording that step.
Decisions: docs/contact.md, "Profile contact in the service (2026-12-18)".
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from orchestrator.analysis.indices import nadal_limit_at, wheel_forces_N
from orchestrator.cosim.coupling import WS, StepRecord
from track_service.physics.parameters import ContactParameters
from track_service.result import FIELD_SLICES

if TYPE_CHECKING:
    from orchestrator.scenario import Scenario


class DerailmentError(RuntimeError):
    """A wheelset left its rails (flange climb): the run stops with status "derailed"."""


def flange_reach_m(params: ContactParameters) -> float | None:
    """The lateral displacement past which the flange no longer holds the wheelset (module
    docstring); None for the conical tread (no flange)."""
    limits = _flange_limits_m(params)
    return None if limits is None else limits[1]


def _flange_limits_m(params: ContactParameters) -> tuple[float, float] | None:
    """(the flange clearance to the left, the smallest y where the flange touches (rigid); the
    flange's reach); None for the conical tread."""
    if params.profile is None:
        return None
    from track_service.physics import contact as c
    from track_service.physics.profile_contact import build_table
    from track_service.physics.wheel_rail_geometry import FLANGE_ANGLE_RAD

    table = build_table(params)
    clearance = table.flange_clearance_m[0]
    y = table.y_m
    gamma = table.table[:, c.P_POINTS + c.P_WIDTH * c.P_FLANGE + c.P_GAMMA]  # left wheel's flange point
    past = np.flatnonzero((y > clearance) & (gamma < FLANGE_ANGLE_RAD))
    return clearance, float(y[past[0]]) if past.size else float(y[-1])


# where a step's values are: the wheelsets' y in the FMU outputs, the rails' lateral irregularity
# under the left and right wheel in the contact buffer (irregularity_m is [wheelset, side, (z, y)])
_WS_Y = np.arange(WS.start, WS.stop)[1::4]
_IRREGULARITY = np.arange(FIELD_SLICES["irregularity_m"].start, FIELD_SLICES["irregularity_m"].stop)
_LEFT_Y, _RIGHT_Y = _IRREGULARITY[1::4], _IRREGULARITY[3::4]
_FLANGE_IN = FIELD_SLICES["flange_in_contact"]


class FlangeMonitor:
    """Flange contact statistics of a run and its derailment check (module docstring)."""

    def __init__(self, params: ContactParameters, step_s: float) -> None:
        limits = _flange_limits_m(params)
        self.clearance_m: float | None = None if limits is None else limits[0]
        self.reach_m: float | None = None if limits is None else limits[1]
        self.friction = params.friction_coefficient
        self.step_s = step_s
        self.first_s: float | None = None
        self.steps = np.zeros(4, dtype=np.int64)  # steps with a flange touching, per wheelset
        self.contacts = 0  # separate flange contacts (onsets), any wheel
        self.max_force_N = 0.0
        self.max_yq = 0.0
        self.max_yq_limit = math.nan  # Nadal's limit at the step of the largest ratio Y/Q / limit
        self.max_ratio = 0.0
        self.max_y_rel_m = 0.0
        self._touching = np.zeros((4, 2), dtype=bool)

    def step_finished(self, record: StepRecord) -> None:
        values = record.contact_at_start.buffer()
        # the track's centre line under each wheelset at t_n (contact.py's y_o without the roll term)
        y_rel = record.outputs[_WS_Y] - (values[_LEFT_Y] + values[_RIGHT_Y]) / 2.0
        largest = float(np.abs(y_rel).max())
        self.max_y_rel_m = max(self.max_y_rel_m, largest)
        if values[_FLANGE_IN].any():
            self._flange_contact(record.time_ns * 1e-9, values)
        else:
            self._touching[:] = False
        if self.reach_m is not None and largest > self.reach_m:
            w = int(np.flatnonzero(np.abs(y_rel) > self.reach_m)[0])
            raise DerailmentError(
                f"wheelset{w + 1} derailed at t = {record.time_ns * 1e-9:.4f} s: lateral displacement "
                f"{y_rel[w] * 1e3:+.2f} mm from the track centre, beyond the flange's reach "
                f"±{self.reach_m * 1e3:.2f} mm (flange climb)"
            )

    def _flange_contact(self, t: float, values: np.ndarray) -> None:
        """A step with a flange touching: its onsets, force and Nadal ratio."""

        def field(name: str) -> np.ndarray:
            return values[FIELD_SLICES[name]].reshape(4, 2)

        flange = field("flange_in_contact") > 0.5
        if self.first_s is None:
            self.first_s = t
        self.contacts += int((flange & ~self._touching).sum())
        self.steps += flange.any(axis=1)
        self.max_force_N = max(self.max_force_N, float(field("flange_normal_force_N")[flange].max()))
        q, y = wheel_forces_N(
            *(field(name) for name in ("normal_force_N", "lateral_force_N", "contact_angle_rad")),
            *(field(f"flange_{name}") for name in ("normal_force_N", "lateral_force_N", "contact_angle_rad")),
        )
        yq = np.abs(y[flange]) / np.maximum(q[flange], 1.0)
        limit = nadal_limit_at(field("flange_contact_angle_rad")[flange], self.friction)
        ratio = yq / limit
        k = int(np.argmax(ratio))
        if ratio[k] > self.max_ratio:
            self.max_ratio, self.max_yq, self.max_yq_limit = float(ratio[k]), float(yq[k]), float(limit[k])
        self._touching = flange

    def summary(self) -> dict[str, Any]:
        return {
            "occurred": self.first_s is not None,
            "first_time_s": self.first_s,
            "contacts": self.contacts,
            "duration_s": [float(n) * self.step_s for n in self.steps],
            "max_normal_force_N": self.max_force_N,
            "nadal_max_yq": self.max_yq if self.first_s is not None else None,
            "nadal_limit_at_flange_angle": None if math.isnan(self.max_yq_limit) else self.max_yq_limit,
            "nadal_max_over_limit": self.max_ratio if self.first_s is not None else None,
            "max_lateral_displacement_m": self.max_y_rel_m,
            "reach_m": self.reach_m,
            "clearance_m": self.clearance_m,
        }


def flange_monitor(scenario: Scenario) -> FlangeMonitor | None:
    """The monitor of a scenario on real profiles; None on the conical tread (no flange)."""
    params = ContactParameters.from_mapping(scenario.data["contact"])
    if params.profile is None:
        return None
    return FlangeMonitor(params, scenario.step_ns * 1e-9)


def format_summary(flange: dict[str, Any]) -> list[str]:
    """The run summary's lines about flange contact."""
    if not flange:
        return []
    y = f"max |y| from the track centre {flange['max_lateral_displacement_m'] * 1e3:.2f} mm"
    if not flange["occurred"]:
        return [
            f"flange contact: none ({y}; flange clearance ±{flange['clearance_m'] * 1e3:.2f} mm, "
            f"reach ±{flange['reach_m'] * 1e3:.2f} mm)"
        ]
    durations = ", ".join(f"{d:.3f}" for d in flange["duration_s"])
    return [
        f"flange contact: first at {flange['first_time_s']:.4f} s, {flange['contacts']} contacts, "
        f"{durations} s per wheelset; max flange force {flange['max_normal_force_N'] / 1e3:.1f} kN; {y}",
        f"  Nadal Y/Q of the flanging wheel max {flange['nadal_max_yq']:.3f} against "
        f"{flange['nadal_limit_at_flange_angle']:.3f} at its flange angle "
        f"(ratio {flange['nadal_max_over_limit']:.3f})",
    ]
