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
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from track_service import validation as v
from track_service.parameters import ContactParameters, klingel_wavelength_m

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
    """A rail geometry model; subclasses add their contribution to an output array."""

    def accumulate(self, x_m: np.ndarray, out: np.ndarray) -> None:
        """Add this model's (3, 2, 2, n) contribution at the 1-D positions `x_m` to `out`."""
        raise NotImplementedError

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

    def __post_init__(self) -> None:
        # All sinusoids are evaluated in one vectorised pass (one sine call for any number).
        harmonics = [c for c in self.components if isinstance(c, Harmonic)]
        others = tuple(c for c in self.components if not isinstance(c, Harmonic))
        stacked = None
        if harmonics:
            k = np.array([h._k for h in harmonics])[:, None, None, None]
            phase = np.stack([h._phase for h in harmonics])  # (h, order, side, 1)
            scale = np.stack([h._scale for h in harmonics])
            onehot = np.zeros((len(harmonics), 2))
            onehot[np.arange(len(harmonics)), [h.direction for h in harmonics]] = 1.0
            stacked = (k, phase, scale, onehot)
        object.__setattr__(self, "_harmonics", stacked)
        object.__setattr__(self, "_others", others)

    def accumulate(self, x_m: np.ndarray, out: np.ndarray) -> None:
        if self._harmonics is not None:
            k, phase, scale, onehot = self._harmonics
            terms = scale * np.sin(k * x_m + phase)  # (harmonic, order, side, n)
            out += np.einsum("hd,hosn->odsn", onehot, terms)
        for component in self._others:
            component.accumulate(x_m, out)


@dataclass(frozen=True)
class LeadIn(Irregularity):
    """`inner` faded in along the track: zero before `start_m`, a smooth ramp to full amplitude
    over `length_m`, then unchanged. A run starts on undisturbed track, in static equilibrium,
    and meets the irregularity smoothly. The ramp is the quintic smoothstep 10s³ − 15s⁴ + 6s⁵,
    whose slope and curvature vanish at both ends: the rail's acceleration has no jump, which a
    co-simulation's interpolation of the rail between exchanges would turn into an O(H²) error."""

    inner: Irregularity
    start_m: float
    length_m: float

    def accumulate(self, x_m: np.ndarray, out: np.ndarray) -> None:
        inner = np.zeros_like(out)
        self.inner.accumulate(x_m, inner)
        if self.length_m <= 0.0:
            w0 = (x_m >= self.start_m).astype(float)
            w1 = w2 = np.zeros_like(x_m)
        else:
            s = np.clip((x_m - self.start_m) / self.length_m, 0.0, 1.0)
            L = self.length_m
            w0 = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
            w1 = 30.0 * s**2 * (1.0 - s) ** 2 / L
            w2 = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (L * L)
        # product rule for the value, slope and curvature
        out[0] += w0 * inner[0]
        out[1] += w1 * inner[0] + w0 * inner[1]
        out[2] += w2 * inner[0] + 2.0 * w1 * inner[1] + w0 * inner[2]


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

    def __post_init__(self) -> None:
        # d^j/dx^j [A sin(kx + φ)] = A k^j sin(kx + φ + jπ/2): one sine call gives all three orders.
        k = 2.0 * math.pi / self.wavelength_m
        order = np.arange(3)[:, None, None]
        side_phase = self.phase_rad + np.asarray(self.side_phase_rad)[None, :, None]
        shift = 0.5 * math.pi * (order + (1 if self.cosine else 0))
        object.__setattr__(self, "_k", k)
        object.__setattr__(self, "_phase", side_phase + shift)  # (order, side, 1)
        object.__setattr__(self, "_scale", self.amplitude_m * k**order
                           * np.asarray(self.side_weight)[None, :, None])

    def accumulate(self, x_m: np.ndarray, out: np.ndarray) -> None:
        out[:, self.direction] += self._scale * np.sin(self._k * x_m + self._phase)


def harmonic_vertical(amplitude_m: float, wavelength_m: float, lag_deg: float = 0.0,
                      phase_deg: float = 0.0) -> Harmonic:
    """z_L = A sin θ, z_R = A sin(θ − lag): the right rail behind the left by `lag_deg`."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), VERTICAL, (1.0, 1.0),
                    (0.0, -math.radians(lag_deg)))


def harmonic_lateral(amplitude_m: float, wavelength_m: float, phase_deg: float = 0.0) -> Harmonic:
    """Alignment y_L = y_R = A sin θ."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), LATERAL, (1.0, 1.0))


