/* View-dependent colour from real spherical harmonics (degree 1..3, 3DGS / gsplat convention), forward and
 * backward, OpenMP over Gaussians.  The maths of Gaussians.colors_for (nbs_edge/splat/model.py, sh.py):
 *   dir = (mean - campos) / max(|mean - campos|, 1e-12),  Y = sh_basis(dir)
 *   colour_c = max(0, C0 sh0_c + 0.5 + sum_{k >= 1} Y_k shN_{k-1, c})
 * The backward passes the gradient where the unclamped colour is >= 0 (torch.clamp_min's rule) to sh0, shN
 * (zero beyond the active degree), the means (through dir) and the camera centre (fixed-block sums).
 * Double inside, float32 in and out. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nbs_common.h"

#define SH_C0 0.28209479177387814
#define SH_C1 0.4886025119029199
static const double C2[5] = {1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
                             0.5462742152960396};
static const double C3[7] = {-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
                             -0.4570457994644658, 1.445305721320277, -0.5900435899266435};

/* basis[k] for k = 1 .. (degree + 1)^2 - 1 and, if dbasis != NULL, d basis[k] / d(x, y, z) in dbasis[3 k ..]. */
static void sh_basis(int degree, double x, double y, double z, double *basis, double *db) {
    basis[1] = -SH_C1 * y;
    basis[2] = SH_C1 * z;
    basis[3] = -SH_C1 * x;
    if (db) {
        double d[9] = {0, -SH_C1, 0, 0, 0, SH_C1, -SH_C1, 0, 0};
        memcpy(db + 3, d, sizeof(d));
    }
    if (degree < 2) return;
    const double xx = x * x, yy = y * y, zz = z * z, xy = x * y, yz = y * z, xz = x * z;
    basis[4] = C2[0] * xy;
    basis[5] = C2[1] * yz;
    basis[6] = C2[2] * (2 * zz - xx - yy);
    basis[7] = C2[3] * xz;
    basis[8] = C2[4] * (xx - yy);
    if (db) {
        double d[15] = {C2[0] * y,     C2[0] * x,      0,
                        0,             C2[1] * z,      C2[1] * y,
                        -2 * C2[2] * x, -2 * C2[2] * y, 4 * C2[2] * z,
                        C2[3] * z,     0,              C2[3] * x,
                        2 * C2[4] * x, -2 * C2[4] * y, 0};
        memcpy(db + 12, d, sizeof(d));
    }
    if (degree < 3) return;
    basis[9] = C3[0] * y * (3 * xx - yy);
    basis[10] = C3[1] * xy * z;
    basis[11] = C3[2] * y * (4 * zz - xx - yy);
    basis[12] = C3[3] * z * (2 * zz - 3 * xx - 3 * yy);
    basis[13] = C3[4] * x * (4 * zz - xx - yy);
    basis[14] = C3[5] * z * (xx - yy);
    basis[15] = C3[6] * x * (xx - 3 * yy);
    if (db) {
        double d[21] = {6 * C3[0] * xy,  C3[0] * (3 * xx - 3 * yy), 0,
                        C3[1] * yz,      C3[1] * xz,                C3[1] * xy,
                        -2 * C3[2] * xy, C3[2] * (4 * zz - xx - 3 * yy), 8 * C3[2] * yz,
                        -6 * C3[3] * xz, -6 * C3[3] * yz,           C3[3] * (6 * zz - 3 * xx - 3 * yy),
                        C3[4] * (4 * zz - 3 * xx - yy), -2 * C3[4] * xy, 8 * C3[4] * xz,
                        2 * C3[5] * xz,  -2 * C3[5] * yz,           C3[5] * (xx - yy),
                        C3[6] * (3 * xx - 3 * yy), -6 * C3[6] * xy, 0};
        memcpy(db + 27, d, sizeof(d));
    }
}

typedef struct {
    double v[3], norm, d[3];
} Dir;

static inline Dir view_dir(const float *mean, const double *cam) {
    Dir r;
    for (int i = 0; i < 3; ++i) r.v[i] = (double)mean[i] - cam[i];
    r.norm = sqrt(r.v[0] * r.v[0] + r.v[1] * r.v[1] + r.v[2] * r.v[2]);
    const double n = r.norm > 1e-12 ? r.norm : 1e-12;
    for (int i = 0; i < 3; ++i) r.d[i] = r.v[i] / n;
    return r;
}

/* sh0 [N, 3], shN [N, K, 3] (K >= (degree + 1)^2 - 1 coefficients stored per Gaussian), colors [N, 3]. */
void nbs_sh_forward(int N, int degree, int K, const float *means, const float *campos, const float *sh0,
                    const float *shN, float *colors, int num_threads) {
    const double cam[3] = {campos[0], campos[1], campos[2]};
    const int nb = (degree + 1) * (degree + 1);
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int g = 0; g < N; ++g) {
        const Dir dir = view_dir(means + 3 * (int64_t)g, cam);
        double basis[16];
        sh_basis(degree, dir.d[0], dir.d[1], dir.d[2], basis, NULL);
        const float *s0 = sh0 + 3 * (int64_t)g, *sn = shN + (int64_t)g * K * 3;
        for (int c = 0; c < 3; ++c) {
            double v = SH_C0 * s0[c] + 0.5;
            for (int k = 1; k < nb; ++k) v += basis[k] * sn[3 * (k - 1) + c];
            colors[3 * (int64_t)g + c] = (float)(v > 0.0 ? v : 0.0);
        }
    }
}

