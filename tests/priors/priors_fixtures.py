"""Helpers of the priors tests: tiny ONNX models with the real signatures, a ray-cast scene."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from nbs_edge.geometry import PinholeCamera, look_at
from nbs_edge.priors.views import PriorView


def export(model: nn.Module, args: tuple, path: Path, inputs: list[str], outputs: list[str],
           dynamic: dict | None = None) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model.eval(), args, str(path), input_names=inputs, output_names=outputs,
                          dynamic_axes=dynamic, dynamo=False, opset_version=17)
    return path


# --------------------------------------------------------------------------- monocular depth models


class ChannelMean(nn.Module):
    """Depth Anything-like signature: [1, 3, H, W] -> [1, H, W] = mean of the normalised channels."""

    def forward(self, x):
        return x.mean(dim=1)


class Metric3DLike(nn.Module):
    """Metric3D-like: outputs (normal [1, 3, H, W], predicted_depth [1, 1, H, W] = 1 + 0 * mean(x))."""

    def forward(self, x):
        m = x.mean(dim=1, keepdim=True)
        return torch.cat([x[:, :1] * 0, m * 0, m * 0], 1), m * 0 + 1.0


class ChannelMeanPadProbe(nn.Module):
    """Metric3D-like with depth = mean(x): shows whether letterbox padding leaks into the output."""

    def forward(self, x):
        return x.mean(dim=1, keepdim=True)


# --------------------------------------------------------------------------- SAM2-like pair


class TinySam2Encoder(nn.Module):
    """image [1, 3, 1024, 1024] -> image_embed [1, 256, 64, 64], high_res_feats_0 [1, 32, 256, 256],
    high_res_feats_1 [1, 64, 128, 128]; the first 3 channels of each are the pooled image."""

    def __init__(self, embed_channels: int = 256) -> None:
        super().__init__()
        self.c = (embed_channels, 32, 64)

    def _feat(self, x, k: int, c: int):
        p = nn.functional.avg_pool2d(x, k)
        return torch.cat([p, p[:, :1].repeat(1, c - 3, 1, 1) * 0], 1)

    def forward(self, image):
        return self._feat(image, 16, self.c[0]), self._feat(image, 4, self.c[1]), self._feat(image, 8, self.c[2])


class TinySam2Decoder(nn.Module):
    """Colour-similarity "segmenter" with SAM2's decoder signature.

    The prompt feature is the mean colour (from high_res_feats_0) at the positive points (soft
    gather); mask c has logits tau * (thr_c - |f - f_p|^2), c = 0, 1, 2 with growing thr;
    iou_predictions are fixed (0.99, 0.98, 0.5), so the pred-IoU filter drops the third.
    """

    def __init__(self) -> None:
        super().__init__()
        g = (torch.arange(256, dtype=torch.float32) + 0.5) * 4.0
        self.register_buffer("gx", g.view(1, 1, 1, 256))
        self.register_buffer("gy", g.view(1, 1, 256, 1))
        self.register_buffer("thr", torch.tensor([1.0, 4.0, 50.0]).view(1, 3, 1, 1))
        self.register_buffer("iou", torch.tensor([[0.99, 0.98, 0.5]]))

    def forward(self, image_embed, high_res_feats_0, high_res_feats_1, point_coords, point_labels, mask_input,
                has_mask_input):
        f = high_res_feats_0[:, :3]  # [1, 3, 256, 256]
        px = point_coords[..., 0].unsqueeze(-1).unsqueeze(-1)  # [n, k, 1, 1]
        py = point_coords[..., 1].unsqueeze(-1).unsqueeze(-1)
        w = torch.exp(-((self.gx - px) ** 2 + (self.gy - py) ** 2) / (2 * 3.0**2))  # [n, k, 256, 256]
        w = w / w.sum(dim=(2, 3), keepdim=True)
        pos = (point_labels == 1).float().unsqueeze(-1)  # [n, k, 1]
        fk = torch.einsum("nkhw,chw->nkc", w, f[0])  # [n, k, 3]
        fp = (fk * pos).sum(1) / pos.sum(1).clamp_min(1.0)  # [n, 3]
        d2 = ((f - fp[:, :, None, None]) ** 2).sum(1, keepdim=True)  # [n, 1, 256, 256]
        unused = 0.0 * (image_embed.mean() + high_res_feats_1.mean() + mask_input.mean() + has_mask_input.mean())
        masks = 100.0 * (self.thr - d2) + unused
        return masks, self.iou.expand(point_coords.shape[0], 3)


def export_sam2(dir_: Path, embed_channels: int = 256, drop_has_mask: bool = False) -> tuple[Path, Path]:
    enc = export(TinySam2Encoder(embed_channels), (torch.zeros(1, 3, 1024, 1024),), dir_ / "enc.onnx", ["image"],
                 ["image_embed", "high_res_feats_0", "high_res_feats_1"])
    dec = TinySam2Decoder()
    names = ["image_embed", "high_res_feats_0", "high_res_feats_1", "point_coords", "point_labels", "mask_input",
             "has_mask_input"]
    args = (torch.zeros(1, embed_channels, 64, 64), torch.zeros(1, 32, 256, 256), torch.zeros(1, 64, 128, 128),
            torch.zeros(2, 1, 2), torch.ones(2, 1), torch.zeros(2, 1, 256, 256), torch.zeros(2))
    dynamic = {"point_coords": {0: "n", 1: "k"}, "point_labels": {0: "n", 1: "k"}, "mask_input": {0: "n"},
               "has_mask_input": {0: "n"}, "masks": {0: "n"}, "iou_predictions": {0: "n"}}
    if drop_has_mask:
        class NoHasMask(nn.Module):
            def __init__(self):
                super().__init__()
                self.d = dec

            def forward(self, a, b, c, d, e, f):
                return self.d(a, b, c, d, e, f, torch.zeros(1))

        dynamic.pop("has_mask_input")
        path = export(NoHasMask(), args[:-1], dir_ / "dec.onnx", names[:-1], ["masks", "iou_predictions"], dynamic)
    else:
        path = export(dec, args, dir_ / "dec.onnx", names, ["masks", "iou_predictions"], dynamic)
    return enc, path


# --------------------------------------------------------------------------- a ray-cast scene


SPHERE_CENTER = np.array([0.0, 0.0, 0.05])
SPHERE_RADIUS = 0.05
SPHERE_RGB = (200, 40, 40)
TABLE_RGB = (60, 120, 200)


def render_sphere_on_table(camera: PinholeCamera, T_world_camera: np.ndarray) -> dict[str, np.ndarray]:
    """Exact ray casting of a sphere resting on the table plane z = 0.

    Returns rgb [H, W, 3] uint8 (flat colours, slight shading), depth [H, W] float32 z-depth,
    object [H, W] bool (sphere pixels), instances [H, W] int32 (0 none, 1 table, 2 sphere).
    """
    rays_cam = camera.unproject(camera.pixel_grid(), np.ones((camera.height, camera.width)))  # z = 1
    R, o = T_world_camera[:3, :3], T_world_camera[:3, 3]
    d = rays_cam @ R.T  # world direction per unit z-depth
    # sphere: |o + s d - c|^2 = r^2
    oc = o - SPHERE_CENTER
    a = np.sum(d * d, -1)
    b = 2 * np.sum(d * oc, -1)
    c = oc @ oc - SPHERE_RADIUS**2
    disc = b * b - 4 * a * c
    s_sph = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    s_sph = np.where(s_sph > 0, s_sph, np.inf)
    s_tab = np.where(d[..., 2] < -1e-9, -o[2] / np.where(np.abs(d[..., 2]) > 1e-12, d[..., 2], -1), np.inf)
    s_tab = np.where((s_tab > 0) & (s_tab < 3.0), s_tab, np.inf)
    sphere = s_sph < s_tab
    s = np.minimum(s_sph, s_tab)
    hit = np.isfinite(s)
    depth = np.where(hit, s, 0.0).astype(np.float32)  # ray z component is 1 -> s is z-depth
    rgb = np.zeros((camera.height, camera.width, 3), np.uint8)
    p = o + s[..., None] * d
    n = (p - SPHERE_CENTER) / SPHERE_RADIUS
    shade = np.clip(0.6 + 0.4 * n[..., 2], 0.3, 1.0)
    rgb[sphere] = (np.array(SPHERE_RGB) * shade[sphere, None]).astype(np.uint8)
    table = hit & ~sphere
    rgb[table] = TABLE_RGB
    instances = np.where(sphere, 2, np.where(table, 1, 0)).astype(np.int32)
    return {"rgb": rgb, "depth": depth, "object": sphere, "instances": instances}


def orbit_pose(azimuth_deg: float, elevation_deg: float = 45.0, radius: float = 0.35) -> np.ndarray:
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    eye = SPHERE_CENTER + radius * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, SPHERE_CENTER)


def scene_camera() -> PinholeCamera:
    return PinholeCamera.from_fov(96, 72, 60.0)


def sphere_view(camera: PinholeCamera, azimuth_deg: float, view_id: int = 0, **kw) -> tuple[PriorView, dict]:
    T = orbit_pose(azimuth_deg, **kw)
    r = render_sphere_on_table(camera, T)
    return PriorView(r["rgb"], r["depth"], camera, T, view_id=view_id), r
