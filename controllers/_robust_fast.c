/*
 * controllers._robust_fast: the CSTR's worst-case checks row by row in C.
 *
 * A line-by-line transcription of the numpy reference in controllers/safety/ (sound.py,
 * closed_form.py, linearizers.py) for the paper's CSTR (2 states, 1 input, 2 additive
 * disturbances):
 *
 *   enclosure()   affine_enclosure() with CSTRSensitivityModel: the DP5 centre x_c, its
 *                 sensitivity S_c and the sound remainder bound rho (the Picard a-priori boxes,
 *                 the Metzler growth bound of plantsim.invariance._growth, the second-derivative
 *                 bound of the Jacobian's variation, the DP5(4) error pad);
 *   sound()       SoundCheck.check(): the enclosure, then the closed-form worst case over the
 *                 facets with |A_i| rho added, the worst w and x_pred (NaN where a rejected
 *                 row's centre left the widened X);
 *   sensitivity() the DP5 centre and sensitivity alone (no remainder), at a given number of
 *                 substeps (the linearization of HybridLinearizer);
 *   worst_case()  the closed form of affine_worst_case() for given (x_nom, S);
 *   hybrid1(), model1()  one row of the closed form on the DP5 sensitivity, with x_nom the
 *                 caller's (HybridLinearizer: the FMU's step) or the DP5 centre (ModelLinearizer).
 *
 * Every operation follows the numpy code in the same order, NaN/inf semantics included
 * (np.minimum/np.maximum propagate NaN, np.fmin does not, argmax picks the first NaN), so a row
 * gets the numpy result up to the last bits of exp/pow and of BLAS's sums (the tests compare them
 * row by row). One deliberate difference: numpy's _growth takes the Taylor remainder at the
 * largest norm of the batch, this code at the row's own norm -- the same bound, evaluated for the
 * row (never larger, still a bound); for one row they coincide.
 *
 * Constants (model, boxes, enclosure settings, facets) are packed once by make() into a capsule;
 * the array arguments are C-contiguous float64 buffers checked for their sizes. Nothing is
 * allocated per call beyond the stack.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define NX 2
#define NW 2
#define TAYLOR_K 10
#define MAX_SQUARINGS 14
#define WIDEN0 0.3
#define MAX_FACETS 256

typedef struct {
    /* CSTR constants: dcA = a (cAf + w0 - cA) - r, dT = a (Tf + w1 - T) + g r + hc (Tc - T) */
    double k0, E_R, a, cAf, Tf, g, hc;
    double T_jb_max;  /* 0.5 E_R: the interval Jacobian's temperature range */
    double T_var_max; /* (1/2 - sqrt(3)/6) E_R: the second-derivative bound's range */
    double h;         /* dt / substeps */
    double dt;
    double scale[NX], reg_lo[NX], reg_hi[NX], pad[NX];
    double w_c[NW], w_r[NW], w_abs[NW], W_lo[NW], W_hi[NW];
    double pad_factor, infl;
    int substeps, tries;
    int c; /* facets */
    double A[MAX_FACETS][NX], b[MAX_FACETS], absA[MAX_FACETS][NX];
} Model;

/* ---- numpy's NaN semantics ---------------------------------------------------------------- */
static inline double np_min(double x, double y) { return (x != x || y != y) ? NAN : (x < y ? x : y); }
static inline double np_max(double x, double y) { return (x != x || y != y) ? NAN : (x > y ? x : y); }

/* ---- the model ---------------------------------------------------------------------------- */
static inline void rhs(const Model *m, const double x[NX], double Tc, const double w[NW],
                       double out[NX]) {
    double rate = m->k0 * exp(-m->E_R / x[1]) * x[0];
    out[0] = m->a * (m->cAf + w[0] - x[0]) - rate;
    out[1] = m->a * (m->Tf + w[1] - x[1]) + m->g * rate + m->hc * (Tc - x[1]);
}

/* aug_rhs: F(x, u, 0) and J_x S + J_w (rhs and point_jx inlined on one exp: the same values) */
static inline void aug_rhs(const Model *m, const double x[NX], const double S[NX][NW],
                           double Tc, double kx[NX], double kS[NX][NW]) {
    double J[NX][NX];
    double k = m->k0 * exp(-m->E_R / x[1]);
    double rate = k * x[0];
    kx[0] = m->a * (m->cAf + 0.0 - x[0]) - rate;
    kx[1] = m->a * (m->Tf + 0.0 - x[1]) + m->g * rate + m->hc * (Tc - x[1]);
    double dk = k * m->E_R / (x[1] * x[1]);
    J[0][0] = -m->a - k;
    J[0][1] = -dk * x[0];
    J[1][0] = m->g * k;
    J[1][1] = -m->a + m->g * dk * x[0] - m->hc;
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NW; j++)
            kS[i][j] = (J[i][0] * S[0][j] + J[i][1] * S[1][j]) + (i == j ? m->a : 0.0);
}