def harmonic_cross_level(amplitude_m: float, wavelength_m: float, phase_deg: float = 0.0) -> Harmonic:
    """Cross-level c = z_L − z_R = A sin θ, split ±c/2 between the rails."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), VERTICAL, (0.5, -0.5))


def harmonic_gauge(amplitude_m: float, wavelength_m: float, phase_deg: float = 0.0) -> Harmonic:
    """Gauge widening g = y_L − y_R = A sin θ, split ±g/2 between the rails."""
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), LATERAL, (0.5, -0.5))


def hunting(amplitude_m: float, wavelength_m: float | None = None, phase_deg: float = 0.0,
            contact: ContactParameters | None = None) -> Harmonic:
    """Kinematic hunting input y = A cos θ on both rails; without a wavelength, Klingel's
    wavelength of `contact` (default parameters: 18.234 m)."""
    if wavelength_m is None:
        wavelength_m = (contact or ContactParameters()).klingel_wavelength_m()
    return Harmonic(amplitude_m, wavelength_m, math.radians(phase_deg), LATERAL, (1.0, 1.0),
                    cosine=True)


# ---------------------------------------------------------------- stochastic spectra (§5.2)

COMPONENTS = ("vertical", "lateral", "cross_level", "gauge")
SPECTRA = ("fra", "german-low", "german-high")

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


def spectral_density(spectrum: str, component: str, omega_radpm: ArrayLike,
                     track_class: int | None = None) -> np.ndarray:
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
        wavelength_min_m: float = 2.0,
        wavelength_max_m: float = 100.0,
        bands: int = 400,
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
        self.table_dx_m = wavelength_min_m / 20.0 if table_dx_m is None else float(table_dx_m)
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
            self._parts[name] = _Cosines(omega, scale * np.sqrt(2.0 * band_var), phase, direction,
                                         np.asarray(weight))
        self._table_origin_index = 0
        self._table = np.zeros((3, 2, 2, 0))  # exact values at nodes k·dx, k from the origin index
        self._coef = np.zeros((0, 6, 4))  # quintic per interval: (interval, power of t, channel)
        h = self.table_dx_m if self.table_dx_m > 0.0 else 1.0
        self._d1 = np.arange(1, 6) / h  # d/dx t^j = j t^(j−1) / h
        self._d2 = np.arange(2, 6) * np.arange(1, 5) / h**2

    @property
    def components(self) -> tuple[str, ...]:
        return tuple(self._parts)

    def variance_m2(self, component: str) -> float:
        """Variance of the sample of `component` over an infinite track: Σ a_k²/2 = ∫ S dΩ."""
        return float(0.5 * np.sum(self._parts[component].amplitude ** 2))

    def scalar_profile(self, component: str, x_m: ArrayLike) -> np.ndarray:
        """The component's own signal (e.g. the cross-level height difference) at `x_m`."""
        x = np.asarray(x_m, dtype=float).ravel()
        part = self._parts[component]
        out = np.empty_like(x)
        for start in range(0, x.size, 2048):  # bounded memory for long tracks
            xs = x[start:start + 2048]
            out[start:start + 2048] = part.amplitude @ np.cos(np.outer(part.omega, xs) + part.phase[:, None])
        return out

    def accumulate_exact(self, x_m: np.ndarray, out: np.ndarray) -> None:
        """Sum the cosines (value, slope, curvature) at `x_m` into `out`."""
        for start in range(0, x_m.size, 2048):
            xs = x_m[start:start + 2048]
            block = out[..., start:start + 2048]
            for part in self._parts.values():
                theta = np.outer(part.omega, xs) + part.phase[:, None]
                c, s = np.cos(theta), np.sin(theta)
                f0 = part.amplitude @ c
                f1 = -(part.amplitude * part.omega) @ s
                f2 = -(part.amplitude * part.omega**2) @ c
                w = part.side_weight[:, None]
                block[0, part.direction] += w * f0
                block[1, part.direction] += w * f1
                block[2, part.direction] += w * f2

    def accumulate(self, x_m: np.ndarray, out: np.ndarray) -> None:
        if self.table_dx_m <= 0.0 or x_m.size == 0:
            self.accumulate_exact(x_m, out)
            return
        pos = x_m / self.table_dx_m
        k = np.floor(pos).astype(np.int64)
        self._ensure_nodes(int(k.min()), int(k.max()) + 1)
        t = pos - k
        powers = t[:, None] ** _POWERS  # (n, 6): 1, t, …, t⁵
        basis = np.zeros((t.size, 3, 6))  # d^order/dx^order of each monomial
        basis[:, 0] = powers
        basis[:, 1, 1:] = powers[:, :5] * self._d1
        basis[:, 2, 2:] = powers[:, :4] * self._d2
        values = basis @ self._coef[k - self._table_origin_index]  # (n, order, channel)
        out += values.transpose(1, 2, 0).reshape(out.shape)

    def _ensure_nodes(self, k_min: int, k_max: int) -> None:
        """Make the table cover node indices k_min … k_max, extending in chunks of ≥ 1024."""
        lo = self._table_origin_index
        hi = lo + self._table.shape[-1] - 1
        if self._table.shape[-1] and lo <= k_min and k_max <= hi:
            return
        chunk = 1024
        if not self._table.shape[-1]:
            lo, hi = k_min - chunk // 4, k_max + chunk
            self._table = self._nodes(lo, hi)
        else:
            if k_min < lo:
                new_lo = min(k_min, lo - chunk)
                self._table = np.concatenate([self._nodes(new_lo, lo - 1), self._table], axis=-1)
                lo = new_lo
            if k_max > hi:
                new_hi = max(k_max, hi + chunk)
                self._table = np.concatenate([self._table, self._nodes(hi + 1, new_hi)], axis=-1)
        self._table_origin_index = lo
        self._coef = _quintic_coefficients(self._table, self.table_dx_m)

    def _nodes(self, k_lo: int, k_hi: int) -> np.ndarray:
        x = np.arange(k_lo, k_hi + 1) * self.table_dx_m
        out = np.zeros((3, 2, 2, x.size))
        self.accumulate_exact(x, out)
        return out


