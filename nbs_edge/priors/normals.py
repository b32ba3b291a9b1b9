"""Surface normals from a depth map, the target of the normal loss.

Back-project the depth, take the horizontal and vertical neighbour differences (central where both
neighbours are usable, one-sided otherwise) and their cross product, turned to face the camera.
A neighbour is unusable when it has no depth or its depth differs from the pixel's by more than
``max_relative_jump`` (a silhouette, not a surface). Camera frame (OpenCV).
"""

from __future__ import annotations

import numpy as np

from nbs_edge.geometry import PinholeCamera


def _tangent(P: np.ndarray, d: np.ndarray, axis: int, max_jump: float) -> tuple[np.ndarray, np.ndarray]:
    """Difference of points P [H, W, 3] along ``axis`` (0 rows, 1 columns) and where it exists."""
    valid = d > 0

    def shifted(a: np.ndarray, step: int, fill) -> np.ndarray:
        out = np.full_like(a, fill)
        src = [slice(None)] * a.ndim
        dst = [slice(None)] * a.ndim
        if step > 0:
            src[axis], dst[axis] = slice(step, None), slice(None, -step)
        else:
            src[axis], dst[axis] = slice(None, step), slice(-step, None)
        out[tuple(dst)] = a[tuple(src)]
        return out

    d_next, d_prev = shifted(d, 1, 0.0), shifted(d, -1, 0.0)
    ok_next = valid & (d_next > 0) & (np.abs(d_next - d) <= max_jump * d)
    ok_prev = valid & (d_prev > 0) & (np.abs(d_prev - d) <= max_jump * d)
    P_next, P_prev = shifted(P, 1, 0.0), shifted(P, -1, 0.0)
    both = (ok_next & ok_prev)[..., None]
    diff = np.where(both, 0.5 * (P_next - P_prev), np.where(ok_next[..., None], P_next - P, P - P_prev))
    return diff, ok_next | ok_prev


def normals_from_depth(
    depth: np.ndarray, camera: PinholeCamera, max_relative_jump: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Normals [H, W, 3] float32 (unit, camera frame, facing the camera) and valid [H, W] bool.

    depth: [H, W] metres, 0 = none. Invalid pixels (no depth, no usable neighbour in a direction,
    degenerate cross product) get a zero normal.
    """
    d = np.asarray(depth, dtype=np.float64)
    P = camera.backproject_depth(d)
    du, ok_u = _tangent(P, d, 1, max_relative_jump)
    dv, ok_v = _tangent(P, d, 0, max_relative_jump)
    n = np.cross(dv, du)  # x (right) cross y (down) is +z: reversed to face the camera
    flip = np.sum(n * P, axis=-1) > 0
    n[flip] *= -1
    norm = np.linalg.norm(n, axis=-1)
    valid = ok_u & ok_v & (norm > 1e-12)
    n = np.where(valid[..., None], n / np.where(norm > 0, norm, 1.0)[..., None], 0.0)
    return n.astype(np.float32), valid
