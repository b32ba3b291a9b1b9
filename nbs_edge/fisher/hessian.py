"""Hessian diagonals of one view w.r.t. every activated Gaussian parameter, colour and depth outputs.

    H_rgb[i, theta]   = sum_p sum_k (dC_pk / dtheta)^2     (per_channel; channel_sum squares sum_k first)
    H_depth[i, theta] = sum_p (dD_p / dtheta)^2

The depth D_p is ``depth_target``: ``normalized`` (default) the alpha-normalised depth D / alpha that the trainer
supervises (``RenderOutput.depth_normalized``), ``expected`` the unnormalised sum_i w_i z_i (``depth``).

Methods (``compute_hessian(method=...)``), all returning ``ViewHessian``:

- ``bruteforce``: the full Jacobian through the reference rasterizer (torch.func), tiny scenes only;
  the test oracle.
- ``exact``: ``gram.gram_torch`` (closed-form per-pixel derivatives in the reference tiling) followed by
  the per-Gaussian projection Jacobian ds/dtheta in closed form (``fisher.jacobian``; the batched
  autograd ``projection_jacobian`` is kept as its test reference): H = diag(J^T G J). Exact, pure torch.
- ``gram``: the same, all in the compiled kernel (``gram_hessian``: native projection and binning, the Gram
  mode ``kernel.gram_rows``, diag(J^T G J) in C); ``GramUnavailableError`` when the kernel is not built.
  ``kernel.gram_kernel`` (same signature as ``gram_torch``) also plugs into ``exact_hessian``.
- ``hutchinson``: E[(J^T eps)^2] = diag(J^T J) over S Rademacher probes through any differentiable
  ``rasterize`` backend (gsplat on a GPU); ``estimate=True`` on the result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from nbs_edge.errors import DataError, NbsEdgeError
from nbs_edge.fisher.gram import DEPTH_TARGETS, VARIANTS, gram_torch
from nbs_edge.fisher.jacobian import analytic_projection_jacobian, projection_jacobian_cm
from nbs_edge.fisher.params import GEOMETRY_WIDTH, GaussianParams, layout
from nbs_edge.fisher.sh_hessian import expand_sh
from nbs_edge.splat.prepare import prepare
from nbs_edge.splat.project import Projection
from nbs_edge.splat.types import GramStats, RasterCamera

METHODS = ("exact", "gram", "hutchinson", "bruteforce")
GramFn = Callable[..., GramStats]


class GramUnavailableError(NbsEdgeError):
    """The compiled kernel (and with it the FisherRF Gram mode) is not built or not loadable."""


@dataclass
class ViewHessian:
    """Diagonal Hessians of one view, columns as ``params.layout(C)``."""

    rgb: Tensor  # [N, P]
    depth: Tensor  # [N, P]
    method: str
    estimate: bool = False  # True for Hutchinson
    probes: int = 0

    @property
    def num_gaussians(self) -> int:
        return int(self.rgb.shape[0])

    def group(self, output: str, name: str) -> Tensor:
        """One parameter group of one output ('rgb' or 'depth'), e.g. group('depth', 'means') [N, 3]."""
        H = getattr(self, output)
        return H[:, layout(H.shape[1] - GEOMETRY_WIDTH)[name]]


def compute_hessian(params: GaussianParams, camera: RasterCamera, method: str = "exact",
                    variant: str = "per_channel", background: Tensor | None = None, probes: int = 8,
                    backend: str = "auto", generator: torch.Generator | None = None,
                    depth_target: str = "normalized") -> ViewHessian:
    """Dispatch to one method (see module docstring). ``backend`` is used by ``hutchinson`` only."""
    if params.sh_jac is not None:  # colour columns -> SH coefficient columns (fisher.sh_hessian)
        return expand_sh(compute_hessian(params.without_sh(), camera, method, variant, background, probes, backend,
                                         generator, depth_target), params.sh_jac, GEOMETRY_WIDTH)
    if variant not in VARIANTS:
        raise DataError(f"compute_hessian: variant must be one of {VARIANTS}, got {variant!r}")
    if depth_target not in DEPTH_TARGETS:
        raise DataError(f"compute_hessian: depth_target must be one of {DEPTH_TARGETS}, got {depth_target!r}")
    if method == "exact":
        return exact_hessian(params, camera, variant, background, depth_target=depth_target)
    if method == "gram":
        kernel_gram_fn()  # GramUnavailableError when the kernel is not built
        return gram_hessian(params, camera, variant, background, depth_target)
    if method == "hutchinson":
        return hutchinson_hessian(params, camera, probes, variant, background, backend, generator, depth_target)
    if method == "bruteforce":
        return bruteforce_hessian(params, camera, variant, background, depth_target)
    raise DataError(f"compute_hessian: method must be one of {METHODS}, got {method!r}")


def kernel_gram_fn() -> GramFn:
    """The compiled kernel's Gram mode, or GramUnavailableError when the kernel is not built."""
    from nbs_edge.splat import kernel

    if not kernel.available():
        raise GramUnavailableError(f"fisher: the compiled raster kernel is unavailable ({kernel.load_error()}); "
                                   "use method 'exact' (pure torch) or 'hutchinson'")
    return kernel.gram_kernel


