"""Scenarios: TOML files validated on load, packaged ones by name, `--set KEY=VALUE` overrides.

A scenario names the speed, the track length, the irregularities ([track], validated by the track
service's own definitions), the contact parameters ([contact]), the coupling scheme, the
communication step, FMU substeps, vehicle parameter overrides and the output. Every error names
the key, before anything runs.
"""

from __future__ import annotations

import copy
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

COUPLINGS = ("newmark", "explicit", "iterative", "monolithic")
# Irregularities fade in over this length ahead of the front wheelset, so a run starts in static
# equilibrium on undisturbed track and meets the irregularity without a jump (docs/scenarios.md).
DEFAULT_LEAD_IN_M = 10.0
KMH_TO_MPS = 1.0 / 3.6
DEFAULT_SCENARIO = "default"

# [run] keys: (type, default, check, what the check says)
_RUN_KEYS: dict[str, tuple[type, Any, Any, str]] = {
    "speed_kmh": (float, None, lambda x: 0 < x <= 500, "be in (0, 500] km/h"),
    "track_length_m": (float, 300.0, lambda x: x > 0, "be positive"),
    "communication_step_s": (float, 0.001, lambda x: 0 < x <= 0.1, "be in (0, 0.1] s"),
    "coupling": (str, "newmark", lambda x: x in COUPLINGS, "be one of " + ", ".join(COUPLINGS)),
    "substeps": (int, 10, lambda x: 1 <= x <= 10000, "be an integer in [1, 10000]"),
    "start_position_m": (float, 0.0, math.isfinite, "be finite"),
    "iterations_max": (int, 20, lambda x: 1 <= x <= 1000, "be an integer in [1, 1000]"),
    "tolerance_N": (float, 1.0, lambda x: x > 0, "be positive"),
    "service_timeout_s": (float, 5.0, lambda x: 0 < x <= 3600, "be in (0, 3600] s"),
    # wait for a track service in another process by busy-waiting (track_service/inbox.py)
    "busy_wait": (bool, True, lambda x: True, ""),
}
_OUTPUT_KEYS: dict[str, tuple[type, Any, Any, str]] = {
    "path": (str, "", lambda x: True, ""),
    "record": (bool, True, lambda x: True, ""),
    # a run whose recording would be larger is refused before it starts (a typo in the track
    # length should not fill a disk); raise it for long runs
    "max_size_mb": (float, 2000.0, lambda x: x > 0, "be positive"),
}
_TOP_KEYS = {"name", "description", "run", "track", "contact", "vehicle", "output"}


class ScenarioError(ValueError):
    """A scenario is invalid; the message names the key."""


@dataclass(frozen=True)
class Scenario:
    """A validated, fully resolved scenario (`data` holds every key with its default filled)."""

    data: dict[str, Any]
    source: str  # packaged name or file path

    @property
    def name(self) -> str:
        return str(self.data["name"])

    @property
    def run(self) -> dict[str, Any]:
        return self.data["run"]

    @property
    def speed_mps(self) -> float:
        return float(self.run["speed_kmh"]) * KMH_TO_MPS

    @property
    def step_ns(self) -> int:
        return round(self.run["communication_step_s"] * 1e9)

    @property
    def n_steps(self) -> int:
        duration_s = self.run["track_length_m"] / self.speed_mps
        return max(1, math.ceil(duration_s * 1e9 / self.step_ns - 1e-9))

    @property
    def coupling(self) -> str:
        return str(self.run["coupling"])

    @property
    def vehicle_parameters(self) -> dict[str, float]:
        return dict(self.data["vehicle"]["parameters"])

    @property
    def vehicle_fmu(self) -> str:
        return str(self.data["vehicle"]["fmu"])

    def track_config(self, wheelset_x_m: Sequence[float] | None = None) -> dict[str, Any]:
        """The mapping `TrackModel.from_config` and the service's configure request take."""
        config: dict[str, Any] = {
            "speed_mps": self.speed_mps,
            "start_position_m": self.run["start_position_m"],
            "track": {"lead_in_m": DEFAULT_LEAD_IN_M, **copy.deepcopy(self.data["track"])},
            "contact": copy.deepcopy(self.data["contact"]),
        }
        if wheelset_x_m is not None:
            config["wheelset_x_m"] = [float(x) for x in wheelset_x_m]
        return config


def packaged_scenarios() -> list[str]:
    files = resources.files("orchestrator") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in files.iterdir() if p.name.endswith(".toml"))


def _read_source(name_or_path: str) -> tuple[dict[str, Any], str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"file not found: {path}")
        text, source = path.read_text(), str(path)
        default_name = path.stem
    else:
        resource = resources.files("orchestrator") / "scenarios" / f"{name_or_path}.toml"
        if not resource.is_file():
            raise ScenarioError(
                f"no packaged scenario '{name_or_path}' and no such file; packaged scenarios: "
                + ", ".join(packaged_scenarios()))
        text, source, default_name = resource.read_text(), name_or_path, name_or_path
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    data.setdefault("name", default_name)
    return data, source


