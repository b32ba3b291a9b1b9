/* EWA projection of 3D Gaussians (gsplat's conventions), forward and backward, OpenMP over Gaussians.
 *
 * Term by term the maths of nbs_edge/splat/project.py (the torch reference):
 *   p = R mean + t,  z_safe = z if near < z < far else 1,  mean2d = (fx x/z + cx, fy y/z + cy)
 *   J evaluated at (x, y) clamped to 1.3x the field of view,  M = J R rotmat(q/|q|) diag(s)
 *   cov2d = M M^T + 0.3 I,  conic = cov2d^-1
 * Footprint (opacity-aware): pixels with alpha >= 1/255 satisfy 0.5 d^T conic d <= ln(255 o), an ellipse
 * whose bounding box has half-widths sqrt(2 ln(255 o) cov_xx), sqrt(2 ln(255 o) cov_yy); the extents add
 * a margin (1 % on the threshold + 0.01) so that binning by them loses no pixel the compositing would use.
 * Gaussians with o < 1/255, outside (near, far) or off-screen get radius 0 (culled).
 * Per Gaussian everything is computed in double from float32 inputs and rounded once on output.
 * The backward recomputes the forward's intermediates and chains dL/d(mean2d, conic, depth, normal) to
 * dL/d(means, quats, scales) and dL/dviewmat (camera optimisation); culled Gaussians get zero gradients.
 * Camera normals (optional): the Gaussian axis of the smallest scale, in the camera frame, flipped to face
 * the camera (project.camera_normals).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nbs_common.h"

typedef struct {
    double R[9], t[3];
    double fx, fy, cx, cy;
    double lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg;
    double near, far, eps2d;
    int width, height;
} View;

typedef struct {
    double p[3], zs, rz, ux, uy, uxc, uyc, mask_x, mask_y, tx, ty;
    double qn[4], qnorm, rq[9], rc[9], s[3], A[9], M0[3], M1[3];
    double al0, al1, be0, be1;
    double a, b, c, det;
    int in_depth, ok;
} ProjState;

static View make_view(const float *viewmat, const float *intr, int width, int height, float near, float far,
                      float eps2d) {
    View v;
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) v.R[3 * i + j] = viewmat[4 * i + j];
        v.t[i] = viewmat[4 * i + 3];
    }
    v.fx = intr[0];
    v.fy = intr[1];
    v.cx = intr[2];
    v.cy = intr[3];
    double tan_fovx = 0.5 * width / v.fx, tan_fovy = 0.5 * height / v.fy;
    v.lim_x_pos = (width - v.cx) / v.fx + 0.3 * tan_fovx;
    v.lim_x_neg = v.cx / v.fx + 0.3 * tan_fovx;
    v.lim_y_pos = (height - v.cy) / v.fy + 0.3 * tan_fovy;
    v.lim_y_neg = v.cy / v.fy + 0.3 * tan_fovy;
    v.near = near;
    v.far = far;
    v.eps2d = eps2d;
    v.width = width;
    v.height = height;
    return v;
}

static inline double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

static void project_one(const View *v, const float *mean, const float *quat, const float *scale, ProjState *ps) {
    const double *R = v->R;
    const double m[3] = {mean[0], mean[1], mean[2]};
    for (int i = 0; i < 3; ++i) ps->p[i] = R[3 * i] * m[0] + R[3 * i + 1] * m[1] + R[3 * i + 2] * m[2] + v->t[i];
    const double x = ps->p[0], y = ps->p[1], z = ps->p[2];
    ps->in_depth = (z > v->near) && (z < v->far);
    ps->zs = ps->in_depth ? z : 1.0;
    ps->rz = 1.0 / ps->zs;
    ps->ux = x * ps->rz;
    ps->uy = y * ps->rz;
    ps->uxc = clampd(ps->ux, -v->lim_x_neg, v->lim_x_pos);
    ps->uyc = clampd(ps->uy, -v->lim_y_neg, v->lim_y_pos);
    ps->mask_x = (ps->ux >= -v->lim_x_neg && ps->ux <= v->lim_x_pos) ? 1.0 : 0.0; /* torch.clamp's gradient */
    ps->mask_y = (ps->uy >= -v->lim_y_neg && ps->uy <= v->lim_y_pos) ? 1.0 : 0.0;
    ps->tx = ps->zs * ps->uxc;
    ps->ty = ps->zs * ps->uyc;

    double qw = quat[0], qx = quat[1], qy = quat[2], qz = quat[3];
    ps->qnorm = sqrt(qw * qw + qx * qx + qy * qy + qz * qz);
    qw /= ps->qnorm;
    qx /= ps->qnorm;
    qy /= ps->qnorm;
    qz /= ps->qnorm;
    ps->qn[0] = qw;
    ps->qn[1] = qx;
    ps->qn[2] = qy;
    ps->qn[3] = qz;
    double *rq = ps->rq;
    rq[0] = 1 - 2 * (qy * qy + qz * qz);
    rq[1] = 2 * (qx * qy - qw * qz);
    rq[2] = 2 * (qx * qz + qw * qy);
    rq[3] = 2 * (qx * qy + qw * qz);
    rq[4] = 1 - 2 * (qx * qx + qz * qz);
    rq[5] = 2 * (qy * qz - qw * qx);
    rq[6] = 2 * (qx * qz - qw * qy);
    rq[7] = 2 * (qy * qz + qw * qx);
    rq[8] = 1 - 2 * (qx * qx + qy * qy);
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            ps->rc[3 * i + j] = R[3 * i] * rq[j] + R[3 * i + 1] * rq[3 + j] + R[3 * i + 2] * rq[6 + j];
    for (int j = 0; j < 3; ++j) ps->s[j] = scale[j];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) ps->A[3 * i + j] = ps->rc[3 * i + j] * ps->s[j];
    const double rz = ps->rz, rz2 = rz * rz;
    ps->al0 = v->fx * rz;
    ps->al1 = v->fy * rz;
    ps->be0 = -v->fx * ps->tx * rz2;
    ps->be1 = -v->fy * ps->ty * rz2;
    for (int j = 0; j < 3; ++j) {
        ps->M0[j] = ps->al0 * ps->A[j] + ps->be0 * ps->A[6 + j];
        ps->M1[j] = ps->al1 * ps->A[3 + j] + ps->be1 * ps->A[6 + j];
    }
    double a = v->eps2d, b = 0.0, c = v->eps2d;
    for (int j = 0; j < 3; ++j) {
        a += ps->M0[j] * ps->M0[j];
        b += ps->M0[j] * ps->M1[j];
        c += ps->M1[j] * ps->M1[j];
    }
    ps->a = a;
    ps->b = b;
    ps->c = c;
    ps->det = a * c - b * b;
    ps->ok = ps->in_depth && ps->det > 0.0;
}

