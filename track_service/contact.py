"""Wheel–rail contact of the four wheelsets: normal and creep forces, generalised forces on each
wheelset's (z, y, roll, yaw) and their analytic Jacobians; and the rail offsets the forces are
measured against. Vectorised over the 8 wheels, no root finding in the hot path.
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
a 0.3 m crown by λR/b0 ≈ 1.6 %; here λ is the equivalent conicity) and flange contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from track_service.hertz import shape_for
from track_service.irregularities import RailGeometry
from track_service.kalker import kalker_coefficients
from track_service.parameters import ContactParameters

SIDE = np.array([1.0, -1.0])  # left (+y), right
_TINY = 1e-300  # floor of divisors that vanish out of contact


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
    coefficients, are load-independent for a conical tread) and the vectorised evaluation.

    Implementation: the creepages and (up to its quadratic terms) the penetration are linear in
    the state x = (Δq, Δq̇), so for all 8 wheels they are a few small matrix products. The
    forces' derivatives are first taken with respect to the local variables ℓ = (δ, ξ_x, ξ_y, φ)
    of each wheel, then mapped: with P_s = −(∂N/∂δ) ∂δ/∂q + T_s ∂F/∂δ per wheel,
      ∂Q/∂q = Σ_s P_s ⊗ ∂δ/∂q − (ΣN) H + Σ_s T_s (∂F/∂ξ) (∂ξ/∂q),   (likewise ∂/∂q̇)
    where T_s holds the columns of Q per unit (F_x, F_y, M_z), H is the Hessian of δ, and the last
    sum is one product with constant matrices (∂ξ/∂x is constant for a given speed).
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
        # a, b ∝ √δ and ab = ab_per_m·δ (Hertz), so f11, f22 ∝ δ, f23 ∝ δ^1.5, f33 ∝ δ².
        self._a_per_sqrt_m = shape.a_per_cbrt_N * c_h ** (1.0 / 3.0)
        self._b_per_sqrt_m = shape.b_per_cbrt_N * c_h ** (1.0 / 3.0)
        ab = self._a_per_sqrt_m * self._b_per_sqrt_m
        g = params.shear_modulus_Pa * params.creep_scale
        c = self.kalker
        k11, k22 = g * ab * float(c.C11), g * ab * float(c.C22)
        k23, k33 = g * ab**1.5 * float(c.C23), g * ab**2 * float(c.C33)
        # Linear law (F_x, F_y, M_z) = Σ_p δ^p L_p (ξ_x, ξ_y, φ) for p = 1, 1.5, 2 (§2.1 signs).
        law = np.zeros((3, 3, 3))  # (power, force, creepage)
        law[0, 0, 0], law[0, 1, 1] = -k11, -k22  # F_x = −f11 ξ_x, F_y = −f22 ξ_y …
        law[1, 1, 2], law[1, 2, 1] = -k23, k23  # … − f23 φ;  M_z = f23 ξ_y …
        law[2, 2, 2] = -k33  # … − f33 φ
        self._law_by_power = law.transpose(2, 0, 1).reshape(3, 9).copy()  # ξ @ this: L_p ξ
        self._law_flat = law.reshape(3, 9).copy()  # (δ, δ^1.5, δ²) @ this: Σ_p δ^p L_p
        self._exponents = np.array([1.0, 1.5, 2.0, 0.0, 0.5, 1.0])  # powers of δ and their …
        self._exponent_factors = np.array([1.0, 1.0, 1.0, 1.0, 1.5, 2.0])  # … derivatives

        quad = r0 + lam * b0  # Δφ² coefficient (×½) of the penetration
        s = SIDE[:, None]
        o = np.zeros((2, 1))
        # ∂δ/∂q, linear part (side, dof), and the constant Hessian of δ (dof, dof).
        self._d_lin = np.hstack([-cg + o, s * sg, s * (sg * r0 - cg * b0), o])
        self._d_lin_t = self._d_lin.T.copy()
        self._hessian = cg * np.array([[0, 0, 0, 0], [0, 0, 1, 0], [0, 1, quad, 0], [0, 0, 0, 0.0]])
        # T_s: Q per unit (F_x, F_y, M_z) of each wheel (side, dof, force); ∂(ξ_x, ξ_y, φ)/∂q̇ = T/V.
        tx = np.hstack([o, o, o, -s * b0])
        ty = np.hstack([s * sg, cg + o, r0 * cg + b0 * sg + o, o])
        tm = np.hstack([o, o, o, cg + o])
        self._t = np.stack([tx, ty, tm], axis=-1)
        self._t_cat_t = self._t.transpose(0, 2, 1).reshape(6, 4).copy()  # (side·force, dof)
        # Position-dependent creepage: ξ_x from the rolling radius, ξ_y from the yaw (side, dof).
        self._xi_x_q = np.hstack([o, -s * lam / r0, -s * lam, o])
        self._xi_y_q = np.hstack([o, o, o, -cg + o])
        spin0 = np.zeros((2, 3))
        spin0[:, 2] = -SIDE * sg / r0
        self._spin0 = spin0.reshape(6)
        self._speed_cache: tuple[float, np.ndarray, np.ndarray] | None = None

    def _speed_matrices(self, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """For speed V: A (9, 6) with (ξ_x, ξ_y, φ) of the left, then the right wheel =
        [Δq, Δq̇, ψ̇] @ A + const; and B (18, 32) with Σ_s T_s (∂F/∂ξ) ∂ξ/∂x =
        (∂F/∂ξ flattened as side, force, creepage) @ B (flattened as dof, [∂/∂q, ∂/∂q̇]).
        Cached for the last speed."""
        cached = self._speed_cache
        if cached is not None and cached[0] == speed_mps:
            return cached[1], cached[2]
        inv_v = 1.0 / speed_mps if speed_mps > 0.0 else 0.0
        grad = np.zeros((2, 3, 8))  # ∂(ξ_x, ξ_y, φ)/∂(q, q̇) per side
        grad[:, 0, :4] = self._xi_x_q
        grad[:, 1, :4] = self._xi_y_q
        grad[:, :, 4:] = self._t.transpose(0, 2, 1) * inv_v  # virtual power: ∂ξ/∂q̇ = T/V
        A = np.zeros((9, 6))
        A[:8] = grad.transpose(2, 0, 1).reshape(8, 6)
        A[7] = 0.0  # the yaw rate enters as the absolute one, last column of the state
        A[8] = (self._t[:, 3, :] * inv_v).reshape(6)  # −s b0/V, 0, cosγ0/V
        B = np.einsum("sic,skj->sckij", self._t, grad).reshape(18, 32)
        self._speed_cache = (speed_mps, A, B)
        return A, B

    # ------------------------------------------------------------ geometry

    def penetration_m(self, relative_displacement: np.ndarray) -> np.ndarray:
        """δ (4, 2) along the contact normal for wheelset displacements relative to the rail."""
        dq = np.asarray(relative_displacement, dtype=float)
        return dq @ self._d_lin_t + 0.5 * np.einsum("wi,ij,wj->w", dq, self._hessian, dq)[:, None]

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
        p = self.params
        V = float(speed_mps)
        A, B = self._speed_matrices(V)
        z = np.empty((4, 9))  # the state [Δq, Δq̇, ψ̇] of each wheelset
        z[:, :4] = relative_displacement
        z[:, 4:8] = relative_velocity
        z[:, 8] = yaw_rate_radps
        dq = z[:, :4]

        # ---- normal contact: ∂δ/∂q (state-dependent through the quadratic terms), δ, N
        hq = dq @ self._hessian
        d_dq = self._d_lin + hq[:, None, :]  # (w, s, dof)
        delta = dq @ self._d_lin_t + 0.5 * (hq * dq).sum(axis=1)[:, None]
        dp = np.maximum(delta, 0.0)
        sq = np.sqrt(dp)
        normal = self._c_h * dp * sq
        n_delta = 1.5 * self._c_h * sq  # dN/dδ (0 out of contact)
        c_n = p.normal_damping_Nspm
        n_rate = None
        if c_n > 0.0:
            rate = (d_dq @ z[:, 4:8, None])[..., 0]  # δ̇
            normal = (normal + c_n * rate) * (delta > 0.0)
            active = normal > 0.0  # the damper never pulls
            normal = normal * active
            n_delta = n_delta * active
            n_rate = c_n * active  # dN/dδ̇
            dp, sq = dp * active, sq * active  # no patch without load
        else:
            active = delta > 0.0

        # ---- creepages (§3.1) and creep forces
        # (w, s, [ξ_x, ξ_y, φ]); without rolling there is no creep theory
        xi = (z @ A + self._spin0).reshape(4, 2, 3) if V > 0.0 else np.zeros((4, 2, 3))
        p_q = -n_delta[..., None] * d_dq  # P_s, completed below by the creep forces
        p_v = None if n_rate is None else -n_rate[..., None] * d_dq
        if V > 0.0 and p.friction_coefficient > 0.0:
            forces, df_ddelta, df_dxi, df_dn, saturation = self._creep(dp, active, normal, n_delta, xi)
            t = self._t  # (side, dof, force)
            p_q += (t @ df_ddelta[..., None])[..., 0]
            if p_v is not None:
                p_v += (t @ (df_dn * n_rate[..., None])[..., None])[..., 0]
            jac = (df_dxi.reshape(4, 18) @ B).reshape(4, 4, 8)
            q = forces.reshape(4, 6) @ self._t_cat_t
        else:
            forces, saturation = np.zeros((4, 2, 3)), np.zeros((4, 2))
            jac = np.zeros((4, 4, 8))
            q = np.zeros((4, 4))

        # ---- generalised forces and Jacobians (stiffness | damping columns)
        q -= (normal[:, None, :] @ d_dq)[:, 0, :]
        jac[..., :4] += p_q.transpose(0, 2, 1) @ d_dq - normal.sum(axis=1)[:, None, None] * self._hessian
        if p_v is not None:  # δ̇ = ∂δ/∂q·q̇ also depends on q through the Hessian
            p_v_t = p_v.transpose(0, 2, 1)
            jac[..., 4:] += p_v_t @ d_dq
            jac[..., :4] += p_v_t.sum(axis=2)[:, :, None] * (z[:, 4:8] @ self._hessian)[:, None, :]

        return WheelsetContact(
            normal_force_N=normal,
            longitudinal_force_N=forces[..., 0],
            lateral_force_N=forces[..., 1],
            spin_moment_Nm=forces[..., 2],
            creepage_longitudinal=xi[..., 0],
            creepage_lateral=xi[..., 1],
            creepage_spin_per_m=xi[..., 2],
            semi_axis_a_m=self._a_per_sqrt_m * sq,
            semi_axis_b_m=self._b_per_sqrt_m * sq,
            saturation=saturation,
            in_contact=active,
            penetration_m=delta,
            generalized_force=q,
            stiffness_jacobian=jac[..., :4],
            damping_jacobian=jac[..., 4:],
        )

    def _creep(self, dp: np.ndarray, active: np.ndarray, normal: np.ndarray, n_delta: np.ndarray,
               xi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Kalker linear forces and Shen–Hedrick–Elkins saturation (same factor on M_z).
        Returns F = (F_x, F_y, M_z) (w, s, 3), ∂F/∂δ (w, s, 3) including the load's effect through
        μN, ∂F/∂ξ (w, s, 3, 3), ∂F/∂N at fixed δ (w, s, 3; for the normal damping) and the
        utilisation |F|/(μN)."""
        # δ, δ^1.5, δ² and their δ-derivatives 1, 1.5 δ^0.5, 2δ (one-sided: 0 out of contact)
        powers = dp[..., None] ** self._exponents * self._exponent_factors
        powers[..., 3] = active
        by_power = (xi @ self._law_by_power).reshape(4, 2, 3, 3)  # L_p ξ (w, s, p, force)
        lin_and_d = powers.reshape(4, 2, 2, 3) @ by_power  # linear F and ∂F_lin/∂δ (w, s, 2, 3)
        lin = lin_and_d[..., 0, :]
        law = (powers[..., :3] @ self._law_flat).reshape(4, 2, 3, 3)  # ∂F_lin/∂ξ
        # u = |F_lin|/(μN); ε = g(u)/u and dε/du without branches: w = 3/max(u, 3) is 1 below
        # u = 3, and turns the polynomials' values at u = 3 into 1/u and −1/u² above (saturation.py).
        limit = np.maximum(self.params.friction_coefficient * normal, _TINY)
        resultant = np.hypot(lin[..., 0], lin[..., 1])
        u = resultant / limit
        uc = np.minimum(u, 3.0)
        w = 3.0 / np.maximum(u, 3.0)
        eps = ((uc / 27.0 - 1.0 / 3.0) * uc + 1.0) * w
        eps_lin = ((2.0 / 27.0 * uc - 1.0 / 3.0) * (w * w))[..., None] * lin  # dε/du · F_lin
        # du = (F·dF)/(|F| μN) at fixed N, and ∂u/∂N = −u/N
        h = lin[..., None, :2] / np.maximum(resultant * limit, _TINY)[..., None, None]
        du = h @ np.concatenate([lin_and_d[..., 1, :2, None], law[..., :2, :]], axis=-1)
        d_forces_dn = (-u / np.maximum(normal, _TINY))[..., None] * eps_lin
        e3 = eps[..., None]
        d_forces_d_delta = (e3 * lin_and_d[..., 1, :] + eps_lin * du[..., 0, 0:1]
                            + d_forces_dn * n_delta[..., None])
        d_forces_d_xi = e3[..., None] * law + eps_lin[..., None] * du[..., :, 1:]
        return e3 * lin, d_forces_d_delta, d_forces_d_xi, d_forces_dn, np.minimum(eps * u, 1.0)


