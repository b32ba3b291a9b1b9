"""Scale-and-shift alignment of monocular depth to sensor depth: global, then per mask.

Steps (NBS_PIPELINE.md, "Depth priors per view"):

1. Relative models output inverse depth: it is first mapped to metric inverse depth by a fit
   ``1 / D_real ~ a * disp + b`` and inverted (``to_depth``).
2. Global fit ``[D_mde, 1] [s, t]^T ~ D_real`` over pixels with sensor depth; negative results
   are clamped to 0. This first-stage depth is the Pearson-loss target.
3. Per-mask fits: every mask's (s_i, t_i) is fitted on its pixels that have sensor depth and
   applied to them; overlapping masks: the later mask wins (as in the paper's code). Each fit uses
   exactly the pixels it is applied to (the mask minus the later masks). Pixels in no mask form a
   background mask with its own fit. The object mask comes last (it wins) and is fitted with
   s >= 0; an object flagged specular takes the background's fit.
4. Boundary correction (``relabel_sigmas``, relabel.py): a pixel whose aligned depth contradicts its
   sensor reading beyond the sensor's noise moves to the neighbouring mask whose fit explains the
   reading (masks are a pixel or two off at silhouettes). Where no neighbour's fit does and a
   neighbouring reading corroborates the sensor (``keep_sensor``), the sensor reading is kept: the
   aligned depth keeps the sensor's metric accuracy and the mono depth's shape and coverage. The
   report counts both.
5. Confidence (``confidence_sigmas``): pixels where a supported sensor reading agrees with the final
   aligned depth within the sensor's noise; holes, flying pixels, remaining disagreements and a
   specular object's pixels have none. It weights the hybrid depth loss's metric term.

``per_mask = False`` stops after step 2: the aligned depth is the global one.

Fits are Huber M-estimates by IRLS (``robust="huber"``, threshold ``huber_delta_m``; the
whole-image fits use at least 1.345 robust sigmas of their residuals, as the spread there is the
per-mask error, not outliers), or plain least squares (``robust="none"``, the paper's code).

Guards the paper's code lacks: a mask with fewer than ``min_valid_pixels`` sensor pixels, a
degenerate one (constant D_mde) or one whose fit has s <= 0 falls back to the global fit; fits are
robust (Huber by IRLS) when configured; the report says how many masks were fitted, fell back or
were empty (no pixel left after the later masks), and whether the frame had no sensor depth at
all (then the previous view's global fit is reused when given, else the identity).

Everything is vectorised over masks: one label image, then per-group sums by one sparse product.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from enum import IntEnum
from typing import Literal

import numpy as np
from scipy import sparse

from nbs_edge.config import AlignmentConfig
from nbs_edge.errors import DataError
from nbs_edge.priors.relabel import corroborated, keep_sensor_readings, relabel_by_sensor, sensor_noise_bound
from nbs_edge.priors.views import check_image_shape, check_masks

MonoKind = Literal["relative_inverse", "metric"]
MIN_INVERSE_DEPTH = 1e-3  # 1/m: converted inverse depth below this (beyond 1 km) is "no depth"


class FitStatus(IntEnum):
    FITTED = 0
    FALLBACK = 1  # too few sensor pixels, degenerate, or s <= 0: global fit used
    EMPTY = 2  # no pixel of the mask is left after later masks (nothing to fit)
    SPECULAR = 3  # object flagged specular: background fit used
    CLAMPED = 4  # object fit with s < 0 refitted under s >= 0 (s = 0)


@dataclass(frozen=True)
class AffineFit:
    """depth ~ s * x + t, fitted on ``n`` pixels."""

    s: float
    t: float
    n: int = 0


@dataclass(frozen=True)
class GroupFits:
    """Fits of G pixel groups at once: s, t [G] float64, count [G] int, ok [G] bool (fit usable)."""

    s: np.ndarray
    t: np.ndarray
    count: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class AlignmentReport:
    """What alignment did with one view (counts are over the automatic masks only)."""

    view_id: int | str
    n_masks: int
    fitted: int
    fell_back: int
    empty: int
    background: str  # FitStatus name of the background mask
    object: str  # FitStatus name of the object mask, or "none"
    sensor_pixels: int
    no_sensor_depth: bool
    global_fit: AffineFit
    global_source: Literal["fitted", "previous", "identity"]
    conversion: Literal["metric", "inverse_fitted", "inverse_unscaled"]
    relabelled: int = 0  # pixels moved to a neighbouring mask whose fit explains their sensor reading
    sensor_kept: int = 0  # pixels where a corroborated sensor reading replaced a contradicting aligned depth
    confident: int = 0  # pixels where a supported sensor reading agrees with the aligned depth (confidence)
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True, eq=False)
class AlignmentResult:
    """Aligned depth of one view.

    depth_mono: [H, W] float32  monocular depth in depth units (inverse depth converted), 0 = none
    depth_global: [H, W] float32  globally aligned depth (Pearson target), >= 0
    depth: [H, W] float32  per-mask aligned depth (lifting, normals), >= 0
    labels: [H, W] int32  owning mask: 0..M-1 automatic masks, M the object mask, -1 background
    scales, shifts: [M] float64  fit applied to each automatic mask
    status: [M] uint8  FitStatus per automatic mask
    confidence: [H, W] bool  the sensor corroborates ``depth`` there (step 5 of the module docstring)
    """

    depth_mono: np.ndarray
    depth_global: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    scales: np.ndarray
    shifts: np.ndarray
    status: np.ndarray
    background_fit: AffineFit
    object_fit: AffineFit | None
    report: AlignmentReport
    confidence: np.ndarray | None = None
    extras: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- vectorised fitting


class _Groups:
    """Pixels sorted by group once; per-group weighted sums are one sparse product [G, P] @ [P, k]."""

    def __init__(self, groups: np.ndarray, n_groups: int) -> None:
        g = np.asarray(groups, dtype=np.intp)
        self.order = np.argsort(g, kind="stable")
        self.g = g[self.order]
        P = self.g.size
        counts = np.bincount(self.g, minlength=n_groups)[:n_groups]
        indptr = np.r_[0, np.cumsum(counts)]
        self.indicator = sparse.csr_matrix((np.ones(P), np.arange(P), indptr), shape=(n_groups, P))

    def sums(self, cols: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """Per-group sums [G, k] of w * cols, cols [P, k] in sorted order (w [P] or None for 1)."""
        self.indicator.data = np.ones(self.g.size) if w is None else w
        return np.asarray(self.indicator @ cols)


def _solve(pre: np.ndarray, w: np.ndarray | None, grp: _Groups) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted LS per group on group-centred data. pre: [P, 5] = (1, x, y, x^2, x y) -> s, t_c, ok."""
    S = grp.sums(pre, w)
    sw, sx, sy, sxx, sxy = S.T
    det = sw * sxx - sx * sx
    ok = (sw > 0) & (det > 1e-12 * sw * np.maximum(sxx, 1e-300))
    det = np.where(ok, det, 1.0)
    s = np.where(ok, (sw * sxy - sx * sy) / det, 0.0)
    t = np.where(sw > 0, (sy - s * sx) / np.where(sw > 0, sw, 1.0), 0.0)
    return s, t, ok


