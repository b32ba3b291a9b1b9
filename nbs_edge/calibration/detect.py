"""ChArUco detection over named views (``cv2.aruco.CharucoDetector``), with skipped views and spec checks.

Pixel coordinates: OpenCV puts the centre of pixel (0, 0) at (0, 0); nbs-edge's camera models put
it at (0.5, 0.5) (geometry.py). Detections are kept in OpenCV's coordinates (``corners_cv``), the
solvers run in them, and :mod:`nbs_edge.calibration.cvmodel` converts the models at the boundary.

A view whose board is not found is skipped and named (:class:`SkippedView`). Before anything is
solved, the markers seen are checked against the spec (:func:`check_spec`): markers of another
dictionary, marker ids the spec's board does not have, markers that do not lie where the spec's
layout puts them, or markers of another size relative to the squares all raise
:class:`BoardMismatchError` naming the spec.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from nbs_edge.calibration.board import BoardSpec
from nbs_edge.errors import DataError

DEFAULT_MIN_CORNERS = 8
LAYOUT_INLIER_MIN = 0.6  # fraction of marker centres the spec's layout must explain
MARKER_SIZE_TOLERANCE = 0.15  # relative marker side error tolerated before the spec is refused
PROBE_DICTIONARIES = ("DICT_4X4_50", "DICT_5X5_50", "DICT_6X6_50", "DICT_7X7_50", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36h11")


class BoardMismatchError(DataError):
    """The markers seen do not belong to the board the spec describes."""


class TooFewViewsError(DataError):
    """Fewer usable views than the solver needs; the message names the skipped ones."""


@dataclass(frozen=True, eq=False)
class BoardView:
    """One view's ChArUco detection. corners_cv [N, 2] float64 (OpenCV pixel coordinates), ids [N] int."""

    name: str
    corners_cv: np.ndarray
    ids: np.ndarray
    image_size: tuple[int, int]  # (width, height)
    marker_corners: list[np.ndarray] = field(default_factory=list)  # each [4, 2], OpenCV coordinates
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def n(self) -> int:
        return len(self.ids)


@dataclass(frozen=True, eq=False)
class SkippedView:
    """A view without a usable board: why, and any markers of the spec's dictionary it did show."""

    name: str
    reason: str
    marker_corners: list[np.ndarray] = field(default_factory=list)
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


@dataclass
class Detections:
    """Views with a board (in input order) and the skipped ones with why."""

    views: list[BoardView]
    skipped: list[SkippedView]

    def require(self, min_views: int, what: str) -> None:
        """TooFewViewsError naming every skipped view when fewer than ``min_views`` views have a board."""
        if len(self.views) >= min_views:
            return
        listed = "; ".join(f"{s.name}: {s.reason}" for s in self.skipped) or "none"
        raise TooFewViewsError(f"{what}: {len(self.views)} view(s) with a board, need at least {min_views}; "
                               f"skipped {len(self.skipped)}: {listed}")


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise DataError(f"expected a grey or RGB image, got shape {image.shape}")