/* FisherRF's SH Jacobian (fisher.sh_hessian.sh_color_jacobian): jac [N, (degree + 1)^2, C] with
 * jac[g, k, c] = Y_k(dir_g) where colors[g, c] > 0 (the clamp is inactive), else 0; degree 0..3. */
void nbs_sh_color_jacobian(int N, int degree, int C, const float *means, const float *campos, const float *colors,
                           float *jac, int num_threads) {
    const double cam[3] = {campos[0], campos[1], campos[2]};
    const int nb = (degree + 1) * (degree + 1);
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int g = 0; g < N; ++g) {
        double basis[16];
        basis[0] = SH_C0;
        if (degree > 0) {
            const Dir dir = view_dir(means + 3 * (int64_t)g, cam);
            sh_basis(degree, dir.d[0], dir.d[1], dir.d[2], basis, NULL);
        }
        const float *col = colors + (int64_t)g * C;
        float *out = jac + (int64_t)g * nb * C;
        for (int k = 0; k < nb; ++k)
            for (int c = 0; c < C; ++c) out[k * C + c] = col[c] > 0.0f ? (float)basis[k] : 0.0f;
    }
}

/* g_colors [N, 3] -> g_sh0 [N, 3], g_shN [N, K, 3], g_means [N, 3], g_campos [3]. Returns 1 when out of memory. */
int nbs_sh_backward(int N, int degree, int K, const float *means, const float *campos, const float *sh0,
                    const float *shN, const float *g_colors, float *g_sh0, float *g_shN, float *g_means,
                    float *g_campos, int num_threads) {
    const double cam[3] = {campos[0], campos[1], campos[2]};
    const int nb = (degree + 1) * (degree + 1);
    const int blocks = (N + NBS_REDUCE_BLOCK - 1) / NBS_REDUCE_BLOCK;
    double(*part)[3] = (double(*)[3])calloc((size_t)(blocks > 0 ? blocks : 1), sizeof(double[3]));
    if (part == NULL) return 1;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int blk = 0; blk < blocks; ++blk) {
        const int g1 = (blk + 1) * NBS_REDUCE_BLOCK < N ? (blk + 1) * NBS_REDUCE_BLOCK : N;
        for (int g = blk * NBS_REDUCE_BLOCK; g < g1; ++g) {
            const Dir dir = view_dir(means + 3 * (int64_t)g, cam);
            double basis[16], db[48];
            sh_basis(degree, dir.d[0], dir.d[1], dir.d[2], basis, db);
            const float *s0 = sh0 + 3 * (int64_t)g, *sn = shN + (int64_t)g * K * 3;
            float *gs0 = g_sh0 + 3 * (int64_t)g, *gsn = g_shN + (int64_t)g * K * 3;
            memset(gsn, 0, sizeof(float) * (size_t)K * 3);
            double gd[3] = {0, 0, 0};
            for (int c = 0; c < 3; ++c) {
                double v = SH_C0 * s0[c] + 0.5;
                for (int k = 1; k < nb; ++k) v += basis[k] * sn[3 * (k - 1) + c];
                const double gc = v >= 0.0 ? (double)g_colors[3 * (int64_t)g + c] : 0.0;
                gs0[c] = (float)(SH_C0 * gc);
                for (int k = 1; k < nb; ++k) {
                    gsn[3 * (k - 1) + c] = (float)(basis[k] * gc);
                    const double w = sn[3 * (k - 1) + c] * gc;
                    gd[0] += w * db[3 * k];
                    gd[1] += w * db[3 * k + 1];
                    gd[2] += w * db[3 * k + 2];
                }
            }
            /* d = v / max(|v|, eps): (g - d (d . g)) / |v| where |v| > eps, g / eps below */
            double gv[3];
            if (dir.norm > 1e-12) {
                const double dot = gd[0] * dir.d[0] + gd[1] * dir.d[1] + gd[2] * dir.d[2];
                for (int i = 0; i < 3; ++i) gv[i] = (gd[i] - dir.d[i] * dot) / dir.norm;
            } else {
                for (int i = 0; i < 3; ++i) gv[i] = gd[i] / 1e-12;
            }
            for (int i = 0; i < 3; ++i) {
                g_means[3 * (int64_t)g + i] = (float)gv[i];
                part[blk][i] -= gv[i];
            }
        }
    }
    double tot[3] = {0, 0, 0};
    for (int blk = 0; blk < blocks; ++blk)
        for (int i = 0; i < 3; ++i) tot[i] += part[blk][i];
    for (int i = 0; i < 3; ++i) g_campos[i] = (float)tot[i];
    free(part);
    return 0;
}
