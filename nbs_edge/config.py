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
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)

from nbs_edge.errors import ConfigError


class Section(BaseModel):
    """Base of every config section: unknown keys are errors, assignments are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class NoOptions(Section):
    """``<section>.options`` of a backend that takes none (any key is an error)."""


# --------------------------------------------------------------------------- devices


class CameraConfig(Section):
    type: str = Field("sim", description="backend: sim, mcap_replay, oakd, realsense")
    id: str = Field("camera0", description="device id used in provenance and topic names")
    serial: str | None = Field(None, description="select a physical device by serial number")
    width: int = Field(160, gt=0, le=8192, description="colour/depth output width (px, 1-8192)")
    height: int = Field(120, gt=0, le=8192, description="colour/depth output height (px, 1-8192)")
    fps: float = Field(30.0, gt=0, le=1000, description="stream rate (Hz, at most 1000)")
    replay_file: str | None = Field(None, description="MCAP file for the mcap_replay backend")
    calibration_file: str | None = Field(None, description="calibration JSON (device-less testing)")
    options: dict[str, Any] = Field(default_factory=dict, description="backend options (validated by the "
                                    "backend's options model when the config is loaded)")
    intrinsics_file: str | None = Field(
        None, description="intrinsics JSON from `nbs-edge calibrate intrinsics`; preferred over the factory "
        "calibration, refused when written for another camera serial")
    depth_noise_base_m: float = Field(0.002, ge=0, le=1, description="the camera's depth noise std at 0 m (m, <= 1); "
                                      "the priors' alignment judges sensor readings by sigma(z) = base + quadratic z^2")
    depth_noise_quadratic: float = Field(0.004, ge=0, le=1, description="growth of the depth noise std with z^2 "
                                         "(1/m, <= 1; stereo: sigma_d / (f b), e.g. 0.1 px / (450 px * 0.075 m))")
    use_depth: bool = Field(True, description="use the depth stream; False: no sensor depth reaches the priors "
                            "(alignment has no metric scale; only depth_mode 'pearson' or 'none' apply)")
    depth_reliable: bool = Field(
        True, description="the sensor's metric depth can be trusted here; False (a sensor whose metric depth "
        "disagrees with the priors, a specular scene): metric depth losses fall back to 'pearson' and the "
        "free-space regulariser turns off, with an event")


class TactileConfig(Section):
    type: str = Field("none", description="backend: none, sim, densetact, mcap_replay")
    id: str = Field("tactile0", description="device id")
    device_path: str | None = Field(None, description="stable V4L2 path, e.g. /dev/v4l/by-id/...")
    calibration_file: str | None = Field(None, description="per-sensor DenseTact calibration JSON")
    fps: float = Field(30.0, gt=0, le=1000, description="DenseTact rate (Hz, <= 1000); file sources are paced at it")
    allow_index_path: bool = Field(False, description="accept /dev/videoN paths (they change between boots)")
    replay_file: str | None = None
    options: dict[str, Any] = Field(default_factory=dict, description="backend options")
    depth_model_path: str | None = Field(
        None, description="DenseTact depth network (ONNX): gel image [1, 3, H, W] (+ the no-contact reference) -> "
        "radial depth [1, 1, H, W]; required for a real sensor, a twin simulates it")
    depth_model_output_scale: float = Field(1.0, gt=0, description="metres per unit of the model output (mm: 0.001)")
    depth_model_providers: list[str] = Field(default_factory=lambda: ["CPUExecutionProvider"])


class WorkspaceBox(Section):
    min_xyz: tuple[float, float, float] = Field((-0.9, -0.9, 0.0), description="base-frame lower corner (m)")
    max_xyz: tuple[float, float, float] = Field((0.9, 0.9, 1.2), description="base-frame upper corner (m)")


class ArmConfig(Section):
    type: str = Field("sim", description="backend: sim, kortex, kortex_twin, mcap_replay")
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
    request_timeout_s: float = Field(10.0, gt=0, description="Kortex RPC timeout")
    keepalive_period_s: float = Field(0.15, gt=0, description="KeepAlive cadence")
    cyclic_rate_hz: float = Field(100.0, gt=0, le=1000, description="BaseCyclic feedback rate, UDP (Hz, <= 1000)")
    replay_file: str | None = None
    replay_pose_tolerance_m: float = Field(0.02, gt=0, description="replay arm: max distance to a recorded pose")
    options: dict[str, Any] = Field(default_factory=dict, description="backend options")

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
    options: dict[str, Any] = Field(default_factory=dict, description="backend options")


def _check_rigid(v: list[list[float]] | None) -> list[list[float]] | None:
    import numpy as np

    if v is None:
        return v
    T = np.asarray(v, dtype=float)
    if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError("must be a 4x4 rigid transform with last row 0 0 0 1")
    if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
        raise ValueError("rotation block is not orthonormal")
    return v


class HandEyeConfig(Section):
    T_tcp_camera: list[list[float]] = Field(
        default_factory=lambda: [[-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.05639], [0.0, 0.0, 1.0, -0.00305],
                                 [0.0, 0.0, 0.0, 1.0]],
        description="camera pose in the end_effector_link frame (GEN3.md colour module); replace by calibration",
    )
    calibration_file: str | None = Field(
        None, description="hand-eye JSON from `nbs-edge calibrate hand-eye`: its T_tcp_camera (and T_tcp_tactile) "
        "replace the values here; give one or the other")
    T_tcp_tactile: list[list[float]] = Field(
        default_factory=lambda: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.03],
                                 [0.0, 0.0, 0.0, 1.0]],
        description="tactile tool frame (gel hemisphere centre, z = gel axis, the fisheye's optical frame) in the "
                    "end_effector_link frame (from the hand-eye file, or the CAD transform)",
    )

    @field_validator("T_tcp_camera", "T_tcp_tactile")
    @classmethod
    def _is_rigid(cls, v: list[list[float]]) -> list[list[float]]:
        return _check_rigid(v)  # type: ignore[return-value]

    @model_validator(mode="before")
    @classmethod
    def _from_calibration_file(cls, data: Any) -> Any:
        """Transforms named by ``calibration_file`` are read at load time (errors name the file)."""
        if not isinstance(data, dict) or not data.get("calibration_file"):
            return data
        from nbs_edge.calibration.files import read_hand_eye
        from nbs_edge.errors import DataError

        try:
            found = read_hand_eye(data["calibration_file"])
        except DataError as exc:
            raise ValueError(str(exc)) from None
        import numpy as np

        differ = sorted(k for k, T in found.items() if data.get(k) is not None
                        and not np.allclose(np.asarray(data[k], dtype=float), T, atol=1e-9))
        if differ:
            raise ValueError(f"{', '.join(differ)} given here differs from calibration_file "
                             f"{data['calibration_file']}; give one or the other")
        return {**data, **{k: T.tolist() for k, T in found.items()}}

    @field_validator("T_tcp_tactile")
    @classmethod
    def _tactile_is_rigid(cls, v: list[list[float]]) -> list[list[float]]:
        return cls._is_rigid(v)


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
    # depth model v2 (sims/sensor_stereo.py): an active stereo camera; v1 = the quadratic law above
    model: Literal["v1", "v2"] = Field("v2", description="depth error model: v1 (z^2 noise, edge holes) or "
                                       "v2 (stereo: correlated noise, flying pixels, dropout, per-frame bias)")
    stereo_baseline_m: float = Field(0.050, gt=0, description="v2: stereo baseline (D435 50 mm, OAK-D 75 mm)")
    stereo_focal_px: float = Field(430.0, gt=0, description="v2: focal of the native depth image (D435 848x480 "
                                   "~430 px, OAK-D 1280x800 ~800 px), not of the sim image")
    disparity_noise_px: float = Field(0.15, ge=0, description="v2: disparity noise std sigma_d (px); "
                                      "sigma_z = z^2 sigma_d / (f b)")
    noise_correlation_px: float = Field(1.5, ge=0, description="v2: Gaussian correlation length of the "
                                        "correlated part of the depth noise (sim px)")
    noise_correlated_fraction: float = Field(0.5, ge=0, le=1, description="v2: share of the noise variance "
                                             "that is spatially correlated")
    edge_jump_m: float = Field(0.02, gt=0, description="v2: a depth step larger than this is a depth edge")
    edge_band_px: int = Field(1, ge=0, description="v2: edge pixels plus this many px around them are mixed")
    flying_pixel_fraction: float = Field(0.5, ge=0, le=1, description="v2: mixed edge pixels reported at a "
                                         "depth between foreground and background (the rest are holes)")
    dropout_dark_luminance: float = Field(0.08, ge=0, le=1, description="v2: darker surfaces start to drop out")
    dropout_dark: float = Field(0.7, ge=0, le=1, description="v2: dropout probability on black")
    dropout_grazing_start_deg: float = Field(60.0, gt=0, le=90, description="v2: dropout grows from this "
                                             "incidence (deg, <= 90) to certain at grazing_angle_deg")
    dropout_specular: float = Field(0.5, ge=0, le=1, description="v2: dropout probability on specular surfaces")
    dropout_blob_px: float = Field(1.5, ge=0, description="v2: dropout comes in blobs of about this size (px)")
    frame_bias_scale_std: float = Field(0.002, ge=0, description="v2: per-frame depth scale error std")
    frame_bias_offset_m: float = Field(0.001, ge=0, description="v2: per-frame depth offset std (m)")


class SimMonoDepthConfig(Section):
    scale_std: float = Field(0.12, ge=0, description="per-segment depth scale error s_i ~ 1 + N(0, std)")
    shift_std_m: float = Field(0.04, ge=0, description="per-segment depth shift error t_i ~ N(0, std) (m)")
    blur_sigma_px: float = Field(1.0, ge=0, description="Gaussian blur of the inverse depth (px)")
    noise_std: float = Field(0.002, ge=0, description="relative multiplicative noise on the inverse depth")
    far_m: float = Field(10.0, gt=0, description="depth assumed where nothing is hit")
    model: Literal["v1", "v2"] = Field("v2", description="v1: one affine map per segment; v2: adds smooth "
                                       "warps inside segments, depth-edge bleeding, per-view drift")
    warp_std: float = Field(0.05, ge=0, description="v2: relative amplitude of the smooth per-segment scale warp")
    warp_length: float = Field(0.35, gt=0, description="v2: warp correlation length, fraction of the image width")
    edge_bleed_px: float = Field(2.0, ge=0, description="v2: inverse depth blends across depth edges over this")
    edge_jump: float = Field(0.1, gt=0, description="v2: relative depth step that counts as a depth edge")
    disparity_shift_std: float = Field(0.04, ge=0, description="v2: per-view shift of the inverse depth, "
                                       "relative to its median (affine-in-disparity error)")
    view_scale_std: float = Field(0.1, ge=0, description="v2: per-view log-scale drift of the depth")


class SimMaskConfig(Section):
    over_segmentation_rate: float = Field(0.1, ge=0, le=1, description="P(an instance is split in two)")
    under_segmentation_rate: float = Field(0.1, ge=0, le=1, description="P(a touching pair of instances is merged)")
    spurious_per_view: float = Field(0.5, ge=0, description="mean number of spurious masks per view (Poisson)")
    ragged_edge_px: float = Field(1.0, ge=0, description="amplitude of the boundary jitter (px)")
    min_area_px: int = Field(30, ge=1, description="instances smaller than this get no mask")
    model: Literal["v1", "v2"] = Field("v2", description="v2 adds object-mask tracking failures")
    track_failure_rate: float = Field(0.08, ge=0, le=1, description="v2: P(the propagated object mask fails "
                                      "in a view): lost, leaking into a neighbour, or cut in part")


class SimTactileConfig(Section):
    gel_radius_m: float = Field(0.015, gt=0, description="radius of the hemispherical gel")
    image_size_px: int = Field(96, gt=8, le=2048, description="square fisheye image side (px, 9-2048)")
    fov_deg: float = Field(180.0, gt=0, le=200, description="fisheye field of view across the image")
    max_compression: float = Field(0.8, gt=0, le=1, description="the gel cannot be squeezed below (1 - this) R")
    elasticity_px: float = Field(1.5, ge=0, description="Gaussian smoothing of the gel deformation (px)")
    fps: float = Field(30.0, gt=0, le=1000, description="stream rate (Hz, at most 1000)")
    T_tcp_sensor: list[list[float]] = Field(
        default_factory=lambda: [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.03],
                                 [0.0, 0.0, 0.0, 1.0]],
        description="gel centre pose in the end_effector_link frame (z = the gel's axis)")
    depth_noise_m: float = Field(1e-4, ge=0, description="simulated depth network: radial depth noise std (m)")
    depth_blur_px: float = Field(1.0, ge=0, description="simulated depth network: Gaussian blur of its output (px)")
    depth_edge_bias_m: float = Field(
        3e-4, description="simulated depth network: radial depth bias at the gel edge (90 deg off axis), growing "
        "with the square of the angle from the axis (m)")


class SimBoardConfig(Section):
    """The ChArUco board of the ``calib`` scene (same keys as ``board.toml``) and where it lies."""

    squares_x: int = Field(7, ge=2)
    squares_y: int = Field(5, ge=2)
    square_m: float = Field(0.04, gt=0, description="chessboard square side (m)")
    marker_m: float = Field(0.03, gt=0, description="ArUco marker side (m)")
    dictionary: str = Field("DICT_5X5_100", description="OpenCV ArUco dictionary name")
    center_xy: tuple[float, float] | None = Field(None, description="board centre on the table (m); None = "
                                                  "scene.object_center")
    yaw_deg: float = Field(0.0, description="board x axis angle from the base x axis (deg)")
    texels_per_square: int = Field(64, ge=8, description="texture resolution of the printed board")


class SimConfig(Section):
    sensor: SimSensorConfig = Field(default_factory=SimSensorConfig)
    mono: SimMonoDepthConfig = Field(default_factory=SimMonoDepthConfig)
    masks: SimMaskConfig = Field(default_factory=SimMaskConfig)
    tactile: SimTactileConfig = Field(default_factory=SimTactileConfig)
    realtime_moves: bool = Field(True, description="sim arm moves take the time the Gen3 would need")
    move_speed_scale: float = Field(1.0, gt=0, description="speed-up factor for sim moves")
    camera_fov_deg: float = Field(60.0, gt=0, lt=180, description="sim camera horizontal field of view")
    state_rate_hz: float = Field(50.0, gt=0, le=1000, description="sim arm state rate (Hz, at most 1000)")
    camera_distortion: list[float] = Field(
        default_factory=list, description="true Brown-Conrady lens distortion of the sim camera, OpenCV order "
        "k1 k2 p1 p2 [k3 [k4 k5 k6]] (the renderer distorts the pixel rays); empty = none")
    T_tcp_camera_true: list[list[float]] | None = Field(
        None, description="true camera pose on the TCP that the sim renders from; None = hand_eye.T_tcp_camera "
        "(the nominal pose the runtime believes)")
    board: SimBoardConfig = Field(default_factory=SimBoardConfig, description="the calib scene's ChArUco board")

    @field_validator("camera_distortion")
    @classmethod
    def _distortion_length(cls, v: list[float]) -> list[float]:
        if len(v) not in (0, 4, 5, 8):
            raise ValueError(f"needs 0, 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {len(v)}")
        return v

    @field_validator("T_tcp_camera_true")
    @classmethod
    def _true_is_rigid(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        return _check_rigid(v)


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
    max_gaussians: int = Field(200_000, gt=0, le=20_000_000, description="hard cap on the model size (<= 2e7)")


DEPTH_MODE_WEIGHTS = {"none": 0.0, "pearson": 0.1, "mse": 10.0, "l1": 1.0, "hybrid": 0.1}
METRIC_DEPTH_MODES = ("mse", "l1", "hybrid")  # need the per-mask aligned depth, hence sensor depth


class LossConfig(Section):
    """Training losses. Depth supervision (``depth_mode``, ``floater_decay``): the default, ``l1`` with the
    free-space regulariser (``floater_decay = 0.01``), is what ``python -m bench.depthloss`` chose on the dev
    seeds (bench/results/depthloss_dev.md: the lowest object depth error D-ABS-O on bunny and table among the
    candidates within 0.3 dB PSNR of the best). The modes:

    - ``pearson``: 1 - corr(rendered, globally aligned depth); scale-free (the paper's online choice), so
      it shapes the depth but does not hold it to metric values.
    - ``mse`` / ``l1``: against the per-mask aligned depth (metric; its errors are the alignment's).
    - ``hybrid``: Pearson plus ``hybrid_metric_weight`` x a depth MSE against the per-mask aligned depth
      weighted per pixel by its confidence (where a supported sensor reading agrees with it; none on
      holes, flying pixels and a specular object flagged by ``priors.alignment.specular_object``).

    When to switch to ``pearson`` (and ``floater_decay = 0``): a sensor whose metric depth disagrees with
    the priors (a stereo camera with a per-frame scale error, a miscalibrated depth-colour registration),
    or a specular scene (the sensor reports the reflection: ``mirror-like``). Setting
    ``camera.depth_reliable = false`` does it by itself, with a ``fallback`` event.
    """

    rgb_l1: float = Field(0.8, ge=0)
    ssim: float = Field(0.2, ge=0)
    depth_mode: Literal["none", "mse", "l1", "pearson", "hybrid"] = "l1"
    depth_weight: float | None = Field(
        None, ge=0, description="weight of the depth term (hybrid: of its Pearson term); None = the mode's "
        "default: pearson 0.1, mse 10, l1 1, hybrid 0.1")
    hybrid_metric_weight: float = Field(10.0, ge=0, description="hybrid: weight of the confidence-weighted "
                                        "depth MSE against the per-mask aligned depth")
    floater_decay: float = Field(
        0.01, ge=0, lt=1, description="free-space regulariser: each step, Gaussians in front of some training "
        "view's confident surface by more than floater_margin_m lose this fraction of their opacity (0 = off)")
    floater_margin_m: float = Field(0.01, gt=0, description="free-space regulariser: how far in front (m)")
    floater_radius_px: int = Field(1, ge=0, le=16, description="free-space regulariser (0-16 px): a pixel's surface is the "
                                   "nearest confident depth within this radius (px), all of it confident")
    depth_tv: float = Field(0.0, ge=0)
    scale_reg: float = Field(0.1, ge=0)
    scale_reg_ratio: float = Field(2.5, gt=1)
    scale_reg_every: int = Field(10, gt=0)
    normal: float = Field(0.1, ge=0)
    flatten: float = Field(0.0, ge=0)
    mask_bce: float = Field(0.1, ge=0)
    # touch views (depth-only): L1 depth weighted by a Gaussian around the contact centre
    touch_depth: float = Field(1.0, ge=0, description="weight of the touch depth L1 on touch views")
    touch_sigma_px: float = Field(16.0, gt=0, description="touch depth weight: Gaussian of the pixel distance to "
                                  "the contact centre, this sigma (touch camera pixels)")

    def depth_term_weight(self) -> float:
        """The weight of the ``depth_mode`` term (``depth_weight``, or the mode's default)."""
        return DEPTH_MODE_WEIGHTS[self.depth_mode] if self.depth_weight is None else self.depth_weight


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
    sh_degree: int = Field(3, ge=0, le=3, description="spherical-harmonics degree (0-3)")
    sh_increase_every: int = Field(1000, gt=0)
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    random_background: bool = False
    torch_threads: int = Field(1, gt=0, description="torch intra-op threads (small ops: 1 is fastest on 2 cores)")
    raster_threads: int = Field(2, gt=0, description="OpenMP threads of the CPU splat kernel")
    lpips_weights: str | None = Field(None, description="local TorchScript LPIPS file; None = LPIPS skipped")


class TrainConfig(Section):
    steps: int = Field(3000, gt=0, le=10_000_000, description="training steps (at most 1e7)")
    lr: LearningRates = Field(default_factory=LearningRates)
    losses: LossConfig = Field(default_factory=LossConfig)
    densify: DensifyConfig = Field(default_factory=DensifyConfig)
    camera_opt: CameraOptConfig = Field(default_factory=CameraOptConfig)
    checkpoint_every: int = Field(500, gt=0)


# --------------------------------------------------------------------------- priors


class MonoDepthConfig(Section):
    type: Literal["auto", "fallback", "onnx", "sim"] = Field(
        "auto", description="auto: the twin's simulated model on a twin rig, else fallback; sim needs a twin")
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
    fallback_sigma_m: float = Field(0.02, gt=0, description="fallback: bilateral filter depth sigma (m)")
    fallback_sigma_px: float = Field(3.0, gt=0, description="fallback: bilateral filter spatial sigma (px)")


class MaskConfig(Section):
    type: Literal["auto", "fallback", "sam2", "sim"] = Field(
        "auto", description="auto: the twin's simulated masks on a twin rig, else fallback; sim needs a twin")
    encoder_path: str | None = None
    decoder_path: str | None = None
    points_per_side: int = Field(64, gt=0, le=1024, description="SAM2 prompt grid side (at most 1024)")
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
    per_mask: bool = Field(True, description="fit every mask (the per-mask aligned depth, target of the metric "
                           "depth losses); False: the global fit only, no boundary correction")
    confidence_sigmas: float = Field(
        3.0, ge=0, description="depth confidence: pixels where a supported sensor reading is within this many "
        "sensor noise stds of the aligned depth (the weight of the hybrid loss's metric term; 0 = none)")


class LiftingConfig(Section):
    fraction: float = Field(0.001, gt=0, le=1, description="fraction of (upsampled) pixels kept")
    upsample: int = Field(2, ge=1, le=16, description="pixel upsampling before lifting (1-16)")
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
    strategy: Literal["random", "farthest", "fisher-rgb", "fisher-depth", "fisher-combined",
                      "fisher-combined-hessian"] = Field(
        "fisher-depth", description="fisher-combined: alpha I_C + beta I_D (gains after the ratio, the paper's); "
        "fisher-combined-hessian: one ratio of alpha H_C + beta H_D")
    rgb_weight: float | None = Field(None, ge=0, description="override the strategy preset's colour weight")
    depth_weight: float | None = Field(None, ge=0, description="override the strategy preset's depth weight")
    lambda_: float = Field(1e-6, gt=0, alias="lambda", description="prior added to H_train")
    variant: Literal["per_channel", "channel_sum"] = "per_channel"
    reduction: Literal["per_parameter", "per_gaussian"] = "per_parameter"
    hutchinson_probes: int = Field(8, gt=0, le=4096, description="Hutchinson probes (at most 4096)")
    method: Literal["auto", "exact", "gram", "hutchinson"] = Field(
        "auto", description="Hessian method: auto = kernel Gram mode if built, Hutchinson on GPU, else exact torch")
    sh_coefficients: bool = Field(True, description="colour Hessian w.r.t. the SH coefficients of every active "
                                  "band (False: the view-evaluated RGB only, as before)")
    depth_target: Literal["normalized", "expected"] = Field(
        "normalized", description="depth whose Hessian is taken: D / alpha (what the trainer supervises) or D")

    model_config = ConfigDict(extra="forbid", validate_assignment=True, populate_by_name=True)


class PlanningConfig(Section):
    candidates: int = Field(10, gt=0, le=100_000, description="feasible candidate poses per selection (<= 1e5)")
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
    touch_selection_budget_s: float = Field(2.0, gt=0, description="anytime touch scoring returns the best so far")
    touch_timeout_s: float = Field(90.0, gt=0, description="one guarded touch (standoff, approach, capture, "
                                   "retract): cancelled (arm stopped) past this")
    touch_round_budget_s: float = Field(180.0, gt=0, description="selection + touches tried + measure + record + add")


class PoseCheckConfig(Section):
    """After every move, the camera's reported pose must equal the arm's measured TCP pose times the
    hand-eye transform (and the arm must have reached its target) within these tolerances."""

    enabled: bool = True
    tolerance_m: float = Field(0.02, gt=0, description="max position difference (m)")
    tolerance_deg: float = Field(2.0, gt=0, description="max rotation difference (degrees)")


class SupervisorConfig(Section):
    initial_views: int = Field(6, gt=0, le=10_000, description="views before the first selection (<= 1e4)")
    select_every: int = Field(300, gt=0, description="training steps between selections")
    views_to_add: int = Field(4, ge=0, le=10_000, description="views added by selection (at most 1e4)")
    budgets: BudgetConfig = Field(default_factory=BudgetConfig)
    capture_retries: int = Field(2, ge=0)
    health_period_s: float = Field(1.0, gt=0)
    shutdown_timeout_s: float = Field(10.0, gt=0, description="bounded time for SIGTERM cleanup")
    heldout_views: int = Field(8, ge=0, le=10_000, description="twins only: held-out views, never trained on (<= 1e4)")
    eval_every: int = Field(250, ge=0, description="held-out PSNR during training every this many steps (0: off)")
    eval_views: int = Field(2, ge=0, description="... on this many of the held-out views (cheap)")
    out_dir: str = Field("runs", description="sessions are written under this folder")
    pose_check: PoseCheckConfig = Field(default_factory=PoseCheckConfig)
    touches_to_add: int = Field(0, ge=0, le=10_000, description="touches added after the vision phase (0: none; at most 1e4)")
    select_touch_every: int = Field(100, gt=0, description="training steps between touch selections")
    touch_failure: Literal["end_touches", "abort"] = Field(
        "end_touches", description="a tactile sensor that fails during a touch (silent, bad frames): end the touch "
        "phase and finish the run, or abort the run")


class RecordingConfig(Section):
    color_format: Literal["png", "jpeg"] = "png"
    jpeg_quality: int = Field(90, ge=1, le=100, description="JPEG quality (1-100)")
    depth_encoding: Literal["16UC1", "32FC1"] = "16UC1"
    chunk_size_bytes: int = Field(1 << 20, gt=0, le=1 << 20, description="zstd chunks at most this large (<= 1048576)")
    flush_interval_s: float = Field(1.0, gt=0, le=1.0, description="flush at least this often")
    free_space_margin_mb: float = Field(256.0, ge=0, le=1e7, description="before a run starts, the free disk must "
                                        "hold the session's estimated size plus this margin (MiB, <= 1e7)")
    low_space: Literal["refuse", "warn"] = Field("refuse", description="below that: refuse to start, or only warn")
    metrics_every: int = Field(10, ge=0, description="training metrics on /metrics every this many steps (0: off)")
    splat_every: int = Field(100, ge=0, description="the Gaussians on /splat (and the live viewer) every this many "
                             "steps (0: only at the end)")


class LiveConfig(Section):
    """The live view (``nbs-edge run --live``): a Foxglove WebSocket server streaming what the session
    records, and the browser splat viewer (viser). Both need the ``[live]`` extra."""

    enabled: bool = Field(False, description="serve the live view during the run")
    host: str = Field("127.0.0.1", description="address both servers bind (0.0.0.0: every interface)")
    port: int = Field(8765, ge=0, lt=65536, description="Foxglove WebSocket port (0: any free port)")
    viewer: bool = Field(True, description="also serve the browser splat viewer")
    viewer_port: int = Field(8080, ge=0, lt=65536, description="browser viewer port (0: any free port)")
    queue_messages: int = Field(256, gt=0, description="messages waiting for the sender thread at most; then the "
                                "oldest is dropped")
    client_backlog: int = Field(256, gt=0, description="messages buffered per client; a client that does not "
                                "read loses its oldest")


class TouchConfig(Section):
    """Next Best Touch: candidates on the object's Gaussians, depth-only FisherRF, the guarded approach and
    the tactile frame -> touch-camera depth pipeline (``nbs_edge.touch``)."""

    strategy: Literal["fisher-touch", "random-touch", "none"] = Field(
        "fisher-touch", description="touch selection: depth FisherRF on object Gaussians, random, or no touches")
    candidates: int = Field(20, gt=0, description="touch candidates per selection")
    selection_budget_s: float = Field(1.0, gt=0, description="anytime touch scoring returns the best so far")
    min_opacity: float = Field(0.5, ge=0, lt=1, description="candidate surface points: Gaussians above this opacity")
    surface_source: Literal["model", "hull", "auto"] = Field(
        "auto", description="candidate surface: the object's Gaussians (model), the visual hull of the training "
        "views' object masks (hull: right for a specular object, whose sensor depth puts its Gaussians at the "
        "reflection), or auto: decided once, on the vision-phase model at the first touch round, the model's "
        "unless it has fewer than `candidates` points or more than half of them below the table, then the hull's "
        "(touch.hull)")
    hull_voxel_m: float = Field(0.003, gt=0, description="visual hull: voxel size (m)")
    hull_half_extent_m: float = Field(0.12, gt=0, description="visual hull: grid half extent around "
                                      "scene.object_center (m), above the table")
    hull_min_views: int = Field(2, gt=0, description="visual hull: a voxel is in it when at least this many mask "
                                "views see it and none carves it")
    min_spacing_m: float = Field(0.004, ge=0, description="candidate surface points at least this far apart")
    gel_radius_m: float = Field(0.015, gt=0, description="radius of the gel hemisphere (tip = centre + r * axis)")
    standoff_m: float = Field(0.02, gt=0, description="pre-touch pose: gel tip this far from the expected surface")
    clearance_m: float = Field(0.06, ge=0, description="the arm arrives at (joint space) and leaves from a pose this "
                               "far beyond the standoff along the normal, moving straight between the two")
    press_m: float = Field(0.0015, ge=0, description="after the approach stops at contact, press this much further "
                           "(at press_speed_m_s, within max_overtravel_m and max_press_depth_m) before the capture")
    press_speed_m_s: float = Field(0.005, gt=0, description="speed of that press")
    sweep_margin_m: float = Field(0.01, ge=0, description="a joint move to a clearance pose keeps the gel centre "
                                  "gel_radius_m + this from the model's object surface (else via a pose above it)")
    sweep_samples: int = Field(24, ge=2, description="configurations checked along such a joint move")
    approach_speed_m_s: float = Field(0.01, gt=0, description="speed of the guarded approach along the normal")
    retract_speed_m_s: float = Field(0.02, gt=0, description="speed of the retract to the standoff pose")
    transfer_speed_m_s: float = Field(0.03, gt=0, description="speed between the clearance and standoff poses")
    max_speed_m_s: float = Field(0.05, gt=0, validate_default=True, description="no touch motion is sent faster than this")
    max_overtravel_m: float = Field(0.01, gt=0, description="the approach ends at most this far past the surface")
    contact_threshold: float = Field(5e-4, gt=0, description="contact = gel deformation above this (m)")
    contact_min_pixels: int = Field(5, gt=0, description="... on at least this many tactile pixels")
    max_press_depth_m: float = Field(0.004, gt=0, validate_default=True, description="deepest allowed gel deformation (m)")
    reaction_time_s: float = Field(
        0.1, gt=0, description="bound on contact -> arm at rest (frame period + detection + stop); a speed whose "
        "press after that time would exceed max_press_depth_m is refused before sending")
    sensor_timeout_s: float = Field(0.25, gt=0, description="tactile silent this long during a touch motion: stop")
    frame_timeout_s: float = Field(1.0, gt=0, description="wait at most this long for a reference or capture frame "
                                   "(arm at rest)")
    move_timeout_margin_s: float = Field(2.0, gt=0, description="touch move timeout = duration * 1.5 + this")
    table_clearance_m: float = Field(0.01, ge=0, description="gel at contact at least this far above the table")
    roll_samples: int = Field(4, gt=0, description="rolls about the gel axis tried for reachability")
    max_attempts: int = Field(4, gt=0, description="candidates tried down the ranking (no contact, early contact, "
                              "refused) before a touch round gives up")
    camera_size_px: int = Field(64, gt=0, description="touch camera: square image side (px)")
    camera_fov_deg: float = Field(45.0, gt=0, lt=180, description="touch camera: field of view")
    camera_offset_m: float = Field(0.03, gt=0, description="touch camera behind the gel centre along its axis (m)")
    camera_far_margin_m: float = Field(0.02, gt=0, description="touch camera renders to this far past the surface")
    pullback_step_m: float = Field(0.01, gt=0, description="scoring camera pulled back along -z in these steps")
    pullback_max_m: float = Field(0.1, ge=0, description="... at most this far, until it renders depth")
    pullback_min_coverage: float = Field(0.05, gt=0, le=1, description="'renders depth': this image fraction alpha>0.5")
    max_radius_frac: float = Field(0.85, gt=0, le=1, description="tactile points within this fraction of the image "
                                   "circle radius (the gel rim is unreliable)")
    mesh_max_edge_m: float = Field(0.002, gt=0, description="mesh triangles with a longer edge are dropped")
    gaussian_spacing_m: float = Field(0.001, gt=0, description="Gaussians added at a touch: one per voxel this size")
    gaussian_knn: int = Field(3, gt=0, description="... their scale: mean distance to this many nearest of them")
    gaussian_flatness: float = Field(0.2, gt=0, le=1, description="... the scale along the surface normal, relative")
    gaussian_opacity: float = Field(0.9, gt=0, lt=1, description="... their initial opacity")
    gaussian_object_logit: float = Field(4.0, description="... their object-mask logit (a touch is on the object)")

    @field_validator("max_speed_m_s")
    @classmethod
    def _speeds_below_cap(cls, v: float, info) -> float:
        for name in ("approach_speed_m_s", "retract_speed_m_s", "transfer_speed_m_s", "press_speed_m_s"):
            if name in info.data and info.data[name] > v:
                raise ValueError(f"{name} ({info.data[name]}) exceeds max_speed_m_s ({v})")
        return v

    @field_validator("max_press_depth_m")
    @classmethod
    def _threshold_below_press(cls, v: float, info) -> float:
        if info.data.get("contact_threshold", 0.0) >= v:
            raise ValueError(f"contact_threshold ({info.data['contact_threshold']} m) must be below "
                             f"max_press_depth_m ({v} m)")
        return v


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
    live: LiveConfig = Field(default_factory=LiveConfig)
    touch: TouchConfig = Field(default_factory=TouchConfig)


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


def _format_error(err: dict[str, Any], root: type[BaseModel], prefix: str = "",
                  outer_keys: list[str] | None = None) -> str:
    """One line per problem: ``dotted.path: message``, with a did-you-mean for unknown keys.

    ``prefix`` is prepended to the path (``camera.options``); ``outer_keys`` are the enclosing
    section's keys, suggested when no key of ``root`` is close (``camera.options.fsp`` -> ``camera.fps``).
    """
    loc = tuple(err["loc"])
    path = ".".join([prefix] * bool(prefix) + [str(p) for p in loc])
    if err["type"] == "extra_forbidden":
        owner = _model_at(root, loc[:-1])
        keys = [f.alias or n for n, f in owner.model_fields.items()] if owner else []
        close = difflib.get_close_matches(str(loc[-1]), keys, n=1, cutoff=0.5)
        if close:
            return f"{path}: unknown key; did you mean '{close[0]}'?"
        if outer_keys and len(loc) == 1:
            outer = difflib.get_close_matches(str(loc[-1]), outer_keys, n=1, cutoff=0.5)
            if outer:
                section = prefix.rsplit(".", 1)[0]
                return f"{path}: unknown key; did you mean '{section}.{outer[0]}'?"
        valid = ", ".join(sorted(keys)) or "none (this backend takes no options)"
        return f"{path}: unknown key; valid keys: {valid}"
    return f"{path}: {err['msg']} (got {err.get('input')!r})"


SectionT = TypeVar("SectionT", bound=BaseModel)


def option_errors(model: type[BaseModel], data: dict[str, Any], prefix: str,
                  outer_keys: list[str] | None = None) -> list[str]:
    """The problems of ``data`` validated as ``model`` (one line each, dotted from ``prefix``)."""
    try:
        model.model_validate(data)
    except ValidationError as exc:
        return [_format_error(e, model, prefix, outer_keys) for e in exc.errors()]
    return []


def validate_options(model: type[SectionT], data: dict[str, Any], prefix: str, what: str) -> SectionT:
    """``model`` validated from ``data`` (e.g. a driver's ``camera.options``); ConfigError lists every
    problem as ``prefix.key: message`` under ``invalid <what>``."""
    lines = option_errors(model, data, prefix)
    if lines:
        raise ConfigError(f"invalid {what}\n  " + "\n  ".join(lines))
    return model.model_validate(data)


DEVICE_SECTIONS = ("camera", "tactile", "arm", "safety")


def _backend_errors(cfg: NbsConfig) -> list[str]:
    """Each device section's ``type`` must name a backend and its ``options`` must fit that backend's
    options model; sim priors need a twin camera (the registry knows which backends are real)."""
    from nbs_edge import registry

    lines: list[str] = []
    for kind in DEVICE_SECTIONS:
        section = getattr(cfg, kind)
        if section.type == "none":
            if kind in ("camera", "arm"):
                lines.append(f"{kind}.type: a run needs a {kind}; 'none' is only for tactile and safety")
            elif section.options:
                lines.append(f"{kind}.options: given, but {kind}.type is 'none'")
            continue
        try:
            backend = registry.find_backend(kind, section.type)  # type: ignore[arg-type]
        except ConfigError as exc:
            lines.append(str(exc))
            continue
        model = registry.options_model(backend)
        outer = [n for n in type(section).model_fields if n != "options"]
        lines += option_errors(model, section.options, f"{kind}.options", outer)
    try:
        camera_real = registry.find_backend("camera", cfg.camera.type).real
    except ConfigError:
        camera_real = False
    if camera_real:
        for key, value in (("priors.mono_depth.type", cfg.priors.mono_depth.type),
                           ("priors.masks.type", cfg.priors.masks.type)):
            if value == "sim":
                lines.append(f"{key}: 'sim' needs a twin camera, but camera.type = '{cfg.camera.type}' is a real "
                             "device; use 'auto', 'fallback' or a model ('onnx' / 'sam2')")
    return lines


def _depth_errors(cfg: NbsConfig) -> list[str]:
    """A depth loss whose target the config removes (a fallback by ``camera.depth_reliable`` is no error)."""
    losses, lines = cfg.train.losses, []
    if not cfg.camera.depth_reliable:
        return lines
    mode = f"train.losses.depth_mode = '{losses.depth_mode}'"
    if losses.depth_mode in METRIC_DEPTH_MODES:
        if not cfg.priors.alignment.per_mask:
            lines.append(f"{mode} trains against the per-mask aligned depth, but priors.alignment.per_mask = false; "
                         "use depth_mode 'pearson' or set per_mask = true")
        if not cfg.camera.use_depth:
            lines.append(f"{mode} needs sensor depth (its target is aligned to it), but camera.use_depth = false; "
                         "use depth_mode 'pearson' or set use_depth = true")
        if losses.depth_mode == "hybrid" and cfg.priors.alignment.confidence_sigmas == 0:
            lines.append(f"{mode} weights its metric term by the depth confidence, but "
                         "priors.alignment.confidence_sigmas = 0 leaves it no pixel")
    if losses.floater_decay > 0 and not cfg.camera.use_depth:
        lines.append("train.losses.floater_decay > 0 needs the sensor-corroborated surface, but "
                     "camera.use_depth = false; set floater_decay = 0 or use_depth = true")
    return lines


def parse_config(data: dict[str, Any], source: str = "<config>") -> NbsConfig:
    """Validate a config dict; ConfigError lists every problem with its dotted path."""
    try:
        cfg = NbsConfig.model_validate(data)
    except ValidationError as exc:
        lines = [_format_error(e, NbsConfig) for e in exc.errors()]
        raise ConfigError(f"{source}: invalid config\n  " + "\n  ".join(lines)) from None
    lines = _backend_errors(cfg) + _depth_errors(cfg)
    if lines:
        raise ConfigError(f"{source}: invalid config\n  " + "\n  ".join(lines))
    return cfg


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
            text = p.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{source}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                              f"{exc.start}); TOML files must be UTF-8") from None
        except OSError as exc:
            raise ConfigError(f"{source}: cannot read: {exc.strerror or exc}") from None
        try:
            data = tomllib.loads(text)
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


def _secret_fields(model: BaseModel, data: dict[str, Any]) -> None:
    """Drop every SecretStr field from ``data`` (the dump of ``model``), recursively."""
    for name, value in list(model):
        key = type(model).model_fields[name].alias or name
        if isinstance(value, SecretStr):
            data.pop(key, None)
        elif isinstance(value, BaseModel) and isinstance(data.get(key), dict):
            _secret_fields(value, data[key])


def config_to_toml(cfg: NbsConfig, secrets: bool = True) -> str:
    """The effective config as TOML (unset optional values omitted). Secrets print masked, or, with
    ``secrets=False`` (a run folder's copy), not at all: resume takes them from the environment."""
    data = cfg.model_dump(mode="json", by_alias=True)
    if not secrets:
        _secret_fields(cfg, data)
    return tomli_w.dumps(_drop_none(data))
