"""The vehicle in Foxglove's 3D panel: frames from the DOFs (/tf) and the bodies as boxes and
cylinders (/scene).

Frames (all children of `world`; REP 103: x forward along the track, y left, z up, z = 0 at the
rail top): `carbody`, `bogie1`, `bogie2`, `wheelset1`..`wheelset4`. A body's frame sits at its
nominal position plus its DOFs: x = track position (+ the body's offset along the vehicle),
y = the wheelset's lateral DOF (0 for car body and bogies), z = nominal height + z DOF; rotation
from roll (x), pitch (y), yaw (z) as R = Rz(yaw) Ry(pitch) Rx(roll). `motion_scale` multiplies
every DOF for viewing (the motions are millimetres on a 25 m car); 1 is the true motion.

The entities are frame-locked in their body frames, so the scene itself is constant: only the
timestamps change from step to step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from orchestrator import native
from orchestrator.jsontemplate import Slot

FRAME_NAMES: tuple[str, ...] = ("carbody", "bogie1", "bogie2",
                                "wheelset1", "wheelset2", "wheelset3", "wheelset4")
N_FRAMES = len(FRAME_NAMES)
WORLD = "world"

# output index (OUTPUT_NAMES) of each frame's z DOF
_Z_IDX = (0, 3, 6, 9, 13, 17, 21)
_Y_IDX = (10, 14, 18, 22)  # the wheelsets' y DOFs
# the two angles of each frame: roll, then pitch (car body, bogies) or yaw (wheelsets)
_ANGLE_IDX = ((1, 4, 7, 11, 15, 19, 23), (2, 5, 8, 12, 16, 20, 24))
N_DOF_USED = 25  # the displacements

# Quaternion (x, y, z, w) of Rz(ψ) Ry(θ) Rx(φ) from the products V[i, j, k] = R_i P_j Y_k of
# R = (cos φ/2, sin φ/2), P = (cos θ/2, sin θ/2), Y = (cos ψ/2, sin ψ/2); column 4i + 2j + k.
_QUAT_FROM_PRODUCTS = np.array([
    [0, 0, 0, -1, 1, 0, 0, 0],   # x = sr cp cy − cr sp sy
    [0, 0, 1, 0, 0, 1, 0, 0],    # y = cr sp cy + sr cp sy
    [0, 1, 0, 0, 0, 0, -1, 0],   # z = cr cp sy − sr sp cy
    [1, 0, 0, 0, 0, 0, 0, 1],    # w = cr cp cy + sr sp sy
], dtype=float)


@dataclass(frozen=True)
class SceneGeometry:
    """Nominal positions and sizes for the 3D view only (the FMU has no heights)."""

    bogie_x_m: tuple[float, float] = (7.5, -7.5)
    carbody_height_m: float = 1.8            # frame origin: the car body's centre of mass
    carbody_size_m: tuple[float, float, float] = (25.0, 2.9, 3.0)
    carbody_box_offset_z_m: float = 0.9      # box centre above the centre of mass: floor at 1.2 m
    bogie_height_m: float = 0.7
    bogie_size_m: tuple[float, float, float] = (3.0, 2.5, 0.8)
    wheel_radius_m: float = 0.46
    wheel_width_m: float = 0.135
    wheel_y_m: float = 0.75                   # nominal contact half distance
    axle_diameter_m: float = 0.18
    rail_y_m: float = 0.7175                  # half of 1435 mm gauge
    rail_size_m: tuple[float, float] = (0.072, 0.172)  # head width, height


DEFAULT_GEOMETRY = SceneGeometry()


def quaternions(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(4, n) quaternions (x, y, z, w) of Rz(yaw) Ry(pitch) Rx(roll), angles in rad."""
    half = 0.5 * np.array([roll, pitch, yaw], dtype=float)
    cs = np.stack((np.cos(half), np.sin(half)))  # (2, 3, n): [cos|sin, angle, body]
    v = cs[:, 0, None, None, :] * cs[None, :, 1, None, :] * cs[None, None, :, 2, :]
    return _QUAT_FROM_PRODUCTS @ v.reshape(8, -1)


