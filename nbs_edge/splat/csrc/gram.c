/* FisherRF Gram mode of the compositing kernel (FISHERRF.md "Closed forms", nbs_edge/fisher/gram.py): per tile
 * it repeats the forward's sweep while recording each Gaussian's span, then walks them back to front and
 * writes one row of per-Gaussian Gram matrices per intersection. */
#include "tile.h"

/* FMA in the AVX2 / AVX-512 clones (the composite's SIMD builds do the same): results differ from the portable
 * clone at float rounding */
#pragma GCC optimize("fp-contract=fast")

int nbs_raster_simd_level(void); /* raster.c */
extern int32_t nbs_raster_isa_cap;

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
 * T_i, alpha, dalpha/d(sigma, o) and whether the pair contributes over each Gaussian's span (SpanRecords);
 * a back-to-front walk over the records then builds the "behind" sums and reduces each Gaussian's
 * contributing pairs into its row.  T_i is the forward's, not reconstructed by division. */
#define GRAM_Q 6
#define GRAM_PAD 16 /* the factor arrays are zero padded to a multiple of this (TPIX is one) */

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
    /* one Gaussian's span, indexed by its position in the span (pixel order, ranges one after another) */
    float pw[TPIX], pt[TPIX], pra[TPIX], mk[TPIX];
    float q[GRAM_Q][TPIX];  /* dalpha/ds, then v = sqrt(u) q (u q q^T = v v^T), 0 off the contributing pairs */
    float gq[GRAM_Q][TPIX]; /* dD/dalpha q (the depth Gram's first six entries of g) */
    float u[TPIX];          /* colour weight of q q^T */
    float dd[TPIX];         /* dD/dalpha */
    float wd[TPIX];         /* dD/dz: w, or w / A (normalised depth); 0 off the contributing pairs */
} GramTerms;

/* Per tile: for each slot k whose span holds a contributing pair, its span and one record per span pixel
 * (T before the pair where it contributes, else -1; e = exp(-sigma), from which the backward recomputes
 * alpha and its derivatives with the sweep's arithmetic), the ranges' pixels one after another. Kept
 * dense over the span (not packed to the contributing pairs) so that the backward walk reads and writes the
 * per-pixel sums contiguously. */
typedef struct {
    int cap, start_cap;
    float *t_i, *ef; /* [cap] */
    int32_t *start;                     /* [start_cap] records of slot k: start[k] .. start[k + 1] - 1 */
    HalfSpan *span;                     /* [start_cap] span of slot k (n = 0: no contributing pair) */
} SpanRecords;

typedef struct {
    float px[TPIX], py[TPIX], tf[TPIX];
    float dsum[TPIX], asum[TPIX]; /* sum_i w_i z_i and sum_i w_i = 1 - T_final (front-to-back sweep; the sum
                                   * keeps small coverages accurate, where 1 - T_final cancels) */
    float dn[TPIX], ia[TPIX]; /* normalised depth D / A and 1 / A per pixel (0 where A <= 1e-6) */
    float *after; /* [D][TPIX] sum_{j behind} w_j f_j */
} GramState;

#define DEPTH_ALPHA_EPS 1e-6f /* rasterize.ALPHA_EPS */
#define RECORD_ARRAYS 2

static int records_reserve(SpanRecords *rec, int records, int slots) {
    if (records > rec->cap) {
        int cap = rec->cap > 0 ? rec->cap : 1 << 14;
        while (cap < records) cap *= 2;
        float **arrays[RECORD_ARRAYS] = {&rec->t_i, &rec->ef};
        int failed = 0;
        for (int i = 0; i < RECORD_ARRAYS; ++i) {
            float *p = (float *)realloc(*arrays[i], sizeof(float) * (size_t)cap);
            if (p == NULL) failed = 1;
            else *arrays[i] = p;
        }
        if (failed) return 1;
        rec->cap = cap;
    }
    if (slots > rec->start_cap) {
        int32_t *st = (int32_t *)realloc(rec->start, sizeof(int32_t) * (size_t)slots);
        if (st != NULL) rec->start = st;
        HalfSpan *sp = (HalfSpan *)realloc(rec->span, sizeof(HalfSpan) * (size_t)slots);
        if (sp != NULL) rec->span = sp;
        if (st == NULL || sp == NULL) return 1;
        rec->start_cap = slots;
    }
    return 0;
}

