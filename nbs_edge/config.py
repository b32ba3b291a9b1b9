"""The runtime's configuration: pydantic models loaded from one TOML file.

Every budget, weight and schedule is a named field with a default, so no file is needed.
Unknown or mistyped keys are errors naming the dotted path and the closest valid key::

    camera.typ: unknown key; did you mean 'type'?

Secrets (arm credentials) are never stored here in clear: they come from the file or the
environment as ``SecretStr`` and print as ``**********``.
"""

from __future__ import annotations

import difflib
import os
import tomllib
from pathlib import Path
from typing import Any, Literal, TypeVar

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, field_validator

from nbs_edge.errors import ConfigError


class Section(BaseModel):
    """Base of every config section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


# --------------------------------------------------------------------------- devices


class CameraConfig(Section):
    type: str = Field("sim", description="backend: sim, mcap_replay, oakd, realsense")
    id: str = Field("camera0", description="device id used in provenance and topic names")
    serial: str | None = Field(None, description="select a physical device by serial number")
    width: int = Field(160, gt=0, description="colour/depth output width (px)")
    height: int = Field(120, gt=0, description="colour/depth output height (px)")
    fps: float = Field(30.0, gt=0, description="stream rate (Hz)")
    replay_file: str | None = Field(None, description="MCAP file for the mcap_replay backend")
    calibration_file: str | None = Field(None, description="calibration JSON (device-less testing)")
    options: dict[str, Any] = Field(default_factory=dict, description="backend-specific options")


class TactileConfig(Section):
    type: str = Field("none", description="backend: none, sim, densetact, mcap_replay")
    id: str = Field("tactile0", description="device id")
    device_path: str | None = Field(None, description="stable V4L2 path, e.g. /dev/v4l/by-id/...")
    calibration_file: str | None = Field(None, description="per-sensor DenseTact calibration JSON")
    fps: float = Field(30.0, gt=0, description="DenseTact capture rate (Hz); file sources are paced at it")
    allow_index_path: bool = Field(False, description="accept /dev/videoN paths (they change between boots)")
    replay_file: str | None = None
    options: dict[str, Any] = Field(default_factory=dict)


class WorkspaceBox(Section):
    min_xyz: tuple[float, float, float] = Field((-0.9, -0.9, 0.0), description="base-frame lower corner (m)")
    max_xyz: tuple[float, float, float] = Field((0.9, 0.9, 1.2), description="base-frame upper corner (m)")


class ArmConfig(Section):
    type: str = Field("sim", description="backend: sim, kortex, mcap_replay")
    id: str = Field("arm0", description="device id")
    host: str = Field("127.0.0.1", description="Kortex controller address")
    port: int = Field(10000, gt=0, lt=65536, description="Kortex TCP port (UDP cyclic is port + 1)")
    username: SecretStr | None = Field(None, description="Kortex user; else taken from username_env")
    password: SecretStr | None = Field(None, description="Kortex password; else taken from password_env")
    username_env: str = Field("NBS_KORTEX_USERNAME", description="environment variable holding the user")
    password_env: str = Field("NBS_KORTEX_PASSWORD", description="environment variable holding the password")
    max_joint_speed_rad_s: float = Field(0.8, gt=0, description="refuse joint moves faster than this")
    max_cartesian_speed_m_s: float = Field(0.25, gt=0, description="refuse Cartesian moves faster than this")
    max_cartesian_accel_m_s2: float = Field(1.0, gt=0, description="refuse Cartesian accelerations above this")
    workspace: WorkspaceBox = Field(default_factory=WorkspaceBox)
    move_timeout_s: float = Field(30.0, gt=0, description="a move that has not ended by then is stopped")
    request_timeout_s: float = Field(10.0, gt=0, description="Kortex RPC timeout")
    keepalive_period_s: float = Field(0.15, gt=0, description="KeepAlive cadence")
    cyclic_rate_hz: float = Field(100.0, gt=0, description="BaseCyclic feedback rate over UDP")
    replay_file: str | None = None
    replay_pose_tolerance_m: float = Field(0.02, gt=0, description="replay arm: max distance to a recorded pose")
    options: dict[str, Any] = Field(default_factory=dict)

    def credentials(self) -> tuple[str, str]:
        """(user, password) from config or the environment; ConfigError if neither has them."""
        user = self.username.get_secret_value() if self.username else os.environ.get(self.username_env)
        pw = self.password.get_secret_value() if self.password else os.environ.get(self.password_env)
        if not user or not pw:
            raise ConfigError(
                f"arm: Kortex credentials missing; set arm.username/arm.password or ${self.username_env}/${self.password_env}"
            )
        return user, pw


class SafetyConfig(Section):
    type: str = Field("none", description="backend: none, serial, sim")
    id: str = Field("safety0")
    port: str | None = Field(None, description="serial port URL (pyserial), e.g. /dev/ttyACM0 or loop://")
    baudrate: int = Field(115200, gt=0)
    heartbeat_period_s: float = Field(0.1, gt=0, description="heartbeat sent to the box every this often")
    heartbeat_timeout_s: float = Field(0.5, gt=0, description="no heartbeat back for this long counts as e-stop")


class HandEyeConfig(Section):
    T_tcp_camera: list[list[float]] = Field(
        default_factory=lambda: [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.05639], [0.0, 0.0, 1.0, -0.00305],
                                 [0.0, 0.0, 0.0, 1.0]],
        description="camera pose in the end_effector_link frame (GEN3.md colour module); replace by calibration",
    )

    @field_validator("T_tcp_camera")
    @classmethod
    def _is_rigid(cls, v: list[list[float]]) -> list[list[float]]:
        import numpy as np

        T = np.asarray(v, dtype=float)
        if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError("must be a 4x4 rigid transform with last row 0 0 0 1")
        if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
            raise ValueError("rotation block is not orthonormal")
        return v


# --------------------------------------------------------------------------- scene and sims


class SceneConfig(Section):
    name: str = Field("bunny", description="built-in sim scene: bunny, table, mirror-like, procedural")
    seed: int = Field(0, description="scene and sensor-noise seed")
    object_center: tuple[float, float, float] = Field((0.5, 0.0, 0.06), description="object centre, base frame (m)")


class SimSensorConfig(Section):
    depth_noise_base_m: float = Field(0.001, ge=0, description="depth noise std at 0 m")
    depth_noise_quadratic: float = Field(0.004, ge=0, description="std grows by this * z^2 (m per m^2)")
    depth_edge_hole_m: float = Field(0.03, ge=0, description="holes where depth jumps more than this")
    grazing_angle_deg: float = Field(80.0, gt=0, le=90, description="holes where incidence exceeds this")
    color_noise_std: float = Field(2.0, ge=0, description="colour noise std (0-255 units)")
    exposure_jitter: float = Field(0.03, ge=0, description="relative exposure change per frame")
    pose_noise_trans_m: float = Field(0.003, ge=0, description="reported camera pose translation error std")
    pose_noise_rot_deg: float = Field(0.3, ge=0, description="reported camera pose rotation error std")
    depth_quantization_m: float = Field(0.001, ge=0, description="depth is rounded to multiples of this (0 = off)")
    depth_min_m: float = Field(0.1, ge=0, description="no depth closer than this")
    depth_max_m: float = Field(6.0, gt=0, description="no depth farther than this")
    specular_depth: Literal["mirror", "hole", "true"] = Field(
        "mirror", description="depth on specular objects: mirror image (wrong), hole, or the true surface")


class SimMonoDepthConfig(Section):
    scale_std: float = Field(0.12, ge=0, description="per-segment depth scale error s_i ~ 1 + N(0, std)")
    shift_std_m: float = Field(0.04, ge=0, description="per-segment depth shift error t_i ~ N(0, std) (m)")
    blur_sigma_px: float = Field(1.0, ge=0, description="Gaussian blur of the inverse depth (px)")
    noise_std: float = Field(0.002, ge=0, description="relative multiplicative noise on the inverse depth")
    far_m: float = Field(10.0, gt=0, description="depth assumed where nothing is hit")


class SimMaskConfig(Section):
    over_segmentation_rate: float = Field(0.1, ge=0, le=1, description="P(an instance is split in two)")
    under_segmentation_rate: float = Field(0.1, ge=0, le=1, description="P(a touching pair of instances is merged)")
    spurious_per_view: float = Field(0.5, ge=0, description="mean number of spurious masks per view (Poisson)")
    ragged_edge_px: float = Field(1.0, ge=0, description="amplitude of the boundary jitter (px)")
    min_area_px: int = Field(30, ge=1, description="instances smaller than this get no mask")


class SimTactileConfig(Section):
    gel_radius_m: float = Field(0.015, gt=0, description="radius of the hemispherical gel")
    image_size_px: int = Field(96, gt=8, description="square fisheye image side")
    fov_deg: float = Field(180.0, gt=0, le=200, description="fisheye field of view across the image")
    max_compression: float = Field(0.8, gt=0, le=1, description="the gel cannot be squeezed below (1 - this) R")
    elasticity_px: float = Field(1.5, ge=0, description="Gaussian smoothing of the gel deformation (px)")
    fps: float = Field(30.0, gt=0, description="stream rate (Hz)")
    T_tcp_sensor: list[list[float]] = Field(
        default_factory=lambda: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.03],
                                 [0.0, 0.0, 0.0, 1.0]],
        description="gel centre pose in the end_effector_link frame (z = the gel's axis)")


class SimConfig(Section):
    sensor: SimSensorConfig = Field(default_factory=SimSensorConfig)
    mono: SimMonoDepthConfig = Field(default_factory=SimMonoDepthConfig)
    masks: SimMaskConfig = Field(default_factory=SimMaskConfig)
    tactile: SimTactileConfig = Field(default_factory=SimTactileConfig)
    realtime_moves: bool = Field(True, description="sim arm moves take the time the Gen3 would need")
    move_speed_scale: float = Field(1.0, gt=0, description="speed-up factor for sim moves")
    camera_fov_deg: float = Field(60.0, gt=0, lt=180, description="sim camera horizontal field of view")
    state_rate_hz: float = Field(50.0, gt=0, description="sim arm state publication rate")


# --------------------------------------------------------------------------- splatting and training


class DensifyConfig(Section):
    enabled: bool = True
    warmup_steps: int = Field(500, ge=0)
    every: int = Field(100, gt=0)
    grad_threshold: float = Field(2e-4, gt=0, description="mean 2D mean-gradient norm to densify")
    size_threshold: float = Field(0.01, gt=0, description="scene-relative size splitting vs cloning")
    cull_alpha: float = Field(0.1, ge=0, le=1, description="remove Gaussians with opacity below")
    cull_scale: float = Field(0.5, gt=0, description="remove Gaussians larger than this scene fraction")
    reset_every: int = Field(30, gt=0, description="opacity reset every this many refinements")
    stop_split_step: int = Field(15000, ge=0)
    max_gaussians: int = Field(200_000, gt=0, description="hard cap on the model size")


class LossConfig(Section):
    rgb_l1: float = Field(0.8, ge=0)
    ssim: float = Field(0.2, ge=0)
    depth_mode: Literal["none", "mse", "l1", "pearson"] = "pearson"
    depth_weight: float = Field(0.1, ge=0)
    depth_tv: float = Field(0.0, ge=0)
    scale_reg: float = Field(0.1, ge=0)
    scale_reg_ratio: float = Field(2.5, gt=1)
    scale_reg_every: int = Field(10, gt=0)
    normal: float = Field(0.1, ge=0)
    flatten: float = Field(0.0, ge=0)
    mask_bce: float = Field(0.1, ge=0)


class LearningRates(Section):
    means: float = Field(1.6e-4, gt=0, description="initial, scaled by scene extent")
    means_final: float = Field(1.6e-6, gt=0)
    colors_dc: float = Field(2.5e-3, gt=0)
    colors_rest: float = Field(1.25e-4, gt=0)
    opacities: float = Field(0.05, gt=0)
    scales: float = Field(5e-3, gt=0)
    quats: float = Field(1e-3, gt=0)
    extras: float = Field(2.5e-3, gt=0, description="object-mask logit channel")
    camera: float = Field(1e-4, gt=0)


class CameraOptConfig(Section):
    enabled: bool = True
    l2: float = Field(1e-3, ge=0, description="L2 penalty on the per-view correction")


class SplatConfig(Section):
    backend: Literal["auto", "kernel", "reference", "gsplat"] = "auto"
    sh_degree: int = Field(3, ge=0, le=3)
    sh_increase_every: int = Field(1000, gt=0)
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    random_background: bool = False
    torch_threads: int = Field(1, gt=0, description="torch intra-op threads (small ops: 1 is fastest on 2 cores)")
    raster_threads: int = Field(2, gt=0, description="OpenMP threads of the CPU splat kernel")
    lpips_weights: str | None = Field(None, description="local TorchScript LPIPS file; None = LPIPS skipped")


class TrainConfig(Section):
    steps: int = Field(3000, gt=0)
    lr: LearningRates = Field(default_factory=LearningRates)
    losses: LossConfig = Field(default_factory=LossConfig)
    densify: DensifyConfig = Field(default_factory=DensifyConfig)
    camera_opt: CameraOptConfig = Field(default_factory=CameraOptConfig)
    checkpoint_every: int = Field(500, gt=0)


# --------------------------------------------------------------------------- priors


class MonoDepthConfig(Section):
    type: Literal["fallback", "onnx", "sim"] = "sim"
    model_path: str | None = None
    input_size: tuple[int, int] = Field((518, 518), description="model input (width, height)")
    mean: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std: tuple[float, float, float] = (0.229, 0.224, 0.225)
    output_kind: Literal["relative_inverse", "metric"] = "relative_inverse"
    providers: list[str] = Field(default_factory=lambda: ["CPUExecutionProvider"])
    output_name: str | None = Field(None, description="model output holding depth (default: the first)")
    resize: Literal["stretch", "letterbox"] = Field(
        "stretch", description="stretch to input_size (Depth Anything) or keep aspect and pad (Metric3D)")
    pad_value: tuple[float, float, float] = Field((0.485, 0.456, 0.406), description="letterbox fill, RGB 0-1")
    canonical_focal_px: float | None = Field(
        None, gt=0, description="metric models trained at one focal (Metric3D: 1000): depth *= fx_input / this")
    fallback_inpaint_radius_px: int = Field(5, gt=0, description="fallback: cv2.inpaint radius for holes")
    fallback_sigma_m: float = Field(0.02, gt=0, description="fallback: bilateral filter depth sigma (m)")
    fallback_sigma_px: float = Field(3.0, gt=0, description="fallback: bilateral filter spatial sigma (px)")


class MaskConfig(Section):
    type: Literal["fallback", "sam2", "sim"] = "sim"
    encoder_path: str | None = None
    decoder_path: str | None = None
    points_per_side: int = Field(64, gt=0)
    pred_iou_thresh: float = Field(0.95, ge=0, le=1)
    stability_score_thresh: float = Field(0.92, ge=0, le=1)
    nms_iou_thresh: float = Field(0.7, ge=0, le=1)
    providers: list[str] = Field(default_factory=lambda: ["CPUExecutionProvider"])
    points_per_batch: int = Field(64, gt=0, description="SAM2 prompts per decoder call")
    stability_offset: float = Field(1.0, gt=0, description="logit offset of the SAM stability score")
    min_area_px: int = Field(20, ge=0, description="drop masks smaller than this (px)")
    fallback_scale: float = Field(200.0, gt=0, description="fallback: felzenszwalb scale")
    fallback_sigma: float = Field(0.8, ge=0, description="fallback: felzenszwalb pre-smoothing")
    fallback_depth_jump: float = Field(0.05, ge=0, description="fallback: relative depth step that splits a segment (0 = off)")
    object_depth_margin_m: float = Field(0.03, ge=0, description="object mask: depth gate around the object")
    grabcut_iterations: int = Field(3, ge=0, description="object mask fallback: GrabCut iterations (0 = off)")


class AlignmentConfig(Section):
    min_valid_pixels: int = Field(50, gt=0)
    robust: Literal["none", "huber"] = "huber"
    huber_delta_m: float = Field(0.01, gt=0)
    specular_object: bool = Field(False, description="object takes the background fit (mirror-like)")
    irls_iterations: int = Field(30, gt=0, description="max IRLS iterations of the Huber fits")
    relabel_sigmas: float = Field(
        3.0, ge=0, description="a pixel whose aligned depth is off its sensor reading by more than this many "
        "sensor noise stds moves to the neighbouring mask whose fit explains the reading (0 = off)")
    relabel_radius_px: int = Field(2, ge=0, description="how far (px) a pixel may look for that mask")
    keep_sensor: bool = Field(True, description="where no mask's fit explains a corroborated sensor reading, "
                              "keep the reading (needs relabel_sigmas > 0)")
    sensor_noise_base_m: float = Field(0.002, ge=0, description="sensor depth noise std at 0 m (relabelling)")
    sensor_noise_quadratic: float = Field(0.004, ge=0, description="sensor noise std grows by this * z^2 (m per m^2)")


class LiftingConfig(Section):
    fraction: float = Field(0.001, gt=0, le=1, description="fraction of (upsampled) pixels kept")
    upsample: int = Field(2, ge=1)
    colors: Literal["random", "sampled"] = "random"
    knn: int = Field(3, gt=0)
    initial_opacity: float = Field(0.1, gt=0, lt=1)
    dedup_voxel_m: float = Field(0.002, ge=0)


class PriorsConfig(Section):
    mono_depth: MonoDepthConfig = Field(default_factory=MonoDepthConfig)
    masks: MaskConfig = Field(default_factory=MaskConfig)
    alignment: AlignmentConfig = Field(default_factory=AlignmentConfig)
    lifting: LiftingConfig = Field(default_factory=LiftingConfig)


# --------------------------------------------------------------------------- selection and planning


class FisherConfig(Section):
    strategy: Literal["random", "farthest", "fisher-rgb", "fisher-depth", "fisher-combined"] = "fisher-depth"
    rgb_weight: float | None = Field(None, ge=0, description="override the strategy preset's colour weight")
    depth_weight: float | None = Field(None, ge=0, description="override the strategy preset's depth weight")
    lambda_: float = Field(1e-6, gt=0, alias="lambda", description="prior added to H_train")
    variant: Literal["per_channel", "channel_sum"] = "per_channel"
    reduction: Literal["per_parameter", "per_gaussian"] = "per_parameter"
    hutchinson_probes: int = Field(8, gt=0)
    batch_k: int = Field(1, gt=0, description="views chosen per selection (greedy)")
    method: Literal["auto", "exact", "gram", "hutchinson"] = Field(
        "auto", description="Hessian method: auto = kernel Gram mode if built, Hutchinson on GPU, else exact torch")
    depth_target: Literal["normalized", "expected"] = Field(
        "normalized", description="depth whose Hessian is taken: D / alpha (what the trainer supervises) or D")

    model_config = ConfigDict(extra="forbid", validate_assignment=True, populate_by_name=True)


class PlanningConfig(Section):
    candidates: int = Field(10, gt=0, description="feasible candidate poses per selection")
    radius_min_m: float = Field(0.3, gt=0)
    radius_max_m: float = Field(0.5, gt=0)
    polar_max_deg: float = Field(60.0, ge=0, le=90, description="max angle from vertical")
    azimuth_min_deg: float = Field(-180.0)
    azimuth_max_deg: float = Field(180.0)
    table_height_m: float = Field(0.0, description="table top z in the base frame")
    clearance_m: float = Field(0.05, ge=0, description="min height of links above the table")
    ik_retries: int = Field(16, gt=0)
    ik_iterations: int = Field(60, gt=0)
    pos_tolerance_m: float = Field(1e-3, gt=0)
    rot_tolerance_rad: float = Field(0.5 * 3.141592653589793 / 180, gt=0)


class BudgetConfig(Section):
    capture_timeout_s: float = Field(2.0, gt=0)
    selection_budget_s: float = Field(5.0, gt=0, description="anytime selection returns the best so far")
    move_timeout_s: float = Field(30.0, gt=0)
    step_soft_budget_s: float = Field(0.5, gt=0, description="a training step slower than this is an overrun")
    acquisition_budget_s: float = Field(60.0, gt=0, description="selection + move + capture + priors + add")


class SupervisorConfig(Section):
    initial_views: int = Field(6, gt=0)
    select_every: int = Field(300, gt=0, description="training steps between selections")
    views_to_add: int = Field(4, ge=0)
    budgets: BudgetConfig = Field(default_factory=BudgetConfig)
    capture_retries: int = Field(2, ge=0)
    health_period_s: float = Field(1.0, gt=0)
    shutdown_timeout_s: float = Field(10.0, gt=0, description="bounded time for SIGTERM cleanup")
    heldout_views: int = Field(8, ge=0, description="twins only: held-out views for evaluation (never trained on)")
    out_dir: str = Field("runs", description="sessions are written under this folder")


class RecordingConfig(Section):
    color_format: Literal["png", "jpeg"] = "png"
    jpeg_quality: int = Field(90, ge=1, le=100)
    depth_encoding: Literal["16UC1", "32FC1"] = "16UC1"
    chunk_size_bytes: int = Field(1 << 20, gt=0, le=1 << 20, description="zstd chunks at most this large")
    flush_interval_s: float = Field(1.0, gt=0, le=1.0, description="flush at least this often")


# --------------------------------------------------------------------------- root


class NbsConfig(Section):
    """The whole runtime configuration."""

    camera: CameraConfig = Field(default_factory=CameraConfig)
    tactile: TactileConfig = Field(default_factory=TactileConfig)
    arm: ArmConfig = Field(default_factory=ArmConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    hand_eye: HandEyeConfig = Field(default_factory=HandEyeConfig)
    scene: SceneConfig = Field(default_factory=SceneConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    splat: SplatConfig = Field(default_factory=SplatConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    priors: PriorsConfig = Field(default_factory=PriorsConfig)
    fisher: FisherConfig = Field(default_factory=FisherConfig)
    planning: PlanningConfig = Field(default_factory=PlanningConfig)
    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)


# --------------------------------------------------------------------------- loading and errors


def _model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The section model that owns the key at ``loc`` (None when loc leaves the model tree)."""
    current: type[BaseModel] = model
    for part in loc:
        field = current.model_fields.get(str(part))
        if field is None:
            field = next((f for f in current.model_fields.values() if f.alias == part), None)
        ann = getattr(field, "annotation", None)
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        current = ann
    return current


