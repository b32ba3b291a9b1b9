"""A triangle mesh from the tactile pixel grid: neighbouring valid pixels make triangles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.errors import DataError


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    vertices: np.ndarray  # [V, 3]
    faces: np.ndarray  # [F, 3] int64 indices into vertices
    pixels: np.ndarray  # [V] flat pixel index (row * W + col) each vertex came from

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])


def grid_mesh(points: np.ndarray, valid: np.ndarray, max_edge_m: float) -> TriangleMesh:
    """Mesh of the pixel grid: each 2x2 block (a b / c d) gives triangles (a, b, c) and (b, d, c) where
    all three pixels are valid; triangles with an edge longer than ``max_edge_m`` are dropped.

    points [H, W, 3], valid [H, W] bool. Only vertices used by a kept triangle are returned.
    """
    pts = np.asarray(points, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    if pts.ndim != 3 or pts.shape[2] != 3 or ok.shape != pts.shape[:2]:
        raise DataError(f"grid_mesh: points must be [H, W, 3] with valid [H, W], got {pts.shape} and {ok.shape}")
    H, W = ok.shape
    idx = np.arange(H * W).reshape(H, W)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    flat_ok = ok.reshape(-1)
    tris = tris[flat_ok[tris].all(axis=1)]
    flat = pts.reshape(-1, 3)
    v = flat[tris]  # [F, 3, 3]
    edges = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], axis=1)
    tris = tris[np.linalg.norm(edges, axis=2).max(axis=1) <= max_edge_m]
    used, faces = np.unique(tris.ravel(), return_inverse=True)
    return TriangleMesh(flat[used], faces.reshape(-1, 3).astype(np.int64), used.astype(np.int64))
