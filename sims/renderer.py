"""Exact ground-truth renderer: one ray per pixel centre against the scene's triangle meshes.

Backend choice (measured on this 2-core x86_64 box, 22.5k triangles, rays only):

=====================================  =========  =========
backend                                 160x120    320x240
=====================================  =========  =========
trimesh ``RayMeshIntersector`` (embree)  16 ms      41 ms
embreex ``EmbreeScene.run`` directly      6 ms      19 ms
Open3D 0.20 ``RaycastingScene``           4 ms       9 ms
=====================================  =========  =========

Open3D casts about twice as fast, but it is a 400 MB wheel that needs ``libusb`` and imports
plotly/dash at start-up, while a whole 160x120 view (cast + shading + textures) costs ~17 ms of
CPU (77 ms at 320x240; ``python -m bench.sims``) with embreex either way. So we call embreex (already a dependency through trimesh) directly,
and fall back to trimesh's numpy intersector (needs ``rtree``, a dependency off x86_64) where
embreex is not installed (it ships x86_64 wheels only).
Embree works in float32: hit distances are good to ~1e-7 relative, far below 1e-4 m.

Outputs per view (:class:`RenderResult`): shaded colour (Lambert + ambient on the procedural
textures, a one-bounce reflection on ``specular`` objects), z-depth along the OpenCV camera z
axis (float32 m, 0 = no hit), instance ids, the object mask, camera-frame normals, the cosine
of incidence (for grazing-angle holes) and, on specular pixels, the depth of the mirror image
(what a depth sensor reports there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.geometry import FisheyeCamera, PinholeCamera
from nbs_edge.sims.meshes import rows_times
from nbs_edge.sims.scenes import Scene, SceneObject

MISS_COLOR = np.zeros(3)
MIRROR_TINT = np.array([0.75, 0.78, 0.82])
MIRROR_REFLECTANCE = 0.85


@dataclass(frozen=True)
class RayHits:
    """Nearest hits of N rays: distance t (N,) (inf = miss), face (N,) (-1 = miss), barycentric u, v (N,)."""

    t: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0


class _EmbreeBackend:
    def __init__(self, triangles: np.ndarray) -> None:
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, np.ascontiguousarray(triangles, dtype=np.float32))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> RayHits:
        res = self._scene.run(np.ascontiguousarray(origins, np.float32), np.ascontiguousarray(dirs, np.float32),
                              output=1)
        face = res["primID"].astype(np.int64)
        t = np.where(face >= 0, res["tfar"].astype(np.float64), np.inf)
        return RayHits(t, face, res["u"].astype(np.float64), res["v"].astype(np.float64))


class _TrimeshBackend:
    """Pure numpy fallback (slow, exact in float64)."""

    def __init__(self, triangles: np.ndarray) -> None:
        import trimesh
        from trimesh.ray.ray_triangle import RayMeshIntersector

        n = len(triangles)
        self._tri = triangles
        mesh = trimesh.Trimesh(triangles.reshape(-1, 3), np.arange(3 * n).reshape(n, 3), process=False)
        self._rmi = RayMeshIntersector(mesh)

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> RayHits:
        import trimesh

        n = len(origins)
        t = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        u = np.zeros(n)
        v = np.zeros(n)
        if n == 0:
            return RayHits(t, face, u, v)
        tri, ray, loc = self._rmi.intersects_id(origins, dirs, multiple_hits=False, return_locations=True)
        if len(tri):
            t[ray] = np.einsum("ij,ij->i", loc - origins[ray], dirs[ray])
            face[ray] = tri
            bary = trimesh.triangles.points_to_barycentric(self._tri[tri], loc)
            u[ray], v[ray] = bary[:, 1], bary[:, 2]
        return RayHits(t, face, u, v)


def _make_backend(triangles: np.ndarray) -> _EmbreeBackend | _TrimeshBackend:
    try:
        return _EmbreeBackend(triangles)
    except ImportError:
        return _TrimeshBackend(triangles)


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One exact view. Arrays are (H, W[, 3]); every one is finite."""

    color: np.ndarray  # [H, W, 3] uint8, clean
    color_f: np.ndarray  # [H, W, 3] float32 in [0, 1], clean (before 8-bit rounding)
    depth: np.ndarray  # [H, W] float32 z-depth metres, 0 = no hit
    ray_range: np.ndarray  # [H, W] float32 distance along the pixel ray, 0 = no hit
    instances: np.ndarray  # [H, W] int32, 0 = no hit
    object_mask: np.ndarray  # [H, W] bool, pixels on a target object
    normals: np.ndarray  # [H, W, 3] float32 camera-frame shading normals facing the camera (0 = no hit)
    cos_incidence: np.ndarray  # [H, W] float32 |cos| between ray and geometric normal (0 = no hit)
    specular: np.ndarray  # [H, W] bool, pixels on a specular object
    mirror_depth: np.ndarray  # [H, W] float32 z-depth of the mirror image on specular pixels (0 = none)

    @property
    def hit(self) -> np.ndarray:
        return self.instances > 0