static void records_free(SpanRecords *rec) {
    free(rec->t_i);
    free(rec->ef);
    free(rec->start);
    free(rec->span);
}

/* Front to back over tile t (forward_tile's arithmetic): records the spans, leaves T_final in st->tf.
 * Returns 1 when out of memory. */
GRAM_INLINE int gram_forward_tile(const Scene *s, const Reach *reach, int t, GramState *st, SpanRecords *rec) {
    const int start = s->tile_offsets[t], count = s->tile_offsets[t + 1] - start;
    const int x0 = (t % s->tiles_x) * TILE, y0 = (t / s->tiles_x) * TILE;
    float *restrict px = st->px, *restrict py = st->py, *restrict T = st->tf;
    int32_t active[TPIX], inside[TPIX], live[NHALFROWS];
    if (records_reserve(rec, TPIX, count + 1)) return 1;
    gram_pixels(s, t, px, py, inside);
    int32_t n_active = 0;
    float *restrict dsum = st->dsum, *restrict asum = st->asum;
    for (int p = 0; p < TPIX; ++p) {
        T[p] = 1.0f;
        dsum[p] = 0.0f;
        asum[p] = 0.0f;
        active[p] = inside[p];
        n_active += active[p];
    }
    gram_live(active, live);
    const int C = s->D - 1;
    int n = 0, k = 0;
    for (; k < count && n_active > 0; ++k) {
        rec->start[k] = n;
        rec->span[k].n = 0;
        const int32_t gi = s->isect_gauss[start + k];
        const Splat g = load_splat(s, gi);
        HalfSpan sp;
        if (!gram_span(&reach[gi], x0, y0, live, &sp)) continue;
        if (n + TPIX > rec->cap && records_reserve(rec, n + TPIX, count + 1)) return 1;
        const float z = g.f[C];
        int32_t n_stopped = 0, any = 0, j = n;
        for (int i = 0; i < sp.n; ++i) {
            float *restrict rt = rec->t_i + j - sp.q0[i], *restrict re = rec->ef + j - sp.q0[i];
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
                rt[p] = contrib ? T[p] : -1.0f;
                re[p] = e;
                dsum[p] += contrib ? alpha * T[p] * z : 0.0f;
                asum[p] += contrib ? alpha * T[p] : 0.0f;
                T[p] = contrib ? next_T : T[p];
                active[p] = active[p] & !stop;
                n_stopped += stop;
                any |= contrib;
            }
            j += sp.q1[i] - sp.q0[i];
        }
        n_active -= n_stopped;
        if (n_stopped) gram_live(active, live);
        if (!any) continue; /* no contributing pair: its records are dropped (the next slot writes over them) */
        rec->span[k] = sp;
        n = j;
    }
    for (; k <= count; ++k) {
        rec->start[k] = n;
        if (k < count) rec->span[k].n = 0;
    }
    for (int p = 0; p < TPIX; ++p) {
        const float A = asum[p];
        const int ok = A > DEPTH_ALPHA_EPS;
        st->ia[p] = ok ? 1.0f / A : 0.0f;
        st->dn[p] = ok ? dsum[p] / A : 0.0f;
    }
    return 0;
}

/* On Gaussian g's span records (from j0, span sp): q, dC/dalpha per channel -> u, dD/dalpha -> dd, then the
 * reduction's factors v = sqrt(u) q and g = dD/dalpha q (0 off the contributing pairs); adds w f to the
 * "behind" sums. Returns the span's length. */