def gram_available() -> bool:
    try:
        kernel_gram_fn()
    except GramUnavailableError:
        return False
    return True


# --------------------------------------------------------------------------- exact (Gram + projection)


def _detached(camera: RasterCamera) -> RasterCamera:
    return replace(camera, viewmat=camera.viewmat.detach())


def analytic_jacobian(params: GaussianParams, camera: RasterCamera) -> tuple[Tensor, Projection]:
    """Closed-form J [N, 7, 11] (``fisher.jacobian``) and the projection, as ``projection_jacobian``."""
    with torch.no_grad():
        proj = prepare(params.means, params.quats, params.scales, params.opacities, _detached(camera)).proj
        J = analytic_projection_jacobian(params.means, params.quats, params.scales, camera.viewmat, camera.K,
                                         camera.width, camera.height, camera.near, camera.far)
    return J, proj


def projection_jacobian(params: GaussianParams, camera: RasterCamera) -> tuple[Tensor, Projection]:
    """J [N, 7, 11] = d(mean2d x, y, conic a, b, c, opacity, z) / d(means, scales, unit quats, opacity).

    Batched autograd; the reference for ``analytic_jacobian`` (which ``exact_hessian`` uses).

    Each Gaussian's screen parameters depend on its own parameters only, so one backward pass per
    screen parameter (of the sum over Gaussians) gives a whole row of every per-Gaussian Jacobian.
    """
    means = params.means.clone().requires_grad_(True)
    scales = params.scales.clone().requires_grad_(True)
    quats = params.quats.clone().requires_grad_(True)
    with torch.enable_grad():
        proj = prepare(means, quats, scales, params.opacities, _detached(camera)).proj
        outs = [proj.means2d[:, 0], proj.means2d[:, 1], proj.conics[:, 0], proj.conics[:, 1], proj.conics[:, 2],
                proj.depths]
        N = means.shape[0]
        J = means.new_zeros(N, 7, GEOMETRY_WIDTH)
        for r, o in zip((0, 1, 2, 3, 4, 6), outs, strict=True):
            gm, gs, gq = torch.autograd.grad(o.sum(), (means, scales, quats), retain_graph=True, allow_unused=True)
            for col, gr in ((slice(0, 3), gm), (slice(3, 6), gs), (slice(6, 10), gq)):
                if gr is not None:
                    J[:, r, col] = gr
    J[:, 5, 10] = 1.0  # opacity is a screen parameter itself
    return J.detach(), proj


def _quad(G: Tensor, J: Tensor) -> Tensor:
    """sum_ab J[a, t] G[a, b] J[b, t] per Gaussian: G [r, r, N] symmetric, J [r, c, N] -> [c, N]."""
    out = G[0, 0] * J[0] * J[0]
    for a in range(1, G.shape[0]):
        row = G[a, a] * J[a]
        for b in range(a):
            row = row + 2 * G[a, b] * J[b]
        out = out + row * J[a]
    return out


def _diag_jtgj(G: Tensor, J: Tensor) -> Tensor:
    """diag(J^T G J) [N, 11]: G [N, r, r] (r = 6 or 7), J component-major [7, 11, N] (``projection_jacobian_cm``).

    Uses the Jacobian's sparsity: scales and quats reach the conic rows 2:5 only, opacity row 5
    only, means every row but 5. Component-major keeps every elementwise operand contiguous.
    """
    r = G.shape[1]
    Gc = G.permute(1, 2, 0).contiguous()  # [r, r, N]
    out = J.new_empty(GEOMETRY_WIDTH, J.shape[2])
    out[0:3] = _quad(Gc, J[:r, 0:3])
    out[3:10] = _quad(Gc[2:5, 2:5], J[2:5, 3:10])
    out[10] = Gc[5, 5] * J[5, 10] ** 2
    return out.T


