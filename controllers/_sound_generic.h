/*
 * The sound check of controllers.robust (affine_enclosure + SoundCheck.check) for any plant
 * definition, one row at a time. Template text: controllers/sound_codegen.py pastes it after the
 * generated part of a translation unit, which defines
 *
 *   NX, NU, NW                the plant's dimensions (compile-time constants);
 *   N_JAC, N_ISO              sizes of the interval outputs below;
 *   pt_rhs(x, u, w, f)        F(x, u, w) at a point (CasADi's generated C);
 *   pt_jac(x, u, w, Jx, Jw)   dF/dx (NX x NX) and dF/dw (NX x NW) at a point, row-major (CasADi);
 *   iv_jac(lo, hi, ol, oh)    interval (dF/dx, dF/du, dF/dw) over the box [lo, hi] of (x, u, w),
 *                             outputs row-major one after the other (N_JAC entries);
 *   iv_iso(lo, hi, ol, oh)    interval (dF/dw, d(dF/dx)/dx, d(dF/dx)/dw), N_ISO entries
 *                             (plantsim.plants.intervals.IntervalFunction's semantics exactly).
 *
 * Every operation follows the numpy reference (controllers/robust.py: affine_enclosure, the check;
 * plantsim/invariance/enclosures.py: growth_bound, matvec, matmul) in the same order, NaN/inf
 * semantics included (np.minimum/np.maximum propagate NaN, np.fmin does not, argmax takes the
 * first NaN). As in controllers/_robust_fast.c the Taylor remainder of the growth bound is taken
 * at the row's own norm (numpy: the batch's largest; the same for one row, never larger and still
 * a bound otherwise), and a row already rejected skips its remainder (its rho is inf either way).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define TAYLOR_K 10
#define MAX_SQUARINGS 14
#define WIDEN0 0.3
#define NA (NX + 1)
#define N_IN (NX + NU + NW)

static inline double np_min(double x, double y) { return (x != x || y != y) ? NAN : (x < y ? x : y); }
static inline double np_max(double x, double y) { return (x != x || y != y) ? NAN : (x > y ? x : y); }

/* the run-time settings, unpacked from the flat array sc_n_params() long (sound_codegen.py packs
 * it in this order) */
typedef struct {
    double h, scale[NX], reg_lo[NX], reg_hi[NX], pad[NX];
    double w_c[NW], w_r[NW], w_abs[NW], W_lo[NW], W_hi[NW];
    double pad_factor, infl;
    int substeps, tries, widen_failed;
} Cfg;

#define N_PARAMS (1 + 4 * NX + 5 * NW + 5)

int sc_n_params(void) { return N_PARAMS; }
int sc_dims(int which) { return which == 0 ? NX : which == 1 ? NU : which == 2 ? NW : which == 3 ? N_JAC : N_ISO; }

static void unpack(const double *p, Cfg *m) {
    int k = 0;
    m->h = p[k++];
    for (int i = 0; i < NX; i++) m->scale[i] = p[k++];
    for (int i = 0; i < NX; i++) m->reg_lo[i] = p[k++];
    for (int i = 0; i < NX; i++) m->reg_hi[i] = p[k++];
    for (int i = 0; i < NX; i++) m->pad[i] = p[k++];
    for (int j = 0; j < NW; j++) m->w_c[j] = p[k++];
    for (int j = 0; j < NW; j++) m->w_r[j] = p[k++];
    for (int j = 0; j < NW; j++) m->w_abs[j] = p[k++];
    for (int j = 0; j < NW; j++) m->W_lo[j] = p[k++];
    for (int j = 0; j < NW; j++) m->W_hi[j] = p[k++];
    m->pad_factor = p[k++];
    m->infl = p[k++];
    m->substeps = (int)p[k++];
    m->tries = (int)p[k++];
    m->widen_failed = (int)p[k++];
}

