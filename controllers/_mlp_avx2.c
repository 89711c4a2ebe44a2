/*
 * controllers._mlp_fast's AVX2 path (x86-64 with AVX2 and FMA: most x86 CPUs since 2013-2015):
 * the kernels of _mlp_kernels.h compiled for that target whatever the build's default target is,
 * chosen at run time only where the CPU reports both (controllers/_mlp_fast.c). 8-float vectors,
 * tiles of 6 rows x 2 vectors: 12 accumulators + 2 loaded vectors + 1 broadcast, 15 of the 16 ymm
 * registers (the 6 x 4 tiles of the AVX-512 path would spill here).
 */
#if defined(__x86_64__) || defined(_M_X64)
#if defined(__clang__)
#pragma clang attribute push(__attribute__((target("avx2,fma"))), apply_to = function)
#elif defined(__GNUC__)
#pragma GCC target("avx2,fma")
#endif
#define VW 8
#define TR 6
#define TV 2
#define MLP_API
#define MLP_NAME(f) mlp_##f##_avx2
#define KEEP(v) __asm__("" : "+x"(v))
#include "_mlp_kernels.h"
#if defined(__clang__)
#pragma clang attribute pop
#endif
#else
typedef int mlp_avx2_not_x86; /* nothing to build off x86-64 (ISO C wants a declaration) */
#endif
