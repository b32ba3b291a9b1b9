/* Tile binning (nbs_edge/splat/binning.py's result, bit for bit) and the per-Gaussian reduction of
 * per-intersection rows.
 *
 * Each visible Gaussian (radius > 0) covers the tiles floor((mean -+ extent) / TILE) (clamped to the grid,
 * float32 arithmetic as in binning.py).  Intersections are sorted by tile, then by depth (stable: equal
 * depths keep index order).  Besides the tile-major lists, the fill writes the transpose: for Gaussian g,
 * gauss_rows[gauss_offsets[g] .. gauss_offsets[g + 1] - 1] are the intersection rows it owns, so the
 * backward's rows can be summed per Gaussian in parallel, in a fixed order (deterministic for any thread
 * count).  The depth order comes from an LSD radix sort of the float bits (depths of visible Gaussians are
 * > near > 0, so the bit patterns order like the values).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nbs_common.h"

typedef struct {
    int32_t x0, x1, y0, y1; /* tile rectangle [x0, x1) x [y0, y1) */
} TileRect;

static inline float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

static inline TileRect tile_rect(const float *m, const float *e, int tiles_x, int tiles_y) {
    /* one rounding per operation, as torch's elementwise ops (the build disables FP contraction) */
    const float tile = (float)TILE;
    float lx = m[0] - e[0], hx = m[0] + e[0], ly = m[1] - e[1], hy = m[1] + e[1];
    lx = lx / tile;
    hx = hx / tile;
    ly = ly / tile;
    hy = hy / tile;
    hx = hx + 1.0f;
    hy = hy + 1.0f;
    TileRect r;
    r.x0 = (int32_t)clampf(floorf(lx), 0.0f, (float)tiles_x);
    r.x1 = (int32_t)clampf(floorf(hx), 0.0f, (float)tiles_x);
    r.y0 = (int32_t)clampf(floorf(ly), 0.0f, (float)tiles_y);
    r.y1 = (int32_t)clampf(floorf(hy), 0.0f, (float)tiles_y);
    return r;
}

static inline int64_t rect_size(TileRect r) {
    return (r.x1 > r.x0 && r.y1 > r.y0) ? (int64_t)(r.x1 - r.x0) * (r.y1 - r.y0) : 0;
}

/* tile_counts [tiles_x * tiles_y], gauss_counts [N]; returns the number of intersections M. */
int64_t nbs_bin_count(int N, const float *means2d, const float *extents, const int32_t *radii, int tiles_x,
                      int tiles_y, int32_t *tile_counts, int32_t *gauss_counts) {
    memset(tile_counts, 0, sizeof(int32_t) * (size_t)tiles_x * (size_t)tiles_y);
    int64_t total = 0;
    for (int g = 0; g < N; ++g) {
        gauss_counts[g] = 0;
        if (radii[g] <= 0) continue;
        const TileRect r = tile_rect(means2d + 2 * (int64_t)g, extents + 2 * (int64_t)g, tiles_x, tiles_y);
        const int64_t n = rect_size(r);
        if (n == 0) continue;
        gauss_counts[g] = (int32_t)n;
        total += n;
        for (int ty = r.y0; ty < r.y1; ++ty)
            for (int tx = r.x0; tx < r.x1; ++tx) tile_counts[ty * tiles_x + tx]++;
    }
    return total;
}

/* Stable LSD radix sort of idx[0..n) by the uint32 keys key[idx[i]] (3 passes of 11 bits). */
static int radix_sort(int32_t *idx, int n, const uint32_t *key) {
    int32_t *tmp = (int32_t *)malloc(sizeof(int32_t) * (size_t)(n > 0 ? n : 1));
    if (tmp == NULL) return 1;
    int32_t *src = idx, *dst = tmp;
    for (int shift = 0; shift < 32; shift += 11) {
        int32_t count[2049];
        memset(count, 0, sizeof(count));
        for (int i = 0; i < n; ++i) count[((key[src[i]] >> shift) & 2047) + 1]++;
        for (int d = 0; d < 2048; ++d) count[d + 1] += count[d];
        for (int i = 0; i < n; ++i) dst[count[(key[src[i]] >> shift) & 2047]++] = src[i];
        int32_t *t = src;
        src = dst;
        dst = t;
    }
    if (src != idx) memcpy(idx, src, sizeof(int32_t) * (size_t)n); /* 3 passes: result is in tmp */
    free(tmp);
    return 0;
}

