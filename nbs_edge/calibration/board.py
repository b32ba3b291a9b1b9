"""ChArUco board spec (``board.toml``), OpenCV's board for it, and its printable PNG / PDF.

The spec has exactly the keys ``squares_x``, ``squares_y``, ``square_m``, ``marker_m`` and
``dictionary`` (an OpenCV name such as ``"DICT_5X5_100"``); the board is
``cv2.aruco.CharucoBoard((squares_x, squares_y), square_m, marker_m, dictionary)``, so any ChArUco
tool reads it.

Board frame (OpenCV's): origin at the board's top-left outer corner as printed, x along the
``squares_x`` direction, y down the printed page, z into the board (x cross y). Chessboard
corner ``i`` sits at ``board.getChessboardCorners()[i]``.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nbs_edge.errors import ConfigError

BOARD_KEYS = ("squares_x", "squares_y", "square_m", "marker_m", "dictionary")
MM_PER_INCH = 25.4


def aruco_dictionary(name: str, source: str = "dictionary") -> Any:
    """``cv2.aruco`` predefined dictionary by its OpenCV name; ConfigError listing the known names."""
    import cv2

    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        known = ", ".join(n for n in dir(cv2.aruco) if n.startswith("DICT_") and n.upper() == n)
        raise ConfigError(f"{source}: unknown ArUco dictionary {name!r}; known: {known}")
    return cv2.aruco.getPredefinedDictionary(value)


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares (x, y), square and marker side (m), ArUco dictionary name."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"
    source: str = "<board>"  # where the spec came from (named in errors), not saved

    def __post_init__(self) -> None:
        s = self.source
        for key in ("squares_x", "squares_y"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise ConfigError(f"{s}: {key} must be an integer >= 2, got {v!r}")
        for key in ("square_m", "marker_m"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ConfigError(f"{s}: {key} must be a positive length in metres, got {v!r}")
        if self.marker_m >= self.square_m:
            raise ConfigError(f"{s}: marker_m ({self.marker_m}) must be smaller than square_m ({self.square_m})")
        if not isinstance(self.dictionary, str):
            raise ConfigError(f"{s}: dictionary must be an OpenCV name such as 'DICT_5X5_100'")
        dictionary = aruco_dictionary(self.dictionary, f"{s}: dictionary")
        n_markers = (self.squares_x * self.squares_y) // 2
        if n_markers > len(dictionary.bytesList):
            raise ConfigError(f"{s}: a {self.squares_x}x{self.squares_y} board needs {n_markers} markers, "
                              f"{self.dictionary} has {len(dictionary.bytesList)}")

    # ------------------------------------------------------------------ files

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<board>") -> BoardSpec:
        unknown = sorted(set(data) - set(BOARD_KEYS))
        missing = [k for k in BOARD_KEYS if k not in data]
        if unknown:
            raise ConfigError(f"{source}: unknown key(s) {', '.join(unknown)}; board keys: {', '.join(BOARD_KEYS)}")
        if missing:
            raise ConfigError(f"{source}: missing key(s) {', '.join(missing)}")
        return cls(data["squares_x"], data["squares_y"], data["square_m"], data["marker_m"], data["dictionary"],
                   source)

    @classmethod
    def load(cls, path: str | Path) -> BoardSpec:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: board spec not found")
        try:
            data = tomllib.loads(p.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from None
        return cls.from_dict(data, str(p))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("source")
        return d

    def to_toml(self) -> str:
        import tomli_w

        return tomli_w.dumps(self.to_dict())

    # ------------------------------------------------------------------ geometry

    @property
    def size_m(self) -> tuple[float, float]:
        """Board extent (width along x, height along y) in metres."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def n_corners(self) -> int:
        """Inner chessboard corners (the ChArUco corner ids 0..n-1)."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    def cv_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard`` of this spec."""
        import cv2

        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), float(self.square_m), float(self.marker_m),
                                      aruco_dictionary(self.dictionary, f"{self.source}: dictionary"))

    def corner_points(self) -> np.ndarray:
        """Chessboard corners [n_corners, 3] in the board frame (m), by ChArUco corner id."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def image(self, px_per_square: int = 100, margin_px: int = 0) -> np.ndarray:
        """The board as a uint8 grey image [squares_y * px + 2 m, squares_x * px + 2 m] (white margin)."""
        if px_per_square < 8:
            raise ConfigError(f"board image: px_per_square must be >= 8, got {px_per_square}")
        w, h = self.squares_x * px_per_square, self.squares_y * px_per_square
        img = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
        return np.pad(img, margin_px, constant_values=255) if margin_px else img


def write_board_files(spec: BoardSpec, out_dir: str | Path, dpi: int = 300, margin_mm: float = 10.0) -> dict[str, Path]:
    """``board.png`` (at ``dpi``), ``board.pdf`` (true to scale, ``margin_mm`` white border) and
    ``board.toml`` in ``out_dir``. Everything is rendered first, then the three files are moved in."""
    import cv2

    from nbs_edge.calibration.files import atomic_write_bytes

    out = Path(out_dir)
    if dpi < 72:
        raise ConfigError(f"--dpi must be >= 72, got {dpi}")
    px_per_square = max(8, int(round(spec.square_m * 1000 / MM_PER_INCH * dpi)))
    margin_px = int(round(margin_mm / MM_PER_INCH * dpi))
    img = spec.image(px_per_square, margin_px)
    ok, png = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - encoder failure
        raise ConfigError("board.png: PNG encoding failed")
    pdf = board_pdf(spec, margin_mm)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"png": out / "board.png", "pdf": out / "board.pdf", "toml": out / "board.toml"}
    atomic_write_bytes(paths["png"], png.tobytes())
    atomic_write_bytes(paths["pdf"], pdf)
    atomic_write_bytes(paths["toml"], spec.to_toml().encode())
    return paths


def board_pdf(spec: BoardSpec, margin_mm: float = 10.0) -> bytes:
    """A one-page PDF of the board at true scale: the page is the board plus ``margin_mm`` each side."""
    import io

    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    w_m, h_m = spec.size_m
    page_w = (w_m * 1000 + 2 * margin_mm) / MM_PER_INCH
    page_h = (h_m * 1000 + 2 * margin_mm) / MM_PER_INCH
    img = spec.image(px_per_square=200)
    fig = Figure(figsize=(page_w, page_h))
    mx, my = margin_mm / MM_PER_INCH / page_w, margin_mm / MM_PER_INCH / page_h
    ax = fig.add_axes((mx, my, 1 - 2 * mx, 1 - 2 * my))
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest", aspect="auto")
    ax.set_axis_off()
    fig.text(mx, my * 0.35, f"{spec.squares_x}x{spec.squares_y} ChArUco, square {spec.square_m * 1000:g} mm, "
             f"marker {spec.marker_m * 1000:g} mm, {spec.dictionary}  (print at 100 %)", fontsize=6)
    buf = io.BytesIO()
    fig.savefig(buf, format="pdf")
    return buf.getvalue()


__all__ = ["BOARD_KEYS", "BoardSpec", "aruco_dictionary", "board_pdf", "write_board_files"]
