/*
 * controllers._mlp_fast's AVX-512 path (x86-64 with AVX-512F): the kernels of _mlp_kernels.h
 * compiled for that target whatever the build's default target is, chosen at run time only where
 * the CPU reports it (controllers/_mlp_fast.c). 16-float vectors, tiles of 6 rows x 4 vectors
 * (24 accumulators + 4 loaded vectors + 1 broadcast: 29 of the 32 zmm registers); tanh's 1/q
 * from the 14-bit reciprocal estimate and one Newton step.
 */
#if defined(__x86_64__) || defined(_M_X64)
#if defined(__clang__)
#pragma clang attribute push(__attribute__((target("avx512f,avx2,fma"))), apply_to = function)
#elif defined(__GNUC__)
#pragma GCC target("avx512f,avx2,fma")
#endif
#include <immintrin.h>
#define VW 16
#define TR 6
#define TV 4
#define MLP_API
#define MLP_NAME(f) mlp_##f##_avx512
#define MLP_RCP14 1
#define KEEP(v) __asm__("" : "+v"(v))
#include "_mlp_kernels.h"
#if defined(__clang__)
#pragma clang attribute pop
#endif
#else
typedef int mlp_avx512_not_x86; /* nothing to build off x86-64 (ISO C wants a declaration) */
#endif
