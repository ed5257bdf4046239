/* Physics of the 25-DOF passenger vehicle of Beghetto (COB-2023-0068), Tables 1-2.
 *
 * Suspension layout (reproduces Table 3 to every printed digit, see docs/vehicle_fmu.md):
 *   secondary: two vertical spring/damper pairs per bogie, between the car body and the bogie
 *              centre, at y = +-lateral_distance/2;
 *   primary:   two vertical pairs per wheelset, between the bogie and the wheelset, at the
 *              wheelset's x and y = +-lateral_distance/2;
 *   lateral link: one per wheelset; bogies have no lateral DOF, so it acts to ground;
 *   longitudinal links: two per wheelset at y = +-lateral_distance/2, i.e. yaw stiffness
 *              2 k (lateral_distance/2)^2, to ground.
 * Small rotations: a point at (x, y) on a body moves vertically by z + y*roll - x*pitch.
 * Gravity acts on every body's z. Displacement 0 = unstretched suspension.
 */
#include "model.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define P(name) (m->params[name])

static const char *const KIND_RULE[] = {"be positive", "be non-negative", "be finite",
                                        "be finite and non-negative"};

void model_set_defaults(ModelData *m) {
    memset(m, 0, sizeof(*m));
    memcpy(m->params, PARAM_DEFAULTS, sizeof(m->params));
    m->substeps = SUBSTEPS_DEFAULT;
}

int model_validate(const ModelData *m, char *msg, size_t msg_len) {
    int i;
    for (i = 0; i < N_PARAMS; i++) {
        const double x = m->params[i];
        int ok = isfinite(x);
        switch (PARAM_KINDS[i]) {
            case KIND_POSITIVE: ok = ok && x > 0.0; break;
            case KIND_NONNEGATIVE: ok = ok && x >= 0.0; break;
            case KIND_GRAVITY: ok = ok && x >= 0.0; break;
            default: break;
        }
        if (!ok) {
            snprintf(msg, msg_len, "invalid parameter '%s' = %g: it must %s", PARAM_NAMES[i], x,
                     KIND_RULE[PARAM_KINDS[i]]);
            return -1;
        }
    }
    if (m->substeps < 1) {
        snprintf(msg, msg_len, "invalid parameter 'substeps' = %d: it must be at least 1",
                 (int)m->substeps);
        return -1;
    }
    return 0;
}

/* Add a spring of stiffness k (and damper c) whose elongation is sum_i coef[i] * u[dof[i]]. */
static void add_element(ModelData *m, double k, double c, int n, const int *dof, const double *coef) {
    int i, j;
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++) {
            m->K[dof[i] * N_DOF + dof[j]] += k * coef[i] * coef[j];
            m->C[dof[i] * N_DOF + dof[j]] += c * coef[i] * coef[j];
        }
    }
}