def fit_affine_groups(
    x: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    n_groups: int,
    *,
    robust: Literal["none", "huber"] = "huber",
    delta: float = 0.01,
    iterations: int = 30,
    tol: float = 1e-9,
) -> GroupFits:
    """Fit y ~ s_g * x + t_g for every group g at once.

    x, y: [P] values of the valid pixels; groups: [P] int in [0, n_groups).
    robust="huber": iteratively reweighted least squares with Huber weights min(1, delta / |r|)
    (the Huber M-estimate: quadratic within ``delta`` of the fit, linear beyond), until no fit
    moves by more than ``tol`` (m at the largest x) or after ``iterations``.
    ok is False for a group with no pixel or a constant x (s undetermined).
    Data are centred on each group's mean first, so the normal equations stay well conditioned.
    """
    if robust not in ("none", "huber"):
        raise DataError(f"alignment: unknown robust loss {robust!r}; use 'none' or 'huber'")
    grp = _Groups(groups, n_groups)
    x = np.asarray(x, dtype=np.float64)[grp.order]
    y = np.asarray(y, dtype=np.float64)[grp.order]
    g = grp.g
    ones = np.ones_like(x)
    S0 = grp.sums(np.stack([ones, x, y], axis=1))
    count = np.rint(S0[:, 0]).astype(np.int64)
    safe = np.where(count > 0, count, 1)
    mx, my = S0[:, 1] / safe, S0[:, 2] / safe
    xc, yc = x - mx[g], y - my[g]
    pre = np.stack([ones, xc, yc, xc * xc, xc * yc], axis=1)
    s, tc, ok = _solve(pre, None, grp)
    if robust == "huber" and x.size:
        span = float(np.abs(xc).max()) + 1.0
        for _ in range(iterations):
            r = np.abs(yc - (s[g] * xc + tc[g]))
            w = delta / np.maximum(r, delta)
            s_new, tc_new, ok = _solve(pre, w, grp)
            change = float(np.max(np.abs(s_new - s) * span + np.abs(tc_new - tc)))
            s, tc = s_new, tc_new
            if change < tol:
                break
    t = my + tc - s * mx
    return GroupFits(s=s, t=t, count=count, ok=ok)


