/*
 * controllers/_mlp_kernels.h: the numeric core of controllers._mlp_fast, written once and compiled
 * once per instruction-set path (controllers/_mlp_generic.c, _mlp_avx2.c, _mlp_avx512.c).
 *
 * Each net is done in one sweep: output tiles of TR rows x TV vectors are kept in registers while
 * the product accumulates, and the bias, tanh or tanh' is applied to the tile before it is stored,
 * so the activations are written once and read once per use. Each net is computed alone, in the
 * same order whatever the number of nets, so S agents trained together equal the same agents
 * trained apart, bit for bit, on one path (tests/controllers/test_batched_ppo.py).
 *
 * The including file defines, before it includes this header:
 *   VW        floats per vector (the path's register width: 16, 8 or 4);
 *   TR, TV    the tile: TR rows x TV vectors of accumulators, TR x TV + TV + 1 registers at most
 *             the path's register count (32 zmm, 16 ymm, 16 xmm);
 *   MLP_NAME(f)  the exported name of entry f (its path's suffix);
 *   MLP_RCP14 (optional) 1/q in tanh from AVX-512's 14-bit estimate and one Newton step;
 *   KEEP(v)   (optional) an empty asm that keeps a loaded vector in its register, so the compiler
 *             does not fold the load into every multiply-add that uses it (TR loads instead of one).
 *
 * Arithmetic: float32 throughout, sums in a fixed order for a given path (by input index, then by
 * row); tanh is a rational approximation within 2.8e-7 of the exact value (see vtanh). Paths
 * differ from each other and from torch by rounding (vector width, fused multiply-add), not more.
 */
#ifndef VW
#error "define VW, TR, TV and MLP_NAME before including _mlp_kernels.h"
#endif
#include <stddef.h>
#include <stdint.h>
#include "_mlp_plan.h"

#ifndef KEEP
#define KEEP(v) ((void)0)
#endif

typedef float vf __attribute__((vector_size(4 * VW)));
typedef float vfu __attribute__((vector_size(4 * VW), aligned(4)));
typedef int32_t vi __attribute__((vector_size(4 * VW)));

#define LOAD(p) (*(const vfu *)(p))
#define STORE(p, v) (*(vfu *)(p) = (v))

static inline vf splat(float s) {
    vf v = {0};
    return v + s;
}

static inline vf select_v(vi m, vf a, vf b) { return (vf)((m & (vi)a) | (~m & (vi)b)); }

/* tanh as a rational function of x: x P(x^2) / Q(x^2), degrees 13 and 6, on |x| <= 7.9053 (beyond
 * it tanh is 1 to float32 rounding). The minimax coefficients are those of Eigen's float tanh
 * (Eigen/src/Core/MathFunctionsImpl.h, generic_fast_tanh_float); measured here against double
 * tanh on 3.2e7 points in [-10, 10]: at most 2.8e-7 absolute and relative error. */
static inline vf vtanh(vf x) {
    const float c = 7.90531110763549805f;
    x = select_v(x > c, splat(c), x);
    x = select_v(x < -c, splat(-c), x);
    vf x2 = x * x;
    vf p = splat(-2.76076847742355e-16f);
    p = p * x2 + 2.00018790482477e-13f;
    p = p * x2 - 8.60467152213735e-11f;
    p = p * x2 + 5.12229709037114e-08f;
    p = p * x2 + 1.48572235717979e-05f;
    p = p * x2 + 6.37261928875436e-04f;
    p = p * x2 + 4.89352455891786e-03f;
    vf q = splat(1.19825839466702e-06f);
    q = q * x2 + 1.18534705686654e-04f;
    q = q * x2 + 2.26843463243900e-03f;
    q = q * x2 + 4.89352518554385e-03f;
#ifdef MLP_RCP14
    /* 1/q from the 14-bit estimate and one Newton step (about 2^-28 relative: float32's
     * rounding), instead of a division that costs as much as the rest of the tanh */
    vf r = (vf)_mm512_rcp14_ps((__m512)q);
    r = r * (2.0f - q * r);
    return x * p * r;
#else
    return x * p / q;
#endif
}

enum { EPI_TANH = 1, EPI_DTANH = 2 }; /* what a tile applies before it is stored */

