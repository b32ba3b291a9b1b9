"""What a finished run hands to other 3DGS tools: ``model.ply`` (the trained SH degree only, its frame in
a header comment), ``cameras.json`` in the INRIA 3DGS layout and the training images beside it.

``cameras.json`` (as INRIA's ``camera_to_JSON`` writes it): a list of ``{"id", "img_name", "width",
"height", "position", "rotation", "fx", "fy"}`` where ``position`` is the camera centre and ``rotation``
the camera-to-world rotation (rows of the 3x3), OpenCV camera axes (x right, y down, z forward), in
the robot base frame. The poses are the ones the model was trained with (learned corrections applied).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from nbs_edge.errors import DataError
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.ply import save_ply
from nbs_edge.splat.views import TrainingView
from nbs_edge.storage import atomic_write_text

FRAME_COMMENT = "frame: robot base (nbs-edge 'base'), z up, metres; camera axes OpenCV (x right, y down, z forward)"
IMAGES_DIR = "images"


def write_model(model: Gaussians, path: Path, sh_degree: int) -> Path:
    """The model as a 3DGS PLY with SH bands up to ``sh_degree`` (the degree trained so far)."""
    return save_ply(model, path, sh_degree=sh_degree, comments=[FRAME_COMMENT, f"sh_degree: {sh_degree}"])


def camera_entry(index: int, name: str, T_world_camera: np.ndarray, fx: float, fy: float, width: int,
                 height: int) -> dict[str, Any]:
    """One ``cameras.json`` entry (INRIA layout)."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    return {"id": index, "img_name": name, "width": int(width), "height": int(height),
            "position": T[:3, 3].tolist(), "rotation": T[:3, :3].tolist(), "fx": float(fx), "fy": float(fy)}


def write_cameras(views: list[TrainingView], poses: list[np.ndarray], root: Path) -> Path:
    """``root/cameras.json`` and ``root/images/<name>.png`` of the training views at ``poses`` [4, 4]."""
    if len(views) != len(poses):
        raise DataError(f"cameras.json: {len(views)} views but {len(poses)} poses")
    (root / IMAGES_DIR).mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (v, T) in enumerate(zip(views, poses, strict=True)):
        rgb = (v.image.detach().clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
        if not cv2.imwrite(str(root / IMAGES_DIR / f"{v.name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise DataError(f"{root / IMAGES_DIR / v.name}.png: could not be written")
        entries.append(camera_entry(i, v.name, T, v.camera.fx, v.camera.fy, v.camera.width, v.camera.height))
    path = root / "cameras.json"
    atomic_write_text(path, json.dumps(entries, indent=1), what="cameras.json")
    return path


def read_cameras(path: Path) -> list[dict[str, Any]]:
    """The entries of a ``cameras.json`` (DataError naming the file when it is not one)."""
    try:
        entries = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable cameras.json ({exc})") from None
    keys = {"img_name", "width", "height", "position", "rotation", "fx", "fy"}
    if not isinstance(entries, list) or not all(isinstance(e, dict) and keys <= set(e) for e in entries):
        raise DataError(f"{path}: not the INRIA cameras.json layout (a list of objects with {sorted(keys)})")
    return entries


def entry_pose(entry: dict[str, Any]) -> np.ndarray:
    """T_world_camera [4, 4] of a ``cameras.json`` entry."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(entry["rotation"], dtype=np.float64)
    T[:3, 3] = np.asarray(entry["position"], dtype=np.float64)
    return T
