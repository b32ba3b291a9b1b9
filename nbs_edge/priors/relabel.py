"""Mask boundaries corrected by the sensor: pixels a neighbouring mask's fit explains move to that mask.

Automatic and propagated masks are a pixel or two off at object silhouettes, so a strip of the
object gets the background's (s, t) (or the reverse) and its aligned depth is off by the
difference of the two fits, centimetres. Where such a pixel has a sensor reading the error is
visible: |s_g x + t_g - D_real| exceeds what the sensor's noise explains. Such a pixel is given to
the mask, among those owning a pixel within ``radius`` of it, whose fit predicts its sensor reading
best, when that prediction is within the noise bound; otherwise it keeps its mask (an isolated
wrong sensor reading, e.g. a flying pixel, is not explained by any neighbour and changes nothing).

The depth stays monocular geometry under a fitted affine map; the sensor only decides which map.
"""

from __future__ import annotations

import numpy as np


def sensor_noise_bound(sensor: np.ndarray, sigmas: float, base_m: float, quadratic: float) -> np.ndarray:
    """Largest residual [H, W] (m) the sensor's noise explains: sigmas * (base + quadratic * z^2)."""
    z = np.asarray(sensor, np.float64)
    return sigmas * (base_m + quadratic * z * z)


def relabel_by_sensor(
    x: np.ndarray,
    sensor: np.ndarray,
    groups: np.ndarray,
    s: np.ndarray,
    t: np.ndarray,
    bound: np.ndarray,
    radius: int,
    frozen: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Groups [H, W] after moving sensor-contradicted pixels to a neighbouring group; and how many moved.

    x: [H, W] monocular depth (0 = none); sensor: [H, W] metres (0 = none); groups: [H, W] int owner
    of each pixel; s, t: [G] fit per group; bound: [H, W] allowed |residual| (m); frozen: [H, W]
    bool pixels that neither move nor attract (e.g. a specular object, whose sensor depth is wrong).
    One pass over the (2 radius + 1)^2 - 1 neighbours, all of them read from the input groups.
    """
    frozen = np.zeros(groups.shape, bool) if frozen is None else frozen
    pred = s[groups] * x + t[groups]
    err = np.abs(pred - sensor)
    wrong = (sensor > 0) & (x > 0) & ~frozen & (err > bound)
    ys, xs = np.nonzero(wrong)
    if ys.size == 0 or radius <= 0:
        return groups, 0
    H, W = groups.shape
    xv, zv = x[ys, xs], sensor[ys, xs]
    best_err, best_g = err[ys, xs], groups[ys, xs]
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dy == 0 and dx == 0:
                continue
            yy, xx = np.clip(ys + dy, 0, H - 1), np.clip(xs + dx, 0, W - 1)
            g = groups[yy, xx]
            e = np.abs(s[g] * xv + t[g] - zv)
            better = ~frozen[yy, xx] & (e < best_err)
            best_err = np.where(better, e, best_err)
            best_g = np.where(better, g, best_g)
    accept = best_err <= bound[ys, xs]
    out = groups.copy()
    out[ys[accept], xs[accept]] = best_g[accept]
    return out, int(np.count_nonzero(accept))


def supported_readings(sensor: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """Bool [H, W]: sensor readings with an 8-neighbour reading within ``tolerance`` [H, W] (m) of them.

    A lone reading that no neighbour corroborates (a flying pixel, a speckle) is not supported.
    """
    z = np.asarray(sensor, np.float64)
    H, W = z.shape
    pad = np.pad(z, 1)
    ok = np.zeros((H, W), bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if dy == 1 and dx == 1:
                continue
            nb = pad[dy:dy + H, dx:dx + W]
            ok |= (nb > 0) & (np.abs(nb - z) <= tolerance)
    return ok & (z > 0)


def keep_sensor_readings(
    depth: np.ndarray, sensor: np.ndarray, bound: np.ndarray, frozen: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Aligned depth [H, W] with the sensor reading kept where the two disagree beyond ``bound``
    [H, W] and a neighbouring reading supports the sensor (within 2 bound); and how many were kept.

    Pixels in ``frozen`` (a specular object: its sensor depth is wrong) keep the aligned depth.
    """
    keep = (sensor > 0) & (np.abs(depth - sensor) > bound) & supported_readings(sensor, 2.0 * bound)
    if frozen is not None:
        keep &= ~frozen
    return np.where(keep, sensor, depth), int(np.count_nonzero(keep))


def corroborated(depth: np.ndarray, sensor: np.ndarray, bound: np.ndarray,
                 frozen: np.ndarray | None = None) -> np.ndarray:
    """Bool [H, W]: where a supported sensor reading (``supported_readings`` within 2 bound) agrees with the
    aligned ``depth`` [H, W] within ``bound`` [H, W] (m): the pixels whose metric depth two sources share.

    False on holes of either map, on lone readings (flying pixels, speckle) and on ``frozen`` pixels (a
    specular object, whose sensor depth is the reflection).
    """
    ok = (sensor > 0) & (depth > 0) & (np.abs(depth - sensor) <= bound) & supported_readings(sensor, 2.0 * bound)
    if frozen is not None:
        ok &= ~frozen
    return ok
