"""The checks of a configure payload: its schema, then the rules between keys.

`check_configure` is the one check of everything `TrackModel.from_config` takes: the payload
against schemas/configure.schema.json (every key's type, bound, allowed values and the caps, e.g.
``track.vertical.wavelength_m must be > 0, got -1``; track_service/schema.py), then the few rules
between keys that JSON Schema cannot state with the defaults in mind. `check_contact` is the same
for ContactParameters built in Python. `number` checks a Python argument that no schema describes.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

SCHEMA = "configure.schema.json"


def check_configure(config: Any) -> dict[str, Any]:
    """`config` checked (schema, then the rules between keys), as a new dict; raises ValueError
    naming the first bad key."""
    from track_service.physics.parameters import ContactParameters
    from track_service.schema import resolve

    resolved: dict[str, Any] = resolve(config, SCHEMA)
    contact = {name: getattr(ContactParameters, name) for name in ContactParameters.__dataclass_fields__}
    contact_rules({**contact, **(resolved.get("contact") or {})}, "contact")
    track = resolved.get("track") or {}
    stochastic = track.get("stochastic", [])
    tables = (
        [(stochastic, "track.stochastic")]
        if isinstance(stochastic, Mapping)
        else [(item, f"track.stochastic[{i}]") for i, item in enumerate(stochastic)]
    )
    for table, path in tables:
        stochastic_rules(table, path)
    cost_rule(resolved, tables)
    return resolved


def check_contact(values: Mapping[str, Any], path: str = "contact") -> None:
    """Every ContactParameters field in `values` checked as the configure payload's `contact`."""
    from track_service.schema import check, document

    check(values, document(SCHEMA)["properties"]["contact"], path)
    contact_rules(values, path)


def contact_rules(values: Mapping[str, Any], path: str) -> None:
    """The rules between the (schema-checked, complete) contact keys."""
    r_wy, r_rail = values["wheel_transverse_radius_m"], values["rail_crown_radius_m"]
    # Hertz needs a positive lateral curvature sum: a concave tread must be flatter than the rail.
    if 1.0 / r_wy + 1.0 / r_rail <= 0.0:
        raise ValueError(
            f"{path}.wheel_transverse_radius_m = {r_wy!r} with rail_crown_radius_m = {r_rail!r} "
            "gives conformal (non-Hertzian) contact; a concave tread needs |radius| > "
            "rail_crown_radius_m"
        )
    # The contact points lie on the rail heads, just outside the gauge line (head ≈ 70 mm wide).
    b0, gauge = values["contact_half_distance_m"], values["gauge_m"]
    if not gauge / 2.0 <= b0 <= gauge / 2.0 + 0.1:
        raise ValueError(
            f"{path}.contact_half_distance_m must lie between gauge_m/2 = {gauge / 2:g} m and "
            f"gauge_m/2 + 0.1 m, got {b0!r}"
        )
    profile_rules(values, path)


def profile_rules(values: Mapping[str, Any], path: str) -> None:
    """The rules of a `contact.profile` table (its files are read when the table is built)."""
    profile = values.get("profile")
    if not isinstance(profile, Mapping):
        return
    from track_service.physics.wheel_rail_geometry import parse_inclination  # numpy-heavy: only here

    where = f"{path}.profile"
    if "flange_thickness_mm" in profile and str(profile.get("wheel", "S1002")).upper() != "S1002":
        raise ValueError(f"{where}.flange_thickness_mm applies to wheel 'S1002' only")
    try:
        parse_inclination(str(profile.get("inclination", "1:40")))
    except ValueError as exc:
        raise ValueError(f"{where}.inclination: {exc}") from None
    gauge, b2b = profile.get("gauge_mm", 1435.0), profile.get("back_to_back_mm", 1360.0)
    if not b2b < gauge:
        raise ValueError(f"{where}.back_to_back_mm must be below gauge_mm = {gauge:g}, got {b2b:g}")
    if values["normal_damping_Nspm"] > 0.0:
        raise ValueError(f"{path}.normal_damping_Nspm must be 0 with {where} (not modelled there)")


