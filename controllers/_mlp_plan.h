/*
 * controllers/_mlp_plan.h: what controllers._mlp_fast's kernels work on, shared by the module
 * (controllers/_mlp_fast.c) and the per-path kernels (controllers/_mlp_kernels.h).
 *
 * Layout (what the Python side hands over, all C-contiguous float32, net s at offset s * size):
 *   x (nets, B, n_0); W_k (nets, n_k, n_{k+1}); b_k (nets, 1, n_{k+1}); Wh (nets, n_u, n_L);
 *   bh (nets, n_u, 1); h_k (nets, B, n_{k+1}); out (nets, n_u, B); gT (nets, n_u, B); the
 *   gradients gW_k, gb_k, gWh, gbh in the parameters' layouts; scratch g_k (nets, B, n_{k+1}).
 * Hidden sizes n_1..n_L must be multiples of MLP_WIDTH (the widest path's vector); n_0 and n_u
 * are free.
 */
#ifndef PLANTSIM_MLP_PLAN_H
#define PLANTSIM_MLP_PLAN_H

#define MAXL 8        /* hidden layers */
#define MLP_WIDTH 16  /* hidden sizes are multiples of this (every path's vector width divides it) */

typedef struct MlpPlan MlpPlan;
typedef void (*mlp_net_fn)(const MlpPlan *p, int s);

struct MlpPlan {
    int L, n_u, nets, B;
    int n[MAXL + 1];
    float *x, *W[MAXL], *b[MAXL], *Wh, *bh, *h[MAXL], *out;
    float *gT, *gW[MAXL], *gb[MAXL], *gWh, *gbh, *g[MAXL];
    float *WT; /* scratch: one layer's weights transposed */
    const char *path; /* the instruction-set path the entries below were compiled for */
    mlp_net_fn forward_net, backward_net;
};

/* the entries of each path (defined in controllers/_mlp_<path>.c where that path is compiled) */
void mlp_forward_net_generic(const MlpPlan *p, int s);
void mlp_backward_net_generic(const MlpPlan *p, int s);
#if defined(__x86_64__) || defined(_M_X64)
#define MLP_X86 1
void mlp_forward_net_avx2(const MlpPlan *p, int s);
void mlp_backward_net_avx2(const MlpPlan *p, int s);
void mlp_forward_net_avx512(const MlpPlan *p, int s);
void mlp_backward_net_avx512(const MlpPlan *p, int s);
#endif

#endif