def _format_error(err: dict[str, Any], root: type[BaseModel]) -> str:
    loc = tuple(err["loc"])
    path = ".".join(str(p) for p in loc)
    if err["type"] == "extra_forbidden":
        owner = _model_at(root, loc[:-1])
        keys = [f.alias or n for n, f in owner.model_fields.items()] if owner else []
        close = difflib.get_close_matches(str(loc[-1]), keys, n=1, cutoff=0.5)
        hint = f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(sorted(keys))}"
        return f"{path}: unknown key{hint}"
    return f"{path}: {err['msg']} (got {err.get('input')!r})"


SectionT = TypeVar("SectionT", bound=BaseModel)


def validate_options(model: type[SectionT], data: dict[str, Any], prefix: str, what: str) -> SectionT:
    """``model`` validated from ``data`` (e.g. a driver's ``camera.options``); ConfigError lists every
    problem as ``prefix.key: message`` under ``invalid <what>``."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        lines = [f"{prefix}.{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors()]
        raise ConfigError(f"invalid {what}\n  " + "\n  ".join(lines)) from None


def parse_config(data: dict[str, Any], source: str = "<config>") -> NbsConfig:
    """Validate a config dict; ConfigError lists every problem with its dotted path."""
    try:
        return NbsConfig.model_validate(data)
    except ValidationError as exc:
        lines = [_format_error(e, NbsConfig) for e in exc.errors()]
        raise ConfigError(f"{source}: invalid config\n  " + "\n  ".join(lines)) from None


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> NbsConfig:
    """Load the TOML file at ``path`` (defaults when None), then apply nested ``overrides``."""
    data: dict[str, Any] = {}
    source = "<defaults>"
    if path is not None:
        source = str(path)
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{source}: config file not found")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    if overrides:
        data = _deep_merge(data, overrides)
    return parse_config(data, source)


def _deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _drop_none(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple)):
        return [_drop_none(v) for v in obj]
    return obj


def config_to_toml(cfg: NbsConfig) -> str:
    """The effective config as TOML (secrets masked, unset optional values omitted)."""
    data = cfg.model_dump(mode="json", by_alias=True)
    return tomli_w.dumps(_drop_none(data))
