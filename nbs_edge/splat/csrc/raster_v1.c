/* FROZEN: round 1's compositing kernel (raster.c lines 1-446 at commit 199de71), kept as the benchmarks'
 * baseline: backend "kernel-v1" (torch projection and binning + this forward/backward), so that bench.raster
 * and bench.train print the ratio of the current kernel to round 1 measured in the same run.
 * Changed: the entry points are renamed (nbs_raster_v1_*) and aligned_alloc sizes are rounded up to the
 * alignment (C11; AddressSanitizer reports it). Do not optimise or fix style here: edit raster.c.
 */
/* Tile-binned Gaussian compositing for the CPU (forward + backward), float32, OpenMP over tiles.
 *
 * Plain C, no Python or libtorch: called through ctypes on tensor data pointers (see kernel.py).
 * Maths identical to nbs_edge/splat/reference.py (gsplat's conventions):
 *   d = mean2d - pixel centre (+0.5),  sigma = 0.5 (a dx^2 + c dy^2) + b dx dy
 *   alpha = min(0.99, o exp(-sigma)); skipped where sigma < 0 or alpha < 1/255
 *   front to back; a pixel stops *before* the Gaussian that would bring T to <= 1e-4
 *   out = sum_i alpha_i T_i f_i,  T_final = prod_i (1 - alpha_i)
 * Inputs are per Gaussian; intersections (tile, Gaussian) are sorted by tile then depth and tile t
 * owns rows tile_offsets[t] .. tile_offsets[t+1]-1 of isect_gauss.
 *
 * Loops: Gaussian outer, the pixels of a tile inner (SIMD over pixels), pixel state in channel-major
 * scratch arrays.  Inside a tile, pixels are stored by column half (8 columns), then row, then column,
 * so the rows of one half form a contiguous range: each Gaussian visits only the half-rows its
 * alpha >= 1/255 ellipse can reach (a conservative bound, so the result is exactly that of visiting
 * all 256 pixels) and skips half-rows whose pixels have all finished.
 * The backward walks each tile back to front, reconstructing T by division (T_final and the
 * per-pixel contributor count come from the forward), and writes one gradient row per intersection:
 * [dmean2d (2), dconic (3), dopacity (1), dfeatures (D)].
 * The per-Gaussian step of the backward is split in two: `bwd_pixel_terms` recomputes alpha and T
 * and leaves, per pixel, dL/dalpha and the pieces of dalpha/d(mean2d, conic, opacity) in PixelTerms
 * (it also reduces the feature gradients); `bwd_accumulate_row` reduces them into the row.
 * The FisherRF Gram mode (`nbs_raster_gram`, FISHERRF.md, at the end of this file) is a third entry
 * point: per tile it repeats the forward's sweep while recording the contributing pairs, then walks
 * them back to front and writes one row of per-Gaussian Gram matrices per intersection.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif

#define TILE 16
#define TPIX (TILE * TILE)
#define ALPHA_MAX 0.99f
#define ALPHA_MIN (1.0f / 255.0f)
#define T_STOP 1e-4f
#define ROW_FIXED 6
#define V1_ALIGNED_ALLOC(size) aligned_alloc(64, ((size) + 63) & ~(size_t)63)

/* Hot tile functions get an AVX2 clone chosen at load time (ifunc); the default clone keeps the
 * portable baseline (x86-64-v2 with the package's flags). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define HOT_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define HOT_CLONES
#endif

/* exp(x), Cephes-style polynomial, ~1 ulp, vectorisable (no libm call).  Inputs are clamped to
 * [-40, 40]: exp(-40) ~ 4e-18 is far below the 1/255 alpha cut-off, and staying clear of denormals
 * keeps the arithmetic fast (denormal operands cost ~100 cycles each). */
