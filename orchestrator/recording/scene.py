"""The vehicle in Foxglove's 3D panel: the body frames from the DOFs (/tf) and the bodies as boxes
and cylinders locked to them (/scene).

Frames (all children of `world`; REP 103: x forward along the track, y left, z up, z = 0 at the
rail top): `carbody`, `bogie1`, `bogie2`, `wheelset1`..`wheelset4`. A body's frame sits at its
nominal height plus its z DOF, at the track position plus its x on the vehicle, at its y DOF
(wheelsets; 0 for car body and bogies), rotated by R = Rz(yaw) Ry(pitch) Rx(roll) from its
angles. The DOFs are absolute (from the unloaded springs), so the nominal heights are those of
the unloaded vehicle: at static equilibrium (car body −0.19 m, bogies −0.053 m in the default
vehicle) the floor is at 1.21 m, the bogie frames 0.18 m below it and 0.12 m above the axles,
the wheels on the rails. `motion_scale` multiplies every DOF for viewing (the motions are
millimetres on a 25 m car); 1 is the true motion.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from vehicle_fmu.variables import BODIES, DOF_NAMES

FRAME_NAMES: tuple[str, ...] = tuple(body for body, _ in BODIES)  # a frame per body
N_FRAMES = len(FRAME_NAMES)
WORLD = "world"
# a step's frame values: translation x, y, z of each frame, then quaternion x, y, z, w of each
N_FRAME_VALUES = 7 * N_FRAMES


def frame_value_index(kind: str, component: str, frame: int) -> int:
    """Where `kind` ("translation" or "rotation") `component` of frame number `frame` lies in
    a step's frame values."""
    if kind == "translation":
        return N_FRAMES * "xyz".index(component) + frame
    return 3 * N_FRAMES + N_FRAMES * "xyzw".index(component) + frame


def _dof(body: str, dof: str) -> int:
    return DOF_NAMES.index(f"{body}.{dof}")


_Z = [_dof(b, "z") for b in FRAME_NAMES]
_Y = [_dof(b, "y") for b in FRAME_NAMES[3:]]
# each frame's two angles: roll, then pitch (car body, bogies) or yaw (wheelsets)
_ROLL = [_dof(b, "roll") for b in FRAME_NAMES]
_SECOND = [_dof(b, "pitch") for b in FRAME_NAMES[:3]] + [_dof(b, "yaw") for b in FRAME_NAMES[3:]]


@dataclass(frozen=True)
class SceneGeometry:
    """Nominal (unloaded) heights and sizes, for the 3D view only (the FMU has no heights)."""

    bogie_x_m: tuple[float, float] = (7.5, -7.5)
    carbody_height_m: float = 2.0  # frame origin: the car body's centre of mass
    carbody_size_m: tuple[float, float, float] = (25.0, 2.9, 3.0)
    carbody_box_offset_z_m: float = 0.9  # box centre above the centre of mass
    bogie_height_m: float = 0.9
    # narrower than the wheels' inner faces (±0.68 m), so the wheels show from above
    bogie_size_m: tuple[float, float, float] = (3.0, 1.2, 0.35)
    wheel_radius_m: float = 0.46
    wheel_width_m: float = 0.135
    wheel_y_m: float = 0.75  # nominal contact half distance
    axle_diameter_m: float = 0.18
    rail_y_m: float = 0.7175  # half of 1435 mm gauge
    rail_size_m: tuple[float, float] = (0.072, 0.172)  # head width, height


DEFAULT_GEOMETRY = SceneGeometry()


