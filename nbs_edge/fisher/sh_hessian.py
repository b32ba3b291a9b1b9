"""Colour Hessian w.r.t. the SH coefficients of every active band, from the view-colour Hessian.

A Gaussian's rendered colour seen from camera centre o is, per channel c,

    c_ic = max(0, raw_ic),   raw_ic = sum_k Y_k(d_i) sh_ikc + 0.5,   d_i = (mu_i - o) / |mu_i - o|

so every output f of the view (a pixel colour) has df/dsh_ikc = df/dc_ic * Y_k(d_i) * [raw_ic > 0]:
the Jacobian column of one SH coefficient is the colour column scaled by a constant of the
(Gaussian, view). A diagonal entry is a sum over outputs of squares, so

    H[sh_ikc] = Y_k(d_i)^2 [raw_ic > 0] * H[c_ic]                     (exact, both variants)

(channel_sum adds the channels before squaring, but a coefficient of channel c reaches channel c
only). No kernel change is needed: the colour columns of any method are expanded afterwards. The
path mu_i -> d_i -> colour is left out of the *means* columns, as in FisherRF (it would need cross
terms between the alpha and colour paths in the Gram). Columns: ``params.layout(C, K)``, k-major
(column 11 + k * C + c); depth columns of the colour group stay zero.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import Tensor

from nbs_edge.errors import DataError
from nbs_edge.splat.sh import sh_basis


def sh_color_jacobian(means: Tensor, colors: Tensor, campos: Tensor, degree: int, native: bool = True) -> Tensor:
    """d colour_ic / d sh_ikc [N, K, C], K = (degree + 1)^2: Y_k(d_i) where the colour is not clamped.

    means [N, 3], colors [N, C] (the clamped view colour, so colour 0 means the clamp is active),
    campos [3] the camera centre. float32 CPU tensors go through the C kernel when it is built (``native``).
    """
    if not 0 <= degree <= 3:
        raise DataError(f"sh hessian: degree must be 0..3, got {degree}")
    if native and means.device.type == "cpu" and means.dtype == colors.dtype == torch.float32:
        from nbs_edge.splat import kernel

        if kernel.available():
            from nbs_edge.splat.native import sh_color_jacobian_native

            return sh_color_jacobian_native(means, colors, campos, degree)
    dirs = F.normalize(means - campos.to(means), dim=-1)
    basis = sh_basis(degree, dirs)  # [N, K]
    return basis[:, :, None] * (colors > 0).to(basis)[:, None, :]


def expand_colour_columns(H: Tensor, sh_jac: Tensor, geometry_width: int, jac_squared: Tensor | None = None) -> Tensor:
    """[N, G + C] (geometry then view-colour columns) -> [N, G + K * C] with the SH coefficient columns.

    ``jac_squared`` is ``sh_jac ** 2`` when the caller has it (one view's colour and depth Hessians share it).
    """
    N, K, C = sh_jac.shape
    if H.shape != (N, geometry_width + C):
        raise DataError(f"sh hessian: Hessian {tuple(H.shape)} does not match the SH Jacobian {tuple(sh_jac.shape)}")
    out = H.new_empty(N, geometry_width + K * C)
    out[:, :geometry_width] = H[:, :geometry_width]
    colour = H[:, geometry_width:]
    if not bool(colour.any()):  # e.g. the depth output, which no colour reaches
        out[:, geometry_width:] = 0.0
        return out
    sq = sh_jac.to(H.dtype) ** 2 if jac_squared is None else jac_squared
    torch.mul(sq, colour[:, None, :], out=out[:, geometry_width:].view(N, K, C))
    return out


def expand_sh(h, sh_jac: Tensor, geometry_width: int = 11):  # noqa: ANN001, ANN201  (ViewHessian -> ViewHessian)
    """A view's ``ViewHessian`` with view-colour columns -> the same with SH coefficient columns."""
    sq = sh_jac.to(h.rgb.dtype) ** 2
    return dataclasses.replace(h, rgb=expand_colour_columns(h.rgb, sh_jac, geometry_width, sq),
                               depth=expand_colour_columns(h.depth, sh_jac, geometry_width, sq))
