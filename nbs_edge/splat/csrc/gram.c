/* FisherRF Gram mode of the compositing kernel (FISHERRF.md "Closed forms", nbs_edge/fisher/gram.py): per tile
 * it repeats the forward's sweep while recording the contributing pairs, then walks them back to front and
 * writes one row of per-Gaussian Gram matrices per intersection. */
#include "tile.h"

/* ------------------------------------------------------------------------- FisherRF Gram mode */
/* Per intersection row (FISHERRF.md "Closed forms", nbs_edge/fisher/gram.py), with the features being
 * C colours then depth (D = C + 1), q = dalpha/d(mean2d x, y, conic a, b, c, opacity) (0 where alpha
 * is clamped at 0.99), dC_k/dalpha = T_i f_k - (after_k + T_final bg_k) / (1 - alpha) and
 * dD/dalpha = T_i z - after_z / (1 - alpha), summed over the tile's pixels:
 *   row[0 .. 20]  upper triangle (row-major) of sum_p u q q^T,   u = sum_k (dC_k/dalpha)^2 (per channel)
 *                                                                  or (sum_k dC_k/dalpha)^2 (channel sum)
 *   row[21 .. 48] upper triangle of sum_p g g^T,  g = (dD/dalpha q, dD/dz) = (dD/dalpha q, w)
 *   row[49]       sum_p w^2 (the colour coefficients' Hessian)
 * With depth_normalized the depth output is the alpha-normalised D / A (A = 1 - T_final, what the trainer
 * supervises; 0 where A <= 1e-6): dD_n/dalpha = (T_i z - (after_z + T_final D_n) / (1 - alpha)) / A
 * = (T_i (z - D_n) - sum_{j behind} w_j (z_j - D_n) / (1 - alpha)) / A (the form computed: no cancellation)
 * and dD_n/dz = w / A, with D_n and A = sum_i w_i per pixel from the front-to-back sweep.
 * Per tile, a front-to-back sweep (the forward's arithmetic, so the same pairs, T and T_final) records
 * the contributing (pixel, Gaussian) pairs packed per Gaussian with T_i, alpha and dalpha/d(sigma, o);
 * a back-to-front walk over the records then builds the "behind" sums and reduces each Gaussian's
 * pairs into its row.  T_i is the forward's, not reconstructed by division. */
#define GRAM_Q 6
#define GRAM_LANES 8 /* packed arrays are zero padded to a multiple of this */

/* The Gram mode's own tile layout: pixel p = h * HPIX + r * HALF + c (column half h of 8 columns, row r, column
 * c), so a Gaussian's pixels form up to two contiguous ranges of half-rows, trimmed to its Reach columns too
 * (half the pixels of whole rows for small Gaussians). Its pixel order never leaves this file. */
#define HALF 8
#define HPIX (TILE * HALF)
#define NHALFROWS (2 * TILE)
NBS_INLINE int gram_x(int p) { return (p / HPIX) * HALF + (p % HALF); }
NBS_INLINE int gram_y(int p) { return (p % HPIX) / HALF; }

typedef struct {
    int n;
    int q0[2], q1[2];
} HalfSpan;

/* Pixels of the tile (origin x0, y0) that Gaussian re can reach, as half-row ranges, half-rows with
 * live[h * TILE + r] == 0 trimmed from both ends; returns the number of ranges. */
NBS_INLINE int gram_span(const Reach *re, int x0, int y0, const int32_t *live, HalfSpan *sp) {
    int r0, r1, c0, c1;
    sp->n = 0;
    if (!reach_box(re, x0, y0, &r0, &r1, &c0, &c1)) return 0;
    for (int h = c0 / HALF; h <= c1 / HALF; ++h) {
        int lo = r0, hi = r1;
        while (lo <= hi && !live[h * TILE + lo]) ++lo;
        while (hi >= lo && !live[h * TILE + hi]) --hi;
        if (lo > hi) continue;
        sp->q0[sp->n] = h * HPIX + lo * HALF;
        sp->q1[sp->n] = h * HPIX + (hi + 1) * HALF;
        sp->n++;
    }
    return sp->n;
}

/* live[h * TILE + r] = whether any flag of half-row (h, r) is nonzero. */
NBS_INLINE void gram_live(const int32_t *flags, int32_t *live) {
    for (int hr = 0; hr < NHALFROWS; ++hr) {
        int32_t any = 0;
        for (int c = 0; c < HALF; ++c) any |= flags[hr * HALF + c] != 0;
        live[hr] = any;
    }
}