static inline float fast_expf(float x) {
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

static inline Splat load_splat(const Scene *s, int32_t g) {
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

/* Tile-local pixel index p = h * HPIX + r * HALF + c: column half h, row r, column c inside the half. */
#define HALF 8
#define HPIX (TILE * HALF)
#define NHALFROWS (2 * TILE)
static inline int local_x(int p) { return (p / HPIX) * HALF + (p % HALF); }
static inline int local_y(int p) { return (p % HPIX) / HALF; }

/* Up to two contiguous pixel ranges [q0, q1) (one per column half). */
typedef struct {
    int n;
    int q0[2], q1[2];
} Span;

/* Pixels of the tile (origin x0, y0) where alpha can reach 1/255.  alpha >= 1/255 needs
 * sigma <= ln(255 o); the ellipse 0.5 d^T Q d <= t spans |dx| <= sqrt(2 t cov_xx), |dy| <= sqrt(2 t cov_yy)
 * with cov = Q^-1.  Margins keep the bound conservative, so skipping the other pixels is exact.
 * Half-rows with live[h * TILE + r] == 0 (every pixel finished) are trimmed from both ends. */
static inline int splat_span(const Splat *g, int x0, int y0, const int32_t *live, Span *sp) {
    sp->n = 0;
    if (!(g->o >= ALPHA_MIN)) return 0;
    int r_lo = 0, r_hi = TILE - 1, c_lo = 0, c_hi = TILE - 1;
    double det = (double)g->a * g->c - (double)g->b * g->b;
    if (det > 0.0 && g->a > 0.0f && g->c > 0.0f) {
        double t = log(255.0 * (double)g->o) * 1.001 + 1e-3;
        double ey = sqrt(2.0 * t * (double)g->a / det) + 0.05, ex = sqrt(2.0 * t * (double)g->c / det) + 0.05;
        double lo = ceil((double)g->my - ey - y0 - 0.5), hi = floor((double)g->my + ey - y0 - 0.5);
        double clo = ceil((double)g->mx - ex - x0 - 0.5), chi = floor((double)g->mx + ex - x0 - 0.5);
        if (hi < 0.0 || lo > TILE - 1 || chi < 0.0 || clo > TILE - 1) return 0;
        r_lo = lo < 0.0 ? 0 : (int)lo;
        r_hi = hi > TILE - 1 ? TILE - 1 : (int)hi;
        c_lo = clo < 0.0 ? 0 : (int)clo;
        c_hi = chi > TILE - 1 ? TILE - 1 : (int)chi;
    }
    for (int h = c_lo / HALF; h <= c_hi / HALF; ++h) {
        int lo = r_lo, hi = r_hi;
        while (lo <= hi && !live[h * TILE + lo]) ++lo;
        while (hi >= lo && !live[h * TILE + hi]) --hi;
        if (lo > hi) continue;
        sp->q0[sp->n] = h * HPIX + lo * HALF;
        sp->q1[sp->n] = h * HPIX + (hi + 1) * HALF;
        sp->n++;
    }
    return sp->n > 0;
}

/* live[h * TILE + r] = whether any flag of half-row (h, r) is nonzero. */
static inline void live_half_rows(const int32_t *flags, int32_t *live) {
    for (int hr = 0; hr < NHALFROWS; ++hr) {
        int32_t any = 0;
        for (int c = 0; c < HALF; ++c) any |= flags[hr * HALF + c] != 0;
        live[hr] = any;
    }
}

/* Pixel centres of tile t and whether each pixel lies in the image. */
static void tile_pixels(const Scene *s, int t, float *px, float *py, int32_t *inside) {
    int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    for (int p = 0; p < TPIX; ++p) {
        int x = x0 + local_x(p), y = y0 + local_y(p);
        px[p] = (float)x + 0.5f;
        py[p] = (float)y + 0.5f;
        inside[p] = (x < s->width) && (y < s->height);
    }
}

static inline int64_t pixel_index(const Scene *s, int t, int p) {
    int x = (t % s->tiles_x) * TILE + local_x(p), y = (t / s->tiles_x) * TILE + local_y(p);
    return (int64_t)y * s->width + x;
}

/* ------------------------------------------------------------------------------------ forward */

HOT_CLONES
static void forward_tile(const Scene *s, int t, float *acc, float *out_feat, float *out_T, int32_t *out_last) {
    const int D = s->D;
    float px[TPIX], py[TPIX], T[TPIX], w[TPIX];
    int32_t active[TPIX], last[TPIX], inside[TPIX];
    tile_pixels(s, t, px, py, inside);
    for (int p = 0; p < TPIX; ++p) {
        T[p] = 1.0f;
        last[p] = 0;
        active[p] = inside[p];
    }
    memset(acc, 0, sizeof(float) * (size_t)D * TPIX);
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    int32_t n_active = 0, live[NHALFROWS];
    for (int p = 0; p < TPIX; ++p) n_active += active[p];
    live_half_rows(active, live);
    for (int k = 0; k < count && n_active > 0; ++k) {
        const Splat g = load_splat(s, s->isect_gauss[start + k]);
        Span sp;
        if (!splat_span(&g, x0, y0, live, &sp)) continue;
        int32_t n_stopped = 0, any = 0;
        for (int i = 0; i < sp.n; ++i) {
#pragma omp simd reduction(+ : n_stopped) reduction(| : any)
            for (int p = sp.q0[i]; p < sp.q1[i]; ++p) {
                float dx = g.mx - px[p], dy = g.my - py[p];
                float sigma = 0.5f * (g.a * dx * dx + g.c * dy * dy) + g.b * dx * dy;
                float raw = g.o * fast_expf(-sigma);
                float alpha = raw < ALPHA_MAX ? raw : ALPHA_MAX;
                int32_t ok = active[p] & (sigma >= 0.0f) & (raw >= ALPHA_MIN); /* == alpha >= ALPHA_MIN */
                float next_T = T[p] * (1.0f - alpha);
                int32_t stop = ok & (next_T <= T_STOP);
                int32_t contrib = ok & !stop;
                w[p] = contrib ? alpha * T[p] : 0.0f;
                T[p] = contrib ? next_T : T[p];
                last[p] = contrib ? k + 1 : last[p];
                active[p] = active[p] & !stop;
                n_stopped += stop;
                any |= contrib;
            }
        }
        n_active -= n_stopped;
        if (n_stopped) live_half_rows(active, live);
        if (!any) continue;
        for (int d = 0; d < D; ++d) {
            const float fd = g.f[d];
            float *restrict ad = acc + (size_t)d * TPIX;
            for (int i = 0; i < sp.n; ++i) {
#pragma omp simd
                for (int p = sp.q0[i]; p < sp.q1[i]; ++p) ad[p] += w[p] * fd;
            }
        }
    }
    for (int p = 0; p < TPIX; ++p) {
        if (!inside[p]) continue;
        int64_t q = pixel_index(s, t, p);
        out_T[q] = T[p];
        out_last[q] = last[p];
        for (int d = 0; d < D; ++d) out_feat[q * D + d] = acc[(size_t)d * TPIX + p];
    }
}

int nbs_raster_v1_forward(int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
                       const int32_t *isect_gauss, const float *means2d, const float *conics,
                       const float *opacities, const float *features, int D, float *out_feat, float *out_T,
                       int32_t *out_last, int num_threads) {
    const Scene s = {width, height, tiles_x, tiles_y, D, tile_offsets, isect_gauss,
                     means2d, conics, opacities, features};
    const int n_tiles = tiles_x * tiles_y;
    int failed = 0;
    (void)num_threads;
#pragma omp parallel num_threads(num_threads > 0 ? num_threads : 1)
    {
        float *acc = (float *)V1_ALIGNED_ALLOC(sizeof(float) * (size_t)(D > 0 ? D : 1) * TPIX);
        if (acc == NULL) {
#pragma omp atomic write
            failed = 1;
        } else {
#pragma omp for schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) forward_tile(&s, t, acc, out_feat, out_T, out_last);
        }
        free(acc);
    }
    return failed;
}

/* ----------------------------------------------------------------------------------- backward */

typedef struct {
    /* per-pixel terms of one Gaussian (scratch, TPIX each) */
    float w[TPIX];       /* alpha T_i (0 where the pair did not contribute) */
    float t_i[TPIX];     /* T before this Gaussian (0 where not contributing) */
    float ra[TPIX];      /* 1 / (1 - alpha)            (0 where not contributing) */
    float v_alpha[TPIX]; /* dL/dalpha */
    float dx[TPIX], dy[TPIX];
    float vis_o[TPIX];   /* o exp(-sigma) where alpha is not clamped (0 elsewhere) */
    float vis[TPIX];     /* exp(-sigma) where alpha is not clamped */
} PixelTerms;

typedef struct {
    float px[TPIX], py[TPIX], T[TPIX], ga_tf[TPIX]; /* ga_tf = dL/d(alpha_out) * T_final */
    int32_t last[TPIX];
    float *g_feat; /* [D][TPIX] dL/d(out feature) */
    float *after;  /* [D][TPIX] sum_{j behind} w_j f_j */
} TileState;

/* Recompute alpha of Gaussian k on the span, step T back over it and fill dL/dalpha per pixel.
 * Also reduces the colour-channel gradient into row[ROW_FIXED + d] and adds w f to the "behind" sums.
 * Returns 0 (touching nothing) when no pixel of the span saw this Gaussian in the forward. */
static inline int bwd_pixel_terms(const Scene *s, TileState *st, PixelTerms *pt, const Splat *g, int k,
                                  const Span *sp, float *row) {
    const int D = s->D;
    const float mx = g->mx, my = g->my, ca = g->a, cb = g->b, cc = g->c, o = g->o;
    const float *restrict px = st->px, *restrict py = st->py, *restrict ga_tf = st->ga_tf;
    const int32_t *restrict last = st->last;
    float *restrict T = st->T, *restrict w = pt->w, *restrict t_i = pt->t_i, *restrict ra = pt->ra;
    float *restrict v_alpha = pt->v_alpha, *restrict vis_o = pt->vis_o, *restrict vis = pt->vis;
    float *restrict dxs = pt->dx, *restrict dys = pt->dy;
    int32_t any = 0;
    for (int i = 0; i < sp->n; ++i) {
#pragma omp simd reduction(| : any)
        for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
            float dx = mx - px[p], dy = my - py[p];
            float sigma = 0.5f * (ca * dx * dx + cc * dy * dy) + cb * dx * dy;
            float e = fast_expf(-sigma);
            float raw = o * e;
            float alpha = raw < ALPHA_MAX ? raw : ALPHA_MAX;
            int32_t ok = (k < last[p]) & (sigma >= 0.0f) & (raw >= ALPHA_MIN); /* == alpha >= ALPHA_MIN */
            /* masks as 0/1 factors: ternaries here let GCC sink work into branches and stop vectorising */
            float m_ok = ok ? 1.0f : 0.0f;
            float m_free = (ok & (raw <= ALPHA_MAX)) ? 1.0f : 0.0f;
            float a = m_ok * alpha;
            float r = 1.0f / (1.0f - a);
            float ti = T[p] * r;
            T[p] = ti; /* exact no-op where the pair did not contribute (a = 0, r = 1) */
            w[p] = a * ti;
            t_i[p] = m_ok * ti;
            ra[p] = m_ok * r;
            v_alpha[p] = m_ok * r * ga_tf[p]; /* d(1 - T_final)/dalpha = T_final / (1 - alpha) */
            vis_o[p] = m_free * raw;
            vis[p] = m_free * e;
            dxs[p] = dx;
            dys[p] = dy;
            any |= ok;
        }
    }
    if (!any) return 0;
    for (int d = 0; d < D; ++d) {
        const float fd = g->f[d];
        const float *restrict gf = st->g_feat + (size_t)d * TPIX;
        float *restrict af = st->after + (size_t)d * TPIX;
        float g_f = 0.f;
        for (int i = 0; i < sp->n; ++i) {
#pragma omp simd reduction(+ : g_f)
            for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
                v_alpha[p] += (fd * t_i[p] - af[p] * ra[p]) * gf[p];
                g_f += w[p] * gf[p];
                af[p] += w[p] * fd;
            }
        }
        row[ROW_FIXED + d] = g_f;
    }
    return 1;
}

