"""Gen3 7-DoF forward kinematics, Jacobian and batched IK with feasibility checked after the solver.

The model is ``gen3.urdf`` (GEN3.md's table, exact pi, continuous joints declared revolute +-2pi,
joints 2/4/6 limited to the tightest published set). Everything is float64 numpy at the API, torch
(pytorch-kinematics) inside. The solver's own convergence flag is never trusted: every solution is
wrapped, re-checked against the joint limits and re-run through our FK before it counts as feasible.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from importlib import resources

import numpy as np
import torch

from nbs_edge.config import PlanningConfig
from nbs_edge.errors import DataError

EE_LINK = "end_effector_link"
CONTINUOUS = np.array([True, False, True, False, True, False, True])  # joints 1/3/5/7 turn without limit
_LIMIT_EPS = 1e-9


def _import_pk():
    """pytorch_kinematics imports pyplot at module top (GEN3.md): keep it off any display backend."""
    if "matplotlib.pyplot" not in sys.modules:
        import matplotlib

        matplotlib.use("Agg")
    import pytorch_kinematics as pk

    return pk


def _origin_matrix(xyz, rpy) -> np.ndarray:
    """URDF origin Trans(xyz) Rz(y) Ry(p) Rx(r) as a float64 [4, 4]."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    T = np.eye(4)
    T[:3, :3] = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                 [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                 [-sp, cp * sr, cp * cr]]
    T[:3, 3] = xyz
    return T


def _build_chain_float64(pk, urdf: str, end_link: str):
    """``build_serial_chain_from_urdf`` in float64 *including* the fixed origins.

    pytorch-kinematics 0.10 parses every URDF origin in float32 (``urdf._convert_transform``), which
    leaves ~2e-7 rad of rounding in the chain even after ``.to(float64)``. We rebuild the chain's
    static per-frame offsets (``_static_offsets``, what its FK and Jacobian use) from the URDF in
    float64, and check the result against the float32 chain so a changed internal layout is caught.
    """
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    chain = pk.build_serial_chain_from_urdf(urdf, end_link).to(dtype=torch.float64)
    offsets = getattr(chain, "_static_offsets", None)
    if offsets is None or offsets.shape[0] != len(chain.idx_to_frame):
        return chain  # unknown pytorch-kinematics layout: keep its float32-rounded origins
    joints = {j.child: j for j in URDF.from_xml_string(urdf).joints}
    exact = offsets.clone()
    for idx, name in chain.idx_to_frame.items():
        joint = joints.get(name)
        if joint is not None and joint.origin is not None:
            exact[idx] = torch.from_numpy(_origin_matrix(joint.origin.xyz, joint.origin.rpy))
    if not torch.allclose(exact, offsets, atol=1e-5):
        raise DataError("gen3.urdf: float64 origins disagree with pytorch-kinematics' chain layout")
    chain._static_offsets = exact
    return chain


def gen3_urdf() -> str:
    """The Gen3 7-DoF URDF text shipped with the package."""
    return resources.files("nbs_edge.planning").joinpath("gen3.urdf").read_text()


@dataclass
class IKResult:
    """Batched IK outcome. ``q`` holds the best attempt even where ``feasible`` is False."""

    q: np.ndarray  # [M, 7] rad, wrapped: (-pi, pi] (continuous joints: nearest the seed when given)
    feasible: np.ndarray  # [M] bool: within tolerances (our FK) and joint limits
    err_pos: np.ndarray  # [M] m, |p(q) - p_target|
    err_rot: np.ndarray  # [M] rad, angle of R(q)^T R_target


def wrap_angles(q: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Wrap joint angles [..., 7] to (-pi, pi]; continuous joints go to the 2pi-branch nearest ``reference``.

    ``reference`` [..., 7] (e.g. the current arm configuration) avoids needless full turns of
    joints 1/3/5/7; the result stays within +-2pi when the reference is within +-pi.
    """
    q = np.asarray(q, dtype=np.float64)
    out = q - 2 * math.pi * np.ceil((q - math.pi) / (2 * math.pi))  # (-pi, pi]
    if reference is not None:
        ref = np.broadcast_to(np.asarray(reference, dtype=np.float64), q.shape)
        shifted = out + 2 * math.pi * np.round((ref - out) / (2 * math.pi))
        out = np.where(CONTINUOUS & (np.abs(shifted) <= 2 * math.pi), shifted, out)
    return out


def rotation_error(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (rad) of R_a^T R_b for [..., 3, 3] stacks, accurate near zero (atan2 of sin and cos)."""
    D = np.swapaxes(R_a, -1, -2) @ R_b
    cos = (np.trace(D, axis1=-2, axis2=-1) - 1.0) / 2.0
    axis = np.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]], -1)
    sin = 0.5 * np.linalg.norm(axis, axis=-1)
    return np.arctan2(sin, cos)


