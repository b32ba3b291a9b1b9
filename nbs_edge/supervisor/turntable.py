"""``report/turntable.gif``: the final splat rendered from a ring of cameras around the object, on the
held-out trajectory (the ring's radius and height are those of the held-out views; a real rig, which
has none, uses its training views)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from nbs_edge.geometry import PinholeCamera, inverse, look_at
from nbs_edge.splat.types import RasterCamera
from nbs_edge.splat.views import TrainingView

FRAMES = 36
FRAME_MS = 80
MAX_WIDTH = 320
MIN_WIDTH = 240  # a smaller camera is rendered at this width (same field of view)


def turntable_poses(center: Sequence[float], views: Sequence[TrainingView], frames: int = FRAMES) -> list[np.ndarray]:
    """T_world_camera of ``frames`` cameras on a horizontal circle about the object's vertical axis, looking at
    ``center``, at the median distance and elevation of ``views`` (starting at the first view's azimuth)."""
    c = np.asarray(center, dtype=float)
    rel = np.array([v.T_world_camera[:3, 3] - c for v in views]) if views else np.array([[0.4, 0.0, 0.3]])
    dist = float(np.median(np.linalg.norm(rel, axis=1)))
    elev = float(np.median(np.arcsin(np.clip(rel[:, 2] / np.maximum(np.linalg.norm(rel, axis=1), 1e-9), -1, 1))))
    elev = float(np.clip(elev, -1.4, 1.4))  # look_at needs a view direction that is not vertical
    az0 = math.atan2(rel[0, 1], rel[0, 0])
    poses = []
    for k in range(frames):
        az = az0 + 2 * math.pi * k / frames
        eye = c + dist * np.array([math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), math.sin(elev)])
        poses.append(look_at(eye, c))
    return poses


def render_frames(model, poses: Sequence[np.ndarray], camera: PinholeCamera, sh_degree: int,  # noqa: ANN001
                  backend: str = "auto") -> list[np.ndarray]:
    """RGB uint8 [H, W, 3] renders of ``model`` (a Gaussians) at each pose (white background)."""
    K = torch.from_numpy(camera.K).float()
    white = torch.ones(3)
    out = []
    with torch.no_grad():
        for T in poses:
            cam = RasterCamera(viewmat=torch.from_numpy(inverse(T)).float(), K=K, width=camera.width,
                               height=camera.height)
            rgb = model.render(cam, sh_degree, background=white, extras=False, backend=backend).color[..., :3]
            out.append((rgb.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8))
    return out


def write_turntable(model, poses: Sequence[np.ndarray], camera: PinholeCamera, sh_degree: int,  # noqa: ANN001
                    backend: str, path: Path) -> Path:
    """The frames as a looping GIF at ``path`` (rendered at least MIN_WIDTH, scaled to at most MAX_WIDTH wide)."""
    if camera.width < MIN_WIDTH:
        k = MIN_WIDTH / camera.width
        camera = PinholeCamera(MIN_WIDTH, round(camera.height * k), camera.fx * k, camera.fy * k, camera.cx * k,
                               camera.cy * k)
    frames = [Image.fromarray(f) for f in render_frames(model, poses, camera, sh_degree, backend)]
    if frames and frames[0].width > MAX_WIDTH:
        size = (MAX_WIDTH, round(frames[0].height * MAX_WIDTH / frames[0].width))
        frames = [f.resize(size, Image.LANCZOS) for f in frames]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=FRAME_MS, loop=0, optimize=False)
    return path
