"""Gaussian models for the touch tests: flat discs on a sphere, normals along the radius."""

from __future__ import annotations

import numpy as np
import torch

from nbs_edge.geometry import matrix_to_quat
from nbs_edge.splat.model import Gaussians


def disc_quats(normals: np.ndarray, flip_every: int = 0) -> np.ndarray:
    """wxyz quaternions [N, 4] whose local z axis is each normal (every ``flip_every``-th one pointing inward)."""
    out = []
    for i, n in enumerate(normals):
        z = n if not (flip_every and i % flip_every == 0) else -n
        ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = np.cross(ref, z)
        x /= np.linalg.norm(x)
        q = matrix_to_quat(np.stack([x, np.cross(z, x), z], axis=1))
        out.append([q[3], q[0], q[1], q[2]])
    return np.asarray(out)


def sphere_model(n: int, centre=(0.5, 0.0, 0.1), radius: float = 0.04, object_logit: float = 4.0, seed: int = 0,
                 opacity: float = 0.8, flip_every: int = 0, disc_mm: float = 2.0) -> Gaussians:
    """n discs (``disc_mm`` wide, 1/10 as thick) on a sphere; object logit, opacity as given."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    means = np.asarray(centre) + radius * d
    s = disc_mm * 1e-3
    scales = np.tile([s, s, s / 10], (n, 1))
    colors = rng.uniform(0.2, 0.8, (n, 3))
    extras = np.full((n, 1), object_logit)
    return Gaussians.create(torch.tensor(means), torch.tensor(scales), torch.tensor(disc_quats(d, flip_every)),
                            torch.full((n,), opacity), torch.tensor(colors), torch.tensor(extras), sh_degree=0)


def concat(*models: Gaussians) -> Gaussians:
    params = {k: torch.cat([m.params[k].detach() for m in models]) for k in models[0].params}
    return Gaussians(params, models[0].sh_degree)