/* CSTREnclosureModel.jacobian_bounds with the enclosure's inflation: jlo, jhi, jabs; jw is
 * diag(a (1 + infl)) */
static void bounds(const Model *m, const double lo[NX], const double hi[NX], double jlo[NX][NX],
                   double jhi[NX][NX], double jabs[NX][NX]) {
    double cl = lo[0], ch = hi[0], Tl = lo[1], Th = hi[1];
    double L[NX][NX], H[NX][NX];
    int bad = !((Tl > 0.0) && (Th < m->T_jb_max));
    if (bad) {
        for (int i = 0; i < NX; i++)
            for (int j = 0; j < NX; j++) {
                L[i][j] = -INFINITY;
                H[i][j] = INFINITY;
            }
    } else {
        double kl = m->k0 * exp(-m->E_R / Tl);
        double kh = m->k0 * exp(-m->E_R / Th);
        double dl = kl * m->E_R / (Tl * Tl);
        double dh = kh * m->E_R / (Th * Th);
        double p0 = dl * cl, p1 = dl * ch, p2 = dh * cl, p3 = dh * ch;
        double pl = np_min(np_min(np_min(p0, p1), p2), p3);
        double ph = np_max(np_max(np_max(p0, p1), p2), p3);
        L[0][0] = -m->a - kh;
        H[0][0] = -m->a - kl;
        L[0][1] = -ph;
        H[0][1] = -pl;
        L[1][0] = m->g * kl;
        H[1][0] = m->g * kh;
        L[1][1] = -m->a - m->hc + m->g * pl;
        H[1][1] = -m->a - m->hc + m->g * ph;
    }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            jlo[i][j] = L[i][j] - m->infl * fabs(L[i][j]);
            jhi[i][j] = H[i][j] + m->infl * fabs(H[i][j]);
            jabs[i][j] = np_max(fabs(jlo[i][j]), fabs(jhi[i][j]));
        }
}

/* CSTRSensitivityModel.jacobian_variation: Hx[i][j][k] (Hw = 0) */
static void variation(const Model *m, const double lo[NX], const double hi[NX],
                      double Hx[NX][NX][NX]) {
    double Th = hi[1];
    double c_abs = np_max(fabs(lo[0]), fabs(hi[0]));
    int ok = (lo[1] > 0.0) && (Th < m->T_var_max);
    if (!ok) {
        for (int i = 0; i < NX; i++)
            for (int j = 0; j < NX; j++)
                for (int k = 0; k < NX; k++) Hx[i][j][k] = INFINITY;
        return;
    }
    double k = m->k0 * exp(-m->E_R / Th);
    double k1 = k * m->E_R / (Th * Th);
    double k2c = k * m->E_R / pow(Th, 3.0) * (m->E_R / Th - 2.0) * c_abs;
    memset(Hx, 0, sizeof(double) * NX * NX * NX);
    Hx[0][0][1] = k1;
    Hx[0][1][0] = k1;
    Hx[0][1][1] = k2c;
    Hx[1][0][1] = m->g * k1;
    Hx[1][1][0] = m->g * k1;
    Hx[1][1][1] = m->g * k2c;
}

/* ---- plantsim.invariance._growth for one row ------------------------------------------------ */
static double rem_of(double rh) {
    return pow(rh, TAYLOR_K + 1) / 39916800.0 / (1.0 - rh / (TAYLOR_K + 2)); /* 11! */
}

static void matmul3(const double A[3][3], const double B[3][3], double out[3][3]) {
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            out[i][j] = A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j];
}

/* upper bound of exp(L h) r + int_0^h exp(L s) ds d (Metzler L); returns 1 if rejected
 * (norm > 2^MAX_SQUARINGS; out is NaN then) */
