"""Real spherical harmonics up to degree 3 in the 3DGS / gsplat convention.

``eval_sh`` returns sum_k coeffs[:, k] * Y_k(dir) WITHOUT the +0.5 offset: the caller turns it into a
colour with ``clamp_min(eval_sh(...) + 0.5, 0)`` exactly as gsplat and the original 3DGS do.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from nbs_edge.errors import DataError

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def num_sh_bases(degree: int) -> int:
    return (degree + 1) ** 2


def sh_basis(degree: int, dirs: Tensor) -> Tensor:
    """dirs [N, 3] unit -> basis values [N, (degree+1)^2]."""
    if not 0 <= degree <= 3:
        raise DataError(f"eval_sh: degree must be 0..3, got {degree}")
    out = [torch.full_like(dirs[:, 0], C0)]
    if degree >= 1:
        x, y, z = dirs.unbind(-1)
        out += [-C1 * y, C1 * z, -C1 * x]
        if degree >= 2:
            xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
            out += [C2[0] * xy, C2[1] * yz, C2[2] * (2 * zz - xx - yy), C2[3] * xz, C2[4] * (xx - yy)]
            if degree >= 3:
                out += [C3[0] * y * (3 * xx - yy), C3[1] * xy * z, C3[2] * y * (4 * zz - xx - yy),
                        C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy),
                        C3[5] * z * (xx - yy), C3[6] * x * (xx - 3 * yy)]
    return torch.stack(out, dim=-1)


def eval_sh(degree: int, coeffs: Tensor, dirs: Tensor) -> Tensor:
    """coeffs [N, K>=(degree+1)^2, C], dirs [N, 3] unit -> [N, C] (no +0.5 offset, see module doc).

    Only the first (degree+1)^2 coefficients are used, so a degree-3 model can be evaluated at a
    lower active degree (SH schedule).
    """
    k = num_sh_bases(degree)
    if coeffs.dim() != 3 or coeffs.shape[1] < k:
        raise DataError(f"eval_sh: coeffs must be [N, >={k}, C] for degree {degree}, got {tuple(coeffs.shape)}")
    if dirs.shape != (coeffs.shape[0], 3):
        raise DataError(f"eval_sh: dirs must be [{coeffs.shape[0]}, 3], got {tuple(dirs.shape)}")
    basis = sh_basis(degree, dirs)  # [N, k]
    return torch.einsum("nk,nkc->nc", basis, coeffs[:, :k])


def view_colors_torch(means: Tensor, campos: Tensor, sh0: Tensor, shN: Tensor, degree: int) -> Tensor:
    """RGB [N, 3] seen from ``campos`` [3]: ``clamp_min(eval_sh(degree, [sh0, shN], dirs) + 0.5, 0)``.

    means [N, 3], sh0 [N, 1, 3], shN [N, K, 3] (the first (degree+1)^2 - 1 used). The DC band is added
    separately so the coefficients are never concatenated (about 2x faster forward + backward)."""
    dc = sh0[:, 0] * C0 + 0.5
    if degree == 0:
        return torch.clamp_min(dc, 0.0)
    dirs = F.normalize(means - campos, dim=-1)
    k = num_sh_bases(degree)
    basis = sh_basis(degree, dirs)[:, 1:]  # [N, k - 1]
    rest = torch.bmm(basis.unsqueeze(1), shN[:, : k - 1]).squeeze(1)
    return torch.clamp_min(dc + rest, 0.0)


def view_colors(means: Tensor, campos: Tensor, sh0: Tensor, shN: Tensor, degree: int, native: bool = True) -> Tensor:
    """``view_colors_torch``, evaluated by the C kernel (csrc/sh.c) when ``native``, on the CPU, degree >= 1 and
    the kernel is built (degree 0 has nothing to fuse)."""
    if native and degree > 0 and means.device.type == "cpu":
        from nbs_edge.splat import kernel

        if kernel.available():
            from nbs_edge.splat.native import sh_colors_native

            return sh_colors_native(means, campos, sh0, shN, degree)
    return view_colors_torch(means, campos, sh0, shN, degree)