NBS_INLINE void gram_pixels(const Scene *s, int t, float *px, float *py, int32_t *inside) {
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    for (int p = 0; p < TPIX; ++p) {
        const int x = x0 + gram_x(p), y = y0 + gram_y(p);
        px[p] = (float)x + 0.5f;
        py[p] = (float)y + 0.5f;
        inside[p] = (x < s->width) && (y < s->height);
    }
}
/* the Gram helpers are inlined into gram_tile, so they share its SIMD clone */
#define GRAM_INLINE NBS_INLINE

typedef struct {
    /* over the span, indexed by tile pixel: T before, alpha, dalpha/dsigma, dalpha/do, contributes */
    float tb[TPIX], al[TPIX], ds[TPIX], ef[TPIX];
    int32_t cm[TPIX];
    /* one Gaussian's packed pairs */
    float pw[TPIX], pt[TPIX], pra[TPIX], ptf[TPIX];
    float q[GRAM_Q][TPIX]; /* dalpha/ds */
    float u[TPIX];         /* colour weight of q q^T */
    float d2[TPIX];        /* (dD/dalpha)^2 */
    float dw[TPIX];        /* dD/dalpha * dD/dz */
    float wd[TPIX];        /* dD/dz: w, or w / A (normalised depth) */
} GramTerms;

typedef struct {
    int cap, start_cap;
    int32_t *pix;                 /* [cap] tile pixel of each pair */
    float *t_i, *alpha, *ds, *ef; /* [cap] */
    int32_t *start;               /* [start_cap] pairs of slot k: start[k] .. start[k + 1] - 1 */
} PairList;

typedef struct {
    float px[TPIX], py[TPIX], tf[TPIX];
    float dsum[TPIX], asum[TPIX]; /* sum_i w_i z_i and sum_i w_i = 1 - T_final (front-to-back sweep; the sum
                                   * keeps small coverages accurate, where 1 - T_final cancels) */
    float dn[TPIX], ia[TPIX]; /* normalised depth D / A and 1 / A per pixel (0 where A <= 1e-6) */
    float *after; /* [D][TPIX] sum_{j behind} w_j f_j */
} GramState;

#define DEPTH_ALPHA_EPS 1e-6f /* rasterize.ALPHA_EPS */

static int pairs_reserve(PairList *pl, int pairs, int slots) {
    if (pairs > pl->cap) {
        int cap = pl->cap > 0 ? pl->cap : 1 << 14;
        while (cap < pairs) cap *= 2;
        void *p[5] = {realloc(pl->pix, sizeof(int32_t) * (size_t)cap), realloc(pl->t_i, sizeof(float) * (size_t)cap),
                      realloc(pl->alpha, sizeof(float) * (size_t)cap), realloc(pl->ds, sizeof(float) * (size_t)cap),
                      realloc(pl->ef, sizeof(float) * (size_t)cap)};
        if (p[0]) pl->pix = (int32_t *)p[0];
        if (p[1]) pl->t_i = (float *)p[1];
        if (p[2]) pl->alpha = (float *)p[2];
        if (p[3]) pl->ds = (float *)p[3];
        if (p[4]) pl->ef = (float *)p[4];
        if (!p[0] || !p[1] || !p[2] || !p[3] || !p[4]) return 1;
        pl->cap = cap;
    }
    if (slots > pl->start_cap) {
        int32_t *st = (int32_t *)realloc(pl->start, sizeof(int32_t) * (size_t)slots);
        if (st == NULL) return 1;
        pl->start = st;
        pl->start_cap = slots;
    }
    return 0;
}

static void pairs_free(PairList *pl) {
    free(pl->pix);
    free(pl->t_i);
    free(pl->alpha);
    free(pl->ds);
    free(pl->ef);
    free(pl->start);
}

/* Front to back over tile t (forward_tile's arithmetic): records the pairs, leaves T_final in st->tf.
 * Returns 1 when out of memory. */