static int growth(const Model *m, const double L[NX][NX], const double d[NX], const double r[NX],
                  double out[NX]) {
    const double *sc = m->scale;
    double h = m->h;
    double Ls[NX][NX], ds[NX], vs[NX];
    double rho = -INFINITY;
    for (int i = 0; i < NX; i++) {
        for (int j = 0; j < NX; j++) Ls[i][j] = L[i][j] * (sc[j] / sc[i]) * h;
        ds[i] = d[i] / sc[i] * h;
        vs[i] = r[i] / sc[i];
    }
    for (int i = 0; i < NX; i++) {
        double s = (fabs(Ls[i][0]) + fabs(Ls[i][1])) + fabs(ds[i]);
        rho = (i == 0) ? s : np_max(rho, s);
    }
    if (!(rho <= ldexp(1.0, MAX_SQUARINGS))) {
        out[0] = out[1] = NAN;
        return 1;
    }
    int sq = rho > 1.0 ? (int)ceil(log2(rho > 1.0 ? rho : 1.0)) : 0;
    if (sq == 0) {
        double total[NX] = {vs[0], vs[1]}, term[NX] = {vs[0], vs[1]};
        double aug = 1.0;
        for (int k = 1; k <= TAYLOR_K; k++) {
            double t0 = (Ls[0][0] * term[0] + Ls[0][1] * term[1] + ds[0] * aug) / k;
            double t1 = (Ls[1][0] * term[0] + Ls[1][1] * term[1] + ds[1] * aug) / k;
            term[0] = t0;
            term[1] = t1;
            aug = 0.0;
            total[0] = total[0] + term[0];
            total[1] = total[1] + term[1];
        }
        double nv = np_max(np_max(fabs(vs[0]), fabs(vs[1])), 1.0);
        double rem = rem_of(rho);
        for (int i = 0; i < NX; i++) out[i] = (total[i] + rem * nv) * sc[i];
        return 0;
    }
    double mm = ldexp(1.0, sq);
    double M[3][3] = {{Ls[0][0] / mm, Ls[0][1] / mm, ds[0] / mm},
                      {Ls[1][0] / mm, Ls[1][1] / mm, ds[1] / mm},
                      {0.0, 0.0, 0.0}};
    double E[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}, term[3][3], tmp[3][3];
    memcpy(term, E, sizeof E);
    for (int k = 1; k <= TAYLOR_K; k++) {
        matmul3(term, M, tmp);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                term[i][j] = tmp[i][j] / k;
                E[i][j] = E[i][j] + term[i][j];
            }
    }
    double rem = rem_of(rho / mm);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) E[i][j] = E[i][j] + rem;
    for (int s = 0; s < sq; s++) {
        matmul3(E, E, tmp);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) E[i][j] = tmp[i][j] * (1.0 + 1e-12);
    }
    double v[3] = {vs[0], vs[1], 1.0};
    for (int i = 0; i < NX; i++) out[i] = (E[i][0] * v[0] + E[i][1] * v[1] + E[i][2] * v[2]) * sc[i];
    return 0;
}

/* ---- Dormand-Prince 5(4) ------------------------------------------------------------------ */
static const double DP_A[6][5] = {
    {0, 0, 0, 0, 0},
    {1.0 / 5, 0, 0, 0, 0},
    {3.0 / 40, 9.0 / 40, 0, 0, 0},
    {44.0 / 45, -56.0 / 15, 32.0 / 9, 0, 0},
    {19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729, 0},
    {9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656},
};
static const double DP_B[6] = {35.0 / 384, 0.0, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784,
                               11.0 / 84};
static const double DP_E[7] = {71.0 / 57600, 0.0, -71.0 / 16695, 71.0 / 1920, -17253.0 / 339200,
                               22.0 / 525, -1.0 / 40};

/* One DP5 step of size h of the state and its sensitivity from (xc, Sc) with FSAL stage k[0];
 * writes the new state, sensitivity, their stage-7 derivative (into k[6]) and the error
 * estimates (if err_x != NULL). */
static void dp_step(const Model *m, double h, double Tc, double xc[NX], double Sc[NX][NW],
                    double kx[7][NX], double kS[7][NX][NW], double *err_x,
                    double (*err_S)[NW]) {
    for (int s = 1; s < 6; s++) {
        double xi[NX], Si[NX][NW];
        for (int i = 0; i < NX; i++) {
            double acc = DP_A[s][0] * kx[0][i];
            for (int t = 1; t < s; t++) acc = acc + DP_A[s][t] * kx[t][i];
            xi[i] = xc[i] + h * acc;
            for (int j = 0; j < NW; j++) {
                double a2 = DP_A[s][0] * kS[0][i][j];
                for (int t = 1; t < s; t++) a2 = a2 + DP_A[s][t] * kS[t][i][j];
                Si[i][j] = Sc[i][j] + h * a2;
            }
        }
        aug_rhs(m, xi, Si, Tc, kx[s], kS[s]);
    }
    for (int i = 0; i < NX; i++) {
        double acc = DP_B[0] * kx[0][i];
        for (int t = 1; t < 6; t++) acc = acc + DP_B[t] * kx[t][i];
        xc[i] = xc[i] + h * acc;
        for (int j = 0; j < NW; j++) {
            double a2 = DP_B[0] * kS[0][i][j];
            for (int t = 1; t < 6; t++) a2 = a2 + DP_B[t] * kS[t][i][j];
            Sc[i][j] = Sc[i][j] + h * a2;
        }
    }
    aug_rhs(m, xc, Sc, Tc, kx[6], kS[6]);
    if (err_x == NULL) return;
    for (int i = 0; i < NX; i++) {
        double acc = DP_E[0] * kx[0][i];
        for (int t = 2; t < 7; t++) acc = acc + DP_E[t] * kx[t][i];
        err_x[i] = h * acc;
        for (int j = 0; j < NW; j++) {
            double a2 = DP_E[0] * kS[0][i][j];
            for (int t = 2; t < 7; t++) a2 = a2 + DP_E[t] * kS[t][i][j];
            err_S[i][j] = h * a2;
        }
    }
}

