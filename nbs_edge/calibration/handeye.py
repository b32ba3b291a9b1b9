"""Hand-eye calibration (eye in hand): T_tcp_camera from arm poses and board poses, ``cv2.calibrateHandEye``.

Inputs per pose i: ``T_base_tcp[i]`` (the arm's measured pose) and ``T_camera_board[i]`` (solvePnP).
The board is fixed in the base frame, so for the right X = T_tcp_camera every view predicts the
same board pose ``T_base_board[i] = T_base_tcp[i] @ X @ T_camera_board[i]``.

- **Pose set check** (:func:`check_pose_set`, before any solve): at least ``min_poses`` poses, the
  relative rotations between poses large enough, and their axes spread over at least 3 distinct
  directions (rotations about a single axis leave the translation along it unobservable).
- **Solve**: every method OpenCV offers (Tsai, Park, Horaud, Andreff, Daniilidis).
- **Consistency** of a result: the spread of the predicted board poses around their mean,
  as RMS translation (mm), RMS rotation (deg) and the RMS spread of the board's four outer corners (mm),
  which weighs both at the board's scale. The result with the smallest corner spread is chosen.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.errors import DataError
from nbs_edge.geometry import inverse, make_pose, matrix_to_quat, rotation_angle, transform_points

METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
MIN_POSES = 3
MIN_ROTATION_DEG = 5.0
AXIS_SEPARATION_DEG = 15.0
MIN_DISTINCT_AXES = 3


class DegeneratePoseSetError(DataError):
    """A pose set from which the hand-eye transform is not determined; the message says why."""


def _method_flag(name: str) -> int:
    import cv2

    return int(getattr(cv2, f"CALIB_HAND_EYE_{name.upper()}"))


def _stack(poses: list[np.ndarray] | np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(poses, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
        raise DataError(f"{what}: expected finite poses [N, 4, 4], got shape {T.shape}")
    return T


def relative_rotation_axes(T_base_tcp: np.ndarray, min_angle_deg: float = MIN_ROTATION_DEG) -> np.ndarray:
    """Unit axes [K, 3] (TCP frame, sign fixed) of the relative rotations between every pair of poses
    whose rotation exceeds ``min_angle_deg``."""
    import cv2

    R = T_base_tcp[:, :3, :3]
    axes = []
    for i in range(len(R)):
        for j in range(i + 1, len(R)):
            rvec, _ = cv2.Rodrigues(R[i].T @ R[j])
            angle = float(np.linalg.norm(rvec))
            if np.degrees(angle) >= min_angle_deg:
                a = rvec.ravel() / angle
                k = int(np.argmax(np.abs(a)))
                axes.append(a if a[k] > 0 else -a)
    return np.asarray(axes).reshape(-1, 3)


def distinct_axes(axes: np.ndarray, separation_deg: float = AXIS_SEPARATION_DEG) -> list[np.ndarray]:
    """Greedy clusters of rotation axes: representatives more than ``separation_deg`` apart (sign ignored)."""
    cos_sep = np.cos(np.radians(separation_deg))
    reps: list[np.ndarray] = []
    for a in axes:
        if all(abs(float(a @ r)) < cos_sep for r in reps):
            reps.append(a)
    return reps


def check_pose_set(T_base_tcp: list[np.ndarray] | np.ndarray, min_poses: int = MIN_POSES,
                   min_angle_deg: float = MIN_ROTATION_DEG, separation_deg: float = AXIS_SEPARATION_DEG,
                   min_axes: int = MIN_DISTINCT_AXES) -> None:
    """DegeneratePoseSetError with the reason when the TCP poses [N, 4, 4] cannot determine T_tcp_camera."""
    T = _stack(T_base_tcp, "hand-eye poses")
    if len(T) < min_poses:
        raise DegeneratePoseSetError(f"degenerate pose set: {len(T)} pose(s), need at least {min_poses}")
    axes = relative_rotation_axes(T, min_angle_deg)
    if len(axes) == 0:
        raise DegeneratePoseSetError(f"degenerate pose set: no two poses differ by {min_angle_deg:g} deg or more "
                                     "in rotation (pure translations do not determine the hand-eye rotation)")
    reps = distinct_axes(axes, separation_deg)
    if len(reps) == 1:
        a = np.round(reps[0], 3).tolist()
        raise DegeneratePoseSetError(f"degenerate pose set: every rotation between poses is about one axis {a} "
                                     "(TCP frame); the translation along it is unobservable. Tilt the tool about "
                                     "other axes too")
    if len(reps) < min_axes:
        listed = "; ".join(str(np.round(r, 3).tolist()) for r in reps)
        raise DegeneratePoseSetError(f"degenerate pose set: rotations between poses use only {len(reps)} distinct "
                                     f"axes ({listed}), need {min_axes} (axes at least {separation_deg:g} deg apart)")


@dataclass
class Consistency:
    """Spread of the board poses predicted from every view, around their mean ``T_base_board``."""

    T_base_board: np.ndarray  # [4, 4] mean
    translation_mm: float  # RMS distance of the predicted board origins from the mean
    rotation_deg: float  # RMS angle of the predicted board rotations from the mean
    corners_mm: float  # RMS distance of the board's four outer corners from the mean's
    per_view_mm: np.ndarray  # [N] RMS corner distance per view


def mean_pose(T: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of rigid poses [N, 4, 4]: mean translation, rotation = SVD projection of the mean matrix."""
    U, _, Vt = np.linalg.svd(T[:, :3, :3].mean(axis=0))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return make_pose(R, T[:, :3, 3].mean(axis=0))


