"""The contact result exchanged between the track service and the orchestrator.

One definition of what a contact evaluation returns, shared by the direct call
(`TrackModel.evaluate`), the binary protocol and the MCAP recording.

Array axes: wheelset index 0..3 (wheelset1..4), wheel side 0 = left (+y), 1 = right,
wheelset DOF order (z, y, roll, yaw) as in DESIGN.md.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

N_WHEELSETS = 4
WHEELSET_DOFS = ("z", "y", "roll", "yaw")
SIDES = ("left", "right")

# name -> shape of every array field of ContactResult (dtype float64 unless listed in BOOL_FIELDS)
ARRAY_FIELDS: dict[str, tuple[int, ...]] = {
    # per wheel (wheelset, side)
    "normal_force_N": (4, 2),
    "longitudinal_force_N": (4, 2),
    "lateral_force_N": (4, 2),
    "spin_moment_Nm": (4, 2),
    "creepage_longitudinal": (4, 2),
    "creepage_lateral": (4, 2),
    "creepage_spin_per_m": (4, 2),
    "semi_axis_a_m": (4, 2),
    "semi_axis_b_m": (4, 2),
    "saturation": (4, 2),
    "in_contact": (4, 2),
    # per wheelset: generalised force on (z, y, roll, yaw) [N, N, N m, N m]
    "generalized_force": (4, 4),
    # [wheelset, force component i, DOF j] = d generalized_force[i] / d displacement[j]
    "stiffness_jacobian": (4, 4, 4),
    # same with respect to the DOF velocities
    "damping_jacobian": (4, 4, 4),
    # irregularity seen by each wheel: [wheelset, side, (vertical, lateral)] in m
    "irregularity_m": (4, 2, 2),
    # rail offsets for each wheelset's (z, y, roll, yaw) and their time rates, at end_time_s
    "rail_offset": (4, 4),
    "rail_rate": (4, 4),
}
BOOL_FIELDS = frozenset({"in_contact"})


@dataclass
class ContactResult:
    """Contact at `time_s` for the wheelset state given, plus the rail at `end_time_s`."""

    step: int
    time_s: float
    end_time_s: float
    normal_force_N: np.ndarray
    longitudinal_force_N: np.ndarray
    lateral_force_N: np.ndarray
    spin_moment_Nm: np.ndarray
    creepage_longitudinal: np.ndarray
    creepage_lateral: np.ndarray
    creepage_spin_per_m: np.ndarray
    semi_axis_a_m: np.ndarray
    semi_axis_b_m: np.ndarray
    saturation: np.ndarray
    in_contact: np.ndarray
    generalized_force: np.ndarray
    stiffness_jacobian: np.ndarray
    damping_jacobian: np.ndarray
    irregularity_m: np.ndarray
    rail_offset: np.ndarray
    rail_rate: np.ndarray

    def __post_init__(self) -> None:
        for name, shape in ARRAY_FIELDS.items():
            value = getattr(self, name)
            if np.shape(value) != shape:
                raise ValueError(f"ContactResult.{name} has shape {np.shape(value)}, expected {shape}")

    def array_fields(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in ARRAY_FIELDS}
