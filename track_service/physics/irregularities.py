"""Track irregularities: rail vertical and lateral offsets, per rail, at any track positions.

Every model is deterministic and vectorised: `evaluate(x_m)` takes an array of track positions
x [m] (x forward, PHYSICS_NOTES §5) and returns a `RailGeometry` with, for the left (+y) and right
rail, the vertical offset z_r (up +) and lateral offset y_r (left +) and their first and second
derivatives along x. Time rates follow from d/dt = V d/dx; the rail yaw is dy_r/dx.

Models (all amplitudes in m, phases in degrees; θ = 2πx/L + phase):
- vertical (harmonic, per rail): z_L = A sin θ, z_R = A sin(θ − lag). The right rail lags the
  left by `lag_deg`: a wheel meets each crest on the right rail later. Then the mean (bounce)
  input is A cos(lag/2) sin(θ − lag/2) and the cross-level z_L − z_R = 2A sin(lag/2) cos(θ − lag/2)
  (§5.1 writes the lag with the opposite sign of φ; the decomposition is the same).
- lateral alignment: y_L = y_R = A sin θ.
- cross-level: c = A sin θ (height difference z_L − z_R), z_L = +c/2, z_R = −c/2.
- gauge variation: g = A sin θ (widening +), y_L = +g/2, y_R = −g/2.
- hunting: the kinematic lateral/yaw input y_L = y_R = A cos θ (alignment with a cosine), with
  the wavelength given or Klingel's L_K = 2π √(r0 b0/λ) (§3.2, §5.1); the yaw is its slope.
- stochastic: FRA classes 1–6 or the German low/high spectra (§5.2), random-phase sums of cosines
  with a seeded generator (§5.3), combined to the rails like the harmonic models.
- any sum of these (`+`, `IrregularitySum`, or lists in `from_config`).

Evaluation: a model is flattened once (`CompiledIrregularity`) into arrays — its sinusoids, its
stochastic tables or cosine sums, each with the chain of lead-in ramps it sits in — that one
compiled kernel (`_accumulate`, numba) evaluates at all positions in one call. A subclass that
defines its own `accumulate` is called back from there, so it may be combined with the others.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from track_service.physics._jit import kernel
from track_service.physics.parameters import ContactParameters, klingel_wavelength_m

# Axes of RailGeometry.data: derivative order (value, d/dx, d²/dx²), direction, side, position.
VERTICAL, LATERAL = 0, 1
LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class RailGeometry:
    """Rail offsets at n positions. `data[order, direction, side, i]`: order 0 value [m],
    1 slope d/dx [-], 2 curvature d²/dx² [1/m]; direction 0 vertical, 1 lateral; side 0 left,
    1 right. The named properties are views of shape (2, n) = (side, position)."""

    data: np.ndarray

    @property
    def vertical_m(self) -> np.ndarray:
        return self.data[0, VERTICAL]

    @property
    def lateral_m(self) -> np.ndarray:
        return self.data[0, LATERAL]

    @property
    def vertical_slope(self) -> np.ndarray:
        return self.data[1, VERTICAL]

    @property
    def lateral_slope(self) -> np.ndarray:
        return self.data[1, LATERAL]

    @property
    def vertical_curvature_per_m(self) -> np.ndarray:
        return self.data[2, VERTICAL]

    @property
    def lateral_curvature_per_m(self) -> np.ndarray:
        return self.data[2, LATERAL]


class Irregularity:
    """A rail geometry model. The models of this module describe themselves to the compiled
    kernel (`_flatten`); a subclass may instead define `accumulate`, adding its contribution to an
    output array."""

    def accumulate(self, x_m: np.ndarray, out: np.ndarray) -> None:
        """Add this model's (3, 2, 2, n) contribution at the 1-D positions `x_m` to `out`."""
        self.compiled.accumulate(x_m, out)

    @cached_property
    def compiled(self) -> CompiledIrregularity:
        """This model flattened for the compiled kernel (built on first use)."""
        return CompiledIrregularity(self)

    def _flatten(self, plan: CompiledIrregularity, chain: _Chain) -> None:
        """Add this model to `plan` inside the lead-in ramps `chain`."""
        raise NotImplementedError(f"{type(self).__name__} must define accumulate")

    def evaluate(self, x_m: ArrayLike) -> RailGeometry:
        """Rail geometry at the positions `x_m` (flattened to 1-D)."""
        x = np.asarray(x_m, dtype=float).ravel()
        out = np.zeros((3, 2, 2, x.size))
        self.accumulate(x, out)
        return RailGeometry(out)

    def __add__(self, other: Irregularity) -> IrregularitySum:
        return IrregularitySum((self, other))


@dataclass(frozen=True)
class IrregularitySum(Irregularity):
    """The sum of several models (empty = perfect track)."""

    components: tuple[Irregularity, ...] = ()

    def _flatten(self, plan: CompiledIrregularity, chain: _Chain) -> None:
        for component in self.components:
            plan.add(component, chain)