def robust_delta(x: np.ndarray, y: np.ndarray, minimum: float) -> float:
    """Huber threshold for one fit over the whole image: 1.345 robust sigmas of the least-squares
    residuals (MAD), at least ``minimum``. Keeps IRLS fast where the residual spread is real."""
    fit = fit_affine_groups(x, y, np.zeros(x.size, np.intp), 1, robust="none")
    r = y - (fit.s[0] * x + fit.t[0])
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    return max(minimum, 1.345 * sigma)


# --------------------------------------------------------------------------- masks to labels


def label_image(masks: np.ndarray, object_mask: np.ndarray | None = None) -> np.ndarray:
    """Owner of every pixel [H, W] int32: the last mask containing it (object last), -1 for none.

    masks: [M, H, W] bool; object_mask: [H, W] bool (gets label M). One vectorised pass:
    max over masks of (index + 1) * mask.
    """
    M, H, W = masks.shape
    if M:
        dtype = np.uint8 if M < 255 else np.uint16 if M < 65535 else np.int64
        idx = np.arange(1, M + 1, dtype=dtype)[:, None]
        labels = (masks.reshape(M, -1) * idx).max(axis=0).astype(np.int32) - 1
    else:
        labels = np.full(H * W, -1, dtype=np.int32)
    labels = labels.reshape(H, W)
    if object_mask is not None:
        labels[object_mask] = M
    return labels


# --------------------------------------------------------------------------- inverse depth


def to_depth(
    mono: np.ndarray, sensor: np.ndarray, kind: MonoKind, cfg: AlignmentConfig
) -> tuple[np.ndarray, str]:
    """Monocular output [H, W] to depth-like values [H, W] float64 (0 = none) and how it was converted.

    ``metric``: used as is. ``relative_inverse`` (disparity up to an affine map): the map to metric
    inverse depth is fitted on pixels with sensor depth (``1 / D_real ~ a * disp + b``), then
    inverted; without sensor depth it is inverted unscaled (1 / disp).
    """
    x = np.asarray(mono, dtype=np.float64)
    finite = np.isfinite(x)
    if kind == "metric":
        return np.where(finite & (x > 0), x, 0.0), "metric"
    if kind != "relative_inverse":
        raise DataError(f"alignment: unknown monocular output kind {kind!r}")
    valid = finite & (sensor > 0)
    if np.count_nonzero(valid) >= cfg.min_valid_pixels:
        z = sensor[valid].astype(np.float64)
        # A residual of delta metres at depth z is delta / z^2 in inverse depth.
        delta = robust_delta(x[valid], 1.0 / z, cfg.huber_delta_m / float(np.median(z)) ** 2)
        fit = fit_affine_groups(x[valid], 1.0 / z, np.zeros(z.size, np.intp), 1, robust=cfg.robust,
                                delta=delta, iterations=cfg.irls_iterations)
        if fit.ok[0] and fit.s[0] > 0:
            inv = fit.s[0] * np.where(finite, x, 0.0) + fit.t[0]
            out = np.where(finite & (inv > MIN_INVERSE_DEPTH), 1.0 / np.maximum(inv, MIN_INVERSE_DEPTH), 0.0)
            return out, "inverse_fitted"
    return np.where(finite & (x > MIN_INVERSE_DEPTH), 1.0 / np.maximum(x, MIN_INVERSE_DEPTH), 0.0), "inverse_unscaled"


