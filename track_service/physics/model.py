"""TrackModel: irregularities + contact for one run — what the track service evaluates each step.

The track position of wheelset j at time t is x_j(t) = start_position_m + speed_mps·t +
acceleration_mps2·t²/2 + wheelset_x_m[j] (the vehicle's centre is at start_position_m at t = 0;
wheelset 1 leads); the speed is V(t) = speed_mps + acceleration_mps2·t (default acceleration 0:
constant speed; a speed ramp otherwise, docs/stability.md). The speed follows from the request's
time alone, so the protocol carries none.
`evaluate` returns the contact at time_s for the wheelset state given and the rail offsets and
rates at end_time_s (the end of the communication step), as a ContactResult.
Conventions (signs, rail offsets, Jacobians): contact.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import numpy as np

from track_service.physics import validation as v
from track_service.physics.contact import ContactModel, WheelsetContact, as_state, rail_motion
from track_service.physics.irregularities import Irregularity, LeadIn, from_config
from track_service.physics.parameters import ContactParameters
from track_service.physics.profile_contact import ProfileContactModel
from track_service.result import BUFFER_SIZE, ContactResult

DEFAULT_WHEELSET_X_M = (8.8, 6.2, -6.2, -8.8)  # DESIGN.md: bogie centres ±7.5 m, axles ±1.3 m
GRAVITY_MPS2 = 9.81

# The paper's masses (DESIGN.md, Table 1).
CARBODY_MASS_KG = 49120.0
BOGIE_MASS_KG = 11000.0
WHEELSET_MASS_KG = 1500.0


def static_wheel_load_N(
    carbody_mass_kg: float = CARBODY_MASS_KG,
    bogie_mass_kg: float = BOGIE_MASS_KG,
    wheelset_mass_kg: float = WHEELSET_MASS_KG,
    gravity_mps2: float = GRAVITY_MPS2,
) -> float:
    """Vertical load of one of the 8 wheels of the symmetric vehicle at rest: (m_c + 2 m_b + 4 m_w) g / 8
    (94.57 kN with the paper's masses)."""
    return (carbody_mass_kg + 2.0 * bogie_mass_kg + 4.0 * wheelset_mass_kg) * gravity_mps2 / 8.0


class TrackModel:
    """One run's track: irregularity model, contact parameters, speed and wheelset positions."""

    def __init__(
        self,
        irregularity: Irregularity,
        contact: ContactParameters,
        speed_mps: float,
        wheelset_x_m: Sequence[float] = DEFAULT_WHEELSET_X_M,
        start_position_m: float = 0.0,
        acceleration_mps2: float = 0.0,
    ) -> None:
        self.irregularity = irregularity
        self.contact = contact
        self.speed_mps = float(speed_mps)  # at t = 0 (the speed throughout at acceleration 0)
        self.acceleration_mps2 = float(acceleration_mps2)
        offsets = np.asarray(wheelset_x_m, dtype=float)
        if offsets.shape != (4,) or not np.all(np.isfinite(offsets)):
            raise ValueError(f"wheelset_x_m must be 4 finite numbers, got {wheelset_x_m!r}")
        self.wheelset_x_m = offsets
        self.start_position_m = float(start_position_m)
        self.contact_model: ContactModel | ProfileContactModel = (
            ContactModel(contact) if contact.profile is None else ProfileContactModel(contact)
        )
        self._x0 = offsets + self.start_position_m  # x_j(t) = x0_j + V t + a t²/2: track_position_m
        self._geometry = irregularity.compiled
        self._prepared: tuple[float, float, np.ndarray] | None = None  # see prepare()

    @classmethod
    def from_config(cls, mapping: Mapping[str, Any]) -> TrackModel:
        """Build from {"speed_mps", "wheelset_x_m"?, "start_position_m"?, "track"?: {…}, "contact"?: {…}}
        (`track.lead_in_m`, default 0: fade the irregularities in over that length from the front
        wheelset's start position), checked first by `validation.check_configure`
        (schemas/configure.schema.json, then the rules between keys): every error names the key
        with its bound or allowed values (``track.vertical.wavelength_m must be > 0, got -1``)."""
        config = v.check_configure(mapping)
        wheelset_x = config.get("wheelset_x_m", DEFAULT_WHEELSET_X_M)
        start = config.get("start_position_m", 0.0)
        contact = ContactParameters.from_mapping(config.get("contact"))
        track = dict(config.get("track") or {})
        lead_in_m = track.pop("lead_in_m", 0.0)
        irregularity: Irregularity = from_config(track, contact)
        if lead_in_m > 0.0:
            # the ramp starts where the front wheelset stands at t = 0
            irregularity = LeadIn(irregularity, start + max(wheelset_x), lead_in_m)
        acceleration = config.get("acceleration_mps2", 0.0)
        return cls(irregularity, contact, config["speed_mps"], wheelset_x, start, acceleration)

    # ------------------------------------------------------------ track

    def speed_at_mps(self, time_s: float) -> float:
        """V(t) = speed_mps + acceleration_mps2 t; a ramp that would stop or reverse is refused
        (ValueError naming the time), not run backwards."""
        if self.acceleration_mps2 == 0.0:
            return self.speed_mps
        # per step on the service's path: scalar arithmetic, the same floats as speeds_at_mps
        speed = self.speed_mps + self.acceleration_mps2 * float(time_s)
        if speed < 0.0:
            raise _reversed(speed, float(time_s))
        return speed

    def speeds_at_mps(self, times_s: np.ndarray) -> np.ndarray:
        """`speed_at_mps` at each of `times_s` (the monolithic reference's substeps)."""
        speeds = self.speed_mps + self.acceleration_mps2 * times_s
        if speeds.size and speeds.min() < 0.0:
            i = int(np.argmin(speeds))
            raise _reversed(float(speeds.flat[i]), float(np.ravel(times_s)[i]))
        return speeds

    def track_position_m(self, time_s: float) -> np.ndarray:
        """x of the four wheelsets at `time_s` (4,)."""
        return travelled_m(np.asarray(time_s, dtype=float), self.speed_mps, self.acceleration_mps2) + self._x0

    def rail_motion(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Rail offsets (4, 4) for each wheelset's (z, y, roll, yaw) and their time rates (4, 4)."""
        geometry = self.irregularity.evaluate(self.track_position_m(time_s))
        return rail_motion(geometry, self.contact, self.speed_at_mps(time_s))

    # ------------------------------------------------------------ contact

    def evaluate(
        self,
        step: int,
        time_s: float,
        end_time_s: float,
        displacement: np.ndarray,
        velocity: np.ndarray,
    ) -> ContactResult:
        """Contact at `time_s` for wheelset displacements/velocities (4, 4) in DOF order
        (z, y, roll, yaw); rail offsets and rates at `end_time_s`."""
        buffer, in_contact = np.empty(BUFFER_SIZE), np.empty((4, 2), dtype=np.bool_)
        self.evaluate_into(
            time_s,
            end_time_s,
            as_state(displacement, "displacement"),
            as_state(velocity, "velocity"),
            buffer,
            in_contact,
        )
        return ContactResult.from_buffer(int(step), float(time_s), float(end_time_s), buffer, in_contact)

    def evaluate_into(
        self,
        time_s: float,
        end_time_s: float,
        displacement: np.ndarray,
        velocity: np.ndarray,
        out: np.ndarray,
        in_contact: np.ndarray,
    ) -> None:
        """`evaluate` without the checks and allocations, for the service's per-step path: writes
        every array of the result into `out` (BUFFER_SIZE,), the layout of ContactResult.from_buffer
        and of the contact reply's body (so `out` may be a view of the reply message), and
        `in_contact` (4, 2) bool. The arrays must be C-contiguous float64 of exactly those shapes
        (the compiled kernel does not check): the caller's construction guarantees it."""
        prepared = self._prepared
        if prepared is not None and prepared[0] == time_s and prepared[1] == end_time_s:
            geometry = prepared[2]
        else:
            geometry = self._rail_geometry(time_s, end_time_s)
        # One compiled call writes every array of the result into one buffer (the wire body). On a
        # ramp the kernel's one speed is V(time_s), also for the rail rates at end_time_s: they
        # differ by a·H (3e-4 m/s at 0.28 m/s², 1 ms), 1e-5 of V (docs/stability.md)
        self.contact_model.evaluate_on_track_into(
            geometry, self.speed_at_mps(time_s), displacement, velocity, out, in_contact
        )

    def prepare(self, time_s: float, end_time_s: float) -> None:
        """Compute the track under the wheelsets for a step expected next, so that `evaluate_into`
        for exactly these times only evaluates the contact: the service calls it after replying,
        while the orchestrator steps the vehicle (the irregularity is known ahead; the state is
        not). Any other times are computed as usual, so a wrong guess costs nothing but time."""
        self._prepared = (time_s, end_time_s, self._rail_geometry(time_s, end_time_s))

    def _rail_geometry(self, time_s: float, end_time_s: float) -> np.ndarray:
        """RailGeometry data (3, 2, 2, 8) under the wheelsets at `time_s` (columns 0–3), then at
        `end_time_s` (4–7): one irregularity call for both times."""
        return self.rail_geometry(np.array(((time_s, end_time_s),)))

    def rail_geometry(self, times_s: np.ndarray) -> np.ndarray:
        """RailGeometry data (3, 2, 2, 8 n) for n pairs of times (time, end time), float64 (n, 2):
        columns 8 i … 8 i + 3 under the wheelsets at times_s[i, 0], 8 i + 4 … 8 i + 7 at
        times_s[i, 1] — the `geometry` of ContactModel.evaluate_on_track_into for pair i. One
        irregularity call for them all (the monolithic reference asks for 32 steps' substeps)."""
        x = travelled_m(times_s[:, :, None], self.speed_mps, self.acceleration_mps2) + self._x0  # (n, 2, 4)
        geometry = np.zeros((3, 2, 2, x.size))
        self._geometry.accumulate(x.ravel(), geometry)
        return geometry

    def evaluate_relative(
        self,
        relative_displacement: np.ndarray,
        relative_velocity: np.ndarray,
        yaw_rate_radps: np.ndarray | None = None,
    ) -> WheelsetContact:
        """Contact for states given relative to the rail (yaw rate: absolute, default the relative
        one, i.e. a straight track)."""
        dv = np.asarray(relative_velocity, dtype=float)
        yaw_rate = dv[:, 3] if yaw_rate_radps is None else yaw_rate_radps
        return self.contact_model.evaluate(relative_displacement, dv, yaw_rate, self.speed_mps)

    # ------------------------------------------------------------ statics

    def static_relative_displacement(self, wheel_load_N: float | None = None) -> np.ndarray:
        """(4, 4) wheelset displacements relative to the rail at which each wheel carries the
        vertical load `wheel_load_N` (default: the paper's vehicle, `static_wheel_load_N()`),
        on tangent track at rest: z = −δ/cosγ0 with N cosγ0 = load (the normal leans by γ0)."""
        if wheel_load_N is None:
            load = static_wheel_load_N()
        else:
            load = v.number(wheel_load_N, "wheel_load_N", ge=0.0)
        m = self.contact_model
        approach = m.approach_for_normal_force(load / m.cos_gamma)
        out = np.zeros((4, 4))
        out[:, 0] = -approach / m.cos_gamma
        return out


TimeT = TypeVar("TimeT", float, np.ndarray)  # a time in s or an array of them


def travelled_m(time_s: TimeT, speed_mps: float, acceleration_mps2: float = 0.0) -> TimeT:
    """Distance run in `time_s` (a float, or an array of times) from speed `speed_mps` at constant
    acceleration: V t + a t²/2 (at a = 0 exactly V t, the constant-speed floats of before). The one
    formula of the run's position: the track model's, the recording's and the indices'
    (docs/stability.md, speed ramp)."""
    if acceleration_mps2 == 0.0:
        return time_s * speed_mps
    return time_s * speed_mps + 0.5 * acceleration_mps2 * time_s * time_s


def ramp_duration_s(speed_mps: float, acceleration_mps2: float, length_m: float) -> float:
    """Time to run `length_m` from `speed_mps` at constant acceleration: the root of
    V0 T + a T²/2 = L, T = 2 L / (V0 + √(V0² + 2 a L)) (L / V0 at a = 0). ValueError when the
    speed reaches 0 first (a falling ramp that stops within L)."""
    if acceleration_mps2 == 0.0:
        return length_m / speed_mps
    square = speed_mps * speed_mps + 2.0 * acceleration_mps2 * length_m
    if square <= 0.0:
        stop_m = -speed_mps * speed_mps / (2.0 * acceleration_mps2)
        raise ValueError(f"the speed ramp stops after {stop_m:.6g} m, before the run's {length_m:g} m")
    return 2.0 * length_m / (speed_mps + math.sqrt(square))


def warm_up() -> float:
    """Compile, or load from numba's on-disk cache, every kernel of the per-step path (a few
    seconds once per machine, tens of ms after), so that no step of a run pays for it — a
    service's first reply would otherwise miss its client's timeout on a fresh machine.
    Returns the seconds taken."""
    start = time.perf_counter()
    model = TrackModel.from_config(
        {
            "speed_mps": 10.0,
            "track": {
                "lead_in_m": 1.0,
                "vertical": {"amplitude_m": 1e-3, "wavelength_m": 10.0},
                "stochastic": {"spectrum": "fra", "track_class": 6, "bands": 2, "wavelength_max_m": 3.0},
            },
        }
    )
    zero = np.zeros((4, 4))
    model.evaluate(0, 0.0, 1e-3, model.static_relative_displacement(), zero)  # irregularity, _on_track
    # the service's fast path hands _on_track read-only views of the request bytes, another
    # specialisation: unwarmed, a service's first reply loaded it (16 ms) or, on a fresh machine,
    # compiled it (1.4 s) — measured 2026-12-13, docs/startup.md
    request = np.frombuffer(bytes(2 * 16 * 8)).reshape(2, 4, 4)
    model.evaluate_into(
        0.0, 1e-3, request[0], request[1], np.empty(BUFFER_SIZE), np.empty((4, 2), dtype=np.bool_)
    )
    model.rail_motion(0.0)  # _rail alone
    model.evaluate_relative(zero, zero)  # _contact alone
    model.contact_model.penetration_m(zero)
    _warm_up_profile_kernels(request)
    return time.perf_counter() - start


def _warm_up_profile_kernels(request: np.ndarray) -> None:
    """The profile contact's kernels on a 2-row stand-in table (its values do not matter; the
    real table takes seconds to build, which a service start must not pay)."""
    from track_service.physics import contact as c

    pc = np.ones(c.PC_SIZE + 2 * c.P_COLUMNS)
    pc[c.PC_Y0], pc[c.PC_INV_DY], pc[c.PC_ROWS], pc[c.PC_R0] = 0.0, 1.0, 2.0, 0.46
    geometry = np.zeros((3, 2, 2, 8))
    flags = np.empty((4, 2), dtype=np.bool_)
    c._profile_on_track(pc, geometry, 10.0, request[0], request[1], np.empty(BUFFER_SIZE), flags)
    zero = np.zeros((4, 4))
    c._profile_contact(
        pc, zero, zero, np.zeros(4), 10.0, np.empty(BUFFER_SIZE), np.empty((4, 2, c.P_SLOTS)), flags
    )


def on_track_stiffness(
    params: ContactParameters | None = None,
    wheel_load_N: float | None = None,
    speed_mps: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Linearised contact of one wheelset at its static pose on tangent track: (K, C), 4×4 in
    (z, y, roll, yaw), as positive stiffness/damping to add to the vehicle's (K = −∂Q/∂q,
    C = −∂Q/∂q̇). At speed 0 only the normal contact (with its gravitational stiffness)."""
    model = TrackModel(from_config(None), params or ContactParameters(), speed_mps)
    dq = model.static_relative_displacement(wheel_load_N)
    c = model.evaluate_relative(dq, np.zeros((4, 4)))
    return -c.stiffness_jacobian[0], -c.damping_jacobian[0]


def _reversed(speed_mps: float, time_s: float) -> ValueError:
    """The error of a speed ramp that would stop or reverse (TrackModel.speed_at_mps)."""
    return ValueError(f"the speed ramp reaches {speed_mps:.6g} m/s < 0 at t = {time_s:g} s")
