/* The image losses of a training step in one native pass, values and gradients (nbs_edge/splat/losses.py is the
 * reference, term by term):
 *   l1     = mean over valid pixels and channels of |x - y|                     (rgb [H, W, C])
 *   ssim   = mean over the (H-10) x (W-10) 'valid' windows and channels of the SSIM map (11-tap Gaussian,
 *            sigma 1.5, data range 1); the caller's D-SSIM term is 1 - ssim
 *   depth  = pearson: 1 - corr(d, t) over valid target pixels, mse: mean (d - t)^2, l1: mean |d - t|
 *   tv     = mean |horizontal difference| + mean |vertical difference| of d
 *   normal = mean over masked pixels of |n - n_t|_1 + 1 - n . n_t               (normals [H, W, 3])
 *   bce    = mean over valid pixels of BCE-with-logits(logit, mask target)      (mask logit [H, W])
 * The gradient of each value w.r.t. its prediction is written beside it, so the backward is a weighted sum.
 * SSIM's window means are separable 'valid' filters (rows, then columns); its gradient is the transposed
 * filter of three per-window maps (dS/dmu_x, dS/dE[x^2], dS/dE[xy]). Double accumulators, float32 maps.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nbs_common.h"

#define WIN 11
#define SSIM_C1 (0.01 * 0.01)
#define SSIM_C2 (0.03 * 0.03)

static void gauss_window(double *g) {
    double s = 0.0;
    for (int k = 0; k < WIN; ++k) {
        const double x = k - WIN / 2;
        g[k] = exp(-(x * x) / (2.0 * 1.5 * 1.5));
        s += g[k];
    }
    for (int k = 0; k < WIN; ++k) g[k] /= s;
}

/* 'valid' separable filter of src [H][W] (row stride W) -> dst [H-10][W-10]; tmp [H][W-10]. */
HOT_CLONES
static void filter_valid(const float *src, int H, int W, const float *g, float *tmp, float *dst) {
    const int w = W - (WIN - 1), h = H - (WIN - 1);
    for (int i = 0; i < H; ++i) {
        const float *s = src + (int64_t)i * W;
        float *t = tmp + (int64_t)i * w;
        for (int j = 0; j < w; ++j) t[j] = 0.0f;
        for (int k = 0; k < WIN; ++k) {
            const float gk = g[k];
#pragma omp simd
            for (int j = 0; j < w; ++j) t[j] += gk * s[j + k];
        }
    }
    for (int i = 0; i < h; ++i) {
        float *d = dst + (int64_t)i * w;
        for (int j = 0; j < w; ++j) d[j] = 0.0f;
        for (int k = 0; k < WIN; ++k) {
            const float gk = g[k], *t = tmp + (int64_t)(i + k) * w;
#pragma omp simd
            for (int j = 0; j < w; ++j) d[j] += gk * t[j];
        }
    }
}

/* Transpose of filter_valid: src [H-10][W-10] -> dst [H][W] (dst = G_rows^T (src G_cols^T)); tmp [H][W-10]. */
HOT_CLONES
static void filter_valid_t(const float *src, int H, int W, const float *g, float *tmp, float *dst) {
    const int w = W - (WIN - 1), h = H - (WIN - 1);
    memset(tmp, 0, sizeof(float) * (size_t)H * w);
    for (int i = 0; i < h; ++i) {
        const float *s = src + (int64_t)i * w;
        for (int k = 0; k < WIN; ++k) {
            const float gk = g[k];
            float *t = tmp + (int64_t)(i + k) * w;
#pragma omp simd
            for (int j = 0; j < w; ++j) t[j] += gk * s[j];
        }
    }
    memset(dst, 0, sizeof(float) * (size_t)H * W);
    for (int i = 0; i < H; ++i) {
        const float *t = tmp + (int64_t)i * w;
        float *d = dst + (int64_t)i * W;
        for (int k = 0; k < WIN; ++k) {
            const float gk = g[k];
#pragma omp simd
            for (int j = 0; j < w; ++j) d[j + k] += gk * t[j];
        }
    }
}