/* ---- affine_enclosure for one row; returns valid ------------------------------------------ */
static int enclose_row(const Model *m, const double x[NX], double Tc, double xc[NX],
                       double Sc[NX][NW], double rho[NX]) {
    const double h = m->h;
    const double *w_abs = m->w_abs, *w_r = m->w_r;
    double kx[7][NX], kS[7][NX][NW];
    int ok = 1;
    xc[0] = x[0];
    xc[1] = x[1];
    memset(Sc, 0, sizeof(double) * NX * NW);
    rho[0] = rho[1] = 0.0;
    aug_rhs(m, xc, Sc, Tc, kx[0], kS[0]);
    for (int sub = 0; sub < m->substeps; sub++) {
        double rho_new[NX] = {0.0, 0.0};
        if (ok) {
            double s_k[NX], e_lo[NX], e_hi[NX], b_lo[NX], b_hi[NX], wid[NX];
            double jlo[NX][NX], jhi[NX][NX], jabs[NX][NX];
            for (int i = 0; i < NX; i++) {
                s_k[i] = fabs(Sc[i][0]) * w_abs[0] + fabs(Sc[i][1]) * w_abs[1];
                e_lo[i] = xc[i] - s_k[i] - rho[i];
                e_hi[i] = xc[i] + s_k[i] + rho[i];
                double step = h * kx[0][i];
                b_lo[i] = np_min(e_lo[i], e_lo[i] + step);
                b_hi[i] = np_max(e_hi[i], e_hi[i] + step);
                wid[i] = b_hi[i] - b_lo[i] + 1e-6 * m->scale[i];
                b_lo[i] = b_lo[i] - WIDEN0 * wid[i];
                b_hi[i] = b_hi[i] + WIDEN0 * wid[i];
            }
            int accepted = 0;
            double jw = m->a * (1.0 + m->infl); /* the diagonal of |dF/dw| */
            for (int t = 0; t < m->tries; t++) {
                double mid[NX], rb[NX], fc[NX], p_lo[NX], p_hi[NX];
                bounds(m, b_lo, b_hi, jlo, jhi, jabs);
                for (int i = 0; i < NX; i++) {
                    rb[i] = 0.5 * (b_hi[i] - b_lo[i]);
                    mid[i] = 0.5 * (b_lo[i] + b_hi[i]);
                }
                rhs(m, mid, Tc, m->w_c, fc);
                accepted = 1;
                for (int i = 0; i < NX; i++) {
                    double spread = (jabs[i][0] * rb[0] + jabs[i][1] * rb[1]) +
                                    ((i == 0 ? jw : 0.0) * w_r[0] + (i == 1 ? jw : 0.0) * w_r[1]);
                    p_lo[i] = e_lo[i] + h * np_min(fc[i] - spread, 0.0);
                    p_hi[i] = e_hi[i] + h * np_max(fc[i] + spread, 0.0);
                    if (!((p_lo[i] >= b_lo[i]) && (p_hi[i] <= b_hi[i]))) accepted = 0;
                }
                if (accepted) break;
                for (int i = 0; i < NX; i++) {
                    double nlo = np_min(b_lo[i], p_lo[i]), nhi = np_max(b_hi[i], p_hi[i]);
                    double w2 = nhi - nlo;
                    b_lo[i] = nlo - 0.5 * w2;
                    b_hi[i] = nhi + 0.5 * w2;
                }
            }
            if (!accepted) bounds(m, b_lo, b_hi, jlo, jhi, jabs);
            ok = accepted;
            for (int i = 0; i < NX; i++)
                if (!((b_lo[i] >= m->reg_lo[i]) && (b_hi[i] <= m->reg_hi[i]))) ok = 0;
            double Lm[NX][NX], Hx[NX][NX][NX], sigma[NX], dvec[NX], jwa[NX], dJ[NX][NX];
            for (int i = 0; i < NX; i++)
                for (int j = 0; j < NX; j++) Lm[i][j] = (i == j) ? jhi[i][j] : jabs[i][j];
            variation(m, b_lo, b_hi, Hx);
            for (int i = 0; i < NX; i++)
                jwa[i] = (i == 0 ? jw : 0.0) * w_abs[0] + (i == 1 ? jw : 0.0) * w_abs[1];
            int big1 = growth(m, jabs, jwa, s_k, sigma);
            for (int i = 0; i < NX; i++)
                for (int j = 0; j < NX; j++) {
                    double var = 0.5 * ((Hx[i][j][0] * sigma[0] + Hx[i][j][1] * sigma[1]) + 0.0);
                    dJ[i][j] = fmin(jhi[i][j] - jlo[i][j], var);
                }
            for (int i = 0; i < NX; i++)
                dvec[i] = (dJ[i][0] * sigma[0] + dJ[i][1] * sigma[1]) + 0.0;
            int big2 = growth(m, Lm, dvec, rho, rho_new);
            if (big1 || big2) ok = 0;
        }
        /* (6) centre and sensitivity */
        double err_x[NX], err_S[NX][NW];
        dp_step(m, h, Tc, xc, Sc, kx, kS, err_x, err_S);
        memcpy(kx[0], kx[6], sizeof kx[0]);
        memcpy(kS[0], kS[6], sizeof kS[0]);
        for (int i = 0; i < NX; i++) {
            rho[i] = rho_new[i] +
                     m->pad_factor * (fabs(err_x[i]) +
                                      (fabs(err_S[i][0]) * w_abs[0] + fabs(err_S[i][1]) * w_abs[1])) +
                     m->pad[i];
            if (!(isfinite(rho[i]) && isfinite(xc[i]))) ok = 0;
            for (int j = 0; j < NW; j++)
                if (!isfinite(Sc[i][j])) ok = 0;
        }
    }
    if (!ok) rho[0] = rho[1] = INFINITY;
    return ok;
}

