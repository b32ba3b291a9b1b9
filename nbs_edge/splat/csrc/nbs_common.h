/* Constants and helpers shared by the kernel's translation units (raster.c, project.c, sh.c, binning.c).
 * gsplat's conventions; the Python side checks the exported values (kernel.py, KernelConstants). */
#ifndef NBS_COMMON_H
#define NBS_COMMON_H

#include <stdint.h>
#include <stdlib.h>

#define TILE 16
#define TPIX (TILE * TILE)
#define ALPHA_MAX 0.99f
#define ALPHA_MIN (1.0f / 255.0f)
#define T_STOP 1e-4f

/* Hot functions get an AVX-512 and an AVX2 clone chosen at load time (ifunc); the default clone keeps
 * the portable baseline (x86-64-v2 with the package's flags). nbs_raster_simd_level() says which one runs;
 * -DNBS_PORTABLE builds the portable path only (tests, AddressSanitizer). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) && !defined(NBS_PORTABLE)
#define NBS_CLONES 1
#define HOT_CLONES __attribute__((target_clones("arch=x86-64-v4", "avx2", "default")))
#else
#define NBS_CLONES 0
#define HOT_CLONES
#endif

/* Helpers of HOT_CLONES functions must be inlined into them to get the clone's instruction set. */
#if defined(__GNUC__)
#define NBS_INLINE static inline __attribute__((always_inline))
#else
#define NBS_INLINE static inline
#endif

#ifdef _OPENMP
#include <omp.h>
#define NBS_THREADS(n) num_threads((n) > 0 ? (n) : 1)
#else
#define NBS_THREADS(n)
#endif

/* Fixed blocks for reductions over Gaussians (camera gradients): partial sums per block, added in block
 * order, so the result does not depend on the thread count. */
#define NBS_REDUCE_BLOCK 512

/* 64-byte aligned block (C11 aligned_alloc wants the size to be a multiple of the alignment); free() it. */
static inline void *nbs_aligned_alloc(size_t size) { return aligned_alloc(64, (size + 63) & ~(size_t)63); }

#endif