def pixel_rays(camera: PinholeCamera | FisheyeCamera, tolerance_px: float = 1e-6) -> np.ndarray:
    """Unit rays (H, W, 3) whose projection through ``camera`` (with its distortion) is each pixel centre.

    A pinhole camera with ``dist`` (Brown-Conrady) gets its undistorted rays polished by Newton steps
    on the distortion, so every ray re-projects onto its pixel centre within ``tolerance_px``;
    DataError where the distortion cannot be inverted over the image (it folds back).
    """
    rays = camera.rays()
    if not isinstance(camera, PinholeCamera) or not camera.dist:
        return rays
    grid = camera.pixel_grid().reshape(-1, 2)
    target = np.stack([(grid[:, 0] - camera.cx) / camera.fx, (grid[:, 1] - camera.cy) / camera.fy], axis=-1)
    xy = rays.reshape(-1, 3)[:, :2] / rays.reshape(-1, 3)[:, 2:3]
    h = 1e-7
    for _ in range(8):
        f0 = camera.distort_normalized(xy) - target
        if np.abs(f0).max() < 1e-13:
            break
        jx = (camera.distort_normalized(xy + [h, 0.0]) - camera.distort_normalized(xy - [h, 0.0])) / (2 * h)
        jy = (camera.distort_normalized(xy + [0.0, h]) - camera.distort_normalized(xy - [0.0, h])) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        xy = xy - np.stack([(jy[:, 1] * f0[:, 0] - jy[:, 0] * f0[:, 1]) / det,
                            (-jx[:, 1] * f0[:, 0] + jx[:, 0] * f0[:, 1]) / det], axis=-1)
    uv, _ = camera.project(np.concatenate([xy, np.ones((len(xy), 1))], axis=1))
    err = np.abs(uv - grid).max()
    if not np.isfinite(err) or err > tolerance_px:
        raise DataError(f"camera distortion {camera.dist} cannot be inverted over the {camera.width}x{camera.height} "
                        f"image (a pixel ray re-projects {err:.3g} px off)")
    d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).reshape(camera.height, camera.width, 3)