/* C[r, c0:c0+VW nv] = epi(bias + sum_k A[r, k] B[k, c0:c0+VW nv]) for r < nr (<= TR rows).
 * EPI_DTANH multiplies by (1 - aux[r, c]^2) (aux laid out as C). */
static inline __attribute__((always_inline)) void nn_tile(
    const int nr, const int nv, float *C, int ldc, const float *A, int lda, const float *B,
    int ldb, int K, const float *bias, int epi, const float *aux) {
    vf acc[TR][TV];
#pragma GCC unroll 6
    for (int r = 0; r < TR; r++)
#pragma GCC unroll 4
        for (int v = 0; v < TV; v++)
            if (r < nr && v < nv) acc[r][v] = bias ? LOAD(bias + VW * v) : splat(0.0f);
    for (int k = 0; k < K; k++) {
        vf w[TV];
#pragma GCC unroll 4
        for (int v = 0; v < TV; v++)
            if (v < nv) {
                w[v] = LOAD(B + (ptrdiff_t)k * ldb + VW * v);
                KEEP(w[v]);
            }
#pragma GCC unroll 6
        for (int r = 0; r < TR; r++) {
            if (r < nr) {
                const float a = A[(ptrdiff_t)r * lda + k];
#pragma GCC unroll 4
                for (int v = 0; v < TV; v++)
                    if (v < nv) acc[r][v] += a * w[v];
            }
        }
    }
#pragma GCC unroll 6
    for (int r = 0; r < TR; r++)
#pragma GCC unroll 4
        for (int v = 0; v < TV; v++)
            if (r < nr && v < nv) {
                vf y = acc[r][v];
                if (epi == EPI_TANH) {
                    y = vtanh(y);
                } else if (epi == EPI_DTANH) {
                    vf h = LOAD(aux + (ptrdiff_t)r * ldc + VW * v);
                    y = y * (1.0f - h * h);
                }
                STORE(C + (ptrdiff_t)r * ldc + VW * v, y);
            }
}

/* one tile with its shape as constants (so the accumulators stay in registers) */
#define NN_TILE(NR, NV) nn_tile(NR, NV, Ct, cols, At, K, B + c0, cols, K, bc, epi, xt)
#define NN_ROWS(NR)                                                                           \
    switch (nv) {                                                                             \
    case 4: NN_TILE(NR, 4); break;                                                            \
    case 3: NN_TILE(NR, 3); break;                                                            \
    case 2: NN_TILE(NR, 2); break;                                                            \
    default: NN_TILE(NR, 1); break;                                                           \
    }

/* C (rows x cols) = epi(bias + A (rows x K) B (K x cols)), all row-major, cols % VW == 0 */
static void nn(float *C, const float *A, const float *B, int rows, int K, int cols,
               const float *bias, int epi, const float *aux) {
    for (int r0 = 0; r0 < rows; r0 += TR) {
        const int nr = rows - r0 < TR ? rows - r0 : TR;
        for (int c0 = 0; c0 < cols; c0 += VW * TV) {
            const int nv = (cols - c0) / VW < TV ? (cols - c0) / VW : TV;
            const float *bc = bias ? bias + c0 : NULL;
            if (nr == TR) {
                float *Ct = C + (ptrdiff_t)r0 * cols + c0;
                const float *At = A + (ptrdiff_t)r0 * K;
                const float *xt = aux ? aux + (ptrdiff_t)r0 * cols + c0 : NULL;
                NN_ROWS(TR)
            } else {
                for (int r = r0; r < rows; r++) {
                    float *Ct = C + (ptrdiff_t)r * cols + c0;
                    const float *At = A + (ptrdiff_t)r * K;
                    const float *xt = aux ? aux + (ptrdiff_t)r * cols + c0 : NULL;
                    NN_ROWS(1)
                }
            }
        }
    }
}

/* C[r, :VW nv] (+)= sum_{b < rows} A[b sab + r sar] G[b, :VW nv] for r < nr: one tile of a product
 * with the first factor transposed (a sum over the batch, as in dL/dW = h^T g) */
