"""Contact geometry pre-processor: for a wheelset on two rails, tabulated against its lateral
displacement y, the contact points on both wheels and rails, rolling radii, contact angles,
principal curvatures (for Hertz), the wheelset's roll and height, and a second (flange) contact
point where the surfaces come within a tolerance of touching twice. Built once per wheel/rail
combination (numpy, vectorised over y), interpolated later. Method and numbers: docs/contact.md,
section "Profiles and contact geometry (2026-12-18)".

Frames (REP 103 as contact.py): track y left, z up; wheelset roll φ positive lifts the left side;
side 0 = left (y > 0), side 1 = right. The right side is computed as the left one of the mirrored
problem (y → −y, φ → −φ). Rigid wheelset, no yaw (the tabulated geometry is the 2-D section
through the axle), vertical-gap method: at the first touch the gap Z_wheel − Z_rail of each wheel
is minimal where both surfaces have the same slope, i.e. the contact point of rigid profiles.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from track_service.physics.conicity import equivalent_conicity_of_delta_r
from track_service.physics.profiles import MM, RailProfile, WheelProfile

GAUGE_POINT_DEPTH_M = 14.0 * MM  # the gauge is measured 14 mm below the rail top (EN 13848-1)
GRID_STEP_M = 5e-5  # 0.05 mm: the lateral grid of the gap search (refined by a parabola)
TWO_POINT_TOLERANCE_M = 1e-4  # a second minimum within 0.1 mm (≈ static Hertz approach) counts
SECOND_POINT_KEEP_M = 1e-3  # second minima up to 1 mm above the first are tabulated
SECOND_POINT_SEPARATION_M = 2e-3  # and only if they lie ≥ 2 mm from the first one
# Two tread minima keep a point each if the gap's crest between them, where the contact jumps,
# stands ≥ 20 µm above the higher one: S1002/60E1 at ±4.98 mm 41 µm (each minimum vanishes 120 and
# 176 µm above the touch, unloaded), at ±0.23 mm 4 µm (they vanish 8 and 20 µm above it, under the
# static approach of 77 µm: one conformal patch, one point). docs/contact.md (2026-12-18).
TREAD_SPLIT_HUMP_M = 2e-5
_CREST_STEP_M = 1e-3  # the crest moves ≤ 0.8 mm per 0.05 mm row on S1002/60E1
FLANGE_ANGLE_RAD = math.radians(45.0)  # a contact steeper than this is on the flange
_ROLL_TOLERANCE_M = 1e-12
_ROLL_ITERATIONS = 80
_ROLL_BRACKET_RAD = 1e-10
_MAX_ROLL_STEP_RAD = 2e-3


def parse_inclination(text: str) -> float:
    """The inclination angle β in rad from "1:N" (tan β = 1/N), "0", or a decimal tan β."""
    t = text.strip()
    try:
        if ":" in t:
            a, b = (float(v) for v in t.split(":", 1))
            if not (a >= 0.0 and b > 0.0 and math.isfinite(a) and math.isfinite(b)):
                raise ValueError
            value = a / b
        else:
            value = float(t)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError
    except ValueError:
        raise ValueError(f"rail inclination must be '1:N' (e.g. 1:40, 1:20) or 0, got '{text}'") from None
    if value > 0.1:
        raise ValueError(f"rail inclination {text} is steeper than 1:10; the standard ones are 1:40, 1:20, 0")
    return math.atan(value)


@dataclass(frozen=True)
class ContactGeometryTable:
    """The tabulated geometry; per-wheel arrays are (n, 2) = (y, side left/right).

    Contact points: `wheel_s_m` on the wheel profile (its s frame), `rail_t_m` on the rail
    profile (its t frame, + field side), `contact_y_m` in the track frame. Second point: the same
    with a `second_` prefix, NaN where there is none; `second_gap_m` its gap above the first.
    Curvatures (1/m, + convex): wheel in the rolling direction cos γ / r, wheel and rail across.
    """

    y_m: np.ndarray
    roll_rad: np.ndarray
    centre_height_m: np.ndarray  # wheelset centre height at first touch, relative to y = 0
    wheel_s_m: np.ndarray
    rail_t_m: np.ndarray
    contact_y_m: np.ndarray
    rolling_radius_m: np.ndarray
    contact_angle_rad: np.ndarray
    wheel_longitudinal_curvature_per_m: np.ndarray
    wheel_transverse_curvature_per_m: np.ndarray
    rail_transverse_curvature_per_m: np.ndarray
    second_gap_m: np.ndarray
    second_wheel_s_m: np.ndarray
    second_rail_t_m: np.ndarray
    second_contact_y_m: np.ndarray
    second_rolling_radius_m: np.ndarray
    second_contact_angle_rad: np.ndarray
    second_wheel_longitudinal_curvature_per_m: np.ndarray
    second_wheel_transverse_curvature_per_m: np.ndarray
    second_rail_transverse_curvature_per_m: np.ndarray
    # configuration
    wheel: str
    rail: str
    nominal_radius_m: float  # the left wheel's (the right one's: right_nominal_radius_m)
    contact_half_distance_m: float  # e: half the distance of the tread datums (0.75 m nominal)
    gauge_m: float
    back_to_back_m: float
    inclination_rad: float
    roll: bool
    right_nominal_radius_m: float

    @property
    def delta_r_m(self) -> np.ndarray:
        """Rolling radius difference r_L − r_R at the (first) contact points."""
        return self.rolling_radius_m[:, 0] - self.rolling_radius_m[:, 1]

    @property
    def two_point(self) -> np.ndarray:
        """(n, 2) bool: a second point within TWO_POINT_TOLERANCE_M of touching."""
        return np.nan_to_num(self.second_gap_m, nan=np.inf) <= TWO_POINT_TOLERANCE_M


@dataclass(frozen=True)
class _Side:
    """One wheel over one rail, the left one in the track frame (the right one mirrored)."""

    wheel: WheelProfile
    rail_y: np.ndarray  # rail surface in the track frame, strictly increasing y
    rail_z: np.ndarray
    rail_slope: np.ndarray  # dz/dy in the track frame
    rail_t: np.ndarray  # the rail profile's own t at each sample
    rail_curvature: np.ndarray  # + convex
    datum_m: float  # lateral position of the tread datum in the wheelset frame
    r0: float


def _placed_rail(
    rail: RailProfile, gauge_m: float, beta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The left rail inclined by β towards the track centre and placed so that its gauge point
    (innermost point 14 mm below the top, track frame) is at y = gauge/2."""
    c = rail.curve
    cb, sb = math.cos(beta), math.sin(beta)
    y = c.x_m * cb - c.z_m * sb
    z = c.x_m * sb + c.z_m * cb
    z = z - z.max()
    slope_angle = beta + np.arctan(c.slope)
    # the samples a wheel can touch: the surface as a function z(y), up to 85° steep
    keep = np.abs(slope_angle) < math.radians(85.0)
    keep &= np.concatenate(([True], np.diff(y) > 0.0))
    inner = np.flatnonzero(keep)
    if inner.size < 10:
        raise ValueError("the rail profile has no surface a wheel can touch")
    gauge_side = (c.x_m < c.x_m[int(np.argmax(z))]) & (z >= -GAUGE_POINT_DEPTH_M)
    if not np.any(gauge_side) or z.min() > -GAUGE_POINT_DEPTH_M:
        raise ValueError("the rail profile does not reach 14 mm below its top: no gauge point")
    y_gauge = float(y[gauge_side].min())
    shift = 0.5 * gauge_m - y_gauge
    curvature = -c.second_derivative_per_m / (1.0 + c.slope**2) ** 1.5
    return (
        y[inner] + shift,
        z[inner],
        np.tan(slope_angle[inner]),
        c.x_m[inner],
        curvature[inner],
    )


