"""The sim twins the registry names (``type = "sim"``): one shared :class:`SimWorld` per run.

- :class:`SimCamera`  live-rendered RGB-D at the arm's camera pose, sensor-model noise, reported (noisy) pose
- :class:`SimArm`     kinematic Gen3 with joint limits, timed moves, stop / e-stop, fault injection
- :class:`SimTactile` DenseTact-like gel reading at the arm's tactile pose
"""

from nbs_edge.sims.sim_arm import SimArm
from nbs_edge.sims.sim_camera import SimCamera
from nbs_edge.sims.sim_tactile import SimTactile
from nbs_edge.sims.world import SimView, SimWorld

__all__ = ["SimArm", "SimCamera", "SimTactile", "SimView", "SimWorld"]