GRAM_INLINE int gram_forward_tile(const Scene *s, const Reach *reach, int t, GramState *st, GramTerms *gt,
                                  PairList *pl) {
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    float *restrict px = st->px, *restrict py = st->py, *restrict T = st->tf;
    float *restrict tb = gt->tb, *restrict al = gt->al, *restrict dsg = gt->ds, *restrict efs = gt->ef;
    int32_t *restrict cm = gt->cm;
    int32_t active[TPIX], inside[TPIX], live[NHALFROWS];
    if (pairs_reserve(pl, TPIX, count + 1)) return 1;
    gram_pixels(s, t, px, py, inside);
    int32_t n_active = 0;
    float *restrict dsum = st->dsum;
    for (int p = 0; p < TPIX; ++p) {
        T[p] = 1.0f;
        dsum[p] = 0.0f;
        st->asum[p] = 0.0f;
        active[p] = inside[p];
        n_active += active[p];
    }
    gram_live(active, live);
    const int C = s->D - 1;
    int n = 0, k = 0;
    for (; k < count && n_active > 0; ++k) {
        pl->start[k] = n;
        const int32_t gi = s->isect_gauss[start + k];
        const Splat g = load_splat(s, gi);
        HalfSpan sp;
        if (!gram_span(&reach[gi], x0, y0, live, &sp)) continue;
        if (n + TPIX > pl->cap && pairs_reserve(pl, n + TPIX, count + 1)) return 1;
        const float z = g.f[C];
        int32_t n_stopped = 0, any = 0;
        for (int i = 0; i < sp.n; ++i) {
#pragma omp simd reduction(+ : n_stopped) reduction(| : any)
            for (int p = sp.q0[i]; p < sp.q1[i]; ++p) {
                float dx = g.mx - px[p], dy = g.my - py[p];
                float sigma = 0.5f * (g.a * dx * dx + g.c * dy * dy) + g.b * dx * dy;
                float e = fast_expf(-sigma);
                float raw = g.o * e;
                float alpha = raw < ALPHA_MAX ? raw : ALPHA_MAX;
                int32_t ok = active[p] & (sigma >= 0.0f) & (raw >= ALPHA_MIN);
                float next_T = T[p] * (1.0f - alpha);
                int32_t stop = ok & (next_T <= T_STOP);
                int32_t contrib = ok & !stop;
                float m_free = raw <= ALPHA_MAX ? 1.0f : 0.0f; /* the 0.99 clamp has zero derivative */
                tb[p] = T[p];
                al[p] = alpha;
                dsg[p] = -m_free * raw;
                efs[p] = m_free * e;
                cm[p] = contrib;
                dsum[p] += contrib ? alpha * T[p] * z : 0.0f;
                st->asum[p] += contrib ? alpha * T[p] : 0.0f;
                T[p] = contrib ? next_T : T[p];
                active[p] = active[p] & !stop;
                n_stopped += stop;
                any |= contrib;
            }
        }
        n_active -= n_stopped;
        if (n_stopped) gram_live(active, live);
        if (!any) continue;
        const int n0 = n;
        for (int i = 0; i < sp.n; ++i) {
            for (int p = sp.q0[i]; p < sp.q1[i]; ++p) {
                pl->pix[n] = p;
                n += cm[p];
            }
        }
        for (int j = n0; j < n; ++j) {
            const int p = pl->pix[j];
            pl->t_i[j] = tb[p];
            pl->alpha[j] = al[p];
            pl->ds[j] = dsg[p];
            pl->ef[j] = efs[p];
        }
    }
    for (; k <= count; ++k) pl->start[k] = n;
    for (int p = 0; p < TPIX; ++p) {
        const float A = st->asum[p];
        const int ok = A > DEPTH_ALPHA_EPS;
        st->ia[p] = ok ? 1.0f / A : 0.0f;
        st->dn[p] = ok ? dsum[p] / A : 0.0f;
    }
    return 0;
}

/* On Gaussian g's n packed pairs (from j0): q, dC/dalpha per channel -> u, dD/dalpha -> d2, dw;
 * adds w f to the "behind" sums. */