static inline int finite3(const float *v, int n) {
    for (int i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

/* Index of the smallest scale (the first one on ties, as torch.argmin). */
static inline int min_axis(const double *s) {
    int k = 0;
    if (s[1] < s[k]) k = 1;
    if (s[2] < s[k]) k = 2;
    return k;
}

/* Returns -1, or the first Gaussian index whose mean, quaternion or scale is not finite (outputs then
 * undefined). normals may be NULL. */
int nbs_project_forward(int N, const float *means, const float *quats, const float *scales, const float *opacities,
                        const float *viewmat, const float *intr, int width, int height, float near, float far,
                        float eps2d, float *means2d, float *conics, float *depths, int32_t *radii, float *extents,
                        float *normals, int num_threads) {
    const View v = make_view(viewmat, intr, width, height, near, far, eps2d);
    int bad = N;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static) reduction(min : bad)
    for (int g = 0; g < N; ++g) {
        const float *m = means + 3 * (int64_t)g, *q = quats + 4 * (int64_t)g, *s = scales + 3 * (int64_t)g;
        if (!finite3(m, 3) || !finite3(q, 4) || !finite3(s, 3)) {
            bad = g < bad ? g : bad;
            continue;
        }
        ProjState ps;
        project_one(&v, m, q, s, &ps);
        const double det_safe = ps.ok ? ps.det : 1.0;
        means2d[2 * (int64_t)g] = (float)(v.fx * ps.ux + v.cx);
        means2d[2 * (int64_t)g + 1] = (float)(v.fy * ps.uy + v.cy);
        conics[3 * (int64_t)g] = (float)(ps.c / det_safe);
        conics[3 * (int64_t)g + 1] = (float)(-ps.b / det_safe);
        conics[3 * (int64_t)g + 2] = (float)(ps.a / det_safe);
        depths[g] = (float)ps.p[2];
        double ex = 0.0, ey = 0.0;
        const float o = opacities[g];
        int keep = ps.ok && o >= ALPHA_MIN;
        if (keep) {
            double thr = log(255.0 * (double)o);
            thr = (thr > 0.0 ? thr : 0.0) * 1.01 + 0.01;
            ex = sqrt(2.0 * thr * ps.a);
            ey = sqrt(2.0 * thr * ps.c);
            const double u = v.fx * ps.ux + v.cx, w = v.fy * ps.uy + v.cy;
            keep = (u + ex > 0.0) && (u - ex < width) && (w + ey > 0.0) && (w - ey < height);
        }
        radii[g] = keep ? (int32_t)ceil(ex > ey ? ex : ey) : 0;
        extents[2 * (int64_t)g] = keep ? (float)ex : 0.0f;
        extents[2 * (int64_t)g + 1] = keep ? (float)ey : 0.0f;
        if (normals != NULL) {
            const int k = min_axis(ps.s);
            double n[3] = {ps.rc[k], ps.rc[3 + k], ps.rc[6 + k]};
            const double facing_away = n[0] * ps.p[0] + n[1] * ps.p[1] + n[2] * ps.p[2] > 0.0;
            for (int i = 0; i < 3; ++i) normals[3 * (int64_t)g + i] = (float)(facing_away ? -n[i] : n[i]);
        }
    }
    return bad < N ? bad : -1;
}

/* dL/d(normalised quaternion) from dL/d(rotation matrix) (row-major 3x3), then through q / |q|. */
static void quat_backward(const ProjState *ps, const double *g, double *gq) {
    const double w = ps->qn[0], x = ps->qn[1], y = ps->qn[2], z = ps->qn[3];
    double gn[4];
    gn[0] = -2 * z * g[1] + 2 * y * g[2] + 2 * z * g[3] - 2 * x * g[5] - 2 * y * g[6] + 2 * x * g[7];
    gn[1] = 2 * y * g[1] + 2 * z * g[2] + 2 * y * g[3] - 4 * x * g[4] - 2 * w * g[5] + 2 * z * g[6] + 2 * w * g[7] -
            4 * x * g[8];
    gn[2] = -4 * y * g[0] + 2 * x * g[1] + 2 * w * g[2] + 2 * x * g[3] + 2 * z * g[5] - 2 * w * g[6] + 2 * z * g[7] -
            4 * y * g[8];
    gn[3] = -4 * z * g[0] - 2 * w * g[1] + 2 * x * g[2] + 2 * w * g[3] - 4 * z * g[4] + 2 * y * g[5] + 2 * x * g[6] +
            2 * y * g[7];
    const double dot = gn[0] * w + gn[1] * x + gn[2] * y + gn[3] * z;
    for (int l = 0; l < 4; ++l) gq[l] = (gn[l] - ps->qn[l] * dot) / ps->qnorm;
}

/* Chains one Gaussian's output gradients to its parameters; adds its share of dL/dR, dL/dt to gR, gt. */
static void project_backward_one(const View *v, const float *mean, const ProjState *ps, const float *g_m2,
                                 const float *g_con, float g_depth, const float *g_nrm, float *g_mean, float *g_quat,
                                 float *g_scale, double *gR, double *gt) {
    const double *R = v->R;
    /* conic = (c, -b, a) / det */
    const double det = ps->det, a = ps->a, b = ps->b, c = ps->c;
    const double gA = g_con[0], gB = g_con[1], gC = g_con[2];
    const double S = (gA * c - gB * b + gC * a) / (det * det);
    const double ga = gC / det - S * c, gb = -gB / det + 2.0 * b * S, gc = gA / det - S * a;
    double gM0[3], gM1[3];
    for (int j = 0; j < 3; ++j) {
        gM0[j] = 2.0 * ga * ps->M0[j] + gb * ps->M1[j];
        gM1[j] = 2.0 * gc * ps->M1[j] + gb * ps->M0[j];
    }
    double gAm[9], g_al0 = 0, g_al1 = 0, g_be0 = 0, g_be1 = 0;
    for (int j = 0; j < 3; ++j) {
        gAm[j] = ps->al0 * gM0[j];
        gAm[3 + j] = ps->al1 * gM1[j];
        gAm[6 + j] = ps->be0 * gM0[j] + ps->be1 * gM1[j];
        g_al0 += gM0[j] * ps->A[j];
        g_be0 += gM0[j] * ps->A[6 + j];
        g_al1 += gM1[j] * ps->A[3 + j];
        g_be1 += gM1[j] * ps->A[6 + j];
    }
    double g_rc[9], g_s[3] = {0, 0, 0};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            g_rc[3 * i + j] = gAm[3 * i + j] * ps->s[j];
            g_s[j] += gAm[3 * i + j] * ps->rc[3 * i + j];
        }
    if (g_nrm != NULL) {
        const int k = min_axis(ps->s);
        const double n0 = ps->rc[k], n1 = ps->rc[3 + k], n2 = ps->rc[6 + k];
        const double sign = (n0 * ps->p[0] + n1 * ps->p[1] + n2 * ps->p[2] > 0.0) ? -1.0 : 1.0;
        for (int i = 0; i < 3; ++i) g_rc[3 * i + k] += sign * g_nrm[i];
    }
    /* rc = R rq */
    double g_rq[9];
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            g_rq[3 * i + j] = R[i] * g_rc[j] + R[3 + i] * g_rc[3 + j] + R[6 + i] * g_rc[6 + j];
            gR[3 * i + j] += g_rc[3 * i] * ps->rq[3 * j] + g_rc[3 * i + 1] * ps->rq[3 * j + 1] +
                             g_rc[3 * i + 2] * ps->rq[3 * j + 2];
        }
    double gq[4];
    quat_backward(ps, g_rq, gq);
    /* scalars: al0 = fx rz, be0 = -fx tx rz^2, means2d = (fx x rz + cx, fy y rz + cy) */
    const double rz = ps->rz, x = ps->p[0], y = ps->p[1];
    double g_rz = v->fx * g_al0 + v->fy * g_al1 - 2.0 * v->fx * ps->tx * rz * g_be0 - 2.0 * v->fy * ps->ty * rz * g_be1;
    const double g_tx = -v->fx * rz * rz * g_be0, g_ty = -v->fy * rz * rz * g_be1;
    double gx = v->fx * rz * g_m2[0], gy = v->fy * rz * g_m2[1];
    g_rz += v->fx * x * g_m2[0] + v->fy * y * g_m2[1];
    /* tx = z_safe clamp(x rz) */
    double g_zs = ps->uxc * g_tx + ps->uyc * g_ty;
    const double g_ux = ps->zs * g_tx * ps->mask_x, g_uy = ps->zs * g_ty * ps->mask_y;
    gx += rz * g_ux;
    gy += rz * g_uy;
    g_rz += x * g_ux + y * g_uy;
    g_zs += -rz * rz * g_rz;
    double gz = (ps->in_depth ? g_zs : 0.0) + g_depth;
    const double gp[3] = {gx, gy, gz};
    for (int i = 0; i < 3; ++i) {
        g_mean[i] = (float)(R[i] * gp[0] + R[3 + i] * gp[1] + R[6 + i] * gp[2]);
        for (int j = 0; j < 3; ++j) gR[3 * i + j] += gp[i] * (double)mean[j];
        gt[i] += gp[i];
    }
    for (int l = 0; l < 4; ++l) g_quat[l] = (float)gq[l];
    for (int j = 0; j < 3; ++j) g_scale[j] = (float)g_s[j];
}