class BoardDetector:
    """ChArUco detection for one spec (keeps the OpenCV detector between views)."""

    def __init__(self, spec: BoardSpec, min_corners: int = DEFAULT_MIN_CORNERS) -> None:
        import cv2

        self.spec = spec
        self.min_corners = min_corners
        self.board = spec.cv_board()
        params = cv2.aruco.DetectorParameters()
        self._detector = cv2.aruco.CharucoDetector(self.board, cv2.aruco.CharucoParameters(), params)
        self.board_ids = set(int(i) for i in np.asarray(self.board.getIds()).ravel())
        self.marker_object = {int(i): np.asarray(p, np.float64).reshape(4, 3)[:, :2]
                              for i, p in zip(np.asarray(self.board.getIds()).ravel(), self.board.getObjPoints(),
                                              strict=True)}

    def detect(self, name: str, image: np.ndarray) -> BoardView | SkippedView:
        """The board in ``image`` (RGB or grey uint8), or why the view is skipped."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            return SkippedView(name, f"not a uint8 image ({getattr(image, 'dtype', type(image).__name__)})")
        gray = _gray(image)
        cc, ci, mc, mi = self._detector.detectBoard(gray)
        mids = np.zeros(0, np.int64) if mi is None else np.asarray(mi, np.int64).ravel()
        mcs = [np.asarray(c, np.float64).reshape(4, 2) for c in (mc or ())]
        h, w = gray.shape[:2]
        n = 0 if ci is None else len(ci)
        if n < self.min_corners:
            what = "no board markers" if len(mids) == 0 else f"{len(mids)} markers but {n} ChArUco corners"
            return SkippedView(name, f"{what} (need {self.min_corners} corners)", mcs, mids)
        return BoardView(name, np.asarray(cc, np.float64).reshape(-1, 2), np.asarray(ci, np.int64).ravel(), (w, h),
                         mcs, mids)

def detect_views(views: Iterable[tuple[str, np.ndarray]], spec: BoardSpec, min_corners: int = DEFAULT_MIN_CORNERS,
                 check: bool = True) -> Detections:
    """Detect the board in every named view, then (``check``) refuse a spec the markers contradict."""
    det = BoardDetector(spec, min_corners)
    found: list[BoardView] = []
    skipped: list[SkippedView] = []
    blank: list[tuple[str, np.ndarray]] = []  # a few views without markers, to probe other dictionaries
    for name, image in views:
        r = det.detect(name, image)
        (found if isinstance(r, BoardView) else skipped).append(r)  # type: ignore[arg-type]
        if isinstance(r, SkippedView) and not len(r.marker_ids) and len(blank) < 3 and image.dtype == np.uint8:
            blank.append((name, image))
    if check:
        marker_views = [(v.name, v.marker_corners, v.marker_ids, isinstance(v, BoardView))
                        for v in [*found, *skipped] if len(v.marker_ids)]
        check_spec(det, marker_views, blank)
    return Detections(found, skipped)


def check_spec(det: BoardDetector, marker_views: list[tuple[str, list[np.ndarray], np.ndarray, bool]],
               blank_images: list[tuple[str, np.ndarray]]) -> None:
    """BoardMismatchError (naming the spec) when the markers seen contradict it (see the module docstring).

    ``marker_views``: (view, marker corners, marker ids, whether the board was found there). Marker ids
    the board does not have count against the spec only in views where the board was not found (beside a
    found board they are other markers lying around)."""
    spec = det.spec
    label = f"board spec {spec.source} ({spec.squares_x}x{spec.squares_y}, {spec.dictionary}, square " \
            f"{spec.square_m * 1000:g} mm, marker {spec.marker_m * 1000:g} mm)"
    if not marker_views:
        other = _other_dictionary(blank_images, spec.dictionary)
        if other is not None:
            raise BoardMismatchError(f"{label}: no {spec.dictionary} markers in any view, but {other[0]} finds "
                                     f"{other[1]} markers in {other[2]}: the spec does not match the board")
        return
    for name, _, ids, found in marker_views:
        extra = sorted(set(int(i) for i in ids) - det.board_ids)
        if extra and not found:
            raise BoardMismatchError(f"{label}: view {name} shows marker ids {extra}, which the spec's board "
                                     f"(ids {min(det.board_ids)}..{max(det.board_ids)}) does not have")
    layout_bad, size_err = [], []
    for name, corners, all_ids, _ in marker_views:
        own = np.array([int(i) in det.board_ids for i in all_ids], bool)
        ids, corners = all_ids[own], [c for c, k in zip(corners, own, strict=True) if k]
        if len(ids) < 6:
            continue
        inliers, ratio = _layout_fit(det, corners, ids)
        if inliers < LAYOUT_INLIER_MIN:
            layout_bad.append(f"{name} ({inliers:.0%} of {len(ids)} markers where the spec puts them)")
        elif ratio is not None:
            size_err.append(ratio)
    tested = sum(1 for _, _, ids, _ in marker_views if sum(int(i) in det.board_ids for i in ids) >= 6)
    if tested and len(layout_bad) * 2 > tested:
        raise BoardMismatchError(f"{label}: the markers do not follow the spec's {spec.squares_x}x{spec.squares_y} "
                                 f"layout in {', '.join(layout_bad[:5])}")
    if size_err:
        r = float(np.median(size_err))
        if abs(r - 1.0) > MARKER_SIZE_TOLERANCE:
            raise BoardMismatchError(f"{label}: the markers measure {r * spec.marker_m * 1000:.1f} mm against "
                                     f"{spec.square_m * 1000:g} mm squares, the spec says {spec.marker_m * 1000:g} mm")


def _layout_fit(det: BoardDetector, corners: list[np.ndarray], ids: np.ndarray) -> tuple[float, float | None]:
    """(fraction of marker centres a spec-layout homography explains, median detected/predicted marker side)."""
    import cv2

    obj = np.array([det.marker_object[int(i)].mean(0) for i in ids])  # [M, 2] board metres
    img = np.array([c.mean(0) for c in corners])  # [M, 2] px
    side_px = float(np.median([np.linalg.norm(c[1] - c[0]) for c in corners]))
    H, mask = cv2.findHomography(obj, img, cv2.RANSAC, max(2.0, 0.3 * side_px))
    if H is None:
        return 0.0, None
    inl = mask.ravel().astype(bool)
    ratios = []
    for k in np.flatnonzero(inl):
        pred = cv2.perspectiveTransform(det.marker_object[int(ids[k])][None], H)[0]
        ratios.append(np.linalg.norm(np.diff(corners[k], axis=0, append=corners[k][:1]), axis=1).sum()
                      / max(np.linalg.norm(np.diff(pred, axis=0, append=pred[:1]), axis=1).sum(), 1e-9))
    return float(inl.mean()), float(np.median(ratios)) if ratios else None


def _other_dictionary(images: list[tuple[str, np.ndarray]], own: str) -> tuple[str, int, str] | None:
    """(dictionary, markers, view) of the first common dictionary that finds markers where the spec's found none."""
    import cv2

    from nbs_edge.calibration.board import aruco_dictionary

    for name in PROBE_DICTIONARIES:
        if name == own:
            continue
        detector = cv2.aruco.ArucoDetector(aruco_dictionary(name), cv2.aruco.DetectorParameters())
        for view, image in images:
            _, ids, _ = detector.detectMarkers(_gray(image))
            if ids is not None and len(ids) >= 3:
                return name, len(ids), view
    return None


__all__ = ["BoardDetector", "BoardMismatchError", "BoardView", "Detections", "SkippedView", "TooFewViewsError",
           "detect_views"]