def exact_hessian(params: GaussianParams, camera: RasterCamera, variant: str = "per_channel",
                  background: Tensor | None = None, gram_fn: GramFn = gram_torch, name: str = "exact",
                  prepare_backend: str = "torch", depth_target: str = "normalized") -> ViewHessian:
    """Exact diagonals from s-space Grams and the projection Jacobian: H = diag(J^T G J).

    ``prepare_backend``: ``splat.prepare``'s backend for projection and binning (``kernel`` with the kernel's
    Gram mode, ``torch`` keeps the parameters' dtype)."""
    N, C = params.num_gaussians, params.channels
    P = GEOMETRY_WIDTH + C
    zeros = params.means.new_zeros(N, P)
    if N == 0:
        return ViewHessian(zeros, zeros.clone(), name)
    with torch.no_grad():
        prep = prepare(params.means, params.quats, params.scales, params.opacities, _detached(camera),
                       prepare_backend)
        proj, bins = prep.proj, prep.bins
        J = projection_jacobian_cm(params.means, params.quats, params.scales, camera.viewmat, camera.K,
                                   camera.width, camera.height, camera.near, camera.far)
        stats = gram_fn(proj.means2d.detach(), proj.conics.detach(), params.opacities, params.colors,
                        proj.depths.detach(), bins, background, variant, depth_target)
    J = J.to(stats.rgb.dtype)
    H_rgb = zeros.to(stats.rgb.dtype).clone()
    H_depth = H_rgb.clone()
    H_rgb[:, :GEOMETRY_WIDTH] = _diag_jtgj(stats.rgb, J)
    H_rgb[:, GEOMETRY_WIDTH:] = stats.w2[:, None]
    H_depth[:, :GEOMETRY_WIDTH] = _diag_jtgj(stats.depth, J)
    # rounding can leave -1e-20 where an exact zero belongs; a diagonal of J^T G J (G PSD) is >= 0
    return ViewHessian(H_rgb.clamp_min(0.0).to(params.means.dtype), H_depth.clamp_min(0.0).to(params.means.dtype),
                       name)


def gram_hessian(params: GaussianParams, camera: RasterCamera, variant: str = "per_channel",
                 background: Tensor | None = None, depth_target: str = "normalized") -> ViewHessian:
    """``exact_hessian`` with everything in the compiled kernel: native projection and binning, the Gram mode,
    then diag(J^T G J) with the projection Jacobian in C (float32 maths)."""
    from nbs_edge.splat import kernel
    from nbs_edge.splat.native import hessian_diag_native

    N, C = params.num_gaussians, params.channels
    dtype = params.means.dtype
    if N == 0:
        zeros = params.means.new_zeros(0, GEOMETRY_WIDTH + C)
        return ViewHessian(zeros, zeros.clone(), "gram")
    with torch.no_grad():
        cam = _detached(camera)
        prep = prepare(params.means, params.quats, params.scales, params.opacities, cam, "kernel")
        proj = prep.proj
        rows = kernel.gram_rows(proj.means2d, proj.conics, params.opacities, params.colors, proj.depths, prep.bins,
                                background, variant, depth_target)
        geo_rgb, geo_depth = hessian_diag_native(params.means, params.quats, params.scales, proj, cam, rows)
        H_rgb = torch.cat([geo_rgb, rows[:, kernel.GRAM_ROW - 1:].expand(N, C)], dim=1)
        H_depth = torch.cat([geo_depth, geo_depth.new_zeros(N, C)], dim=1)
    return ViewHessian(H_rgb.to(dtype), H_depth.to(dtype), "gram")


# --------------------------------------------------------------------------- Hutchinson


def _leaves(params: GaussianParams) -> list[Tensor]:
    return [t.clone().requires_grad_(True) for t in (params.means, params.scales, params.quats, params.opacities,
                                                    params.colors)]


def _flat_grads(grads: tuple[Tensor | None, ...], leaves: list[Tensor]) -> Tensor:
    cols = [(g if g is not None else torch.zeros_like(t)).reshape(t.shape[0], -1) for g, t in zip(grads, leaves,
                                                                                                   strict=True)]
    return torch.cat(cols, dim=1)