GRAM_INLINE int gram_output_terms(const Scene *s, GramState *st, GramTerms *gt, const SpanRecords *rec, int j0,
                                  const HalfSpan *sp, const Splat *g, const float *bg, int channel_sum,
                                  int depth_normalized) {
    const int C = s->D - 1;
    const float mx = g->mx, my = g->my, ca = g->a, cb = g->b, cc = g->c, op = g->o;
    const float *restrict px = st->px, *restrict py = st->py, *restrict tf = st->tf;
    float *restrict pw = gt->pw, *restrict pt = gt->pt, *restrict pra = gt->pra, *restrict mk = gt->mk;
    float *restrict q0 = gt->q[0], *restrict q1 = gt->q[1], *restrict q2 = gt->q[2];
    float *restrict q3 = gt->q[3], *restrict q4 = gt->q[4], *restrict q5 = gt->q[5];
    float *restrict u = gt->u, *restrict dd = gt->dd, *restrict wd = gt->wd;
    int off[2], len = 0;
    for (int i = 0; i < sp->n; ++i) {
        off[i] = len - sp->q0[i]; /* span position of pixel p in range i: p + off[i] */
        len += sp->q1[i] - sp->q0[i];
    }
    for (int i = 0; i < sp->n; ++i) {
        const int o = off[i], r = j0 + o;
        const float *restrict rt = rec->t_i + r, *restrict ref = rec->ef + r;
#pragma omp simd
        for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
            const float ti = rt[p], e = ref[p], raw = op * e; /* the sweep's alpha, bit for bit */
            const float m = ti > 0.0f ? 1.0f : 0.0f, a = raw < ALPHA_MAX ? raw : ALPHA_MAX;
            const float m_free = raw <= ALPHA_MAX ? 1.0f : 0.0f; /* the 0.99 clamp has zero derivative */
            const float ds = -m_free * raw;
            const float dx = mx - px[p], dy = my - py[p];
            pt[p + o] = ti;
            pw[p + o] = m * a * ti;
            pra[p + o] = 1.0f / (1.0f - a);
            mk[p + o] = m;
            q0[p + o] = ds * (ca * dx + cb * dy);
            q1[p + o] = ds * (cc * dy + cb * dx);
            q2[p + o] = ds * 0.5f * dx * dx;
            q3[p + o] = ds * dx * dy;
            q4[p + o] = ds * 0.5f * dy * dy;
            q5[p + o] = m_free * e;
            u[p + o] = 0.0f;
        }
    }
    for (int d = 0; d < C; ++d) {
        const float fd = g->f[d], bd = bg[d];
        float *restrict af = st->after + (size_t)d * TPIX;
        for (int i = 0; i < sp->n; ++i) {
            const int o = off[i];
#pragma omp simd
            for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
                const float dc = fd * pt[p + o] - (af[p] + tf[p] * bd) * pra[p + o];
                af[p] += pw[p + o] * fd;
                u[p + o] += channel_sum ? dc : dc * dc;
            }
        }
    }
    const float z = g->f[C];
    float *restrict az = st->after + (size_t)C * TPIX;
    const float *restrict ia = st->ia, *restrict dn = st->dn;
    for (int i = 0; i < sp->n; ++i) {
        const int o = off[i];
        if (depth_normalized) {
#pragma omp simd
            for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
                const float zc = z - dn[p]; /* depths relative to D_n: no cancellation */
                dd[p + o] = (zc * pt[p + o] - az[p] * pra[p + o]) * ia[p]; /* az: sum_{j behind} w_j (z_j - D_n) */
                az[p] += pw[p + o] * zc;
                wd[p + o] = pw[p + o] * ia[p];
            }
        } else {
#pragma omp simd
            for (int p = sp->q0[i]; p < sp->q1[i]; ++p) {
                dd[p + o] = z * pt[p + o] - az[p] * pra[p + o];
                az[p] += pw[p + o] * z;
                wd[p + o] = pw[p + o];
            }
        }
    }
    /* u q q^T = v v^T with v = sqrt(u) q; channel_sum: u = s^2 with s = sum_k dC_k/dalpha, v = s q */
