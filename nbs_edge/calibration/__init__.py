"""Calibration of the cell: ChArUco boards, camera intrinsics, hand-eye, the DenseTact gel (OpenCV underneath).

Pure functions on images, poses and camera models, one job per module:

- ``board``      board spec (``board.toml``), OpenCV's ``CharucoBoard``, printable PNG / PDF
- ``detect``     ChArUco detection over named views, skipped views, spec-vs-markers checks
- ``cvmodel``    camera models <-> OpenCV (K, dist) across the two pixel conventions
- ``intrinsics`` ``cv2.calibrateCamera`` / ``cv2.fisheye.calibrate`` with per-view outlier rejection
- ``pnp``        board pose per view (``cv2.solvePnP``), reprojection error, ``calibrate check``
- ``poses``      reachable, well-spread camera poses around a board on the table (IK-checked)
- ``handeye``    pose-set degeneracy check, ``cv2.calibrateHandEye`` with every method, consistency
- ``tactile``    gel circle (``cv2.HoughCircles``), crop, mask, reference image, datasheet fisheye
- ``files``      the calibration files the drivers and the config read (atomic writes, provenance)
- ``report``     PNG figures
- ``sources``    recorded inputs (``--from``): image folders and session MCAPs
- ``session``    the only device-facing module: a rig of HAL devices, pose visits, frame capture
"""
