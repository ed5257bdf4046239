"""JSON schemas of every recorded topic (MCAP schema encoding `jsonschema`, message encoding `json`).

- `foxglove.FrameTransforms`, `foxglove.SceneUpdate`: the JSON files beside this module, written
  from the field lists of @foxglove/schemas 2.1.0 (CONVENTIONS.md §2.3: every listed field is
  required; the title is the schema name Foxglove's 3D panel recognises).
- `railcosim.*`: built here. SI units are in every field's description, in brackets.
  Numbers may be null: a non-finite value (a diverged run) is recorded as null, not dropped.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from functools import cache
from importlib import resources
from typing import Any

from orchestrator.indices import SIDES, SPERLING_CHANNELS, VALUE_PATHS

FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
VEHICLE_BODY = "railcosim.VehicleBody"
VEHICLE_WHEELSET = "railcosim.VehicleWheelset"
CONTACT = "railcosim.Contact"
TRACK_IRREGULARITY = "railcosim.TrackIrregularity"
COSIM_STEP = "railcosim.CosimStep"
INDICES = "railcosim.Indices"

BODY_DOFS = ("z", "roll", "pitch")
WHEELSET_DOFS = ("z", "y", "roll", "yaw")
DOF_TEXT = {"z": ("vertical displacement", "m"), "y": ("lateral displacement", "m"),
            "roll": ("roll angle", "rad"), "pitch": ("pitch angle", "rad"),
            "yaw": ("yaw angle", "rad")}
# (JSON field, ContactResult attribute, unit, description) of one wheel
WHEEL_FIELDS: tuple[tuple[str, str, str, str], ...] = (
    ("normal_force", "normal_force_N", "N", "normal wheel-rail force Q"),
    ("longitudinal_force", "longitudinal_force_N", "N", "longitudinal creep force"),
    ("lateral_force", "lateral_force_N", "N", "lateral wheel-rail force Y"),
    ("spin_moment", "spin_moment_Nm", "N.m", "spin creep moment"),
    ("creepage_longitudinal", "creepage_longitudinal", "-", "longitudinal creepage"),
    ("creepage_lateral", "creepage_lateral", "-", "lateral creepage"),
    ("creepage_spin", "creepage_spin_per_m", "1/m", "spin creepage"),
    ("semi_axis_a", "semi_axis_a_m", "m", "contact ellipse semi-axis a (longitudinal)"),
    ("semi_axis_b", "semi_axis_b_m", "m", "contact ellipse semi-axis b (lateral)"),
    ("saturation", "saturation", "-", "creep-force saturation factor (Vermeulen-Johnson)"),
)
GENERALIZED_FIELDS = (("force_z", "N"), ("force_y", "N"), ("moment_roll", "N.m"),
                      ("moment_yaw", "N.m"))
IRREGULARITY_FIELDS = (("vertical", "vertical irregularity"), ("lateral", "lateral irregularity"))


@cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """The packaged JSON schema `foxglove.<X>` (e.g. FRAME_TRANSFORMS)."""
    text = resources.files(__name__).joinpath(f"{name}.json").read_text(encoding="utf-8")
    return json.loads(text)


def number(description: str, unit: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": f"{description} [{unit}]"}


def obj(properties: Mapping[str, Any], description: str, title: str | None = None) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "object"}
    if title:
        schema["title"] = title
    schema.update(description=description, properties=dict(properties),
                  required=list(properties), additionalProperties=False)
    return schema


def _dof_fields(dofs: Iterable[str]) -> dict[str, Any]:
    dofs = tuple(dofs)
    props: dict[str, Any] = {}
    for suffix, per, kind in (("", "", ""), ("_rate", "/s", " rate"), ("_accel", "/s2", " acceleration")):
        for dof in dofs:
            text, unit = DOF_TEXT[dof]
            props[f"{dof}{suffix}"] = number(f"{text}{kind}", unit + per)
    return props


def vehicle_body_schema() -> dict[str, Any]:
    return obj(_dof_fields(BODY_DOFS), "Car body or bogie DOFs from the vehicle FMU outputs "
               "(absolute, REP 103 axes: z up, roll about x forward, pitch about y left)", VEHICLE_BODY)


def vehicle_wheelset_schema() -> dict[str, Any]:
    return obj(_dof_fields(WHEELSET_DOFS), "Wheelset DOFs from the vehicle FMU outputs "
               "(absolute, REP 103 axes: z up, y left, roll about x, yaw about z)", VEHICLE_WHEELSET)


def contact_schema() -> dict[str, Any]:
    wheel = {f: number(text, unit) for f, _, unit, text in WHEEL_FIELDS}
    wheel["in_contact"] = {"type": "boolean", "description": "wheel touches the rail"}
    generalized = {f: number(f"generalised contact {f} on the wheelset", unit)
                   for f, unit in GENERALIZED_FIELDS}
    props = {s: obj(wheel, f"{s} wheel (left = +y)") for s in SIDES}
    props["generalized"] = obj(generalized, "generalised contact forces on the wheelset DOFs "
                               "(z, y, roll, yaw), the FMU's force inputs")
    return obj(props, "Wheel-rail contact of one wheelset at the exchange time, from the track "
               "service (ContactResult)", CONTACT)


def track_irregularity_schema() -> dict[str, Any]:
    wheel = {f: number(text, "m") for f, text in IRREGULARITY_FIELDS}
    return obj({s: obj(wheel, f"irregularity under the {s} wheel") for s in SIDES},
               "Track irregularity seen by the wheels of one wheelset", TRACK_IRREGULARITY)


def _unit_of(key: str) -> str:
    for suffix, unit in (("_us", "µs"), ("_ns", "ns"), ("_ms", "ms"), ("_s", "s"), ("_m", "m"),
                         ("_N", "N")):
        if key.endswith(suffix):
            return unit
    return "-"


def cosim_step_schema(keys: Iterable[str]) -> dict[str, Any]:
    props: dict[str, Any] = {
        "step": {"type": "integer", "minimum": 0, "description": "communication step index"},
        "time": number("simulation time t_n of the step", "s"),
    }
    for key in keys:
        props[key] = number(f"{key.replace('_', ' ')} (from the orchestrator)", _unit_of(key))
    return obj(props, "Coupling diagnostics of one communication step", COSIM_STEP)


INDEX_UNITS = {"distance": ("distance travelled since the first step", "m"),
               "y_over_q": ("Nadal Y/Q, 2 m sliding mean", "-"),
               "delta_q_over_q": ("wheel unloading (Q0 - Q)/Q0", "-"),
               "sum_y": ("Prud'homme axle lateral force, 2 m sliding mean", "N"),
               "sum_y_limit": ("Prud'homme limit alpha (10 + P0/3) kN", "N")}
LIMIT_TEXT = {"sperling": "Sperling W_z limit", "y_over_q": "Nadal limit tan(gamma - arctan mu)",
              "delta_q_over_q": "wheel unloading limit"}


def _leaf(path: str) -> dict[str, Any]:
    parts = path.split(".")
    head, key = parts[0], parts[-1]
    if head == "sperling":
        return number(f"Sperling W_z, {key}, 5 s window (null until the first window is full)", "-")
    if head == "limits":
        return number(LIMIT_TEXT[key], "-")
    text, unit = INDEX_UNITS[key]
    return number(text, unit)


def _nested(paths: Iterable[str], description: str, title: str) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for path in paths:
        *parents, key = path.split(".")
        node = tree
        for p in parents:
            node = node.setdefault(p, {})
        node[key] = _leaf(path)

    def build(node: dict[str, Any], text: str, title: str | None = None) -> dict[str, Any]:
        props = {k: (v if "type" in v else build(v, k)) for k, v in node.items()}
        return obj(props, text, title)

    return build(tree, description, title)


def indices_paths() -> tuple[str, ...]:
    """Every leaf of an /indices message: the per-step values, then the constant limits."""
    return (*VALUE_PATHS, *(f"limits.{k}" for k in LIMIT_TEXT))


def indices_schema() -> dict[str, Any]:
    assert len(SPERLING_CHANNELS) == 4
    return _nested(indices_paths(), "Ride comfort and running safety indices, as computed up to "
                   "this step (docs/recording.md)", INDICES)


def schema_bytes(schema: Mapping[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