/* Reduce dL/dalpha through alpha = o exp(-sigma(mean2d, conic)) into row[0..5]. */
static inline void bwd_accumulate_row(const PixelTerms *pt, const Splat *g, const Span *sp, float *row) {
    const float ca = g->a, cb = g->b, cc = g->c;
    const float *restrict vis_o = pt->vis_o, *restrict vis = pt->vis, *restrict v_alpha = pt->v_alpha;
    const float *restrict dxs = pt->dx, *restrict dys = pt->dy;
    float g_a = 0.f, g_b = 0.f, g_c = 0.f, g_mx = 0.f, g_my = 0.f, g_o = 0.f;
    for (int i = 0; i < sp->n; ++i) {
#pragma omp simd reduction(+ : g_a, g_b, g_c, g_mx, g_my, g_o)
        for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
            float v_sigma = -vis_o[p] * v_alpha[p];
            float dx = dxs[p], dy = dys[p];
            g_o += vis[p] * v_alpha[p];
            g_a += 0.5f * dx * dx * v_sigma;
            g_b += dx * dy * v_sigma;
            g_c += 0.5f * dy * dy * v_sigma;
            g_mx += (ca * dx + cb * dy) * v_sigma;
            g_my += (cb * dx + cc * dy) * v_sigma;
        }
    }
    row[0] = g_mx;
    row[1] = g_my;
    row[2] = g_a;
    row[3] = g_b;
    row[4] = g_c;
    row[5] = g_o;
}