/* the closed form: J = max_i vals_i (first NaN wins, as np.argmax), its facet and vertex */
static double closed_row(const Model *m, const double xn[NX], const double S[NX][NW],
                         const double *extra, double w[NW], int64_t *facet) {
    double best = 0.0, Gbest[NW] = {0.0, 0.0};
    int kbest = 0;
    for (int i = 0; i < m->c; i++) {
        double G[NW];
        for (int j = 0; j < NW; j++) G[j] = m->A[i][0] * S[0][j] + m->A[i][1] * S[1][j];
        double v = (m->A[i][0] * xn[0] + m->A[i][1] * xn[1]) - m->b[i];
        v = v + (G[0] * m->w_c[0] + G[1] * m->w_c[1]);
        v = v + (fabs(G[0]) * m->w_r[0] + fabs(G[1]) * m->w_r[1]);
        if (extra) v = v + extra[i];
        if (i == 0 || v > best || (v != v)) {
            best = v;
            kbest = i;
            Gbest[0] = G[0];
            Gbest[1] = G[1];
            if (v != v) break;
        }
    }
    for (int j = 0; j < NW; j++) w[j] = m->w_c[j] + (Gbest[j] >= 0.0 ? m->w_r[j] : -m->w_r[j]);
    *facet = kbest;
    return best;
}

/* ---- Python glue ----------------------------------------------------------------------------- */
static const char *CAPSULE = "controllers.RobustModel";

static void model_free(PyObject *capsule) { PyMem_Free(PyCapsule_GetPointer(capsule, CAPSULE)); }

static Model *get_model(PyObject *o) { return (Model *)PyCapsule_GetPointer(o, CAPSULE); }