def board_consistency(T_base_tcp: np.ndarray, T_camera_board: np.ndarray, T_tcp_camera: np.ndarray,
                      spec: BoardSpec) -> Consistency:
    """How well one X = T_tcp_camera makes every view agree on the board's pose (see the module docstring)."""
    A, B = _stack(T_base_tcp, "T_base_tcp"), _stack(T_camera_board, "T_camera_board")
    T = A @ np.asarray(T_tcp_camera, dtype=np.float64) @ B  # [N, 4, 4] predicted T_base_board
    M = mean_pose(T)
    d_t = np.linalg.norm(T[:, :3, 3] - M[:3, 3], axis=1)
    d_r = np.array([rotation_angle(M[:3, :3].T @ Ti[:3, :3]) for Ti in T])
    w, h = spec.size_m
    outer = np.array([[0.0, 0.0, 0.0], [w, 0.0, 0.0], [w, h, 0.0], [0.0, h, 0.0]])
    ref = transform_points(M, outer)
    per = np.array([np.sqrt(np.mean(np.sum((transform_points(Ti, outer) - ref) ** 2, axis=1))) for Ti in T])
    return Consistency(M, 1e3 * float(np.sqrt(np.mean(d_t ** 2))), float(np.degrees(np.sqrt(np.mean(d_r ** 2)))),
                       1e3 * float(np.sqrt(np.mean(per ** 2))), 1e3 * per)


@dataclass
class MethodResult:
    method: str
    T_tcp_camera: np.ndarray | None  # None when OpenCV failed
    consistency: Consistency | None
    error: str = ""


@dataclass
class HandEyeResult:
    """The chosen method's T_tcp_camera and the consistency of every method."""

    method: str
    T_tcp_camera: np.ndarray  # [4, 4]
    consistency: Consistency
    methods: dict[str, MethodResult] = field(default_factory=dict)
    poses: int = 0

    @property
    def consistency_mm(self) -> float:
        return self.consistency.translation_mm

    @property
    def consistency_deg(self) -> float:
        return self.consistency.rotation_deg

    def summary(self) -> dict[str, object]:
        """The JSON figures: method, translation_m, rotation_quat_xyzw, consistency_mm, consistency_deg."""
        return {"method": self.method, "translation_m": self.T_tcp_camera[:3, 3].tolist(),
                "rotation_quat_xyzw": matrix_to_quat(self.T_tcp_camera[:3, :3]).tolist(),
                "consistency_mm": self.consistency_mm, "consistency_deg": self.consistency_deg}


def solve_hand_eye(T_base_tcp: list[np.ndarray] | np.ndarray, T_camera_board: list[np.ndarray] | np.ndarray,
                   spec: BoardSpec, methods: tuple[str, ...] = METHODS, check: bool = True) -> HandEyeResult:
    """Run ``cv2.calibrateHandEye`` with each method and keep the most consistent (smallest corner spread)."""
    import cv2

    A, B = _stack(T_base_tcp, "T_base_tcp"), _stack(T_camera_board, "T_camera_board")
    if len(A) != len(B):
        raise DataError(f"hand-eye: {len(A)} arm poses but {len(B)} board poses")
    if check:
        check_pose_set(A)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise DataError(f"hand-eye: unknown method(s) {unknown}; known: {', '.join(METHODS)}")
    results: dict[str, MethodResult] = {}
    for m in methods:
        try:
            R, t = cv2.calibrateHandEye(list(A[:, :3, :3]), list(A[:, :3, 3:]), list(B[:, :3, :3]),
                                        list(B[:, :3, 3:]), method=_method_flag(m))
        except cv2.error as exc:
            results[m] = MethodResult(m, None, None, f"OpenCV: {exc.err}")
            continue
        X = make_pose(R, t.ravel())
        if not np.all(np.isfinite(X)) or abs(np.linalg.det(X[:3, :3]) - 1) > 1e-6:
            results[m] = MethodResult(m, None, None, "no finite rigid solution")
            continue
        results[m] = MethodResult(m, X, board_consistency(A, B, X, spec))
    ok = [r for r in results.values() if r.consistency is not None]
    if not ok:
        raise DataError("hand-eye: every OpenCV method failed: " + "; ".join(f"{r.method}: {r.error}"
                                                                              for r in results.values()))
    best = min(ok, key=lambda r: r.consistency.corners_mm)  # type: ignore[union-attr]
    return HandEyeResult(best.method, best.T_tcp_camera, best.consistency, results, len(A))  # type: ignore[arg-type]


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error m, rotation error deg) of an estimate against the truth."""
    D = inverse(T_true) @ T_est
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), float(np.degrees(rotation_angle(D[:3, :3])))


__all__ = ["METHODS", "Consistency", "DegeneratePoseSetError", "HandEyeResult", "MethodResult",
           "board_consistency", "check_pose_set", "distinct_axes", "mean_pose", "pose_error",
           "relative_rotation_axes", "solve_hand_eye"]