GRAM_INLINE void gram_output_terms(const Scene *s, GramState *st, GramTerms *gt, const PairList *pl, int j0, int n,
                                     const Splat *g, const float *bg, int channel_sum, int depth_normalized) {
    const int C = s->D - 1;
    const float mx = g->mx, my = g->my, ca = g->a, cb = g->b, cc = g->c;
    const int32_t *restrict idx = pl->pix + j0;
    const float *restrict pti = pl->t_i + j0, *restrict pal = pl->alpha + j0;
    const float *restrict pds = pl->ds + j0, *restrict pef = pl->ef + j0;
    float *restrict pw = gt->pw, *restrict pt = gt->pt, *restrict pra = gt->pra, *restrict ptf = gt->ptf;
    float *restrict q0 = gt->q[0], *restrict q1 = gt->q[1], *restrict q2 = gt->q[2];
    float *restrict q3 = gt->q[3], *restrict q4 = gt->q[4], *restrict q5 = gt->q[5];
    float *restrict u = gt->u, *restrict d2 = gt->d2, *restrict dw = gt->dw, *restrict wd = gt->wd;
#pragma omp simd
    for (int j = 0; j < n; ++j) {
        const int p = idx[j];
        float dx = mx - st->px[p], dy = my - st->py[p], ds = pds[j];
        float a = pal[j];
        pt[j] = pti[j];
        pw[j] = a * pti[j];
        pra[j] = 1.0f / (1.0f - a);
        ptf[j] = st->tf[p];
        q0[j] = ds * (ca * dx + cb * dy);
        q1[j] = ds * (cc * dy + cb * dx);
        q2[j] = ds * 0.5f * dx * dx;
        q3[j] = ds * dx * dy;
        q4[j] = ds * 0.5f * dy * dy;
        q5[j] = pef[j];
        u[j] = 0.0f;
    }
    for (int d = 0; d < C; ++d) {
        const float fd = g->f[d], bd = bg[d];
        float *restrict af = st->after + (size_t)d * TPIX;
#pragma omp simd /* the pixels of one Gaussian's pairs are distinct: no dependence through af */
        for (int j = 0; j < n; ++j) {
            const int p = idx[j];
            float dc = fd * pt[j] - (af[p] + ptf[j] * bd) * pra[j];
            af[p] += pw[j] * fd;
            u[j] += channel_sum ? dc : dc * dc;
        }
    }
    if (channel_sum)
        for (int j = 0; j < n; ++j) u[j] *= u[j];
    const float z = g->f[C];
    float *restrict az = st->after + (size_t)C * TPIX;
    if (depth_normalized) {
#pragma omp simd
        for (int j = 0; j < n; ++j) {
            const int p = idx[j];
            const float ia = st->ia[p], zc = z - st->dn[p]; /* depths relative to D_n: no cancellation */
            float dd = (zc * pt[j] - az[p] * pra[j]) * ia;      /* az: sum_{j behind} w_j (z_j - D_n) */
            az[p] += pw[j] * zc;
            wd[j] = pw[j] * ia;
            d2[j] = dd * dd;
            dw[j] = dd * wd[j];
        }
    } else {
#pragma omp simd
        for (int j = 0; j < n; ++j) {
            const int p = idx[j];
            float dd = z * pt[j] - az[p] * pra[j];
            az[p] += pw[j] * z;
            wd[j] = pw[j];
            d2[j] = dd * dd;
            dw[j] = dd * pw[j];
        }
    }
    for (int j = n; j < ((n + GRAM_LANES - 1) & ~(GRAM_LANES - 1)); ++j) { /* zero padding for the reduction */
        for (int c = 0; c < GRAM_Q; ++c) gt->q[c][j] = 0.0f;
        u[j] = d2[j] = dw[j] = pw[j] = wd[j] = 0.0f;
    }
}

/* Row a of both 6x6 blocks over the n8 packed pairs (a multiple of GRAM_LANES, zero padded):
 * sum u q_a q_b and sum d2 q_a q_b for b >= a.  Fixed-width lane accumulators, few enough per pass
 * to stay in vector registers; no scalar epilogue. */
GRAM_INLINE float lane_sum(const float *v) {
    return ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]));
}

GRAM_INLINE void gram_reduce_block(const GramTerms *gt, int n8, int a, float *row) {
    const float *restrict u = gt->u, *restrict d2 = gt->d2;
    const float *restrict qa = gt->q[a];
    float sr[GRAM_Q][GRAM_LANES] = {{0.f}}, sd[GRAM_Q][GRAM_LANES] = {{0.f}};
    for (int j = 0; j < n8; j += GRAM_LANES) {
        for (int b = a; b < GRAM_Q; ++b) {
            const float *restrict qb = gt->q[b] + j;
            for (int l = 0; l < GRAM_LANES; ++l) {
                float qq = qa[j + l] * qb[l];
                sr[b][l] += u[j + l] * qq;
                sd[b][l] += d2[j + l] * qq;
            }
        }
    }
    const int off6 = a * GRAM_Q - a * (a - 1) / 2, off7 = 21 + a * (GRAM_Q + 1) - a * (a - 1) / 2;
    for (int b = a; b < GRAM_Q; ++b) {
        row[off6 + b - a] = lane_sum(sr[b]);
        row[off7 + b - a] = lane_sum(sd[b]);
    }
}