def rail_motion(geometry: RailGeometry, params: ContactParameters, speed_mps: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Rail offsets r (n, 4) for the wheelset DOFs (z, y, roll, yaw) at the geometry's n positions
    and their time rates ṙ = V dr/dx (module docstring)."""
    n = geometry.data.shape[-1]
    both = geometry.data.reshape(12, n).T @ rail_map(params, speed_mps)  # (n, 8)
    return both[:, :4], both[:, 4:]


@lru_cache(maxsize=32)
def rail_map(params: ContactParameters, speed_mps: float) -> np.ndarray:
    """The linear map (12, 8) from RailGeometry data, flattened as (order, direction, side), to
    [rail offset (z, y, roll, yaw), rail rate (the same, d/dt)] of a wheelset."""
    b0, r0, lam = params.contact_half_distance_m, params.wheel_radius_m, params.conicity
    # channels z_L, z_R, y_L, y_R → z_o, y_o, φ_o and the mean alignment a (whose slope is ψ_o)
    m = np.array([
        [0.5, -r0 / (2.0 * b0), 1.0 / (2.0 * b0), 0.0],
        [0.5, r0 / (2.0 * b0), -1.0 / (2.0 * b0), 0.0],
        [-0.5 * lam, 0.5, 0.0, 0.5],
        [0.5 * lam, 0.5, 0.0, 0.5],
    ])
    out = np.zeros((3, 4, 8))  # (derivative order, channel, output)
    out[0, :, 0:3] = m[:, :3]
    out[1, :, 3] = m[:, 3]
    out[1, :, 4:7] = speed_mps * m[:, :3]
    out[2, :, 7] = speed_mps * m[:, 3]
    return out.reshape(12, 8)
