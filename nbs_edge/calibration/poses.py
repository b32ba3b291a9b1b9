"""Camera poses around a board on the table that the arm can reach, for hand-eye and intrinsics views.

Candidates: the camera on a sphere cap around an aim point near the board centre (radius, polar
angle from vertical, any azimuth), looking at it, turned about its optical axis by a roll angle;
so the set rotates about all three axes. Each becomes a TCP target through the *nominal*
hand-eye transform and is kept only when

- the TCP lies inside ``arm.workspace``,
- IK succeeds within limits and every moving frame clears the table (``nbs_edge.planning``),
- enough of the board projects into the image of the nominal camera model.

From the feasible candidates ``n`` are picked by greedy farthest-point selection on the
rotation angle between poses (largest spread first), then ordered by joint-space distance
(nearest neighbour from the arm's current joints) to keep the moves short.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nbs_edge.config import PlanningConfig, WorkspaceBox
from nbs_edge.errors import DataError
from nbs_edge.geometry import PinholeCamera, axis_angle_to_matrix, inverse, make_pose, transform_points


@dataclass(frozen=True)
class PoseSetOptions:
    """Sampling ranges of one pose set."""

    n: int = 14
    radius_m: tuple[float, float] = (0.32, 0.45)
    polar_deg: tuple[float, float] = (12.0, 38.0)
    roll_deg: float = 35.0  # max |roll| about the optical axis
    aim_jitter_m: float = 0.03  # aim point offset from the board centre (in the table plane)
    min_board_visible: float = 1.0  # fraction of the board's corners inside the image
    candidates: int = 100
    seed: int = 0

    @classmethod
    def hand_eye(cls, n: int = 14, seed: int = 0) -> PoseSetOptions:
        return cls(n=n, seed=seed)

    @classmethod
    def intrinsics(cls, n: int = 16, seed: int = 0) -> PoseSetOptions:
        """Views that put the board over the whole image (corners included) at steeper tilts."""
        return cls(n=n, radius_m=(0.30, 0.5), polar_deg=(5.0, 42.0), roll_deg=45.0, aim_jitter_m=0.09,
                   min_board_visible=0.55, candidates=120, seed=seed)


@dataclass(frozen=True, eq=False)
class PlannedPose:
    name: str
    T_base_camera: np.ndarray  # [4, 4] with the nominal hand-eye
    T_base_tcp: np.ndarray  # [4, 4] target
    q: np.ndarray  # [7] IK solution


def _look_at_with_roll(eye: np.ndarray, target: np.ndarray, roll: float) -> np.ndarray:
    from nbs_edge.geometry import look_at

    up = (0.0, 0.0, 1.0)
    z = target - eye
    if np.linalg.norm(np.cross(z / np.linalg.norm(z), up)) < 1e-3:
        up = (1.0, 0.0, 0.0)
    T = look_at(eye, target, up)
    return T @ make_pose(axis_angle_to_matrix([0.0, 0.0, roll]), np.zeros(3))


def sample_board_cameras(center: np.ndarray, opts: PoseSetOptions, rng: np.random.Generator) -> np.ndarray:
    """Candidate camera poses T_base_camera [K, 4, 4] around the board centre (3,)."""
    out = []
    for _ in range(opts.candidates):
        r = rng.uniform(*opts.radius_m)
        pol = np.radians(rng.uniform(*opts.polar_deg))
        az = rng.uniform(-np.pi, np.pi)
        aim = center + np.r_[rng.uniform(-opts.aim_jitter_m, opts.aim_jitter_m, 2), 0.0]
        eye = aim + r * np.array([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)])
        out.append(_look_at_with_roll(eye, aim, np.radians(rng.uniform(-opts.roll_deg, opts.roll_deg))))
    return np.stack(out)


def board_visible_fraction(T_base_camera: np.ndarray, T_base_board: np.ndarray, corners_board: np.ndarray,
                           camera: PinholeCamera, margin_px: float = 8.0) -> float:
    """Fraction of board corners [N, 3] (board frame) that project inside the image (with a margin)."""
    p = transform_points(inverse(T_base_camera) @ T_base_board, corners_board)
    uv, front = camera.project(p)
    inside = front & (uv[:, 0] > margin_px) & (uv[:, 0] < camera.width - margin_px) & \
        (uv[:, 1] > margin_px) & (uv[:, 1] < camera.height - margin_px)
    return float(inside.mean())


def _in_box(T: np.ndarray, box: WorkspaceBox) -> np.ndarray:
    p = T[:, :3, 3]
    return np.all((p >= np.asarray(box.min_xyz)) & (p <= np.asarray(box.max_xyz)), axis=1)


def _spread_select(R: np.ndarray, n: int) -> list[int]:
    """Greedy farthest-point indices (n of len(R)) by rotation angle between poses [K, 3, 3]."""
    cos = (np.einsum("aij,bij->ab", R, R) - 1.0) / 2.0  # trace(Ra^T Rb) = sum(Ra * Rb)
    dist = np.arccos(np.clip(cos, -1.0, 1.0))
    chosen = [int(np.argmax(dist.sum(axis=1)))]
    best = dist[chosen[0]].copy()
    while len(chosen) < n:
        k = int(np.argmax(best))
        chosen.append(k)
        best = np.minimum(best, dist[k])
    return chosen


def plan_board_poses(T_base_board: np.ndarray, corners_board: np.ndarray, camera: PinholeCamera,
                     T_tcp_camera: np.ndarray, kinematics: object, planning: PlanningConfig, workspace: WorkspaceBox,
                     opts: PoseSetOptions, q_current: np.ndarray | None = None) -> list[PlannedPose]:
    """``opts.n`` reachable, well-spread camera poses looking at the board (see the module docstring).

    ``T_base_board`` [4, 4] and ``corners_board`` [N, 3] locate the board; DataError when fewer than
    ``opts.n`` candidates pass, saying how many failed which test.
    """
    from nbs_edge.planning.feasibility import check_targets

    if opts.n < 1:
        raise DataError(f"pose set: n must be >= 1, got {opts.n}")
    rng = np.random.default_rng([opts.seed, 0xCA11B])
    center = transform_points(T_base_board, corners_board).mean(axis=0)
    T_cam = sample_board_cameras(center, opts, rng)
    X_inv = inverse(np.asarray(T_tcp_camera, dtype=np.float64))
    T_tcp = T_cam @ X_inv
    visible = np.array([board_visible_fraction(T, T_base_board, corners_board, camera) >= opts.min_board_visible
                        for T in T_cam])
    in_box = _in_box(T_tcp, workspace)
    keep = np.flatnonzero(visible & in_box)
    reasons = {"board out of view": int((~visible).sum()), "outside workspace": int((visible & ~in_box).sum())}
    feasible: list[int] = []
    q_sol = np.zeros((len(T_cam), 7))
    if len(keep):
        check = check_targets(kinematics, T_tcp[keep], planning, camera_xyz=T_cam[keep, :3, 3],  # type: ignore[arg-type]
                              q_seed=q_current)
        q_sol[keep] = check.q
        feasible = [int(k) for k, ok in zip(keep, check.feasible, strict=True) if ok]
        reasons["unreachable (IK, limits, clearance)"] = int(len(keep) - len(feasible))
    if len(feasible) < opts.n:
        why = ", ".join(f"{v} {k}" for k, v in reasons.items() if v)
        raise DataError(f"pose set: only {len(feasible)} of {opts.candidates} candidate poses around the board at "
                        f"{np.round(center, 3).tolist()} are usable, need {opts.n} ({why}); move the board closer "
                        "to the arm or widen the ranges")
    picked = [feasible[i] for i in _spread_select(T_tcp[feasible, :3, :3], opts.n)]
    order: list[int] = []
    q_at = q_current if q_current is not None else q_sol[picked[0]]
    left = list(picked)
    while left:
        k = min(left, key=lambda i: float(np.max(np.abs(q_sol[i] - q_at))))
        order.append(k)
        left.remove(k)
        q_at = q_sol[k]
    return [PlannedPose(f"pose-{i:02d}", T_cam[k], T_tcp[k], q_sol[k].copy()) for i, k in enumerate(order)]


__all__ = ["PlannedPose", "PoseSetOptions", "board_visible_fraction", "plan_board_poses", "sample_board_cameras"]
