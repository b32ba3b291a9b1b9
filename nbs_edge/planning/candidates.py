"""Candidate camera poses around the object, checked for IK feasibility and table clearance.

The paper's sampler (FISHERRF.md "Candidate poses"): radius r ~ U(radius_min_m, radius_max_m), polar
angle from vertical ~ U(0, polar_max_deg) (uniform in angle, as in the paper's code), azimuth ~
U(azimuth_min_deg, azimuth_max_deg); the optical axis passes through the object centre and the image
x axis is horizontal. Camera poses become TCP (``end_effector_link``) targets through the hand-eye
transform, T_base_tcp = T_base_cam @ inv(T_tcp_cam), and are solved in one IK batch.

Feasibility (IK, limits, table clearance of every moving frame and the camera) is ``feasibility.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nbs_edge.config import NbsConfig, PlanningConfig
from nbs_edge.errors import DataError
from nbs_edge.geometry import inverse, look_at
from nbs_edge.planning.feasibility import check_targets
from nbs_edge.planning.kinematics import Gen3Kinematics


@dataclass
class CandidatePose:
    """One candidate view. ``q`` is the IK solution (best attempt when infeasible)."""

    T_base_camera: np.ndarray  # [4, 4]
    T_base_tcp: np.ndarray  # [4, 4] end_effector_link target
    q: np.ndarray | None  # [7] rad
    feasible: bool
    reason: str  # "ok", "ik: ...", "clearance: <frame or camera> ..."
    move_time_s: float | None = None  # max_j |q_j - q_current_j| / max speed_j, when q_current was given
    pool_index: int | None = None  # index in a fixed candidate pool (replayed captures), else None


def sample_camera_poses(center, planning: PlanningConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """n camera poses T_base_camera [n, 4, 4] on the sphere section around ``center`` (3,)."""
    if n < 0:
        raise DataError(f"sample_camera_poses: n must be >= 0, got {n}")
    if planning.radius_max_m < planning.radius_min_m:
        raise DataError("planning: radius_max_m is below radius_min_m")
    if planning.azimuth_max_deg < planning.azimuth_min_deg:
        raise DataError("planning: azimuth_max_deg is below azimuth_min_deg")
    c = np.asarray(center, dtype=np.float64).reshape(3)
    r = rng.uniform(planning.radius_min_m, planning.radius_max_m, n)
    polar = rng.uniform(0.0, math.radians(planning.polar_max_deg), n)
    azim = np.radians(rng.uniform(planning.azimuth_min_deg, planning.azimuth_max_deg, n))
    return np.stack([camera_on_sphere(c, ri, pi, ai) for ri, pi, ai in zip(r, polar, azim, strict=True)]) \
        if n else np.zeros((0, 4, 4))


def camera_on_sphere(center, radius: float, polar: float, azimuth: float) -> np.ndarray:
    """T_base_camera of a camera at (radius, polar from +z, azimuth) around ``center``, looking at it.

    Straight above the centre (polar ~ 0) any horizontal x axis is valid; we pick the one the
    azimuth gives so the pose is continuous in the angles.
    """
    c = np.asarray(center, dtype=np.float64).reshape(3)
    eye = c + radius * np.array([math.sin(polar) * math.cos(azimuth), math.sin(polar) * math.sin(azimuth),
                                 math.cos(polar)])
    up = (0.0, 0.0, 1.0) if polar > 1e-3 else (math.cos(azimuth), math.sin(azimuth), 0.0)
    return look_at(eye, c, up)


def camera_to_tcp(T_base_camera: np.ndarray, T_tcp_camera: np.ndarray) -> np.ndarray:
    """TCP targets [n, 4, 4] that put the camera at T_base_camera [n, 4, 4]."""
    return np.asarray(T_base_camera, dtype=np.float64) @ inverse(np.asarray(T_tcp_camera, dtype=np.float64))


class CandidateGenerator:
    """Sample, solve and check candidate views; see the module docstring for the rules."""

    def __init__(self, kinematics: Gen3Kinematics, planning: PlanningConfig, T_tcp_camera: np.ndarray):
        self.kin = kinematics
        self.cfg = planning
        self.T_tcp_camera = np.asarray(T_tcp_camera, dtype=np.float64)

    @classmethod
    def from_config(cls, cfg: NbsConfig, kinematics: Gen3Kinematics | None = None) -> CandidateGenerator:
        kin = kinematics or Gen3Kinematics.from_config(cfg)
        return cls(kin, cfg.planning, np.asarray(cfg.hand_eye.T_tcp_camera))

    def evaluate(self, T_base_camera: np.ndarray, q_current=None) -> list[CandidatePose]:
        """Check camera poses [n, 4, 4]: one batched IK, then limits, clearance. Order preserved."""
        T_cam = np.asarray(T_base_camera, dtype=np.float64)
        if T_cam.ndim == 2:
            T_cam = T_cam[None]
        if T_cam.ndim != 3 or T_cam.shape[1:] != (4, 4):
            raise DataError(f"CandidateGenerator.evaluate: camera poses must be [n, 4, 4], got {T_cam.shape}")
        if len(T_cam) == 0:
            return []
        T_tcp = camera_to_tcp(T_cam, self.T_tcp_camera)
        q_cur = None if q_current is None else np.asarray(q_current, dtype=np.float64).reshape(7)
        check = check_targets(self.kin, T_tcp, self.cfg, camera_xyz=T_cam[:, :3, 3], q_seed=q_cur)
        out = []
        for i in range(len(T_cam)):
            move_time = None
            if q_cur is not None:
                move_time = float(np.max(np.abs(check.q[i] - q_cur) / self.kin.max_joint_speed))
            out.append(CandidatePose(T_base_camera=T_cam[i], T_base_tcp=T_tcp[i], q=check.q[i].copy(),
                                     feasible=bool(check.feasible[i]), reason=check.reasons[i],
                                     move_time_s=move_time))
        return out

    def generate(self, center, n: int | None = None, rng: np.random.Generator | None = None, q_current=None,
                 max_rounds: int = 5) -> list[CandidatePose]:
        """Up to n (default ``planning.candidates``) feasible candidates, ranked.

        Samples 2n poses per round until n are feasible or ``max_rounds`` rounds are spent, so
        fewer than n (possibly none) come back when the arc is mostly unreachable. Ranking: by
        move time from ``q_current`` when given, else in sampling order. Scores from the selector
        re-rank them (``rank_by_score``); the executor walks the list down when a move fails.
        """
        n = self.cfg.candidates if n is None else n
        rng = rng or np.random.default_rng()
        found: list[CandidatePose] = []
        for _ in range(max_rounds):
            if len(found) >= n:
                break
            poses = sample_camera_poses(center, self.cfg, 2 * n, rng)
            found += [c for c in self.evaluate(poses, q_current) if c.feasible]
        found = found[:n]
        if q_current is not None:
            found.sort(key=lambda c: c.move_time_s)
        return found


def rank_by_score(candidates: list[CandidatePose], scores) -> list[CandidatePose]:
    """Feasible candidates by descending score (NaN scores last); infeasible ones are dropped."""
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(scores) != len(candidates):
        raise DataError(f"rank_by_score: {len(candidates)} candidates but {len(scores)} scores")
    keyed = [(-(s if np.isfinite(s) else -np.inf), i) for i, s in enumerate(scores) if candidates[i].feasible]
    return [candidates[i] for _, i in sorted(keyed)]
