"""The sims' sensor models in one place (each lives in its own ``sensor_*.py`` module).

Every model has ``model = "v2"`` (default) and ``"v1"`` (the earlier, simpler model, so old results
reproduce) in its config section:

- :class:`RgbdSensorModel`  v2: active stereo (``sensor_stereo.py``): sigma_z = z^2 sigma_d / (f b), spatially
  correlated noise, flying pixels and holes at depth edges, dropout on dark/specular/grazing surfaces,
  per-frame bias; v1: sigma = base + quadratic * z^2 and edge/grazing holes; both: mm quantisation, wrong
  depth on mirror-like objects, colour noise and exposure changes (``SimSensorConfig``)
- :class:`SimMonoDepth`     relative inverse depth with a different affine error per segment; v2 adds smooth
  warps inside segments, depth-edge bleeding, per-view drift and disparity shift (``SimMonoDepthConfig``)
- :class:`SimMaskGenerator` automatic masks with over/under-segmentation, spurious masks, ragged edges,
  plus a point-prompt object mask; v2 adds object-mask tracking failures (``SimMaskConfig``)
- :class:`SimTactileModel`  DenseTact-like gel depth along fisheye rays and its image (``SimTactileConfig``)
- :class:`PoseNoise`        reported camera pose error (``SimSensorConfig.pose_noise_*``)

None of them looks at what the runtime estimates (Gaussians, Hessians, alignment fits): the errors are
drawn from the ground truth alone.

The prior simulators work from a view's ground truth, :class:`ViewTruth` (true depth, instance ids,
object mask, a per-view seed from :func:`view_seed`), which captures record on ``/gt`` topics.
"""

from nbs_edge.sims.sensor_masks import SimMaskGenerator
from nbs_edge.sims.sensor_mono import SegmentAffine, SimMonoDepth
from nbs_edge.sims.sensor_pose import PoseNoise
from nbs_edge.sims.sensor_rgbd import RgbdSensorModel
from nbs_edge.sims.sensor_tactile import SimTactileModel, TactileReading, tactile_camera
from nbs_edge.sims.view_truth import ViewTruth, view_seed

__all__ = [
    "PoseNoise",
    "RgbdSensorModel",
    "SegmentAffine",
    "SimMaskGenerator",
    "SimMonoDepth",
    "SimTactileModel",
    "TactileReading",
    "ViewTruth",
    "tactile_camera",
    "view_seed",
]
