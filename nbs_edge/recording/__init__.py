"""Session recording: MCAP files that open in Foxglove, survive crashes and replay as devices.

Writing (:class:`SessionWriter`): zstd chunks of at most ``RecordingConfig.chunk_size_bytes`` (1 MiB),
flushed and fsynced at least every ``flush_interval_s`` (1 s), so a crash or power cut loses at most
the open chunk. MCAP ``log_time`` = wall-clock UTC of the host time (``t_host_ns`` on the monotonic
clock + the file's ``clock`` metadata offset, so Foxglove shows real dates and the reader gives back
``t_host_ns`` exactly), ``publish_time`` = device time (host time when the device has no clock),
``sequence`` = ``provenance.seq``; the messages' own ``timestamp`` fields hold ``t_host_ns``. Every
message can also go to a live Foxglove WebSocket sink (:mod:`.live`) through the same writer.

Topics (Foxglove schema in brackets):

===================================  ==========================================================
``/camera/<id>/color``               colour [foxglove.CompressedImage, png or jpeg]
``/camera/<id>/depth``               depth [foxglove.RawImage, 16UC1 millimetres or 32FC1 metres]
``/camera/<id>/calibration``         intrinsics [foxglove.CameraCalibration], one per frame
``/camera/<id>/pose``                the pose the frame was taken at [foxglove.PoseInFrame, base]
``/tf``                              the TF tree [foxglove.FrameTransform], one root ``base``: with the
                                     supervisor's arm tree ``base`` -> ``base_link`` -> Gen3 links ->
                                     ``<arm_id>/tcp`` -> ``<camera_id>`` (hand-eye, OpenCV frame) and
                                     ``<tactile_id>``; without it ``base`` -> ``<arm_id>/tcp``
``/arm/<id>/joint_states``           joint positions, rad [foxglove.JointStates, joint_1..joint_n]
``/arm/<id>/tcp_pose``               the measured TCP pose [foxglove.PoseInFrame, base]
``/arm/<id>/status``                 mode and fault flags [JSON nbs.ArmStatus]
``/tactile/<id>/image``              raw gel image [foxglove.CompressedImage, png]
``/tactile/<id>/meta``               calibration id, fisheye model [JSON nbs.TactileMeta]
``/tactile/<id>/pose``               sensor pose [foxglove.PoseInFrame, base]
``/events``                          our events [JSON nbs.Event]; ``/log`` the same as foxglove.Log
``/selection``                       view-selection scores [JSON nbs.Selection]
``/selection/scene``                 candidate frusta, the chosen one, scores [foxglove.SceneUpdate]
``/splat``                           the Gaussians [foxglove.PointCloud: x y z float32, rgba uint8]
``/metrics``                         training metrics [JSON nbs.Metrics]: the Plot panel's time series
``/gt/camera/<id>/color|depth``      ground truth (sims only; training never reads ``/gt``)
``/gt/camera/<id>/instances``        instance ids [RawImage mono16]; ``.../object_mask`` [mono8]
``/gt/tf``                           ground-truth poses (also ``/gt/camera/<id>/pose``); frames ``gt/...``
===================================  ==========================================================

Attachments: the final model (``model.ply``) and the arm's URDF (``gen3.urdf``). Metadata: ``clock``
(the log_time offset) and ``session`` (version, commit, host, start time, scene, effective config).

Pairing convention: the messages written by one ``write_rgbd`` / ``write_arm_state`` /
``write_tactile`` call share ``log_time`` and ``sequence``; readers join them on that pair. So a
recorded frame carries its pose (``/camera/<id>/pose``) and a recorded arm state its TCP pose
(``/arm/<id>/tcp_pose``); files of earlier versions (poses on ``/tf``) read the same. Poses are
float64 translation + quaternion (see :mod:`.codec`).

Reading (:class:`SessionReader`): any valid MCAP (ours or another tool's: chunked or not, with or
without indexes or a summary section). A finished file with an intact summary is read through it;
anything else by a linear scan (:mod:`.scan`) that keeps every readable chunk of a truncated,
unfinished or damaged file (``reader.complete`` is False for a cut one; ``reader.recovered`` says how
many messages were read; ``reader.damage`` lists corrupt chunks with the messages they held).
:meth:`SessionReader.verify` checks every chunk's CRC. :func:`recover` rewrites such a file,
keeping every intact message.
"""

from nbs_edge.recording.reader import PoseRecord, RecordedMessage, SessionReader, TopicInfo
from nbs_edge.recording.recover import RecoverStats, recover
from nbs_edge.recording.writer import SessionWriter

__all__ = ["PoseRecord", "RecordedMessage", "RecoverStats", "SessionReader", "SessionWriter", "TopicInfo", "recover"]
