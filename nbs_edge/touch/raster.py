"""A small z-buffer: a triangle mesh into a pinhole camera, exact depth at every pixel centre.

For each pixel centre (u + 0.5, v + 0.5) inside a triangle's projection (edges inclusive), the
depth is where the pixel's ray meets the triangle's plane, z = (n . v0) / (n . r) with
r = ((u - cx) / fx, (v - cy) / fy, 1); the nearest triangle wins. That is what a ray caster returns
at the pixel centres (the tests compare with trimesh's), without an acceleration structure: the
pixel-triangle pairs come from each triangle's pixel bounding box, in chunks.
"""

from __future__ import annotations

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera

NEAR_M = 1e-6
PAIRS_PER_CHUNK = 1 << 21


def rasterize_mesh(vertices_cam: np.ndarray, faces: np.ndarray, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
    """(depth [H, W] float32 m, 0 where no triangle; valid [H, W] bool) of the mesh seen by ``camera``.

    vertices_cam [V, 3] in the camera's OpenCV frame, faces [F, 3]. Triangles with a vertex at or
    behind z = 1e-6 m are skipped. The camera must have no distortion.
    """
    if camera.dist and any(camera.dist):
        raise DataError("rasterize_mesh: the touch camera must be an undistorted pinhole")
    V = np.asarray(vertices_cam, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise DataError(f"rasterize_mesh: vertices must be [V, 3] and faces [F, 3], got {V.shape} and {F.shape}")
    H, W = camera.height, camera.width
    zbuf = np.full(H * W, np.inf)
    if len(F) == 0:
        return np.zeros((H, W), np.float32), np.zeros((H, W), bool)
    if F.min() < 0 or F.max() >= len(V):
        raise DataError(f"rasterize_mesh: face indices outside 0..{len(V) - 1}")
    tri = V[F]  # [F, 3, 3]
    tri = tri[(tri[:, :, 2] > NEAR_M).all(axis=1)]
    uv = np.stack([camera.fx * tri[..., 0] / tri[..., 2] + camera.cx,
                   camera.fy * tri[..., 1] / tri[..., 2] + camera.cy], axis=-1)  # [F, 3, 2]
    # pixel index ranges whose centres can lie inside: i + 0.5 in [min, max]
    lo = np.ceil(uv.min(axis=1) - 0.5).astype(np.int64)
    hi = np.floor(uv.max(axis=1) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [W - 1, H - 1])
    n = np.maximum(hi - lo + 1, 0)  # [F, 2]
    counts = n[:, 0] * n[:, 1]
    keep = counts > 0
    tri, uv, lo, n, counts = tri[keep], uv[keep], lo[keep], n[keep], counts[keep]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    offsets = np.einsum("fi,fi->f", normals, tri[:, 0])
    ends = np.cumsum(counts)
    start = 0
    while start < len(counts):
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + PAIRS_PER_CHUNK, side="right"))
        stop = max(stop, start + 1)
        _splat_chunk(slice(start, stop), uv, lo, n, counts, normals, offsets, camera, zbuf)
        start = stop
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).reshape(H, W)
    return depth.astype(np.float32), np.isfinite(zbuf).reshape(H, W)


def _splat_chunk(sel: slice, uv: np.ndarray, lo: np.ndarray, n: np.ndarray, counts: np.ndarray,
                 normals: np.ndarray, offsets: np.ndarray, camera: PinholeCamera, zbuf: np.ndarray) -> None:
    """Depth-test every (triangle, pixel) pair of the triangles ``sel`` into ``zbuf`` [H * W]."""
    c = counts[sel]
    t = np.repeat(np.arange(sel.start, sel.stop), c)  # triangle of each pair
    local = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
    nx = n[t, 0]
    px = lo[t, 0] + local % nx
    py = lo[t, 1] + local // nx
    pu, pv = px + 0.5, py + 0.5
    a, b, d = uv[t, 0], uv[t, 1], uv[t, 2]
    # signed areas of the three sub-triangles; inside when none has the opposite sign of the whole
    area = (b[:, 0] - a[:, 0]) * (d[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (d[:, 0] - a[:, 0])
    w0 = (b[:, 0] - pu) * (d[:, 1] - pv) - (b[:, 1] - pv) * (d[:, 0] - pu)
    w1 = (d[:, 0] - pu) * (a[:, 1] - pv) - (d[:, 1] - pv) * (a[:, 0] - pu)
    w2 = (a[:, 0] - pu) * (b[:, 1] - pv) - (a[:, 1] - pv) * (b[:, 0] - pu)
    s = np.sign(area)
    eps = 1e-12 * np.abs(area)
    inside = (area != 0) & (w0 * s >= -eps) & (w1 * s >= -eps) & (w2 * s >= -eps)
    ray = np.stack([(pu - camera.cx) / camera.fx, (pv - camera.cy) / camera.fy, np.ones_like(pu)], axis=-1)
    denom = np.einsum("pi,pi->p", normals[t], ray)
    ok = inside & (np.abs(denom) > 1e-300)
    z = np.where(ok, offsets[t] / np.where(ok, denom, 1.0), np.inf)
    ok &= z > NEAR_M
    np.minimum.at(zbuf, (py * camera.width + px)[ok], z[ok])
