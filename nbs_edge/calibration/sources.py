"""Recorded inputs of the calibration commands (``--from``): an image folder or a session MCAP.

- image folder: every ``*.png``, ``*.jpg``, ``*.jpeg`` (any case), sorted by name, as RGB; a file
  that does not decode is a skipped view named by its file name;
- MCAP: the colour frames of one camera (``SessionReader.rgbd_frames``), named ``frame-<seq>``, and
  for hand-eye each frame paired with the arm state recorded last before it (at most ``max_gap_s``
  earlier, and the arm idle, not moving).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nbs_edge.calibration.detect import SkippedView
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class NamedImages:
    """Decoded images (name, RGB or grey uint8) in order, and the files that would not decode."""

    images: list[tuple[str, np.ndarray]]
    unreadable: list[SkippedView]
    intrinsics: PinholeCamera | None = None  # the recording's own camera model, when it has one


def image_folder(path: str | Path, grey: bool = False) -> NamedImages:
    """Every PNG / JPEG in the folder ``path``; DataError when it has none."""
    import cv2

    p = Path(path)
    if not p.is_dir():
        raise DataError(f"--from {p}: not a folder of images or an .mcap file")
    files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DataError(f"--from {p}: no PNG or JPEG images in the folder")
    images, bad = [], []
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR)
        if img is None:
            bad.append(SkippedView(f.name, "not a readable PNG/JPEG"))
            continue
        images.append((f.name, img if grey else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))
    return NamedImages(images, bad)


def _reader(path: str | Path):  # noqa: ANN202 - SessionReader
    from nbs_edge.recording import SessionReader

    p = Path(path)
    if not p.is_file():
        raise DataError(f"--from {p}: file not found")
    return SessionReader(p)


def mcap_images(path: str | Path, camera_id: str) -> NamedImages:
    """Colour frames of ``camera_id`` from a session MCAP, with the recorded intrinsics of the first."""
    images: list[tuple[str, np.ndarray]] = []
    intrinsics = None
    with _reader(path) as r:
        for frame in r.rgbd_frames(camera_id):
            images.append((f"frame-{frame.provenance.seq:04d}", frame.color))
            intrinsics = intrinsics or frame.intrinsics
    if not images:
        raise DataError(f"--from {path}: no frames of camera '{camera_id}'")
    return NamedImages(images, [], intrinsics)


def load_images(path: str | Path, camera_id: str) -> NamedImages:
    """An image folder or, for a ``.mcap`` file, the camera's frames in it."""
    return mcap_images(path, camera_id) if Path(path).suffix.lower() == ".mcap" else image_folder(path)


@dataclass(frozen=True, eq=False)
class RecordedPose:
    name: str
    T_base_tcp: np.ndarray  # [4, 4]
    image: np.ndarray  # RGB
    intrinsics: PinholeCamera


def mcap_pose_pairs(path: str | Path, camera_id: str, arm_id: str,
                    max_gap_s: float = 5.0) -> tuple[list[RecordedPose], list[SkippedView]]:
    """Each colour frame with the arm's pose recorded last before it (hand-eye ``--from``), and the frames
    skipped: no arm state within ``max_gap_s`` before, or that state says the arm was moving."""
    from nbs_edge.hal.readings import ArmMode

    with _reader(path) as r:
        states = [(s.provenance.t_host_ns, s.T_base_tcp, s.mode) for s in r.arm_states(arm_id)]
        if not states:
            raise DataError(f"--from {path}: no states of arm '{arm_id}'")
        t_states = np.array([t for t, _, _ in states])
        out, skipped = [], []
        for frame in r.rgbd_frames(camera_id):
            t, name = frame.provenance.t_host_ns, f"frame-{frame.provenance.seq:04d}"
            k = int(np.searchsorted(t_states, t, side="right")) - 1
            if k < 0 or (t - t_states[k]) * 1e-9 > max_gap_s:
                skipped.append(SkippedView(name, f"no arm state within {max_gap_s} s before the frame"))
            elif states[k][2] != ArmMode.IDLE:
                skipped.append(SkippedView(name, f"the arm was {states[k][2]}"))
            else:
                out.append(RecordedPose(name, states[k][1], frame.color, frame.intrinsics))
    if not out:
        raise DataError(f"--from {path}: no frame of camera '{camera_id}' has an arm state of '{arm_id}' "
                        f"(idle) within {max_gap_s} s before it")
    return out, skipped


def tactile_images(path: str | Path, sensor_id: str) -> NamedImages:
    """Raw tactile images: an image folder, or the tactile frames of ``sensor_id`` in a session MCAP."""
    if Path(path).suffix.lower() != ".mcap":
        return image_folder(path)
    with _reader(path) as r:
        images = [(f"tactile-{f.provenance.seq:04d}", f.image) for f in r.tactile_frames(sensor_id)]
    if not images:
        raise DataError(f"--from {path}: no frames of tactile sensor '{sensor_id}'")
    return NamedImages(images, [])


__all__ = ["IMAGE_SUFFIXES", "NamedImages", "RecordedPose", "image_folder", "load_images", "mcap_images",
           "mcap_pose_pairs", "tactile_images"]
