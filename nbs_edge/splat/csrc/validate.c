/* One pass over a render's Gaussian inputs (float32): the screening behind rasterize.validate_inputs.
 * It only says whether every value is certainly fine; on any doubt the caller runs the torch checks, which
 * name the culprit, so the errors are those of the torch path. */
#include <math.h>
#include <stdint.h>

#include "nbs_common.h"

/* -1 when every mean, quaternion, scale, opacity, colour and background value is finite, every scale > 0,
 * every opacity in [0, 1] and every quaternion clearly non-zero (sum of squares >= 1e-30); else the index of
 * a Gaussian to look at (N for the background). */
int32_t nbs_check_gaussians(int N, const float *means, const float *quats, const float *scales,
                            const float *opacities, const float *colors, int C, const float *background,
                            int num_threads) {
    int32_t bad = N + 1;
#pragma omp parallel for NBS_THREADS(num_threads) schedule(static) reduction(min : bad)
    for (int i = 0; i < N; ++i) {
        const float *m = means + 3 * (int64_t)i, *q = quats + 4 * (int64_t)i, *s = scales + 3 * (int64_t)i;
        const float *c = colors + (int64_t)C * i;
        int ok = isfinite(m[0]) && isfinite(m[1]) && isfinite(m[2]);
        ok &= isfinite(q[0]) && isfinite(q[1]) && isfinite(q[2]) && isfinite(q[3]);
        ok &= (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) >= 1e-30f;
        ok &= isfinite(s[0]) && isfinite(s[1]) && isfinite(s[2]) && s[0] > 0.0f && s[1] > 0.0f && s[2] > 0.0f;
        ok &= opacities[i] >= 0.0f && opacities[i] <= 1.0f; /* false for NaN */
        for (int k = 0; k < C; ++k) ok &= isfinite(c[k]) != 0;
        if (!ok && i < bad) bad = i;
    }
    if (bad <= N) return bad;
    if (background != NULL)
        for (int k = 0; k < C; ++k)
            if (!isfinite(background[k])) return N;
    return -1;
}