/* Last column of the depth Gram: sum dw q_a (entries (a, 6)), sum wd^2 (entry (6, 6)); and sum w^2 (row[49]). */
GRAM_INLINE void gram_reduce_cross(const GramTerms *gt, int n8, float *row) {
    const float *restrict dw = gt->dw, *restrict w = gt->pw, *restrict wd = gt->wd;
    float sx[GRAM_Q][GRAM_LANES] = {{0.f}}, sw[GRAM_LANES] = {0.f}, sd[GRAM_LANES] = {0.f};
    for (int j = 0; j < n8; j += GRAM_LANES) {
        for (int a = 0; a < GRAM_Q; ++a) {
            const float *restrict qa = gt->q[a] + j;
            for (int l = 0; l < GRAM_LANES; ++l) sx[a][l] += dw[j + l] * qa[l];
        }
        for (int l = 0; l < GRAM_LANES; ++l) {
            sw[l] += w[j + l] * w[j + l];
            sd[l] += wd[j + l] * wd[j + l];
        }
    }
    for (int a = 0; a < GRAM_Q; ++a) row[21 + a * (GRAM_Q + 1) - a * (a - 1) / 2 + GRAM_Q - a] = lane_sum(sx[a]);
    row[48] = lane_sum(sd);
    row[GRAM_ROW - 1] = lane_sum(sw);
}

/* Reduce the packed pairs into the Gram row (layout above). */
GRAM_INLINE void gram_reduce_row(const GramTerms *gt, int n8, float *row) {
    gram_reduce_block(gt, n8, 0, row);
    gram_reduce_block(gt, n8, 1, row);
    gram_reduce_block(gt, n8, 2, row);
    gram_reduce_block(gt, n8, 3, row);
    gram_reduce_block(gt, n8, 4, row);
    gram_reduce_block(gt, n8, 5, row);
    gram_reduce_cross(gt, n8, row);
}

HOT_CLONES
static int gram_tile(const Scene *s, const Reach *reach, int t, GramState *st, GramTerms *gt, PairList *pl,
                     const float *bg, int channel_sum, int depth_normalized, float *g_rows) {
    const int count = s->tile_offsets[t + 1] - s->tile_offsets[t];
    if (count == 0) return 0;
    if (gram_forward_tile(s, reach, t, st, gt, pl)) return 1;
    memset(st->after, 0, sizeof(float) * (size_t)s->D * TPIX);
    float *rows = g_rows + (int64_t)s->tile_offsets[t] * GRAM_ROW;
    for (int k = count - 1; k >= 0; --k) {
        const int j0 = pl->start[k], n = pl->start[k + 1] - j0;
        float *row = rows + (int64_t)k * GRAM_ROW;
        if (n == 0) {
            memset(row, 0, sizeof(float) * GRAM_ROW);
            continue;
        }
        const Splat g = load_splat(s, s->isect_gauss[s->tile_offsets[t] + k]);
        gram_output_terms(s, st, gt, pl, j0, n, &g, bg, channel_sum, depth_normalized);
        gram_reduce_row(gt, (n + GRAM_LANES - 1) & ~(GRAM_LANES - 1), row);
    }
    return 0;
}

/* features [N, D]: C = D - 1 colour channels then camera depth; bg [C]; channel_sum 0 (per_channel) or 1;
 * depth_normalized 0 (expected depth D) or 1 (D / A). Writes g_rows [M, GRAM_ROW]. Returns 0, 1 when out of
 * memory, 2 when D < 2 (no colour channel). */
int nbs_raster_gram(int N, int width, int height, int tiles_x, int tiles_y, const int32_t *tile_offsets,
                    const int32_t *isect_gauss, const float *means2d, const float *conics, const float *opacities,
                    const float *features, int D, const float *bg, int channel_sum, int depth_normalized,
                    float *g_rows, int num_threads) {
    const Scene s = {width, height, tiles_x, tiles_y, D, tile_offsets, isect_gauss,
                     means2d, conics, opacities, features};
    const int n_tiles = tiles_x * tiles_y;
    if (D < 2) return 2;
    Reach *reach = reach_table(&s, N, num_threads);
    if (reach == NULL) return 1;
    int failed = 0;
#pragma omp parallel NBS_THREADS(num_threads)
    {
        GramState *st = (GramState *)nbs_aligned_alloc(sizeof(GramState));
        GramTerms *gt = (GramTerms *)nbs_aligned_alloc(sizeof(GramTerms));
        float *after = (float *)nbs_aligned_alloc(sizeof(float) * (size_t)D * TPIX);
        PairList pl = {0, 0, NULL, NULL, NULL, NULL, NULL, NULL};
        if (st == NULL || gt == NULL || after == NULL) {
#pragma omp atomic write
            failed = 1;
        } else {
            st->after = after;
#pragma omp for schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) {
                if (gram_tile(&s, reach, t, st, gt, &pl, bg, channel_sum, depth_normalized, g_rows)) {
#pragma omp atomic write
                    failed = 1;
                }
            }
        }
        pairs_free(&pl);
        free(st);
        free(gt);
        free(after);
    }
    free(reach);
    return failed;
}

