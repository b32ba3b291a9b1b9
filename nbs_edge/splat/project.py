"""EWA projection of 3D Gaussians to the image (gsplat's conventions), vectorised torch.

world -> camera with ``viewmat`` (T_camera_world), 2D covariance ``J W Sigma W^T J^T`` with the
perspective Jacobian J evaluated at a mean clamped to 1.3x the field of view (as gsplat does),
0.3 px low-pass added to the diagonal, conic = its inverse.
Footprint: with ``opacities`` given, opacity-aware (as gsplat): the bounding box of the ellipse where alpha
reaches 1/255, 0.5 d^T conic d <= ln(255 o), i.e. half-widths sqrt(2 ln(255 o) cov_xx), sqrt(2 ln(255 o) cov_yy),
with a margin (1 % on the threshold + 0.01) so that binning by it loses no pixel the compositing uses;
Gaussians with o < 1/255 are culled. Without opacities, round 1's square of radius ceil(3 sigma_max).
``csrc/project.c`` is the same maths in C (the kernel backend); this module is its reference.
Everything is differentiable (autograd) w.r.t. means, quats, scales and viewmat.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

EPS2D = 0.3  # px^2 low-pass added to the 2D covariance
RADIUS_SIGMAS = 3.0  # round 1's footprint (no opacities given)
ALPHA_MIN = 1.0 / 255.0
FOOTPRINT_MARGIN = (1.01, 0.01)  # threshold ln(255 o) -> 1.01 ln(255 o) + 0.01


@dataclass
class Projection:
    """Per-Gaussian screen-space quantities for one view (N = all Gaussians, invisible ones have radius 0)."""

    means2d: Tensor  # [N, 2] pixel coordinates (pixel centres at +0.5)
    conics: Tensor  # [N, 3] (a, b, c) of the inverse 2D covariance [[a, b], [b, c]]
    depths: Tensor  # [N] camera-frame z
    radii: Tensor  # [N] int32, 0 = culled (ceil of the larger extent)
    extents: Tensor  # [N, 2] footprint half-widths in px (x, y), what the binning uses; 0 = culled
    means_cam: Tensor | None = None  # [N, 3] camera-frame means (torch projection only)
    rot_cam: Tensor | None = None  # [N, 3, 3] Gaussian axes in the camera frame, columns (torch projection only)
    normals: Tensor | None = None  # [N, 3] camera-frame normals (native projection, when asked for)

    @property
    def visible(self) -> Tensor:  # [N] bool
        return self.radii > 0


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """quats: [N, 4] (w, x, y, z), any norm -> [N, 3, 3] rotation matrices."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def project_gaussians(means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor,
                      width: int, height: int, near: float = 0.01, far: float = 1e3,
                      eps2d: float = EPS2D, opacities: Tensor | None = None) -> Projection:
    """means [N,3], quats [N,4] (w,x,y,z), scales [N,3] (activated), viewmat [4,4], K [3,3], opacities [N]
    (activated; None: round 1's 3-sigma footprint) -> Projection."""
    R = viewmat[:3, :3].to(means.dtype)
    t = viewmat[:3, 3].to(means.dtype)
    p = means @ R.T + t  # [N, 3]
    x, y, z = p.unbind(-1)
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))

    in_depth = (z > near) & (z < far)
    z_safe = torch.where(in_depth, z, torch.ones_like(z))  # avoids inf/NaN gradients of culled Gaussians
    rz = 1.0 / z_safe
    means2d = torch.stack((fx * x * rz + cx, fy * y * rz + cy), dim=-1)

    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    tx = z_safe * torch.clamp(x * rz, -lim_x_neg, lim_x_pos)
    ty = z_safe * torch.clamp(y * rz, -lim_y_neg, lim_y_pos)
    # M = J @ R_cam @ S (2 x 3 per Gaussian), cov2d = M M^T; J has two zeros, so it is applied row-wise.
    # Written without batched 3x3 matmuls (bmm on tiny matrices is slow on CPU).
    N = means.shape[0]
    rq = quat_to_rotmat(quats)  # [N, 3, 3]
    rot_cam = (R @ rq.permute(1, 0, 2).reshape(3, 3 * N)).reshape(3, N, 3).permute(1, 0, 2)  # R @ rq[n]
    A = rot_cam * scales[:, None, :]  # [N, 3, 3] axes scaled
    rz2 = rz * rz
    # per-row form (J has two zeros); measured faster than broadcasting over a [N, 2, 3] tensor
    M0 = (fx * rz)[:, None] * A[:, 0] - (fx * tx * rz2)[:, None] * A[:, 2]  # [N, 3]
    M1 = (fy * rz)[:, None] * A[:, 1] - (fy * ty * rz2)[:, None] * A[:, 2]
    a = (M0 * M0).sum(-1) + eps2d
    b = (M0 * M1).sum(-1)
    c = (M1 * M1).sum(-1) + eps2d
    det = a * c - b * b
    ok = in_depth & (det > 0)
    det_safe = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack((c / det_safe, -b / det_safe, a / det_safe), dim=-1)

    with torch.no_grad():
        radii, extents = footprint(means2d, a, c, det, ok, width, height, opacities)
    return Projection(means2d=means2d, conics=conics, depths=z, radii=radii, extents=extents, means_cam=p,
                      rot_cam=rot_cam)


def footprint(means2d: Tensor, a: Tensor, c: Tensor, det: Tensor, ok: Tensor, width: int, height: int,
              opacities: Tensor | None) -> tuple[Tensor, Tensor]:
    """(radii [N] int32, extents [N, 2]) from the 2D covariance (a, c diagonal, det) of each Gaussian."""
    if opacities is None:
        mid = 0.5 * (a + c)
        v1 = mid + torch.sqrt(torch.clamp(mid * mid - det, min=0.01))
        radius = torch.ceil(RADIUS_SIGMAS * torch.sqrt(v1))
        ex = ey = radius
        keep = ok & (radius > 0)
    else:
        o = opacities.detach().to(a.dtype)
        keep = ok & (o >= ALPHA_MIN)
        thr = torch.log(255.0 * o).clamp_min(0.0) * FOOTPRINT_MARGIN[0] + FOOTPRINT_MARGIN[1]
        ex, ey = torch.sqrt(2.0 * thr * a), torch.sqrt(2.0 * thr * c)
        radius = torch.ceil(torch.maximum(ex, ey))
    u, v = means2d[:, 0].detach(), means2d[:, 1].detach()
    keep = keep & (u + ex > 0) & (u - ex < width) & (v + ey > 0) & (v - ey < height)
    zero = torch.zeros_like(radius)
    radii = torch.where(keep, radius, zero).to(torch.int32)
    extents = torch.stack((torch.where(keep, ex, zero), torch.where(keep, ey, zero)), dim=-1)
    return radii, extents


def camera_normals(rot_cam: Tensor, means_cam: Tensor, scales: Tensor) -> Tensor:
    """Per-Gaussian normal [N, 3] in the camera frame: axis of the smallest scale, flipped to face the camera.

    rot_cam [N, 3, 3] Gaussian axes in the camera frame (columns), means_cam [N, 3], scales [N, 3].
    """
    axis = scales.detach().argmin(dim=-1)  # [N]
    n = torch.gather(rot_cam, 2, axis[:, None, None].expand(-1, 3, 1)).squeeze(-1)
    facing_away = (n * means_cam).sum(-1, keepdim=True) > 0  # points away from the camera centre
    return torch.where(facing_away, -n, n)
