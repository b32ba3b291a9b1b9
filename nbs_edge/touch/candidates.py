"""Touch candidates: surface points on the object's Gaussians, the poses that touch them, reachability.

- Surface points: Gaussians whose object-mask probability (sigmoid of the object logit channel the
  rasteriser renders) is above 0.5 and whose opacity is above ``touch.min_opacity``.
- Normal: the axis of the smallest scale, oriented away from the object's centre (the mean of those
  Gaussians unless given); the approach direction is its opposite (inward).
- Poses: the sensor frame's z axis is the approach direction. At contact the gel tip (centre +
  r z) is on the point; the standoff pose is ``standoff_m`` further out, the clearance pose (where
  the arm arrives from, and leaves to, in joint space) ``clearance_m`` beyond that; the approach
  ends ``max_overtravel_m`` past the point. The roll about z is tried at ``roll_samples`` angles.
- Reachable: clearance, standoff and approach-end TCP poses (``T_base_sensor @ inv(hand_eye.T_tcp_tactile)``)
  inside the workspace box, solved by IK within tolerance and limits with every moving frame above the
  table (``planning.check_targets``; the standoff seeded from the clearance solution, the end from the
  standoff's), and the gel at the approach end ``table_clearance_m`` above it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from nbs_edge.config import PlanningConfig, TouchConfig, WorkspaceBox
from nbs_edge.errors import DataError
from nbs_edge.fisher.scoring import MASK_THRESHOLD
from nbs_edge.geometry import axis_angle_to_matrix, inverse, make_pose
from nbs_edge.planning.feasibility import OK, check_targets
from nbs_edge.splat.model import Gaussians
from nbs_edge.splat.project import quat_to_rotmat

OBJECT_CHANNEL = 0  # the object-mask logit among the model's extras


@dataclass(frozen=True, eq=False)
class SurfacePoints:
    """Object surface samples from the Gaussians."""

    index: np.ndarray  # [M] Gaussian rows
    points: np.ndarray  # [M, 3] base frame
    normals: np.ndarray  # [M, 3] unit, outward
    centre: np.ndarray  # [3] the object centre the normals point away from


def object_probability(model: Gaussians, channel: int = OBJECT_CHANNEL) -> torch.Tensor:
    """[N] per-Gaussian object-mask probability: sigmoid of the object logit (DataError without extras)."""
    if model.num_extras <= channel:
        raise DataError(f"touch candidates: the model has {model.num_extras} extra channels, needs the object "
                        f"logit in channel {channel}")
    return torch.sigmoid(model.extras[:, channel].detach())


def object_surface(model: Gaussians, min_opacity: float, centre: np.ndarray | None = None) -> SurfacePoints:
    """Surface points and outward normals of the object's Gaussians (module docstring)."""
    with torch.no_grad():
        keep = (object_probability(model) > MASK_THRESHOLD) & (model.opacities > min_opacity)
        index = torch.nonzero(keep).squeeze(1)
        means = model.means[index].double()
        R = quat_to_rotmat(model.quats[index].double())  # [M, 3, 3] axes as columns
        axis = model.scales[index].argmin(dim=1)
        normals = torch.gather(R, 2, axis[:, None, None].expand(-1, 3, 1)).squeeze(2)
    pts, nrm = means.numpy(), normals.numpy()
    if centre is not None:
        c = np.asarray(centre, dtype=np.float64).reshape(3)
    else:
        c = pts.mean(axis=0) if len(pts) else np.zeros(3)
    flip = np.einsum("ij,ij->i", nrm, pts - c) < 0
    nrm = np.where(flip[:, None], -nrm, nrm)
    return SurfacePoints(index.numpy(), pts, nrm, c)


