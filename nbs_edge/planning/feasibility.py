"""Is a TCP target reachable: IK within tolerance and joint limits, and every moving frame above the table.

Only frame origins are checked against the table plane, not link volumes: keep ``clearance_m`` at
least a link radius (~5 cm for the Gen3). ``base_link`` is exempt (it is mounted on the table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nbs_edge.config import PlanningConfig
from nbs_edge.planning.kinematics import Gen3Kinematics

OK = "ok"
FIXED_FRAMES = ("base_link",)


@dataclass
class Feasibility:
    """Per-target verdicts for a batch of M targets."""

    q: np.ndarray  # [M, 7] IK solution (best attempt where infeasible)
    feasible: np.ndarray  # [M] bool
    reasons: list[str]  # [M] "ok" or why not
    err_pos: np.ndarray  # [M] m
    err_rot: np.ndarray  # [M] rad


def check_targets(kin: Gen3Kinematics, T_base_tcp: np.ndarray, planning: PlanningConfig,
                  camera_xyz: np.ndarray | None = None, q_seed=None) -> Feasibility:
    """One batched IK over T_base_tcp [M, 4, 4], then the table clearance of the solution.

    ``camera_xyz`` [M, 3] (optional) must also clear the table.
    """
    T = np.asarray(T_base_tcp, dtype=np.float64)
    ik = kin.ik(T, q_seed=q_seed)
    M = len(ik.q)
    floor = planning.table_height_m + planning.clearance_m
    heights = {name: F[:, 2, 3] for name, F in kin.link_frames(ik.q).items() if name not in FIXED_FRAMES} \
        if M else {}
    reasons = []
    for i in range(M):
        reason = OK
        if not ik.feasible[i]:
            reason = (f"ik: no solution within tolerance and limits (best {ik.err_pos[i] * 1e3:.1f} mm, "
                      f"{math.degrees(ik.err_rot[i]):.2f} deg)")
        elif camera_xyz is not None and camera_xyz[i, 2] <= floor:
            reason = f"clearance: camera at z {camera_xyz[i, 2]:.3f} m <= {floor:.3f} m"
        else:
            low = [(float(z[i]), name) for name, z in heights.items() if z[i] <= floor]
            if low:
                z, name = min(low)
                reason = f"clearance: {name} at z {z:.3f} m <= {floor:.3f} m"
        reasons.append(reason)
    feasible = np.array([r == OK for r in reasons], dtype=bool)
    return Feasibility(q=ik.q, feasible=feasible, reasons=reasons, err_pos=ik.err_pos, err_rot=ik.err_rot)
