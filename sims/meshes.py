"""Triangle-mesh primitives for the sim scenes: boxes, spheres, tori, ridged vases, smooth blobs.

Every builder returns ``(vertices [V, 3] float64, faces [F, 3] int64)`` with outward-facing,
counter-clockwise triangles, in metres, centred at the origin unless a centre is given.
Random shapes take a ``numpy.random.Generator`` so scenes are reproducible from a seed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

Mesh = tuple[np.ndarray, np.ndarray]


def _out(m: trimesh.Trimesh) -> Mesh:
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def box(extents: tuple[float, float, float], center: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Mesh:
    """Axis-aligned box with side lengths ``extents`` (m)."""
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return _out(m)


def sphere(radius: float, center: tuple[float, float, float] = (0.0, 0.0, 0.0), subdivisions: int = 4) -> Mesh:
    """Icosphere; the chord error is about radius * (1.1 / 2**subdivisions)**2 / 8."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    m.apply_translation(center)
    return _out(m)


def torus(major: float, minor: float, sections: int = 48) -> Mesh:
    """Torus around the z axis."""
    return _out(trimesh.creation.torus(major, minor, major_sections=sections, minor_sections=sections // 2))


def ridged_vase(radius: float, height: float, ridges: int = 9, ridge_depth: float = 0.12,
                n_theta: int = 96, n_z: int = 24) -> Mesh:
    """Closed surface of revolution standing on z = 0 with ``ridges`` vertical ridges (relative depth)."""
    theta = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    z = np.linspace(0.0, height, n_z)
    profile = 1.0 - 0.25 * np.sin(np.pi * z / height) ** 2  # a waist
    r = radius * profile[:, None] * (1.0 + ridge_depth * np.cos(ridges * theta)[None, :])
    ring = np.stack([r * np.cos(theta)[None, :], r * np.sin(theta)[None, :], np.broadcast_to(z[:, None], r.shape)], -1)
    verts = ring.reshape(-1, 3)
    faces = []
    for i in range(n_z - 1):
        for j in range(n_theta):
            a, b = i * n_theta + j, i * n_theta + (j + 1) % n_theta
            c, d = a + n_theta, b + n_theta
            faces += [(a, b, d), (a, d, c)]
    bottom, top = len(verts), len(verts) + 1
    verts = np.vstack([verts, [0.0, 0.0, 0.0], [0.0, 0.0, height]])
    last = (n_z - 1) * n_theta
    for j in range(n_theta):
        faces.append((bottom, (j + 1) % n_theta, j))
        faces.append((top, last + j, last + (j + 1) % n_theta))
    return verts, np.asarray(faces, dtype=np.int64)


def rows_times(v: np.ndarray, M: np.ndarray) -> np.ndarray:
    """v @ M for v (N, 3), M (3, K) as three broadcast multiply-adds.

    numpy's BLAS matmul of a tall (N, 3) array starts a thread pool that, on a busy 2-core box,
    is 20-80x slower than this (measured: 132 ms vs 1.6 ms for N = 76800).
    """
    return v[:, 0:1] * M[0] + v[:, 1:2] * M[1] + v[:, 2:3] * M[2]


def smooth_noise(directions: np.ndarray, rng: np.random.Generator, waves: int = 5, freq: float = 2.0) -> np.ndarray:
    """A smooth random field on points (N, 3): mean of ``waves`` random plane waves, in [-1, 1]."""
    k = rng.normal(size=(waves, 3))
    k *= freq / np.linalg.norm(k, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, waves)
    dt = directions.dtype if directions.dtype == np.float32 else np.float64
    arg = rows_times(directions, k.T.astype(dt)) + phase.astype(dt)
    return np.sin(arg, out=arg).mean(axis=1)


def blob(radius: float, rng: np.random.Generator, bumpiness: float = 0.25) -> Mesh:
    """A smooth, star-shaped random blob of mean radius ``radius``."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    d = np.asarray(m.vertices)
    r = radius * (1.0 + bumpiness * smooth_noise(d, rng, waves=6, freq=2.5))
    return d * r[:, None], np.asarray(m.faces, dtype=np.int64)


def implicit(sdf: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray, resolution: int = 56,
             smooth_iterations: int = 10) -> Mesh:
    """Mesh of {sdf < 0} inside the box [lo, hi] by marching cubes, Taubin-smoothed."""
    from skimage.measure import marching_cubes

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    axes = [np.linspace(lo[i], hi[i], resolution) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    values = sdf(grid.reshape(-1, 3)).reshape(grid.shape[:3])
    spacing = (hi - lo) / (resolution - 1)
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=tuple(spacing), gradient_direction="ascent")
    m = trimesh.Trimesh(verts + lo, faces, process=True)
    trimesh.smoothing.filter_taubin(m, iterations=smooth_iterations)
    m.fix_normals()
    return _out(m)


def _ellipsoid_sdf(p: np.ndarray, c: np.ndarray, radii: np.ndarray) -> np.ndarray:
    q = (p - c) / radii
    return (np.linalg.norm(q, axis=-1) - 1.0) * radii.min()


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def bunny_standin(rng: np.random.Generator, resolution: int = 48) -> Mesh:
    """A smooth bunny-like shape (body, head, two ears, tail) of unit height, base on z = 0, facing +x."""
    j = rng.uniform(-0.04, 0.04, size=8)
    parts = [
        (np.array([0.0, 0.0, 0.32]), np.array([0.42, 0.30, 0.32]) * (1 + j[0])),      # body
        (np.array([0.30 + j[1], 0.0, 0.58]), np.array([0.20, 0.17, 0.17])),              # head
        (np.array([0.24, 0.07, 0.85 + j[2]]), np.array([0.05, 0.035, 0.18 + j[3]])),      # ear
        (np.array([0.26, -0.08, 0.84 + j[4]]), np.array([0.05, 0.035, 0.17 + j[5]])),     # ear
        (np.array([-0.42, 0.0, 0.36 + j[6]]), np.array([0.08, 0.08, 0.08])),              # tail
        (np.array([0.22, 0.12, 0.07]), np.array([0.16, 0.08, 0.07 + j[7] * 0.5])),        # front paw
        (np.array([0.22, -0.12, 0.07]), np.array([0.16, 0.08, 0.07])),                    # front paw
    ]

    def sdf(p: np.ndarray) -> np.ndarray:
        d = _ellipsoid_sdf(p, *parts[0])
        for c, r in parts[1:]:
            d = _smooth_min(d, _ellipsoid_sdf(p, c, r), 0.06)
        return d

    v, f = implicit(sdf, np.array([-0.6, -0.45, -0.05]), np.array([0.6, 0.45, 1.1]), resolution)
    v[:, 2] -= v[:, 2].min()
    return v / (v[:, 2].max()), f


def place_on_table(vertices: np.ndarray, xy: tuple[float, float], table_z: float, height: float | None = None,
                   yaw: float = 0.0) -> np.ndarray:
    """Scale to ``height`` (m, if given), turn by ``yaw`` about z, put the base on the table at ``xy``."""
    v = np.asarray(vertices, dtype=np.float64).copy()
    if height is not None:
        v *= height / max(np.ptp(v[:, 2]), 1e-12)
    c, s = np.cos(yaw), np.sin(yaw)
    v = v @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    center = 0.5 * (v.min(axis=0) + v.max(axis=0))
    v[:, 0] += xy[0] - center[0]
    v[:, 1] += xy[1] - center[1]
    v[:, 2] += table_z - v[:, 2].min()
    return v
