"""What a run shows in Foxglove's 3D panel and in the browser viewer: the splat, the candidate views
with their scores and the chosen one, the views trained on, the arm's TF tree and its URDF.

Glue between the model / kinematics and the pure encoders of :mod:`nbs_edge.recording.scene`.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch

from nbs_edge.config import NbsConfig
from nbs_edge.geometry import PinholeCamera
from nbs_edge.hal.readings import ArmState
from nbs_edge.recording import SessionWriter, topics
from nbs_edge.recording.scene import Frustum, encode_frusta, encode_point_cloud, score_color
from nbs_edge.recording.splat_viewer import SplatArrays, ViewerCamera
from nbs_edge.splat.model import Gaussians, sh_to_rgb
from nbs_edge.splat.views import TrainingView

if TYPE_CHECKING:
    from nbs_edge.planning.candidates import CandidatePose
    from nbs_edge.supervisor.acquisition import SelectionOutcome
    from nbs_edge.supervisor.state import RunState

MAX_CLOUD_POINTS = 200_000
INITIAL_COLOR = (0.20, 0.45, 0.95, 1.0)
CHOSEN_COLOR = (0.95, 0.15, 0.15, 1.0)
HELDOUT_COLOR = (0.55, 0.55, 0.55, 1.0)
Edge = tuple[str, str, np.ndarray]


# --------------------------------------------------------------------------- the splat


def splat_points(model: Gaussians, max_points: int = MAX_CLOUD_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(positions [N, 3] float32, rgba [N, 4] uint8): means, base colour (SH band 0) and opacity; the most
    opaque ``max_points`` when there are more."""
    with torch.no_grad():
        means = model.means.detach().float()
        rgb = sh_to_rgb(model.sh_coeffs[:, 0, :].detach().float()).clamp(0, 1)
        alpha = model.opacities.detach().float().clamp(0, 1)
        if means.shape[0] > max_points:
            keep = torch.topk(alpha, max_points).indices
            means, rgb, alpha = means[keep], rgb[keep], alpha[keep]
        rgba = torch.cat([rgb, alpha[:, None]], dim=1)
        return means.numpy().astype(np.float32), (rgba * 255.0 + 0.5).to(torch.uint8).numpy()


def splat_arrays(model: Gaussians) -> SplatArrays:
    """The Gaussians as the browser viewer takes them: centres, covariances R S^2 R^T, base colour, opacity."""
    with torch.no_grad():
        q = model.quats.detach().double()  # [N, 4] w x y z
        w, x, y, z = q.unbind(-1)
        R = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                         2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                         2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)
        s2 = model.scales.detach().double() ** 2
        cov = (R * s2[:, None, :]) @ R.transpose(1, 2)
        rgb = sh_to_rgb(model.sh_coeffs[:, 0, :].detach().float()).clamp(0, 1)
        return SplatArrays(model.means.detach().float().numpy(), cov.float().numpy(), rgb.numpy(),
                           model.opacities.detach().float().clamp(0, 1).numpy()[:, None])


def publish_splat(writer: SessionWriter, model: Gaussians, t_ns: int | None = None) -> None:
    """The Gaussians as ``/splat`` (foxglove.PointCloud in the base frame)."""
    import time

    t = time.monotonic_ns() if t_ns is None else t_ns
    points, rgba = splat_points(model)
    writer.write_message(topics.SPLAT, "foxglove.PointCloud", encode_point_cloud(points, rgba, topics.BASE_FRAME, t), t)


# --------------------------------------------------------------------------- views and selection rounds


def pinhole(camera: PinholeCamera) -> tuple[float, float, float, float, int, int]:
    return (camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height)


@dataclass(frozen=True)
class RoundRecord:
    """One selection round as the report draws it: every candidate's score and the one taken."""

    round: int
    strategy: str
    scores: list[float]  # per candidate, NaN where not scored
    chosen: int  # index into scores of the candidate taken (a fallback may take another than the best)
    view_name: str
    candidate_positions: list[list[float]] = field(default_factory=list)


