"""The sims' sensor models in one place (each lives in its own ``sensor_*.py`` module).

- :class:`RgbdSensorModel`  depth noise sigma = base + quadratic * z^2, edge/grazing holes, mm quantisation,
  wrong depth on mirror-like objects, colour noise and exposure changes (``SimSensorConfig``)
- :class:`SimMonoDepth`     relative inverse depth with a different affine error per segment (``SimMonoDepthConfig``)
- :class:`SimMaskGenerator` automatic masks with over/under-segmentation, spurious masks, ragged edges,
  plus a point-prompt object mask (``SimMaskConfig``)
- :class:`SimTactileModel`  DenseTact-like gel depth along fisheye rays and its image (``SimTactileConfig``)
- :class:`PoseNoise`        reported camera pose error (``SimSensorConfig.pose_noise_*``)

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
