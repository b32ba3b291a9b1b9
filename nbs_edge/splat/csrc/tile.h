/* Per-tile helpers shared by the compositing (raster.c, composite_rows.c) and the Gram mode (gram.c): the
 * scene arguments, one Gaussian's screen-space parameters, the exp used everywhere, and each Gaussian's
 * reach (the rows of a tile where its alpha can reach 1/255). */
#ifndef NBS_TILE_H
#define NBS_TILE_H

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nbs_common.h"

#define ROW_FIXED 6
#define GRAM_ROW 50 /* 21 + 28 + 1, layout at nbs_raster_gram (gram.c) */

/* exp(x), Cephes-style polynomial, ~1 ulp, vectorisable (no libm call).  Inputs are clamped to
 * [-40, 40]: exp(-40) ~ 4e-18 is far below the 1/255 alpha cut-off, and staying clear of denormals
 * keeps the arithmetic fast (denormal operands cost ~100 cycles each). */
NBS_INLINE float fast_expf(float x) {
    x = x < -40.0f ? -40.0f : x;
    x = x > 40.0f ? 40.0f : x;
    /* round to nearest with the 1.5 * 2^23 trick (vectorises everywhere, unlike floorf) */
    float n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;
    float r = x - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    float y = 1.9875691500e-4f;
    y = y * r + 1.3981999507e-3f;
    y = y * r + 8.3334519073e-3f;
    y = y * r + 4.1665795894e-2f;
    y = y * r + 1.6666665459e-1f;
    y = y * r + 5.0000001201e-1f;
    y = y * (r * r) + r + 1.0f;
    union {
        int32_t i;
        float f;
    } scale;
    scale.i = ((int32_t)n + 127) << 23;
    return y * scale.f;
}

typedef struct {
    int width, height, tiles_x, tiles_y, D;
    const int32_t *tile_offsets, *isect_gauss;
    const float *means2d, *conics, *opacities, *features;
} Scene;

typedef struct {
    float mx, my, a, b, c, o;
    const float *f;
} Splat;

NBS_INLINE Splat load_splat(const Scene *s, int32_t g) {
    Splat p;
    p.mx = s->means2d[2 * (int64_t)g];
    p.my = s->means2d[2 * (int64_t)g + 1];
    p.a = s->conics[3 * (int64_t)g];
    p.b = s->conics[3 * (int64_t)g + 1];
    p.c = s->conics[3 * (int64_t)g + 2];
    p.o = s->opacities[g];
    p.f = s->features + (int64_t)g * s->D;
    return p;
}

/* Tile-local pixel index p = r * TILE + c (row-major): the 16 pixels of a tile row are one block, one AVX-512
 * vector (two AVX2 ones); every inner loop runs over whole blocks, so no vector loop has an epilogue. */
#define LANES TILE

/* Per Gaussian, computed once per call: the box holding every pixel where alpha can reach 1/255
 * (sigma <= ln(255 o): the ellipse 0.5 d^T Q d <= t spans |dy| <= sqrt(2 t cov_yy) with cov = Q^-1), with
 * margins, so skipping the pixels outside it is exact. kind: 0 never reaches 1/255, 1 the box, 2 unbounded
 * (degenerate conic: every pixel of its tiles). */
typedef struct {
    float x_lo, x_hi, y_lo, y_hi; /* pixel centres x + 0.5 in [x_lo + 0.5, x_hi + 0.5] can be reached (same for y) */
    int32_t kind;
} Reach;