static inline __attribute__((always_inline)) void tn_tile(const int nr, const int nv, float *C,
                                                          int ldc, const float *A, int sab,
                                                          int sar, const float *G, int ldg,
                                                          int rows, int accumulate) {
    vf acc[TR][TV];
#pragma GCC unroll 6
    for (int r = 0; r < TR; r++)
#pragma GCC unroll 4
        for (int v = 0; v < TV; v++)
            if (r < nr && v < nv)
                acc[r][v] = accumulate ? LOAD(C + (ptrdiff_t)r * ldc + VW * v) : splat(0.0f);
    for (int b = 0; b < rows; b++) {
        vf g[TV];
#pragma GCC unroll 4
        for (int v = 0; v < TV; v++)
            if (v < nv) {
                g[v] = LOAD(G + (ptrdiff_t)b * ldg + VW * v);
                KEEP(g[v]);
            }
#pragma GCC unroll 6
        for (int r = 0; r < TR; r++) {
            if (r < nr) {
                const float a = A[(ptrdiff_t)b * sab + (ptrdiff_t)r * sar];
#pragma GCC unroll 4
                for (int v = 0; v < TV; v++)
                    if (v < nv) acc[r][v] += a * g[v];
            }
        }
    }
#pragma GCC unroll 6
    for (int r = 0; r < TR; r++)
#pragma GCC unroll 4
        for (int v = 0; v < TV; v++)
            if (r < nr && v < nv) STORE(C + (ptrdiff_t)r * ldc + VW * v, acc[r][v]);
}

#define TN_TILE(NR, NV) tn_tile(NR, NV, Ct, J, At, sab, sar, Gt, J, nb, b0 > 0)
#define TN_COLS(NR)                                                                           \
    switch (nv) {                                                                             \
    case 4: TN_TILE(NR, 4); break;                                                            \
    case 3: TN_TILE(NR, 3); break;                                                            \
    case 2: TN_TILE(NR, 2); break;                                                            \
    default: TN_TILE(NR, 1); break;                                                           \
    }
#define TN_CHUNK 32 /* batch rows per pass: the chunk of A and G stays in L1 over all tiles */

/* C (I x J) = sum_b A[b, i] G[b, :], A's element (b, i) at A[b sab + i sar], G (rows x J) */
static void tn(float *C, const float *A, int sab, int sar, const float *G, int rows, int I,
               int J) {
    for (int b0 = 0; b0 < rows; b0 += TN_CHUNK) {
        const int nb = rows - b0 < TN_CHUNK ? rows - b0 : TN_CHUNK;
        for (int i0 = 0; i0 < I; i0 += TR) {
            const int nr = I - i0 < TR ? I - i0 : TR;
            const float *At = A + (ptrdiff_t)b0 * sab + (ptrdiff_t)i0 * sar;
            for (int c0 = 0; c0 < J; c0 += VW * TV) {
                const int nv = (J - c0) / VW < TV ? (J - c0) / VW : TV;
                float *Ct = C + (ptrdiff_t)i0 * J + c0;
                const float *Gt = G + (ptrdiff_t)b0 * J + c0;
                switch (nr) {
                case 6: TN_COLS(6) break;
                case 5: TN_COLS(5) break;
                case 4: TN_COLS(4) break;
                case 3: TN_COLS(3) break;
                case 2: TN_COLS(2) break;
                default: TN_COLS(1) break;
                }
            }
        }
    }
}

/* s[:] = sum_b G[b, :] (G is rows x J), four partial sums per column vector */
static void colsum(float *s, const float *G, int rows, int J) {
    for (int c = 0; c < J; c += VW) {
        vf acc[4] = {splat(0.0f), splat(0.0f), splat(0.0f), splat(0.0f)};
        int b = 0;
        for (; b + 4 <= rows; b += 4)
            for (int q = 0; q < 4; q++) acc[q] += LOAD(G + (ptrdiff_t)(b + q) * J + c);
        for (; b < rows; b++) acc[0] += LOAD(G + (ptrdiff_t)b * J + c);
        STORE(s + c, (acc[0] + acc[1]) + (acc[2] + acc[3]));
    }
}