def spread_sample(points: np.ndarray, n: int, min_spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Indices of up to n points in random order, each at least ``min_spacing`` from those taken before."""
    order = rng.permutation(len(points))
    taken: list[int] = []
    for i in order:
        if len(taken) >= n:
            break
        if not taken or np.min(np.linalg.norm(points[taken] - points[i], axis=1)) >= min_spacing:
            taken.append(int(i))
    return np.asarray(taken, dtype=np.int64)


def sensor_pose(point: np.ndarray, normal: np.ndarray, distance: float, roll: float = 0.0) -> np.ndarray:
    """T_base_sensor [4, 4]: z = -normal (the approach), origin ``distance`` out from ``point`` along the normal.

    x is horizontal (orthogonal to the base z axis; the base x axis for a vertical approach), then
    rolled by ``roll`` rad about z.
    """
    z = -np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1) @ axis_angle_to_matrix([0.0, 0.0, roll])
    return make_pose(R, np.asarray(point, dtype=np.float64) - distance * z)


@dataclass
class TouchCandidate:
    """One touch: where, how the gel meets it, and whether the arm can do it."""

    gaussian: int  # row of the Gaussian it was drawn from
    point: np.ndarray  # [3]
    normal: np.ndarray  # [3] outward
    T_base_sensor: np.ndarray  # [4, 4] at first contact (gel tip on the point)
    T_base_tcp_standoff: np.ndarray  # [4, 4]
    T_base_tcp_end: np.ndarray  # [4, 4] approach end, max_overtravel_m past the point
    q_standoff: np.ndarray | None  # [7] IK solution of the standoff pose
    feasible: bool
    reason: str  # "ok" or why not
    T_base_tcp_clearance: np.ndarray | None = None  # [4, 4] clearance_m beyond the standoff
    q_clearance: np.ndarray | None = None  # [7] its IK solution (the joint-space move goes there)

    @property
    def approach(self) -> np.ndarray:
        """[3] unit approach direction (into the object)."""
        return self.T_base_sensor[:3, 2].copy()


class TouchPlanner:
    """Candidate touches for a model: sample, pose, check (module docstring)."""

    def __init__(self, kinematics, planning: PlanningConfig, touch: TouchConfig, T_tcp_tactile: np.ndarray,
                 workspace: WorkspaceBox | None = None) -> None:
        self.kin = kinematics
        self.planning = planning
        self.cfg = touch
        self.T_tactile_tcp = inverse(np.asarray(T_tcp_tactile, dtype=np.float64))
        self.workspace = workspace or WorkspaceBox()

    @classmethod
    def from_config(cls, cfg, kinematics) -> TouchPlanner:
        return cls(kinematics, cfg.planning, cfg.touch, np.asarray(cfg.hand_eye.T_tcp_tactile), cfg.arm.workspace)

    def poses(self, point: np.ndarray, normal: np.ndarray, roll: float) -> tuple[np.ndarray, ...]:
        """(T_base_sensor at contact, TCP at standoff, TCP at the approach end) for one point and roll."""
        r = self.cfg.gel_radius_m
        contact = sensor_pose(point, normal, r, roll)
        standoff = sensor_pose(point, normal, r + self.cfg.standoff_m, roll)
        end = sensor_pose(point, normal, r - self.cfg.max_overtravel_m, roll)
        return contact, standoff @ self.T_tactile_tcp, end @ self.T_tactile_tcp

    def clearance_pose(self, point: np.ndarray, normal: np.ndarray, roll: float) -> np.ndarray:
        """TCP pose [4, 4] ``clearance_m`` beyond the standoff along the normal."""
        d = self.cfg.gel_radius_m + self.cfg.standoff_m + self.cfg.clearance_m
        return sensor_pose(point, normal, d, roll) @ self.T_tactile_tcp

    def _outside_box(self, T: np.ndarray) -> np.ndarray:
        p = T[:, :3, 3]
        return np.any(p < np.asarray(self.workspace.min_xyz), axis=1) | np.any(p > np.asarray(self.workspace.max_xyz),
                                                                             axis=1)

    def evaluate(self, surface: SurfacePoints, rows: np.ndarray, q_current: np.ndarray | None = None
                 ) -> list[TouchCandidate]:
        """Candidates for ``surface`` rows [M] (order kept): the first roll that passes every check, else
        the reasons of roll 0. Rolls are tried in turn on the rows still failing, one batched IK each."""
        rows = np.asarray(rows, dtype=np.int64)
        out: dict[int, TouchCandidate] = {}
        pending = list(range(len(rows)))
        for k in range(self.cfg.roll_samples):
            if not pending:
                break
            roll = 2 * math.pi * k / self.cfg.roll_samples
            pts, nrm = surface.points[rows[pending]], surface.normals[rows[pending]]
            poses = [self.poses(p, n, roll) for p, n in zip(pts, nrm, strict=True)]
            contact, standoff, end = (np.stack([p[j] for p in poses]) for j in range(3))
            clearance = np.stack([self.clearance_pose(p, n, roll) for p, n in zip(pts, nrm, strict=True)])
            verdicts = self._check(contact, standoff, end, clearance, q_current)
            still = []
            for j, m in enumerate(pending):
                reason, q, q_clear = verdicts[j]
                if reason == OK or k == 0:
                    i = rows[m]
                    out[m] = TouchCandidate(int(surface.index[i]), surface.points[i].copy(),
                                            surface.normals[i].copy(), contact[j], standoff[j], end[j], q,
                                            reason == OK, reason, clearance[j], q_clear)
                if reason != OK:
                    still.append(m)
            pending = still
        return [out[m] for m in range(len(rows))]

    def _check(self, contact: np.ndarray, standoff: np.ndarray, end: np.ndarray, clearance: np.ndarray,
               q_current: np.ndarray | None) -> list[tuple[str, np.ndarray | None, np.ndarray | None]]:
        """(reason, q standoff, q clearance) per pose set (module docstring)."""
        n = len(contact)
        verdicts: list[tuple[str, np.ndarray | None, np.ndarray | None]] = [(OK, None, None)] * n
        named = (("clearance", clearance), ("standoff", standoff), ("approach end", end))
        outside = [(name, T, self._outside_box(T)) for name, T in named]
        out_any = np.any([o for _, _, o in outside], axis=0)
        floor = self.planning.table_height_m + self.cfg.table_clearance_m
        gel_end = end @ inverse(self.T_tactile_tcp)  # the sensor at the approach end
        low_gel = gel_end[:, 2, 3] - self.cfg.gel_radius_m <= floor
        todo = np.nonzero(~(out_any | low_gel))[0]
        for i in np.nonzero(out_any)[0]:
            name, T, _ = next(o for o in outside if o[2][i])
            verdicts[i] = (f"workspace: {name} TCP {np.round(T[i, :3, 3], 3).tolist()} outside the box", None, None)
        for i in np.nonzero(low_gel & ~out_any)[0]:
            verdicts[i] = (f"clearance: gel at z {gel_end[i, 2, 3] - self.cfg.gel_radius_m:.3f} m <= {floor:.3f} m",
                           None, None)
        if len(todo):
            seed = None if q_current is None else np.asarray(q_current, dtype=np.float64).reshape(7)
            fc = check_targets(self.kin, clearance[todo], self.planning, q_seed=seed)
            fs = check_targets(self.kin, standoff[todo], self.planning, q_seed=fc.q)
            fe = check_targets(self.kin, end[todo], self.planning, q_seed=fs.q)
            for k, i in enumerate(todo):
                if not fc.feasible[k]:
                    verdicts[i] = (f"clearance pose {fc.reasons[k]}", None, None)
                elif not fs.feasible[k]:
                    verdicts[i] = (f"standoff {fs.reasons[k]}", None, None)
                elif not fe.feasible[k]:
                    verdicts[i] = (f"approach end {fe.reasons[k]}", None, None)
                else:
                    verdicts[i] = (OK, fs.q[k].copy(), fc.q[k].copy())
        return verdicts

    def generate(self, surface: SurfacePoints, n: int | None = None, rng: np.random.Generator | None = None,
                 q_current: np.ndarray | None = None, max_rounds: int = 3) -> list[TouchCandidate]:
        """Up to n (default ``touch.candidates``) reachable candidates, spread over the surface.

        Draws 2n spread points per round (never the same row twice) until n are reachable or
        ``max_rounds`` are spent; fewer (possibly none) come back when little of the object is reachable.
        """
        n = self.cfg.candidates if n is None else n
        rng = rng or np.random.default_rng()
        found: list[TouchCandidate] = []
        tried = np.zeros(len(surface.points), dtype=bool)
        for _ in range(max_rounds):
            if len(found) >= n or tried.all():
                break
            free = np.nonzero(~tried)[0]
            pick = free[spread_sample(surface.points[free], 2 * n, self.cfg.min_spacing_m, rng)]
            tried[pick] = True
            found += [c for c in self.evaluate(surface, pick, q_current) if c.feasible]
        return found[:n]
