"""Multi-point wheel–rail contact on real profiles (S1002/60E1 or measured): the contact geometry
table of wheel_rail_geometry.py, built once per configuration, interpolated per wheel and step in
the compiled kernel `contact._profile_contact`. Decisions and numbers: docs/contact.md, section
"Profile contact in the service (2026-12-18)".

Per wheel three points: the lowest point of the tread's field side (s ≥ s_t), of its flange side
(s_f ≤ s < s_t) and of the flange (s < s_f), s_f where the wheel profile reaches 45°
(`wheel_rail_geometry.flange_split_s_m`), s_t(y) on the gap's crest between two tread minima of
equal height (`tread_split_s_m`; none on a profile without such a pair: the flange side then has
no point), so both minima carry load with their own gaps (docs/contact.md, "Both tread minima as
points"). For each table row (lateral displacement y of the wheelset relative to the track,
every 0.05 mm over ±15 mm) the table holds the rigid pose — centre height h0(y), roll φ0(y) with
both wheels touching — and per point its vertical gap g above that touch, contact angle γ,
rolling radius r, lateral arm a from the wheelset centre, G = a − r tanγ (a roll dφ about the
axle opens the gap by G dφ), and the Hertz and Kalker constants of its curvatures. Everything is
interpolated linearly in y (one index, no search); within a cell every quantity is linear, so the
derivatives below are exact there.

With relative state q = (z, y, φ, ψ), side s = ±1, the vertical gap about the rigid pose and the
penetration along the point's normal are

    D = g(y) + (z − h0(y)) + s G(y) (φ − φ0(y)),        δ = −cosγ(y) D,

N = C_H(y) ⟨δ⟩^1.5 and Q_N = −N ∂δ/∂q; on the table's pose the lateral slope is ∂δ/∂y = s sinγ
(both surfaces touch with equal slopes), the cone's. Creepages and tangential forces as the cone's
(contact.py) with the point's own γ, r, a:

    ξ_x = −(r − r_m(y))/r0 − s a ψ̇/V          r_m the mean first-point radius (the wheelset
    ξ_y = [cosγ (ẏ + r φ̇ − V ψ) + s sinγ (ż + s a φ̇)]/V      spins at V/r_m: no spin DOF)
    φ   = cosγ ψ̇/V − s sinγ/r
    Q  += F_x (0, 0, 0, −s a) + F_y (s sinγ, cosγ, r cosγ + a sinγ, 0) + M_z (0, 0, 0, cosγ)

The Jacobians include every y-dependence (of γ, r, a, G, C_H, f_ij, h0, φ0). Neglected: yaw in
the geometry (not in the table), the roll deviation φ − φ0's effect on the contact positions and
radii (its effect on the gap is kept), normal damping (refused with a profile).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from track_service.physics import contact as _c
from track_service.physics.contact import WheelsetContact
from track_service.physics.hertz import HertzShape, hertz_shape
from track_service.physics.kalker import RATIO_NODES, kalker_coefficients
from track_service.physics.parameters import ContactParameters

# The Hertz and Kalker constants are a moving mean over ±0.4 mm of y about a point's jumps: where
# the field-side tread point jumps between two minima kept as one point (S1002/60E1: ±0.23 mm, one
# conformal patch) its curvatures, hence C_H, change by 2× within one 0.05 mm cell, and a wheelset
# crossing it at 0.05 m/s had its vertical Hertz mode kicked to contact loss; the load shares
# between both minima over ≈ 0.8 mm there (docs/contact.md). Elsewhere (±4.98 mm: two points) the
# rows' own constants.
HERTZ_SMOOTHING_M = 0.4e-3
POINT_JUMP_M = 1e-3  # a tread point moving ≥ 1 mm on the wheel within one row jumps (the mean's place)
NO_POINT_GAP_M = 1.0  # the gap given to a point a row does not have (never in contact)
# The approach at which the points' creep coefficients weight the wheelset's mean rolling radius:
# ≈ the static Hertz approach (77 µm on S1002/60E1 at 94.6 kN), as the geometry's two-point tolerance.
REFERENCE_APPROACH_M = 1e-4
# Hertz needs B/A within what the shape equation resolves; Kalker's table covers a/b 0.1 … 10.
CURVATURE_RATIO_BOUNDS = (1e-3, 1e3)
_A_OVER_B_BOUNDS = (float(RATIO_NODES[0]), float(RATIO_NODES[-1]))


@dataclass(frozen=True)
class ProfileTable:
    """The kernels' constants (PC_SIZE + rows × P_COLUMNS: the grid and parameters, then the
    table) and `table`, a (rows, P_COLUMNS) view of its rows, with the geometry behind it."""

    table: np.ndarray
    constants: np.ndarray
    y_m: np.ndarray
    flange_clearance_m: tuple[float, float]  # first flange touch to the left (+), right (−)


@lru_cache(maxsize=8)
def build_table(params: ContactParameters) -> ProfileTable:
    """The table for `params.profile` (not None); a few seconds, cached per parameters."""
    from track_service.physics.profiles import rail_named, wheel_named
    from track_service.physics.wheel_rail_geometry import (
        contact_geometry,
        flange_contact_onset_m,
        flange_split_s_m,
        parse_inclination,
        pose_gaps,
        region_points,
        tread_split_s_m,
    )

    spec = params.profile
    if spec is None:
        raise ValueError("build_table needs contact.profile")
    wheel, rail = wheel_named(spec.wheel, spec.flange_thickness_m), rail_named(spec.rail)
    geometry = contact_geometry(
        wheel,
        rail,
        nominal_radius_m=params.wheel_radius_m,
        gauge_m=spec.gauge_m,
        back_to_back_m=spec.back_to_back_m,
        inclination_rad=parse_inclination(spec.inclination),
    )
    split = flange_split_s_m(wheel)
    n = geometry.y_m.size
    table: np.ndarray = np.zeros((n, _c.P_COLUMNS))
    table[:, _c.P_H0] = geometry.centre_height_m
    table[:, _c.P_PHI0] = geometry.roll_rad
    absent = {k: np.full((n, 2), np.nan) for k in (*_POINT_KEYS, "wheel_s_m", "gap_m", "at_end")}
    tread_split = None
    if split is None:  # no flange: the table's first point is the tread's
        field = {k: getattr(geometry, k) for k in (*_POINT_KEYS, "wheel_s_m")}
        field["gap_m"] = np.zeros((n, 2))
        field["at_end"] = np.zeros((n, 2))
        slots = [field, absent, absent]
    else:
        gaps = pose_gaps(geometry, wheel, rail)
        tread_split = tread_split_s_m(geometry, gaps, split)
        if tread_split is None:  # one tread point
            field, flange = region_points(geometry, gaps, [split])
            slots = [field, absent, flange]
        else:
            slots = region_points(geometry, gaps, [tread_split, split])
    g = params.shear_modulus_Pa * params.creep_scale
    mirror = np.array([1.0, -1.0])
    smoothing_rows = round(HERTZ_SMOOTHING_M / (geometry.y_m[1] - geometry.y_m[0]))
    weights = np.zeros((n, 2, _c.P_SLOTS))  # f11 at the reference approach: the mean radius
    radii = np.zeros((n, 2, _c.P_SLOTS))
    for point, columns in enumerate(slots):
        missing = ~np.isfinite(columns["gap_m"]) | ~np.isfinite(columns["contact_angle_rad"])
        for side in range(2):
            base = _c.P_POINTS + _c.P_WIDTH * (_c.P_SLOTS * side + point)
            gone = missing[:, side]
            pick = {k: np.where(gone, slots[0][k][:, side], columns[k][:, side]) for k in _POINT_KEYS}
            gamma = pick["contact_angle_rad"]
            radius = pick["rolling_radius_m"]
            arm = mirror[side] * (pick["contact_y_m"] - geometry.y_m)
            gap = np.where(gone, NO_POINT_GAP_M, columns["gap_m"][:, side])
            table[:, base + _c.P_GAP] = gap
            table[:, base + _c.P_COS] = np.cos(gamma)
            table[:, base + _c.P_SIN] = np.sin(gamma)
            table[:, base + _c.P_RADIUS] = radius
            table[:, base + _c.P_ARM] = arm
            table[:, base + _c.P_ROLL_ARM] = arm - radius * np.tan(gamma)
            table[:, base + _c.P_GAMMA] = gamma
            hertz = _hertz_columns(
                0.5 * pick["wheel_longitudinal_curvature_per_m"],
                0.5 * (pick["wheel_transverse_curvature_per_m"] + pick["rail_transverse_curvature_per_m"]),
                params,
                g,
            )
            if point == _c.P_FLANGE:  # as before the tread's split (2026-12-18): every row
                for offset, values in hertz.items():
                    table[:, base + offset] = _moving_mean(values, smoothing_rows, np.ones(n, dtype=bool))
            else:
                # a point at its part's end is no minimum (its curvatures are not a contact's, at a
                # crest of the gap not even convex): the mean leaves it out, and it takes the
                # constants of the nearest row where the part has a minimum; the mean is taken
                # only about the point's own jumps (tapered over twice its width)
                minimum = ~gone & ~(np.nan_to_num(columns["at_end"][:, side], nan=1.0) > 0.0)
                near = _near_jumps(geometry.y_m, columns["wheel_s_m"][:, side], minimum)
                for offset, values in hertz.items():
                    mean = _moving_mean(values, smoothing_rows, minimum)
                    table[:, base + offset] = np.where(minimum, values + near * (mean - values), mean)
            approach = np.maximum(REFERENCE_APPROACH_M - np.cos(gamma) * gap, 0.0)
            weights[:, side, point] = table[:, base + _c.P_K11] * approach
            radii[:, side, point] = radius
    # the wheelset spins at V/r_m (no spin DOF): r_m the mean over both wheels of each wheel's
    # radius weighted by its points' f11 at the reference approach (the free-rolling spin of the
    # rigid pose under about the static load), continuous in y as the points' gaps are
    per_wheel = (weights * radii).sum(axis=2) / np.maximum(weights.sum(axis=2), 1e-300)
    table[:, _c.P_RM] = per_wheel.mean(axis=1)
    if not np.all(np.isfinite(table)):
        raise ValueError("the profile contact table has non-finite entries")
    constants = np.zeros(_c.PC_SIZE + table.size)
    constants[_c.PC_SIZE :] = table.ravel()
    table = constants[_c.PC_SIZE :].reshape(table.shape)
    constants[_c.PC_Y0] = geometry.y_m[0]
    constants[_c.PC_INV_DY] = 1.0 / (geometry.y_m[1] - geometry.y_m[0])
    constants[_c.PC_ROWS] = n
    constants[_c.PC_R0] = params.wheel_radius_m
    constants[_c.PC_MU] = params.friction_coefficient
    constants[_c.PC_LAM] = params.conicity
    constants[_c.PC_B0] = params.contact_half_distance_m
    return ProfileTable(table, constants, geometry.y_m, flange_contact_onset_m(geometry))


_POINT_KEYS = (
    "contact_y_m",
    "rolling_radius_m",
    "contact_angle_rad",
    "wheel_longitudinal_curvature_per_m",
    "wheel_transverse_curvature_per_m",
    "rail_transverse_curvature_per_m",
)


def _hertz_columns(
    A: np.ndarray, B: np.ndarray, params: ContactParameters, shear_Pa: float
) -> dict[int, np.ndarray]:
    """C_H, a and b per √δ, and the Kalker constants k11, k22 (×δ), k23 (×δ^1.5), k33 (×δ²) per
    row: B/A clamped to CURVATURE_RATIO_BOUNDS (conformal contact is not Hertzian), a/b to
    Kalker's 0.1 … 10 for the coefficients (docs/contact.md)."""
    lo, hi = CURVATURE_RATIO_BOUNDS
    B = np.clip(B, lo * A, hi * A)
    shapes = [
        _shape(float(a_i), float(b_i), params.youngs_modulus_Pa, params.poisson_ratio)
        for a_i, b_i in zip(A, B, strict=True)
    ]
    c_h = np.array([shape.stiffness_constant for shape in shapes])
    a_sqrt, b_sqrt = _c.semi_axes_per_sqrt_m(
        c_h, [shape.a_per_cbrt_N for shape in shapes], [shape.b_per_cbrt_N for shape in shapes]
    )
    kalker = kalker_coefficients(np.clip(a_sqrt / b_sqrt, *_A_OVER_B_BOUNDS), params.poisson_ratio)
    k11, k22, k23, k33 = _c.creep_constants(a_sqrt, b_sqrt, kalker, shear_Pa)
    out = {_c.P_CH: c_h, _c.P_A_SQRT: a_sqrt, _c.P_B_SQRT: b_sqrt}
    out.update({_c.P_K11: k11, _c.P_K22: k22, _c.P_K23: k23, _c.P_K33: k33})
    return out