def _sides(
    wheel: WheelProfile,
    rail: RailProfile,
    right_wheel: WheelProfile | None,
    right_rail: RailProfile | None,
    gauge_m: float,
    back_to_back_m: float,
    inclination_rad: float,
    nominal_radius_m: float,
    right_nominal_radius_m: float,
) -> list[_Side]:
    """The left and right (mirrored) wheel over rail."""
    sides = []
    for w, r, r0 in (
        (wheel, rail, nominal_radius_m),
        (right_wheel or wheel, right_rail or rail, right_nominal_radius_m),
    ):
        placed = _placed_rail(r, gauge_m, inclination_rad)
        datum = 0.5 * back_to_back_m - w.back_face_s_m
        rail_y, rail_z, rail_slope, rail_t, rail_curvature = placed
        sides.append(_Side(w, rail_y, rail_z, rail_slope, rail_t, rail_curvature, datum, r0))
    return sides


def _wheel_at(side: _Side, Y: np.ndarray, y: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wheel surface height at track positions Y (wheelset centre at height 0) and the profile
    coordinate s there; NaN height off the profile. Y (…, m), y and φ broadcast against it."""
    c = side.wheel.curve
    cp, sp = np.cos(phi), np.sin(phi)
    eta = (Y - y - side.r0 * sp) / cp
    for _ in range(3):  # Y = y + η cos φ + r(η) sin φ, a contraction (|r'| sin φ ≪ 1)
        rise = np.interp(eta - side.datum_m, c.x_m, c.z_m)
        eta = (Y - y - (side.r0 + rise) * sp) / cp
    s = eta - side.datum_m
    radius = side.r0 + np.interp(s, c.x_m, c.z_m)
    z = eta * sp - radius * cp
    off = (s < c.x_m[0]) | (s > c.x_m[-1])
    return np.where(off, np.nan, z), s


@dataclass
class _Minimum:
    gap: np.ndarray
    y: np.ndarray


def _refine(g: np.ndarray, i: np.ndarray, Y: np.ndarray) -> _Minimum:
    """Parabola through the samples i−1, i, i+1 of each row: the minimum's gap and position."""
    rows = np.arange(g.shape[0])
    i = np.clip(i, 1, g.shape[1] - 2)
    gm, g0, gp = g[rows, i - 1], g[rows, i], g[rows, i + 1]
    curv = gm - 2.0 * g0 + gp
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.where(curv > 0.0, 0.5 * (gm - gp) / curv, 0.0)
    d = np.clip(np.nan_to_num(d), -1.0, 1.0)
    h = Y[1] - Y[0]
    return _Minimum(g0 - 0.25 * (gm - gp) * d, Y[i] + d * h)


def _gaps(side: _Side, Y: np.ndarray, y: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """(n, m) vertical gap wheel − rail on the grid Y; +inf where either surface is absent."""
    zw, _ = _wheel_at(side, Y[None, :], y[:, None], phi[:, None])
    zr = np.interp(Y, side.rail_y, side.rail_z)
    g = zw - zr[None, :]
    return np.where(np.isnan(g), np.inf, g)


def _point(side: _Side, Yc: np.ndarray, y: np.ndarray, phi: np.ndarray) -> dict[str, np.ndarray]:
    """Everything at the contact positions Yc (track frame) of one side."""
    c = side.wheel.curve
    _, s = _wheel_at(side, Yc, y, phi)
    rise, dw, d2w = c.at(s)
    slope = np.interp(Yc, side.rail_y, side.rail_slope)
    gamma = np.arctan(slope)
    radius = side.r0 + rise
    return {
        "wheel_s_m": s,
        "rail_t_m": np.interp(Yc, side.rail_y, side.rail_t),
        "contact_y_m": Yc,
        "rolling_radius_m": radius,
        "contact_angle_rad": gamma,
        "wheel_longitudinal_curvature_per_m": np.cos(gamma) / radius,
        # the surface is z = −r: convex towards the rail where r'' < 0
        "wheel_transverse_curvature_per_m": -d2w / (1.0 + dw**2) ** 1.5,
        "rail_transverse_curvature_per_m": np.interp(Yc, side.rail_y, side.rail_curvature),
    }


def _solve_roll(
    solve: Callable[[np.ndarray, np.ndarray], list[tuple[np.ndarray, _Minimum]]],
    sides: list[_Side],
    y: np.ndarray,
) -> np.ndarray:
    """The roll φ(y) at which both wheels touch: f(φ) = g_L − g_R = 0, vectorised over y.

    Newton with the exact derivative: a roll dφ about the axle moves the wheel's contact point
    (lateral arm a from the axle, height −r below it) by dφ (r, a), so at a fixed track position
    the gap grows by (a − r tanγ) dφ — negative on a steep flange, where the roll pushes the
    flange into the rail; the right side is mirrored (φ → −φ). f increases through the physical
    root (the wheelset rests on both rails), so every iterate also narrows a bracket; a step
    that leaves it, or that does not halve |f| (a contact point switching between two minima
    makes f kinked and Newton cycle), is replaced by bisection.
    """
    phi = np.zeros_like(y)
    lo = np.full_like(y, -np.inf)
    hi = np.full_like(y, np.inf)
    previous = np.full_like(y, np.inf)
    rows = np.arange(y.size)  # iterate only the rows not yet converged
    f = np.zeros(0)
    for _ in range(_ROLL_ITERATIONS):
        (_, left), (_, right) = solve(phi, rows)
        f = left.gap - right.gap
        if not np.all(np.isfinite(f)):
            off = y[rows[~np.isfinite(f)]]
            raise ValueError(
                f"a wheel leaves its rail at y = {off[0] * 1e3:+.2f} mm: the profiles do not cover "
                "the displacement"
            )
        p = phi[rows]
        lo[rows] = np.where(f < 0.0, np.maximum(lo[rows], p), lo[rows])
        hi[rows] = np.where(f > 0.0, np.minimum(hi[rows], p), hi[rows])
        # converged, or bracketed to 1e-10 rad: f jumps there by the gap search's resolution
        # (the parabola through grid samples; ~1e-7 m on a 2 mm crown, ~1e-12 m on 60E1)
        done = (np.abs(f) < _ROLL_TOLERANCE_M) | (hi[rows] - lo[rows] < _ROLL_BRACKET_RAD)
        if np.all(done):
            return phi
        derivative = sum(
            (m.y - sg * y[rows]) - np.interp(m.y, s.rail_y, s.rail_slope) * s.r0
            for m, s, sg in ((left, sides[0], 1.0), (right, sides[1], -1.0))
        )
        newton = p + np.clip(-f / derivative, -_MAX_ROLL_STEP_RAD, _MAX_ROLL_STEP_RAD)
        a, b = lo[rows], hi[rows]
        bracketed = np.isfinite(a) & np.isfinite(b)
        poor = ~((newton > a) & (newton < b)) | (np.abs(f) > 0.5 * previous[rows])
        middle = 0.5 * (np.where(bracketed, a, 0.0) + np.where(bracketed, b, 0.0))
        step = np.where(bracketed & poor, middle, newton)
        previous[rows] = np.abs(f)
        phi[rows[~done]] = step[~done]
        rows = rows[~done]
    raise ValueError(f"the wheelset's roll did not converge (residual {np.max(np.abs(f)):.3g} m)")


def contact_geometry(
    wheel: WheelProfile,
    rail: RailProfile,
    *,
    nominal_radius_m: float = 0.46,
    gauge_m: float = 1.435,
    back_to_back_m: float = 1.360,
    inclination_rad: float = math.atan(1.0 / 40.0),
    y_max_m: float = 15e-3,
    dy_m: float = 5e-5,
    roll: bool = True,
    right_wheel: WheelProfile | None = None,
    right_rail: RailProfile | None = None,
    right_nominal_radius_m: float | None = None,
) -> ContactGeometryTable:
    """Tabulate the contact geometry for y in [−y_max_m, y_max_m] every dy_m (both wheels and
    rails mirror images unless right_wheel/right_rail are given, in their own mirrored frames).

    With roll=True the wheelset's roll is solved so that both wheels touch (established codes'
    choice); with roll=False it stays level and only the lower wheel touches (rigid, unrolled).
    """
    if not (0.0 < dy_m <= 1e-3 and 0.0 < y_max_m <= 0.05):
        raise ValueError(f"need 0 < dy_m <= 1 mm and 0 < y_max_m <= 50 mm, got {dy_m!r}, {y_max_m!r}")
    if not (1.0 < back_to_back_m < gauge_m):
        raise ValueError(
            f"back-to-back {back_to_back_m * 1e3:g} mm must be below the gauge {gauge_m * 1e3:g} mm"
        )
    n_half = round(y_max_m / dy_m)
    y = np.arange(-n_half, n_half + 1) * dy_m
    sides = _sides(
        wheel,
        rail,
        right_wheel,
        right_rail,
        gauge_m,
        back_to_back_m,
        inclination_rad,
        nominal_radius_m,
        nominal_radius_m if right_nominal_radius_m is None else right_nominal_radius_m,
    )
    grids = [
        np.arange(s.rail_y[0], s.rail_y[-1], GRID_STEP_M) for s in sides
    ]  # the left side at +y, the right side mirrored: displacement −y, roll −φ
    signs = (1.0, -1.0)

    def solve(phi: np.ndarray, rows: np.ndarray) -> list[tuple[np.ndarray, _Minimum]]:
        out = []
        for side, Y, sg in zip(sides, grids, signs, strict=True):
            g = _gaps(side, Y, sg * y[rows], sg * phi[rows])
            out.append((g, _refine(g, np.argmin(g, axis=1), Y)))
        return out

    phi = np.zeros_like(y)
    if roll:
        phi = _solve_roll(solve, sides, y)
    result = solve(phi, np.arange(y.size))
    gaps = [m.gap for _, m in result]
    touch = np.minimum(gaps[0], gaps[1])
    columns: dict[str, list[np.ndarray]] = {}
    second_columns: dict[str, list[np.ndarray]] = {}
    second_gap = []
    for side, Y, sg, (g, first) in zip(sides, grids, signs, result, strict=True):
        for k, v in _point(side, first.y, sg * y, sg * phi).items():
            columns.setdefault(k, []).append(v)
        # a second local minimum, ≥ 2 mm away from the first, up to 1 mm above it
        interior = (g[:, 1:-1] < g[:, :-2]) & (g[:, 1:-1] <= g[:, 2:])
        far = np.abs(Y[None, 1:-1] - first.y[:, None]) >= SECOND_POINT_SEPARATION_M
        candidates = np.where(interior & far, g[:, 1:-1], np.inf)
        j = np.argmin(candidates, axis=1) + 1
        other = _refine(g, j, Y)
        above = other.gap - first.gap
        exists = np.isfinite(candidates.min(axis=1)) & (above <= SECOND_POINT_KEEP_M)
        second_gap.append(np.where(exists, above, np.nan))
        for k, v in _point(side, other.y, sg * y, sg * phi).items():
            second_columns.setdefault(k, []).append(np.where(exists, v, np.nan))
    mirror = np.array([1.0, -1.0])
    table = {k: np.column_stack(v) for k, v in columns.items()}
    second = {f"second_{k}": np.column_stack(v) for k, v in second_columns.items()}
    for d in (table, second):  # the right side's track y and the rail's t back to their frames
        key = "contact_y_m" if "contact_y_m" in d else "second_contact_y_m"
        d[key] = d[key] * mirror
    return ContactGeometryTable(
        y_m=y,
        roll_rad=phi,
        centre_height_m=-(touch - touch[n_half]),
        **table,
        second_gap_m=np.column_stack(second_gap),
        **second,
        wheel=wheel.name if right_wheel is None else f"{wheel.name}/{right_wheel.name}",
        rail=rail.name if right_rail is None else f"{rail.name}/{right_rail.name}",
        nominal_radius_m=nominal_radius_m,
        contact_half_distance_m=sides[0].datum_m,
        gauge_m=gauge_m,
        back_to_back_m=back_to_back_m,
        inclination_rad=inclination_rad,
        roll=roll,
        right_nominal_radius_m=sides[1].r0,
    )


# ---------------------------------------------------------------------------------------------
# Equivalent conicity (EN 15302) and flange clearance


def equivalent_conicity(table: ContactGeometryTable, amplitude_m: float, method: str = "klingel") -> float:
    """Equivalent conicity tan γ_e of the table's Δr(y) at the wheelset amplitude `amplitude_m`
    (EN 15302; half the peak-to-peak motion): `conicity.equivalent_conicity_of_delta_r`, where the
    method is described. Klingel's e and r0 cancel in it: the result depends on Δr(y) alone."""
    return equivalent_conicity_of_delta_r(table.y_m, table.delta_r_m, amplitude_m, method)


def flange_contact_onset_m(table: ContactGeometryTable) -> tuple[float, float]:
    """(y+, y−): the smallest displacements to the left (> 0) and right (< 0) at which a contact
    point steeper than 45° (the flange) touches — the first one or a second one within
    TWO_POINT_TOLERANCE_M. NaN where it does not happen within the table."""
    steep_first = table.contact_angle_rad >= FLANGE_ANGLE_RAD
    steep_second = table.two_point & (np.nan_to_num(table.second_contact_angle_rad) >= FLANGE_ANGLE_RAD)
    on_flange = steep_first | steep_second
    y = table.y_m
    left = np.flatnonzero(on_flange[:, 0] & (y > 0.0))
    right = np.flatnonzero(on_flange[:, 1] & (y < 0.0))
    return (
        float(y[left[0]]) if left.size else math.nan,
        float(y[right[-1]]) if right.size else math.nan,
    )


# ---------------------------------------------------------------------------------------------
# Tread and flange points for the service's two-point contact


def flange_split_s_m(wheel: WheelProfile) -> float | None:
    """Where the wheel's flange begins: the s nearest the tread datum, on the flange side, at which
    the profile is FLANGE_ANGLE_RAD steep; None for a wheel without a flange (a cone)."""
    c = wheel.curve
    steep = (c.x_m < 0.0) & (np.abs(c.slope) >= math.tan(FLANGE_ANGLE_RAD))
    if not wheel.flange or not np.any(steep):
        return None
    return float(c.x_m[np.flatnonzero(steep)[-1]])


@dataclass(frozen=True)
class PoseGap:
    """One side's gap wheel − rail at a table's rigid poses (y, roll), sampled on the rail's grid:
    what the tread split and the region points read, computed once per table (`pose_gaps`)."""

    side: _Side
    sign: float  # +1 the left side, −1 the right (mirrored: displacement −y, roll −φ)
    Y: np.ndarray  # (m,) the grid across the rail, track frame of the side
    gap: np.ndarray  # (n, m) wheel − rail; inf where either surface is absent
    s: np.ndarray  # (n, m) the wheel profile's coordinate over each grid point


def pose_gaps(table: ContactGeometryTable, wheel: WheelProfile, rail: RailProfile) -> list[PoseGap]:
    """The gap at `table`'s poses on both sides (left, right) for the wheel and rail it was built
    from (both sides the same profiles, as the profile contact's table has them)."""
    sides = _sides(
        wheel,
        rail,
        None,
        None,
        table.gauge_m,
        table.back_to_back_m,
        table.inclination_rad,
        table.nominal_radius_m,
        table.right_nominal_radius_m,
    )
    out = []
    for side, sg in zip(sides, (1.0, -1.0), strict=True):
        Y = np.arange(side.rail_y[0], side.rail_y[-1], GRID_STEP_M)
        zw, s = _wheel_at(side, Y[None, :], sg * table.y_m[:, None], sg * table.roll_rad[:, None])
        zr = np.interp(Y, side.rail_y, side.rail_z)
        out.append(PoseGap(side, sg, Y, np.where(np.isnan(zw), np.inf, zw - zr[None, :]), s))
    return out


def tread_split_s_m(
    table: ContactGeometryTable, gaps: Sequence[PoseGap], flange_split_s_m: float | None
) -> np.ndarray | None:
    """(n, 2): where each wheel's tread is split into a field-side and a flange-side part, per row,
    so that two tread minima of equal height each keep a point of their own (docs/contact.md,
    "Both tread minima as points"). At each jump of the first contact point on the tread
    (≥ SECOND_POINT_SEPARATION_M along the wheel) the gap has a crest between the two minima; the
    jump whose crest stands highest above the higher minimum is taken, if by ≥ TREAD_SPLIT_HUMP_M (a
    lower hump: one conformal patch, kept as one point). The split follows that crest (a local
    maximum of the gap) row by row while it exists and stays where it vanished beyond (there it
    merges with the minimum that vanishes: the part's lowest point passes continuously from the
    minimum to the part's end). None: no such jump (a cone; one tread point). `gaps`: pose_gaps of
    the table."""
    lower = -np.inf if flange_split_s_m is None else flange_split_s_m
    n = table.y_m.size
    out = np.empty((n, 2))
    for k, side_gap in enumerate(gaps):
        s = side_gap.s
        g = np.where(s < lower, np.inf, side_gap.gap)
        s_first = table.wheel_s_m[:, k]
        jumps = np.flatnonzero(
            (np.abs(np.diff(s_first)) >= SECOND_POINT_SEPARATION_M)
            & (s_first[:-1] >= lower)
            & (s_first[1:] >= lower)
        )
        best_hump, best_row, best_s = -np.inf, -1, 0.0
        for jump in jumps.tolist():
            ends = np.sort(
                [np.argmin(np.abs(s[jump] - s_first[jump])), np.argmin(np.abs(s[jump] - s_first[jump + 1]))]
            )
            crest = ends[0] + int(np.argmax(g[jump, ends[0] : ends[1] + 1]))
            hump = float(g[jump, crest] - max(g[jump, ends[0]], g[jump, ends[1]]))
            if hump > best_hump:
                best_hump, best_row, best_s = hump, jump, float(s[jump, crest])
        if best_hump < TREAD_SPLIT_HUMP_M:
            return None
        out[best_row, k] = best_s
        for rows in (range(best_row + 1, n), range(best_row - 1, -1, -1)):
            last = best_s
            following = True
            for row in rows:
                if following:
                    gr = g[row]
                    peak = (
                        np.flatnonzero((gr[1:-1] >= gr[:-2]) & (gr[1:-1] > gr[2:]) & np.isfinite(gr[1:-1]))
                        + 1
                    )
                    near = peak[np.abs(s[row, peak] - last) <= _CREST_STEP_M] if peak.size else peak
                    if near.size:
                        last = float(s[row, near[np.argmin(np.abs(s[row, near] - last))]])
                    else:
                        following = False  # the crest has merged with a vanishing minimum
                out[row, k] = last
    return out


def region_points(
    table: ContactGeometryTable, gaps: Sequence[PoseGap], splits_s_m: Sequence[float | np.ndarray]
) -> list[dict[str, np.ndarray]]:
    """Per part of the wheel (s ≥ splits[0], splits[1] ≤ s < splits[0], …, s < splits[−1];
    `splits_s_m` decreasing, each a number or per row and wheel (n, 2)) and wheel the lowest point
    of that part at the table's rigid poses (its y, roll and first touch), each a dict of the
    table's point columns (n, 2) plus `gap_m`, the vertical gap above the first touch (0 where that
    part carries the first point; inf, and the other columns NaN, where it has none), and `at_end`
    (1.0 where the lowest point is the part's end, no minimum).

    The split makes the points' identities continuous in y (a "first/second" pair swaps at every
    jump of the contact point), which an interpolated table needs; the lowest point of a fixed part
    has a gap continuous in y (where a minimum leaves the part, the part's end takes over).
    `gaps`: pose_gaps of the table."""
    y, phi = table.y_m, table.roll_rad
    n = y.size
    bounds = [np.broadcast_to(np.asarray(b, dtype=float), (n, 2)) for b in (np.inf, *splits_s_m, -np.inf)]
    parts = len(bounds) - 1
    regions: list[dict[str, list[np.ndarray]]] = [{} for _ in range(parts)]
    part_gaps: list[list[np.ndarray]] = [[] for _ in range(parts)]
    firsts = []
    for w, side_gap in enumerate(gaps):
        side, sg, Y, g, s = side_gap.side, side_gap.sign, side_gap.Y, side_gap.gap, side_gap.s
        firsts.append(_refine(g, np.argmin(g, axis=1), Y).gap)
        for k in range(parts):
            part = (s >= bounds[k + 1][:, w, None]) & (s < bounds[k][:, w, None])
            gp = np.where(part, g, np.inf)
            j = np.argmin(gp, axis=1)
            rows = np.arange(y.size)
            exists = np.isfinite(gp[rows, j])
            # refine by the parabola only inside the part (its end is a minimum of the part only)
            inner = exists & (j > 0) & (j < Y.size - 1)
            inner[inner] &= np.isfinite(gp[rows[inner], j[inner] - 1]) & np.isfinite(
                gp[rows[inner], j[inner] + 1]
            )
            refined = _refine(np.where(np.isfinite(gp), gp, 0.0), j, Y)
            gap = np.where(inner, refined.gap, gp[rows, j])
            at = np.where(inner, refined.y, Y[j])
            part_gaps[k].append(np.where(exists, gap, np.inf))
            for key, value in _point(side, at, sg * y, sg * phi).items():
                regions[k].setdefault(key, []).append(np.where(exists, value, np.nan))
            regions[k].setdefault("at_end", []).append(np.where(exists, (~inner).astype(float), np.nan))
    touch = np.minimum(firsts[0], firsts[1])
    mirror = np.array([1.0, -1.0])
    out = []
    for k in range(parts):
        d = {key: np.column_stack(v) for key, v in regions[k].items()}
        d["contact_y_m"] = d["contact_y_m"] * mirror
        d["gap_m"] = np.column_stack(part_gaps[k]) - touch[:, None]
        out.append(d)
    return out