_POWERS = np.arange(6)


def _quintic_coefficients(nodes: np.ndarray, h: float) -> np.ndarray:
    """Monomial coefficients in t = (x − x_i)/h of the quintic Hermite interpolant on each
    interval, matching value, slope and curvature at both nodes: shape (interval, 6, channel)."""
    f = nodes.reshape(3, 4, -1)  # (order, channel, node)
    f0, d0, c0 = f[0, :, :-1], h * f[1, :, :-1], h * h * f[2, :, :-1]
    f1, d1, c1 = f[0, :, 1:], h * f[1, :, 1:], h * h * f[2, :, 1:]
    jump = f1 - f0
    coef = np.stack([
        f0,
        d0,
        0.5 * c0,
        10.0 * jump - 6.0 * d0 - 4.0 * d1 - 1.5 * c0 + 0.5 * c1,
        -15.0 * jump + 8.0 * d0 + 7.0 * d1 + 1.5 * c0 - c1,
        6.0 * jump - 3.0 * d0 - 3.0 * d1 - 0.5 * c0 + 0.5 * c1,
    ])  # (power, channel, interval)
    return np.ascontiguousarray(coef.transpose(2, 0, 1))


# ---------------------------------------------------------------- configuration


def _harmonic_from_table(kind: str, table: Any, path: str, contact: ContactParameters) -> Harmonic:
    optional = {"vertical": ("lag_deg", "phase_deg"), "hunting": ("wavelength_m", "phase_deg",
                "conicity", "wheel_radius_m", "contact_half_distance_m")}.get(kind, ("phase_deg",))
    required = ("amplitude_m",) if kind == "hunting" else ("amplitude_m", "wavelength_m")
    v.table(table, path, required + optional, required)
    name = lambda key: v.join(path, key)  # noqa: E731
    amplitude = v.number(table["amplitude_m"], name("amplitude_m"), ge=0.0)
    phase = v.number(table.get("phase_deg", 0.0), name("phase_deg"))
    if kind == "hunting":
        if "wavelength_m" in table:
            wavelength = v.number(table["wavelength_m"], name("wavelength_m"), gt=0.0)
        else:
            lam = v.number(table.get("conicity", contact.conicity), name("conicity"), gt=0.0)
            r0 = v.number(table.get("wheel_radius_m", contact.wheel_radius_m), name("wheel_radius_m"), gt=0.0)
            b0 = v.number(table.get("contact_half_distance_m", contact.contact_half_distance_m),
                          name("contact_half_distance_m"), gt=0.0)
            wavelength = klingel_wavelength_m(lam, r0, b0)
        return hunting(amplitude, wavelength, phase)
    wavelength = v.number(table["wavelength_m"], name("wavelength_m"), gt=0.0)
    if kind == "vertical":
        lag = v.number(table.get("lag_deg", 0.0), name("lag_deg"))
        return harmonic_vertical(amplitude, wavelength, lag, phase)
    factory = {"lateral": harmonic_lateral, "cross_level": harmonic_cross_level,
               "gauge": harmonic_gauge}[kind]
    return factory(amplitude, wavelength, phase)