void model_assemble(ModelData *m) {
    const double half_bogie = 0.5 * P(P_GEOMETRY_BOGIE_DISTANCE);
    const double half_axle = 0.5 * P(P_GEOMETRY_AXLE_DISTANCE);
    const double half_track = 0.5 * P(P_GEOMETRY_LATERAL_DISTANCE);
    const double bogie_x[2] = {half_bogie, -half_bogie};  /* bogie 1 in front */
    const double axle_x[2] = {half_axle, -half_axle};     /* relative to the bogie centre */
    int b, w, s;

    memset(m->M, 0, sizeof(m->M));
    memset(m->C, 0, sizeof(m->C));
    memset(m->K, 0, sizeof(m->K));
    m->M[0] = P(P_CARBODY_M);
    m->M[1] = P(P_CARBODY_IXX);
    m->M[2] = P(P_CARBODY_IYY);
    for (b = 0; b < 2; b++) {
        m->M[3 + 3 * b] = P(P_BOGIE_M);
        m->M[4 + 3 * b] = P(P_BOGIE_IXX);
        m->M[5 + 3 * b] = P(P_BOGIE_IYY);
    }
    for (w = 0; w < N_WHEELSETS; w++) {
        const int i = 9 + 4 * w;
        m->M[i] = P(P_WHEELSET_M);
        m->M[i + 1] = P(P_WHEELSET_M);
        m->M[i + 2] = P(P_WHEELSET_IXX);
        m->M[i + 3] = P(P_WHEELSET_IZZ);
    }

    for (b = 0; b < 2; b++) {
        const int ib = 3 + 3 * b;
        for (s = -1; s <= 1; s += 2) {
            /* elongation = car body point - bogie centre point, at (bogie_x, s*half_track) */
            const int dof[5] = {0, 1, 2, ib, ib + 1};
            const double coef[5] = {1.0, s * half_track, -bogie_x[b], -1.0, -s * half_track};
            add_element(m, P(P_SECONDARY_K), P(P_SECONDARY_C), 5, dof, coef);
        }
    }
    for (w = 0; w < N_WHEELSETS; w++) {
        const int ib = 3 + 3 * (w / 2);
        const int iw = 9 + 4 * w;
        const double x = axle_x[w % 2];
        for (s = -1; s <= 1; s += 2) {
            const int dof[5] = {ib, ib + 1, ib + 2, iw, iw + 2};
            const double coef[5] = {1.0, s * half_track, -x, -1.0, -s * half_track};
            add_element(m, P(P_PRIMARY_K), P(P_PRIMARY_C), 5, dof, coef);
        }
        {
            const int dof[1] = {iw + 1};
            const double coef[1] = {1.0};
            add_element(m, P(P_LATERAL_LINK_K), P(P_LATERAL_LINK_C), 1, dof, coef);
        }
        for (s = -1; s <= 1; s += 2) {
            /* yaw moves the link's attachment at y = s*half_track longitudinally by -s*half_track*yaw */
            const int dof[1] = {iw + 3};
            const double coef[1] = {-s * half_track};
            add_element(m, P(P_LONGITUDINAL_LINK_K), P(P_LONGITUDINAL_LINK_C), 1, dof, coef);
        }
    }
}

void model_mass_matrix(const ModelData *m, double *out) {
    int i;
    memset(out, 0, sizeof(double) * N_MAT);
    for (i = 0; i < N_DOF; i++) out[i * N_DOF + i] = m->M[i];
}

/* Gravity and the contact forces at the step start (inputs), without stiffness terms. */
static void external_force(const ModelData *m, double *f) {
    const double g = P(P_GRAVITY);
    int b, w, j;
    memset(f, 0, sizeof(double) * N_DOF);
    f[0] = -m->M[0] * g;
    for (b = 0; b < 2; b++) f[3 + 3 * b] = -m->M[3 + 3 * b] * g;
    for (w = 0; w < N_WHEELSETS; w++) {
        const int iw = 9 + 4 * w;
        f[iw] -= m->M[iw] * g;
        for (j = 0; j < 4; j++) f[iw + j] += m->inputs[w * INPUTS_PER_WHEELSET + IN_FORCE + j];
    }
}

/* a = M^-1 (f - C v - K u) */
static void equilibrium_acceleration(ModelData *m, const double *f) {
    int i, j;
    for (i = 0; i < N_DOF; i++) {
        double r = f[i];
        for (j = 0; j < N_DOF; j++) r -= m->C[i * N_DOF + j] * m->v[j] + m->K[i * N_DOF + j] * m->u[j];
        m->a[i] = r / m->M[i];
    }
}

static void snapshot_rail(ModelData *m) {
    int w, j;
    for (w = 0; w < N_WHEELSETS; w++)
        for (j = 0; j < 8; j++) m->rail_start[w][j] = m->inputs[w * INPUTS_PER_WHEELSET + IN_RAIL + j];
}

