"""The browser splat viewer (viser, the ``[live]`` extra): the Gaussians rendered by viser's splat
renderer, and camera views as frusta with their image as a thumbnail. 127.0.0.1 unless told otherwise.

Served by ``nbs-edge view RUN_DIR|model.ply`` and, during a run, by ``nbs-edge run --live`` (updated
every ``recording.splat_every`` steps). Everything is in the base frame (metres, z up); camera poses
are ``T_world_camera`` with the OpenCV camera frame.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nbs_edge.errors import ConfigError, DataError, import_extra
from nbs_edge.geometry import matrix_to_quat
from nbs_edge.recording.live import check_port_free

log = logging.getLogger(__name__)
DEFAULT_PORT = 8080
THUMBNAIL_WIDTH = 160


def import_viser() -> Any:
    return import_extra("viser", "the browser viewer", "viser", "live")


@dataclass(frozen=True)
class ViewerCamera:
    """One camera view: pose, pinhole, colour (r, g, b in 0..255) and an optional RGB uint8 image."""

    name: str
    T_world_camera: np.ndarray  # [4, 4]
    width: int
    height: int
    fy: float
    color: tuple[int, int, int]
    image: np.ndarray | None = None  # [H, W, 3] uint8


@dataclass(frozen=True)
class SplatArrays:
    """Gaussians as the viewer takes them (base frame)."""

    centers: np.ndarray  # [N, 3] float32
    covariances: np.ndarray  # [N, 3, 3] float32
    rgbs: np.ndarray  # [N, 3] float32 in [0, 1]
    opacities: np.ndarray  # [N, 1] float32 in [0, 1]

    def __post_init__(self) -> None:
        n = self.centers.shape[0]
        if (self.centers.shape != (n, 3) or self.covariances.shape != (n, 3, 3) or self.rgbs.shape != (n, 3)
                or self.opacities.shape != (n, 1)):
            raise DataError(f"splat arrays: expected [N, 3], [N, 3, 3], [N, 3], [N, 1], got {self.centers.shape}, "
                            f"{self.covariances.shape}, {self.rgbs.shape}, {self.opacities.shape}")


def thumbnail(image: np.ndarray, width: int = THUMBNAIL_WIDTH) -> np.ndarray:
    """An RGB uint8 image scaled down to ``width`` pixels (never up)."""
    import cv2

    h, w = image.shape[:2]
    if w <= width:
        return np.ascontiguousarray(image)
    return cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)


class SplatViewer:
    """A viser server showing one splat and a set of camera views; :meth:`show_splat` / :meth:`show_cameras`
    replace what is shown (thread-safe). Use as a context manager or call :meth:`close`."""

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_PORT, title: str = "nbs-edge") -> None:
        viser = import_viser()
        if port:
            check_port_free(host, port, "browser viewer")
        self._server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.host, self.port = host, int(self._server.get_port())
        if port and self.port != port:  # viser moves on to the next free port; we promised this one
            self._server.stop()
            raise ConfigError(f"browser viewer: port {port} was taken meanwhile (viser took {self.port})")
        self._lock = threading.Lock()
        self._cameras: dict[str, Any] = {}  # name -> viser frustum handle
        self._framed = False
        self.splat_updates = 0  # how often show_splat ran (tests, logs)
        self.shown_gaussians = 0
        self._server.scene.set_up_direction("+z")
        self._server.scene.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, section_size=0.5)
        log.info("browser viewer on %s", self.url)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def show_splat(self, splat: SplatArrays) -> None:
        with self._lock:
            if not self._framed and len(splat.centers):
                self._frame(splat.centers)
            self._server.scene.add_gaussian_splats("/splat", centers=splat.centers, covariances=splat.covariances,
                                                   rgbs=splat.rgbs, opacities=splat.opacities)
            self.splat_updates += 1
            self.shown_gaussians = len(splat.centers)

    def _frame(self, points: np.ndarray) -> None:
        """Point the initial camera at the bulk of ``points`` [N, 3] from above and to the side."""
        centre = np.median(points, axis=0)
        radius = float(np.percentile(np.linalg.norm(points - centre, axis=1), 90)) or 0.1
        cam = self._server.initial_camera
        cam.look_at = tuple(float(v) for v in centre)
        cam.position = tuple(float(v) for v in centre + np.array([-2.5, -2.5, 2.0]) * radius)
        cam.up = (0.0, 0.0, 1.0)
        self._framed = True

    def show_cameras(self, cameras: Sequence[ViewerCamera], scale: float = 0.05) -> None:
        with self._lock:
            for name in set(self._cameras) - {c.name for c in cameras}:
                self._cameras.pop(name).remove()
            for cam in cameras:
                T = np.asarray(cam.T_world_camera, dtype=np.float64)
                q = matrix_to_quat(T[:3, :3])  # x, y, z, w
                fov = 2.0 * float(np.arctan2(cam.height / 2.0, cam.fy))
                self._cameras[cam.name] = self._server.scene.add_camera_frustum(
                    f"/cameras/{cam.name}", fov=fov, aspect=cam.width / cam.height, scale=scale, color=cam.color,
                    image=None if cam.image is None else thumbnail(cam.image), format="jpeg",
                    wxyz=(q[3], q[0], q[1], q[2]), position=tuple(T[:3, 3]))

    def close(self) -> None:
        self._server.stop()

    def __enter__(self) -> SplatViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["DEFAULT_PORT", "SplatArrays", "SplatViewer", "ViewerCamera", "import_viser", "thumbnail"]
