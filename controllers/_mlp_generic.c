/*
 * controllers._mlp_fast's portable path: the kernels of _mlp_kernels.h at the compiler's default
 * target (SSE2 on x86-64, NEON on aarch64, scalar code elsewhere), 4-float vectors, tiles of
 * 6 rows x 2 vectors (12 accumulators + 2 loaded vectors + 1 broadcast: 15 of 16 registers).
 * Always built; the path of last resort, and the reference the other paths are tested against.
 */
#define VW 4
#define TR 6
#define TV 2
#define MLP_API
#define MLP_NAME(f) mlp_##f##_generic
#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
#define KEEP(v) __asm__("" : "+x"(v))
#elif defined(__GNUC__) && defined(__aarch64__)
#define KEEP(v) __asm__("" : "+w"(v))
#endif
#include "_mlp_kernels.h"