/* a C-contiguous buffer of exactly `bytes` bytes */
static int get_buf(PyObject *o, Py_buffer *v, int writable, Py_ssize_t bytes, const char *name) {
    if (PyObject_GetBuffer(o, v, (writable ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    if (v->len != bytes) {
        PyErr_Format(PyExc_ValueError, "%s needs %zd bytes, got %zd", name, bytes, v->len);
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

/* make(floats, A, b) -> capsule. floats (a bytes-like of float64), in this order:
 * k0 E_R a cAf Tf g hc T_jb_max T_var_max h dt scale[2] reg_lo[2] reg_hi[2] pad[2] w_c[2]
 * w_r[2] w_abs[2] W_lo[2] W_hi[2] pad_factor infl substeps tries; A (c, 2), b (c,). */
#define N_FLOATS 33
static PyObject *make(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "make(floats, A, b) takes 3 arguments");
        return NULL;
    }
    Py_buffer f, A, b;
    if (get_buf(args[0], &f, 0, N_FLOATS * sizeof(double), "floats") < 0) return NULL;
    if (PyObject_GetBuffer(args[2], &b, PyBUF_C_CONTIGUOUS) < 0) {
        PyBuffer_Release(&f);
        return NULL;
    }
    Py_ssize_t c = b.len / (Py_ssize_t)sizeof(double);
    if (c < 1 || c > MAX_FACETS || get_buf(args[1], &A, 0, c * NX * sizeof(double), "A") < 0) {
        if (!PyErr_Occurred())
            PyErr_Format(PyExc_ValueError, "need 1..%d facets, got %zd", MAX_FACETS, c);
        PyBuffer_Release(&f);
        PyBuffer_Release(&b);
        return NULL;
    }
    Model *m = (Model *)PyMem_Calloc(1, sizeof(Model));
    if (!m) {
        PyBuffer_Release(&f);
        PyBuffer_Release(&A);
        PyBuffer_Release(&b);
        return PyErr_NoMemory();
    }
    const double *p = (const double *)f.buf;
    m->k0 = p[0];
    m->E_R = p[1];
    m->a = p[2];
    m->cAf = p[3];
    m->Tf = p[4];
    m->g = p[5];
    m->hc = p[6];
    m->T_jb_max = p[7];
    m->T_var_max = p[8];
    m->h = p[9];
    m->dt = p[10];
    for (int i = 0; i < 2; i++) {
        m->scale[i] = p[11 + i];
        m->reg_lo[i] = p[13 + i];
        m->reg_hi[i] = p[15 + i];
        m->pad[i] = p[17 + i];
        m->w_c[i] = p[19 + i];
        m->w_r[i] = p[21 + i];
        m->w_abs[i] = p[23 + i];
        m->W_lo[i] = p[25 + i];
        m->W_hi[i] = p[27 + i];
    }
    m->pad_factor = p[29];
    m->infl = p[30];
    m->substeps = (int)p[31];
    m->tries = (int)p[32];
    m->c = (int)c;
    const double *Ab = (const double *)A.buf, *bb = (const double *)b.buf;
    for (int i = 0; i < m->c; i++) {
        for (int k = 0; k < NX; k++) {
            m->A[i][k] = Ab[i * NX + k];
            m->absA[i][k] = fabs(Ab[i * NX + k]);
        }
        m->b[i] = bb[i];
    }
    PyBuffer_Release(&f);
    PyBuffer_Release(&A);
    PyBuffer_Release(&b);
    if (m->substeps < 1 || m->tries < 1) {
        PyMem_Free(m);
        PyErr_SetString(PyExc_ValueError, "substeps and tries must be >= 1");
        return NULL;
    }
    PyObject *cap = PyCapsule_New(m, CAPSULE, model_free);
    if (!cap) PyMem_Free(m);
    return cap;
}

/* parse (cap, n, bufs...) with the given byte sizes per row; fills views */
static Model *parse(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want, Py_ssize_t *n,
                    Py_buffer *views, const Py_ssize_t *row_bytes, const int *writable,
                    const char *const *names, int first_buf) {
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "expected %zd arguments, got %zd", want, nargs);
        return NULL;
    }
    Model *m = get_model(args[0]);
    if (!m) return NULL;
    *n = PyLong_AsSsize_t(args[1]);
    if (*n < 0) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "n must be >= 0");
        return NULL;
    }
    for (Py_ssize_t k = first_buf; k < want; k++) {
        int idx = (int)(k - first_buf);
        if (get_buf(args[k], &views[idx], writable[idx], *n * row_bytes[idx], names[idx]) < 0) {
            for (int r = 0; r < idx; r++) PyBuffer_Release(&views[r]);
            return NULL;
        }
    }
    return m;
}

static void release(Py_buffer *views, int k) {
    for (int r = 0; r < k; r++) PyBuffer_Release(&views[r]);
}

/* enclosure(cap, n, x, u, x_c, S_c, rho, valid_u8) */
static PyObject *py_enclosure(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    static const Py_ssize_t rb[] = {16, 8, 16, 32, 16, 1};
    static const int wr[] = {0, 0, 1, 1, 1, 1};
    static const char *const nm[] = {"x", "u", "x_c", "S_c", "rho", "valid"};
    Py_buffer v[6];
    Py_ssize_t n;
    Model *m = parse(args, nargs, 8, &n, v, rb, wr, nm, 2);
    if (!m) return NULL;
    const double *x = v[0].buf, *u = v[1].buf;
    double *xc = v[2].buf, *Sc = v[3].buf, *rho = v[4].buf;
    uint8_t *valid = v[5].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < n; r++)
        valid[r] = (uint8_t)enclose_row(m, x + 2 * r, u[r], xc + 2 * r,
                                        (double (*)[NW])(Sc + 4 * r), rho + 2 * r);
    Py_END_ALLOW_THREADS
    release(v, 6);
    Py_RETURN_NONE;
}

/* sound(cap, n, x, u, margin, x_pred, w_worst, valid_u8) */
static PyObject *py_sound(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    static const Py_ssize_t rb[] = {16, 8, 8, 16, 16, 1};
    static const int wr[] = {0, 0, 1, 1, 1, 1};
    static const char *const nm[] = {"x", "u", "margin", "x_pred", "w_worst", "valid"};
    Py_buffer v[6];
    Py_ssize_t n;
    Model *m = parse(args, nargs, 8, &n, v, rb, wr, nm, 2);
    if (!m) return NULL;
    const double *x = v[0].buf, *u = v[1].buf;
    double *margin = v[2].buf, *xp = v[3].buf, *ww = v[4].buf;
    uint8_t *valid = v[5].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < n; r++) {
        double xc[NX], Sc[NX][NW], rho[NX], extra[MAX_FACETS], w[NW];
        int64_t facet;
        int ok = enclose_row(m, x + 2 * r, u[r], xc, Sc, rho);
        for (int i = 0; i < m->c; i++)
            extra[i] = ok ? rho[0] * m->absA[i][0] + rho[1] * m->absA[i][1] : 0.0;
        double J = closed_row(m, xc, Sc, extra, w, &facet);
        margin[r] = ok ? -J : -INFINITY;
        int inside = 1;
        for (int i = 0; i < NX; i++) {
            xp[2 * r + i] = xc[i] + (Sc[i][0] * w[0] + Sc[i][1] * w[1]);
            if (!((xp[2 * r + i] >= m->reg_lo[i]) && (xp[2 * r + i] <= m->reg_hi[i]))) inside = 0;
        }
        if (!ok && !inside) xp[2 * r] = xp[2 * r + 1] = NAN;
        ww[2 * r] = w[0];
        ww[2 * r + 1] = w[1];
        valid[r] = (uint8_t)ok;
    }
    Py_END_ALLOW_THREADS
    release(v, 6);
    Py_RETURN_NONE;
}