class VehicleFrames:
    """Translations and rotations of the 7 body frames, per step.

    `values` after `update`: 21 translations (x of the 7 frames, then y, then z), then 28
    quaternion components (x of the 7 frames, then y, z, w). Plain Python floats and `math`:
    for 7 bodies that is ~4x faster than numpy's per-call overhead.
    """

    def __init__(self, wheelset_x_m: Sequence[float], geometry: SceneGeometry = DEFAULT_GEOMETRY,
                 motion_scale: float = 1.0) -> None:
        if len(wheelset_x_m) != 4:
            raise ValueError(f"need 4 wheelset positions, got {list(wheelset_x_m)}")
        g = geometry
        self.x_offset_m = np.array([0.0, *g.bogie_x_m, *map(float, wheelset_x_m)])
        self._x0 = self.x_offset_m.tolist()
        self._z0 = [g.carbody_height_m, g.bogie_height_m, g.bogie_height_m] + [g.wheel_radius_m] * 4
        self._scale = float(motion_scale)
        self.values: list[float] = [0.0] * (7 * N_FRAMES)
        self._x0_array = np.array(self._x0)
        self._z0_array = np.array(self._z0)

    def update(self, vehicle_outputs: np.ndarray, track_position_m: float) -> None:
        u = vehicle_outputs[:25].tolist()
        s = self._scale
        h = 0.5 * s
        x0, z0 = self._x0, self._z0
        cos, sin = math.cos, math.sin
        tx = [track_position_m + x for x in x0]
        ty = [0.0, 0.0, 0.0, s * u[10], s * u[14], s * u[18], s * u[22]]
        tz = [z0[i] + s * u[k] for i, k in enumerate(_Z_IDX)]
        qx: list[float] = []
        qy: list[float] = []
        qz: list[float] = []
        qw: list[float] = []
        for k in (1, 4, 7):  # car body and bogies: roll, pitch (no yaw DOF)
            cr, sr, cp, sp = cos(h * u[k]), sin(h * u[k]), cos(h * u[k + 1]), sin(h * u[k + 1])
            qx.append(sr * cp)
            qy.append(cr * sp)
            qz.append(-sr * sp)
            qw.append(cr * cp)
        for k in (11, 15, 19, 23):  # wheelsets: roll, yaw (no pitch DOF)
            cr, sr, cy, sy = cos(h * u[k]), sin(h * u[k]), cos(h * u[k + 1]), sin(h * u[k + 1])
            qx.append(sr * cy)
            qy.append(sr * sy)
            qz.append(cr * sy)
            qw.append(cr * cy)
        self.values = tx + ty + tz + qx + qy + qz + qw

    def update_batch(self, vehicle_outputs: np.ndarray, track_position_m: np.ndarray,
                     out: np.ndarray) -> None:
        """`update` for B steps at once: `vehicle_outputs` (B, 75), `track_position_m` (B,);
        `out` (B, 49) receives each step's `values`. The same operations as `update`, elementwise
        (cos and sin from libm, as `math`'s, so the bits are those of `update`), in
        recording_kernels.c where it is built, else in numpy."""
        n_rows = len(vehicle_outputs)
        s = self._scale
        kernel = native.function("railcosim_frames")
        if kernel is not None:
            stride, out_stride = native.rows(vehicle_outputs, (75,)), native.rows(out, (49,))
            if stride is not None and out_stride is not None:
                position = np.ascontiguousarray(track_position_m, np.float64)
                kernel(native.pointer(vehicle_outputs), stride, native.pointer(position), n_rows,
                       native.pointer(self._x0_array), native.pointer(self._z0_array), s,
                       native.pointer(out), out_stride)
                return
        u = vehicle_outputs[:, :N_DOF_USED]
        out[:, 0:7] = track_position_m[:, None] + self._x0_array
        out[:, 7:10] = 0.0
        np.multiply(s, u[:, _Y_IDX], out=out[:, 10:14])
        out[:, 14:21] = self._z0_array + s * u[:, _Z_IDX]
        half = (0.5 * s) * u[:, _ANGLE_IDX]  # (B, 2, 7): roll, then pitch (bodies) or yaw
        # math.cos(±inf) raises where C's cos gives NaN: a diverged run is recorded as null
        half = np.where(np.isinf(half), np.nan, half).ravel().tolist()
        cos = np.fromiter(map(math.cos, half), float, len(half)).reshape(n_rows, 2, 7)
        sin = np.fromiter(map(math.sin, half), float, len(half)).reshape(n_rows, 2, 7)
        c1, c2, s1, s2 = cos[:, 0], cos[:, 1], sin[:, 0], sin[:, 1]  # angle 1: roll; 2: pitch | yaw
        q = out[:, 21:49].reshape(n_rows, 4, N_FRAMES)
        b, w = slice(0, 3), slice(3, 7)
        np.multiply(s1[:, b], c2[:, b], out=q[:, 0, b])     # bodies: x = sr cp
        np.multiply(c1[:, b], s2[:, b], out=q[:, 1, b])     # y = cr sp
        np.multiply(-s1[:, b], s2[:, b], out=q[:, 2, b])    # z = -sr sp
        np.multiply(c1[:, b], c2[:, b], out=q[:, 3, b])     # w = cr cp
        np.multiply(s1[:, w], c2[:, w], out=q[:, 0, w])     # wheelsets: x = sr cy
        np.multiply(s1[:, w], s2[:, w], out=q[:, 1, w])     # y = sr sy
        np.multiply(c1[:, w], s2[:, w], out=q[:, 2, w])     # z = cr sy
        np.multiply(c1[:, w], c2[:, w], out=q[:, 3, w])     # w = cr cy

    @property
    def translation(self) -> np.ndarray:
        """(3, 7): x, y, z of each frame."""
        return np.array(self.values[:21]).reshape(3, N_FRAMES)

    @property
    def rotation(self) -> np.ndarray:
        """(4, 7): quaternion x, y, z, w of each frame."""
        return np.array(self.values[21:]).reshape(4, N_FRAMES)