HOT_CLONES
static void backward_tile(const Scene *s, int t, TileState *st, PixelTerms *pt, const float *out_T,
                          const int32_t *out_last, const float *grad_feat, const float *grad_alpha, float *g_rows) {
    const int D = s->D;
    const int row_len = ROW_FIXED + D;
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    if (count == 0) return;
    int32_t inside[TPIX];
    tile_pixels(s, t, st->px, st->py, inside);
    int k_max = 0;
    for (int p = 0; p < TPIX; ++p) {
        if (inside[p]) {
            int64_t q = pixel_index(s, t, p);
            st->T[p] = out_T[q];
            st->ga_tf[p] = grad_alpha[q] * out_T[q];
            st->last[p] = out_last[q];
            for (int d = 0; d < D; ++d) st->g_feat[(size_t)d * TPIX + p] = grad_feat[q * D + d];
        } else {
            st->T[p] = 1.0f;
            st->ga_tf[p] = 0.0f;
            st->last[p] = 0;
            for (int d = 0; d < D; ++d) st->g_feat[(size_t)d * TPIX + p] = 0.0f;
        }
        k_max = st->last[p] > k_max ? st->last[p] : k_max;
    }
    memset(st->after, 0, sizeof(float) * (size_t)D * TPIX);
    /* rows past the last contributor of every pixel get zero gradient */
    memset(g_rows + (int64_t)(start + k_max) * row_len, 0, sizeof(float) * (size_t)(count - k_max) * row_len);
    int32_t hr_last[NHALFROWS], live[NHALFROWS];
    for (int hr = 0; hr < NHALFROWS; ++hr) {
        hr_last[hr] = 0;
        for (int c = 0; c < HALF; ++c) {
            int32_t l = st->last[hr * HALF + c];
            hr_last[hr] = l > hr_last[hr] ? l : hr_last[hr];
        }
    }
    for (int k = k_max - 1; k >= 0; --k) {
        for (int hr = 0; hr < NHALFROWS; ++hr) live[hr] = k < hr_last[hr]; /* half-rows all ended before k */
        const Splat g = load_splat(s, s->isect_gauss[start + k]);
        float *row = g_rows + (int64_t)(start + k) * row_len;
        Span sp;
        if (!splat_span(&g, x0, y0, live, &sp) || !bwd_pixel_terms(s, st, pt, &g, k, &sp, row)) {
            memset(row, 0, sizeof(float) * (size_t)row_len);
            continue;
        }
        bwd_accumulate_row(pt, &g, &sp, row);
    }
}