/* sensitivity(cap, n, substeps, x, u, x_c, S_c): the DP5 centre and sensitivity over dt */
static PyObject *py_sensitivity(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    static const Py_ssize_t rb[] = {16, 8, 16, 32};
    static const int wr[] = {0, 0, 1, 1};
    static const char *const nm[] = {"x", "u", "x_c", "S_c"};
    Py_buffer v[4];
    Py_ssize_t n;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "sensitivity() takes 7 arguments");
        return NULL;
    }
    long substeps = PyLong_AsLong(args[2]);
    if (substeps < 1) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "substeps must be >= 1");
        return NULL;
    }
    PyObject *const shifted[6] = {args[0], args[1], args[3], args[4], args[5], args[6]};
    Model *m = parse(shifted, 6, 6, &n, v, rb, wr, nm, 2);
    if (!m) return NULL;
    const double *x = v[0].buf, *u = v[1].buf;
    double *xo = v[2].buf, *So = v[3].buf;
    double h = m->dt / (double)substeps;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < n; r++) {
        double xc[NX] = {x[2 * r], x[2 * r + 1]}, Sc[NX][NW] = {{0, 0}, {0, 0}};
        double kx[7][NX], kS[7][NX][NW];
        aug_rhs(m, xc, Sc, u[r], kx[0], kS[0]);
        for (long s = 0; s < substeps; s++) {
            dp_step(m, h, u[r], xc, Sc, kx, kS, NULL, NULL);
            memcpy(kx[0], kx[6], sizeof kx[0]);
            memcpy(kS[0], kS[6], sizeof kS[0]);
        }
        memcpy(xo + 2 * r, xc, sizeof xc);
        memcpy(So + 4 * r, Sc, sizeof Sc);
    }
    Py_END_ALLOW_THREADS
    release(v, 4);
    Py_RETURN_NONE;
}

/* worst_case(cap, n, x_nom, S, J, w, facet_i64) */
static PyObject *py_worst_case(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    static const Py_ssize_t rb[] = {16, 32, 8, 16, 8};
    static const int wr[] = {0, 0, 1, 1, 1};
    static const char *const nm[] = {"x_nom", "S", "J", "w", "facet"};
    Py_buffer v[5];
    Py_ssize_t n;
    Model *m = parse(args, nargs, 7, &n, v, rb, wr, nm, 2);
    if (!m) return NULL;
    const double *xn = v[0].buf, *S = v[1].buf;
    double *J = v[2].buf, *w = v[3].buf;
    int64_t *facet = v[4].buf;
    for (Py_ssize_t r = 0; r < n; r++)
        J[r] = closed_row(m, xn + 2 * r, (const double (*)[NW])(S + 4 * r), NULL, w + 2 * r,
                          facet + r);
    release(v, 5);
    Py_RETURN_NONE;
}

/* worst_case1(cap, x0, x1, S00, S01, S10, S11) -> (J, w0, w1, facet): one row, no buffers */
static PyObject *py_worst_case1(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "worst_case1() takes 7 arguments");
        return NULL;
    }
    Model *m = get_model(args[0]);
    if (!m) return NULL;
    double in[6];
    for (int k = 0; k < 6; k++) {
        in[k] = PyFloat_AsDouble(args[k + 1]);
        if (in[k] == -1.0 && PyErr_Occurred()) return NULL;
    }
    double xn[NX] = {in[0], in[1]}, S[NX][NW] = {{in[2], in[3]}, {in[4], in[5]}}, w[NW];
    int64_t facet;
    double J = closed_row(m, xn, S, NULL, w, &facet);
    return Py_BuildValue("(dddL)", J, w[0], w[1], (long long)facet);
}

/* One row of the closed form on the DP5 sensitivity S at `substeps` from (x, Tc); x_nom is
 * the caller's (xn non-NULL: hybrid1) or the DP5 centre (xn NULL: model1, written back to xn_out). */