def publish_round(run: RunState, rounds: list[RoundRecord], k: int, outcome: SelectionOutcome,
                  taken: CandidatePose, view: TrainingView) -> None:
    """Record selection round ``k`` (its candidates' frusta coloured by score, the one taken in red,
    scores as labels) on ``/selection/scene`` and keep it in ``rounds`` for the report."""
    sel, cands = outcome.selection, outcome.candidates
    chosen = next(i for i, c in enumerate(cands) if c is taken)
    finite = [s for s in sel.scores if math.isfinite(s)]
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    cam = pinhole(run.rig.camera.intrinsics)
    frusta = []
    for i, c in enumerate(cands):
        score = sel.scores[i] if i < len(sel.scores) else math.nan
        label = "-" if not math.isfinite(score) else f"{score:.3g}"
        if i == chosen:
            frusta.append(Frustum(f"round{k}/chosen", c.T_base_camera, cam, CHOSEN_COLOR, f"chosen {label}", 5.0))
        else:
            frusta.append(Frustum(f"round{k}/cand{i}", c.T_base_camera, cam, score_color(score, lo, hi), label))
    if run.writer is not None:
        run.writer.write_message(topics.SELECTION_SCENE, "foxglove.SceneUpdate",
                                 encode_frusta(frusta, topics.BASE_FRAME, _now()))
    rounds.append(RoundRecord(k, sel.strategy, list(sel.scores), chosen, view.name,
                              [c.T_base_camera[:3, 3].tolist() for c in cands]))


def view_frusta(views: Sequence[TrainingView], heldout: Sequence[TrainingView] = ()) -> list[Frustum]:
    """Frusta of the views trained on (initial blue, chosen red) and of the held-out views (grey)."""
    out = []
    for v in views:
        color = INITIAL_COLOR if v.name.startswith("init") else CHOSEN_COLOR
        out.append(Frustum(f"view/{v.name}", v.T_world_camera, pinhole(v.camera), color, v.name))
    out += [Frustum(f"heldout/{v.name}", v.T_world_camera, pinhole(v.camera), HELDOUT_COLOR, "", 1.0) for v in heldout]
    return out


def viewer_cameras(views: Sequence[TrainingView], heldout: Sequence[TrainingView] = ()) -> list[ViewerCamera]:
    """The views (with their image as thumbnail) as the browser viewer shows them, coloured as :func:`view_frusta`."""
    out = []
    for v, color in [(v, INITIAL_COLOR if v.name.startswith("init") else CHOSEN_COLOR) for v in views] + \
            [(v, HELDOUT_COLOR) for v in heldout]:
        img = (v.image.detach().clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8) if v.image is not None else None
        out.append(ViewerCamera(v.name, v.T_world_camera, v.camera.width, v.camera.height, v.camera.fy,
                                tuple(int(255 * c) for c in color[:3]), img))
    return out


def publish_views(writer: SessionWriter, views: Sequence[TrainingView], t_ns: int | None = None) -> None:
    """The views trained on so far as frusta on ``/views/scene``."""
    t = _now() if t_ns is None else t_ns
    writer.write_message(topics.VIEWS_SCENE, "foxglove.SceneUpdate", encode_frusta(view_frusta(views),
                                                                                   topics.BASE_FRAME, t), t)


def _now() -> int:
    import time

    return time.monotonic_ns()


# --------------------------------------------------------------------------- the arm: TF tree and URDF


def _urdf_joints(urdf: str) -> list[tuple[str, str, np.ndarray, str]]:
    """(parent link, child link, origin xyz, joint type) of every joint, in file order."""
    out = []
    for j in ET.fromstring(urdf).iter("joint"):
        origin = j.find("origin")
        xyz = np.array([float(x) for x in origin.get("xyz", "0 0 0").split()]) if origin is not None else np.zeros(3)
        out.append((j.find("parent").get("link"), j.find("child").get("link"), xyz, j.get("type", "fixed")))
    return out