@dataclass(frozen=True)
class LeadIn(Irregularity):
    """`inner` faded in along the track: zero before `start_m`, a smooth ramp to full amplitude
    over `length_m`, then unchanged. A run starts on undisturbed track, in static equilibrium,
    and meets the irregularity smoothly. The ramp is the quintic smoothstep 10s³ − 15s⁴ + 6s⁵,
    whose slope and curvature vanish at both ends: the rail's acceleration has no jump, which a
    co-simulation's interpolation of the rail between exchanges would turn into an O(H²) error."""

    inner: Irregularity
    start_m: float
    length_m: float  # ≤ 0: a step at start_m

    def _flatten(self, plan: CompiledIrregularity, chain: _Chain) -> None:
        plan.add(self.inner, ((float(self.start_m), float(self.length_m)), *chain))  # innermost first


def perfect_track() -> IrregularitySum:
    """No irregularity at all."""
    return IrregularitySum(())


# ---------------------------------------------------------------- harmonic models


@dataclass(frozen=True)
class Harmonic(Irregularity):
    """One sinusoid f(x) = A sin(2πx/L + phase) (or cos) put on the rails with per-side weights
    and per-side extra phases; the factories below build the named models."""

    amplitude_m: float
    wavelength_m: float
    phase_rad: float
    direction: int  # VERTICAL or LATERAL
    side_weight: tuple[float, float]  # (left, right)
    side_phase_rad: tuple[float, float] = (0.0, 0.0)
    cosine: bool = False
    # derived in __post_init__, for the compiled evaluation (CompiledIrregularity.add_harmonic):
    wavenumber_rad_per_m: float = field(init=False, repr=False, compare=False)
    # the phase and the factor of the value and its first two x-derivatives: (order, side, 1)
    order_phase_rad: np.ndarray = field(init=False, repr=False, compare=False)
    order_scale: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # d^j/dx^j [A sin(kx + φ)] = A k^j sin(kx + φ + jπ/2): one sine call gives all three orders.
        k = 2.0 * math.pi / self.wavelength_m
        order = np.arange(3)[:, None, None]
        side_phase = self.phase_rad + np.asarray(self.side_phase_rad)[None, :, None]
        shift = 0.5 * math.pi * (order + (1 if self.cosine else 0))
        object.__setattr__(self, "wavenumber_rad_per_m", k)
        object.__setattr__(self, "order_phase_rad", side_phase + shift)
        object.__setattr__(
            self, "order_scale", self.amplitude_m * k**order * np.asarray(self.side_weight)[None, :, None]
        )

    def _flatten(self, plan: CompiledIrregularity, chain: _Chain) -> None:
        plan.add_harmonic(self, chain)


def harmonic_vertical(
    amplitude_m: float, wavelength_m: float, lag_deg: float = 0.0, phase_deg: float = 0.0
) -> Harmonic:
    """z_L = A sin θ, z_R = A sin(θ − lag): the right rail behind the left by `lag_deg`."""
    return Harmonic(
        amplitude_m,
        wavelength_m,
        math.radians(phase_deg),
        VERTICAL,
        (1.0, 1.0),
        (0.0, -math.radians(lag_deg)),
    )


def harmonic_lateral(amplitude_m: float, wavelength_m: float, phase_deg: float = 0.0) -> Harmonic:
    """Alignment y_L = y_R = A sin θ."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), LATERAL, (1.0, 1.0))


def harmonic_cross_level(amplitude_m: float, wavelength_m: float, phase_deg: float = 0.0) -> Harmonic:
    """Cross-level c = z_L − z_R = A sin θ, split ±c/2 between the rails."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), VERTICAL, (0.5, -0.5))


