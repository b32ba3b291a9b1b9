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
 * Loops: Gaussian outer, the 256 pixels of a tile inner (SIMD over pixels), pixel state in
 * channel-major scratch arrays.  The backward walks each tile back to front, reconstructing T by
 * division (T_final and the per-pixel contributor count come from the forward), and writes one
 * gradient row per intersection: [dmean2d (2), dconic (3), dopacity (1), dfeatures (D)].
 * The per-Gaussian step of the backward is split in two: `bwd_pixel_terms` computes, per pixel,
 * dL/dalpha and the pieces of dalpha/d(mean2d, conic, opacity); `bwd_accumulate_row` reduces them
 * into the row.  A FisherRF Gram mode only needs a different accumulate step (outer products of
 * dalpha/ds weighted by (dC/dalpha)^2) sharing the same sweep.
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

/* Pixel rows of the tile (origin y0) where alpha can reach 1/255, as a flat pixel range [p0, p1).
 * alpha >= 1/255 needs sigma <= ln(255 o); the ellipse 0.5 d^T Q d <= t spans |dy| <= sqrt(2 t cov_yy)
 * with cov = Q^-1.  Margins keep the range conservative, so skipping the other rows is exact.
 * Rows with row_live[r] == 0 (every pixel finished) are trimmed from both ends. */
static inline int splat_rows(const Splat *g, int y0, const int32_t *row_live, int *p0, int *p1) {
    if (!(g->o >= ALPHA_MIN)) return 0;
    int lo = 0, hi = TILE - 1;
    double det = (double)g->a * g->c - (double)g->b * g->b;
    if (det > 0.0 && g->a > 0.0f) {
        double t = log(255.0 * (double)g->o) * 1.001 + 1e-3;
        double ey = sqrt(2.0 * t * (double)g->a / det) + 0.05;
        double flo = ceil((double)g->my - ey - (double)y0 - 0.5), fhi = floor((double)g->my + ey - (double)y0 - 0.5);
        lo = flo < 0.0 ? 0 : (flo > TILE ? TILE : (int)flo);
        hi = fhi > TILE - 1 ? TILE - 1 : (fhi < -1.0 ? -1 : (int)fhi);
    }
    while (lo <= hi && !row_live[lo]) ++lo;
    while (hi >= lo && !row_live[hi]) --hi;
    if (lo > hi) return 0;
    *p0 = lo * TILE;
    *p1 = (hi + 1) * TILE;
    return 1;
}

/* row_live[r] = number of nonzero flags[p] in each tile row r. */
static inline void count_rows(const int32_t *flags, int32_t *row_live) {
    for (int r = 0; r < TILE; ++r) {
        int32_t n = 0;
        for (int c = 0; c < TILE; ++c) n += flags[r * TILE + c] != 0;
        row_live[r] = n;
    }
}

/* Pixel centres of tile t and whether each pixel lies in the image. */
static void tile_pixels(const Scene *s, int t, float *px, float *py, int32_t *inside) {
    int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    for (int p = 0; p < TPIX; ++p) {
        int x = x0 + (p % TILE), y = y0 + (p / TILE);
        px[p] = (float)x + 0.5f;
        py[p] = (float)y + 0.5f;
        inside[p] = (x < s->width) && (y < s->height);
    }
}