/* SSIM of channel planes x, y [H][W]: returns the sum of the SSIM map, writes d(sum)/dx into gx [H][W].
 * work: 13 planes of H * W floats. */
HOT_CLONES
static double ssim_plane(const float *x, const float *y, int H, int W, const float *g, float *work, float *gx) {
    const int64_t P = (int64_t)H * W;
    const int w = W - (WIN - 1), h = H - (WIN - 1);
    const int64_t Q = (int64_t)h * w;
    float *xx = work, *xy = work + P, *yy = work + 2 * P, *tmp = work + 3 * P;
    float *mx = work + 4 * P, *my = mx + Q, *exx = my + Q, *exy = exx + Q, *eyy = exy + Q;
    float *A = work + 9 * P, *B = A + Q, *Cc = B + Q, *t2 = work + 12 * P;
    for (int64_t p = 0; p < P; ++p) {
        xx[p] = x[p] * x[p];
        xy[p] = x[p] * y[p];
        yy[p] = y[p] * y[p];
    }
    filter_valid(x, H, W, g, tmp, mx);
    filter_valid(y, H, W, g, tmp, my);
    filter_valid(xx, H, W, g, tmp, exx);
    filter_valid(xy, H, W, g, tmp, exy);
    filter_valid(yy, H, W, g, tmp, eyy);
    double total = 0.0;
    for (int i = 0; i < h; ++i) {
        float row = 0.0f;
#pragma omp simd reduction(+ : row)
        for (int j = 0; j < w; ++j) {
            const int64_t q = (int64_t)i * w + j;
            const float mux = mx[q], muy = my[q];
            const float n1 = 2.0f * mux * muy + (float)SSIM_C1, n2 = 2.0f * (exy[q] - mux * muy) + (float)SSIM_C2;
            const float d1 = mux * mux + muy * muy + (float)SSIM_C1;
            const float d2 = (exx[q] - mux * mux) + (eyy[q] - muy * muy) + (float)SSIM_C2;
            const float inv = 1.0f / (d1 * d2), S = n1 * n2 * inv;
            row += S;
            A[q] = 2.0f * muy * (n2 - n1) * inv - S * 2.0f * mux * (d2 - d1) * inv; /* dS/dmu_x */
            B[q] = -S / d2;                                                         /* dS/dE[x^2] */
            Cc[q] = 2.0f * n1 * inv;                                                /* dS/dE[xy] */
        }
        total += row;
    }
    filter_valid_t(A, H, W, g, tmp, gx);
    filter_valid_t(B, H, W, g, tmp, t2);
    for (int64_t p = 0; p < P; ++p) gx[p] += 2.0f * x[p] * t2[p];
    filter_valid_t(Cc, H, W, g, tmp, t2);
    for (int64_t p = 0; p < P; ++p) gx[p] += y[p] * t2[p];
    return total;
}

/* normal and mask-BCE terms (see the top of the file); their gradients into g_normal [H, W, 3], g_bce [H, W]. */
static void normal_bce(int64_t P, const float *normals, const float *normal_target, const uint8_t *normal_mask,
                       const float *logit, const float *mask_target, const uint8_t *valid, float *out_terms,
                       float *g_normal, float *g_bce) {
    out_terms[4] = out_terms[5] = 0.0f;
    if (normals != NULL) {
        double n = 0.0, acc = 0.0;
        for (int64_t p = 0; p < P; ++p) n += normal_mask == NULL || normal_mask[p];
        const double inv = 1.0 / fmax(n, 1.0);
        for (int64_t p = 0; p < P; ++p) {
            const int v = normal_mask == NULL || normal_mask[p];
            double l1 = 0.0, cos = 0.0;
            for (int c = 0; c < 3; ++c) {
                const float a = normals[3 * p + c], b = normal_target[3 * p + c], d = a - b;
                l1 += fabs(d);
                cos += (double)a * b;
                g_normal[3 * p + c] = v ? (float)((((d > 0.0f) - (d < 0.0f)) - b) * inv) : 0.0f;
            }
            acc += v ? l1 + (1.0 - cos) : 0.0;
        }
        out_terms[4] = (float)(acc * inv);
    }
    if (logit != NULL) {
        double n = 0.0, acc = 0.0;
        for (int64_t p = 0; p < P; ++p) n += valid == NULL || valid[p];
        const double inv = 1.0 / fmax(n, 1.0);
        for (int64_t p = 0; p < P; ++p) {
            const int v = valid == NULL || valid[p];
            const double x = logit[p], z = mask_target[p];
            acc += v ? (x > 0.0 ? x : 0.0) - x * z + log1p(exp(-fabs(x))) : 0.0;
            g_bce[p] = v ? (float)((1.0 / (1.0 + exp(-x)) - z) * inv) : 0.0f;
        }
        out_terms[5] = (float)(acc * inv);
    }
}

