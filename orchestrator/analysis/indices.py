"""Ride-comfort and running-safety indices, computed step by step from the co-simulation data.

Definitions (PHYSICS_NOTES.md §6; the recording doc docs/recording.md lists them too):

- Sperling W_z of the car body (spectral form with the smooth weighting B_s / B_w and the factor 2,
  see orchestrator/analysis/sperling.py) over a sliding window of `sperling_window_s` (default 5 s),
  recomputed every `sperling_update_s` (default 1 s) once the first window is full; NaN (null in
  the recording) before that. Channels:
    vertical         z_accel of the car body (floor centre; the model has no flexible floor);
    vertical_bogie1  z_accel − x·pitch_accel above bogie 1 (x = +7.5 m), bogie2 likewise (−7.5 m);
    lateral          the model has NO lateral car-body DOF, so the lateral acceleration is the one
                     the roll implies at floor height: a_y = −h·roll_accel, h = `floor_height_m`
                     = height of the floor above the car body's roll axis (its centre of mass).
                     Default −0.6 m: floor 1.2 m above rail, centre of mass 1.8 m (typical coach;
                     the FMU itself has no heights). `include_gravity_tilt` adds g·roll, which a
                     body-fixed accelerometer would also read (off by default).
- Nadal: Y/Q per wheel, Y = |lateral_force_N|, the lateral creep force in the contact plane
  (docs/contact.md: F_y along t_s; the normal force's lateral component ±N sin γ0, opposite on
  the two wheels of an axle, is not in it: the contact model has no flange), Q = normal_force_N
  (floored at `min_wheel_load_N`), as a sliding mean over
  `nadal_window_m` (default 2 m, EN 14363 practice); limit tan(γ − arctan μ), γ the flange angle
  (default 70°), μ the friction coefficient (default 0.36) → 1.20.
- On real profiles (`track_frame`, a scenario with `contact.profile`), Y and Q are the wheel's
  track-frame lateral and vertical forces from its tread and flange points (`wheel_forces_N`);
  the flange's own contact angle enters Nadal's limit in the run's flange summary
  (orchestrator/analysis/flange.py), the limit here stays `flange_angle_deg`'s.
- Wheel unloading ΔQ/Q0 = (Q0 − Q)/Q0 per wheel, instantaneous, Q0 the static wheel load (given,
  or the normal forces of the first update in which every wheel is loaded; NaN until then, and
  no maxima are taken before it); limit `delta_q_limit` (default 0.6).
- Prud'homme: ΣY per axle = the wheelset's generalised lateral force (generalized_force[:, 1], the
  net lateral wheel–rail force the track feels), sliding mean over `prudhomme_window_m` (default
  2 m), |ΣY| against α (10 + P0/3) kN, P0 the static axle load in kN (α default 1: passenger).

Windows in metres become sample counts at the constant `speed_mps`: n = round(L / (v·dt)) ≥ 1.
On a speed ramp (`acceleration_mps2` ≠ 0) the counts stay those of the start speed, so a window
spans L·V(t)/V0 (1.41 m of a 2 m window at the end of 170 → 120 km/h); the distance column is the
run's x = V0 t + a t²/2 (docs/stability.md, speed ramp).
A sliding mean over fewer samples than the window (the start of the run) is the mean of those.
Maxima for `summary()` ignore the first `settle_time_s` (the run's initial transient).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from orchestrator.analysis.sperling import SpectralWz
from track_service.physics.model import travelled_m
from track_service.result import SIDES, ContactResult
from vehicle_fmu.variables import OUTPUT_NAMES

N_WHEELSETS = 4
SPERLING_CHANNELS = ("vertical", "vertical_bogie1", "vertical_bogie2", "lateral")

# Layout of IndexCalculator.values, the per-step numbers (dotted paths of the /indices message)
VALUE_PATHS: tuple[str, ...] = (
    "distance",
    *(f"sperling.{c}" for c in SPERLING_CHANNELS),
    *(f"wheelset{w + 1}.{s}.y_over_q" for w in range(N_WHEELSETS) for s in SIDES),
    *(f"wheelset{w + 1}.{s}.delta_q_over_q" for w in range(N_WHEELSETS) for s in SIDES),
    *(f"wheelset{w + 1}.sum_y" for w in range(N_WHEELSETS)),
    # a value, not a constant: it needs the static load, which may come with the first step
    *(f"wheelset{w + 1}.sum_y_limit" for w in range(N_WHEELSETS)),
)
_DIST = 0
_WZ = slice(1, 5)
_YQ = slice(5, 13)
_DQ = slice(13, 21)
_SY = slice(21, 25)
_SY_LIMIT = slice(25, 29)
N_VALUES = len(VALUE_PATHS)
# the fixed limits every /indices message carries (IndexCalculator.limits)
LIMIT_NAMES = ("sperling", "y_over_q", "delta_q_over_q")

# the car body outputs the indices read
_Z_ACCEL, _ROLL_ACCEL, _PITCH_ACCEL, _ROLL = (
    OUTPUT_NAMES.index(f"carbody.{name}") for name in ("z_accel", "roll_accel", "pitch_accel", "roll")
)


def nadal_limit(flange_angle_deg: float = 70.0, friction: float = 0.36) -> float:
    """Nadal's flange-climb limit (Y/Q)_lim = tan(γ − arctan μ) = (tan γ − μ)/(1 + μ tan γ)."""
    return float(nadal_limit_at(math.radians(flange_angle_deg), friction))