def stochastic_rules(table: Mapping[str, Any], path: str) -> None:
    """The rules between the keys of one (schema-checked) `track.stochastic` table."""
    from track_service.physics.irregularities import WAVELENGTH_MAX_M, WAVELENGTH_MIN_M

    if table["spectrum"] == "fra" and "track_class" not in table:
        raise ValueError(f"{path}.track_class is required for spectrum 'fra' (1 … 6)")
    if table["spectrum"] != "fra" and "track_class" in table:
        raise ValueError(f"{path}.track_class applies to spectrum 'fra' only")
    l_min = table.get("wavelength_min_m", WAVELENGTH_MIN_M)
    l_max = table.get("wavelength_max_m", WAVELENGTH_MAX_M)
    if not l_max > l_min:
        raise ValueError(f"{path}.wavelength_max_m must be > {l_min:g} (wavelength_min_m), got {l_max!r}")
    dx = table.get("table_dx_m", 0.0)
    if not dx <= l_min / 4.0:
        raise ValueError(f"{path}.table_dx_m must be <= {l_min / 4.0:g} (wavelength_min_m/4), got {dx!r}")


# The cost bound of a configuration (docs/service-limits.md): what one evaluation of the run may
# cost the service, refused before any work starts. The unit is the cosine term: one band of one
# stochastic component at one position (value, slope and curvature), 25–70 ns on the project's VM.
TABLE_BUILD_TERMS_MAX = 8_000_000  # one build of the run's stochastic tables (≈ 0.2–0.6 s)
TABLE_NODES_MAX = 32_768  # nodes the run's tables hold at any time (288 B each: ≤ 9.4 MB)
STEP_TERMS_MAX = 100_000  # terms summed per evaluation by tables with table_dx_m = 0 (≈ 3–7 ms)
POSITIONS_PER_EVALUATION = 8  # 4 wheelsets at the step's start and at its end


def cost_rule(config: Mapping[str, Any], tables: list[tuple[Mapping[str, Any], str]]) -> None:
    """Refuse a (schema-checked) configuration whose stochastic tables cost more than the bounds:
    the error names the limit, the value and what drives it."""
    from track_service.physics.irregularities import (
        COMPONENTS,
        DEFAULT_BANDS,
        WAVELENGTH_MIN_M,
        default_table_dx_m,
        table_build_nodes,
        table_nodes_bound,
    )
    from track_service.physics.model import DEFAULT_WHEELSET_X_M
    from track_service.transport.protocol import MAX_STEP_NS

    x = config.get("wheelset_x_m", DEFAULT_WHEELSET_X_M)
    # the track one evaluation covers: the wheelbase plus the longest step's travel
    reach_m = max(x) - min(x) + config["speed_mps"] * MAX_STEP_NS * 1e-9
    build = nodes = step = 0
    where: list[str] = []
    for table, path in tables:
        components, bands = len(table.get("components", COMPONENTS)), table.get("bands", DEFAULT_BANDS)
        terms = components * bands
        dx = table.get("table_dx_m", default_table_dx_m(table.get("wavelength_min_m", WAVELENGTH_MIN_M)))
        if dx > 0.0:
            n = table_build_nodes(reach_m, dx)
            build += terms * n
            nodes += table_nodes_bound(reach_m, dx)
            where.append(f"{path}: {bands} bands × {components} components × {n} nodes of {dx:g} m")
        else:
            step += terms * POSITIONS_PER_EVALUATION
    detail = f" ({'; '.join(where)}; reach {reach_m:.4g} m)"
    if build > TABLE_BUILD_TERMS_MAX:
        raise ValueError(
            f"track.stochastic costs {build:,} cosine terms to tabulate, over the limit "
            f"TABLE_BUILD_TERMS_MAX = {TABLE_BUILD_TERMS_MAX:,}{detail}: use fewer bands or "
            "components, or a larger table_dx_m"
        )
    if nodes > TABLE_NODES_MAX:
        raise ValueError(
            f"track.stochastic needs {nodes:,} table nodes, over the limit TABLE_NODES_MAX = "
            f"{TABLE_NODES_MAX:,}{detail}: use a larger table_dx_m"
        )
    if step > STEP_TERMS_MAX:
        raise ValueError(
            f"track.stochastic with table_dx_m = 0 sums {step:,} cosine terms per evaluation, over "
            f"the limit STEP_TERMS_MAX = {STEP_TERMS_MAX:,}: use fewer bands or components, or a table"
        )


def number(value: Any, name: str, *, ge: float | None = None) -> float:
    """A Python argument that no schema describes: a finite real number (not bool) >= `ge`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or math.isnan(value):
        raise ValueError(f"{name} must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if math.isinf(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if ge is not None and not v >= ge:
        raise ValueError(f"{name} must be >= {ge:g}, got {value!r}")
    return v
