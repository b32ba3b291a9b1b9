"""Per-view camera pose corrections on SO(3) x R^3, optimised with their own Adam.

Each view ``i`` owns ``delta[i] = (omega, tau)`` (axis-angle rad, translation m), zero at start.
The correction is a LEFT multiplication of the world-to-camera matrix, i.e. it acts in the camera frame::

    T_camera_world' = [exp(omega), tau; 0, 1] @ T_camera_world

so ``tau`` is a shift of the camera-frame points (metres along the OpenCV camera axes).
Views can be added at any time: ``add_views`` appends zero rows and zero Adam moments.
"""

from __future__ import annotations

import torch
from torch import Tensor

from nbs_edge.errors import DataError


def so3_exp(omega: Tensor) -> Tensor:
    """Rodrigues: axis-angle [3] to a rotation [3, 3], differentiable at 0 (Taylor branch)."""
    theta2 = (omega * omega).sum()
    theta = torch.sqrt(theta2.clamp_min(1e-12))
    small = theta2 < 1e-8
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    zero = omega.new_zeros(())
    wx, wy, wz = omega.unbind()
    Kx = torch.stack([torch.stack([zero, -wz, wy]), torch.stack([wz, zero, -wx]), torch.stack([-wy, wx, zero])])
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device)
    return eye + a * Kx + b * (Kx @ Kx)


def correction_matrix(delta: Tensor) -> Tensor:
    """delta [6] = (omega, tau) to the 4x4 correction [[exp(omega), tau], [0, 1]]."""
    top = torch.cat([so3_exp(delta[:3]), delta[3:, None]], dim=1)
    bottom = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=delta.dtype, device=delta.device)
    return torch.cat([top, bottom], dim=0)


class CameraCorrections:
    """Pose corrections of every training view and their optimizer."""

    def __init__(self, num_views: int = 0, lr: float = 1e-4, enabled: bool = True) -> None:
        self.enabled = enabled
        self.lr = lr
        self._build(torch.zeros(num_views, 6))

    def _build(self, deltas: Tensor) -> None:
        self.deltas = torch.nn.Parameter(deltas.detach().clone().float())
        self.optimizer = torch.optim.Adam([{"params": [self.deltas], "lr": self.lr, "name": "camera"}], eps=1e-15)

    @property
    def num_views(self) -> int:
        return int(self.deltas.shape[0])

    def add_views(self, m: int = 1) -> None:
        """Append ``m`` zero corrections; existing corrections and Adam moments are kept."""
        old = self.deltas
        new = torch.nn.Parameter(torch.cat([old.detach(), old.new_zeros(m, 6)]))
        state = self.optimizer.state.pop(old, None)
        self.optimizer.param_groups[0]["params"][0] = new
        if state:
            self.optimizer.state[new] = {k: v if k == "step" else torch.cat([v, v.new_zeros(m, 6)])
                                         for k, v in state.items()}
        self.deltas = new

    def apply(self, index: int, viewmat: Tensor) -> Tensor:
        """Corrected T_camera_world [4, 4] of view ``index`` (differentiable in the correction)."""
        if not 0 <= index < self.num_views:
            raise DataError(f"CameraCorrections: view {index} out of range 0..{self.num_views - 1}")
        if not self.enabled:
            return viewmat
        return correction_matrix(self.deltas[index]) @ viewmat

    def penalty(self, index: int) -> Tensor:
        """L2 penalty ``|delta_i|^2`` of one view's correction."""
        return (self.deltas[index] ** 2).sum()

    def step(self) -> None:
        if self.enabled:
            self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)

    def corrected_T_world_camera(self, index: int, T_world_camera: Tensor) -> Tensor:
        """The refined camera pose T_world_camera [4, 4] float64 of view ``index`` (no grad)."""
        with torch.no_grad():
            T_cw = torch.linalg.inv(T_world_camera.double())
            return torch.linalg.inv(correction_matrix(self.deltas[index].double()) @ T_cw)

    def state_dict(self) -> dict:
        return {"deltas": self.deltas.detach().clone(), "optimizer": self.optimizer.state_dict(),
                "enabled": self.enabled, "lr": self.lr}

    def load_state_dict(self, state: dict) -> None:
        try:
            self.lr = float(state["lr"])
            self.enabled = bool(state["enabled"])
            self._build(state["deltas"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (KeyError, ValueError, RuntimeError) as exc:
            raise DataError(f"CameraCorrections state: cannot restore ({exc})") from None