def nadal_limit_at(flange_angle_rad: np.ndarray | float, friction: float) -> np.ndarray:
    """`nadal_limit` at flange contact angles in radians (any shape)."""
    return np.tan(np.asarray(flange_angle_rad) - math.atan(friction))


def wheel_forces_N(
    normal_force_N: np.ndarray,
    lateral_force_N: np.ndarray,
    contact_angle_rad: np.ndarray,
    flange_normal_force_N: np.ndarray,
    flange_lateral_force_N: np.ndarray,
    flange_contact_angle_rad: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(Q, Y) of each wheel (…, 4, 2), the rail's vertical and lateral force on it in the track
    frame from both contact points: Q = Σ_p (cosγ_p N_p + s sinγ_p F_p), Y = Σ_p (−s sinγ_p N_p +
    cosγ_p F_p), s = +1 left, −1 right (docs/contact.md's frames)."""
    s = np.array([1.0, -1.0])
    q = np.zeros(np.shape(normal_force_N))
    y = np.zeros(np.shape(normal_force_N))
    for n, f, g in (
        (normal_force_N, lateral_force_N, contact_angle_rad),
        (flange_normal_force_N, flange_lateral_force_N, flange_contact_angle_rad),
    ):
        c, sn = np.cos(g), np.sin(g)
        q += c * n + s * sn * f
        y += -s * sn * n + c * f
    return q, y


def prudhomme_limit_N(static_axle_load_N: float, alpha: float = 1.0) -> float:
    """Prud'homme's track-shift limit (ΣY)_2m,lim = α (10 + P0/3) kN, P0 in kN; returned in N."""
    return alpha * (10.0 + static_axle_load_N / 1000.0 / 3.0) * 1000.0


def window_samples(length_m: float, speed_mps: float, dt_s: float) -> int:
    """Samples in a sliding window of `length_m` travelled at `speed_mps` (at least one)."""
    if speed_mps <= 0.0:
        return 1
    return max(1, round(length_m / (speed_mps * dt_s)))


class SlidingMean:
    """Mean of the last `n` values pushed (of the values so far, at the start).

    Each batch sums its windows from a cumulative sum over the last `n` values and the batch,
    started afresh every batch, so round-off never accumulates over a long run."""

    def __init__(self, n: int, shape: tuple[int, ...]) -> None:
        self.n = n
        self._last = np.zeros((n, *shape))  # the last n values, oldest first (zeros before any)
        self._count = 0  # values pushed, up to n

    def push(self, value: np.ndarray, out: np.ndarray) -> None:
        """Add `value` to the window and write the window mean into `out`."""
        self.push_batch(value[None], out[None])

    def push_batch(self, values: np.ndarray, out: np.ndarray) -> None:
        """`push` of each row of `values` (B, *shape) in turn, row b's mean into `out[b]`."""
        n, n_rows = self.n, len(values)
        history = np.concatenate((self._last, values))
        sums = np.cumsum(history, axis=0)
        # the window that ends with new row t holds history[t + 1 : t + n + 1]
        window = sums[n:] - sums[:n_rows]
        counts = np.minimum(np.arange(self._count + 1, self._count + n_rows + 1), n)
        out[...] = (window / counts.reshape(-1, *([1] * (values.ndim - 1)))).reshape(out.shape)
        self._last = history[-n:].copy()
        self._count = min(self._count + n_rows, n)


class IndexCalculator:
    """Streaming indices: call `update` (or `step`) once per communication step."""

    def __init__(
        self,
        dt_s: float,
        speed_mps: float,
        static_wheel_load_N: np.ndarray | None = None,
        *,
        flange_angle_deg: float = 70.0,
        friction: float = 0.36,
        delta_q_limit: float = 0.6,
        prudhomme_alpha: float = 1.0,
        sperling_limit: float = 3.0,
        sperling_window_s: float = 5.0,
        sperling_update_s: float = 1.0,
        nadal_window_m: float = 2.0,
        prudhomme_window_m: float = 2.0,
        floor_height_m: float = -0.6,
        bogie_x_m: Sequence[float] = (7.5, -7.5),
        include_gravity_tilt: bool = False,
        gravity_mps2: float = 9.81,
        min_wheel_load_N: float = 1.0,
        settle_time_s: float = 0.0,
        track_frame: bool = False,
        acceleration_mps2: float = 0.0,
    ) -> None:
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.dt_s = dt_s
        self.speed_mps = speed_mps
        self.acceleration_mps2 = acceleration_mps2
        self.track_frame = track_frame
        self.flange_angle_deg = flange_angle_deg
        self.friction = friction
        self.nadal_limit = nadal_limit(flange_angle_deg, friction)
        self.delta_q_limit = delta_q_limit
        self.prudhomme_alpha = prudhomme_alpha
        self.sperling_limit = sperling_limit
        self.sperling_window_s = sperling_window_s
        self.nadal_window_m = nadal_window_m
        self.prudhomme_window_m = prudhomme_window_m
        self.floor_height_m = floor_height_m
        self._bogie_x = (float(bogie_x_m[0]), float(bogie_x_m[1]))
        self._tilt_g = gravity_mps2 if include_gravity_tilt else 0.0
        self._min_q = min_wheel_load_N
        self._settle_steps = math.ceil(settle_time_s / dt_s - 1e-9)

        self._n_sperling = max(8, round(sperling_window_s / dt_s))
        self._sperling_every = max(1, round(sperling_update_s / dt_s))
        self._wz_vertical = SpectralWz(self._n_sperling, dt_s, "vertical")
        self._wz_lateral = SpectralWz(self._n_sperling, dt_s, "lateral")
        self._accel = np.zeros((len(SPERLING_CHANNELS), self._n_sperling))  # ring, m/s²
        self._nadal = SlidingMean(window_samples(nadal_window_m, speed_mps, dt_s), (N_WHEELSETS, 2))
        self._prud = SlidingMean(window_samples(prudhomme_window_m, speed_mps, dt_s), (N_WHEELSETS,))

        self.values = np.full(N_VALUES, np.nan)  # layout VALUE_PATHS; NaN = not yet available
        self.static_wheel_load_N: np.ndarray | None = None
        self.prudhomme_limit_N = np.full(N_WHEELSETS, np.nan)
        self._inv_q0 = np.zeros((N_WHEELSETS, 2))
        if static_wheel_load_N is not None:
            self._set_static_load(static_wheel_load_N)

        self._make_views()
        self._work = np.empty((N_WHEELSETS, 2))
        self._k = 0
        self._wz_history: list[np.ndarray] = []
        self._max = np.full(_SY.stop - _YQ.start, -np.inf)  # running maxima of values[_YQ.._SY]
        self._min_sy = np.full(N_WHEELSETS, np.inf)

    def _make_views(self) -> None:
        # views into `values`, written in place
        self._yq = self.values[_YQ].reshape(N_WHEELSETS, 2)
        self._dq = self.values[_DQ].reshape(N_WHEELSETS, 2)
        self._sy = self.values[_SY]
        self._tracked = self.values[_YQ.start : _SY.stop]

    # pickle (the recorder process gets a copy): views would come back as separate arrays
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for view in ("_yq", "_dq", "_sy", "_tracked"):
            del state[view]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._make_views()

    def _set_static_load(self, q0: np.ndarray) -> None:
        q0 = np.array(q0, dtype=float)
        if q0.shape != (N_WHEELSETS, 2) or not np.all(q0 > 0.0):
            raise ValueError(f"static_wheel_load_N must be a positive (4, 2) array, got {q0!r}")
        self.static_wheel_load_N = q0
        self._inv_q0 = 1.0 / q0
        self.prudhomme_limit_N = np.array(
            [prudhomme_limit_N(a, self.prudhomme_alpha) for a in q0.sum(axis=1)]
        )
        self.values[_SY_LIMIT] = self.prudhomme_limit_N

    def _static_load_from(self, normal_force_N: np.ndarray, n_rows: int) -> int:
        """Unless known, the static load is the first of these `n_rows` steps with every wheel
        loaded: set it; return that step's row (0 when known, `n_rows` when none is)."""
        if self.static_wheel_load_N is not None:
            return 0
        hits = np.flatnonzero(np.all(normal_force_N.reshape(n_rows, -1) > 0.0, axis=1))
        if not hits.size:
            return n_rows
        self._set_static_load(normal_force_N[int(hits[0])])
        return int(hits[0])

    def step(self, vehicle_outputs: np.ndarray, contact: ContactResult) -> None:
        """Take one communication step's data; `values` then holds the current indices."""
        out = np.empty((1, N_VALUES))
        self.step_batch(
            vehicle_outputs[None],
            contact.normal_force_N[None],
            contact.lateral_force_N[None],
            contact.generalized_force[None],
            out,
        )

    def step_batch(
        self,
        vehicle_outputs: np.ndarray,
        normal_force_N: np.ndarray,
        lateral_force_N: np.ndarray,
        generalized_force: np.ndarray,
        out: np.ndarray,
        points: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """B steps at once: `vehicle_outputs` (B, 75), `normal_force_N` and `lateral_force_N`
        (B, 4, 2), `generalized_force` (B, 4, 4). `out` (B, N_VALUES) receives each step's
        `values`; `values` ends as the last step's. The same numbers whatever the split of a run
        into batches (tests/test_indices.py). With `track_frame` (profile contact), `points` =
        the tread's contact angle (its two points' load-weighted one) and the flange point's
        normal force, lateral force and contact angle (B, 4, 2 each): Y and Q are then the
        wheel's track-frame forces from all points (`wheel_forces_N`), so a flanging wheel's
        lifted tread is no unloading."""
        if self.track_frame and points is not None:
            normal_force_N, lateral_force_N = wheel_forces_N(normal_force_N, lateral_force_N, *points)
        if len(vehicle_outputs):
            self._batch(vehicle_outputs, normal_force_N, lateral_force_N, generalized_force[:, :, 1], out)

    def _batch(
        self,
        vehicle_outputs: np.ndarray,
        normal_force_N: np.ndarray,
        lateral_force_N: np.ndarray,
        axle_lateral_N: np.ndarray,
        out: np.ndarray,
    ) -> None:
        """step_batch: the sliding means by `SlidingMean.push_batch`, the Sperling windows at
        their steps, the maxima folded row by row."""
        n_rows = len(vehicle_outputs)
        k0 = self._k
        ks = np.arange(k0, k0 + n_rows)
        prev_dq, prev_limit = self.values[_DQ].copy(), self.values[_SY_LIMIT].copy()
        first_loaded = self._static_load_from(normal_force_N, n_rows)

        # Sperling: the car body accelerations into the ring, windows at the same steps as `step`
        outputs = vehicle_outputs
        az, pa = outputs[:, _Z_ACCEL], outputs[:, _PITCH_ACCEL]
        ay = -self.floor_height_m * outputs[:, _ROLL_ACCEL] + self._tilt_g * outputs[:, _ROLL]
        samples = np.stack((az, az - self._bogie_x[0] * pa, az - self._bogie_x[1] * pa, ay))
        n_s = self._n_sperling
        later = ks + 1 - n_s
        updates = np.flatnonzero((later >= 0) & (later % self._sperling_every == 0)).tolist()
        start = 0
        for end in [*updates, n_rows - 1]:
            first = max(start, end + 1 - n_s)  # older samples of the segment are overwritten anyway
            self._accel[:, ks[first : end + 1] % n_s] = samples[:, first : end + 1]
            out[start : end + 1, _WZ] = self.values[_WZ]
            if updates and end == updates[0]:
                updates.pop(0)
                self._k = k0 + end  # the window's last step, as `step` sees it
                self._update_sperling(int(ks[end] % n_s) + 1)
                out[end, _WZ] = self.values[_WZ]
            start = end + 1

        # Nadal, wheel unloading, Prud'homme, distance
        work = np.abs(lateral_force_N) / np.maximum(normal_force_N, self._min_q)
        self._nadal.push_batch(work, out[:, _YQ])
        out[:first_loaded, _DQ] = prev_dq
        out[:first_loaded, _SY_LIMIT] = prev_limit
        if first_loaded < n_rows and self.static_wheel_load_N is not None:
            loaded = normal_force_N[first_loaded:].reshape(-1, 2 * N_WHEELSETS)
            out[first_loaded:, _DQ] = (self.static_wheel_load_N.reshape(-1) - loaded) * self._inv_q0.reshape(
                -1
            )
            out[first_loaded:, _SY_LIMIT] = self.prudhomme_limit_N
        self._prud.push_batch(axle_lateral_N, out[:, _SY])
        out[:, _DIST] = travelled_m(ks * self.dt_s, self.speed_mps, self.acceleration_mps2)

        # maxima of Y/Q, ΔQ/Q, ΣY and the minimum of ΣY: folded row by row from the running ones
        first_max = max(first_loaded, self._settle_steps - k0, 0)
        if first_max < n_rows:
            tracked = out[first_max:, _YQ.start : _SY.stop]
            np.maximum.reduce(np.vstack((self._max, tracked)), axis=0, out=self._max)
            np.minimum.reduce(np.vstack((self._min_sy, out[first_max:, _SY])), axis=0, out=self._min_sy)
        self.values[...] = out[-1]
        self._k = k0 + n_rows

    def _update_sperling(self, start: int) -> None:
        # the ring in time order: oldest sample at `start`
        block = np.concatenate((self._accel[:, start:], self._accel[:, :start]), axis=1)
        wz = np.array(
            [
                self._wz_vertical(block[0]),
                self._wz_vertical(block[1]),
                self._wz_vertical(block[2]),
                self._wz_lateral(block[3]),
            ]
        )
        self.values[_WZ] = wz
        window_end_step = self._k  # the window's last sample is this step
        if window_end_step + 1 - self._n_sperling >= self._settle_steps:
            self._wz_history.append(wz)

    def update(self, vehicle_outputs: np.ndarray, contact: ContactResult) -> dict[str, Any]:
        """`step`, then the current values as the /indices message (NaN where not yet known)."""
        self.step(vehicle_outputs, contact)
        return self.current()

    def limits(self) -> tuple[float, ...]:
        """The fixed limits (LIMIT_NAMES order), as every /indices message carries them."""
        return (self.sperling_limit, self.nadal_limit, self.delta_q_limit)

    def current(self) -> dict[str, Any]:
        """The current values as the nested /indices message (NaN where not yet known)."""
        message: dict[str, Any] = {}
        paths = (*VALUE_PATHS, *(f"limits.{n}" for n in LIMIT_NAMES))
        for path, value in zip(paths, [*self.values.tolist(), *self.limits()], strict=True):
            *parents, key = path.split(".")
            node = message
            for p in parents:
                node = node.setdefault(p, {})
            node[key] = value
        return message

    def summary(self) -> dict[str, Any]:
        """Maxima over the run (after `settle_time_s`) and pass/fail against the limits.

        `passed` is None where an index could not be evaluated (e.g. a run shorter than one
        Sperling window).
        """

        def per_wheel(a: np.ndarray) -> dict[str, dict[str, float | None]]:
            return {
                f"wheelset{w + 1}": {s: _finite_or_none(a[w, i]) for i, s in enumerate(SIDES)}
                for w in range(N_WHEELSETS)
            }

        evaluated = self._k > self._settle_steps and self.static_wheel_load_N is not None
        n_yq = _YQ.stop - _YQ.start
        max_yq = self._max[:n_yq].reshape(N_WHEELSETS, 2)
        max_dq = self._max[n_yq : n_yq + (_DQ.stop - _DQ.start)].reshape(N_WHEELSETS, 2)
        # + 0.0: a zero minimum negated is -0.0, which would be recorded as such
        max_sy = np.maximum(self._max[_SY.start - _YQ.start :], -self._min_sy) + 0.0
        yq_max = float(max_yq.max()) if evaluated else math.nan
        dq_max = float(max_dq.max()) if evaluated else math.nan
        sy_ratio = max_sy / self.prudhomme_limit_N if evaluated else np.full(4, np.nan)

        if self._wz_history:
            hist = np.array(self._wz_history)
            wz_max, wz_mean = hist.max(axis=0), hist.mean(axis=0)
        else:
            wz_max = wz_mean = np.full(len(SPERLING_CHANNELS), np.nan)
        sperling = {
            c: {"max": _finite_or_none(wz_max[i]), "mean": _finite_or_none(wz_mean[i])}
            for i, c in enumerate(SPERLING_CHANNELS)
        }
        sections: dict[str, dict[str, Any]] = {
            "sperling": {
                **sperling,
                "windows": len(self._wz_history),
                "window_s": self.sperling_window_s,
                "floor_height_m": self.floor_height_m,
                "limit": self.sperling_limit,
                "passed": _pass(float(np.max(wz_max)), self.sperling_limit),
            },
            "nadal": {
                "max_y_over_q": per_wheel(max_yq),
                "max": _finite_or_none(yq_max),
                "limit": self.nadal_limit,
                "flange_angle_deg": self.flange_angle_deg,
                "friction": self.friction,
                "window_m": self.nadal_window_m,
                "passed": _pass(yq_max, self.nadal_limit),
            },
            "wheel_unloading": {
                "max_delta_q_over_q": per_wheel(max_dq),
                "max": _finite_or_none(dq_max),
                "limit": self.delta_q_limit,
                "static_wheel_load_N": (
                    None if self.static_wheel_load_N is None else self.static_wheel_load_N.tolist()
                ),
                "passed": _pass(dq_max, self.delta_q_limit),
            },
            "prudhomme": {
                "max_abs_sum_y_N": {
                    f"wheelset{w + 1}": _finite_or_none(max_sy[w]) for w in range(N_WHEELSETS)
                },
                "limit_N": {
                    f"wheelset{w + 1}": _finite_or_none(self.prudhomme_limit_N[w]) for w in range(N_WHEELSETS)
                },
                "alpha": self.prudhomme_alpha,
                "window_m": self.prudhomme_window_m,
                "passed": _pass(float(np.max(sy_ratio)), 1.0),
            },
        }
        verdicts = [section["passed"] for section in sections.values()]
        passed = None if None in verdicts else all(verdicts)
        return {
            **sections,
            "steps": self._k,
            "settle_time_s": self._settle_steps * self.dt_s,
            "passed": passed,
        }


def _finite_or_none(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _pass(value: float, limit: float) -> bool | None:
    return None if not math.isfinite(value) else bool(value <= limit)