static inline int64_t pixel_index(const Scene *s, int t, int p) {
    int x = (t % s->tiles_x) * TILE + (p % TILE), y = (t / s->tiles_x) * TILE + (p / TILE);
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
    const int y0 = (t / s->tiles_x) * TILE;
    int32_t n_active = 0, row_live[TILE];
    for (int p = 0; p < TPIX; ++p) n_active += active[p];
    count_rows(active, row_live);
    for (int k = 0; k < count && n_active > 0; ++k) {
        const Splat g = load_splat(s, s->isect_gauss[start + k]);
        int p0, p1;
        if (!splat_rows(&g, y0, row_live, &p0, &p1)) continue;
        int32_t n_stopped = 0, any = 0;
#pragma omp simd reduction(+ : n_stopped) reduction(| : any)
        for (int p = p0; p < p1; ++p) {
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
        n_active -= n_stopped;
        if (n_stopped) count_rows(active, row_live);
        if (any) {
            for (int d = 0; d < D; ++d) {
                const float fd = g.f[d];
                float *restrict ad = acc + (size_t)d * TPIX;
#pragma omp simd
                for (int p = p0; p < p1; ++p) ad[p] += w[p] * fd;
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

int nbs_raster_forward(int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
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
        float *acc = (float *)aligned_alloc(64, sizeof(float) * (size_t)(D > 0 ? D : 1) * TPIX);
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
    float px[TPIX], py[TPIX], T[TPIX], T_final[TPIX], g_alpha[TPIX];
    int32_t last[TPIX];
    float *g_feat; /* [D][TPIX] dL/d(out feature) */
    float *after;  /* [D][TPIX] sum_{j behind} w_j f_j */
} TileState;

/* Recompute alpha of Gaussian k for every pixel, step T back over it, and fill dL/dalpha. */
static inline int bwd_pixel_terms(const Scene *s, TileState *st, PixelTerms *pt, const Splat *g, int k, int p0,
                                  int p1) {
    const int D = s->D;
    const float mx = g->mx, my = g->my, ca = g->a, cb = g->b, cc = g->c, o = g->o;
    const float *restrict px = st->px, *restrict py = st->py, *restrict g_alpha = st->g_alpha;
    const float *restrict T_final = st->T_final;
    const int32_t *restrict last = st->last;
    float *restrict T = st->T, *restrict w = pt->w, *restrict t_i = pt->t_i, *restrict ra = pt->ra;
    float *restrict v_alpha = pt->v_alpha, *restrict vis_o = pt->vis_o, *restrict vis = pt->vis;
    float *restrict dxs = pt->dx, *restrict dys = pt->dy;
    /* pass 1: alpha of every pixel (0 where the pair did not contribute in the forward) */
    int32_t any = 0;
#pragma omp simd reduction(| : any)
    for (int p = p0; p < p1; ++p) {
        float dx = mx - px[p], dy = my - py[p];
        float sigma = 0.5f * (ca * dx * dx + cc * dy * dy) + cb * dx * dy;
        float e = fast_expf(-sigma);
        float raw = o * e;
        float alpha = raw < ALPHA_MAX ? raw : ALPHA_MAX;
        int32_t ok = (k < last[p]) & (sigma >= 0.0f) & (raw >= ALPHA_MIN); /* == alpha >= ALPHA_MIN */
        /* masks as 0/1 factors: ternaries here let GCC sink work into branches and stop vectorising */
        float m_ok = ok ? 1.0f : 0.0f;
        float m_free = (ok & (raw <= ALPHA_MAX)) ? 1.0f : 0.0f;
        w[p] = m_ok * alpha;
        vis_o[p] = m_free * raw;
        vis[p] = m_free * e;
        dxs[p] = dx;
        dys[p] = dy;
        any |= ok;
    }
    if (!any) return 0; /* no pixel saw this Gaussian: zero gradient row, T unchanged */
    /* pass 2: step T back over the Gaussian; alpha > 0 exactly where it contributed */
#pragma omp simd
    for (int p = p0; p < p1; ++p) {
        float alpha = w[p];
        float r = 1.0f / (1.0f - alpha);
        float ti = T[p] * r;
        float v_acc = g_alpha[p] * T_final[p] * r;
        float m_ok = alpha > 0.0f ? 1.0f : 0.0f;
        T[p] = ti; /* exact no-op where alpha = 0 (r = 1) */
        w[p] = alpha * ti;
        t_i[p] = m_ok * ti;
        ra[p] = m_ok * r;
        v_alpha[p] = m_ok * v_acc;
    }
    for (int d = 0; d < D; ++d) {
        const float fd = g->f[d];
        const float *restrict gf = st->g_feat + (size_t)d * TPIX;
        const float *restrict af = st->after + (size_t)d * TPIX;
#pragma omp simd
        for (int p = p0; p < p1; ++p) v_alpha[p] += (fd * t_i[p] - af[p] * ra[p]) * gf[p];
    }
    return 1;
}

/* Reduce the per-pixel terms into the gradient row of this intersection; update the "behind" sums. */
static inline void bwd_accumulate_row(const Scene *s, TileState *st, const PixelTerms *pt, const Splat *g, int p0,
                                      int p1, float *row) {
    const int D = s->D;
    const float ca = g->a, cb = g->b, cc = g->c;
    const float *restrict vis_o = pt->vis_o, *restrict vis = pt->vis, *restrict v_alpha = pt->v_alpha;
    const float *restrict dxs = pt->dx, *restrict dys = pt->dy, *restrict w = pt->w;
    float g_a = 0.f, g_b = 0.f, g_c = 0.f, g_mx = 0.f, g_my = 0.f, g_o = 0.f;
#pragma omp simd reduction(+ : g_a, g_b, g_c, g_mx, g_my, g_o)
    for (int p = p0; p < p1; ++p) {
        float v_sigma = -vis_o[p] * v_alpha[p];
        float dx = dxs[p], dy = dys[p];
        g_o += vis[p] * v_alpha[p];
        g_a += 0.5f * dx * dx * v_sigma;
        g_b += dx * dy * v_sigma;
        g_c += 0.5f * dy * dy * v_sigma;
        g_mx += (ca * dx + cb * dy) * v_sigma;
        g_my += (cb * dx + cc * dy) * v_sigma;
    }
    row[0] = g_mx;
    row[1] = g_my;
    row[2] = g_a;
    row[3] = g_b;
    row[4] = g_c;
    row[5] = g_o;
    for (int d = 0; d < D; ++d) {
        const float fd = g->f[d];
        const float *restrict gf = st->g_feat + (size_t)d * TPIX;
        float *restrict af = st->after + (size_t)d * TPIX;
        float g_f = 0.f;
#pragma omp simd reduction(+ : g_f)
        for (int p = p0; p < p1; ++p) {
            g_f += w[p] * gf[p];
            af[p] += w[p] * fd;
        }
        row[ROW_FIXED + d] = g_f;
    }
}

HOT_CLONES
static void backward_tile(const Scene *s, int t, TileState *st, PixelTerms *pt, const float *out_T,
                          const int32_t *out_last, const float *grad_feat, const float *grad_alpha, float *g_rows) {
    const int D = s->D;
    const int row_len = ROW_FIXED + D;
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    const int y0 = (t / s->tiles_x) * TILE;
    if (count == 0) return;
    int32_t inside[TPIX];
    tile_pixels(s, t, st->px, st->py, inside);
    int k_max = 0;
    for (int p = 0; p < TPIX; ++p) {
        if (inside[p]) {
            int64_t q = pixel_index(s, t, p);
            st->T[p] = out_T[q];
            st->T_final[p] = out_T[q];
            st->last[p] = out_last[q];
            st->g_alpha[p] = grad_alpha[q];
            for (int d = 0; d < D; ++d) st->g_feat[(size_t)d * TPIX + p] = grad_feat[q * D + d];
        } else {
            st->T[p] = 1.0f;
            st->T_final[p] = 1.0f;
            st->last[p] = 0;
            st->g_alpha[p] = 0.0f;
            for (int d = 0; d < D; ++d) st->g_feat[(size_t)d * TPIX + p] = 0.0f;
        }
        k_max = st->last[p] > k_max ? st->last[p] : k_max;
    }
    memset(st->after, 0, sizeof(float) * (size_t)D * TPIX);
    /* rows past the last contributor of every pixel get zero gradient */
    memset(g_rows + (int64_t)(start + k_max) * row_len, 0, sizeof(float) * (size_t)(count - k_max) * row_len);
    int32_t row_last[TILE], row_live[TILE];
    for (int r = 0; r < TILE; ++r) {
        row_last[r] = 0;
        for (int c = 0; c < TILE; ++c) row_last[r] = st->last[r * TILE + c] > row_last[r] ? st->last[r * TILE + c] : row_last[r];
    }
    for (int k = k_max - 1; k >= 0; --k) {
        for (int r = 0; r < TILE; ++r) row_live[r] = k < row_last[r]; /* rows whose pixels all ended before k */
        const Splat g = load_splat(s, s->isect_gauss[start + k]);
        float *row = g_rows + (int64_t)(start + k) * row_len;
        int p0, p1;
        if (!splat_rows(&g, y0, row_live, &p0, &p1) || !bwd_pixel_terms(s, st, pt, &g, k, p0, p1)) {
            memset(row, 0, sizeof(float) * (size_t)row_len);
            continue;
        }
        bwd_accumulate_row(s, st, pt, &g, p0, p1, row);
    }
}

int nbs_raster_backward(int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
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
        TileState *st = (TileState *)aligned_alloc(64, sizeof(TileState));
        PixelTerms *pt = (PixelTerms *)aligned_alloc(64, sizeof(PixelTerms));
        float *g_feat = (float *)aligned_alloc(64, plane);
        float *after = (float *)aligned_alloc(64, plane);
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

int nbs_raster_openmp_threads(void) {
#ifdef _OPENMP
    return omp_get_max_threads();
#else
    return 1;
#endif
}