/* rgb_pred, rgb_target [H, W, C] (pixel-major), valid [H, W] uint8 or NULL; depth, depth_target [H, W] (depth may
 * be NULL: no depth terms; depth_target NULL: TV only), depth_mode 0 none 1 pearson 2 mse 3 l1; depth_mask [H, W]
 * uint8 or NULL (ANDed with the target's validity: finite and > 0).
 * normals, normal_target [H, W, 3] and normal_mask [H, W] uint8 (or NULL: no normal term); logit, mask_target
 * [H, W] (or NULL: no BCE term; BCE uses `valid`).
 * out_terms [6] = l1, ssim, depth, tv, normal, bce; grads: g_l1, g_ssim [H, W, C], g_depth, g_tv [H, W],
 * g_normal [H, W, 3], g_bce [H, W].
 * Returns 0, or 1 when out of memory, 2 when the image is smaller than the SSIM window (or C > 64). */
int nbs_image_losses(int H, int W, int C, const float *rgb_pred, const float *rgb_target, const uint8_t *valid,
                     const float *depth, const float *depth_target, int depth_mode, const uint8_t *depth_mask,
                     const float *normals, const float *normal_target, const uint8_t *normal_mask, const float *logit,
                     const float *mask_target, float *out_terms, float *g_l1, float *g_ssim, float *g_depth,
                     float *g_tv, float *g_normal, float *g_bce, int num_threads) {
    if (H < WIN || W < WIN) return 2;
    normal_bce((int64_t)H * W, normals, normal_target, normal_mask, logit, mask_target, valid, out_terms, g_normal,
               g_bce);
    const int64_t P = (int64_t)H * W;
    double gd[WIN];
    float g[WIN];
    gauss_window(gd);
    for (int k = 0; k < WIN; ++k) g[k] = (float)gd[k];
    /* L1 over valid pixels, all channels */
    double n_valid = 0.0, l1 = 0.0;
    for (int64_t p = 0; p < P; ++p) {
        const int v = valid == NULL || valid[p];
        n_valid += v;
        for (int c = 0; c < C; ++c) l1 += v ? fabs((double)rgb_pred[p * C + c] - rgb_target[p * C + c]) : 0.0;
    }
    const double denom = fmax(n_valid * C, 1.0);
    for (int64_t p = 0; p < P; ++p) {
        const int v = valid == NULL || valid[p];
        for (int c = 0; c < C; ++c) {
            const float d = rgb_pred[p * C + c] - rgb_target[p * C + c];
            g_l1[p * C + c] = v ? (float)(((d > 0.0f) - (d < 0.0f)) / denom) : 0.0f;
        }
    }
    out_terms[0] = (float)(l1 / denom);
    /* SSIM per channel plane, channels in parallel (each sum kept apart: the same total for any thread count) */
    double ssim_c[64];
    if (C > 64) return 2;
    int failed = 0;
    const double n_win = (double)(H - (WIN - 1)) * (W - (WIN - 1)) * C;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static, 1)
    for (int c = 0; c < C; ++c) {
        float *planes = (float *)malloc(sizeof(float) * (size_t)P * 16);
        if (planes == NULL) {
#pragma omp atomic write
            failed = 1;
            continue;
        }
        float *x = planes, *y = planes + P, *gx = planes + 2 * P, *work = planes + 3 * P;
        for (int64_t p = 0; p < P; ++p) {
            x[p] = rgb_pred[p * C + c];
            y[p] = rgb_target[p * C + c];
        }
        ssim_c[c] = ssim_plane(x, y, H, W, g, work, gx);
        for (int64_t p = 0; p < P; ++p) g_ssim[p * C + c] = (float)(gx[p] / n_win);
        free(planes);
    }
    if (failed) return 1;
    double ssim = 0.0;
    for (int c = 0; c < C; ++c) ssim += ssim_c[c];
    out_terms[1] = (float)(ssim / n_win);
    out_terms[2] = out_terms[3] = 0.0f;
    if (depth == NULL) return 0;
    /* depth TV: mean |d[i, j+1] - d[i, j]| + mean |d[i+1, j] - d[i, j]| */
    memset(g_tv, 0, sizeof(float) * (size_t)P);
    double tx = 0.0, ty = 0.0;
    const double nx = (double)H * (W - 1), ny = (double)(H - 1) * W;
    for (int i = 0; i < H; ++i)
        for (int j = 0; j + 1 < W; ++j) {
            const float d = depth[(int64_t)i * W + j + 1] - depth[(int64_t)i * W + j];
            const float s = (float)(((d > 0.0f) - (d < 0.0f)) / nx);
            tx += fabs(d);
            g_tv[(int64_t)i * W + j + 1] += s;
            g_tv[(int64_t)i * W + j] -= s;
        }
    for (int i = 0; i + 1 < H; ++i)
        for (int j = 0; j < W; ++j) {
            const float d = depth[(int64_t)(i + 1) * W + j] - depth[(int64_t)i * W + j];
            const float s = (float)(((d > 0.0f) - (d < 0.0f)) / ny);
            ty += fabs(d);
            g_tv[(int64_t)(i + 1) * W + j] += s;
            g_tv[(int64_t)i * W + j] -= s;
        }
    out_terms[3] = (float)(tx / nx + ty / ny);
    memset(g_depth, 0, sizeof(float) * (size_t)P);
    if (depth_target == NULL || depth_mode == 0) return 0;
    double n = 0.0, sp = 0.0, st = 0.0;
    for (int64_t p = 0; p < P; ++p) {
        const float t = depth_target[p];
        const int v = isfinite(t) && t > 0.0f && (depth_mask == NULL || depth_mask[p]);
        if (!v) continue;
        n += 1.0;
        sp += depth[p];
        st += t;
    }
    if (depth_mode == 1) { /* Pearson: 1 - corr; fewer than 2 pixels: 0 */
        if (n < 2.0) return 0;
        const double mp = sp / n, mt = st / n;
        double a = 0.0, b = 0.0, cc = 0.0;
        for (int64_t p = 0; p < P; ++p) {
            const float t = depth_target[p];
            if (!(isfinite(t) && t > 0.0f && (depth_mask == NULL || depth_mask[p]))) continue;
            const double pc = depth[p] - mp, tc = t - mt;
            a += pc * tc;
            b += pc * pc;
            cc += tc * tc;
        }
        const double root = sqrt(b * cc), s = root + 1e-8;
        out_terms[2] = (float)(1.0 - a / s);
        for (int64_t p = 0; p < P; ++p) {
            const float t = depth_target[p];
            if (!(isfinite(t) && t > 0.0f && (depth_mask == NULL || depth_mask[p]))) continue;
            const double pc = depth[p] - mp, tc = t - mt;
            const double dcorr = tc / s - (root > 0.0 ? a * cc * pc / (s * s * root) : 0.0);
            g_depth[p] = (float)(-dcorr);
        }
        return 0;
    }
    const double nn = fmax(n, 1.0);
    double acc = 0.0;
    for (int64_t p = 0; p < P; ++p) {
        const float t = depth_target[p];
        if (!(isfinite(t) && t > 0.0f && (depth_mask == NULL || depth_mask[p]))) continue;
        const double e = (double)depth[p] - t;
        if (depth_mode == 2) {
            acc += e * e;
            g_depth[p] = (float)(2.0 * e / nn);
        } else {
            acc += fabs(e);
            g_depth[p] = (float)(((e > 0.0) - (e < 0.0)) / nn);
        }
    }
    out_terms[2] = (float)(acc / nn);
    return 0;
}