def parse_override(text: str) -> dict[str, Any]:
    """`KEY=VALUE` with VALUE parsed as TOML (a bare word is taken as a string) → nested dict."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ScenarioError(f"--set expects KEY=VALUE, got '{text}'")
    key, value = key.strip(), value.strip()
    for candidate in (value, '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'):
        try:
            return tomllib.loads(f"{key} = {candidate}")
        except tomllib.TOMLDecodeError:
            continue
    raise ScenarioError(f"--set {text}: '{key}' is not a valid scenario key")


def _merge(base: dict[str, Any], extra: Mapping[str, Any]) -> None:
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            _merge(base[key], value)
        else:
            base[key] = copy.deepcopy(value)


def _typed(value: Any, kind: type, key: str) -> Any:
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise ScenarioError(f"{key} must be {kind.__name__}, got {type(value).__name__} {value!r}")
    return value


def _section(data: Mapping[str, Any], name: str,
             spec: dict[str, tuple[type, Any, Any, str]]) -> dict[str, Any]:
    raw = data.get(name, {})
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{name} must be a table")
    unknown = sorted(set(raw) - set(spec))
    if unknown:
        raise ScenarioError(f"unknown key {name}.{unknown[0]} (known: {', '.join(spec)})")
    out = {}
    for key, (kind, default, check, rule) in spec.items():
        full = f"{name}.{key}"
        if key not in raw:
            if default is None:
                raise ScenarioError(f"{full} is required")
            out[key] = default
            continue
        value = _typed(raw[key], kind, full)
        if not check(value):
            raise ScenarioError(f"{full} must {rule}, got {value!r}")
        out[key] = value
    return out


def _vehicle_section(data: Mapping[str, Any]) -> dict[str, Any]:
    from vehicle_fmu.variables import PARAMETER_NAMES, SUBSTEPS_NAME

    raw = data.get("vehicle", {})
    if not isinstance(raw, Mapping):
        raise ScenarioError("vehicle must be a table")
    unknown = sorted(set(raw) - {"fmu", "parameters"})
    if unknown:
        raise ScenarioError(f"unknown key vehicle.{unknown[0]} (known: fmu, parameters)")
    fmu = _typed(raw.get("fmu", ""), str, "vehicle.fmu")
    if fmu and not Path(fmu).is_file():
        raise ScenarioError(f"vehicle.fmu: no such file: {fmu}")
    params = raw.get("parameters", {})
    if not isinstance(params, Mapping):
        raise ScenarioError("vehicle.parameters must be a table of FMU parameter names")
    checked = {}
    for name, value in params.items():
        key = f'vehicle.parameters."{name}"'
        if not fmu and name not in PARAMETER_NAMES:
            hint = " (the FMU's substeps is run.substeps)" if name == SUBSTEPS_NAME else ""
            raise ScenarioError(f"{key}: the vehicle FMU has no parameter '{name}'{hint}")
        value = _typed(value, float, key)
        if not math.isfinite(value):
            raise ScenarioError(f"{key} must be finite, got {value}")
        checked[name] = value
    return {"fmu": fmu, "parameters": checked}


def _check_track_and_contact(scenario: Scenario) -> None:
    """Build the track model once: the track service's validators name the bad key."""
    from track_service.model import TrackModel

    try:
        TrackModel.from_config(scenario.track_config())
    except (ValueError, TypeError, KeyError) as exc:
        raise ScenarioError(str(exc).strip("'\"")) from None


def validate(data: Mapping[str, Any], source: str) -> Scenario:
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise ScenarioError(f"unknown key {unknown[0]} (known sections: {', '.join(sorted(_TOP_KEYS))})")
    for key in ("track", "contact"):
        if not isinstance(data.get(key, {}), Mapping):
            raise ScenarioError(f"{key} must be a table")
    resolved = {
        "name": _typed(data.get("name", "scenario"), str, "name"),
        "description": _typed(data.get("description", ""), str, "description"),
        "run": _section(data, "run", _RUN_KEYS),
        "track": copy.deepcopy(dict(data.get("track", {}))),
        "contact": copy.deepcopy(dict(data.get("contact", {}))),
        "vehicle": _vehicle_section(data),
        "output": _section(data, "output", _OUTPUT_KEYS),
    }
    step_ns = resolved["run"]["communication_step_s"] * 1e9
    if abs(step_ns - round(step_ns)) > 1e-6:
        raise ScenarioError(
            f"run.communication_step_s must be a whole number of nanoseconds, got "
            f"{resolved['run']['communication_step_s']!r}")
    scenario = Scenario(resolved, source)
    _check_track_and_contact(scenario)
    return scenario


def _fmu_next_to(data: dict[str, Any], scenario_file: Path) -> None:
    """A relative vehicle.fmu in a scenario file names a file next to it (as a sweep file's
    scenario does), wherever railcosim runs; a `--set vehicle.fmu` stays relative to the working
    directory, as any path typed on the command line."""
    vehicle = data.get("vehicle")
    fmu = vehicle.get("fmu") if isinstance(vehicle, dict) else None
    if isinstance(fmu, str) and fmu and not Path(fmu).is_absolute():
        vehicle["fmu"] = str(scenario_file.parent / fmu)


def load_scenario(name_or_path: str | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Load a packaged scenario by name or a TOML file, apply `--set` overrides, validate."""
    data, source = _read_source(name_or_path or DEFAULT_SCENARIO)
    if Path(source).is_file():  # a packaged scenario's source is its name
        _fmu_next_to(data, Path(source))
    for text in overrides:
        _merge(data, parse_override(text))
    return validate(data, source)