#pragma omp simd
    for (int j = 0; j < len; ++j) {
        const float m = mk[j];
        const float su = m * (channel_sum ? u[j] : sqrtf(u[j])), dj = m * dd[j];
        gt->gq[0][j] = dj * q0[j];
        gt->gq[1][j] = dj * q1[j];
        gt->gq[2][j] = dj * q2[j];
        gt->gq[3][j] = dj * q3[j];
        gt->gq[4][j] = dj * q4[j];
        gt->gq[5][j] = dj * q5[j];
        q0[j] *= su;
        q1[j] *= su;
        q2[j] *= su;
        q3[j] *= su;
        q4[j] *= su;
        q5[j] *= su;
    }
    for (int j = len; j < ((len + GRAM_PAD - 1) & ~(GRAM_PAD - 1)); ++j) { /* zero padding: AVX-512 reduction */
        for (int c = 0; c < GRAM_Q; ++c) gt->q[c][j] = gt->gq[c][j] = 0.0f;
        pw[j] = wd[j] = 0.0f;
    }
    return len;
}

/* The Gram row from the span records: sums of products of the reduction's factors (v = sqrt(u) q, g = dD/dalpha q,
 * wd, w), one scalar sum per entry reduced by the vectoriser (omp simd reduction), in passes of at most 11 sums
 * so that the accumulators stay in vector registers. Entry offsets: colour (a, b) at a * 6 - a (a - 1) / 2
 * + b - a, depth (a, b) at 21 + a * 7 - a (a - 1) / 2 + b - a. */
#define V(a) gt->q[a]
#define G(a) gt->gq[a]

/* Upper-triangle rows a0 and a0 + 1 (or a0 .. 5) of the 6x6 Gram of x: sum x_a x_b, b >= a. */
GRAM_INLINE void gram_rows_01(const float *restrict x0, const float *restrict x1, const float *restrict x2,
                              const float *restrict x3, const float *restrict x4, const float *restrict x5, int n,
                              float *out) {
    float s00 = 0, s01 = 0, s02 = 0, s03 = 0, s04 = 0, s05 = 0, s11 = 0, s12 = 0, s13 = 0, s14 = 0, s15 = 0;
#pragma omp simd reduction(+ : s00, s01, s02, s03, s04, s05, s11, s12, s13, s14, s15)
    for (int j = 0; j < n; ++j) {
        const float a0 = x0[j], a1 = x1[j], a2 = x2[j], a3 = x3[j], a4 = x4[j], a5 = x5[j];
        s00 += a0 * a0;
        s01 += a0 * a1;
        s02 += a0 * a2;
        s03 += a0 * a3;
        s04 += a0 * a4;
        s05 += a0 * a5;
        s11 += a1 * a1;
        s12 += a1 * a2;
        s13 += a1 * a3;
        s14 += a1 * a4;
        s15 += a1 * a5;
    }
    out[0] = s00, out[1] = s01, out[2] = s02, out[3] = s03, out[4] = s04, out[5] = s05;
    out[6] = s11, out[7] = s12, out[8] = s13, out[9] = s14, out[10] = s15;
}

/* Rows 2 .. 5 of the same triangle (10 entries, written at out[0 .. 9] in row-major order). */
GRAM_INLINE void gram_rows_2345(const float *restrict x2, const float *restrict x3, const float *restrict x4,
                                const float *restrict x5, int n, float *out) {
    float s22 = 0, s23 = 0, s24 = 0, s25 = 0, s33 = 0, s34 = 0, s35 = 0, s44 = 0, s45 = 0, s55 = 0;
#pragma omp simd reduction(+ : s22, s23, s24, s25, s33, s34, s35, s44, s45, s55)
    for (int j = 0; j < n; ++j) {
        const float a2 = x2[j], a3 = x3[j], a4 = x4[j], a5 = x5[j];
        s22 += a2 * a2;
        s23 += a2 * a3;
        s24 += a2 * a4;
        s25 += a2 * a5;
        s33 += a3 * a3;
        s34 += a3 * a4;
        s35 += a3 * a5;
        s44 += a4 * a4;
        s45 += a4 * a5;
        s55 += a5 * a5;
    }
    out[0] = s22, out[1] = s23, out[2] = s24, out[3] = s25, out[4] = s33;
    out[5] = s34, out[6] = s35, out[7] = s44, out[8] = s45, out[9] = s55;
}