/* ---- the model's bounds over a box -------------------------------------------------------- */
/* The interval functions' inputs for the box lo..hi of x, the point u and all of W */
static void box_inputs(const Cfg *m, const double lo[NX], const double hi[NX], const double u[NU],
                       double il[N_IN], double ih[N_IN]) {
    for (int i = 0; i < NX; i++) {
        il[i] = lo[i];
        ih[i] = hi[i];
    }
    for (int i = 0; i < NU; i++) il[NX + i] = ih[NX + i] = u[i];
    for (int i = 0; i < NW; i++) {
        il[NX + NU + i] = m->W_lo[i];
        ih[NX + NU + i] = m->W_hi[i];
    }
}

/* DerivedEnclosureModel.jacobian_bounds with the enclosure's inflation (affine_enclosure's
 * bounds()): jlo, jhi, jabs and |dF/dw| (1 + infl) */
static void bounds(const Cfg *m, const double lo[NX], const double hi[NX], const double u[NU],
                   double jlo[NX][NX], double jhi[NX][NX], double jabs[NX][NX], double jw[NX][NW]) {
    double il[N_IN], ih[N_IN], ol[N_JAC], oh[N_JAC];
    box_inputs(m, lo, hi, u, il, ih);
    iv_jac(il, ih, ol, oh);
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++) {
            double a = ol[i * NX + j], b = oh[i * NX + j];
            jlo[i][j] = a - m->infl * fabs(a);
            jhi[i][j] = b + m->infl * fabs(b);
            jabs[i][j] = np_max(fabs(jlo[i][j]), fabs(jhi[i][j]));
        }
    const int e0 = NX * NX + NX * NU;
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NW; j++) {
            double a = np_max(fabs(ol[e0 + i * NW + j]), fabs(oh[e0 + i * NW + j]));
            jw[i][j] = a * (1.0 + m->infl);
        }
}

/* DerivedSensitivityModel.disturbance_jacobian_spread and .jacobian_variation over a box */
static void second(const Cfg *m, const double lo[NX], const double hi[NX], const double u[NU],
                   double dJw[NX][NW], double Hx[NX][NX][NX], double Hw[NX][NX][NW]) {
    double il[N_IN], ih[N_IN], ol[N_ISO], oh[N_ISO];
    box_inputs(m, lo, hi, u, il, ih);
    iv_iso(il, ih, ol, oh);
    int k = 0;
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NW; j++, k++) {
            double d = oh[k] - ol[k];
            dJw[i][j] = (d != d) ? INFINITY : d;
        }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++)
            for (int l = 0; l < NX; l++, k++) {
                double a = np_max(fabs(ol[k]), fabs(oh[k]));
                Hx[i][j][l] = (a != a) ? INFINITY : a;
            }
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NX; j++)
            for (int l = 0; l < NW; l++, k++) {
                double a = np_max(fabs(ol[k]), fabs(oh[k]));
                Hw[i][j][l] = (a != a) ? INFINITY : a;
            }
}

/* affine_enclosure's aug_rhs: F(x, u, 0) and J_x S + J_w at (x, u, 0) */
static void aug_rhs(const double x[NX], const double S[NX][NW], const double u[NU], double kx[NX],
                    double kS[NX][NW]) {
    double zero[NW], Jx[NX][NX], Jw[NX][NW];
    for (int j = 0; j < NW; j++) zero[j] = 0.0;
    pt_jac(x, u, zero, Jx, Jw);
    pt_rhs(x, u, zero, kx);
    for (int i = 0; i < NX; i++)
        for (int j = 0; j < NW; j++) {
            double acc = Jx[i][0] * S[0][j];
            for (int k = 1; k < NX; k++) acc = acc + Jx[i][k] * S[k][j];
            kS[i][j] = acc + Jw[i][j];
        }
}

/* ---- plantsim.invariance.growth_bound for one row ------------------------------------------ */
static double rem_of(double rh) {
    return pow(rh, TAYLOR_K + 1) / 39916800.0 / (1.0 - rh / (TAYLOR_K + 2)); /* 11! */
}

static void matmul_a(const double A[NA][NA], const double B[NA][NA], double out[NA][NA]) {
    for (int i = 0; i < NA; i++)
        for (int j = 0; j < NA; j++) {
            double acc = A[i][0] * B[0][j];
            for (int k = 1; k < NA; k++) acc = acc + A[i][k] * B[k][j];
            out[i][j] = acc;
        }
}