static double closed_from_sensitivity(const Model *m, long substeps, const double x[NX], double Tc,
                                      const double *xn, double xn_out[NX], double w[NW],
                                      double xp[NX]) {
    double xc[NX] = {x[0], x[1]}, Sc[NX][NW] = {{0, 0}, {0, 0}};
    double kx[7][NX], kS[7][NX][NW], h = m->dt / (double)substeps;
    aug_rhs(m, xc, Sc, Tc, kx[0], kS[0]);
    for (long s = 0; s < substeps; s++) {
        dp_step(m, h, Tc, xc, Sc, kx, kS, NULL, NULL);
        memcpy(kx[0], kx[6], sizeof kx[0]);
        memcpy(kS[0], kS[6], sizeof kS[0]);
    }
    xn_out[0] = xn ? xn[0] : xc[0];
    xn_out[1] = xn ? xn[1] : xc[1];
    int64_t facet;
    double J = closed_row(m, xn_out, (const double (*)[NW])Sc, NULL, w, &facet);
    xp[0] = xn_out[0] + (Sc[0][0] * w[0] + Sc[0][1] * w[1]);
    xp[1] = xn_out[1] + (Sc[1][0] * w[0] + Sc[1][1] * w[1]);
    return J;
}

/* The float arguments args[first .. first + k) into out; 0 on a Python error. */
static int get_floats(PyObject *const *args, Py_ssize_t first, int k, double *out) {
    for (int i = 0; i < k; i++) {
        out[i] = PyFloat_AsDouble(args[first + i]);
        if (out[i] == -1.0 && PyErr_Occurred()) return 0;
    }
    return 1;
}

static long get_substeps(PyObject *o) {
    long substeps = PyLong_AsLong(o);
    if (substeps < 1 && !PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "substeps must be >= 1");
    return substeps;
}

/* hybrid1(cap, substeps, x0, x1, u, xn0, xn1) -> (J, w0, w1, xp0, xp1): one row of the closed
 * form on (x_nom from the caller, S from the DP5 sensitivity at `substeps`), no buffers */
static PyObject *py_hybrid1(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "hybrid1() takes 7 arguments");
        return NULL;
    }
    Model *m = get_model(args[0]);
    if (!m) return NULL;
    long substeps = get_substeps(args[1]);
    if (substeps < 1) return NULL;
    double in[5];
    if (!get_floats(args, 2, 5, in)) return NULL;
    double xn[NX], w[NW], xp[NX];
    double J = closed_from_sensitivity(m, substeps, in, in[2], in + 3, xn, w, xp);
    return Py_BuildValue("(ddddd)", J, w[0], w[1], xp[0], xp[1]);
}

/* model1(cap, substeps, x0, x1, u) -> (J, w0, w1, xp0, xp1, xn0, xn1): one row of the closed
 * form on the model's own linearization (DP5 centre and sensitivity at `substeps`) */
static PyObject *py_model1(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "model1() takes 5 arguments");
        return NULL;
    }
    Model *m = get_model(args[0]);
    if (!m) return NULL;
    long substeps = get_substeps(args[1]);
    if (substeps < 1) return NULL;
    double in[3];
    if (!get_floats(args, 2, 3, in)) return NULL;
    double xn[NX], w[NW], xp[NX];
    double J = closed_from_sensitivity(m, substeps, in, in[2], NULL, xn, w, xp);
    return Py_BuildValue("(ddddddd)", J, w[0], w[1], xp[0], xp[1], xn[0], xn[1]);
}

static PyMethodDef methods[] = {
    {"hybrid1", (PyCFunction)(void (*)(void))py_hybrid1, METH_FASTCALL,
     "hybrid1(model, substeps, x0, x1, u, xn0, xn1) -> (J, w0, w1, xp0, xp1)"},
    {"model1", (PyCFunction)(void (*)(void))py_model1, METH_FASTCALL,
     "model1(model, substeps, x0, x1, u) -> (J, w0, w1, xp0, xp1, xn0, xn1)"},
    {"make", (PyCFunction)(void (*)(void))make, METH_FASTCALL, "make(floats, A, b) -> model"},
    {"enclosure", (PyCFunction)(void (*)(void))py_enclosure, METH_FASTCALL,
     "enclosure(model, n, x, u, x_c, S_c, rho, valid)"},
    {"sound", (PyCFunction)(void (*)(void))py_sound, METH_FASTCALL,
     "sound(model, n, x, u, margin, x_pred, w_worst, valid)"},
    {"sensitivity", (PyCFunction)(void (*)(void))py_sensitivity, METH_FASTCALL,
     "sensitivity(model, n, substeps, x, u, x_c, S_c)"},
    {"worst_case", (PyCFunction)(void (*)(void))py_worst_case, METH_FASTCALL,
     "worst_case(model, n, x_nom, S, J, w, facet)"},
    {"worst_case1", (PyCFunction)(void (*)(void))py_worst_case1, METH_FASTCALL,
     "worst_case1(model, x0, x1, S00, S01, S10, S11) -> (J, w0, w1, facet)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_robust_fast",
    "The CSTR's worst-case checks row by row in C (see controllers/safety/).", -1, methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__robust_fast(void) { return PyModule_Create(&module); }