/* Reduce the packed pairs into the Gram row (layout above). */
GRAM_INLINE void gram_reduce_row(const GramTerms *gt, int n, float *row) {
    float r[11], d[11];
    gram_rows_01(V(0), V(1), V(2), V(3), V(4), V(5), n, r);
    gram_rows_2345(V(2), V(3), V(4), V(5), n, row + 11);
    memcpy(row, r, sizeof(float) * 11); /* colour rows 0, 1: entries 0 .. 10; rows 2 .. 5: 11 .. 20 */
    gram_rows_01(G(0), G(1), G(2), G(3), G(4), G(5), n, d);
    float t[10];
    gram_rows_2345(G(2), G(3), G(4), G(5), n, t);
    /* depth 7x7 rows: a = 0 at 21 (7 entries), 1 at 28 (6), 2 at 34 (5), 3 at 39 (4), 4 at 43 (3), 5 at 46 (2),
     * 6 at 48; the 6x6 part of row a, then the cross entry (a, 6) */
    float x0 = 0, x1 = 0, x2 = 0, x3 = 0, x4 = 0, x5 = 0, x6 = 0, w2 = 0;
    const float *restrict g0 = G(0), *restrict g1 = G(1), *restrict g2 = G(2), *restrict g3 = G(3);
    const float *restrict g4 = G(4), *restrict g5 = G(5), *restrict wd = gt->wd, *restrict w = gt->pw;
#pragma omp simd reduction(+ : x0, x1, x2, x3, x4, x5, x6, w2)
    for (int j = 0; j < n; ++j) {
        const float c = wd[j];
        x0 += g0[j] * c;
        x1 += g1[j] * c;
        x2 += g2[j] * c;
        x3 += g3[j] * c;
        x4 += g4[j] * c;
        x5 += g5[j] * c;
        x6 += c * c;
        w2 += w[j] * w[j];
    }
    float *dr = row + 21;
    memcpy(dr, d, sizeof(float) * 6), dr[6] = x0;          /* row 0: (0, 0..5), (0, 6) */
    memcpy(dr + 7, d + 6, sizeof(float) * 5), dr[12] = x1; /* row 1 */
    memcpy(dr + 13, t, sizeof(float) * 4), dr[17] = x2;    /* row 2 */
    memcpy(dr + 18, t + 4, sizeof(float) * 3), dr[21] = x3;
    memcpy(dr + 22, t + 7, sizeof(float) * 2), dr[24] = x4;
    dr[25] = t[9], dr[26] = x5;
    dr[27] = x6;
    row[GRAM_ROW - 1] = w2;
}
#undef V
#undef G

#if NBS_CLONES
#include <immintrin.h>
/* gram_reduce_row with AVX-512 intrinsics: 16-lane accumulators over the zero-padded factor arrays, one
 * register-to-register horizontal sum per entry (GCC's omp simd reductions go through the stack lane by
 * lane). Same sums, added in another order. */