def _near_jumps(y_m: np.ndarray, s_m: np.ndarray, minimum: np.ndarray) -> np.ndarray:
    """The weight of the moving mean per row: 1 within HERTZ_SMOOTHING_M of a jump of the point's
    position on the wheel (≥ POINT_JUMP_M between two rows where it is a minimum), falling linearly
    to 0 at twice that distance; 0 far from every jump."""
    step = np.abs(np.diff(np.nan_to_num(s_m)))
    jumps = np.flatnonzero((step >= POINT_JUMP_M) & minimum[:-1] & minimum[1:])
    weight = np.zeros(y_m.size)
    for k in jumps:
        centre = 0.5 * (y_m[k] + y_m[k + 1])
        far = (np.abs(y_m - centre) - HERTZ_SMOOTHING_M) / HERTZ_SMOOTHING_M
        weight = np.maximum(weight, np.clip(1.0 - far, 0.0, 1.0))
    return weight


def _moving_mean(values: np.ndarray, half_width: int, keep: np.ndarray) -> np.ndarray:
    """Mean over the rows i − half_width … i + half_width where `keep` holds (the ends repeated),
    at the rows where it holds; the other rows take the nearest such row's mean."""
    if not np.any(keep):
        return values
    kernel = np.ones(2 * half_width + 1)

    def window_sum(a: np.ndarray) -> np.ndarray:
        padded = np.concatenate([np.full(half_width, a[0]), a, np.full(half_width, a[-1])])
        return np.convolve(padded, kernel, mode="valid")

    mean = window_sum(np.where(keep, values, 0.0)) / np.maximum(window_sum(keep.astype(float)), 1.0)
    index = np.arange(values.size)
    rows = np.flatnonzero(keep)
    after = rows[np.clip(np.searchsorted(rows, index), 0, rows.size - 1)]
    before = rows[np.clip(np.searchsorted(rows, index) - 1, 0, rows.size - 1)]
    return mean[np.where(np.abs(before - index) < np.abs(after - index), before, after)]