def hutchinson_hessian(params: GaussianParams, camera: RasterCamera, probes: int = 8,
                       variant: str = "per_channel", background: Tensor | None = None, backend: str = "auto",
                       generator: torch.Generator | None = None, depth_target: str = "normalized") -> ViewHessian:
    """Unbiased estimate mean_s (J^T eps_s)^2 with S Rademacher probes per output (colour and depth).

    per_channel draws an independent sign per colour scalar; channel_sum one sign per pixel shared by
    its channels, whose expectation is sum_p (sum_k dC_pk/dtheta)^2. Relative error ~ sqrt(2/S).
    """
    from nbs_edge.splat.rasterize import rasterize

    if probes < 1:
        raise DataError(f"hutchinson: probes must be >= 1, got {probes}")
    N, C = params.num_gaussians, params.channels
    P = GEOMETRY_WIDTH + C
    if N == 0:
        z = params.means.new_zeros(0, P)
        return ViewHessian(z, z.clone(), f"hutchinson-{probes}", estimate=True, probes=probes)
    leaves = _leaves(params)
    means, scales, quats, opac, colors = leaves
    with torch.enable_grad():
        out = rasterize(means, quats, scales, opac, colors, camera, background=background, backend=backend)
    if not out.color.requires_grad:  # nothing visible: every derivative is zero
        z = params.means.new_zeros(N, P)
        return ViewHessian(z, z.clone(), f"hutchinson-{probes}", estimate=True, probes=probes)
    H, W = camera.height, camera.width
    acc_rgb = params.means.new_zeros(N, P)
    acc_depth = params.means.new_zeros(N, P)

    def signs(*shape: int) -> Tensor:
        r = torch.randint(0, 2, shape, generator=generator, dtype=torch.int64)
        return (2 * r - 1).to(out.color.dtype)

    for s in range(probes):
        eps_c = signs(H, W, C) if variant == "per_channel" else signs(H, W, 1).expand(H, W, C)
        g = torch.autograd.grad((out.color * eps_c).sum(), leaves, retain_graph=True, allow_unused=True)
        acc_rgb += _flat_grads(g, leaves) ** 2
        last = s == probes - 1
        depth = out.depth_normalized if depth_target == "normalized" else out.depth
        g = torch.autograd.grad((depth * signs(H, W)).sum(), leaves, retain_graph=not last, allow_unused=True)
        acc_depth += _flat_grads(g, leaves) ** 2
    return ViewHessian(acc_rgb / probes, acc_depth / probes, f"hutchinson-{probes}", estimate=True, probes=probes)


# --------------------------------------------------------------------------- brute force (oracle)


def jacobians(params: GaussianParams, camera: RasterCamera, background: Tensor | None = None,
              depth_target: str = "normalized") -> tuple[Tensor, Tensor]:
    """Full Jacobians through the reference rasterizer: (J_rgb [H*W, C, N, P], J_depth [H*W, N, P]) of the
    colour and of the depth ``depth_target`` (``depth_normalized`` or ``depth`` of the render)."""
    from nbs_edge.splat.rasterize import rasterize

    N, C = params.num_gaussians, params.channels

    def render(means, scales, quats, opac, colors):
        out = rasterize(means, quats, scales, opac, colors, camera, background=background, backend="reference")
        depth = out.depth_normalized if depth_target == "normalized" else out.depth
        return out.color.reshape(-1, C), depth.reshape(-1)

    args = tuple(t.clone() for t in (params.means, params.scales, params.quats, params.opacities, params.colors))
    # autograd.functional (one vjp per output), not torch.func: rasterize calls retain_grad
    jac = torch.autograd.functional.jacobian(render, args)
    J_rgb = torch.cat([j.reshape(j.shape[0], C, N, -1) for j in jac[0]], dim=3)
    J_depth = torch.cat([j.reshape(j.shape[0], N, -1) for j in jac[1]], dim=2)
    return J_rgb, J_depth


def bruteforce_hessian(params: GaussianParams, camera: RasterCamera, variant: str = "per_channel",
                       background: Tensor | None = None, depth_target: str = "normalized") -> ViewHessian:
    """diag(J^T J) from the full Jacobian (tiny scenes: memory ~ H*W*(C+1)*N*P)."""
    return hessian_from_jacobians(*jacobians(params, camera, background, depth_target), variant)


def hessian_from_jacobians(J_rgb: Tensor, J_depth: Tensor, variant: str = "per_channel") -> ViewHessian:
    """diag(J^T J) per variant from ``jacobians()`` output."""
    if variant == "per_channel":
        H_rgb = (J_rgb ** 2).sum(dim=(0, 1))
    else:
        H_rgb = (J_rgb.sum(dim=1) ** 2).sum(dim=0)
    return ViewHessian(H_rgb.detach(), (J_depth ** 2).sum(dim=0).detach(), "bruteforce")


def gradient_squared_shortcut(params: GaussianParams, camera: RasterCamera,
                              background: Tensor | None = None) -> ViewHessian:
    """(d/dtheta sum_p f_p)^2: the WRONG diagonal (kept to show it is wrong; FISHERRF.md)."""
    from nbs_edge.splat.rasterize import rasterize

    leaves = _leaves(params)
    means, scales, quats, opac, colors = leaves
    with torch.enable_grad():
        out = rasterize(means, quats, scales, opac, colors, camera, background=background, backend="reference")
        g_rgb = _flat_grads(torch.autograd.grad(out.color.sum(), leaves, retain_graph=True, allow_unused=True), leaves)
        g_depth = _flat_grads(torch.autograd.grad(out.depth.sum(), leaves, allow_unused=True), leaves)
    return ViewHessian(g_rgb ** 2, g_depth ** 2, "shortcut")