__attribute__((target("avx512f,avx512dq,fma"))) static void gram_reduce_row_v4(const GramTerms *gt, int n,
                                                                               float *row) {
    const int n16 = (n + GRAM_PAD - 1) & ~(GRAM_PAD - 1);
    for (int pass = 0; pass < 2; ++pass) { /* colour v, then depth g: the upper triangle of the 6x6 Gram */
        const float(*x)[TPIX] = pass == 0 ? gt->q : gt->gq;
        __m512 acc[21];
        for (int e = 0; e < 21; ++e) acc[e] = _mm512_setzero_ps();
        for (int j = 0; j < n16; j += 16) {
            __m512 v[GRAM_Q];
            for (int a = 0; a < GRAM_Q; ++a) v[a] = _mm512_loadu_ps(x[a] + j);
            for (int a = 0, e = 0; a < GRAM_Q; ++a)
                for (int b = a; b < GRAM_Q; ++b, ++e) acc[e] = _mm512_fmadd_ps(v[a], v[b], acc[e]);
        }
        for (int a = 0, e = 0; a < GRAM_Q; ++a)
            for (int b = a; b < GRAM_Q; ++b, ++e) {
                const float total = _mm512_reduce_add_ps(acc[e]);
                if (pass == 0) row[e] = total;
                else row[21 + a * (GRAM_Q + 1) - a * (a - 1) / 2 + b - a] = total;
            }
    }
    __m512 cx[GRAM_Q], c66 = _mm512_setzero_ps(), cw = _mm512_setzero_ps();
    for (int a = 0; a < GRAM_Q; ++a) cx[a] = _mm512_setzero_ps();
    for (int j = 0; j < n16; j += 16) {
        const __m512 wd = _mm512_loadu_ps(gt->wd + j), w = _mm512_loadu_ps(gt->pw + j);
        for (int a = 0; a < GRAM_Q; ++a) cx[a] = _mm512_fmadd_ps(_mm512_loadu_ps(gt->gq[a] + j), wd, cx[a]);
        c66 = _mm512_fmadd_ps(wd, wd, c66);
        cw = _mm512_fmadd_ps(w, w, cw);
    }
    for (int a = 0; a < GRAM_Q; ++a) row[21 + a * (GRAM_Q + 1) - a * (a - 1) / 2 + GRAM_Q - a] = _mm512_reduce_add_ps(cx[a]);
    row[48] = _mm512_reduce_add_ps(c66);
    row[GRAM_ROW - 1] = _mm512_reduce_add_ps(cw);
}
#endif

HOT_CLONES
static int gram_tile(const Scene *s, const Reach *reach, int t, GramState *st, GramTerms *gt, SpanRecords *rec,
                     const float *bg, int channel_sum, int depth_normalized, int use_v4, float *g_rows) {
    const int count = s->tile_offsets[t + 1] - s->tile_offsets[t];
    if (count == 0) return 0;
    if (gram_forward_tile(s, reach, t, st, rec)) return 1;
    memset(st->after, 0, sizeof(float) * (size_t)s->D * TPIX);
    float *rows = g_rows + (int64_t)s->tile_offsets[t] * GRAM_ROW;
    for (int k = count - 1; k >= 0; --k) {
        float *row = rows + (int64_t)k * GRAM_ROW;
        if (rec->span[k].n == 0) {
            memset(row, 0, sizeof(float) * GRAM_ROW);
            continue;
        }
        const Splat g = load_splat(s, s->isect_gauss[s->tile_offsets[t] + k]);
        const int len = gram_output_terms(s, st, gt, rec, rec->start[k], &rec->span[k], &g, bg, channel_sum,
                                          depth_normalized);
#if NBS_CLONES
        if (use_v4) {
            gram_reduce_row_v4(gt, len, row);
            continue;
        }
#endif
        (void)use_v4;
        gram_reduce_row(gt, len, row);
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
    const int level = nbs_raster_simd_level(), use_v4 = (level < nbs_raster_isa_cap ? level : nbs_raster_isa_cap) >= 2;
    Reach *reach = reach_table(&s, N, num_threads);
    if (reach == NULL) return 1;
    int failed = 0;
#pragma omp parallel NBS_THREADS(num_threads)
    {
        GramState *st = (GramState *)nbs_aligned_alloc(sizeof(GramState));
        GramTerms *gt = (GramTerms *)nbs_aligned_alloc(sizeof(GramTerms));
        float *after = (float *)nbs_aligned_alloc(sizeof(float) * (size_t)D * TPIX);
        SpanRecords rec = {0, 0, NULL, NULL, NULL, NULL};
        if (st == NULL || gt == NULL || after == NULL) {
#pragma omp atomic write
            failed = 1;
        } else {
            st->after = after;
#pragma omp for schedule(dynamic, 1)
            for (int t = 0; t < n_tiles; ++t) {
                if (gram_tile(&s, reach, t, st, gt, &rec, bg, channel_sum, depth_normalized, use_v4, g_rows)) {
#pragma omp atomic write
                    failed = 1;
                }
            }
        }
        records_free(&rec);
        free(st);
        free(gt);
        free(after);
    }
    free(reach);
    return failed;
}