static float dot(const float *a, const float *b, int n) {
    vf acc = splat(0.0f);
    for (int j = 0; j < n; j += VW) acc += LOAD(a + j) * LOAD(b + j);
    float s = 0.0f;
    for (int l = 0; l < VW; l++) s += acc[l];
    return s;
}

MLP_API void MLP_NAME(forward_net)(const MlpPlan *p, int s) {
    const int B = p->B, L = p->L;
    const float *in = p->x + (ptrdiff_t)s * B * p->n[0];
    int K = p->n[0];
    for (int k = 0; k < L; k++) {
        const int H = p->n[k + 1];
        float *h = p->h[k] + (ptrdiff_t)s * B * H;
        nn(h, in, p->W[k] + (ptrdiff_t)s * K * H, B, K, H, p->b[k] + (ptrdiff_t)s * H,
           EPI_TANH, NULL);
        in = h;
        K = H;
    }
    const float *Wh = p->Wh + (ptrdiff_t)s * p->n_u * K, *bh = p->bh + (ptrdiff_t)s * p->n_u;
    float *out = p->out + (ptrdiff_t)s * p->n_u * B;
    for (int u = 0; u < p->n_u; u++)
        for (int r = 0; r < B; r++)
            out[(ptrdiff_t)u * B + r] = bh[u] + dot(Wh + (ptrdiff_t)u * K, in + (ptrdiff_t)r * K, K);
}

MLP_API void MLP_NAME(backward_net)(const MlpPlan *p, int s) {
    const int B = p->B, L = p->L, n_u = p->n_u, HL = p->n[L];
    const float *gT = p->gT + (ptrdiff_t)s * n_u * B;
    const float *hL = p->h[L - 1] + (ptrdiff_t)s * B * HL;
    const float *Wh = p->Wh + (ptrdiff_t)s * n_u * HL;
    float *gWh = p->gWh + (ptrdiff_t)s * n_u * HL, *gbh = p->gbh + (ptrdiff_t)s * n_u;
    /* the heads: gWh[u] = sum_b gT[u, b] hL[b]; gbh[u] = sum_b gT[u, b] */
    for (int u = 0; u < n_u; u++) {
        const float *gu = gT + (ptrdiff_t)u * B;
        float sb = 0.0f;
        for (int r = 0; r < B; r++) sb += gu[r];
        gbh[u] = sb;
    }
    tn(gWh, gT, 1, B, hL, B, n_u, HL); /* gT^T's element (b, u) is gT[u B + b] */
    /* dL/d(pre-activation of the last hidden layer) = (sum_u gT[u, b] Wh[u]) (1 - hL^2) */
    float *g = p->g[L - 1] + (ptrdiff_t)s * B * HL;
    for (int r = 0; r < B; r++)
        for (int c = 0; c < HL; c += VW) {
            vf acc = splat(0.0f);
            for (int u = 0; u < n_u; u++)
                acc += gT[(ptrdiff_t)u * B + r] * LOAD(Wh + (ptrdiff_t)u * HL + c);
            vf h = LOAD(hL + (ptrdiff_t)r * HL + c);
            STORE(g + (ptrdiff_t)r * HL + c, acc * (1.0f - h * h));
        }
    for (int k = L - 1; k >= 0; k--) {
        const int I = p->n[k], J = p->n[k + 1];
        const float *in = k ? p->h[k - 1] + (ptrdiff_t)s * B * I : p->x + (ptrdiff_t)s * B * I;
        const float *gk = p->g[k] + (ptrdiff_t)s * B * J;
        tn(p->gW[k] + (ptrdiff_t)s * I * J, in, I, 1, gk, B, I, J);
        colsum(p->gb[k] + (ptrdiff_t)s * J, gk, B, J);
        if (k) {
            /* g_{k-1} = (g_k W_k^T) (1 - h_{k-1}^2): a row-major product with W_k transposed */
            const float *W = p->W[k] + (ptrdiff_t)s * I * J;
            for (int i = 0; i < I; i++)
                for (int j = 0; j < J; j++) p->WT[(ptrdiff_t)j * I + i] = W[(ptrdiff_t)i * J + j];
            nn(p->g[k - 1] + (ptrdiff_t)s * B * I, gk, p->WT, B, J, I, NULL, EPI_DTANH, in);
        }
    }
}