static inline void compute_reach(const Scene *s, int N, Reach *reach, int num_threads) {
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int g = 0; g < N; ++g) {
        const Splat sp = load_splat(s, g);
        Reach r = {0.0f, 0.0f, 0.0f, 0.0f, 0};
        if (sp.o >= ALPHA_MIN) {
            const double det = (double)sp.a * sp.c - (double)sp.b * sp.b;
            if (det > 0.0 && sp.a > 0.0f && sp.c > 0.0f) {
                const double t = log(255.0 * (double)sp.o) * 1.001 + 1e-3;
                const double ey = sqrt(2.0 * t * (double)sp.a / det) + 0.05;
                const double ex = sqrt(2.0 * t * (double)sp.c / det) + 0.05;
                /* float bounds rounded outwards by far less than the 0.05 px margin */
                r.x_lo = (float)((double)sp.mx - ex - 0.5) - 1e-5f * (1.0f + fabsf(sp.mx));
                r.x_hi = (float)((double)sp.mx + ex - 0.5) + 1e-5f * (1.0f + fabsf(sp.mx));
                r.y_lo = (float)((double)sp.my - ey - 0.5) - 1e-5f * (1.0f + fabsf(sp.my));
                r.y_hi = (float)((double)sp.my + ey - 0.5) + 1e-5f * (1.0f + fabsf(sp.my));
                r.kind = 1;
            } else {
                r.kind = 2;
            }
        }
        reach[g] = r;
    }
}

/* Rows [*r0, *r1] of the tile at (x0, y0) that Gaussian g can reach, trimmed to rows with live[r] != 0;
 * 0 when none (or its box misses the tile's columns). */
NBS_INLINE int reach_rows(const Splat *g, const Reach *re, int x0, int y0, const int32_t *live, int *r0, int *r1) {
    if (re->kind == 0) return 0;
    int lo = 0, hi = TILE - 1;
    (void)g;
    if (re->kind == 1) {
        const float rlo = ceilf(re->y_lo - (float)y0), rhi = floorf(re->y_hi - (float)y0);
        const float clo = ceilf(re->x_lo - (float)x0), chi = floorf(re->x_hi - (float)x0);
        if (rhi < 0.0f || rlo > TILE - 1 || chi < 0.0f || clo > TILE - 1) return 0;
        lo = rlo < 0.0f ? 0 : (int)rlo;
        hi = rhi > TILE - 1 ? TILE - 1 : (int)rhi;
    }
    while (lo <= hi && !live[lo]) ++lo;
    while (hi >= lo && !live[hi]) --hi;
    *r0 = lo;
    *r1 = hi;
    return lo <= hi;
}

NBS_INLINE int row_any(const int32_t *v) {
    int32_t any = 0;
    for (int l = 0; l < LANES; ++l) any |= v[l];
    return any != 0;
}

NBS_INLINE float lane_total(const float *v) { /* fixed order: the same sum for every SIMD width */
    float s8[8];
    for (int l = 0; l < 8; ++l) s8[l] = v[l] + v[l + 8];
    return ((s8[0] + s8[4]) + (s8[2] + s8[6])) + ((s8[1] + s8[5]) + (s8[3] + s8[7]));
}

/* Tile-local rows [*r0, *r1] and columns [*c0, *c1] Gaussian re can reach; 0 when none. */
NBS_INLINE int reach_box(const Reach *re, int x0, int y0, int *r0, int *r1, int *c0, int *c1) {
    if (re->kind == 0) return 0;
    *r0 = *c0 = 0;
    *r1 = *c1 = TILE - 1;
    if (re->kind == 1) {
        const float rlo = ceilf(re->y_lo - (float)y0), rhi = floorf(re->y_hi - (float)y0);
        const float clo = ceilf(re->x_lo - (float)x0), chi = floorf(re->x_hi - (float)x0);
        if (rhi < 0.0f || rlo > TILE - 1 || chi < 0.0f || clo > TILE - 1) return 0;
        *r0 = rlo < 0.0f ? 0 : (int)rlo;
        *r1 = rhi > TILE - 1 ? TILE - 1 : (int)rhi;
        *c0 = clo < 0.0f ? 0 : (int)clo;
        *c1 = chi > TILE - 1 ? TILE - 1 : (int)chi;
    }
    return 1;
}

/* Span machinery of the Gram mode (row-major layout: one contiguous range of whole rows). */
typedef struct {
    int n;
    int q0[1], q1[1];
} Span;