/* g_normals may be NULL. Writes g_means, g_quats, g_scales [N, *] and g_viewmat [4, 4] (row-major).
 * Returns 0, or 1 when out of memory. */
int nbs_project_backward(int N, const float *means, const float *quats, const float *scales, const int32_t *radii,
                          const float *viewmat, const float *intr, int width, int height, float near, float far,
                          float eps2d, const float *g_means2d, const float *g_conics, const float *g_depths,
                          const float *g_normals, float *g_means, float *g_quats, float *g_scales, float *g_viewmat,
                          int num_threads) {
    const View v = make_view(viewmat, intr, width, height, near, far, eps2d);
    const int blocks = (N + NBS_REDUCE_BLOCK - 1) / NBS_REDUCE_BLOCK;
    double(*part)[12] = (double(*)[12])malloc(sizeof(double[12]) * (size_t)(blocks > 0 ? blocks : 1));
    if (part == NULL) return 1;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int blk = 0; blk < blocks; ++blk) {
        double gR[9] = {0}, gt[3] = {0};
        const int g1 = (blk + 1) * NBS_REDUCE_BLOCK < N ? (blk + 1) * NBS_REDUCE_BLOCK : N;
        for (int g = blk * NBS_REDUCE_BLOCK; g < g1; ++g) {
            float *gm = g_means + 3 * (int64_t)g, *gq = g_quats + 4 * (int64_t)g, *gs = g_scales + 3 * (int64_t)g;
            if (radii[g] <= 0) {
                memset(gm, 0, 3 * sizeof(float));
                memset(gq, 0, 4 * sizeof(float));
                memset(gs, 0, 3 * sizeof(float));
                continue;
            }
            ProjState ps;
            project_one(&v, means + 3 * (int64_t)g, quats + 4 * (int64_t)g, scales + 3 * (int64_t)g, &ps);
            project_backward_one(&v, means + 3 * (int64_t)g, &ps, g_means2d + 2 * (int64_t)g,
                                 g_conics + 3 * (int64_t)g, g_depths[g],
                                 g_normals != NULL ? g_normals + 3 * (int64_t)g : NULL, gm, gq, gs, gR, gt);
        }
        memcpy(part[blk], gR, sizeof(gR));
        memcpy(part[blk] + 9, gt, sizeof(gt));
    }
    double tot[12] = {0};
    for (int blk = 0; blk < blocks; ++blk)
        for (int i = 0; i < 12; ++i) tot[i] += part[blk][i];
    memset(g_viewmat, 0, 16 * sizeof(float));
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) g_viewmat[4 * i + j] = (float)tot[3 * i + j];
        g_viewmat[4 * i + 3] = (float)tot[9 + i];
    }
    free(part);
    return 0;
}