class VehicleFrames:
    """The 7 body frames of B steps at once (`values`: B rows of N_FRAME_VALUES)."""

    def __init__(
        self,
        wheelset_x_m: Sequence[float],
        geometry: SceneGeometry = DEFAULT_GEOMETRY,
        motion_scale: float = 1.0,
    ) -> None:
        if len(wheelset_x_m) != 4:
            raise ValueError(f"need 4 wheelset positions, got {list(wheelset_x_m)}")
        g = geometry
        self.x_offset_m = np.array([0.0, *g.bogie_x_m, *map(float, wheelset_x_m)])
        self.z_nominal_m = np.array(
            [g.carbody_height_m, g.bogie_height_m, g.bogie_height_m] + [g.wheel_radius_m] * 4
        )
        self.scale = float(motion_scale)

    def values(self, displacements: np.ndarray, track_position_m: np.ndarray, out: np.ndarray) -> None:
        """Frames of B steps from their (B, 25) DOF displacements and (B,) car body positions
        along the track, into `out` (B, N_FRAME_VALUES)."""
        s = self.scale
        u = displacements
        n = N_FRAMES
        out[:, 0:n] = track_position_m[:, None] + self.x_offset_m
        out[:, n : n + 3] = 0.0
        np.multiply(s, u[:, _Y], out=out[:, n + 3 : 2 * n])
        out[:, 2 * n : 3 * n] = self.z_nominal_m + s * u[:, _Z]
        half_1, half_2 = (0.5 * s) * u[:, _ROLL], (0.5 * s) * u[:, _SECOND]
        c1, s1, c2, s2 = np.cos(half_1), np.sin(half_1), np.cos(half_2), np.sin(half_2)
        q = out[:, 3 * n :].reshape(-1, 4, n)
        b, w = slice(0, 3), slice(3, n)
        # car body and bogies: Ry(pitch) Rx(roll); wheelsets: Rz(yaw) Rx(roll)
        np.multiply(s1[:, b], c2[:, b], out=q[:, 0, b])
        np.multiply(c1[:, b], s2[:, b], out=q[:, 1, b])
        np.multiply(-s1[:, b], s2[:, b], out=q[:, 2, b])
        np.multiply(s1[:, w], c2[:, w], out=q[:, 0, w])
        np.multiply(s1[:, w], s2[:, w], out=q[:, 1, w])
        np.multiply(c1[:, w], s2[:, w], out=q[:, 2, w])
        np.multiply(c1, c2, out=q[:, 3])


def _pose(
    x: float = 0.0,
    y: float = 0.0,
    z: float = 0.0,
    q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]))


def _cube(pose: Pose, size: Sequence[float], color: Color) -> CubePrimitive:
    return CubePrimitive(pose=pose, size=Vector3(x=size[0], y=size[1], z=size[2]), color=color)


_AXIS_Y = (float(np.sin(np.pi / 4)), 0.0, 0.0, float(np.cos(np.pi / 4)))  # cylinder z → along y


def _cylinder_along_y(y: float, diameter: float, length: float, color: Color) -> CylinderPrimitive:
    return CylinderPrimitive(
        pose=_pose(y=y, q=_AXIS_Y),
        size=Vector3(x=diameter, y=diameter, z=length),
        bottom_scale=1.0,
        top_scale=1.0,
        color=color,
    )


def _entity(
    entity_id: str,
    frame_id: str,
    *,
    cubes: list[CubePrimitive] | None = None,
    cylinders: list[CylinderPrimitive] | None = None,
) -> SceneEntity:
    # frame-locked, lifetime 0 (until replaced): each entity moves with its frame at every time;
    # its timestamp is the start of the run
    return SceneEntity(
        timestamp=Timestamp(sec=0, nsec=0),
        frame_id=frame_id,
        id=entity_id,
        lifetime=Duration(sec=0, nsec=0),
        frame_locked=True,
        cubes=cubes or [],
        cylinders=cylinders or [],
    )


def scene_update(track_length_m: float, geometry: SceneGeometry = DEFAULT_GEOMETRY) -> SceneUpdate:
    """The bodies in their frames and the rails in `world` (foxglove.SceneUpdate)."""
    g = geometry
    body = Color(r=0.55, g=0.65, b=0.8, a=0.45)  # translucent: bogies and wheels show through
    frame = Color(r=0.25, g=0.25, b=0.28, a=1.0)
    steel = Color(r=0.75, g=0.75, b=0.78, a=1.0)
    rail = Color(r=0.45, g=0.38, b=0.3, a=1.0)
    entities = [
        _entity(
            "carbody", "carbody", cubes=[_cube(_pose(z=g.carbody_box_offset_z_m), g.carbody_size_m, body)]
        )
    ]
    entities += [_entity(b, b, cubes=[_cube(_pose(), g.bogie_size_m, frame)]) for b in ("bogie1", "bogie2")]
    wheel_d = 2.0 * g.wheel_radius_m
    for name in FRAME_NAMES[3:]:
        entities.append(
            _entity(
                name,
                name,
                cylinders=[
                    _cylinder_along_y(g.wheel_y_m, wheel_d, g.wheel_width_m, steel),
                    _cylinder_along_y(-g.wheel_y_m, wheel_d, g.wheel_width_m, steel),
                    _cylinder_along_y(0.0, g.axle_diameter_m, 2.0 * g.wheel_y_m, frame),
                ],
            )
        )
    margin = 40.0  # rails beyond both ends, so the vehicle's overhang stays on them
    head_w, height = g.rail_size_m
    rails = [
        _cube(
            _pose(x=0.5 * track_length_m, y=side * g.rail_y_m, z=-0.5 * height),
            (track_length_m + 2.0 * margin, head_w, height),
            rail,
        )
        for side in (1.0, -1.0)
    ]
    entities.append(_entity("track", WORLD, cubes=rails))
    return SceneUpdate(entities=entities)