_STOCHASTIC_KEYS = ("spectrum", "track_class", "components", "seed", "wavelength_min_m",
                    "wavelength_max_m", "bands", "scale", "table_dx_m")


def _stochastic_from_table(table: Any, path: str) -> StochasticIrregularity:
    v.table(table, path, _STOCHASTIC_KEYS, ("spectrum",))
    name = lambda key: v.join(path, key)  # noqa: E731
    spectrum = v.choice(table["spectrum"], name("spectrum"), SPECTRA)
    track_class = None
    if spectrum == "fra":
        if "track_class" not in table:
            raise ValueError(f"{name('track_class')} is required for spectrum 'fra' (1 … 6)")
        track_class = v.integer(table["track_class"], name("track_class"), ge=1, le=6)
    elif "track_class" in table:
        raise ValueError(f"{name('track_class')} applies to spectrum 'fra' only")
    components = table.get("components", list(COMPONENTS))
    if not isinstance(components, list | tuple) or not components:
        raise ValueError(f"{name('components')} must be a non-empty list of {', '.join(COMPONENTS)}")
    for i, c in enumerate(components):
        v.choice(c, f"{name('components')}[{i}]", COMPONENTS)
    if len(set(components)) != len(components):
        raise ValueError(f"{name('components')} lists a component twice: {components!r}")
    l_min = v.number(table.get("wavelength_min_m", 2.0), name("wavelength_min_m"), gt=0.0)
    l_max = v.number(table.get("wavelength_max_m", 100.0), name("wavelength_max_m"), gt=l_min)
    dx = table.get("table_dx_m")
    return StochasticIrregularity(
        spectrum,
        track_class,
        tuple(components),
        seed=v.integer(table.get("seed", 0), name("seed"), ge=0),
        wavelength_min_m=l_min,
        wavelength_max_m=l_max,
        bands=v.integer(table.get("bands", 400), name("bands"), ge=1, le=100_000),
        scale=v.number(table.get("scale", 1.0), name("scale"), ge=0.0),
        table_dx_m=None if dx is None else v.number(dx, name("table_dx_m"), ge=0.0, le=l_min / 4.0),
    )


CONFIG_KEYS = ("vertical", "lateral", "cross_level", "gauge", "hunting", "stochastic")


def from_config(mapping: Mapping[str, Any] | None, contact: ContactParameters | None = None,
                path: str = "track") -> IrregularitySum:
    """The sum of the models in a scenario-style table with optional keys vertical, lateral,
    cross_level, gauge, hunting, stochastic — each a table or a list of tables (summed).

    `contact` supplies Klingel's wavelength for a hunting input without `wavelength_m`.
    Errors name the key, e.g. ``track.vertical.wavelength_m must be > 0, got -1``.
    """
    if mapping is None:
        return perfect_track()
    v.table(mapping, path, CONFIG_KEYS)
    contact = contact or ContactParameters()
    parts: list[Irregularity] = []
    for kind in CONFIG_KEYS:
        if kind not in mapping:
            continue
        for item_path, item in v.tables(mapping[kind], v.join(path, kind)):
            if kind == "stochastic":
                parts.append(_stochastic_from_table(item, item_path))
            else:
                parts.append(_harmonic_from_table(kind, item, item_path, contact))
    return IrregularitySum(tuple(parts))

