"""Sweep files: a scenario, fixed overrides and a grid of values whose product is the cases.

    scenario = "mode2-bounce"          # packaged name or path (relative to the sweep file)
    transport = "direct"               # direct | zenoh (optional)
    [set]                              # optional: overrides every case gets
    "run.track_length_m" = 400
    [grid]                             # the cases are the product of these lists, in this order
    "track.vertical.wavelength_m" = [7.5, 10.0]
    "run.speed_kmh" = [30, 40, 50]

Keys are scenario keys as `railcosim run --set` takes them. Validated on load (the file's own keys:
orchestrator/schemas/sweep.schema.json); `check_cases`
then loads every case's scenario, so a bad key or value is reported before anything runs.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from orchestrator.scenario import Scenario, ScenarioError, load_scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# the sweep chooses where each case is recorded (DIR/<case>.mcap) and always records
RESERVED_PREFIX = "output"
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


class SweepError(ValueError):
    """A sweep file is invalid; the message names the key."""


@dataclass(frozen=True)
class Case:
    id: str  # "case-0007"
    values: dict[str, Any]  # grid key -> value
    overrides: tuple[str, ...]  # --set strings: the sweep's [set], then this case's grid values

    def label(self) -> str:
        return " ".join(f"{key}={format_value(value)}" for key, value in self.values.items())


@dataclass(frozen=True)
class SweepSpec:
    name: str
    source: str  # packaged name or file path
    scenario: str  # packaged scenario name or absolute path
    transport: str
    fixed: dict[str, Any]  # [set], canonical key -> value
    grid: dict[str, list[Any]]  # canonical key -> values, file order
    description: str = ""
    cases: list[Case] = field(default_factory=list)

    def identity(self) -> dict[str, Any]:
        """What makes two sweeps' results interchangeable (the grid is checked case by case)."""
        return {
            "scenario": self.scenario,
            "transport": self.transport,
            "set": {k: format_value(v) for k, v in self.fixed.items()},
        }