int nbs_raster_v1_backward(int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
                        const int32_t *isect_gauss, const float *means2d, const float *conics,
                        const float *opacities, const float *features, int D, const float *out_T,
                        const int32_t *out_last, const float *grad_feat, const float *grad_alpha, float *g_rows,
                        int num_threads) {
    const Scene s = {width, height, tiles_x, tiles_y, D, tile_offsets, isect_gauss,
                     means2d, conics, opacities, features};
    const int n_tiles = tiles_x * tiles_y;
    int failed = 0;
    (void)num_threads;
#pragma omp parallel num_threads(num_threads > 0 ? num_threads : 1)
    {
        size_t plane = sizeof(float) * (size_t)(D > 0 ? D : 1) * TPIX;
        TileState *st = (TileState *)V1_ALIGNED_ALLOC(sizeof(TileState));
        PixelTerms *pt = (PixelTerms *)V1_ALIGNED_ALLOC(sizeof(PixelTerms));
        float *g_feat = (float *)V1_ALIGNED_ALLOC(plane);
        float *after = (float *)V1_ALIGNED_ALLOC(plane);
        if (st == NULL || pt == NULL || g_feat == NULL || after == NULL) {
#pragma omp atomic write
            failed = 1;
        } else {
            st->g_feat = g_feat;
            st->after = after;
#pragma omp for schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t)
                backward_tile(&s, t, st, pt, out_T, out_last, grad_feat, grad_alpha, g_rows);
        }
        free(st);
        free(pt);
        free(g_feat);
        free(after);
    }
    return failed;
}