def harmonic_gauge(amplitude_m: float, wavelength_m: float, phase_deg: float = 0.0) -> Harmonic:
    """Gauge widening g = y_L − y_R = A sin θ, split ±g/2 between the rails."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), LATERAL, (0.5, -0.5))


def hunting(
    amplitude_m: float,
    wavelength_m: float | None = None,
    phase_deg: float = 0.0,
    contact: ContactParameters | None = None,
) -> Harmonic:
    """Kinematic hunting input y = A cos θ on both rails; without a wavelength, Klingel's
    wavelength of `contact` (default parameters: 18.234 m)."""
    if wavelength_m is None:
        wavelength_m = (contact or ContactParameters()).klingel_wavelength_m()
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), LATERAL, (1.0, 1.0), cosine=True)


# ---------------------------------------------------------------- stochastic spectra (§5.2)

COMPONENTS = ("vertical", "lateral", "cross_level", "gauge")
SPECTRA = ("fra", "german-low", "german-high")
WAVELENGTH_MIN_M, WAVELENGTH_MAX_M = 2.0, 100.0  # the default band of a stochastic irregularity
DEFAULT_BANDS = 400
# A table grows (and is trimmed behind the wheelsets) in chunks of at least this many nodes.
TABLE_CHUNK_NODES = 1024
_NODE_BLOCK = 32  # nodes per kernel call when a table is built (other threads run between calls)


def table_build_nodes(reach_m: float, dx_m: float) -> int:
    """The most nodes one build of a table computes when one call's positions span `reach_m`:
    its first build, or an extension (`StochasticIrregularity._ensure_nodes`)."""
    return math.ceil(reach_m / dx_m) + 2 + TABLE_CHUNK_NODES + TABLE_CHUNK_NODES // 4 + 1


def table_nodes_bound(reach_m: float, dx_m: float) -> int:
    """The most nodes a table holds at any time when each call's positions span at most
    `reach_m` and they only advance (a run's steps): the nodes behind are dropped."""
    return math.ceil(reach_m / dx_m) + 2 + 3 * TABLE_CHUNK_NODES


# How each component reaches the rails: (direction, (left weight, right weight)).
_COMPONENT_RAILS: dict[str, tuple[int, tuple[float, float]]] = {
    "vertical": (VERTICAL, (1.0, 1.0)),
    "lateral": (LATERAL, (1.0, 1.0)),
    "cross_level": (VERTICAL, (0.5, -0.5)),
    "gauge": (LATERAL, (0.5, -0.5)),
}

FRA_K = 0.25
FRA_OMEGA_C = 0.8245  # rad/m
_CM2 = 1e-4  # cm² → m²
# class: (A_v, A_a [cm² rad/m], Ω_s [rad/m]); A_v and Ω_c confirmed twice, A_a and Ω_s UNCERTAIN (§5.2)
FRA_CLASSES: dict[int, tuple[float, float, float]] = {
    1: (1.2107, 3.3634, 0.6046),
    2: (1.0181, 1.2107, 0.9308),
    3: (0.6816, 0.4128, 0.8520),
    4: (0.5376, 0.3027, 1.1312),
    5: (0.2095, 0.0762, 0.8209),
    6: (0.0339, 0.0339, 0.4380),
}

GERMAN_OMEGA_C, GERMAN_OMEGA_R, GERMAN_OMEGA_S = 0.8246, 0.0206, 0.4380  # rad/m
# level: (A_a, A_v, A_g) [m rad]
GERMAN_LEVELS: dict[str, tuple[float, float, float]] = {
    "low": (2.119e-7, 4.032e-7, 0.532e-7),
    "high": (6.125e-7, 10.80e-7, 1.032e-7),
}


def spectral_density(
    spectrum: str, component: str, omega_radpm: ArrayLike, track_class: int | None = None
) -> np.ndarray:
    """One-sided PSD S(Ω) [m²/(rad/m)] of `component` for `spectrum` at spatial angular
    frequencies Ω [rad/m]. Cross-level is the height difference z_L − z_R, gauge the widening."""
    o2 = np.asarray(omega_radpm, dtype=float) ** 2
    if spectrum == "fra":
        if track_class not in FRA_CLASSES:
            raise ValueError(f"FRA track_class must be 1 … 6, got {track_class!r}")
        a_v, a_a, o_s = FRA_CLASSES[track_class]
        oc2 = FRA_OMEGA_C**2
        if component == "vertical":
            return FRA_K * a_v * _CM2 * oc2 / (o2 * (o2 + oc2))
        if component == "lateral":
            return FRA_K * a_a * _CM2 * oc2 / (o2 * (o2 + oc2))
        if component in ("cross_level", "gauge"):  # gauge with the cross-level form: UNCERTAIN
            return 4.0 * FRA_K * a_v * _CM2 * oc2 / ((o2 + oc2) * (o2 + o_s**2))
    elif spectrum in ("german-low", "german-high"):
        a_a, a_v, a_g = GERMAN_LEVELS[spectrum.split("-")[1]]
        oc2, or2, os2 = GERMAN_OMEGA_C**2, GERMAN_OMEGA_R**2, GERMAN_OMEGA_S**2
        base = oc2 / ((o2 + or2) * (o2 + oc2))
        if component == "vertical":
            return a_v * base
        if component == "lateral":
            return a_a * base
        if component == "cross_level":  # angle PSD (A_v/b²)… times (2b)²: height difference
            return 4.0 * a_v * base * o2 / (o2 + os2)
        if component == "gauge":
            return a_g * base * o2 / (o2 + os2)
    else:
        raise ValueError(f"spectrum must be one of {', '.join(SPECTRA)}, got {spectrum!r}")
    raise ValueError(f"component must be one of {', '.join(COMPONENTS)}, got {component!r}")


# Gauss–Legendre nodes for the band integrals of S (8 points per band: exact to ~1e-12 here).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


@dataclass(frozen=True)
class _Cosines:
    """One random-phase sum f(x) = Σ a_k cos(Ω_k x + φ_k) and how it reaches the rails."""

    omega: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    direction: int
    side_weight: np.ndarray  # (2,)


def default_table_dx_m(wavelength_min_m: float) -> float:
    """The stochastic table's node spacing when a configuration gives none: 20 nodes over the
    shortest wave."""
    return wavelength_min_m / 20.0


class StochasticIrregularity(Irregularity):
    """Random-phase sample of a track spectrum (§5.3), reproducible from `seed`.

    Per component, the band [2π/wavelength_max_m, 2π/wavelength_min_m] is cut into `bands`
    logarithmically spaced bands; band k contributes a_k cos(Ω_k x + φ_k) with Ω_k uniformly
    random inside the band (no common period), φ_k uniform on [0, 2π) and a_k = √(2 ∫_band S dΩ),
    so the sample's variance is exactly ∫ S dΩ over the band (`variance_m2`). Components get
    independent generators (seed, component index), so adding a component leaves the others.

    With `table_dx_m` > 0 the sum is tabulated lazily (exact value, slope and curvature at nodes
    dx apart, extended as the vehicle advances) and evaluated by quintic Hermite interpolation,
    which keeps a call at a few µs; the default dx = wavelength_min_m/20 is accurate to ~1e-7 of
    the shortest wave. `table_dx_m = 0` sums the cosines at every call.
    """

    def __init__(
        self,
        spectrum: str,
        track_class: int | None = None,
        components: Sequence[str] = COMPONENTS,
        seed: int = 0,
        wavelength_min_m: float = WAVELENGTH_MIN_M,
        wavelength_max_m: float = WAVELENGTH_MAX_M,
        bands: int = DEFAULT_BANDS,
        scale: float = 1.0,
        table_dx_m: float | None = None,
    ) -> None:
        if spectrum not in SPECTRA:
            raise ValueError(f"spectrum must be one of {', '.join(SPECTRA)}, got {spectrum!r}")
        if not 0.0 < wavelength_min_m < wavelength_max_m:
            raise ValueError("need 0 < wavelength_min_m < wavelength_max_m")
        self.spectrum = spectrum
        self.track_class = track_class
        self.seed = seed
        self.omega_band = (2.0 * math.pi / wavelength_max_m, 2.0 * math.pi / wavelength_min_m)
        self.table_dx_m = default_table_dx_m(wavelength_min_m) if table_dx_m is None else float(table_dx_m)
        edges = np.geomspace(*self.omega_band, bands + 1)
        lo, width = edges[:-1], np.diff(edges)
        self._parts: dict[str, _Cosines] = {}
        for name in components:
            index = COMPONENTS.index(name)
            rng = np.random.default_rng([seed, index])
            nodes = lo[:, None] + 0.5 * width[:, None] * (_GL_X[None, :] + 1.0)
            band_var = 0.5 * width * (spectral_density(spectrum, name, nodes, track_class) @ _GL_W)
            omega = lo + width * rng.random(bands)
            phase = 2.0 * math.pi * rng.random(bands)
            direction, weight = _COMPONENT_RAILS[name]
            self._parts[name] = _Cosines(
                omega, scale * np.sqrt(2.0 * band_var), phase, direction, np.asarray(weight)
            )
        self._table_origin_index = 0
        self._table = np.zeros((3, 2, 2, 0))  # exact values at nodes k·dx, k from the origin index
        self._coef = np.zeros((0, 6, 4))  # quintic per interval: (interval, power of t, channel)
        self._cosines, self._cosine_parts = _cosine_arrays(list(self._parts.values()))

    @property
    def components(self) -> tuple[str, ...]:
        return tuple(self._parts)

    def variance_m2(self, component: str) -> float:
        """Variance of the sample of `component` over an infinite track: Σ a_k²/2 = ∫ S dΩ."""
        return float(0.5 * np.sum(self._parts[component].amplitude ** 2))

    def scalar_profile(self, component: str, x_m: ArrayLike) -> np.ndarray:
        """The component's own signal (e.g. the cross-level height difference) at `x_m`."""
        x = np.asarray(x_m, dtype=float).ravel()
        # the component alone, on the left rail's vertical channel with weight 1
        cosines, parts = _cosine_arrays([self._parts[component]])
        parts[0, _CP_DIRECTION], parts[0, _CP_LEFT], parts[0, _CP_RIGHT] = VERTICAL, 1.0, 0.0
        out = np.empty_like(x)
        for start in range(0, x.size, 65536):  # bounded memory for long tracks
            xs = x[start : start + 65536]
            block = np.zeros((3, 2, 2, xs.size))
            _run(xs, block, _NO_HARMONICS, _NO_CHAINS, cosines, parts, _NO_COEF, _NO_TABLES)
            out[start : start + 65536] = block[0, VERTICAL, LEFT]
        return out

    def accumulate_exact(self, x_m: np.ndarray, out: np.ndarray) -> None:
        """Sum the cosines (value, slope, curvature) at `x_m` into `out`."""
        _run(x_m, out, _NO_HARMONICS, _NO_CHAINS, self._cosines, self._cosine_parts, _NO_COEF, _NO_TABLES)

    def _flatten(self, plan: CompiledIrregularity, chain: _Chain) -> None:
        if self.table_dx_m > 0.0:
            plan.add_table(self, chain)
        else:
            plan.add_cosines(self._cosines, self._cosine_parts, chain)

    def _ensure_covers(self, x_m: np.ndarray) -> None:
        """Extend the table over the intervals holding the (finite) positions `x_m`."""
        k = np.floor(x_m / self.table_dx_m).astype(np.int64)
        self._ensure_nodes(int(k.min()), int(k.max()) + 1)

    def _ensure_nodes(self, k_min: int, k_max: int) -> None:
        """Make the table cover node indices k_min … k_max, extending in chunks of ≥ 1024, and
        drop the nodes more than a chunk beyond the far side (behind the wheelsets on a run):
        a run's table stays `table_nodes_bound` long however far it goes. A node's value depends
        on its index alone, so one dropped and computed again is bit for bit the same."""
        lo = self._table_origin_index
        hi = lo + self._table.shape[-1] - 1
        if self._table.shape[-1] and lo <= k_min and k_max <= hi:
            return
        chunk = TABLE_CHUNK_NODES
        if not self._table.shape[-1] or k_max < lo - chunk or k_min > hi + chunk:
            lo, hi = k_min - chunk // 4, k_max + chunk  # nothing of the old table is near
            self._table = self._nodes(lo, hi)
        else:
            if k_min < lo:
                new_lo = min(k_min, lo - chunk)
                self._table = np.concatenate([self._nodes(new_lo, lo - 1), self._table], axis=-1)
                lo = new_lo
                keep_hi = min(hi, k_max + chunk)
                self._table, hi = self._table[..., : keep_hi - lo + 1], keep_hi
            if k_max > hi:
                new_hi = max(k_max, hi + chunk)
                self._table = np.concatenate([self._table, self._nodes(hi + 1, new_hi)], axis=-1)
                keep_lo = max(lo, k_min - chunk)
                self._table, lo = self._table[..., keep_lo - lo :], keep_lo
        self._table = np.ascontiguousarray(self._table)
        self._table_origin_index = lo
        self._coef = _quintic_coefficients(self._table, self.table_dx_m)

    def _nodes(self, k_lo: int, k_hi: int) -> np.ndarray:
        x = np.arange(k_lo, k_hi + 1) * self.table_dx_m
        out = np.zeros((3, 2, 2, x.size))
        for start in range(0, x.size, _NODE_BLOCK):  # bounded calls: the GIL is let go between them
            # (a block of `out` is not contiguous: _run sums into a contiguous copy and adds it)
            self.accumulate_exact(x[start : start + _NODE_BLOCK], out[..., start : start + _NODE_BLOCK])
        return out


def _quintic_coefficients(nodes: np.ndarray, h: float) -> np.ndarray:
    """Monomial coefficients in t = (x − x_i)/h of the quintic Hermite interpolant on each
    interval, matching value, slope and curvature at both nodes: shape (interval, 6, channel)."""
    f = nodes.reshape(3, 4, -1)  # (order, channel, node)
    f0, d0, c0 = f[0, :, :-1], h * f[1, :, :-1], h * h * f[2, :, :-1]
    f1, d1, c1 = f[0, :, 1:], h * f[1, :, 1:], h * h * f[2, :, 1:]
    jump = f1 - f0
    coef = np.stack(
        [
            f0,
            d0,
            0.5 * c0,
            10.0 * jump - 6.0 * d0 - 4.0 * d1 - 1.5 * c0 + 0.5 * c1,
            -15.0 * jump + 8.0 * d0 + 7.0 * d1 + 1.5 * c0 - c1,
            6.0 * jump - 3.0 * d0 - 3.0 * d1 - 0.5 * c0 + 0.5 * c1,
        ]
    )  # (power, channel, interval)
    return np.ascontiguousarray(coef.transpose(2, 0, 1))


# ---------------------------------------------------------------- the compiled evaluation

_Chain = tuple[tuple[float, float], ...]  # lead-in ramps (start_m, length_m), innermost first

# Columns of the kernel's arrays (all float64, C order):
# harmonics (h, 15): wavenumber, direction, chain, then phase and scale per (order, side)
_H_K, _H_DIRECTION, _H_CHAIN, _H_PHASE, _H_SCALE = 0, 1, 2, 3, 9
_H_COLUMNS = 15
# cosines (k, 5): Ω, φ, a, aΩ, aΩ² of each term; cosine parts (p, 6): one component's terms
_C_OMEGA, _C_PHASE, _C_A, _C_A1, _C_A2 = range(5)
_CP_FIRST, _CP_COUNT, _CP_DIRECTION, _CP_LEFT, _CP_RIGHT, _CP_CHAIN = range(6)
# tables (t, 5): first row in the coefficient array (interval, power, channel), intervals,
# node index of the table's first node, dx, chain
_T_FIRST, _T_INTERVALS, _T_ORIGIN, _T_DX, _T_CHAIN = range(5)
# chains (c, 1 + 2 depth): number of ramps, then (start, length) of each; chain 0 has none
_NO_HARMONICS = np.zeros((0, _H_COLUMNS))
_NO_CHAINS = np.zeros((1, 1))
_NO_COEF = np.zeros((0, 6, 4))
_NO_TABLES = np.zeros((0, 5))


def _cosine_arrays(parts: Sequence[_Cosines]) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's cosine rows and parts (chain 0) of random-phase sums."""
    rows, meta, first = [np.zeros((0, 5))], [], 0
    for p in parts:
        a = p.amplitude
        rows.append(np.column_stack([p.omega, p.phase, a, a * p.omega, a * p.omega**2]))
        meta.append([first, p.omega.size, p.direction, p.side_weight[0], p.side_weight[1], 0])
        first += p.omega.size
    return np.ascontiguousarray(np.concatenate(rows)), np.array(meta, dtype=float).reshape(-1, 6)


def _run(
    x_m: ArrayLike,
    out: np.ndarray,
    harmonics: np.ndarray,
    chains: np.ndarray,
    cosines: np.ndarray,
    cosine_parts: np.ndarray,
    coef: np.ndarray,
    tables: np.ndarray,
) -> int:
    """`_accumulate` on any 1-D positions and (3, 2, 2, n) output (the kernel wants C float64
    arrays of matching shapes and does not check them)."""
    x = np.ascontiguousarray(x_m, dtype=np.float64)
    if x.ndim != 1 or out.shape != (3, 2, 2, x.size):
        raise ValueError(f"need 1-D positions and an output (3, 2, 2, n), got {x.shape} and {out.shape}")
    if out.dtype == np.float64 and out.flags.c_contiguous:
        return int(_accumulate(harmonics, chains, cosines, cosine_parts, coef, tables, x, out))
    target = np.zeros(out.shape)
    status = int(_accumulate(harmonics, chains, cosines, cosine_parts, coef, tables, x, target))
    out += target
    return status


class CompiledIrregularity:
    """An irregularity model as the compiled kernel sees it: arrays of its sinusoids, stochastic
    cosine sums and tables, each with the chain of lead-in ramps around it, plus the models it
    calls back (subclasses with their own `accumulate`). `accumulate` evaluates everything at once."""

    def __init__(self, model: Irregularity) -> None:
        self._chain_ids: dict[_Chain, int] = {(): 0}
        self._harmonic_rows: list[np.ndarray] = []
        self._cosine_rows: list[np.ndarray] = [np.zeros((0, 5))]
        self._cosine_meta: list[np.ndarray] = [np.zeros((0, 6))]
        self._table_models: list[tuple[StochasticIrregularity, int]] = []
        self._callbacks: list[tuple[Irregularity, int]] = []
        self.add(model, ())
        self._harmonics = np.array(self._harmonic_rows).reshape(-1, _H_COLUMNS)
        self._cosines = np.ascontiguousarray(np.concatenate(self._cosine_rows))
        self._cosine_parts = np.ascontiguousarray(np.concatenate(self._cosine_meta))
        depth = max(len(chain) for chain in self._chain_ids)
        self._chains = np.zeros((len(self._chain_ids), 1 + 2 * depth))
        for chain, index in self._chain_ids.items():
            self._chains[index, 0] = len(chain)
            self._chains[index, 1 : 1 + 2 * len(chain)] = np.ravel(chain)
        self._gather_tables()

    # ---- building

    def add(self, model: Irregularity, chain: _Chain) -> None:
        if type(model).accumulate is Irregularity.accumulate:
            model._flatten(self, chain)
        else:  # its own accumulate: called back, then ramped
            self._callbacks.append((model, self._chain(chain)))

    def add_harmonic(self, h: Harmonic, chain: _Chain) -> None:
        row = np.zeros(_H_COLUMNS)
        row[_H_K], row[_H_DIRECTION] = h.wavenumber_rad_per_m, h.direction
        row[_H_CHAIN] = self._chain(chain)
        row[_H_PHASE : _H_PHASE + 6] = h.order_phase_rad.ravel()  # (order, side)
        row[_H_SCALE : _H_SCALE + 6] = h.order_scale.ravel()
        self._harmonic_rows.append(row)

    def add_cosines(self, cosines: np.ndarray, parts: np.ndarray, chain: _Chain) -> None:
        meta = parts.copy()
        meta[:, _CP_FIRST] += sum(rows.shape[0] for rows in self._cosine_rows)
        meta[:, _CP_CHAIN] = self._chain(chain)
        self._cosine_rows.append(cosines)
        self._cosine_meta.append(meta)

    def add_table(self, model: StochasticIrregularity, chain: _Chain) -> None:
        self._table_models.append((model, self._chain(chain)))

    def _chain(self, chain: _Chain) -> int:
        return self._chain_ids.setdefault(chain, len(self._chain_ids))

    def _gather_tables(self) -> None:
        """The tables' current coefficients in one array (the models extend theirs lazily)."""
        if len(self._table_models) == 1:
            self._coef = self._table_models[0][0]._coef  # no copy
        else:
            self._coef = np.ascontiguousarray(
                np.concatenate([_NO_COEF] + [model._coef for model, _ in self._table_models])
            )
        self._tables = np.zeros((len(self._table_models), 5))
        first = 0
        for row, (model, chain) in zip(self._tables, self._table_models, strict=True):
            row[:] = first, model._coef.shape[0], model._table_origin_index, model.table_dx_m, chain
            first += model._coef.shape[0]

    # ---- evaluation

    def accumulate(self, x_m: ArrayLike, out: np.ndarray) -> None:
        """Add the model's (3, 2, 2, n) geometry at the 1-D positions `x_m` to `out`."""
        x = np.ascontiguousarray(x_m, dtype=np.float64)
        while (
            missing := _run(
                x,
                out,
                self._harmonics,
                self._chains,
                self._cosines,
                self._cosine_parts,
                self._coef,
                self._tables,
            )
        ) >= 0:
            if not np.all(np.isfinite(x)):
                raise ValueError("track positions must be finite")
            self._table_models[missing][0]._ensure_covers(x)  # rare: every ~1000 table nodes
            self._gather_tables()
        for model, chain in self._callbacks:
            if chain == 0:
                model.accumulate(x, out)
            else:
                inner = np.zeros(out.shape)
                model.accumulate(x, inner)
                _ramped(self._chains, chain, x, inner, out)


@kernel
def _ramp(start: float, length: float, x: float) -> tuple[float, float, float]:
    """Weight of a lead-in at x and its two x-derivatives: the quintic smoothstep over `length`
    (a step at `start` for length ≤ 0)."""
    if length <= 0.0:
        return (1.0 if x >= start else 0.0), 0.0, 0.0
    s = min(max((x - start) / length, 0.0), 1.0)
    return (
        s**3 * (10.0 - 15.0 * s + 6.0 * s * s),
        30.0 * s**2 * (1.0 - s) ** 2 / length,
        60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (length * length),
    )


@kernel
def _add_leaf(chains: np.ndarray, chain: int, x: float, leaf: np.ndarray, out: np.ndarray, i: int) -> None:
    """Add one model's geometry `leaf` (3, 2, 2) at position x, ramped by `chain`, to out[..., i]."""
    for r in range(int(chains[chain, 0])):
        w0, w1, w2 = _ramp(chains[chain, 1 + 2 * r], chains[chain, 2 + 2 * r], x)
        for d in range(2):
            for s in range(2):  # product rule for the value, slope and curvature
                v0, v1, v2 = leaf[0, d, s], leaf[1, d, s], leaf[2, d, s]
                leaf[0, d, s] = w0 * v0
                leaf[1, d, s] = w1 * v0 + w0 * v1
                leaf[2, d, s] = w2 * v0 + 2.0 * w1 * v1 + w0 * v2
    for o in range(3):
        for d in range(2):
            for s in range(2):
                out[o, d, s, i] += leaf[o, d, s]


@kernel
def _ramped(chains: np.ndarray, chain: int, x: np.ndarray, inner: np.ndarray, out: np.ndarray) -> None:
    """Add `inner` (3, 2, 2, n) at positions x, ramped by `chain`, to `out`."""
    leaf = np.empty((3, 2, 2))
    for i in range(x.size):
        leaf[:] = inner[:, :, :, i]
        _add_leaf(chains, chain, x[i], leaf, out, i)


@kernel
def _accumulate(
    harmonics: np.ndarray,
    chains: np.ndarray,
    cosines: np.ndarray,
    cosine_parts: np.ndarray,
    coef: np.ndarray,
    tables: np.ndarray,
    x: np.ndarray,
    out: np.ndarray,
) -> int:
    """Add the flattened model at the positions x (n,) to out (3, 2, 2, n). Returns −1, or, adding
    nothing, the index of the first table that does not cover every x."""
    n = x.size
    for t in range(tables.shape[0]):
        for i in range(n):
            k = np.floor(x[i] / tables[t, _T_DX]) - tables[t, _T_ORIGIN]
            if not (k >= 0.0 and k < tables[t, _T_INTERVALS]):  # NaN too
                return t
    leaf = np.empty((3, 2, 2))
    powers = np.empty(6)
    for i in range(n):
        xi = x[i]
        # sinusoids: d^j/dx^j [A sin(kx + φ)] = A k^j sin(kx + φ + jπ/2), folded into phase and scale
        for h in range(harmonics.shape[0]):
            row = harmonics[h]
            d = int(row[_H_DIRECTION])
            leaf[:] = 0.0
            for o in range(3):
                for s in range(2):
                    j = 2 * o + s
                    leaf[o, d, s] = row[_H_SCALE + j] * math.sin(row[_H_K] * xi + row[_H_PHASE + j])
            _add_leaf(chains, int(row[_H_CHAIN]), xi, leaf, out, i)
        # random-phase sums Σ a cos(Ωx + φ), with their slope and curvature
        for p in range(cosine_parts.shape[0]):
            part = cosine_parts[p]
            f0 = f1 = f2 = 0.0
            first = int(part[_CP_FIRST])
            for k in range(first, first + int(part[_CP_COUNT])):
                theta = cosines[k, _C_OMEGA] * xi + cosines[k, _C_PHASE]
                c, s_ = math.cos(theta), math.sin(theta)
                f0 += cosines[k, _C_A] * c
                f1 -= cosines[k, _C_A1] * s_
                f2 -= cosines[k, _C_A2] * c
            d = int(part[_CP_DIRECTION])
            leaf[:] = 0.0
            for s in range(2):
                w = part[_CP_LEFT + s]
                leaf[0, d, s], leaf[1, d, s], leaf[2, d, s] = w * f0, w * f1, w * f2
            _add_leaf(chains, int(part[_CP_CHAIN]), xi, leaf, out, i)
        # tables: quintic Hermite in t = (x − x_k)/dx on the interval holding x
        for t in range(tables.shape[0]):
            dx = tables[t, _T_DX]
            pos = xi / dx
            k = np.floor(pos)
            tt = pos - k
            row_ = int(tables[t, _T_FIRST] + k - tables[t, _T_ORIGIN])
            powers[0] = 1.0
            for j in range(1, 6):
                powers[j] = powers[j - 1] * tt
            for ch in range(4):  # channel = direction · 2 + side
                v0 = v1 = v2 = 0.0
                for j in range(6):
                    a = coef[row_, j, ch]
                    v0 += powers[j] * a
                    if j >= 1:
                        v1 += powers[j - 1] * (j / dx) * a  # d/dx t^j = j t^(j−1)/dx
                    if j >= 2:
                        v2 += powers[j - 2] * (j * (j - 1) / dx**2) * a
                leaf[0, ch // 2, ch % 2], leaf[1, ch // 2, ch % 2], leaf[2, ch // 2, ch % 2] = v0, v1, v2
            _add_leaf(chains, int(tables[t, _T_CHAIN]), xi, leaf, out, i)
    return -1


# ---------------------------------------------------------------- configuration


def _harmonic_from_table(kind: str, table: Mapping[str, Any], contact: ContactParameters) -> Harmonic:
    amplitude, phase = float(table["amplitude_m"]), float(table.get("phase_deg", 0.0))
    if kind == "hunting":
        if "wavelength_m" in table:
            wavelength = float(table["wavelength_m"])
        else:
            wavelength = klingel_wavelength_m(
                float(table.get("conicity", contact.conicity)),
                float(table.get("wheel_radius_m", contact.wheel_radius_m)),
                float(table.get("contact_half_distance_m", contact.contact_half_distance_m)),
            )
        return hunting(amplitude, wavelength, phase)
    wavelength = float(table["wavelength_m"])
    if kind == "vertical":
        return harmonic_vertical(amplitude, wavelength, float(table.get("lag_deg", 0.0)), phase)
    factory = {"lateral": harmonic_lateral, "cross_level": harmonic_cross_level, "gauge": harmonic_gauge}[
        kind
    ]
    return factory(amplitude, wavelength, phase)


def _stochastic_from_table(table: Mapping[str, Any]) -> StochasticIrregularity:
    dx = table.get("table_dx_m")
    return StochasticIrregularity(
        table["spectrum"],
        table.get("track_class"),
        tuple(table.get("components", COMPONENTS)),
        seed=table.get("seed", 0),
        wavelength_min_m=float(table.get("wavelength_min_m", WAVELENGTH_MIN_M)),
        wavelength_max_m=float(table.get("wavelength_max_m", WAVELENGTH_MAX_M)),
        bands=table.get("bands", DEFAULT_BANDS),
        scale=float(table.get("scale", 1.0)),
        table_dx_m=None if dx is None else float(dx),
    )


CONFIG_KEYS = ("vertical", "lateral", "cross_level", "gauge", "hunting", "stochastic")


def from_config(
    mapping: Mapping[str, Any] | None, contact: ContactParameters | None = None
) -> IrregularitySum:
    """The sum of the models in a configure payload's `track` table with optional keys vertical,
    lateral, cross_level, gauge, hunting, stochastic — each a table or a list of tables (summed).

    The table must be one `validation.check_configure` passed (TrackModel.from_config checks the
    payload first; schemas/configure.schema.json describes the keys); `contact` supplies Klingel's
    wavelength for a hunting input without `wavelength_m`.
    """
    if mapping is None:
        return perfect_track()
    contact = contact or ContactParameters()
    parts: list[Irregularity] = []
    for kind in CONFIG_KEYS:
        if kind not in mapping:
            continue
        items = mapping[kind]
        for item in [items] if isinstance(items, Mapping) else items:
            if kind == "stochastic":
                parts.append(_stochastic_from_table(item))
            else:
                parts.append(_harmonic_from_table(kind, item, contact))
    return IrregularitySum(tuple(parts))
