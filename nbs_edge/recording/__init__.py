"""Session recording: MCAP files that open in Foxglove, survive crashes and replay as devices.

Writing (:class:`SessionWriter`): zstd chunks of at most ``RecordingConfig.chunk_size_bytes`` (1 MiB),
flushed and fsynced at least every ``flush_interval_s`` (1 s), so a crash or power cut loses at most
the open chunk. MCAP ``log_time`` = host time (``t_host_ns``, monotonic), ``publish_time`` = device
time (host time when the device has no clock), ``sequence`` = ``provenance.seq``.

Topics (Foxglove schema in brackets):

===================================  ==========================================================
``/camera/<id>/color``               colour [foxglove.CompressedImage, png or jpeg]
``/camera/<id>/depth``               depth [foxglove.RawImage, 16UC1 millimetres or 32FC1 metres]
``/camera/<id>/calibration``         intrinsics [foxglove.CameraCalibration], one per frame
``/tf``                              every pose [foxglove.FrameTransform]: ``base`` -> ``<camera_id>``
                                     (camera, OpenCV frame), ``base`` -> ``<arm_id>/tcp``,
                                     ``base`` -> ``<tactile_id>``
``/arm/<id>/joint_states``           joint positions, rad [foxglove.JointStates, joint_1..joint_n]
``/arm/<id>/status``                 mode and fault flags [JSON nbs.ArmStatus]
``/tactile/<id>/image``              raw gel image [foxglove.CompressedImage, png]
``/tactile/<id>/meta``               calibration id, fisheye model [JSON nbs.TactileMeta]
``/events``                          our events [JSON nbs.Event]
``/selection``                       view-selection scores [JSON nbs.Selection]
``/metrics``                         training metrics [JSON nbs.Metrics]
``/gt/camera/<id>/color|depth``      ground truth (sims only; training never reads ``/gt``)
``/gt/camera/<id>/instances``        instance ids [RawImage mono16]; ``.../object_mask`` [mono8]
``/gt/tf``                           ground-truth poses; frame ids prefixed ``gt/``
===================================  ==========================================================

Pairing convention: the messages written by one ``write_rgbd`` / ``write_arm_state`` /
``write_tactile`` call share ``log_time`` and ``sequence``; readers join them on that pair. So a
recorded frame carries its pose (``/tf`` base -> camera) and a recorded arm state its TCP pose
(``/tf`` base -> ``<arm_id>/tcp``). Poses are stored bit-exact (see :mod:`.codec`).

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
