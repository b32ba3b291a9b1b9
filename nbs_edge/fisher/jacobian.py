"""Closed-form projection Jacobian ds/dtheta of the EWA projection in ``nbs_edge.splat.project``.

s = (mean2d x, y, conic a, b, c, opacity, camera z), theta = (means 3, scales 3, quats 4, opacity 1).
Follows ``project_gaussians`` term by term, including its non-smooth parts (derivative 0 where
they are constant): depth-culled Gaussians use z = 1 for the projection, x/z and y/z clamped to
1.3x the field of view inside the perspective Jacobian, det <= 0 gives the unscaled conic (c, -b, a).
Quaternion derivatives include the normalisation q / |q| done by ``quat_to_rotmat``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from nbs_edge.fisher.params import GEOMETRY_WIDTH
from nbs_edge.splat.project import EPS2D


def _rotmat_and_grad(q_raw: Tensor) -> tuple[Tensor, Tensor]:
    """q_raw [4, N] (w, x, y, z), any norm -> (rotation [3, 3, N], d rotation / d q_raw [3, 3, 4, N])."""
    norm = q_raw.norm(dim=0)
    q = q_raw / norm
    w, x, y, z = q
    zero = torch.zeros_like(w)
    R = torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))).reshape(3, 3, -1)
    # d R_ij / d (w, x, y, z) of the unit quaternion, rows as R's entries
    d = torch.stack((
        zero, zero, -4 * y, -4 * z,
        -2 * z, 2 * y, 2 * x, -2 * w,
        2 * y, 2 * z, 2 * w, 2 * x,
        2 * z, 2 * y, 2 * x, 2 * w,
        zero, -4 * x, zero, -4 * z,
        -2 * x, -2 * w, 2 * z, 2 * y,
        -2 * y, 2 * z, -2 * w, 2 * x,
        2 * x, 2 * w, 2 * z, 2 * y,
        zero, -4 * x, -4 * y, zero,
    )).reshape(9, 4, -1)
    # chain through q = q_raw / |q_raw|: dq/dq_raw = (I - q q^T) / |q_raw|
    dq = (d - (d * q).sum(1, keepdim=True) * q) / norm
    return R, dq.reshape(3, 3, 4, -1)


def projection_jacobian_cm(means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor,
                           width: int, height: int, near: float = 0.01, far: float = 1e3,
                           eps2d: float = EPS2D) -> Tensor:
    """Component-major J [7, 11, N] (Gaussians last, contiguous per entry); see ``analytic_projection_jacobian``."""
    dt = means.dtype
    N = means.shape[0]
    Rv = viewmat[:3, :3].to(dt)
    t = viewmat[:3, 3].to(dt)
    p = Rv @ means.T + t[:, None]  # [3, N]
    x, y, z = p
    fx, fy, cx, cy = (float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))

    in_depth = (z > near) & (z < far)
    m = in_depth.to(dt)  # d z_safe / d z
    z_safe = torch.where(in_depth, z, torch.ones_like(z))
    rz = 1.0 / z_safe
    rz2 = rz * rz
    drz_z = -rz2 * m  # d rz / dp has a z component only

    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    ux, uy = x * rz, y * rz
    ux_c, uy_c = torch.clamp(ux, -lim_x_neg, lim_x_pos), torch.clamp(uy, -lim_y_neg, lim_y_pos)
    gx = z_safe * ((ux >= -lim_x_neg) & (ux <= lim_x_pos)).to(dt)  # torch.clamp's gradient mask
    gy = z_safe * ((uy >= -lim_y_neg) & (uy <= lim_y_pos)).to(dt)
    tx, ty = z_safe * ux_c, z_safe * uy_c
    # d(ux)/dp = (rz, 0, x drz_z), d(uy)/dp = (0, rz, y drz_z); dtx = ux_c dz_safe + gx d(ux)
    dtx_x, dtx_z = gx * rz, ux_c * m + gx * x * drz_z
    dty_y, dty_z = gy * rz, uy_c * m + gy * y * drz_z

    # M0 = al0 A0 + be0 A2, M1 = al1 A1 + be1 A2 with A = R_cam diag(s) (rows A_i)
    al0, al1 = fx * rz, fy * rz
    be0, be1 = -fx * tx * rz2, -fy * ty * rz2
    dal0_z, dal1_z = fx * drz_z, fy * drz_z
    dbe0_x, dbe0_z = -fx * rz2 * dtx_x, -fx * (rz2 * dtx_z + 2 * tx * rz * drz_z)
    dbe1_y, dbe1_z = -fy * rz2 * dty_y, -fy * (rz2 * dty_z + 2 * ty * rz * drz_z)

    s = scales.T  # [3, N]
    rq, drq = _rotmat_and_grad(quats.T)  # [3, 3, N], [3, 3, 4, N]
    rot_cam = (Rv @ rq.reshape(3, 3 * N)).reshape(3, 3, N)
    A = rot_cam * s
    M0 = al0 * A[0] + be0 * A[2]  # [3, N]
    M1 = al1 * A[1] + be1 * A[2]
    a = (M0 * M0).sum(0) + eps2d
    b = (M0 * M1).sum(0)
    c = (M1 * M1).sum(0) + eps2d

    a0, a1 = (M0 * A[0]).sum(0), (M0 * A[2]).sum(0)
    a2, a3 = (M1 * A[1]).sum(0), (M1 * A[2]).sum(0)
    b01, b02 = (M1 * A[0]).sum(0), (M0 * A[1]).sum(0)
    zero = torch.zeros_like(z)
    dabc_p = torch.stack((  # d(a, b, c) / dp  [3, 3, N]
        torch.stack((2 * a1 * dbe0_x, zero, 2 * (a0 * dal0_z + a1 * dbe0_z))),
        torch.stack((a3 * dbe0_x, a1 * dbe1_y, b01 * dal0_z + a3 * dbe0_z + b02 * dal1_z + a1 * dbe1_z)),
        torch.stack((zero, 2 * a3 * dbe1_y, 2 * (a2 * dal1_z + a3 * dbe1_z))),
    ))
    dabc_mu = torch.matmul(Rv.T, dabc_p)  # dp/dmu = Rv

    # scales: dM_r,j / ds_j = B_r,j (rows of R_cam without the scale)
    B0 = al0 * rot_cam[0] + be0 * rot_cam[2]
    B1 = al1 * rot_cam[1] + be1 * rot_cam[2]
    dabc_s = torch.stack((2 * M0 * B0, M0 * B1 + M1 * B0, 2 * M1 * B1))  # [3, 3, N]

    # quats: dM_r,j / dq_l = s_j sum_i w_r,i d rq_ij / dq_l with w_0 = al0 Rv[0] + be0 Rv[2], ...
    w0 = Rv[0][:, None] * al0 + Rv[2][:, None] * be0  # [3, N]
    w1 = Rv[1][:, None] * al1 + Rv[2][:, None] * be1
    dM0 = (w0[:, None, None] * drq).sum(0) * s[:, None]  # [3, 4, N]
    dM1 = (w1[:, None, None] * drq).sum(0) * s[:, None]
    dabc_q = torch.stack((2 * (M0[:, None] * dM0).sum(0), (M1[:, None] * dM0 + M0[:, None] * dM1).sum(0),
                          2 * (M1[:, None] * dM1).sum(0)))  # [3, 4, N]

    # conic = (c, -b, a) / det where det > 0, else (c, -b, a) unscaled
    det = a * c - b * b
    ok = in_depth & (det > 0)
    inv = 1.0 / torch.where(ok, det, torch.ones_like(det))
    okf = ok.to(dt)
    ddet = torch.stack((c, -2 * b, a)) * okf  # d det / d(a, b, c)  [3, N]
    num = torch.stack((c, -b, a))  # conic numerators
    dnum = torch.tensor([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]], dtype=dt)
    Q = dnum[:, :, None] * inv - (num * (inv * inv))[:, None] * ddet[None]  # [3, 3, N]
    D = torch.cat((dabc_mu, dabc_s, dabc_q), dim=1)  # [3, 10, N]

    J = means.new_zeros(7, GEOMETRY_WIDTH, N)
    J[0, 0:3] = fx * (Rv[0][:, None] * rz + Rv[2][:, None] * (x * drz_z))
    J[1, 0:3] = fy * (Rv[1][:, None] * rz + Rv[2][:, None] * (y * drz_z))
    J[2:5, 0:10] = Q[:, 0, None] * D[0] + Q[:, 1, None] * D[1] + Q[:, 2, None] * D[2]
    J[5, 10] = 1.0
    J[6, 0:3] = Rv[2][:, None]
    return J


def analytic_projection_jacobian(means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor,
                                 width: int, height: int, near: float = 0.01, far: float = 1e3,
                                 eps2d: float = EPS2D) -> Tensor:
    """J [N, 7, 11] = d(mean2d x, y, conic a, b, c, opacity, z) / d(means, scales, quats, opacity).

    Same arguments as ``project_gaussians``; computed in ``means.dtype`` (a view of the
    component-major result of ``projection_jacobian_cm``).
    """
    return projection_jacobian_cm(means, quats, scales, viewmat, K, width, height, near, far, eps2d).permute(2, 0, 1)