# --------------------------------------------------------------------------- alignment


def align_depth(
    mono: np.ndarray,
    sensor: np.ndarray,
    masks: np.ndarray | None = None,
    *,
    kind: MonoKind = "metric",
    object_mask: np.ndarray | None = None,
    cfg: AlignmentConfig | None = None,
    previous_global: AffineFit | None = None,
    view_id: int | str = 0,
    sensor_noise: tuple[float, float] = (0.002, 0.004),
) -> AlignmentResult:
    """Align monocular depth to sensor depth, globally and per mask.

    mono: [H, W] model output (kind says whether it is metric depth or relative inverse depth)
    sensor: [H, W] float32 metres, 0 = no reading
    masks: [M, H, W] bool automatic masks in order (the later wins), or None
    object_mask: [H, W] bool, appended after the masks
    previous_global: global fit to reuse when this frame has no sensor depth
    sensor_noise: (base m, quadratic 1/m) of the camera's depth noise std sigma(z) = base + quadratic z^2
        (``camera.depth_noise_*``): the boundary correction trusts a reading within ``relabel_sigmas`` of it
    Raises DataError when shapes disagree.
    """
    cfg = cfg or AlignmentConfig()
    where = f"alignment (view {view_id}): "
    sensor = np.asarray(sensor)
    if sensor.ndim != 2:
        raise DataError(f"{where}sensor depth must be [H, W], got shape {sensor.shape}")
    shape = sensor.shape
    check_image_shape("monocular depth", np.asarray(mono), shape, where)
    masks = check_masks(masks, shape, where) if masks is not None else np.zeros((0, *shape), bool)
    if object_mask is not None:
        check_image_shape("object mask", np.asarray(object_mask), shape, where)
        object_mask = np.asarray(object_mask).astype(bool)
    sensor = np.where(np.isfinite(sensor) & (sensor > 0), sensor, 0.0).astype(np.float64)
    notes: list[str] = []

    x, conversion = to_depth(mono, sensor, kind, cfg)
    if conversion == "inverse_unscaled":
        notes.append("relative inverse depth could not be scaled (too little sensor depth): inverted unscaled")
    has_x = x > 0
    valid = has_x & (sensor > 0)
    n_valid = int(np.count_nonzero(valid))

    # ---- global fit (Huber scale from the data: per-mask errors are not outliers to down-weight)
    xv, yv, zeros = x[valid], sensor[valid], np.zeros(n_valid, np.intp)
    delta = robust_delta(xv, yv, cfg.huber_delta_m) if cfg.robust == "huber" and n_valid else cfg.huber_delta_m
    gfit = fit_affine_groups(xv, yv, zeros, 1, robust=cfg.robust, delta=delta, iterations=cfg.irls_iterations)
    no_sensor = n_valid < cfg.min_valid_pixels
    if not no_sensor and gfit.ok[0] and gfit.s[0] > 0:
        global_fit, source = AffineFit(float(gfit.s[0]), float(gfit.t[0]), n_valid), "fitted"
    else:
        reason = (f"only {n_valid} pixels with sensor depth (< {cfg.min_valid_pixels})" if no_sensor
                  else "global fit degenerate or with s <= 0")
        if previous_global is not None:
            global_fit, source = AffineFit(previous_global.s, previous_global.t, 0), "previous"
        else:
            global_fit, source = AffineFit(1.0, 0.0, 0), "identity"
        notes.append(f"{reason}: global fit falls back to the {source} fit")
    depth_global = np.where(has_x, np.maximum(global_fit.s * x + global_fit.t, 0.0), 0.0)

    # ---- per-mask fits on a label image: groups 0..M-1 masks, M object, M + 1 background
    M = masks.shape[0]
    labels = label_image(masks, object_mask)
    groups = np.where(labels >= 0, labels, M + 1)
    G = M + 2
    owned = np.bincount(groups.ravel(), minlength=G)
    gv = groups[valid]
    fits = fit_affine_groups(x[valid], sensor[valid], gv, G, robust=cfg.robust, delta=cfg.huber_delta_m,
                             iterations=cfg.irls_iterations)
    enough = fits.count >= cfg.min_valid_pixels
    good = enough & fits.ok & (fits.s > 0) & cfg.per_mask
    status = np.where(owned == 0, FitStatus.EMPTY, np.where(good, FitStatus.FITTED, FitStatus.FALLBACK))
    if not cfg.per_mask:
        notes.append("per-mask alignment off (priors.alignment.per_mask = false): every mask takes the global fit")
    s = np.where(good, fits.s, global_fit.s)
    t = np.where(good, fits.t, global_fit.t)

    # object: s >= 0 (refit with s = 0 when the free fit is negative), or the background's fit
    object_fit: AffineFit | None = None
    if object_mask is not None:
        o, b = M, M + 1
        if owned[o] == 0:
            status[o] = FitStatus.EMPTY
        elif cfg.specular_object and cfg.per_mask:
            s[o], t[o], status[o] = s[b], t[b], FitStatus.SPECULAR
        elif cfg.per_mask and enough[o] and fits.ok[o] and fits.s[o] <= 0:
            s[o], t[o], status[o] = 0.0, float(np.median(sensor[valid & object_mask])), FitStatus.CLAMPED
            notes.append("object fit had s < 0: refitted with s = 0")
        object_fit = AffineFit(float(s[o]), float(t[o]), int(fits.count[o]))

    # boundary correction by the sensor (off when relabel_sigmas is 0)
    correct = cfg.relabel_sigmas > 0 and cfg.per_mask
    bound = sensor_noise_bound(sensor, cfg.relabel_sigmas, *sensor_noise)
    frozen = object_mask if (object_mask is not None and cfg.specular_object) else None
    relabelled = kept = 0
    if correct:
        groups, relabelled = relabel_by_sensor(x, sensor, groups, s, t, bound, cfg.relabel_radius_px, frozen)
        labels = np.where(groups == M + 1, -1, groups).astype(np.int32)
    depth = np.where(has_x, np.maximum(s[groups] * x + t[groups], 0.0), 0.0)
    if correct and cfg.keep_sensor:
        depth, kept = keep_sensor_readings(depth, sensor, bound, frozen)
    confidence = corroborated(depth, sensor, sensor_noise_bound(sensor, cfg.confidence_sigmas, *sensor_noise), frozen)

    st = status[:M]
    report = AlignmentReport(
        view_id=view_id,
        n_masks=M,
        fitted=int(np.count_nonzero(st == FitStatus.FITTED)),
        fell_back=int(np.count_nonzero(st == FitStatus.FALLBACK)),
        empty=int(np.count_nonzero(st == FitStatus.EMPTY)),
        background=FitStatus(int(status[M + 1])).name.lower(),
        object=FitStatus(int(status[M])).name.lower() if object_mask is not None else "none",
        sensor_pixels=int(np.count_nonzero(sensor > 0)),
        no_sensor_depth=no_sensor,
        global_fit=global_fit,
        global_source=source,
        conversion=conversion,  # type: ignore[arg-type]
        relabelled=relabelled,
        sensor_kept=kept,
        confident=int(np.count_nonzero(confidence)),
        notes=tuple(notes),
    )
    return AlignmentResult(
        depth_mono=x.astype(np.float32),
        depth_global=depth_global.astype(np.float32),
        depth=depth.astype(np.float32),
        labels=labels,
        scales=s[:M].copy(),
        shifts=t[:M].copy(),
        status=st.astype(np.uint8),
        background_fit=AffineFit(float(s[M + 1]), float(t[M + 1]), int(fits.count[M + 1])),
        object_fit=object_fit,
        report=report,
        confidence=confidence,
    )