def arm_tree(cfg: NbsConfig):  # noqa: ANN201 - recording.writer.ArmTree
    """The writer's ``arm_tree``: from an arm state, the edges ``base`` -> ``base_link`` (the arm stands
    at the base frame's origin) -> every Gen3 link (FK of the measured joints) -> ``<arm>/tcp`` (so the
    tree reproduces the measured TCP pose) -> the camera (hand-eye) and the tactile sensor. A state that
    is not a 7-joint Gen3 gets ``base`` -> ``<arm>/tcp`` only."""
    from nbs_edge.planning.kinematics import EE_LINK, Gen3Kinematics, gen3_urdf

    kin = Gen3Kinematics(cfg.planning)
    joints = _urdf_joints(gen3_urdf())
    tcp = topics.tcp_frame(cfg.arm.id)
    mounts: list[Edge] = [(tcp, topics.frame_id(cfg.camera.id), np.asarray(cfg.hand_eye.T_tcp_camera, dtype=float))]
    if cfg.tactile.type != "none":
        mounts.append((tcp, topics.frame_id(cfg.tactile.id), np.asarray(cfg.hand_eye.T_tcp_tactile, dtype=float)))

    def edges(state: ArmState) -> list[Edge]:
        q = np.asarray(state.joint_positions, dtype=np.float64)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return [(topics.BASE_FRAME, tcp, state.T_base_tcp), *mounts]
        frames = {name: T[0] for name, T in kin.link_frames(q).items()}
        out: list[Edge] = [(topics.BASE_FRAME, "base_link", np.eye(4))]
        for parent, child, _, _ in joints:
            if parent in frames and child in frames:
                out.append((parent, child, np.linalg.inv(frames[parent]) @ frames[child]))
        out.append((EE_LINK, tcp, np.linalg.inv(frames[EE_LINK]) @ state.T_base_tcp))
        return out + mounts

    return edges


def _rotation_to_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    pitch = math.asin(-max(-1.0, min(1.0, R[2, 0])))
    if abs(math.cos(pitch)) < 1e-9:
        return math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def _z_to(d: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the unit vector d (Rodrigues)."""
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, d), float(np.dot(z, d))
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def display_urdf(urdf: str, radius: float = 0.035) -> str:
    """The kinematic URDF with a cylinder per segment (link origin -> next joint origin) as each link's
    visual, so Foxglove's URDF layer draws the arm; the kinematics are unchanged."""
    root = ET.fromstring(urdf)
    links = {link.get("name"): link for link in root.iter("link")}
    for parent, _, xyz, _ in _urdf_joints(urdf):
        length = float(np.linalg.norm(xyz))
        if length < 1e-6 or parent not in links:
            continue
        r, p, y = _rotation_to_rpy(_z_to(xyz / length))
        visual = ET.SubElement(links[parent], "visual")
        ET.SubElement(visual, "origin", xyz=" ".join(f"{v / 2:.6f}" for v in xyz), rpy=f"{r:.6f} {p:.6f} {y:.6f}")
        geom = ET.SubElement(visual, "geometry")
        ET.SubElement(geom, "cylinder", radius=f"{radius}", length=f"{length:.6f}")
        mat = ET.SubElement(visual, "material", name="gen3_grey")
        ET.SubElement(mat, "color", rgba="0.6 0.6 0.65 1")
    return ET.tostring(root, encoding="unicode")


def publish_robot(writer: SessionWriter) -> str:
    """Attach the Gen3 URDF (with display geometry) to the recording and send it on ``/robot_description``
    (JSON ``{"data": ...}`` like std_msgs/String: Foxglove's URDF layer reads it from a topic)."""
    from nbs_edge.planning.kinematics import gen3_urdf

    urdf = display_urdf(gen3_urdf())
    writer.write_attachment("gen3.urdf", "application/xml", urdf.encode())
    writer.write_json(topics.ROBOT_DESCRIPTION, {"data": urdf}, schema_name="std_msgs/String",
                      schema={"type": "object", "title": "std_msgs/String", "properties": {"data": {"type": "string"}}})
    return urdf


__all__ = ["RoundRecord", "arm_tree", "display_urdf", "publish_robot", "publish_round", "publish_splat",
           "publish_views", "splat_arrays", "splat_points", "view_frusta", "viewer_cameras"]