/* FisherRF: H = diag(J^T G J) per Gaussian from its reduced Gram row (gram.c's layout: row[0..20] the upper
 * triangle of the 6x6 colour Gram, row[21..48] of the 7x7 depth Gram, s = (mean2d x, y, conic a, b, c, opacity,
 * depth z)) and the projection Jacobian J = ds/dtheta, theta = (means 3, scales 3, quats 4, opacity 1), whose
 * rows are this file's backward (the exact derivative of the projection above) applied to unit cotangents.
 * Writes out_rgb, out_depth [N][11] (zero for culled Gaussians, radii == 0). */
#define HESS_P 11
/* Rows of J = ds/dtheta (s = mean2d x, y, conic a, b, c, opacity, depth; theta = means 3, scales 3, quats 4,
 * opacity) except the opacity row: mean2d and depth in closed form (they depend on the mean only), the conic
 * rows as this file's backward applied to unit cotangents. */
static void jacobian_rows(const View *v, const float *m, const ProjState *ps, double J[7][HESS_P]) {
    const double *R = v->R, rz = ps->rz;
    /* mean2d = (fx x rz + cx, fy y rz + cy), rz = 1 / z_safe: d/dp = (f rz, 0, -f x rz^2) (z term 0 outside
     * (near, far), where z_safe is 1); depth = p_z */
    const double dz_x = ps->in_depth ? -v->fx * ps->p[0] * rz * rz : 0.0;
    const double dz_y = ps->in_depth ? -v->fy * ps->p[1] * rz * rz : 0.0;
    for (int c = 0; c < 3; ++c) {
        J[0][c] = v->fx * rz * R[c] + dz_x * R[6 + c];
        J[1][c] = v->fy * rz * R[3 + c] + dz_y * R[6 + c];
        J[6][c] = R[6 + c];
    }
    for (int i = 0; i < 3; ++i) {
        float g_m2[2] = {0, 0}, g_con[3] = {0, 0, 0}, gm[3], gq[4], gs[3];
        double gR[9] = {0}, gt[3] = {0};
        g_con[i] = 1.0f;
        project_backward_one(v, m, ps, g_m2, g_con, 0.0f, NULL, gm, gq, gs, gR, gt);
        for (int c = 0; c < 3; ++c) J[2 + i][c] = gm[c];
        for (int c = 0; c < 3; ++c) J[2 + i][3 + c] = gs[c];
        for (int c = 0; c < 4; ++c) J[2 + i][6 + c] = gq[c];
    }
}

