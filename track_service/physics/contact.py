"""Wheel–rail contact of the four wheelsets: normal and creep forces, generalised forces on each
wheelset's (z, y, roll, yaw) and their analytic Jacobians; and the rail offsets the forces are
measured against. One compiled (numba) loop over the 8 wheels, no root finding in the hot path.
Decisions, with the numbers they lead to: docs/contact.md.

Axes and signs (DESIGN.md, ROS REP 103): x forward (direction of travel), y left, z up; roll about
x (positive lifts the left side), yaw about z. Wheelset DOFs (z, y, φ, ψ); side s = +1 left wheel
(at y = +b0), s = −1 right wheel. Displacement 0 is a wheelset that just touches the undisturbed
rails with zero penetration (gravity acts in the vehicle FMU, so static equilibrium is at negative z).

Rail offsets r = (z_o, y_o, φ_o, ψ_o) of a wheelset at track position x, from the rails' vertical
z_L, z_R and lateral y_L, y_R offsets (irregularities.py) and b0, r0, λ:

    φ_o = (z_L − z_R) / (2 b0)                 cross-level angle
    z_o = (z_L + z_R)/2 − λ (y_L − y_R)/2      mean rail height; a wider gauge lets the cone sink
    y_o = (y_L + y_R)/2 − r0 φ_o               alignment; a wheelset rolled with the track about
                                               the rail top has its centre r0 φ_o lower-side
    ψ_o = d/dx (y_L + y_R)/2                   track direction

i.e. r is the pose of a wheelset that touches both rails with zero penetration, centred and
aligned with the track. The rates are ṙ = V dr/dx. With Δq = q − r, Δq̇ = q̇ − ṙ, every force
below depends on (Δq, Δq̇) only — except through the absolute yaw rate ψ̇ = Δψ̇ + ψ̇_o in the
longitudinal creepage (−s b0 ψ̇/V) and in the spin (ψ̇/V): following a curved alignment
(ψ̇_o = V d²y/dx²) really does make the outer wheel roll further, so that curving creep cannot be
written in relative terms. (Folding the gauge into z_o adds an O(λ²) term V λ sinγ0 g'/2 to ξ_y;
accepted.) An FMU linearising in relative motion thus misses only the change of ψ̇_o within a step.

Geometry (linearised about the nominal contact, conical tread of slope λ = tan γ0, contact
point on the wheel at (0, s b0, −r0) from the wheelset centre, fixed on the rail's nominal
contact line — the rail head is a knife edge for the kinematics, its crown radius enters the
Hertz curvature only):

    penetration along the normal (δ > 0 in contact)
      δ_s = s sinγ0 (Δy + r0 Δφ) − cosγ0 (Δz + s b0 Δφ) + cosγ0 (Δy Δφ + (r0 + λ b0) Δφ²/2)
    The quadratic terms are the exact second-order geometry of a cone on a knife edge (the
    normals turn with the roll); under the static loads they give the gravitational stiffness.
    rolling radius  r_s = r0 + s λ (Δy + r0 Δφ) + common part (a free-rolling wheelset spins at
    V over the mean radius, so the common part, e.g. from the gauge, makes no creep).
    contact frame   normal n_s = (0, −s sinγ0, cosγ0) (force of the rail on the wheel points
    up and towards the track centre), lateral tangent t_s = (0, cosγ0, s sinγ0), and x.

Creepages (wheel material velocity minus rail material velocity at the contact, over V; §3.1):

    ξ_x = −s λ (Δy + r0 Δφ)/r0 − s b0 ψ̇/V
    ξ_y = [cosγ0 (Δẏ + r0 Δφ̇ − V Δψ) + s sinγ0 (Δż + s b0 Δφ̇)] / V
    φ   = cosγ0 ψ̇/V − s sinγ0/r0                                     [1/m]

The contact point's lateral velocity is Δẏ + r0 Δφ̇, the same point whose lateral position sets
the rolling radius, so Klingel's relation holds exactly for the contact points: λ is the
model's equivalent conicity and its kinematic wavelength is 2π √(r0 b0/λ).

Forces on the wheel: N = C_H ⟨δ⟩^1.5 (+ c_n δ̇, never pulling; N = 0 and `in_contact` False when
δ ≤ 0), Kalker linear F_x = −f11 ξ_x, F_y = −f22 ξ_y − f23 φ, M_z = f23 ξ_y − f33 φ (f_ij from
the Hertz ellipse: f11, f22 ∝ δ, f23 ∝ δ^1.5, f33 ∝ δ²), then Shen–Hedrick–Elkins saturation
of the resultant with the same factor on M_z (saturation.py). A positive lateral creepage gives
a negative lateral force on the wheel (it opposes the slip); the creep power F_x ξ_x + F_y ξ_y
+ M_z φ is never positive. At speed 0, or with μ = 0, there are no tangential forces.

Generalised forces on the wheelset: virtual power of the force F = F_x x + F_y t_s + N n_s and
moment M_z n_s acting at the contact point,

    Q = −N ∂δ/∂q + F_x (0, 0, 0, −s b0) + F_y (s sinγ0, cosγ0, r0 cosγ0 + b0 sinγ0, 0)
        + M_z (0, 0, 0, cosγ0)

(forces in N, moments in N m), summed over the two wheels. The same kinematics give the creepage,
so the creep forces only dissipate and the normal force is conservative (its stiffness is
symmetric).

Jacobians: stiffness_jacobian[w, i, j] = ∂Q_i/∂q_j and damping_jacobian[w, i, j] = ∂Q_i/∂q̇_j of
wheelset w at fixed time (fixed rail), i.e. plain derivatives — a restoring contact has
∂Q_z/∂z < 0, and the FMU's effective stiffness is K − stiffness_jacobian. They equal the
derivatives with respect to Δq, Δq̇. Analytic, including the saturation and the δ-dependence of
the creep coefficients; one-sided (zero) outside contact.

Spin moment: scaled by the same saturation factor as the forces (see saturation.py).
Defaults and sources: parameters.py. Neglected: yaw's effect on the contact geometry
(gravitational yaw stiffness, contact point shift), the wheelset spin perturbation (no spin DOF),
the migration of the contact point across the rail crown (raises the conicity of a real cone on
a 0.3 m crown by λR/b0 ≈ 1.6 %; here λ is the equivalent conicity) and flange contact — which
the profile option has: real profiles, three points per wheel, the kernels at the end of this
module (profile_contact.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from track_service.physics._jit import dispatcher, kernel
from track_service.physics.hertz import shape_for
from track_service.physics.irregularities import RailGeometry
from track_service.physics.kalker import KalkerCoefficients, kalker_coefficients
from track_service.physics.parameters import ContactParameters
from track_service.result import BUFFER_SIZE, FIELD_SLICES

_TINY = 1e-300  # floor of divisors that vanish out of contact
# What the forces depend on per wheelset DOF (z, y, roll, yaw), for displacement and velocity:
# 1 the motion relative to the rail, 0 the absolute one (the yaw rate, module docstring). The
# configure reply announces it (`rail_weights`, docs/protocol.md); the vehicle FMU linearises the
# force in that quantity (its contact.rail_weight.* parameters), so the coupling stays 2nd order.
RAIL_WEIGHTS = ((1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0, 0.0))

# Output buffer of the kernels: float64, the array fields of ContactResult in ARRAY_FIELDS order,
# i.e. the contact reply's body on the wire; the kernels index it with the offsets below, which
# live here so that their compiled, cached code changes with them (checked against result.py).
_PER_WHEEL = (
    "normal_force_N",
    "longitudinal_force_N",
    "lateral_force_N",
    "spin_moment_Nm",
    "creepage_longitudinal",
    "creepage_lateral",
    "creepage_spin_per_m",
    "semi_axis_a_m",
    "semi_axis_b_m",
    "saturation",
    "in_contact",
)  # (4, 2) each, field k at 8 k
_N, _FX, _FY, _MZ, _XI_X, _XI_Y, _SPIN, _A, _B, _SAT, _IN = range(11)
_GF, _SJ, _DJ = 88, 104, 168  # generalized_force (4, 4), stiffness_ and damping_jacobian (4, 4, 4)
_IRR, _OFF, _RATE, _EXTRA = 232, 248, 264, 280  # irregularity_m (4, 2, 2), rail_offset, rail_rate (4, 4)
# per wheel (4, 2) each, field k at _EXTRA + 8 k: the tread point's contact angle, the flange point
_EXTRA_PER_WHEEL = (
    "contact_angle_rad",
    "flange_normal_force_N",
    "flange_lateral_force_N",
    "flange_contact_angle_rad",
    "flange_in_contact",
)
_END = _EXTRA + 8 * len(_EXTRA_PER_WHEEL)
_LAYOUT = (
    [(name, slice(8 * k, 8 * k + 8)) for k, name in enumerate(_PER_WHEEL)]
    + [
        ("generalized_force", slice(_GF, _SJ)),
        ("stiffness_jacobian", slice(_SJ, _DJ)),
        ("damping_jacobian", slice(_DJ, _IRR)),
        ("irregularity_m", slice(_IRR, _OFF)),
        ("rail_offset", slice(_OFF, _RATE)),
        ("rail_rate", slice(_RATE, _EXTRA)),
    ]
    + [(name, slice(_EXTRA + 8 * k, _EXTRA + 8 * k + 8)) for k, name in enumerate(_EXTRA_PER_WHEEL)]
)
if list(FIELD_SLICES.items()) != _LAYOUT or BUFFER_SIZE != _END:
    raise ImportError(
        "ContactResult's array layout changed: update the offsets in track_service/physics/contact.py"
    )

# Constants of one ContactParameters, one float64 array for the kernels.
_C_H, _A_SQRT, _B_SQRT, _SG, _CG, _LAM, _R0, _B0, _MU, _CN = range(10)
_LAW = 10  # 27 values: (F_x, F_y, M_z) = Σ_p δ^p L_p (ξ_x, ξ_y, φ), L as (p = 1, 1.5, 2; force; creepage)
_N_CONSTANTS = _LAW + 27


@dataclass(frozen=True)
class WheelsetContact:
    """Contact of the four wheelsets: per wheel arrays (4, 2) = (wheelset, side left/right),
    per wheelset generalised forces (4, 4) and Jacobians (4, 4, 4) (see the module docstring)."""

    normal_force_N: np.ndarray
    longitudinal_force_N: np.ndarray
    lateral_force_N: np.ndarray
    spin_moment_Nm: np.ndarray
    creepage_longitudinal: np.ndarray
    creepage_lateral: np.ndarray
    creepage_spin_per_m: np.ndarray
    semi_axis_a_m: np.ndarray
    semi_axis_b_m: np.ndarray
    saturation: np.ndarray  # |F_tangential| / (μN), 0 … 1 (0 out of contact)
    in_contact: np.ndarray  # bool
    penetration_m: np.ndarray  # δ along the normal, negative = gap
    generalized_force: np.ndarray
    stiffness_jacobian: np.ndarray
    damping_jacobian: np.ndarray


class ContactModel:
    """Precomputed constants of one ContactParameters (the Hertz shape, hence a/b and the Kalker
    coefficients, are load-independent for a conical tread) and the evaluation.

    Implementation: one compiled kernel (`_contact`, numba) loops over the 4 wheelsets × 2
    wheels with the formulas of the module docstring. The forces' derivatives are first taken
    with respect to the local variables ℓ = (δ, ξ_x, ξ_y, φ) of each wheel, then mapped: with
    P_s = −(∂N/∂δ) ∂δ/∂q + T_s ∂F/∂δ per wheel,
      ∂Q/∂q = Σ_s P_s ⊗ ∂δ/∂q − (ΣN) H + Σ_s T_s (∂F/∂ξ) (∂ξ/∂q),   (likewise ∂/∂q̇)
    where T_s holds the columns of Q per unit (F_x, F_y, M_z) and H is the Hessian of δ.
    """

    def __init__(self, params: ContactParameters) -> None:
        self.params = params
        shape = shape_for(params)
        self.hertz = shape
        self.kalker = kalker_coefficients(shape.a_over_b, params.poisson_ratio)
        lam, r0, b0 = params.conicity, params.wheel_radius_m, params.contact_half_distance_m
        gamma = math.atan(lam)
        sg, cg = math.sin(gamma), math.cos(gamma)
        self.sin_gamma, self.cos_gamma = sg, cg
        c_h = shape.stiffness_constant
        self._c_h = c_h
        a_per_sqrt_m, b_per_sqrt_m = semi_axes_per_sqrt_m(c_h, shape.a_per_cbrt_N, shape.b_per_cbrt_N)
        k11, k22, k23, k33 = creep_constants(
            a_per_sqrt_m, b_per_sqrt_m, self.kalker, params.shear_modulus_Pa * params.creep_scale
        )
        # Linear law (F_x, F_y, M_z) = Σ_p δ^p L_p (ξ_x, ξ_y, φ) for p = 1, 1.5, 2 (§2.1 signs).
        law = np.zeros((3, 3, 3))  # (power, force, creepage)
        law[0, 0, 0], law[0, 1, 1] = -k11, -k22  # F_x = −f11 ξ_x, F_y = −f22 ξ_y …
        law[1, 1, 2], law[1, 2, 1] = -k23, k23  # … − f23 φ;  M_z = f23 ξ_y …
        law[2, 2, 2] = -k33  # … − f33 φ
        constants = np.zeros(_N_CONSTANTS)
        constants[:_LAW] = (
            c_h,
            a_per_sqrt_m,
            b_per_sqrt_m,
            sg,
            cg,
            lam,
            r0,
            b0,
            params.friction_coefficient,
            params.normal_damping_Nspm,
        )
        constants[_LAW:] = law.ravel()
        self._constants = constants

    # ------------------------------------------------------------ geometry

    def penetration_m(self, relative_displacement: np.ndarray) -> np.ndarray:
        """δ (4, 2) along the contact normal for wheelset displacements relative to the rail."""
        out = np.empty((4, 2))
        _penetrations(self._constants, as_state(relative_displacement, "relative_displacement"), out)
        return out

    def approach_for_normal_force(self, normal_force_N: float) -> float:
        """δ carrying the normal force N (Hertz, δ = (N/C_H)^(2/3))."""
        return float((normal_force_N / self._c_h) ** (2.0 / 3.0))

    # ------------------------------------------------------------ forces

    def evaluate(
        self,
        relative_displacement: np.ndarray,
        relative_velocity: np.ndarray,
        yaw_rate_radps: np.ndarray,
        speed_mps: float,
    ) -> WheelsetContact:
        """Contact of the 4 wheelsets. `relative_displacement`, `relative_velocity`: (4, 4) arrays
        q − r, q̇ − ṙ in DOF order (z, y, roll, yaw); `yaw_rate_radps`: (4,) absolute ψ̇ (it
        enters the curving creep); `speed_mps`: V ≥ 0."""
        return evaluate_kernel(
            _contact,
            self._constants,
            relative_displacement,
            relative_velocity,
            yaw_rate_radps,
            speed_mps,
            (4, 2),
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
        """One track-service step: from `geometry` (3, 2, 2, 8), the RailGeometry data under the 4
        wheelsets at the contact time and then at the end time, the rail offsets and rates, the
        contact for the absolute wheelset state (4, 4) `displacement`, `velocity`, and the
        irregularity, rail offsets and rates at the end time, written into `out` (BUFFER_SIZE,), the
        buffer of ContactResult.from_buffer, and `in_contact` (4, 2) bool. Unchecked: every array
        must be C-contiguous float64 (bool) of exactly its shape — the kernel indexes blindly."""
        _on_track(self._constants, geometry, float(speed_mps), displacement, velocity, out, in_contact)

    @property
    def constants(self) -> np.ndarray:
        """The parameters as the kernels read them (float64; not to be written): the first
        argument of `self.on_track_kernel()`. Writable, as the service passes it: a read-only array
        would be another specialisation of the kernel to compile."""
        return self._constants

    def on_track_kernel(self) -> Any:
        """The compiled kernel behind `evaluate_on_track_into`, numba's dispatcher, for a compiled
        loop elsewhere that evaluates the contact many times (the monolithic reference,
        orchestrator/cosim/reference_kernel.py), so that the contact is defined here only.
        Arguments: (self.constants, geometry (3, 2, 2, 8), speed_mps, displacement (4, 4), velocity
        (4, 4), out (BUFFER_SIZE,), in_contact (4, 2) bool), every array C-contiguous and unchecked
        (evaluate_on_track_into). Every contact model has one with these arguments."""
        return dispatcher(_on_track)


def semi_axes_per_sqrt_m(
    stiffness_constant: ArrayLike, a_per_cbrt_N: ArrayLike, b_per_cbrt_N: ArrayLike
) -> tuple[Any, Any]:
    """The Hertz semi-axes a, b per √δ (a, b ∝ N^(1/3) = (C_H δ^1.5)^(1/3)), of floats or arrays."""
    cbrt_c_h = np.asarray(stiffness_constant) ** (1.0 / 3.0)
    return np.asarray(a_per_cbrt_N) * cbrt_c_h, np.asarray(b_per_cbrt_N) * cbrt_c_h


def creep_constants(
    a_per_sqrt_m: ArrayLike, b_per_sqrt_m: ArrayLike, kalker: KalkerCoefficients, shear_Pa: float
) -> tuple[Any, Any, Any, Any]:
    """Kalker's linear creep constants k11, k22 (×δ), k23 (×δ^1.5), k33 (×δ²): f_ij = G (ab)^p C_ij
    with ab = (a b per √δ)² δ, so f11, f22 ∝ δ, f23 ∝ δ^1.5, f33 ∝ δ² (floats or arrays)."""
    ab = np.asarray(a_per_sqrt_m) * np.asarray(b_per_sqrt_m)
    return (
        shear_Pa * ab * kalker.C11,
        shear_Pa * ab * kalker.C22,
        shear_Pa * ab**1.5 * kalker.C23,
        shear_Pa * ab**2 * kalker.C33,
    )


def evaluate_kernel(
    kernel: Any,
    constants: np.ndarray,
    relative_displacement: np.ndarray,
    relative_velocity: np.ndarray,
    yaw_rate_radps: np.ndarray,
    speed_mps: float,
    penetration_shape: tuple[int, ...],
) -> WheelsetContact:
    """A relative-state contact kernel (`_contact`, `_profile_contact`) on checked inputs, its
    buffer as a WheelsetContact: ContactModel.evaluate's and ProfileContactModel.evaluate's body
    (`penetration_shape` (4, 2) for the cone, (4, 2, P_SLOTS) for a profile's points)."""
    yaw = np.ascontiguousarray(yaw_rate_radps, dtype=np.float64)
    if yaw.shape != (4,):
        raise ValueError(f"yaw_rate_radps must have shape (4,), got {yaw.shape}")
    out = np.empty(BUFFER_SIZE)
    penetration = np.empty(penetration_shape)
    in_contact = np.empty((4, 2), dtype=np.bool_)
    kernel(
        constants,
        as_state(relative_displacement, "relative_displacement"),
        as_state(relative_velocity, "relative_velocity"),
        yaw,
        float(speed_mps),
        out,
        penetration,
        in_contact,
    )
    wheel = out[:_GF].reshape(11, 4, 2)
    return WheelsetContact(
        *wheel[:_IN],
        in_contact,
        penetration,  # type: ignore[call-arg]
        out[_GF:_SJ].reshape(4, 4),
        out[_SJ:_DJ].reshape(4, 4, 4),
        out[_DJ:_IRR].reshape(4, 4, 4),
    )


def as_state(value: np.ndarray, name: str) -> np.ndarray:
    """A (4, 4) float64 C array for the kernels (which do not check shapes)."""
    a = np.ascontiguousarray(value, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {a.shape}")
    return a


def rail_motion(
    geometry: RailGeometry, params: ContactParameters, speed_mps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Rail offsets r (n, 4) for the wheelset DOFs (z, y, roll, yaw) at the geometry's n positions
    and their time rates ṙ = V dr/dx (module docstring)."""
    data = np.ascontiguousarray(geometry.data, dtype=np.float64)
    n = data.shape[-1]
    if data.shape != (3, 2, 2, n):
        raise ValueError(f"RailGeometry.data must have shape (3, 2, 2, n), got {data.shape}")
    offset, rate = np.empty((n, 4)), np.empty((n, 4))
    _rail(
        params.conicity,
        params.wheel_radius_m,
        params.contact_half_distance_m,
        float(speed_mps),
        data,
        0,
        offset,
        rate,
    )
    return offset, rate


# ---------------------------------------------------------------- compiled kernels
# Plain loops over wheelsets and wheels; small arrays are allocated once per call, not per wheel.


@kernel
def _rail(
    lam: float,
    r0: float,
    b0: float,
    speed: float,
    geometry: np.ndarray,
    first: int,
    offset: np.ndarray,
    rate: np.ndarray,
) -> None:
    """Rail offsets and rates (module docstring) into `offset`, `rate` (n, 4) from the geometry
    columns first … first + n − 1."""
    for w in range(offset.shape[0]):
        col = first + w
        for order in range(2):  # the offsets from the values, their x-derivatives from the slopes
            z_l, z_r = geometry[order, 0, 0, col], geometry[order, 0, 1, col]
            y_l, y_r = geometry[order, 1, 0, col], geometry[order, 1, 1, col]
            roll = (z_l - z_r) / (2.0 * b0)
            dest = offset[w] if order == 0 else rate[w]
            scale = 1.0 if order == 0 else speed
            dest[0] = scale * (0.5 * (z_l + z_r) - 0.5 * lam * (y_l - y_r))
            dest[1] = scale * (0.5 * (y_l + y_r) - r0 * roll)
            dest[2] = scale * roll
            # yaw: the slope of the mean alignment; its rate from the curvature
            dest[3] = scale * 0.5 * (geometry[order + 1, 1, 0, col] + geometry[order + 1, 1, 1, col])


@kernel
def _penetration(c: np.ndarray, q: np.ndarray, s: float) -> float:
    """δ of the wheel on side s (+1 left, −1 right) for the relative displacement q (4,)."""
    sg, cg, lam, r0, b0 = c[_SG], c[_CG], c[_LAM], c[_R0], c[_B0]
    y, phi = q[1], q[2]
    return (
        s * sg * (y + r0 * phi)
        - cg * (q[0] + s * b0 * phi)
        + cg * (y * phi + 0.5 * (r0 + lam * b0) * phi * phi)
    )


@kernel
def _penetrations(c: np.ndarray, dq: np.ndarray, out: np.ndarray) -> None:
    for w in range(4):
        for side in range(2):
            out[w, side] = _penetration(c, dq[w], 1.0 - 2.0 * side)


@kernel
def _add_creep_jacobian(
    t: np.ndarray, df_d_xi: np.ndarray, grad: np.ndarray, t_df: np.ndarray, jac: np.ndarray
) -> None:
    """jac (4, 8) += T ∂F/∂ξ ∂ξ/∂(q, q̇): a contact point's creep forces through its creepages,
    `t` (4, 3) the forces' generalised directions, `df_d_xi` (3, 3), `grad` (3, 8) ∂ξ/∂(q, q̇);
    `t_df` (4, 3) scratch. The cone's and the profile's kernels share it."""
    for i in range(4):
        for k in range(3):
            t_df[i, k] = t[i, 0] * df_d_xi[0, k] + t[i, 1] * df_d_xi[1, k] + t[i, 2] * df_d_xi[2, k]
        for j in range(8):
            jac[i, j] += t_df[i, 0] * grad[0, j] + t_df[i, 1] * grad[1, j] + t_df[i, 2] * grad[2, j]


@kernel
def _creep(
    c: np.ndarray,
    dp: float,
    sq: float,
    active: bool,
    normal: float,
    n_delta: float,
    xi: np.ndarray,
    law: np.ndarray,
    law_d: np.ndarray,
    lin: np.ndarray,
    lin_d: np.ndarray,
    forces: np.ndarray,
    df_d_delta: np.ndarray,
    df_d_xi: np.ndarray,
    df_dn: np.ndarray,
    law_y: np.ndarray,
    n_y: float,
    lin_y: np.ndarray,
    df_dy: np.ndarray,
) -> float:
    """Kalker linear forces and Shen–Hedrick–Elkins saturation (same factor on M_z) of one wheel.
    Writes F = (F_x, F_y, M_z), ∂F/∂δ (including the load's effect through μN), ∂F/∂ξ (3, 3) and
    ∂F/∂N at fixed δ (for the normal damping); returns the utilisation |F|/(μN). `law` … `lin_d`
    are scratch. A profile's contact point changes with the lateral displacement y: `law_y`
    (3, 3) = ∂(law at this δ)/∂y and `n_y` = ∂N/∂y at fixed δ give ∂F/∂y at fixed δ, ξ in `df_dy`
    (`lin_y` scratch); the cone passes zeros (its law is constant)."""
    # δ, δ^1.5, δ² and their δ-derivatives 1, 1.5 δ^0.5, 2δ (one-sided: 0 out of contact)
    p1, p15, p2 = dp, dp * sq, dp * dp
    d1, d15, d2 = 1.0 if active else 0.0, 1.5 * sq, 2.0 * dp
    for f in range(3):
        for k in range(3):
            law[f, k] = (
                p1 * c[_LAW + 3 * f + k] + p15 * c[_LAW + 9 + 3 * f + k] + p2 * c[_LAW + 18 + 3 * f + k]
            )  # ∂F_lin/∂ξ
            law_d[f, k] = (
                d1 * c[_LAW + 3 * f + k] + d15 * c[_LAW + 9 + 3 * f + k] + d2 * c[_LAW + 18 + 3 * f + k]
            )  # its δ-derivative
    for f in range(3):
        lin[f] = law[f, 0] * xi[0] + law[f, 1] * xi[1] + law[f, 2] * xi[2]
        lin_d[f] = law_d[f, 0] * xi[0] + law_d[f, 1] * xi[1] + law_d[f, 2] * xi[2]
    # u = |F_lin|/(μN); ε = g(u)/u and dε/du without branches: w = 3/max(u, 3) is 1 below
    # u = 3, and turns the polynomials' values at u = 3 into 1/u and −1/u² above (saturation.py).
    limit = max(c[_MU] * normal, _TINY)
    resultant = math.hypot(lin[0], lin[1])
    u = resultant / limit
    uc = min(u, 3.0)
    w = 3.0 / max(u, 3.0)
    eps = ((uc / 27.0 - 1.0 / 3.0) * uc + 1.0) * w
    slope = (2.0 / 27.0 * uc - 1.0 / 3.0) * (w * w)  # dε/du
    # du = (F·dF)/(|F| μN) at fixed N, and ∂u/∂N = −u/N
    h = max(resultant * limit, _TINY)
    h_x, h_y = lin[0] / h, lin[1] / h
    du_d_delta = h_x * lin_d[0] + h_y * lin_d[1]
    du_dn = -u / max(normal, _TINY)
    for f in range(3):
        eps_lin = slope * lin[f]  # dε/du · F_lin
        forces[f] = eps * lin[f]
        df_dn[f] = du_dn * eps_lin
        df_d_delta[f] = eps * lin_d[f] + eps_lin * du_d_delta + df_dn[f] * n_delta
        for k in range(3):
            df_d_xi[f, k] = eps * law[f, k] + eps_lin * (h_x * law[0, k] + h_y * law[1, k])
    for f in range(3):
        lin_y[f] = law_y[f, 0] * xi[0] + law_y[f, 1] * xi[1] + law_y[f, 2] * xi[2]
    du_dy = h_x * lin_y[0] + h_y * lin_y[1]
    for f in range(3):
        df_dy[f] = eps * lin_y[f] + slope * lin[f] * du_dy + df_dn[f] * n_y
    return min(eps * u, 1.0)


@kernel
def _contact(
    c: np.ndarray,
    dq: np.ndarray,
    dv: np.ndarray,
    yaw_rate: np.ndarray,
    speed: float,
    out: np.ndarray,
    penetration: np.ndarray,
    in_contact: np.ndarray,
) -> None:
    """The contact of the 4 wheelsets (ContactModel.evaluate) into `out` (BUFFER_SIZE,) up to the
    damping Jacobian, `penetration` and `in_contact` (4, 2)."""
    sg, cg, lam, r0, b0 = c[_SG], c[_CG], c[_LAM], c[_R0], c[_B0]
    c_h, c_n = c[_C_H], c[_CN]
    rolling = speed > 0.0
    creep = rolling and c[_MU] > 0.0  # creep theory needs rolling (and friction)
    inv_v = 1.0 / speed if rolling else 0.0
    quad = r0 + lam * b0  # Δφ² coefficient (×½) of the penetration
    # T_s: Q per unit (F_x, F_y, M_z) of each wheel (side, dof, force); the creepages'
    # gradient (side, creepage, [q, q̇]) has ∂ξ/∂q̇ = T/V (virtual power).
    t = np.zeros((2, 4, 3))
    grad = np.zeros((2, 3, 8))
    for side in range(2):
        s = 1.0 - 2.0 * side
        t[side, 3, 0] = -s * b0
        t[side, 0, 1], t[side, 1, 1], t[side, 2, 1] = s * sg, cg, r0 * cg + b0 * sg
        t[side, 3, 2] = cg
        grad[side, 0, 1], grad[side, 0, 2] = -s * lam / r0, -s * lam  # rolling radius
        grad[side, 1, 3] = -cg  # yaw angle
        for j in range(4):
            for f in range(3):
                grad[side, f, 4 + j] = t[side, j, f] * inv_v
    wheel = out[:_GF].reshape(11, 4, 2)
    gen = out[_GF:_SJ].reshape(4, 4)
    stiffness = out[_SJ:_DJ].reshape(4, 4, 4)
    damping = out[_DJ:_IRR].reshape(4, 4, 4)
    jac = np.empty((4, 8))  # ∂Q_i/∂(q_j, q̇_j) of one wheelset
    t_df = np.empty((4, 3))
    vectors = np.zeros((4, 4))  # scratch by shape: views cost nothing, allocations do
    d_dq, p_q, p_v, hv = vectors[0], vectors[1], vectors[2], vectors[3]
    triples = np.zeros((6, 3))
    xi, forces, df_d_delta, df_dn, lin, lin_d = (
        triples[0],
        triples[1],
        triples[2],
        triples[3],
        triples[4],
        triples[5],
    )
    matrices = np.zeros((4, 3, 3))
    df_d_xi, law, law_d, law_y = matrices[0], matrices[1], matrices[2], matrices[3]  # law_y: 0
    y_scratch = np.zeros((2, 3))
    lin_y, df_dy = y_scratch[0], y_scratch[1]
    extra = out[_EXTRA:_END].reshape(5, 4, 2)  # the tread's contact angle, no flange point
    extra[:] = 0.0
    extra[0] = math.atan(c[_LAM])
    for w in range(4):
        q, v = dq[w], dv[w]
        jac[:] = 0.0
        gen[w] = 0.0
        normal_sum = 0.0
        hv[0], hv[1], hv[2], hv[3] = 0.0, cg * v[2], cg * (v[1] + quad * v[2]), 0.0  # H q̇
        for side in range(2):
            s = 1.0 - 2.0 * side
            # ---- normal contact: δ, ∂δ/∂q (state-dependent through the quadratic terms), N
            delta = _penetration(c, q, s)
            d_dq[0], d_dq[1] = -cg, s * sg + cg * q[2]
            d_dq[2], d_dq[3] = s * (sg * r0 - cg * b0) + cg * (q[1] + quad * q[2]), 0.0
            dp = max(delta, 0.0)
            sq = math.sqrt(dp)
            normal = c_h * dp * sq
            n_delta = 1.5 * c_h * sq  # dN/dδ (0 out of contact)
            n_rate = 0.0  # dN/dδ̇
            active = delta > 0.0
            if c_n > 0.0:
                if active:
                    normal += c_n * (d_dq[0] * v[0] + d_dq[1] * v[1] + d_dq[2] * v[2])  # + c_n δ̇
                active = normal > 0.0  # the damper never pulls
                if active:
                    n_rate = c_n
                else:  # no patch without load
                    normal, n_delta, dp, sq = 0.0, 0.0, 0.0, 0.0
            # ---- creepages (§3.1); the absolute yaw rate enters ξ_x and φ
            for k in range(3):
                if rolling:
                    acc = 0.0
                    for j in range(4):
                        acc += grad[side, k, j] * q[j]
                    for j in range(3):
                        acc += grad[side, k, 4 + j] * v[j]
                    xi[k] = acc + grad[side, k, 7] * yaw_rate[w]
                else:
                    xi[k] = 0.0
            if rolling:
                xi[2] += -s * sg / r0
            # ---- creep forces
            saturation = 0.0
            if creep:
                saturation = _creep(
                    c,
                    dp,
                    sq,
                    active,
                    normal,
                    n_delta,
                    xi,
                    law,
                    law_d,
                    lin,
                    lin_d,
                    forces,
                    df_d_delta,
                    df_d_xi,
                    df_dn,
                    law_y,
                    0.0,
                    lin_y,
                    df_dy,
                )
            # ---- generalised forces; P_s for δ and δ̇
            for i in range(4):
                q_f = 0.0
                p_f = 0.0
                v_f = 0.0
                for f in range(3):
                    q_f += t[side, i, f] * forces[f]
                    p_f += t[side, i, f] * df_d_delta[f]
                    v_f += t[side, i, f] * df_dn[f]
                gen[w, i] += q_f - normal * d_dq[i]
                p_q[i] = -n_delta * d_dq[i] + p_f
                p_v[i] = -n_rate * d_dq[i] + v_f * n_rate
            # ---- Jacobians: the creep forces through ξ, then through δ (and δ̇)
            if creep:
                _add_creep_jacobian(t[side], df_d_xi, grad[side], t_df, jac)
            for i in range(4):
                for j in range(4):
                    jac[i, j] += p_q[i] * d_dq[j]
                    if c_n > 0.0:  # δ̇ = ∂δ/∂q·q̇ also depends on q through the Hessian
                        jac[i, 4 + j] += p_v[i] * d_dq[j]
                        jac[i, j] += p_v[i] * hv[j]
            normal_sum += normal
            # ---- per wheel results
            wheel[_N, w, side] = normal
            wheel[_FX, w, side], wheel[_FY, w, side], wheel[_MZ, w, side] = forces[0], forces[1], forces[2]
            wheel[_XI_X, w, side], wheel[_XI_Y, w, side], wheel[_SPIN, w, side] = xi[0], xi[1], xi[2]
            wheel[_A, w, side], wheel[_B, w, side] = c[_A_SQRT] * sq, c[_B_SQRT] * sq
            wheel[_SAT, w, side] = saturation
            wheel[_IN, w, side] = 1.0 if active else 0.0
            in_contact[w, side] = active
            penetration[w, side] = delta
        # −(ΣN) H: the normals turn with the roll
        jac[1, 2] -= normal_sum * cg
        jac[2, 1] -= normal_sum * cg
        jac[2, 2] -= normal_sum * cg * quad
        for i in range(4):
            for j in range(4):
                stiffness[w, i, j] = jac[i, j]
                damping[w, i, j] = jac[i, 4 + j]


@kernel
def _on_track(
    c: np.ndarray,
    geometry: np.ndarray,
    speed: float,
    q: np.ndarray,
    qd: np.ndarray,
    out: np.ndarray,
    in_contact: np.ndarray,
) -> None:
    """ContactModel.evaluate_on_track: rail at geometry columns 0–3 (contact time), 4–7 (end)."""
    work = np.empty((3, 4, 4))
    dq, dv = work[0], work[1]
    yaw_rate, penetration = work[2, 0], work[2, 1:3].reshape(4, 2)
    lam, r0, b0 = c[_LAM], c[_R0], c[_B0]
    _relative_state(lam, r0, b0, speed, geometry, q, qd, dq, dv, yaw_rate)
    _contact(c, dq, dv, yaw_rate, speed, out, penetration, in_contact)
    _track_outputs(lam, r0, b0, speed, geometry, out)


@kernel
def _relative_state(
    lam: float,
    r0: float,
    b0: float,
    speed: float,
    geometry: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    dq: np.ndarray,
    dv: np.ndarray,
    yaw_rate: np.ndarray,
) -> None:
    """The wheelsets' state relative to the rail at the contact time (geometry columns 0–3) into
    `dq`, `dv` (4, 4), and the absolute yaw rate (4,) (it enters the curving creep): what both
    contact models' on-track kernels evaluate the contact of."""
    rail_and_rate = np.empty((2, 4, 4))
    rail, rail_rate = rail_and_rate[0], rail_and_rate[1]
    _rail(lam, r0, b0, speed, geometry, 0, rail, rail_rate)
    for w in range(4):
        for j in range(4):
            dq[w, j] = q[w, j] - rail[w, j]
            dv[w, j] = qd[w, j] - rail_rate[w, j]
        yaw_rate[w] = qd[w, 3]


@kernel
def _track_outputs(
    lam: float, r0: float, b0: float, speed: float, geometry: np.ndarray, out: np.ndarray
) -> None:
    """The reply's track part of both contact models: the irregularity at the contact time and
    the rail offsets and rates at the end time (geometry columns 4–7)."""
    irregularity = out[_IRR:_OFF].reshape(4, 2, 2)  # [wheelset, side, (vertical, lateral)]
    for w in range(4):
        for side in range(2):
            for d in range(2):
                irregularity[w, side, d] = geometry[0, d, side, w]
    _rail(lam, r0, b0, speed, geometry, 4, out[_OFF:_RATE].reshape(4, 4), out[_RATE:_EXTRA].reshape(4, 4))


# ---------------------------------------------------------------- profile contact (two points)
# A ProfileContactModel's table (track_service/physics/profile_contact.py): one row per lateral
# displacement y of the grid, the rigid pose there (centre height, roll; the wheelset's mean rolling
# radius) and per wheel (side) three points: the tread's field-side and flange-side minima and the
# flange's (slots P_TREAD_FIELD, P_TREAD_FLANGE, P_FLANGE), each with the columns below, at
# P_POINTS + P_WIDTH (P_SLOTS side + slot). Constants `pc`: the grid and the run's r0, μ, then the
# table's rows (so that the kernels take the cone's arguments: `_profile_on_track` is called as
# `_on_track`).
P_H0, P_PHI0, P_RM, P_POINTS = 0, 1, 2, 3
P_GAP, P_COS, P_SIN, P_RADIUS, P_ARM, P_ROLL_ARM, P_CH = 0, 1, 2, 3, 4, 5, 6
P_K11, P_K22, P_K23, P_K33, P_A_SQRT, P_B_SQRT, P_GAMMA = 7, 8, 9, 10, 11, 12, 13
P_WIDTH = 14
P_TREAD_FIELD, P_TREAD_FLANGE, P_FLANGE = 0, 1, 2
P_SLOTS = 3
P_COLUMNS = P_POINTS + 2 * P_SLOTS * P_WIDTH
PC_Y0, PC_INV_DY, PC_ROWS, PC_R0, PC_MU, PC_LAM, PC_B0 = 0, 1, 2, 3, 4, 5, 6
PC_SIZE = 7


@kernel
def _profile_contact(
    pc: np.ndarray,
    dq: np.ndarray,
    dv: np.ndarray,
    yaw_rate: np.ndarray,
    speed: float,
    out: np.ndarray,
    penetration: np.ndarray,
    in_contact: np.ndarray,
) -> None:
    """The three-point profile contact of the 4 wheelsets into `out` (BUFFER_SIZE,) up to the
    damping Jacobian and the flange fields, `penetration` (4, 2, 3: wheelset, side, slot) and
    `in_contact` (4, 2: any point). Formulas: profile_contact.py's docstring. The per wheel fields
    are the tread's two points together (`_tread_fields`), the flange fields the flange point's."""
    r0, mu = pc[PC_R0], pc[PC_MU]
    rolling = speed > 0.0
    creep = rolling and mu > 0.0
    inv_v = 1.0 / speed if rolling else 0.0
    y0, inv_dy, last = pc[PC_Y0], pc[PC_INV_DY], int(pc[PC_ROWS]) - 2
    table = pc[PC_SIZE:].reshape(last + 2, P_COLUMNS)
    wheel = out[:_GF].reshape(11, 4, 2)
    gen = out[_GF:_SJ].reshape(4, 4)
    stiffness = out[_SJ:_DJ].reshape(4, 4, 4)
    damping = out[_DJ:_IRR].reshape(4, 4, 4)
    extra = out[_EXTRA:_END].reshape(5, 4, 2)
    jac = np.empty((4, 8))
    value = np.empty(P_WIDTH)  # one point's columns at y, and their y-derivatives
    slope = np.empty(P_WIDTH)
    t = np.zeros((4, 3))  # Q per unit (F_x, F_y, M_z) and its y-derivative
    t_y = np.zeros((4, 3))
    grad = np.zeros((3, 8))  # ∂ξ/∂(q, q̇)
    t_df = np.empty((4, 3))
    vectors = np.zeros((3, 4))
    d_dq, normal_dir, normal_dir_y = vectors[0], vectors[1], vectors[2]  # ∂δ/∂q; n; ∂n/∂y
    triples = np.zeros((8, 3))
    xi, forces, df_d_delta, df_dn = triples[0], triples[1], triples[2], triples[3]
    lin, lin_d, lin_y, df_dy = triples[4], triples[5], triples[6], triples[7]
    matrices = np.zeros((4, 3, 3))
    df_d_xi, law, law_d, law_y = matrices[0], matrices[1], matrices[2], matrices[3]
    cp = np.zeros(_N_CONSTANTS)  # one point's Kalker law in the cone's layout, for _creep
    cp[_MU] = mu
    # one wheel's points: N, F_x, F_y, M_z, ξ_x, ξ_y, φ, a, b, saturation, γ, δ
    points = np.zeros((P_SLOTS, 12))
    for w in range(4):
        q, v = dq[w], dv[w]
        z, y, phi, psi = q[0], q[1], q[2], q[3]
        u = (y - y0) * inv_dy
        i = min(max(math.floor(u), 0), last)  # beyond the table: its end cells, extended
        frac = u - i
        lo, hi = table[i], table[i + 1]
        h0 = lo[P_H0] + frac * (hi[P_H0] - lo[P_H0])
        h0_y = (hi[P_H0] - lo[P_H0]) * inv_dy
        phi0 = lo[P_PHI0] + frac * (hi[P_PHI0] - lo[P_PHI0])
        phi0_y = (hi[P_PHI0] - lo[P_PHI0]) * inv_dy
        rm = lo[P_RM] + frac * (hi[P_RM] - lo[P_RM])
        rm_y = (hi[P_RM] - lo[P_RM]) * inv_dy
        jac[:] = 0.0
        gen[w] = 0.0
        for side in range(2):
            s = 1.0 - 2.0 * side
            for point in range(P_SLOTS):
                base = P_POINTS + P_WIDTH * (P_SLOTS * side + point)
                for k in range(P_WIDTH):
                    a0 = lo[base + k]
                    value[k] = a0 + frac * (hi[base + k] - a0)
                    slope[k] = (hi[base + k] - a0) * inv_dy
                cg, sg, rr, arm, g_arm = (
                    value[P_COS],
                    value[P_SIN],
                    value[P_RADIUS],
                    value[P_ARM],
                    value[P_ROLL_ARM],
                )
                # ---- normal contact: vertical gap D about the rigid pose, δ = −cosγ D
                gap = value[P_GAP] + (z - h0) + s * g_arm * (phi - phi0)
                delta = -cg * gap
                active = delta > 0.0
                penetration[w, side, point] = delta
                row = points[point]
                row[:] = 0.0
                row[10], row[11] = value[P_GAMMA], delta
                # ---- creepages; the absolute yaw rate enters ξ_x and the spin
                yaw_abs = yaw_rate[w]
                lateral = v[1] + rr * v[2] - speed * psi
                vertical = v[0] + s * arm * v[2]
                if rolling:
                    xi[0] = -(rr - rm) / r0 - s * arm * yaw_abs * inv_v
                    xi[1] = (cg * lateral + s * sg * vertical) * inv_v
                    xi[2] = cg * yaw_abs * inv_v - s * sg / rr
                else:
                    xi[0], xi[1], xi[2] = 0.0, 0.0, 0.0
                row[4], row[5], row[6] = xi[0], xi[1], xi[2]
                if not active:  # no force and no Jacobian entry: all are ∝ a power of δ > 0
                    continue
                cg_y, sg_y, rr_y, arm_y, g_arm_y = (
                    slope[P_COS],
                    slope[P_SIN],
                    slope[P_RADIUS],
                    slope[P_ARM],
                    slope[P_ROLL_ARM],
                )
                gap_y = slope[P_GAP] - h0_y + s * g_arm_y * (phi - phi0) - s * g_arm * phi0_y
                d_dq[0] = -cg
                d_dq[1] = -cg * gap_y - cg_y * gap
                d_dq[2] = -cg * s * g_arm
                d_dq[3] = 0.0
                # the force's direction n: ∂δ/∂q with the lateral slope s sinγ that ∂δ/∂y has on
                # the table's pose (equal slopes at a contact point), continuous in y where the
                # cell-wise derivative of the interpolated δ jumps at every node
                normal_dir[0], normal_dir[1], normal_dir[2] = -cg, s * sg, -cg * s * g_arm
                normal_dir_y[0], normal_dir_y[1] = -cg_y, s * sg_y
                normal_dir_y[2] = -s * (cg_y * g_arm + cg * g_arm_y)
                dp = delta
                sq = math.sqrt(dp)
                c_h = value[P_CH]
                normal = c_h * dp * sq
                n_delta = 1.5 * c_h * sq
                n_y = slope[P_CH] * dp * sq  # ∂N/∂y at fixed δ
                grad[:] = 0.0
                if rolling:
                    grad[0, 1] = -(rr_y - rm_y) / r0 - s * arm_y * yaw_abs * inv_v
                    grad[1, 1] = (
                        cg_y * lateral + cg * rr_y * v[2] + s * sg_y * vertical + sg * arm_y * v[2]
                    ) * inv_v
                    grad[1, 3] = -cg
                    grad[2, 1] = cg_y * yaw_abs * inv_v - s * (sg_y * rr - sg * rr_y) / (rr * rr)
                t[3, 0] = -s * arm
                t[0, 1], t[1, 1], t[2, 1] = s * sg, cg, rr * cg + arm * sg
                t[3, 2] = cg
                t_y[3, 0] = -s * arm_y
                t_y[0, 1], t_y[1, 1] = s * sg_y, cg_y
                t_y[2, 1] = rr_y * cg + rr * cg_y + arm_y * sg + arm * sg_y
                t_y[3, 2] = cg_y
                for j in range(4):
                    for f in range(3):
                        grad[f, 4 + j] = t[j, f] * inv_v
                # ---- creep forces
                saturation = 0.0
                forces[:] = 0.0
                df_d_delta[:] = 0.0
                df_dy[:] = 0.0
                if creep:
                    k11, k22, k23, k33 = value[P_K11], value[P_K22], value[P_K23], value[P_K33]
                    cp[_LAW + 0], cp[_LAW + 4] = -k11, -k22
                    cp[_LAW + 9 + 5], cp[_LAW + 9 + 7] = -k23, k23
                    cp[_LAW + 18 + 8] = -k33
                    p15 = dp * sq
                    law_y[:] = 0.0
                    law_y[0, 0], law_y[1, 1] = -slope[P_K11] * dp, -slope[P_K22] * dp
                    law_y[1, 2], law_y[2, 1] = -slope[P_K23] * p15, slope[P_K23] * p15
                    law_y[2, 2] = -slope[P_K33] * dp * dp
                    saturation = _creep(
                        cp,
                        dp,
                        sq,
                        active,
                        normal,
                        n_delta,
                        xi,
                        law,
                        law_d,
                        lin,
                        lin_d,
                        forces,
                        df_d_delta,
                        df_d_xi,
                        df_dn,
                        law_y,
                        n_y,
                        lin_y,
                        df_dy,
                    )
                # ---- generalised forces and their Jacobians
                for i in range(4):
                    q_f = 0.0
                    p_f = 0.0
                    y_f = 0.0
                    for f in range(3):
                        q_f += t[i, f] * forces[f]
                        p_f += t[i, f] * df_d_delta[f]
                        y_f += t[i, f] * df_dy[f] + t_y[i, f] * forces[f]
                    gen[w, i] += q_f - normal * normal_dir[i]
                    for j in range(4):
                        jac[i, j] += (p_f - n_delta * normal_dir[i]) * d_dq[j]
                    # the turning of n, the load's and the creep law's y-dependence
                    jac[i, 1] += y_f - n_y * normal_dir[i] - normal * normal_dir_y[i]
                if creep:
                    _add_creep_jacobian(t, df_d_xi, grad, t_df, jac)
                row[0], row[1], row[2], row[3] = normal, forces[0], forces[1], forces[2]
                row[7], row[8], row[9] = value[P_A_SQRT] * sq, value[P_B_SQRT] * sq, saturation
            _tread_fields(points, s, wheel, extra, w, side)
            flange = points[P_FLANGE]
            extra[1, w, side] = flange[0]
            extra[2, w, side] = flange[2]
            extra[3, w, side] = flange[10]
            extra[4, w, side] = 1.0 if flange[11] > 0.0 else 0.0
            touching = points[0, 11] > 0.0 or points[1, 11] > 0.0 or points[2, 11] > 0.0
            in_contact[w, side] = touching
            wheel[_IN, w, side] = 1.0 if touching else 0.0
        for i in range(4):
            for j in range(4):
                stiffness[w, i, j] = jac[i, j]
                damping[w, i, j] = jac[i, 4 + j]


@kernel
def _tread_fields(
    points: np.ndarray, s: float, wheel: np.ndarray, extra: np.ndarray, w: int, side: int
) -> None:
    """The per wheel fields of the tread's two points (rows of `points`, _profile_contact) as one
    contact (docs/contact.md, "Both tread minima as points"): the contact angle γ and the creepages
    and saturation are the means weighted by the points' normal forces (out of contact: those of the
    point nearer to touching); the normal and lateral force are the tread's resultant in the track
    frame expressed in the contact frame of that γ (so Q = cosγ N + s sinγ F_y and Y = −s sinγ N +
    cosγ F_y hold exactly); F_x and M_z are sums; the semi-axes are the more loaded point's."""
    p0, p1 = points[P_TREAD_FIELD], points[P_TREAD_FLANGE]
    total = p0[0] + p1[0]
    nearer = 1.0 if p0[11] >= p1[11] else 0.0
    w0 = p0[0] / total if total > 0.0 else nearer
    w1 = 1.0 - w0
    major = p0 if w0 >= w1 else p1
    gamma = w0 * p0[10] + w1 * p1[10]
    vertical = 0.0
    lateral = 0.0
    for p in (p0, p1):
        c, sn = math.cos(p[10]), math.sin(p[10])
        vertical += c * p[0] + s * sn * p[2]
        lateral += -s * sn * p[0] + c * p[2]
    c, sn = math.cos(gamma), math.sin(gamma)
    wheel[_N, w, side] = c * vertical - s * sn * lateral
    wheel[_FY, w, side] = s * sn * vertical + c * lateral
    wheel[_FX, w, side] = p0[1] + p1[1]
    wheel[_MZ, w, side] = p0[3] + p1[3]
    wheel[_XI_X, w, side] = w0 * p0[4] + w1 * p1[4]
    wheel[_XI_Y, w, side] = w0 * p0[5] + w1 * p1[5]
    wheel[_SPIN, w, side] = w0 * p0[6] + w1 * p1[6]
    wheel[_A, w, side], wheel[_B, w, side] = major[7], major[8]
    wheel[_SAT, w, side] = w0 * p0[9] + w1 * p1[9]
    extra[0, w, side] = gamma


@kernel
def _profile_on_track(
    pc: np.ndarray,
    geometry: np.ndarray,
    speed: float,
    q: np.ndarray,
    qd: np.ndarray,
    out: np.ndarray,
    in_contact: np.ndarray,
) -> None:
    """_on_track for the profile contact, with its arguments: rail at geometry columns 0–3
    (contact time), 4–7 (end)."""
    work = np.empty((2, 4, 4))
    dq, dv = work[0], work[1]
    yaw_rate = np.empty(4)
    penetration = np.empty((4, 2, P_SLOTS))
    lam, r0, b0 = pc[PC_LAM], pc[PC_R0], pc[PC_B0]
    _relative_state(lam, r0, b0, speed, geometry, q, qd, dq, dv, yaw_rate)
    _profile_contact(pc, dq, dv, yaw_rate, speed, out, penetration, in_contact)
    _track_outputs(lam, r0, b0, speed, geometry, out)