NBS_INLINE int splat_span(const Splat *g, const Reach *re, int x0, int y0, const int32_t *live, Span *sp) {
    int r0, r1;
    sp->n = reach_rows(g, re, x0, y0, live, &r0, &r1);
    sp->q0[0] = r0 * TILE;
    sp->q1[0] = (r1 + 1) * TILE;
    return sp->n;
}

NBS_INLINE void live_rows(const int32_t *flags, int32_t *live) {
    for (int r = 0; r < TILE; ++r) live[r] = row_any(flags + r * TILE);
}

/* Pixel centres of tile t and whether each pixel lies in the image. */
static inline void tile_pixels(const Scene *s, int t, float *px, float *py, int32_t *inside) {
    int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    for (int p = 0; p < TPIX; ++p) {
        int x = x0 + p % TILE, y = y0 + p / TILE;
        px[p] = (float)x + 0.5f;
        py[p] = (float)y + 0.5f;
        inside[p] = (x < s->width) && (y < s->height);
    }
}

static inline int64_t pixel_index(const Scene *s, int t, int p) {
    int x = (t % s->tiles_x) * TILE + p % TILE, y = (t / s->tiles_x) * TILE + p / TILE;
    return (int64_t)y * s->width + x;
}

/* Reach of every Gaussian, or NULL when out of memory. */
static inline Reach *reach_table(const Scene *s, int N, int num_threads) {
    Reach *reach = (Reach *)malloc(sizeof(Reach) * (size_t)(N > 0 ? N : 1));
    if (reach != NULL) compute_reach(s, N, reach, num_threads);
    return reach;
}

/* ----------------------------------------------------------- block-vector path (composite_blocks.c) */
#define BLOCKS_DMAX 8  /* features the block-vector path handles; more go through raster.c's Gaussian-outer loops */
#define BLOCK_LANES 16 /* a 4 x 4 pixel block */
#define PACKED_ROW 20  /* floats per intersection of nbs_blocks_pack's records (PAR in composite_blocks.c) */
#if defined(__GNUC__)
#define NBS_INTERNAL __attribute__((visibility("hidden")))
#else
#define NBS_INTERNAL
#endif

typedef struct {
    int cap;             /* Gaussians the arrays hold */
    const float *packed; /* [M][20] packed record per intersection (nbs_blocks_pack, shared by the threads) */
    int32_t *ent;   /* [cap * 16 + 1] per-block lists: block b owns ent[off[b] .. off[b] + cnt[b]) */
    int32_t off[16], cnt[16];
    uint16_t *mask; /* [cap] blocks_setup's per-Gaussian block masks */
    void *buf;      /* backward: per-lane gradient sums of a chunk of Gaussians */
} BlockScratch;

NBS_INTERNAL float *nbs_blocks_pack(const Scene *s, const Reach *reach, float *into, int num_threads);
NBS_INTERNAL int nbs_blocks_reserve(BlockScratch *bs, int K);
NBS_INTERNAL void nbs_blocks_free(BlockScratch *bs);
typedef int (*BlocksForwardFn)(const Scene *s, const Reach *reach, int t, BlockScratch *bs, float *out_feat,
                               float *out_T, int32_t *out_last);
typedef int (*BlocksBackwardFn)(const Scene *s, const Reach *reach, int t, BlockScratch *bs, const float *out_T,
                                const int32_t *out_last, const float *grad_feat, const float *grad_alpha,
                                float *g_rows);
#define BLOCKS_DECLARE(isa)                                                                                     \
    NBS_INTERNAL int nbs_blocks_forward_tile_##isa(const Scene *, const Reach *, int, BlockScratch *, float *,   \
                                                   float *, int32_t *);                                         \
    NBS_INTERNAL int nbs_blocks_backward_tile_##isa(const Scene *, const Reach *, int, BlockScratch *,          \
                                                    const float *, const int32_t *, const float *, const float *, \
                                                    float *);                                   \
    NBS_INTERNAL int64_t nbs_blocks_ceiling_##isa(int, int);
BLOCKS_DECLARE(base)
#if NBS_CLONES
BLOCKS_DECLARE(avx2)
BLOCKS_DECLARE(v4)
#endif

#endif