class Gen3Kinematics:
    """FK / Jacobian / IK of the Gen3 7-DoF arm (``end_effector_link``, no tool) in the base frame."""

    def __init__(self, planning: PlanningConfig | None = None, seed: int = 0):
        self.pk = _import_pk()
        self.cfg = planning or PlanningConfig()
        self.seed = seed
        self.chain = _build_chain_float64(self.pk, gen3_urdf(), EE_LINK)
        low, high = self.chain.get_joint_limits()
        self.joint_limits = np.stack([np.asarray(low), np.asarray(high)], axis=1).astype(np.float64)  # [7, 2]
        joints = self.chain.get_joints()
        self.joint_names = [j.name for j in joints]
        self.max_joint_speed = np.array([float(j.velocity_limits[1]) for j in joints], dtype=np.float64)  # [7]
        self._reach_center, self._reach_m = self._reach_bound(gen3_urdf())
        if self.joint_limits.shape != (7, 2) or np.any(self.joint_limits[:, 0] >= self.joint_limits[:, 1]):
            raise DataError(f"gen3.urdf: expected 7 joints with lower < upper limits, got {self.joint_limits}")

    @staticmethod
    def _reach_bound(urdf: str) -> tuple[np.ndarray, float]:
        """A sphere that holds every reachable end-effector position: centre on the joint-2 axis
        at q=0 height, radius = sum of the origin lengths after joint 2 plus joint 2's own offset."""
        from pytorch_kinematics.urdf_parser_py.urdf import URDF

        joints = URDF.from_xml_string(urdf).joints
        lengths = [float(np.linalg.norm(j.origin.xyz)) for j in joints]
        z2 = abs(joints[0].origin.xyz[2]) + abs(joints[1].origin.xyz[2])
        return np.array([0.0, 0.0, z2]), sum(lengths[2:]) + float(np.linalg.norm(joints[1].origin.xyz[:2]))

    def out_of_reach(self, T_targets: np.ndarray) -> np.ndarray:
        """[M] bool: target positions that no configuration can reach (conservative sphere test)."""
        d = np.linalg.norm(np.asarray(T_targets)[:, :3, 3] - self._reach_center, axis=1)
        return d > self._reach_m + self.cfg.pos_tolerance_m

    @classmethod
    def from_config(cls, cfg) -> Gen3Kinematics:
        """From an NbsConfig's planning section (thread counts are the entry point's: ``splat.threads``)."""
        return cls(cfg.planning)

    # ------------------------------------------------------------------ forward

    def _q_tensor(self, q) -> torch.Tensor:
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[1] != 7:
            raise DataError(f"Gen3Kinematics: joint vector must be [B, 7] or [7], got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise DataError("Gen3Kinematics: joint vector contains NaN or inf")
        return torch.from_numpy(q.copy())

    def fk(self, q) -> np.ndarray:
        """q [B, 7] (or [7]) rad -> T_base_ee [B, 4, 4] float64."""
        with torch.no_grad():
            return self.chain.forward_kinematics(self._q_tensor(q)).get_matrix().numpy().copy()

    def link_frames(self, q) -> dict[str, np.ndarray]:
        """Every frame of the chain: name -> T_base_frame [B, 4, 4] (for clearance checks)."""
        with torch.no_grad():
            frames = self.chain.forward_kinematics(self._q_tensor(q), end_only=False)
        return {name: tf.get_matrix().numpy().copy() for name, tf in frames.items()}

    def link_origins(self, q) -> np.ndarray:
        """Origins of every frame of the chain [B, F, 3] (base included)."""
        return np.stack([T[:, :3, 3] for T in self.link_frames(q).values()], axis=1)

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian [B, 6, 7] in the base frame, rows (linear; angular)."""
        with torch.no_grad():
            return self.chain.jacobian(self._q_tensor(q)).numpy().copy()

    def within_limits(self, q) -> np.ndarray:
        """[B] bool: every joint of q [B, 7] inside the planning limits."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        lo, hi = self.joint_limits[:, 0] - _LIMIT_EPS, self.joint_limits[:, 1] + _LIMIT_EPS
        return np.all((q >= lo) & (q <= hi) & np.isfinite(q), axis=1)

    def pose_errors(self, q, T_targets) -> tuple[np.ndarray, np.ndarray]:
        """(err_pos [B] m, err_rot [B] rad) of fk(q) against T_targets [B, 4, 4]."""
        T = self.fk(q)
        err_pos = np.linalg.norm(T[:, :3, 3] - T_targets[:, :3, 3], axis=1)
        return err_pos, rotation_error(T[:, :3, :3], T_targets[:, :3, :3])

    # ------------------------------------------------------------------ inverse

    def _retry_configs(self, num: int) -> torch.Tensor:
        """Uniform starts [num, 7]: continuous joints in [-pi, pi], others inside their limits."""
        gen = torch.Generator().manual_seed(self.seed)
        lo = torch.from_numpy(np.where(CONTINUOUS, -math.pi, self.joint_limits[:, 0]))
        hi = torch.from_numpy(np.where(CONTINUOUS, math.pi, self.joint_limits[:, 1]))
        u = torch.rand(num, 7, generator=gen, dtype=torch.float64)
        return lo + u * (hi - lo)

    def ik(self, T_targets, q_seed=None) -> IKResult:
        """T_base_ee targets [M, 4, 4] (or [4, 4]) -> IKResult; ``q_seed`` [7] or [M, 7] is tried first.

        A target counts as feasible only when our FK of the wrapped solution is within
        ``pos_tolerance_m`` / ``rot_tolerance_rad`` of it and every joint is within its limits.
        Among feasible retries the one nearest the seed (or with the smallest error) is returned.
        """
        T = np.asarray(T_targets, dtype=np.float64)
        if T.ndim == 2:
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4):
            raise DataError(f"Gen3Kinematics.ik: targets must be [M, 4, 4], got shape {T.shape}")
        if not np.all(np.isfinite(T)):
            raise DataError("Gen3Kinematics.ik: target pose contains NaN or inf")
        R = T[:, :3, :3]
        if not np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-6):
            raise DataError("Gen3Kinematics.ik: target rotation block is not orthonormal")
        M = T.shape[0]
        if M == 0:
            return IKResult(np.zeros((0, 7)), np.zeros(0, bool), np.zeros(0), np.zeros(0))
        seed = None
        if q_seed is not None:
            seed = np.broadcast_to(np.asarray(q_seed, dtype=np.float64), (M, 7)).copy()
            if not np.all(np.isfinite(seed)):
                raise DataError("Gen3Kinematics.ik: q_seed contains NaN or inf")

        far = self.out_of_reach(T)
        if far.any():  # no solver time on targets beyond the arm's reach; q = seed or zeros
            q_far = np.zeros((int(far.sum()), 7)) if seed is None else seed[far]
            err_pos, err_rot = self.pose_errors(q_far, T[far])
            res = IKResult(np.zeros((M, 7)), np.zeros(M, bool), np.zeros(M), np.zeros(M))
            res.q[far], res.err_pos[far], res.err_rot[far] = q_far, err_pos, err_rot
            if (~far).any():
                near = self.ik(T[~far], None if seed is None else seed[~far])
                res.q[~far], res.feasible[~far] = near.q, near.feasible
                res.err_pos[~far], res.err_rot[~far] = near.err_pos, near.err_rot
            return res

        cfg = self.cfg
        R_tries = cfg.ik_retries
        starts = self._retry_configs(R_tries)
        solver = self.pk.PseudoInverseIK(
            self.chain, joint_limits=torch.from_numpy(self.joint_limits), retry_configs=starts,
            max_iterations=cfg.ik_iterations, pos_tolerance=0.25 * cfg.pos_tolerance_m,
            rot_tolerance=0.25 * cfg.rot_tolerance_rad, early_stopping_any_converged=True,
            enforce_joint_limits=True,  # no line search: damped steps converge in ~10 iterations, 10x faster
        )
        if seed is not None:  # per-problem starts: the seed replaces retry 0
            per_problem = starts[None].repeat(M, 1, 1)
            per_problem[:, 0] = torch.from_numpy(seed)
            solver.initial_config = per_problem
        with torch.no_grad():
            sol = solver.solve(self.pk.Transform3d(matrix=torch.from_numpy(T)))

        q_all = sol.solutions.numpy().reshape(M, R_tries, 7)
        ref = None if seed is None else seed[:, None, :]
        q_all = wrap_angles(np.nan_to_num(q_all, nan=0.0), ref)
        finite = np.all(np.isfinite(sol.solutions.numpy().reshape(M, R_tries, 7)), axis=2)
        flat = q_all.reshape(-1, 7)
        err_pos, err_rot = self.pose_errors(flat, np.repeat(T, R_tries, axis=0))
        err_pos, err_rot = err_pos.reshape(M, R_tries), err_rot.reshape(M, R_tries)
        ok = (finite & self.within_limits(flat).reshape(M, R_tries)
              & (err_pos <= cfg.pos_tolerance_m) & (err_rot <= cfg.rot_tolerance_rad))

        cost = err_pos + 0.1 * err_rot  # infeasible retries: best attempt by error
        if seed is not None:
            preference = np.linalg.norm(q_all - seed[:, None, :], axis=2)
        else:
            preference = cost
        rank = np.where(ok, preference, np.inf)
        best = np.where(ok.any(axis=1), np.argmin(rank, axis=1), np.argmin(np.where(finite, cost, np.inf), axis=1))
        idx = np.arange(M)
        return IKResult(q=q_all[idx, best], feasible=ok[idx, best], err_pos=err_pos[idx, best],
                        err_rot=err_rot[idx, best])