/* upper bound of exp(L h) r + int_0^h exp(L s) ds d (Metzler L); returns 1 if rejected (norm
 * above 2^MAX_SQUARINGS; out is NaN then) */
static int growth(const Cfg *m, const double L[NX][NX], const double d[NX], const double r[NX],
                  double out[NX]) {
    const double *sc = m->scale;
    const double h = m->h;
    double Ls[NX][NX], ds[NX], vs[NX];
    double rho = 0.0;
    for (int i = 0; i < NX; i++) {
        for (int j = 0; j < NX; j++) Ls[i][j] = L[i][j] * (sc[j] / sc[i]) * h;
        ds[i] = d[i] / sc[i] * h;
        vs[i] = r[i] / sc[i];
    }
    for (int i = 0; i < NX; i++) {
        double s = fabs(Ls[i][0]);
        for (int j = 1; j < NX; j++) s = s + fabs(Ls[i][j]);
        s = s + fabs(ds[i]);
        rho = (i == 0) ? s : np_max(rho, s);
    }
    if (!(rho <= ldexp(1.0, MAX_SQUARINGS))) {
        for (int i = 0; i < NX; i++) out[i] = NAN;
        return 1;
    }
    int sq = rho > 1.0 ? (int)ceil(log2(rho > 1.0 ? rho : 1.0)) : 0;
    if (sq == 0) {
        double total[NX], term[NX], t[NX];
        double aug = 1.0;
        for (int i = 0; i < NX; i++) total[i] = term[i] = vs[i];
        for (int k = 1; k <= TAYLOR_K; k++) {
            for (int i = 0; i < NX; i++) {
                double acc = Ls[i][0] * term[0];
                for (int j = 1; j < NX; j++) acc = acc + Ls[i][j] * term[j];
                t[i] = (acc + ds[i] * aug) / k;
            }
            aug = 0.0;
            for (int i = 0; i < NX; i++) {
                term[i] = t[i];
                total[i] = total[i] + term[i];
            }
        }
        double nv = fabs(vs[0]);
        for (int i = 1; i < NX; i++) nv = np_max(nv, fabs(vs[i]));
        nv = np_max(nv, 1.0);
        double rem = rem_of(rho);
        for (int i = 0; i < NX; i++) out[i] = (total[i] + rem * nv) * sc[i];
        return 0;
    }
    double mm = ldexp(1.0, sq);
    double M[NA][NA], E[NA][NA], term[NA][NA], tmp[NA][NA];
    for (int i = 0; i < NA; i++)
        for (int j = 0; j < NA; j++) {
            M[i][j] = 0.0;
            E[i][j] = term[i][j] = (i == j) ? 1.0 : 0.0;
        }
    for (int i = 0; i < NX; i++) {
        for (int j = 0; j < NX; j++) M[i][j] = Ls[i][j] / mm;
        M[i][NX] = ds[i] / mm;
    }
    for (int k = 1; k <= TAYLOR_K; k++) {
        matmul_a(term, M, tmp);
        for (int i = 0; i < NA; i++)
            for (int j = 0; j < NA; j++) {
                term[i][j] = tmp[i][j] / k;
                E[i][j] = E[i][j] + term[i][j];
            }
    }
    double rem = rem_of(rho / mm);
    for (int i = 0; i < NA; i++)
        for (int j = 0; j < NA; j++) E[i][j] = E[i][j] + rem;
    for (int s = 0; s < sq; s++) {
        matmul_a(E, E, tmp);
        for (int i = 0; i < NA; i++)
            for (int j = 0; j < NA; j++) E[i][j] = tmp[i][j] * (1.0 + 1e-12);
    }
    double v[NA];
    for (int i = 0; i < NX; i++) v[i] = vs[i];
    v[NX] = 1.0;
    for (int i = 0; i < NX; i++) {
        double acc = E[i][0] * v[0];
        for (int j = 1; j < NA; j++) acc = acc + E[i][j] * v[j];
        out[i] = acc * sc[i];
    }
    return 0;
}

