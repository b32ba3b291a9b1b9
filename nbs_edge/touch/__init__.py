"""Next Best Touch: from a tactile frame to depth supervision, touch candidates and their scores, the
guarded approach.

- ``frames``       checks on tactile frames (calibration, size) and radial depth (NaN, negative)
- ``depth_model``  the DenseTact depth network (ONNX) or a twin's simulated one: image -> radial depth
- ``points``       p = d t along the calibrated fisheye rays, deformation and contact
- ``mesh``         the pixel-grid triangle mesh, long edges dropped
- ``raster``       a z-buffer of that mesh in a pinhole camera
- ``camera``       the touch camera behind the gel
- ``measure``      the whole chain for one touch: ``measure_touch`` -> ``TouchMeasurement``
- ``candidates``   surface points on the object's Gaussians, touch poses, reachability (``TouchPlanner``)
- ``selection``    fisher-touch (depth-only FisherRF of touch cameras on object Gaussians), random-touch, none
- ``contact``      the contact monitor's deformation measure against a no-contact reference
- ``guarded``      the guarded approach: plan checks, standoff, approach until contact, capture, retract

Pure functions on arrays, camera models and Gaussians, except ``guarded``, which drives objects that
follow the HAL ``Arm`` and ``TactileSensor`` Protocols (asyncio, no device classes named).
"""
