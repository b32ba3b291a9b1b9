"""Sim speed: views per second of the ground-truth renderer and the full sensor frame, and a 50-view capture.

    python -m bench.sims [--quick]

Scene ``bunny`` (seed 0), camera poses on the paper's sphere around the object. Per size
(160x120, 320x240): exact render views/s (wall clock) and CPU ms per view (robust to other jobs
on a shared box), full sim frames/s (render + RGB-D sensor model + pose noise), and the ray cast
alone (embreex called directly, as ``sims.renderer`` does) against the baseline of the same rays
through trimesh's ``RayMeshIntersector`` (embree backend), measured in the same run. Then the
wall time of ``write_capture`` with 50 training views (+ 34 eval views) at 160x120, against the
30 s target. Writes bench/results/sims.json: a list of rows {what, size, ...}.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from bench.common import median, time_runs, write_results
from nbs_edge.config import NbsConfig
from nbs_edge.planning.candidates import sample_camera_poses
from nbs_edge.sims.capture import write_capture
from nbs_edge.sims.world import SimWorld, sim_intrinsics

CAPTURE_TARGET_S = 30.0


def _poses(cfg: NbsConfig, n: int) -> np.ndarray:
    return sample_camera_poses(np.asarray(cfg.scene.object_center), cfg.planning, n, np.random.default_rng(0))


def bench_render(cfg: NbsConfig, width: int, height: int, runs: int) -> dict:
    cfg = cfg.model_copy(deep=True)
    cfg.camera.width, cfg.camera.height = width, height
    world = SimWorld(cfg)
    cam = sim_intrinsics(cfg)
    poses = _poses(cfg, runs + 1)
    it = iter(range(10**9))

    def render() -> None:
        world.renderer.render(cam, poses[next(it) % len(poses)])

    t_render = median(time_runs(render, runs))
    cpu0 = time.process_time()
    for _ in range(runs):
        render()
    cpu_render = (time.process_time() - cpu0) * 1e3 / runs  # CPU ms: robust to other jobs on a shared box

    def frame() -> None:
        k = next(it)
        world.camera_view(k, poses[k % len(poses)])

    t_frame = median(time_runs(frame, runs))
    rays = cam.rays().reshape(-1, 3)
    T = poses[0]
    dirs = rays @ T[:3, :3].T
    origins = np.broadcast_to(T[:3, 3], dirs.shape).copy()
    t_cast = median(time_runs(lambda: world.renderer.cast(origins, dirs), runs))
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    tri = world.renderer._tri
    mesh = trimesh.Trimesh(tri.reshape(-1, 3), np.arange(len(tri) * 3).reshape(-1, 3), process=False)
    rmi = RayMeshIntersector(mesh)
    t_base = median(time_runs(lambda: rmi.intersects_id(origins, dirs, multiple_hits=False, return_locations=True),
                              runs))
    return {"what": "render", "size": f"{width}x{height}", "triangles": world.renderer.n_triangles,
            "render_ms": t_render, "render_views_per_s": 1e3 / t_render, "render_cpu_ms": cpu_render,
            "render_views_per_cpu_s": 1e3 / cpu_render,
            "frame_ms": t_frame, "frames_per_s": 1e3 / t_frame,
            "cast_ms": t_cast, "baseline_trimesh_cast_ms": t_base, "cast_speedup_vs_trimesh": t_base / t_cast}


def bench_capture(cfg: NbsConfig, views: int, eval_views: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = write_capture(cfg, Path(tmp) / "bench.mcap", views, eval_views, progress=False)
        seconds = time.perf_counter() - t0
        size = os.path.getsize(summary.path)
    return {"what": "capture", "size": f"{cfg.camera.width}x{cfg.camera.height}", "train_views": views,
            "eval_views": eval_views, "seconds": seconds, "target_s": CAPTURE_TARGET_S,
            "fraction_of_target": seconds / CAPTURE_TARGET_S, "file_mb": size / 2**20}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, 10-view capture")
    args = ap.parse_args()
    cfg = NbsConfig()
    runs = 5 if args.quick else 20
    rows = [bench_render(cfg, w, h, runs) for w, h in ((160, 120), (320, 240))]
    views, eval_views = (10, 4) if args.quick else (50, 34)
    rows.append(bench_capture(cfg, views, eval_views))
    console = Console()
    table = Table(title="sims: bunny scene, median of runs")
    for col in ("size", "render views/s", "render CPU ms", "sim frames/s", "cast ms", "trimesh cast ms", "speedup"):
        table.add_column(col)
    for r in rows[:2]:
        table.add_row(r["size"], f"{r['render_views_per_s']:.1f}", f"{r['render_cpu_ms']:.1f}",
                      f"{r['frames_per_s']:.1f}", f"{r['cast_ms']:.1f}",
                      f"{r['baseline_trimesh_cast_ms']:.1f}", f"{r['cast_speedup_vs_trimesh']:.2f}x")
    console.print(table)
    cap = rows[2]
    console.print(f"capture: {cap['train_views']} + {cap['eval_views']} eval views at {cap['size']} in "
                  f"{cap['seconds']:.1f} s ({cap['fraction_of_target']:.2f} of the {CAPTURE_TARGET_S:.0f} s target), "
                  f"{cap['file_mb']:.1f} MiB")
    console.print(f"wrote {write_results('sims', rows)}")


if __name__ == "__main__":
    main()