/* ---- Dormand-Prince 5(4) of the state and its sensitivity ------------------------------------ */
/* DP_A, DP_B, DP_E: defined by the generated part (the numpy reference's float64 values) */
static void dp_step(const double h, const double u[NU], double xc[NX], double Sc[NX][NW],
                    double kx[7][NX], double kS[7][NX][NW], double err_x[NX],
                    double err_S[NX][NW]) {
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
        aug_rhs(xi, Si, u, kx[s], kS[s]);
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
    aug_rhs(xc, Sc, u, kx[6], kS[6]);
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
static int enclose_row(const Cfg *m, const double x[NX], const double u[NU], double xc[NX],
                       double Sc[NX][NW], double rho[NX]) {
    const double h = m->h;
    const double *w_abs = m->w_abs, *w_r = m->w_r;
    double kx[7][NX], kS[7][NX][NW];
    int ok = 1;
    for (int i = 0; i < NX; i++) {
        xc[i] = x[i];
        rho[i] = 0.0;
        for (int j = 0; j < NW; j++) Sc[i][j] = 0.0;
    }
    aug_rhs(xc, Sc, u, kx[0], kS[0]);
    for (int sub = 0; sub < m->substeps; sub++) {
        double rho_new[NX];
        for (int i = 0; i < NX; i++) rho_new[i] = 0.0;
        if (ok) {
            double s_k[NX], e_lo[NX], e_hi[NX], b_lo[NX], b_hi[NX];
            double jlo[NX][NX], jhi[NX][NX], jabs[NX][NX], jw[NX][NW];
            /* (1) every state at t_k */
            for (int i = 0; i < NX; i++) {
                double acc = fabs(Sc[i][0]) * w_abs[0];
                for (int j = 1; j < NW; j++) acc = acc + fabs(Sc[i][j]) * w_abs[j];
                s_k[i] = acc;
                e_lo[i] = xc[i] - s_k[i] - rho[i];
                e_hi[i] = xc[i] + s_k[i] + rho[i];
                /* (2) the a-priori box over the substep */
                double step = h * kx[0][i];
                b_lo[i] = np_min(e_lo[i], e_lo[i] + step);
                b_hi[i] = np_max(e_hi[i], e_hi[i] + step);
                double wid = b_hi[i] - b_lo[i] + 1e-6 * m->scale[i];
                b_lo[i] = b_lo[i] - WIDEN0 * wid;
                b_hi[i] = b_hi[i] + WIDEN0 * wid;
            }
            int accepted = 0;
            for (int t = 0; t < m->tries; t++) {
                double mid[NX], rb[NX], fc[NX], p_lo[NX], p_hi[NX];
                int inside[NX];
                bounds(m, b_lo, b_hi, u, jlo, jhi, jabs, jw);
                for (int i = 0; i < NX; i++) {
                    rb[i] = 0.5 * (b_hi[i] - b_lo[i]);
                    mid[i] = 0.5 * (b_lo[i] + b_hi[i]);
                }
                pt_rhs(mid, u, m->w_c, fc);
                int all = 1;
                for (int i = 0; i < NX; i++) {
                    double s1 = jabs[i][0] * rb[0];
                    for (int j = 1; j < NX; j++) s1 = s1 + jabs[i][j] * rb[j];
                    double s2 = jw[i][0] * w_r[0];
                    for (int j = 1; j < NW; j++) s2 = s2 + jw[i][j] * w_r[j];
                    double spread = s1 + s2;
                    p_lo[i] = e_lo[i] + h * np_min(fc[i] - spread, 0.0);
                    p_hi[i] = e_hi[i] + h * np_max(fc[i] + spread, 0.0);
                    inside[i] = (p_lo[i] >= b_lo[i]) && (p_hi[i] <= b_hi[i]);
                    if (!inside[i]) all = 0;
                }
                if (all) {
                    accepted = 1;
                    break; /* the bounds above are those of the final box */
                }
                for (int i = 0; i < NX; i++) {
                    if (m->widen_failed && inside[i]) continue;
                    double nlo = np_min(b_lo[i], p_lo[i]), nhi = np_max(b_hi[i], p_hi[i]);
                    double w2 = nhi - nlo;
                    b_lo[i] = nlo - 0.5 * w2;
                    b_hi[i] = nhi + 0.5 * w2;
                }
            }
            if (!accepted) bounds(m, b_lo, b_hi, u, jlo, jhi, jabs, jw);
            ok = accepted;
            for (int i = 0; i < NX; i++)
                if (!((b_lo[i] >= m->reg_lo[i]) && (b_hi[i] <= m->reg_hi[i]))) ok = 0;
            /* (3) Metzler L, the spread of dF/dw and the variation of J_x over the box x W */
            double Lm[NX][NX], dJw[NX][NW], Hx[NX][NX][NX], Hw[NX][NX][NW];
            double sigma[NX], dvec[NX], jwa[NX], dJ[NX][NX];
            for (int i = 0; i < NX; i++)
                for (int j = 0; j < NX; j++) Lm[i][j] = (i == j) ? jhi[i][j] : jabs[i][j];
            second(m, b_lo, b_hi, u, dJw, Hx, Hw);
            /* (4) sup over the substep of |Sigma(s) w| and |e(s)| */
            for (int i = 0; i < NX; i++) {
                double acc = jw[i][0] * w_abs[0];
                for (int j = 1; j < NW; j++) acc = acc + jw[i][j] * w_abs[j];
                jwa[i] = acc;
            }
            int big1 = growth(m, jabs, jwa, s_k, sigma);
            /* (5) |J - J_0| <= min(J_hi - J_lo, (Hx sigma + Hw |w|max) / 2) and the remainder */
            for (int i = 0; i < NX; i++)
                for (int j = 0; j < NX; j++) {
                    double a1 = Hx[i][j][0] * sigma[0];
                    for (int k = 1; k < NX; k++) a1 = a1 + Hx[i][j][k] * sigma[k];
                    double a2 = Hw[i][j][0] * w_abs[0];
                    for (int k = 1; k < NW; k++) a2 = a2 + Hw[i][j][k] * w_abs[k];
                    double var = 0.5 * (a1 + a2);
                    dJ[i][j] = fmin(jhi[i][j] - jlo[i][j], var); /* a NaN falls back to the width */
                }
            for (int i = 0; i < NX; i++) {
                double a1 = dJ[i][0] * sigma[0];
                for (int k = 1; k < NX; k++) a1 = a1 + dJ[i][k] * sigma[k];
                double a2 = dJw[i][0] * w_abs[0];
                for (int k = 1; k < NW; k++) a2 = a2 + dJw[i][k] * w_abs[k];
                dvec[i] = a1 + a2;
            }
            int big2 = growth(m, Lm, dvec, rho, rho_new);
            if (big1 || big2) ok = 0;
        }
        /* (6) centre and sensitivity: one DP5 step of the augmented system */
        double err_x[NX], err_S[NX][NW];
        dp_step(h, u, xc, Sc, kx, kS, err_x, err_S);
        memcpy(kx[0], kx[6], sizeof kx[0]);
        memcpy(kS[0], kS[6], sizeof kS[0]);
        for (int i = 0; i < NX; i++) {
            double acc = fabs(err_S[i][0]) * w_abs[0];
            for (int j = 1; j < NW; j++) acc = acc + fabs(err_S[i][j]) * w_abs[j];
            rho[i] = rho_new[i] + m->pad_factor * (fabs(err_x[i]) + acc) + m->pad[i];
            if (!(isfinite(rho[i]) && isfinite(xc[i]))) ok = 0;
            for (int j = 0; j < NW; j++)
                if (!isfinite(Sc[i][j])) ok = 0;
        }
    }
    if (!ok)
        for (int i = 0; i < NX; i++) rho[i] = INFINITY;
    return ok;
}

/* the closed form of _AffineWorstCase with extra: J = max_i vals_i (first NaN wins, as
 * np.argmax), the vertex w of the maximizing facet */
static double closed_row(const Cfg *m, int c, const double *A, const double *b, const double xn[NX],
                         const double S[NX][NW], const double *extra, double w[NW]) {
    double best = 0.0, G[NW], Gbest[NW];
    for (int j = 0; j < NW; j++) Gbest[j] = 0.0;
    for (int i = 0; i < c; i++) {
        const double *a = A + (size_t)i * NX;
        for (int j = 0; j < NW; j++) {
            double acc = a[0] * S[0][j];
            for (int k = 1; k < NX; k++) acc = acc + a[k] * S[k][j];
            G[j] = acc;
        }
        double v = a[0] * xn[0];
        for (int k = 1; k < NX; k++) v = v + a[k] * xn[k];
        v = v - b[i];
        double g1 = G[0] * m->w_c[0], g2 = fabs(G[0]) * m->w_r[0];
        for (int j = 1; j < NW; j++) {
            g1 = g1 + G[j] * m->w_c[j];
            g2 = g2 + fabs(G[j]) * m->w_r[j];
        }
        v = v + g1;
        v = v + g2;
        v = v + extra[i];
        if (i == 0 || v > best || (v != v)) {
            best = v;
            for (int j = 0; j < NW; j++) Gbest[j] = G[j];
            if (v != v) break;
        }
    }
    for (int j = 0; j < NW; j++) w[j] = m->w_c[j] + (Gbest[j] >= 0.0 ? m->w_r[j] : -m->w_r[j]);
    return best;
}

/* ---- entry points (ctypes) ------------------------------------------------------------------ */
/* enclosure: x (n, NX), u (n, NU) -> x_c (n, NX), S_c (n, NX, NW), rho (n, NX), valid (n,) */
void sc_enclosure(const double *params, long n, const double *x, const double *u, double *xc,
                  double *Sc, double *rho, uint8_t *valid) {
    Cfg m;
    unpack(params, &m);
    for (long r = 0; r < n; r++)
        valid[r] = (uint8_t)enclose_row(&m, x + r * NX, u + r * NU, xc + r * NX,
                                        (double (*)[NW])(Sc + r * NX * NW), rho + r * NX);
}

/* SoundCheck.check: margin (n,), x_pred (n, NX), w_worst (n, NW), valid (n,); facets A (c, NX),
 * b (c,), scaled, c >= 1 */
void sc_check(const double *params, int c, const double *A, const double *b, long n,
              const double *x, const double *u, double *margin, double *x_pred, double *w_worst,
              uint8_t *valid) {
    Cfg m;
    unpack(params, &m);
    double extra[c];
    for (long r = 0; r < n; r++) {
        double xc[NX], Sc[NX][NW], rho[NX], w[NW];
        int ok = enclose_row(&m, x + r * NX, u + r * NU, xc, Sc, rho);
        for (int i = 0; i < c; i++) {
            if (ok) {
                double acc = rho[0] * fabs(A[(size_t)i * NX]);
                for (int k = 1; k < NX; k++) acc = acc + rho[k] * fabs(A[(size_t)i * NX + k]);
                extra[i] = acc;
            } else {
                extra[i] = 0.0;
            }
        }
        double J = closed_row(&m, c, A, b, xc, (const double (*)[NW])Sc, extra, w);
        margin[r] = ok ? -J : -INFINITY;
        int inside = 1;
        double *xp = x_pred + r * NX;
        for (int i = 0; i < NX; i++) {
            double acc = Sc[i][0] * w[0];
            for (int j = 1; j < NW; j++) acc = acc + Sc[i][j] * w[j];
            xp[i] = xc[i] + acc;
            if (!((xp[i] >= m.reg_lo[i]) && (xp[i] <= m.reg_hi[i]))) inside = 0;
        }
        if (!ok && !inside)
            for (int i = 0; i < NX; i++) xp[i] = NAN;
        for (int j = 0; j < NW; j++) w_worst[r * NW + j] = w[j];
        valid[r] = (uint8_t)ok;
    }
}

/* the interval functions over n boxes: lo, hi (n, N_IN) -> out_lo, out_hi (n, N_JAC / N_ISO) */
void sc_iv_jac(long n, const double *lo, const double *hi, double *out_lo, double *out_hi) {
    for (long r = 0; r < n; r++) iv_jac(lo + r * N_IN, hi + r * N_IN, out_lo + r * N_JAC, out_hi + r * N_JAC);
}

void sc_iv_iso(long n, const double *lo, const double *hi, double *out_lo, double *out_hi) {
    for (long r = 0; r < n; r++) iv_iso(lo + r * N_IN, hi + r * N_IN, out_lo + r * N_ISO, out_hi + r * N_ISO);
}