@lru_cache(maxsize=4096)
def _shape(A: float, B: float, youngs_modulus_Pa: float, poisson_ratio: float) -> HertzShape:
    return hertz_shape(A, B, youngs_modulus_Pa, poisson_ratio)


class ProfileContactModel:
    """ContactModel's interface for the profile contact, three points per wheel (module docstring)."""

    def __init__(self, params: ContactParameters) -> None:
        if params.normal_damping_Nspm > 0.0:
            raise ValueError("contact.normal_damping_Nspm is not supported with contact.profile (use 0)")
        self.params = params
        self.profile = build_table(params)
        self._table = self.profile.table
        self._constants = self.profile.constants
        centre = int(np.argmin(np.abs(self.profile.y_m)))
        row = self._table[centre]
        tread = _c.P_POINTS  # left wheel's tread point at y = 0
        self.cos_gamma = float(row[tread + _c.P_COS])
        self.sin_gamma = float(row[tread + _c.P_SIN])
        self._c_h = float(row[tread + _c.P_CH])

    def approach_for_normal_force(self, normal_force_N: float) -> float:
        """δ of the centred wheelset's tread point carrying N (its Hertz constant)."""
        return float((normal_force_N / self._c_h) ** (2.0 / 3.0))

    def penetration_m(self, relative_displacement: np.ndarray) -> np.ndarray:
        """δ (4, 2) of the tread, the larger of its two points' (every point's:
        `evaluate(...).penetration_m`)."""
        zero = np.zeros((4, 4))
        points = self.evaluate(relative_displacement, zero, np.zeros(4), 0.0).penetration_m
        return np.asarray(points[:, :, : _c.P_FLANGE].max(axis=2))

    def evaluate(
        self,
        relative_displacement: np.ndarray,
        relative_velocity: np.ndarray,
        yaw_rate_radps: np.ndarray,
        speed_mps: float,
    ) -> WheelsetContact:
        """As ContactModel.evaluate; `penetration_m` is (4, 2, 3): wheelset, side, slot
        (contact.P_TREAD_FIELD, P_TREAD_FLANGE, P_FLANGE)."""
        return _c.evaluate_kernel(
            _c._profile_contact,
            self._constants,
            relative_displacement,
            relative_velocity,
            yaw_rate_radps,
            speed_mps,
            (4, 2, _c.P_SLOTS),
        )

    def evaluate_on_track_into(
        self,
        geometry: np.ndarray,
        speed_mps: float,
        displacement: np.ndarray,
        velocity: np.ndarray,
        out: np.ndarray,
        in_contact: np.ndarray,
    ) -> None:
        """As ContactModel.evaluate_on_track_into (unchecked arrays)."""
        _c._profile_on_track(
            self._constants, geometry, float(speed_mps), displacement, velocity, out, in_contact
        )

    @property
    def constants(self) -> np.ndarray:
        """The kernels' first argument (not to be written): `contact._profile_on_track` takes the
        arguments of `contact._on_track` with these constants (the table inside)."""
        return self._constants

    def on_track_kernel(self) -> Any:
        """As ContactModel.on_track_kernel: `contact._profile_on_track`'s dispatcher, called with
        `self.constants` and the cone kernel's other arguments."""
        return _c.dispatcher(_c._profile_on_track)