void model_initialize_state(ModelData *m) {
    double f[N_DOF];
    memcpy(m->u, &m->params[P_INITIAL_DISPLACEMENT_BASE], sizeof(m->u));
    memcpy(m->v, &m->params[P_INITIAL_VELOCITY_BASE], sizeof(m->v));
    external_force(m, f);
    equilibrium_acceleration(m, f);
    snapshot_rail(m);
}

/* LU factorisation with partial pivoting of an n x n row-major matrix, in place. */
static int lu_factor(double *A, int *piv, int n) {
    int i, j, k;
    for (k = 0; k < n; k++) {
        int p = k;
        double amax = fabs(A[k * n + k]);
        for (i = k + 1; i < n; i++) {
            if (fabs(A[i * n + k]) > amax) {
                amax = fabs(A[i * n + k]);
                p = i;
            }
        }
        if (!(amax > 0.0)) return -1;
        piv[k] = p;
        if (p != k) {
            for (j = 0; j < n; j++) {
                const double t = A[k * n + j];
                A[k * n + j] = A[p * n + j];
                A[p * n + j] = t;
            }
        }
        for (i = k + 1; i < n; i++) {
            const double l = A[i * n + k] / A[k * n + k];
            A[i * n + k] = l;
            for (j = k + 1; j < n; j++) A[i * n + j] -= l * A[k * n + j];
        }
    }
    return 0;
}

static void lu_solve(const double *LU, const int *piv, int n, double *b) {
    int i, j;
    for (i = 0; i < n; i++) {
        if (piv[i] != i) {
            const double t = b[i];
            b[i] = b[piv[i]];
            b[piv[i]] = t;
        }
    }
    for (i = 1; i < n; i++)
        for (j = 0; j < i; j++) b[i] -= LU[i * n + j] * b[j];
    for (i = n - 1; i >= 0; i--) {
        for (j = i + 1; j < n; j++) b[i] -= LU[i * n + j] * b[j];
        b[i] /= LU[i * n + i];
    }
}

/* Cubic Hermite interpolation of the rail over the step, tau in [0, 1]. */
static void rail_at(const double *start, const double *end, double h, double tau, double *offset,
                    double *rate) {
    const double t2 = tau * tau, t3 = t2 * tau;
    const double h00 = 2 * t3 - 3 * t2 + 1, h10 = t3 - 2 * t2 + tau;
    const double h01 = -2 * t3 + 3 * t2, h11 = t3 - t2;
    const double d00 = 6 * t2 - 6 * tau, d10 = 3 * t2 - 4 * tau + 1;
    const double d01 = -6 * t2 + 6 * tau, d11 = 3 * t2 - 2 * tau;
    int j;
    for (j = 0; j < 4; j++) {
        const double r0 = start[j], v0 = start[4 + j], r1 = end[j], v1 = end[4 + j];
        offset[j] = h00 * r0 + h10 * h * v0 + h01 * r1 + h11 * h * v1;
        rate[j] = (d00 * r0 + d01 * r1) / h + d10 * v0 + d11 * v1;
    }
}

