"""PLY export/import in the standard 3DGS layout (the one INRIA's viewer, SuperSplat, etc. read).

One ``vertex`` element, binary little-endian, all ``float`` (float32) properties in this order::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 .. f_rest_{3(K-1)-1} opacity scale_0 scale_1 scale_2
    rot_0 rot_1 rot_2 rot_3 [extra_0 .. extra_{E-1}]

``f_rest`` is channel-major as in 3DGS (``f_rest[c * (K-1) + k]`` = band coefficient k of colour c),
``opacity`` is the logit, ``scale_*`` the log scales, ``rot_*`` the quaternion (w, x, y, z), normals 0.
Extra channels (object-mask logits) are additional properties that viewers ignore. ``comment``
header lines (the frame the positions are in) are written before the element and skipped on reading.
The round trip is bit-exact (at the degree written: a lower ``sh_degree`` drops the higher bands).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from nbs_edge.errors import DataError
from nbs_edge.splat.model import Gaussians


def property_names(sh_degree: int, extra_channels: int) -> list[str]:
    """Vertex property names of the 3DGS layout for this SH degree and number of extra channels."""
    k = (sh_degree + 1) ** 2
    return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
            + [f"f_rest_{i}" for i in range(3 * (k - 1))]
            + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
            + [f"extra_{i}" for i in range(extra_channels)])


def header(num: int, names: list[str], comments: Sequence[str] = ()) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments), f"element vertex {num}"]
    lines += [f"property float {n}" for n in names]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def save_ply(model: Gaussians, path: str | Path, sh_degree: int | None = None, comments: Sequence[str] = ()) -> Path:
    """Write ``model`` to ``path`` (parents created) with SH bands up to ``sh_degree`` (default: all of the
    model's; give the degree trained so far so untrained bands are not shipped) and header ``comments``."""
    path = Path(path)
    degree = model.sh_degree if sh_degree is None else int(sh_degree)
    if not 0 <= degree <= model.sh_degree:
        raise DataError(f"PLY {path}: SH degree {degree} outside 0..{model.sh_degree} (the model's)")
    if any("\n" in c or "\r" in c for c in comments):
        raise DataError(f"PLY {path}: a header comment must be one line")
    n, e = model.num_gaussians, model.num_extras
    names = property_names(degree, e)
    p = {k: v.detach().cpu().float().numpy() for k, v in model.params.items()}
    k = (degree + 1) ** 2
    cols = [p["means"], np.zeros((n, 3), np.float32), p["sh0"].reshape(n, 3),
            p["shN"][:, : k - 1].transpose(0, 2, 1).reshape(n, 3 * (k - 1)), p["opacities"].reshape(n, 1),
            p["scales"], p["quats"], p["extras"].reshape(n, e)]
    data = np.concatenate(cols, axis=1).astype("<f4")
    assert data.shape[1] == len(names)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(header(n, names, comments))
        f.write(np.ascontiguousarray(data).tobytes())
    return path


def _parse_header(raw: bytes, where: str) -> tuple[int, list[str], int]:
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise DataError(f"{where}: not a PLY file (missing 'ply' magic or 'end_header')")
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise DataError(f"{where}: only binary_little_endian PLY is supported")
    num, names, in_vertex = -1, [], False
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "element":
            in_vertex = parts[1] == "vertex"
            if in_vertex:
                num = int(parts[2])
            elif num >= 0:
                raise DataError(f"{where}: elements after 'vertex' are not supported")
        elif parts[0] == "property" and in_vertex:
            if parts[1] not in ("float", "float32") or len(parts) != 3:
                raise DataError(f"{where}: property '{line}' is not a float scalar")
            names.append(parts[2])
    if num < 0:
        raise DataError(f"{where}: no vertex element")
    return num, names, end + len(b"end_header\n")


def load_ply(path: str | Path) -> Gaussians:
    """Read a 3DGS PLY (ours or any standard one, degree 0..3) into a Gaussians; DataError on bad files."""
    path = Path(path)
    where = f"PLY {path}"
    if not path.is_file():
        raise DataError(f"{where}: file not found")
    raw = path.read_bytes()
    num, names, offset = _parse_header(raw, where)
    n_rest = sum(1 for n in names if n.startswith("f_rest_"))
    k = n_rest // 3 + 1
    degree = round(math.sqrt(k)) - 1
    if n_rest % 3 or (degree + 1) ** 2 != k or not 0 <= degree <= 3:
        raise DataError(f"{where}: {n_rest} f_rest properties do not match an SH degree 0..3")
    e = sum(1 for n in names if n.startswith("extra_"))
    required = property_names(degree, e)
    missing = [n for n in required if n not in names and n not in ("nx", "ny", "nz")]
    if missing:
        raise DataError(f"{where}: missing properties {missing[:6]}")
    dtype = np.dtype([(n, "<f4") for n in names])
    if len(raw) - offset < num * dtype.itemsize:
        raise DataError(f"{where}: truncated, {num} vertices need {num * dtype.itemsize} bytes, "
                        f"found {len(raw) - offset}")
    v = np.frombuffer(raw, dtype=dtype, count=num, offset=offset)

    def cols(fields: list[str]) -> torch.Tensor:
        if not fields:
            return torch.zeros(num, 0)
        return torch.from_numpy(np.stack([v[f] for f in fields], axis=1).astype(np.float32).reshape(num, len(fields)))

    rest = cols([f"f_rest_{i}" for i in range(n_rest)]).reshape(num, 3, k - 1).transpose(1, 2)
    params = {"means": cols(["x", "y", "z"]), "sh0": cols(["f_dc_0", "f_dc_1", "f_dc_2"]).reshape(num, 1, 3),
              "shN": rest.contiguous(), "opacities": cols(["opacity"]).reshape(num),
              "scales": cols(["scale_0", "scale_1", "scale_2"]), "quats": cols([f"rot_{i}" for i in range(4)]),
              "extras": cols([f"extra_{i}" for i in range(e)])}
    return Gaussians(params, sh_degree=degree)
