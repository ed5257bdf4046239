"""Scenarios: TOML files validated on load, packaged ones by name, `--set KEY=VALUE` overrides.

A scenario names the speed, the track length, the irregularities ([track], validated by the track
service's own definitions), the contact parameters ([contact]), the coupling scheme, the
communication step, FMU substeps, vehicle parameter overrides and the output. Every error names
the key, before anything runs: orchestrator/schemas/scenario.schema.json is the one definition of
the keys, their bounds and defaults (docs/scenarios.md, "Validation").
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

# Irregularities fade in over this length ahead of the front wheelset, so a run starts in static
# equilibrium on undisturbed track and meets the irregularity without a jump (docs/scenarios.md).
DEFAULT_LEAD_IN_M = 10.0
MPS_TO_KMH = 3.6
KMH_TO_MPS = 1.0 / MPS_TO_KMH
DEFAULT_SCENARIO = "default"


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
        """The speed at the start (throughout, unless the run is a speed ramp)."""
        return float(self.run["speed_kmh"]) * KMH_TO_MPS

    @property
    def acceleration_mps2(self) -> float:
        """dV/dt of a speed ramp, run.speed_rate_kmh_per_s (0 at constant speed)."""
        return float(self.run.get("speed_rate_kmh_per_s", 0.0)) * KMH_TO_MPS

    @property
    def duration_s(self) -> float:
        """Time to run track_length_m (L / V at constant speed)."""
        from track_service.physics.model import ramp_duration_s

        return ramp_duration_s(self.speed_mps, self.acceleration_mps2, float(self.run["track_length_m"]))

    @property
    def final_speed_mps(self) -> float:
        """The speed at the end of track_length_m (the start speed unless a ramp)."""
        if self.acceleration_mps2 == 0.0:
            return self.speed_mps
        return self.speed_mps + self.acceleration_mps2 * self.duration_s

    @property
    def step_ns(self) -> int:
        return round(self.run["communication_step_s"] * 1e9)

    @property
    def n_steps(self) -> int:
        return max(1, math.ceil(self.duration_s * 1e9 / self.step_ns - 1e-9))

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
        if self.acceleration_mps2 != 0.0:  # a constant-speed run's payload stays as before
            config["acceleration_mps2"] = self.acceleration_mps2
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
                + ", ".join(packaged_scenarios())
            )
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


def _vehicle_checks(vehicle: Mapping[str, Any]) -> None:
    """What the schema cannot know: the FMU file, and its parameters (the project's own FMU's
    names are known without opening it; a foreign FMU's are checked when it is loaded)."""
    from vehicle_fmu.variables import PARAMETER_NAMES

    fmu = vehicle["fmu"]
    if fmu and not Path(fmu).is_file():
        raise ScenarioError(f"vehicle.fmu: no such file: {fmu}")
    for name in vehicle["parameters"]:
        if not fmu and name not in PARAMETER_NAMES:
            raise ScenarioError(unknown_parameter(name))


def unknown_parameter(name: str, fmu: str | Path | None = None) -> str:
    """What a scenario's vehicle.parameters entry the FMU (the built-in one, or `fmu`) does not
    have is told (without the "scenario: " a command's error puts first)."""
    from vehicle_fmu.variables import SUBSTEPS_NAME

    hint = " (the FMU's substeps is run.substeps)" if name == SUBSTEPS_NAME else ""
    which = "the vehicle FMU" if fmu is None else f"the vehicle FMU {fmu}"
    return f"vehicle.parameters.\"{name}\": {which} has no parameter '{name}'{hint}"


def _check_track_and_contact(scenario: Scenario) -> None:
    """The track and contact as the track service checks them: its model built once (its schema,
    then the rules between keys: TrackModel.from_config)."""
    from track_service.physics.model import TrackModel

    config = scenario.track_config()
    try:
        TrackModel.from_config(config)
    except (ValueError, TypeError, KeyError) as exc:
        raise ScenarioError(str(exc).strip("'\"")) from None


def validate(data: Mapping[str, Any], source: str) -> Scenario:
    """Check `data` against orchestrator/schemas/scenario.schema.json, fill its defaults, then the
    few rules between keys and the track service's own checks."""
    from track_service.schema import resolve

    try:
        resolved = resolve(data, "scenario.schema.json")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    scenario = Scenario(resolved, source)
    if scenario.acceleration_mps2 != 0.0:
        try:
            _ = scenario.duration_s  # a ramp that stops before the track's end raises
        except ValueError as exc:
            raise ScenarioError(f"run.speed_rate_kmh_per_s: {exc}") from None
    step_ns = resolved["run"]["communication_step_s"] * 1e9
    if abs(step_ns - round(step_ns)) > 1e-6:
        raise ScenarioError(
            f"run.communication_step_s must be a whole number of nanoseconds, got "
            f"{resolved['run']['communication_step_s']!r}"
        )
    _vehicle_checks(resolved["vehicle"])
    # real profiles unless the scenario names the conical tread (docs/scenarios.md, 2026-12-18):
    # S1002 wheels on 60E1 rails inclined 1:40, standard gauge, ProfileSpec's defaults
    from track_service.physics.parameters import ProfileSpec

    resolved["contact"].setdefault("profile", ProfileSpec().as_mapping())
    _check_track_and_contact(scenario)
    return scenario


def _fmu_next_to(data: dict[str, Any], scenario_file: Path) -> None:
    """A relative vehicle.fmu in a scenario file names a file next to it (as a sweep file's
    scenario does), wherever railcosim runs; a `--set vehicle.fmu` stays relative to the working
    directory, as any path typed on the command line."""
    vehicle = data.get("vehicle")
    if not isinstance(vehicle, dict):
        return
    fmu = vehicle.get("fmu")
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