int model_do_step(ModelData *m, double t_start, double h, char *msg, size_t msg_len) {
    const int S = m->substeps;
    const double dt = h / S;
    const double a0 = 4.0 / (dt * dt), a1 = 2.0 / dt, a2 = 4.0 / dt; /* beta = 1/4, gamma = 1/2 */
    static const char *const dof_names[N_DOF] = DOF_NAME_LIST;
    double Ceff[N_MAT], Khat[N_MAT];
    double f0[N_DOF], f[N_DOF], rhs[N_DOF], un[N_DOF], vn[N_DOF];
    int piv[N_DOF];
    int i, j, k, w;

    for (i = 0; i < N_INPUTS; i++) {
        if (!isfinite(m->inputs[i])) {
            snprintf(msg, msg_len, "input '%s' is not finite (%g) at t = %.9g s", INPUT_NAMES[i],
                     m->inputs[i], t_start);
            return -1;
        }
    }
    if (!(h > 0.0) || !isfinite(h)) {
        snprintf(msg, msg_len, "communication step size must be positive and finite, got %g", h);
        return -1;
    }

    /* The contact force is F(t) = F_n + Ju (u - u_n - (r - r_n)) + Jv (v - v_n - (rdot - rdot_n)).
     * Its Ju u and Jv v parts move to the left-hand side: K_eff = K - Ju, C_eff = C - Jv. */
    memcpy(Ceff, m->C, sizeof(Ceff));
    memcpy(Khat, m->K, sizeof(Khat));
    for (w = 0; w < N_WHEELSETS; w++) {
        const double *in = &m->inputs[w * INPUTS_PER_WHEELSET];
        const int iw = 9 + 4 * w;
        for (i = 0; i < 4; i++) {
            for (j = 0; j < 4; j++) {
                Khat[(iw + i) * N_DOF + iw + j] -= in[IN_DFDU + 4 * i + j];
                Ceff[(iw + i) * N_DOF + iw + j] -= in[IN_DFDV + 4 * i + j];
            }
        }
    }
    for (i = 0; i < N_MAT; i++) Khat[i] += a1 * Ceff[i];
    for (i = 0; i < N_DOF; i++) Khat[i * N_DOF + i] += a0 * m->M[i];
    if (lu_factor(Khat, piv, N_DOF) != 0) {
        snprintf(msg, msg_len, "effective stiffness matrix is singular at t = %.9g s", t_start);
        return -1;
    }

    /* The input force is exact at t_n: make the acceleration consistent with it. */
    external_force(m, f0);
    equilibrium_acceleration(m, f0);
    memcpy(un, m->u, sizeof(un));
    memcpy(vn, m->v, sizeof(vn));

    for (k = 0; k < S; k++) {
        const double tau = (double)(k + 1) / S;
        memcpy(f, f0, sizeof(f));
        for (w = 0; w < N_WHEELSETS; w++) {
            const double *in = &m->inputs[w * INPUTS_PER_WHEELSET];
            const int iw = 9 + 4 * w;
            double r[4], rdot[4], du[4], dv[4];
            rail_at(m->rail_start[w], &in[IN_RAIL], h, tau, r, rdot);
            for (j = 0; j < 4; j++) {
                du[j] = -un[iw + j] - (r[j] - m->rail_start[w][j]);
                dv[j] = -vn[iw + j] - (rdot[j] - m->rail_start[w][4 + j]);
            }
            for (i = 0; i < 4; i++)
                for (j = 0; j < 4; j++)
                    f[iw + i] += in[IN_DFDU + 4 * i + j] * du[j] + in[IN_DFDV + 4 * i + j] * dv[j];
        }
        for (i = 0; i < N_DOF; i++) {
            double r = f[i] + m->M[i] * (a0 * m->u[i] + a2 * m->v[i] + m->a[i]);
            for (j = 0; j < N_DOF; j++) r += Ceff[i * N_DOF + j] * (a1 * m->u[j] + m->v[j]);
            rhs[i] = r;
        }
        lu_solve(Khat, piv, N_DOF, rhs);
        for (i = 0; i < N_DOF; i++) {
            const double a_new = a0 * (rhs[i] - m->u[i]) - a2 * m->v[i] - m->a[i];
            m->v[i] += 0.5 * dt * (m->a[i] + a_new);
            m->a[i] = a_new;
            m->u[i] = rhs[i];
        }
    }
    for (i = 0; i < N_DOF; i++) {
        if (!isfinite(m->u[i]) || !isfinite(m->v[i]) || !isfinite(m->a[i])) {
            snprintf(msg, msg_len,
                     "the state became non-finite in the step from t = %.9g s (first at %s): the "
                     "coupling diverged; reduce the step or supply the contact Jacobians",
                     t_start, dof_names[i]);
            return -1;
        }
    }
    snapshot_rail(m);
    m->time = t_start + h;
    return 0;
}