def check_pose(T: np.ndarray, what: str = "T_world_camera") -> np.ndarray:
    """A finite rigid (4, 4) float64 pose, or DataError naming ``what``."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise DataError(f"{what}: expected a finite 4x4 pose, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise DataError(f"{what}: not a rigid transform (rotation block not orthonormal or last row not 0 0 0 1)")
    return T


class Renderer:
    """Ray-casts a :class:`Scene` (or a subset of its objects). Build once per scene; render many views."""

    def __init__(self, scene: Scene, objects: list[SceneObject] | None = None) -> None:
        self.scene = scene
        self.objects = list(scene.objects if objects is None else objects)
        if not self.objects:
            raise DataError("Renderer: no objects to render")
        tris, face_obj, corner_n = [], [], []
        for k, o in enumerate(self.objects):
            v = np.asarray(o.vertices, np.float64)
            f = np.asarray(o.faces, np.int64)
            tri = v[f]  # [F, 3, 3]
            fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
            if o.smooth_shading:
                vn = np.zeros_like(v)
                np.add.at(vn, f.ravel(), np.repeat(fn, 3, axis=0))
                vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
                corner_n.append(vn[f])
            else:
                corner_n.append(np.repeat(fn[:, None], 3, axis=1))
            tris.append(tri)
            face_obj.append(np.full(len(f), k, dtype=np.int64))
        self._tri = np.concatenate(tris)
        self._face_obj = np.concatenate(face_obj)
        self._corner_n = np.concatenate(corner_n).astype(np.float32)  # shading only
        e1, e2 = self._tri[:, 1] - self._tri[:, 0], self._tri[:, 2] - self._tri[:, 0]
        fn = np.cross(e1, e2)
        self._face_n = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
        self._obj_ids = np.array([o.instance_id for o in self.objects], dtype=np.int32)
        self._obj_target = np.array([o.is_target for o in self.objects])
        self._obj_specular = np.array([o.specular for o in self.objects])
        self._backend = _make_backend(self._tri)
        self._ray_cache: dict[PinholeCamera | FisheyeCamera, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def n_triangles(self) -> int:
        return len(self._tri)

    # ------------------------------------------------------------------ rays

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> RayHits:
        """Nearest hits of rays (N, 3) origins and unit directions (N, 3), world frame."""
        origins = np.asarray(origins, np.float64).reshape(-1, 3)
        dirs = np.asarray(dirs, np.float64).reshape(-1, 3)
        return self._backend.cast(origins, dirs)

    def instance_of(self, hits: RayHits) -> np.ndarray:
        """Instance id (N,) of each hit, 0 for a miss."""
        out = np.zeros(len(hits.face), np.int32)
        h = hits.hit
        out[h] = self._obj_ids[self._face_obj[hits.face[h]]]
        return out

    def _shading_normals(self, face: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        cn = self._corner_n[face]  # [N, 3, 3] float32
        w = np.stack([1 - u - v, u, v], axis=1).astype(np.float32)
        n = np.einsum("nk,nkj->nj", w, cn).astype(np.float64)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)

    def _shade(self, points: np.ndarray, normals: np.ndarray, face: np.ndarray,
               footprint: np.ndarray | None = None) -> np.ndarray:
        """Lambert + ambient colour (N, 3) of hits at world points with camera-facing normals;
        ``footprint`` (N,): each hit's pixel size on the surface (m), for filtered image textures."""
        obj = self._face_obj[face]
        albedo = np.zeros((len(points), 3))
        for k in np.unique(obj):
            sel = obj == k
            fp = None if footprint is None else footprint[sel]
            albedo[sel] = self.objects[k].texture.evaluate(points[sel], fp)
        lam = np.clip(rows_times(normals, self.scene.light_dir[:, None])[:, 0], 0.0, 1.0)
        a = self.scene.ambient
        return albedo * (a + (1 - a) * lam)[:, None]

    # ------------------------------------------------------------------ views

    def _camera_rays(self, camera: PinholeCamera | FisheyeCamera) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays [N, 3] through the pixel centres (camera frame) and each pixel's angular size [N] (rad)."""
        cached = self._ray_cache.get(camera)
        if cached is None:
            rays = pixel_rays(camera)  # [H, W, 3]
            du = np.linalg.norm(np.gradient(rays, axis=1), axis=-1)
            dv = np.linalg.norm(np.gradient(rays, axis=0), axis=-1)
            cached = rays.reshape(-1, 3), np.maximum(du, dv).reshape(-1)
            if len(self._ray_cache) > 8:
                self._ray_cache.clear()
            self._ray_cache[camera] = cached
        return cached

    def render(self, camera: PinholeCamera | FisheyeCamera, T_world_camera: np.ndarray) -> RenderResult:
        """Render the view of ``camera`` at pose ``T_world_camera`` (4, 4); DataError for a bad pose.

        A lens (pinhole ``dist`` or a fisheye model) bends the pixel rays: each pixel centre sees
        along the ray that the camera model projects onto it (see :func:`pixel_rays`).
        """
        T = check_pose(T_world_camera)
        H, W = camera.height, camera.width
        rays_c, pixel_angle = self._camera_rays(camera)  # [N, 3] unit, camera frame; [N] rad
        R, t0 = T[:3, :3], T[:3, 3]
        dirs = rows_times(rays_c, R.T)
        origins = np.broadcast_to(t0, dirs.shape)
        hits = self.cast(origins, dirs)
        hit = hits.hit & np.isfinite(hits.t) & (hits.t > 0)
        n = len(dirs)
        color = np.broadcast_to(MISS_COLOR, (n, 3)).astype(np.float64)
        rng_ = np.zeros(n)
        inst = np.zeros(n, np.int32)
        obj_mask = np.zeros(n, bool)
        spec = np.zeros(n, bool)
        normals_w = np.zeros((n, 3))
        cos_inc = np.zeros(n)
        mirror_depth = np.zeros(n)
        if np.any(hit):
            f, u, v, tt = hits.face[hit], hits.u[hit], hits.v[hit], hits.t[hit]
            d = dirs[hit]
            p = t0 + d * tt[:, None]
            obj = self._face_obj[f]
            ns = self._shading_normals(f, u, v)
            ns = np.where((np.einsum("ij,ij->i", ns, d) > 0)[:, None], -ns, ns)
            cos_inc[hit] = np.abs(np.einsum("ij,ij->i", self._face_n[f], d))
            rng_[hit] = tt
            inst[hit] = self._obj_ids[obj]
            obj_mask[hit] = self._obj_target[obj]
            spec[hit] = self._obj_specular[obj]
            normals_w[hit] = ns
            footprint = tt * pixel_angle[hit] / np.maximum(cos_inc[hit], 0.05)
            c = self._shade(p, ns, f, footprint)
            sp = self._obj_specular[obj]
            if np.any(sp):
                c[sp], mirror_depth_sp = self._reflect(p[sp], d[sp], ns[sp], tt[sp])
                idx = np.flatnonzero(hit)[sp]
                mirror_depth[idx] = mirror_depth_sp * rays_c[idx, 2]
            color[hit] = c
        depth = (rng_ * rays_c[:, 2]).astype(np.float32)
        color_f = np.clip(color, 0.0, 1.0).astype(np.float32)
        normals_c = rows_times(normals_w, R).astype(np.float32)  # R^T n, row-wise
        return RenderResult(
            color=np.round(color_f * 255).astype(np.uint8).reshape(H, W, 3),
            color_f=color_f.reshape(H, W, 3),
            depth=depth.reshape(H, W),
            ray_range=rng_.astype(np.float32).reshape(H, W),
            instances=inst.reshape(H, W),
            object_mask=obj_mask.reshape(H, W),
            normals=normals_c.reshape(H, W, 3),
            cos_incidence=cos_inc.astype(np.float32).reshape(H, W),
            specular=spec.reshape(H, W),
            mirror_depth=mirror_depth.astype(np.float32).reshape(H, W),
        )

    def _reflect(self, p: np.ndarray, d: np.ndarray, n: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One-bounce mirror: colour (M, 3) and path length t1 + t2 (M,) (0 where the reflection misses)."""
        r = d - 2 * np.einsum("ij,ij->i", d, n)[:, None] * n
        o = p + n * 1e-5
        h = self.cast(o, r)
        color = np.broadcast_to(MIRROR_TINT * (1 - MIRROR_REFLECTANCE), (len(p), 3)).copy()
        path = np.zeros(len(p))
        ok = h.hit & np.isfinite(h.t)
        if np.any(ok):
            q = o[ok] + r[ok] * h.t[ok, None]
            nq = self._shading_normals(h.face[ok], h.u[ok], h.v[ok])
            nq = np.where((np.einsum("ij,ij->i", nq, r[ok]) > 0)[:, None], -nq, nq)
            color[ok] += MIRROR_REFLECTANCE * self._shade(q, nq, h.face[ok])
            path[ok] = t1[ok] + h.t[ok]
        return color, path