def format_value(value: Any) -> str:
    """A value as a TOML literal (strings bare, for labels and table cells)."""
    return value if isinstance(value, str) else toml_value(value)


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_key_part(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise SweepError(f"cannot write {type(value).__name__} {value!r} as a scenario value")


def _key_part(part: str) -> str:
    return part if _BARE_KEY.match(part) else json.dumps(part)


def _key_path(key: str) -> list[str]:
    """A top-level [set]/[grid] key is a dotted key as --set takes it (quoted parts allowed)."""
    try:
        parsed: Any = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        return [key]
    path = []
    while isinstance(parsed, dict) and len(parsed) == 1:
        ((part, parsed),) = parsed.items()
        path.append(part)
    return path


def _flatten(table: Mapping[str, Any], section: str) -> dict[str, Any]:
    """Nested tables ([grid.run] or dotted keys) and quoted dotted keys → canonical key → leaf."""
    out: dict[str, Any] = {}

    def walk(prefix: list[str], value: Any) -> None:
        if isinstance(value, Mapping):
            for part, sub in value.items():
                walk([*prefix, part], sub)
            return
        key = ".".join(_key_part(p) for p in prefix)
        if key in out:
            raise SweepError(f"{section}.{key} is given twice")
        out[key] = value

    for raw, value in table.items():
        walk(_key_path(raw), value)
    return out


def packaged_sweeps() -> list[str]:
    files = resources.files("orchestrator.sweep") / "packaged"
    return sorted(p.name[: -len(".toml")] for p in files.iterdir() if p.name.endswith(".toml"))


def _read(name_or_path: str) -> tuple[dict[str, Any], str, Path | None, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise SweepError(f"sweep file not found: {path}")
        text, source, base, default_name = path.read_text(), str(path), path.parent, path.stem
    else:
        resource = resources.files("orchestrator.sweep") / "packaged" / f"{name_or_path}.toml"
        if not resource.is_file():
            raise SweepError(
                f"no packaged sweep '{name_or_path}' and no such file; packaged "
                "sweeps: " + ", ".join(packaged_sweeps())
            )
        text, source, base, default_name = resource.read_text(), name_or_path, None, name_or_path
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{source}: not valid TOML: {exc}") from None
    return data, source, base, default_name


def _scenario_ref(value: str, base: Path | None) -> str:
    path = Path(value)
    if base is not None and (path.suffix == ".toml" or "/" in value) and not path.is_absolute():
        path = base / path  # a file next to the sweep file, wherever the sweep is run from
    return str(path.resolve()) if path.suffix == ".toml" or path.exists() else value


def _check_keys(keys: list[str], section: str) -> None:
    for key in keys:
        if key == RESERVED_PREFIX or key.startswith(RESERVED_PREFIX + "."):
            raise SweepError(
                f"{section}.{key}: the sweep records every case to DIR/<case>.mcap; output keys cannot be set"
            )


def parse_sweep(data: Mapping[str, Any], source: str, base: Path | None, default_name: str) -> SweepSpec:
    """Check `data` against orchestrator/schemas/sweep.schema.json, then what a schema cannot say
    about the scenario keys in [set] and [grid] (their values are checked case by case)."""
    from track_service.schema import check, document, resolve

    try:
        data = resolve({"name": default_name, **data}, "sweep.schema.json")
        fixed = _flatten(data["set"], "set")
        grid = _flatten(data["grid"], "grid")
        for key, values in grid.items():
            check(values, document("sweep.schema.json")["$defs"]["grid_values"], f"grid.{key}")
    except ValueError as exc:  # SweepError is one
        raise SweepError(str(exc)) from None
    if not grid:
        raise SweepError("grid must name at least one scenario key with a list of values")
    for key in grid:
        if key in fixed:
            raise SweepError(f"grid.{key} is also in [set]; give it in one of them")
    _check_keys(list(fixed), "set")
    _check_keys(list(grid), "grid")
    # a vehicle FMU named in the sweep file is relative to it, as its scenario is
    if isinstance(fixed.get("vehicle.fmu"), str):
        fixed["vehicle.fmu"] = _relative_to(fixed["vehicle.fmu"], base)
    if "vehicle.fmu" in grid:
        grid["vehicle.fmu"] = [
            _relative_to(v, base) if isinstance(v, str) else v for v in grid["vehicle.fmu"]
        ]
    spec = SweepSpec(
        name=data["name"],
        source=source,
        scenario=_scenario_ref(data["scenario"], base),
        transport=data["transport"],
        fixed=fixed,
        grid=grid,
        description=data["description"],
    )
    spec.cases.extend(make_cases(spec))
    return spec


def _relative_to(value: str, base: Path | None) -> str:
    """A path given in a sweep file, made absolute against its folder (a packaged sweep has none:
    its paths stay relative to the working directory)."""
    path = Path(value)
    return value if base is None or not value or path.is_absolute() else str((base / path).resolve())


def make_cases(spec: SweepSpec) -> list[Case]:
    keys = list(spec.grid)
    combos = list(itertools.product(*(spec.grid[k] for k in keys)))
    width = max(4, len(str(len(combos) - 1)))
    fixed = tuple(f"{k}={toml_value(v)}" for k, v in spec.fixed.items())
    return [
        Case(
            f"case-{i:0{width}d}",
            dict(zip(keys, combo, strict=True)),
            fixed + tuple(f"{k}={toml_value(v)}" for k, v in zip(keys, combo, strict=True)),
        )
        for i, combo in enumerate(combos)
    ]


def load_sweep(name_or_path: str) -> SweepSpec:
    """Read and validate a sweep file or a packaged sweep (the cases are not loaded yet)."""
    data, source, base, default_name = _read(name_or_path)
    return parse_sweep(data, source, base, default_name)


def check_cases(spec: SweepSpec) -> dict[str, Scenario]:
    """Load the scenario of every case; the first error names its key. Returns case id → scenario."""
    fixed = tuple(f"{k}={toml_value(v)}" for k, v in spec.fixed.items())
    try:
        load_scenario(spec.scenario, fixed)
    except ScenarioError as exc:
        raise SweepError(f"scenario {spec.scenario} with [set]: {exc}") from None
    # each grid value alone first, so the error names the grid key and value that is wrong
    for key, values in spec.grid.items():
        for value in values:
            try:
                load_scenario(spec.scenario, (*fixed, f"{key}={toml_value(value)}"))
            except ScenarioError as exc:
                raise SweepError(f"grid.{key} = {toml_value(value)}: {exc}") from None
    scenarios = {}
    for case in spec.cases:
        try:
            scenarios[case.id] = load_scenario(spec.scenario, case.overrides)
        except ScenarioError as exc:
            raise SweepError(f"{case.id} ({case.label()}): {exc}") from None
    return scenarios
