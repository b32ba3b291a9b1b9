"""The Gaussian model: raw (unconstrained) parameters, activations, rendering and row operations.

Parameters (gsplat's names), all rows indexed by Gaussian:

- ``means``     [N, 3]       world positions (m)
- ``scales``    [N, 3]       log of the axis standard deviations
- ``quats``     [N, 4]       rotation (w, x, y, z), any norm
- ``opacities`` [N]          logit of the opacity
- ``sh0``       [N, 1, 3]    SH DC coefficients
- ``shN``       [N, K-1, 3]  higher SH bands, K = (sh_degree + 1)^2
- ``extras``    [N, E]       extra channels (e.g. an object-mask logit) rendered as colour channels

Row operations (``select``, ``extend``) keep an Adam optimizer's per-row state attached to its Gaussian:
kept rows keep their moments, new rows start at zero. They also bump ``row_version`` and keep each
row's identity (``row_ids``, with the parent of split/cloned rows), so state kept per row elsewhere
(FisherRF's H_train) can follow the rows: ``rows_from(old_ids)``. Snapshots and state dicts carry both.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from nbs_edge.config import LearningRates
from nbs_edge.errors import DataError
from nbs_edge.splat.sh import C0, view_colors
from nbs_edge.splat.types import RasterCamera, RenderOutput, empty_render

PARAM_NAMES = ("means", "scales", "quats", "opacities", "sh0", "shN", "extras")
STATE_VERSION = 1


def rgb_to_sh(rgb: Tensor) -> Tensor:
    """Colour in [0, 1] to the SH DC coefficient (inverse of ``C0 * c + 0.5``)."""
    return (rgb - 0.5) / C0


def sh_to_rgb(sh0: Tensor) -> Tensor:
    return sh0 * C0 + 0.5


def _logit(p: Tensor) -> Tensor:
    p = p.clamp(1e-6, 1 - 1e-6)
    return torch.log(p / (1 - p))


class Gaussians:
    """A 3DGS model; ``params`` is a ``torch.nn.ParameterDict`` with the raw parameters."""

    def __init__(self, params: dict[str, Tensor], sh_degree: int = 3) -> None:
        if not 0 <= sh_degree <= 3:
            raise DataError(f"Gaussians: sh_degree must be 0..3, got {sh_degree}")
        self.sh_degree = sh_degree
        self.params = torch.nn.ParameterDict(
            {k: torch.nn.Parameter(params[k].detach().float().contiguous()) for k in PARAM_NAMES})
        self.validate()
        n = self.num_gaussians
        self.lineage = uuid.uuid4().hex  # which model the row ids belong to
        self.row_version = 0  # bumped by every select / extend
        self.row_ids = torch.arange(n, dtype=torch.int64)  # [N] identity of each row
        self.row_parent = torch.full((n,), -1, dtype=torch.int64)  # [ids] the row an id was split/cloned from

    # ----------------------------------------------------------------- construction

    @classmethod
    def create(cls, means: Tensor, scales: Tensor, quats: Tensor | None = None, opacities: Tensor | float = 0.1,
               colors: Tensor | None = None, extras: Tensor | None = None, sh_degree: int = 3,
               extra_channels: int = 1) -> Gaussians:
        """From activated values: means [N, 3], scales [N, 3] (m), quats [N, 4] wxyz (identity if None),
        opacities [N] or a scalar in (0, 1), colors [N, 3] in [0, 1] (grey if None), extras [N, E] logits."""
        return cls(cls.raw_params(means, scales, quats, opacities, colors, extras, sh_degree, extra_channels),
                   sh_degree)

    @staticmethod
    def raw_params(means: Tensor, scales: Tensor, quats: Tensor | None = None, opacities: Tensor | float = 0.1,
                   colors: Tensor | None = None, extras: Tensor | None = None, sh_degree: int = 3,
                   extra_channels: int = 1) -> dict[str, Tensor]:
        """Raw parameter rows for activated values (see ``create``); validates shapes and finiteness."""
        means = torch.as_tensor(means, dtype=torch.float32)
        if means.dim() != 2 or means.shape[1] != 3:
            raise DataError(f"Gaussians: means must be [N, 3], got {tuple(means.shape)}")
        n = means.shape[0]
        scales = torch.as_tensor(scales, dtype=torch.float32)
        if scales.shape != (n, 3):
            raise DataError(f"Gaussians: scales must be [{n}, 3], got {tuple(scales.shape)}")
        if bool((scales <= 0).any()):
            raise DataError("Gaussians: scales must be positive (activated, metres)")
        if quats is None:
            quats = torch.zeros(n, 4)
            quats[:, 0] = 1
        quats = torch.as_tensor(quats, dtype=torch.float32)
        if quats.shape != (n, 4):
            raise DataError(f"Gaussians: quats must be [{n}, 4], got {tuple(quats.shape)}")
        op = torch.as_tensor(opacities, dtype=torch.float32)
        op = op.expand(n).clone() if op.dim() == 0 else op
        if op.shape != (n,) or bool(((op <= 0) | (op >= 1)).any()):
            raise DataError(f"Gaussians: opacities must be [{n}] in (0, 1)")
        colors = torch.full((n, 3), 0.5) if colors is None else torch.as_tensor(colors, dtype=torch.float32)
        if colors.shape != (n, 3):
            raise DataError(f"Gaussians: colors must be [{n}, 3], got {tuple(colors.shape)}")
        extras = torch.zeros(n, extra_channels) if extras is None else torch.as_tensor(extras, dtype=torch.float32)
        if extras.dim() != 2 or extras.shape[0] != n:
            raise DataError(f"Gaussians: extras must be [{n}, E], got {tuple(extras.shape)}")
        k = (sh_degree + 1) ** 2
        raw = {"means": means, "scales": torch.log(scales), "quats": quats, "opacities": _logit(op),
               "sh0": rgb_to_sh(colors)[:, None, :], "shN": torch.zeros(n, k - 1, 3), "extras": extras}
        for name, t in raw.items():
            if not bool(torch.isfinite(t).all()):
                raise DataError(f"Gaussians: {name} contains NaN or inf")
        return raw

    @classmethod
    def empty(cls, sh_degree: int = 3, extra_channels: int = 1) -> Gaussians:
        return cls.create(torch.zeros(0, 3), torch.ones(0, 3), sh_degree=sh_degree, extra_channels=extra_channels)

    def validate(self) -> None:
        """Shapes consistent and every value finite, else DataError naming the parameter."""
        n = self.num_gaussians
        k = (self.sh_degree + 1) ** 2
        expected = {"means": (n, 3), "scales": (n, 3), "quats": (n, 4), "opacities": (n,), "sh0": (n, 1, 3),
                    "shN": (n, k - 1, 3), "extras": (n, self.num_extras)}
        for name, shape in expected.items():
            p = self.params[name]
            if tuple(p.shape) != shape:
                raise DataError(f"Gaussians: {name} has shape {tuple(p.shape)}, expected {shape}")
            if not bool(torch.isfinite(p).all()):
                raise DataError(f"Gaussians: parameter {name} contains NaN or inf")

    # ----------------------------------------------------------------- accessors

    @property
    def num_gaussians(self) -> int:
        return int(self.params["means"].shape[0])

    def __len__(self) -> int:
        return self.num_gaussians

    @property
    def num_extras(self) -> int:
        return int(self.params["extras"].shape[1])

    @property
    def means(self) -> Tensor:  # [N, 3]
        return self.params["means"]

    @property
    def scales(self) -> Tensor:  # [N, 3] activated (exp)
        return torch.exp(self.params["scales"])

    @property
    def quats(self) -> Tensor:  # [N, 4] unit wxyz
        return F.normalize(self.params["quats"], dim=-1)

    @property
    def opacities(self) -> Tensor:  # [N] activated (sigmoid)
        return torch.sigmoid(self.params["opacities"])

    @property
    def sh_coeffs(self) -> Tensor:  # [N, K, 3]
        return torch.cat([self.params["sh0"], self.params["shN"]], dim=1)

    @property
    def extras(self) -> Tensor:  # [N, E] logits
        return self.params["extras"]

    def colors_for(self, campos: Tensor, sh_degree: int, native: bool = True) -> Tensor:
        """View-dependent RGB [N, 3] seen from the camera centre ``campos`` [3] at the active SH degree
        (``sh.view_colors``: the C kernel when ``native`` and built, else torch; same values)."""
        degree = min(sh_degree, self.sh_degree)
        return view_colors(self.params["means"], campos, self.params["sh0"], self.params["shN"], degree, native)

    # ----------------------------------------------------------------- rendering

    def render(self, camera: RasterCamera, sh_degree: int | None = None, background: Tensor | None = None,
               extras: bool = True, normals: bool = False, backend: str = "auto") -> RenderOutput:
        """Render one view: colour channels are RGB then (if ``extras``) the extra logits.

        background: [3] RGB (extras get 0 behind the model) or [3 + E]; None = black.
        """
        from nbs_edge.splat.rasterize import rasterize

        degree = self.sh_degree if sh_degree is None else sh_degree
        channels = 3 + (self.num_extras if extras else 0)
        if background is not None and background.shape[0] != channels:
            background = torch.cat([background, torch.zeros(channels - background.shape[0])])
        if self.num_gaussians == 0:
            return empty_render(camera, channels, background, self.means.device)
        R = camera.viewmat[:3, :3]
        campos = -(R.transpose(0, 1) @ camera.viewmat[:3, 3])
        colors = self.colors_for(campos, degree, native=backend in ("auto", "kernel"))
        if extras and self.num_extras:
            colors = torch.cat([colors, self.params["extras"]], dim=-1)
        # rasterize normalises the quaternions itself: pass the raw ones (one op less each way)
        return rasterize(self.means, self.params["quats"], self.scales, self.opacities, colors, camera,
                         background=background, render_normals=normals, backend=backend)

    # ----------------------------------------------------------------- optimisation

    def param_groups(self, lr: LearningRates, scene_extent: float = 1.0) -> list[dict]:
        """Adam parameter groups (one per parameter, named), means lr scaled by the scene extent."""
        rates = {"means": lr.means * scene_extent, "scales": lr.scales, "quats": lr.quats,
                 "opacities": lr.opacities, "sh0": lr.colors_dc, "shN": lr.colors_rest, "extras": lr.extras}
        return [{"params": [self.params[k]], "lr": rates[k], "name": k} for k in PARAM_NAMES]

    def make_optimizer(self, lr: LearningRates, scene_extent: float = 1.0) -> torch.optim.Adam:
        """Adam over ``param_groups`` (the fused implementation: one kernel per tensor, ~5x faster on CPU)."""
        return torch.optim.Adam(self.param_groups(lr, scene_extent), eps=1e-15, fused=True)

    @staticmethod
    def means_lr(lr: LearningRates, scene_extent: float, step: int, total_steps: int) -> float:
        """Exponential decay from ``means`` to ``means_final`` over ``total_steps``, times the extent."""
        t = min(max(step / max(total_steps, 1), 0.0), 1.0)
        return scene_extent * math.exp((1 - t) * math.log(lr.means) + t * math.log(lr.means_final))

    def update_rows(self, param_fn: Callable[[str, Tensor], Tensor],
                    state_fn: Callable[[str, str, Tensor], Tensor],
                    optimizer: torch.optim.Optimizer | None = None) -> None:
        """Replace every parameter by ``param_fn(name, old)`` and its Adam moments by
        ``state_fn(name, key, old_moment)`` (the ``step`` counter is kept)."""
        groups = {}
        if optimizer is not None:
            groups = {g.get("name"): g for g in optimizer.param_groups}
        for name in PARAM_NAMES:
            old = self.params[name]
            new = torch.nn.Parameter(param_fn(name, old.detach()).contiguous())
            group = groups.get(name)
            if group is not None:
                state = optimizer.state.pop(old, None)
                group["params"][0] = new
                if state:
                    optimizer.state[new] = {k: (v if k == "step" else state_fn(name, k, v).contiguous())
                                            for k, v in state.items()}
            self.params[name] = new

    def select(self, index: Tensor, optimizer: torch.optim.Optimizer | None = None) -> None:
        """Keep the rows ``index`` (bool mask [N] or int indices), with their optimizer state."""
        self.update_rows(lambda _n, p: p[index], lambda _n, _k, v: v[index], optimizer)
        self.row_ids = self.row_ids[index]
        self.row_version += 1

    def rows_from(self, ids: Tensor) -> Tensor:
        """[N] for each current row, its position in ``ids`` (the ``row_ids`` of an earlier state of this
        model), else that of its nearest split/clone ancestor there, else -1."""
        pos = torch.full((self.row_parent.shape[0],), -1, dtype=torch.int64)
        pos[ids] = torch.arange(ids.shape[0], dtype=torch.int64)
        src = pos[self.row_ids]
        cur = self.row_ids
        while True:
            missing = src < 0
            cur = torch.where(missing, self.row_parent[cur], torch.full_like(cur, -1))
            alive = cur >= 0
            if not bool(alive.any()):
                return src
            src = torch.where(alive, pos[cur.clamp_min(0)], src)

    def extend(self, rows: dict[str, Tensor], optimizer: torch.optim.Optimizer | None = None,
               parents: Tensor | None = None) -> None:
        """Append raw parameter rows (dict over PARAM_NAMES); their optimizer moments start at 0.

        ``parents`` [m]: the ``row_ids`` each new row was split or cloned from (-1: none)."""
        m = rows["means"].shape[0]
        if parents is not None and tuple(parents.shape) != (m,):
            raise DataError(f"Gaussians.extend: parents must be [{m}], got {tuple(parents.shape)}")
        for name in PARAM_NAMES:
            expected = (m,) + tuple(self.params[name].shape[1:])
            if tuple(rows[name].shape) != expected:
                raise DataError(f"Gaussians.extend: {name} rows must be {expected}, got {tuple(rows[name].shape)}")
            if not bool(torch.isfinite(rows[name]).all()):
                raise DataError(f"Gaussians.extend: {name} rows contain NaN or inf")

        def grow_param(name: str, p: Tensor) -> Tensor:
            return torch.cat([p, rows[name].to(p)], dim=0)

        def grow_state(_name: str, _key: str, v: Tensor) -> Tensor:
            return torch.cat([v, v.new_zeros((m,) + tuple(v.shape[1:]))], dim=0)

        self.update_rows(grow_param, grow_state, optimizer)
        first = self.row_parent.shape[0]
        self.row_ids = torch.cat([self.row_ids, torch.arange(first, first + m, dtype=torch.int64)])
        new_parents = torch.full((m,), -1, dtype=torch.int64) if parents is None else parents.to(torch.int64)
        self.row_parent = torch.cat([self.row_parent, new_parents])
        self.row_version += 1

    def append(self, means: Tensor, scales: Tensor, quats: Tensor | None = None, opacities: Tensor | float = 0.1,
               colors: Tensor | None = None, extras: Tensor | None = None,
               optimizer: torch.optim.Optimizer | None = None) -> int:
        """Append Gaussians given activated values (e.g. lifted from a new view's depth); returns how many."""
        rows = self.raw_params(means, scales, quats, opacities, colors, extras, self.sh_degree, self.num_extras)
        self.extend(rows, optimizer)
        return int(rows["means"].shape[0])

    # ----------------------------------------------------------------- state

    def state_dict(self) -> dict:
        return {"version": STATE_VERSION, "sh_degree": self.sh_degree,
                "params": {k: self.params[k].detach().clone() for k in PARAM_NAMES},
                "rows": {"lineage": self.lineage, "version": self.row_version, "ids": self.row_ids.clone(),
                         "parent": self.row_parent.clone()}}

    def _load_rows(self, rows: dict | None) -> None:
        """Row identities from a state dict (absent in older ones: fresh identities)."""
        if rows is None:
            return
        ids, parent = rows["ids"], rows["parent"]
        if tuple(ids.shape) != (self.num_gaussians,) or int(parent.shape[0]) <= (int(ids.max()) if ids.numel() else -1):
            raise DataError(f"Gaussians state: row ids {tuple(ids.shape)} do not match {self.num_gaussians} rows")
        self.lineage, self.row_version = str(rows["lineage"]), int(rows["version"])
        self.row_ids, self.row_parent = ids.clone().long(), parent.clone().long()

    @classmethod
    def from_state_dict(cls, state: dict) -> Gaussians:
        if not isinstance(state, dict) or state.get("version") != STATE_VERSION:
            got = state.get("version") if isinstance(state, dict) else type(state).__name__
            raise DataError(f"Gaussians state: version {got!r} is not the supported version {STATE_VERSION}")
        try:
            out = cls(dict(state["params"]), int(state["sh_degree"]))
            out._load_rows(state.get("rows"))
            return out
        except KeyError as exc:
            raise DataError(f"Gaussians state: missing entry {exc}") from None

    def load_state_dict(self, state: dict) -> None:
        """Replace all parameters (any N) by those of ``state``; a stale optimizer must be rebuilt."""
        other = Gaussians.from_state_dict(state)
        self.sh_degree = other.sh_degree
        self.params = other.params
        self.lineage, self.row_version = other.lineage, other.row_version
        self.row_ids, self.row_parent = other.row_ids, other.row_parent