/* From nbs_bin_count's counts: tile_offsets [T + 1], isect_gauss / isect_tile [M] (tile-major, depth order
 * inside a tile), gauss_offsets [N + 1] and gauss_rows [M] (the transpose).  Returns 0, or 1 when out of memory. */
int nbs_bin_fill(int N, const float *means2d, const float *extents, const int32_t *radii, const float *depths,
                 int tiles_x, int tiles_y, const int32_t *tile_counts, const int32_t *gauss_counts,
                 int32_t *tile_offsets, int32_t *isect_gauss, int32_t *isect_tile, int32_t *gauss_offsets,
                 int32_t *gauss_rows) {
    const int T = tiles_x * tiles_y;
    tile_offsets[0] = 0;
    for (int t = 0; t < T; ++t) tile_offsets[t + 1] = tile_offsets[t] + tile_counts[t];
    gauss_offsets[0] = 0;
    for (int g = 0; g < N; ++g) gauss_offsets[g + 1] = gauss_offsets[g] + gauss_counts[g];
    int32_t *order = (int32_t *)malloc(sizeof(int32_t) * (size_t)(N > 0 ? N : 1));
    int32_t *cursor = (int32_t *)malloc(sizeof(int32_t) * (size_t)(T > 0 ? T : 1));
    uint32_t *key = (uint32_t *)calloc((size_t)(N > 0 ? N : 1), sizeof(uint32_t));
    if (order == NULL || cursor == NULL || key == NULL) {
        free(order);
        free(cursor);
        free(key);
        return 1;
    }
    int n = 0;
    for (int g = 0; g < N; ++g) {
        if (gauss_counts[g] > 0) order[n++] = g;
        float d = depths[g];
        uint32_t bits;
        memcpy(&bits, &d, sizeof(bits));
        key[g] = bits; /* d > 0 for every visible Gaussian */
    }
    int failed = radix_sort(order, n, key);
    memcpy(cursor, tile_offsets, sizeof(int32_t) * (size_t)T);
    for (int i = 0; i < n && !failed; ++i) {
        const int g = order[i];
        const TileRect r = tile_rect(means2d + 2 * (int64_t)g, extents + 2 * (int64_t)g, tiles_x, tiles_y);
        int32_t k = gauss_offsets[g];
        for (int ty = r.y0; ty < r.y1; ++ty)
            for (int tx = r.x0; tx < r.x1; ++tx) {
                const int t = ty * tiles_x + tx;
                const int32_t row = cursor[t]++;
                isect_gauss[row] = g;
                isect_tile[row] = t;
                gauss_rows[k++] = row;
            }
    }
    free(order);
    free(cursor);
    free(key);
    return failed;
}

/* out [N, L] = per-Gaussian sums of rows [M, L] over gauss_rows (in that order). */
void nbs_reduce_rows(int N, int L, const int32_t *gauss_offsets, const int32_t *gauss_rows, const float *rows,
                     float *out, int num_threads) {
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int g = 0; g < N; ++g) {
        float acc[64];
        float *o = out + (int64_t)g * L;
        for (int j0 = 0; j0 < L; j0 += 64) {
            const int w = L - j0 < 64 ? L - j0 : 64;
            for (int j = 0; j < w; ++j) acc[j] = 0.0f;
            for (int k = gauss_offsets[g]; k < gauss_offsets[g + 1]; ++k) {
                const float *r = rows + (int64_t)gauss_rows[k] * L + j0;
                for (int j = 0; j < w; ++j) acc[j] += r[j];
            }
            for (int j = 0; j < w; ++j) o[j0 + j] = acc[j];
        }
    }
}
