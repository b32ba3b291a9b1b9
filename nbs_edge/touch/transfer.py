"""Joint-space transfers to a touch's clearance pose that keep the gel away from the object as the model sees it.

The arm reaches a touch's clearance pose by a joint move (a straight line in joint space). Before it
is sent, the gel centre is followed along that line (``touch.sweep_samples`` configurations, FK) and
its distance to the object's surface points (the model's object Gaussians) must stay above
``gel_radius_m + sweep_margin_m``. When the direct line does not, one via pose is tried: the gel
pointing down, ``standoff_m + clearance_m`` above the highest object point over the object's centre;
both legs must pass the same check. Without such a path the candidate is skipped before anything moves.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from nbs_edge.config import PlanningConfig, TouchConfig
from nbs_edge.geometry import inverse
from nbs_edge.planning.feasibility import check_targets
from nbs_edge.touch.candidates import sensor_pose


def gel_path_distance(kin, q0: np.ndarray, q1: np.ndarray, T_tcp_sensor: np.ndarray, tree: cKDTree,
                      samples: int) -> float:
    """Smallest distance (m) from the gel centre to the tree's points along the joint line q0 -> q1 [7]."""
    s = np.linspace(0.0, 1.0, max(samples, 2))[:, None]
    q = np.asarray(q0, dtype=np.float64)[None] + s * (np.asarray(q1, dtype=np.float64) - q0)[None]
    centres = (kin.fk(q) @ np.asarray(T_tcp_sensor, dtype=np.float64))[:, :3, 3]
    d, _ = tree.query(centres, k=1)
    return float(np.min(d))


def plan_transfer(kin, planning: PlanningConfig, cfg: TouchConfig, q_now: np.ndarray, q_target: np.ndarray,
                  T_tcp_sensor: np.ndarray, obstacles: np.ndarray) -> list[np.ndarray] | None:
    """Joint waypoints to move through before ``q_target`` ([] for the direct line, [q_via]), or None when
    neither keeps the gel clear (module docstring). ``obstacles`` [N, 3] base frame (none: the direct line)."""
    pts = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    if not len(pts):
        return []
    tree = cKDTree(pts)
    need = cfg.gel_radius_m + cfg.sweep_margin_m
    if gel_path_distance(kin, q_now, q_target, T_tcp_sensor, tree, cfg.sweep_samples) >= need:
        return []
    top = np.array([*pts[:, :2].mean(axis=0), pts[:, 2].max()])
    above = sensor_pose(top, np.array([0.0, 0.0, 1.0]), cfg.gel_radius_m + cfg.standoff_m + cfg.clearance_m)
    via = check_targets(kin, (above @ inverse(T_tcp_sensor))[None], planning, q_seed=np.asarray(q_now)[None])
    if not bool(via.feasible[0]):
        return None
    q_via = via.q[0]
    legs = ((q_now, q_via), (q_via, q_target))
    if all(gel_path_distance(kin, a, b, T_tcp_sensor, tree, cfg.sweep_samples) >= need for a, b in legs):
        return [q_via]
    return None