def frame_transforms_skeleton(translation_slot: int, rotation_slot: int,
                              timestamp_slot: int) -> dict[str, Any]:
    """foxglove.FrameTransforms with slots: translation component a of frame i at
    translation_slot + 7a + i, rotation component c (x, y, z, w) at rotation_slot + 7c + i."""
    transforms = []
    for i, name in enumerate(FRAME_NAMES):
        t = {a: Slot(translation_slot + N_FRAMES * k + i) for k, a in enumerate("xyz")}
        q = {c: Slot(rotation_slot + N_FRAMES * k + i) for k, c in enumerate("xyzw")}
        transforms.append({"timestamp": Slot(timestamp_slot), "parent_frame_id": WORLD,
                           "child_frame_id": name, "translation": t, "rotation": q})
    return {"transforms": transforms}


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0,
          q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": dict(zip("xyzw", q, strict=True))}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _cube(pose: dict[str, Any], size: Sequence[float], color: dict[str, float]) -> dict[str, Any]:
    return {"pose": pose, "size": dict(zip("xyz", size, strict=True)), "color": color}


_AXIS_Y = (float(np.sin(np.pi / 4)), 0.0, 0.0, float(np.cos(np.pi / 4)))  # cylinder z → along y


def _cylinder_along_y(y: float, diameter: float, length: float,
                      color: dict[str, float]) -> dict[str, Any]:
    return {"pose": _pose(y=y, q=_AXIS_Y), "size": {"x": diameter, "y": diameter, "z": length},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": color}


def _entity(entity_id: str, frame_id: str, timestamp: Slot, *, cubes: list[Any] | None = None,
            cylinders: list[Any] | None = None) -> dict[str, Any]:
    return {"timestamp": timestamp, "frame_id": frame_id, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
            "arrows": [], "cubes": cubes or [], "spheres": [], "cylinders": cylinders or [],
            "lines": [], "triangles": [], "texts": [], "models": []}


def scene_update_skeleton(timestamp_slot: int, track_length_m: float,
                          geometry: SceneGeometry = DEFAULT_GEOMETRY) -> dict[str, Any]:
    """foxglove.SceneUpdate: the bodies in their frames and the rails in `world`."""
    g = geometry
    ts = Slot(timestamp_slot)
    body = _color(0.55, 0.65, 0.8, 0.55)   # translucent, so the bogies show through
    frame = _color(0.25, 0.25, 0.28)
    steel = _color(0.6, 0.6, 0.62)
    rail = _color(0.45, 0.38, 0.3)
    entities = [_entity("carbody", "carbody", ts, cubes=[
        _cube(_pose(z=g.carbody_box_offset_z_m), g.carbody_size_m, body)])]
    entities += [_entity(b, b, ts, cubes=[_cube(_pose(), g.bogie_size_m, frame)])
                 for b in ("bogie1", "bogie2")]
    wheel_d = 2.0 * g.wheel_radius_m
    axle_length = 2.0 * g.wheel_y_m
    for w in range(1, 5):
        name = f"wheelset{w}"
        entities.append(_entity(name, name, ts, cylinders=[
            _cylinder_along_y(g.wheel_y_m, wheel_d, g.wheel_width_m, steel),
            _cylinder_along_y(-g.wheel_y_m, wheel_d, g.wheel_width_m, steel),
            _cylinder_along_y(0.0, g.axle_diameter_m, axle_length, frame),
        ]))
    margin = 40.0  # rails beyond both ends, so the vehicle overhang stays on them
    length = track_length_m + 2.0 * margin
    head_w, height = g.rail_size_m
    rails = [_cube(_pose(x=0.5 * track_length_m, y=s * g.rail_y_m, z=-0.5 * height),
                   (length, head_w, height), rail) for s in (1.0, -1.0)]
    entities.append(_entity("track", WORLD, ts, cubes=rails))
    return {"deletions": [], "entities": entities}
