"""`nbs-edge plan fk|ik`: Gen3 end_effector_link pose in the base frame and its inverse (JSON on stdout)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer

from nbs_edge.config import load_config
from nbs_edge.errors import DataError

app = typer.Typer(help="Gen3 kinematics: forward and inverse, for reachability checks.", no_args_is_help=True)

# negative numbers are values, not options
_NUMBERS = {"ignore_unknown_options": True, "allow_interspersed_args": False}


def _kinematics(config: Path | None):
    from nbs_edge.planning.kinematics import Gen3Kinematics
    from nbs_edge.splat.threads import apply_thread_config

    cfg = load_config(config)
    apply_thread_config(cfg.splat)  # this command's entry point: torch's threads as the runtime sets them
    return Gen3Kinematics.from_config(cfg)


def _floats(values: list[str], n: int, what: str) -> np.ndarray:
    if len(values) != n:
        raise typer.BadParameter(f"expected {n} numbers ({what}), got {len(values)}")
    try:
        out = np.array([float(v) for v in values], dtype=np.float64)
    except ValueError as exc:
        raise typer.BadParameter(f"{what}: {exc}") from None
    if not np.all(np.isfinite(out)):
        raise typer.BadParameter(f"{what}: values must be finite")
    return out


@app.command("fk", context_settings=_NUMBERS)
def fk(q: list[str] = typer.Argument(..., help="Q1 .. Q7 joint angles (rad)"),
       config: Path | None = typer.Option(None, "--config", "-c", help="TOML config (defaults when absent)")) -> None:
    """Print {"xyz", "quat_xyzw"} of end_effector_link (no tool) in the base frame."""
    from nbs_edge.geometry import matrix_to_quat

    T = _kinematics(config).fk(_floats(q, 7, "Q1..Q7 in rad"))[0]
    typer.echo(json.dumps({"xyz": T[:3, 3].tolist(), "quat_xyzw": matrix_to_quat(T[:3, :3]).tolist()}))


@app.command("ik", context_settings=_NUMBERS)
def ik(pose: list[str] = typer.Argument(..., help="X Y Z (m) QX QY QZ QW of end_effector_link in the base frame"),
       config: Path | None = typer.Option(None, "--config", "-c", help="TOML config (defaults when absent)")) -> None:
    """Print {"feasible", "q" (7 rad or null), "err_pos_m", "err_rot_rad"}; exit 0 either way."""
    from nbs_edge.geometry import make_pose, quat_to_matrix

    v = _floats(pose, 7, "X Y Z QX QY QZ QW")
    try:
        T = make_pose(quat_to_matrix(v[3:]), v[:3])
    except DataError as exc:
        raise typer.BadParameter(str(exc)) from None
    res = _kinematics(config).ik(T)
    feasible = bool(res.feasible[0])
    typer.echo(json.dumps({"feasible": feasible, "q": res.q[0].tolist() if feasible else None,
                           "err_pos_m": float(res.err_pos[0]), "err_rot_rad": float(res.err_rot[0])}))