void nbs_hessian_diag(int N, const float *means, const float *quats, const float *scales, const int32_t *radii,
                      const float *viewmat, const float *intr, int width, int height, float near, float far,
                      float eps2d, const float *gram, int gram_row, float *out_rgb, float *out_depth, int num_threads) {
    const View v = make_view(viewmat, intr, width, height, near, far, eps2d);
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static)
    for (int g = 0; g < N; ++g) {
        float *hr = out_rgb + (int64_t)g * HESS_P, *hd = out_depth + (int64_t)g * HESS_P;
        if (radii[g] <= 0) {
            memset(hr, 0, sizeof(float) * HESS_P);
            memset(hd, 0, sizeof(float) * HESS_P);
            continue;
        }
        ProjState ps;
        const float *m = means + 3 * (int64_t)g;
        project_one(&v, m, quats + 4 * (int64_t)g, scales + 3 * (int64_t)g, &ps);
        double J[7][HESS_P];
        memset(J, 0, sizeof(J));
        jacobian_rows(&v, m, &ps, J);
        J[5][10] = 1.0; /* opacity is a screen parameter itself */
        const float *row = gram + (int64_t)g * gram_row;
        double G6[6][6], G7[7][7];
        for (int a = 0, k = 0; a < 6; ++a)
            for (int b = a; b < 6; ++b, ++k) G6[a][b] = G6[b][a] = row[k];
        for (int a = 0, k = 21; a < 7; ++a)
            for (int b = a; b < 7; ++b, ++k) G7[a][b] = G7[b][a] = row[k];
        for (int t = 0; t < HESS_P; ++t) {
            double sr = 0.0, sd = 0.0;
            for (int a = 0; a < 7; ++a) {
                if (J[a][t] == 0.0) continue;
                double gra = 0.0, gda = 0.0;
                for (int b = 0; b < 7; ++b) {
                    gda += G7[a][b] * J[b][t];
                    if (a < 6 && b < 6) gra += G6[a][b] * J[b][t];
                }
                sr += J[a][t] * gra;
                sd += J[a][t] * gda;
            }
            hr[t] = (float)(sr > 0.0 ? sr : 0.0); /* a diagonal of J^T G J (G PSD) is >= 0: rounding only */
            hd[t] = (float)(sd > 0.0 ? sd : 0.0);
        }
    }
}
