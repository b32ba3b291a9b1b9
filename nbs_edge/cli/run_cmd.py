"""`nbs-edge run`: the whole method on real devices (config), sim twins (--mock) or a recorded capture (--replay)."""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import logging
import math
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from nbs_edge.config import NbsConfig, load_config
from nbs_edge.errors import ConfigError, NbsEdgeError
from nbs_edge.supervisor.session import SessionPaths, newest_session, read_state


def build_config(config: Path | None, mock: bool, scene: str | None, replay: Path | None,
                 steps: int | None) -> NbsConfig:
    """The run's config: file (or defaults), then the command-line overrides."""
    overrides: dict[str, Any] = {}
    if mock and replay:
        raise ConfigError("--mock and --replay are exclusive")
    if mock:
        overrides.update(camera={"type": "sim"}, arm={"type": "sim"},
                         priors={"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}})
    if replay is not None:
        if not replay.is_file():
            raise ConfigError(f"--replay: {replay} not found")
        overrides.update(camera={"type": "mcap_replay", "replay_file": str(replay)},
                         arm={"type": "mcap_replay", "replay_file": str(replay)},
                         priors={"mono_depth": {"type": "sim"}, "masks": {"type": "sim"}})
    if scene is not None:
        overrides["scene"] = {"name": scene}
    if steps is not None:
        overrides["train"] = {"steps": steps}
    return load_config(config, overrides)


def fit_schedule(cfg: NbsConfig) -> str | None:
    """Scale ``supervisor.select_every`` down when ``train.steps`` ends before the last selection would
    (``--steps`` below the schedule); returns the warning to print, None when the schedule fits."""
    sup, steps = cfg.supervisor, cfg.train.steps
    if sup.views_to_add == 0 or sup.select_every * sup.views_to_add < steps:
        return None
    every = max(1, steps // (sup.views_to_add + 1))
    msg = (f"warning: train.steps = {steps} ends before the selection schedule ({sup.views_to_add} views every "
           f"{sup.select_every} steps needs more than {sup.select_every * sup.views_to_add}); "
           f"supervisor.select_every scaled to {every}")
    cfg.supervisor.select_every = every
    return msg


def live_overrides(live: bool, host: str | None, port: int | None, viewer_port: int | None) -> dict[str, Any]:
    """The ``[live]`` config section the --live options set."""
    out: dict[str, Any] = {"enabled": True} if live else {}
    for key, value in (("host", host), ("port", port), ("viewer_port", viewer_port)):
        if value is not None:
            out[key] = value
    return out


def summary_table(out: Path, metrics: dict[str, Any]) -> Table:
    t = Table(title=f"nbs-edge run: {out}")
    t.add_column("figure")
    t.add_column("value", justify="right")

    def fmt(v: Any) -> str:
        return f"{v:.4f}" if isinstance(v, float) else str(v)

    def mm(v: Any) -> str:
        return f"{1e3 * v:.1f} mm" if isinstance(v, (int, float)) and math.isfinite(v) else "n/a"

    for key in ("psnr", "initial_psnr", "ssim", "d_abs", "d_abs_o", "views", "steps", "gaussians", "strategy",
                "overruns", "fallbacks"):
        if key in metrics:
            t.add_row(key, fmt(metrics[key]))
        if key == "d_abs_o":  # the object's geometry, in the unit people read it in
            t.add_row("D-ABS-O", mm(metrics.get("d_abs_o")))
            if "surface_error_m" in metrics:
                t.add_row("surface error", mm(metrics["surface_error_m"]))
    if "depth_mode" in metrics:
        t.add_row("depth_mode", str(metrics["depth_mode"]))
    return t


def session_folder(out: Path | None, runs_dir: Path | None, cfg: NbsConfig) -> tuple[Path, bool]:
    """(the run's session folder, whether to resume it).

    ``--runs-dir`` (systemd): the newest session under it if it is unfinished (resumed), else a new
    one named by the start time; ``--out``: exactly that folder; else a new one under ``supervisor.out_dir``.
    """
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    if out is not None:
        return out, False
    if runs_dir is None:
        return Path(cfg.supervisor.out_dir) / stamp, False
    newest = newest_session(runs_dir)
    if newest is not None and not read_state(SessionPaths(newest)).get("finished", False):
        return newest, True
    folder = runs_dir / stamp
    k = 1
    while folder.exists():  # two starts within one second
        folder, k = runs_dir / f"{stamp}-{k}", k + 1
    return folder, False


def with_credentials(cfg: NbsConfig, source: Path | None) -> NbsConfig:
    """A resumed session's config (which never holds secrets) with the arm's credentials of the original
    config file, when it had any and still exists; else they come from the environment as usual."""
    if source is None or not source.is_file():
        return cfg
    original = load_config(source)
    for key in ("username", "password"):
        if getattr(cfg.arm, key) is None and getattr(original.arm, key) is not None:
            setattr(cfg.arm, key, getattr(original.arm, key))
    return cfg


def run(config: Path | None = typer.Option(None, "--config", "-c", help="TOML config"),
        mock: bool = typer.Option(False, "--mock", help="sim twins on the default scene"),
        scene: str | None = typer.Option(None, "--scene", help="sim scene name (with --mock)"),
        replay: Path | None = typer.Option(None, "--replay", help="replay twins over a recorded capture (MCAP)"),
        out: Path | None = typer.Option(None, "--out", help="session folder (default: <supervisor.out_dir>/<time>)"),
        runs_dir: Path | None = typer.Option(None, "--runs-dir", help="a new session folder under DIR for each "
                                             "start, or the newest one resumed if it is unfinished (systemd)"),
        resume: Path | None = typer.Option(None, "--resume", help="continue the killed run in this session folder"),
        steps: int | None = typer.Option(None, "--steps", help="override train.steps"),
        quiet: bool = typer.Option(False, "--quiet", help="no progress display"),
        live: bool = typer.Option(False, "--live", help="serve the live view: Foxglove WebSocket + browser viewer "
                                  "(needs pip install 'nbs-edge[live]')"),
        live_port: int | None = typer.Option(None, "--live-port", help="Foxglove WebSocket port (default 8765)"),
        live_host: str | None = typer.Option(None, "--live-host", help="address the live view binds "
                                             "(default 127.0.0.1; 0.0.0.0: every interface)"),
        viewer_port: int | None = typer.Option(None, "--viewer-port", help="browser viewer port (default 8080)")) -> None:
    """Run Next Best Sense: initial views, priors, lifting, training, FisherRF selection, report."""
    from nbs_edge.supervisor.live_view import LiveView
    from nbs_edge.supervisor.runtime import Supervisor

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if out is not None and runs_dir is not None:
            raise ConfigError("--out and --runs-dir are exclusive")
        if resume is not None:
            state = read_state(SessionPaths(resume))  # ConfigError: not a session folder
            out_dir, resuming = resume, True
        else:
            cfg = build_config(config, mock, scene, replay, steps)
            out_dir, resuming = session_folder(out, runs_dir, cfg)
            state = read_state(SessionPaths(out_dir)) if resuming else {}
        source = config.resolve() if config is not None else None
        if resuming:
            if state.get("finished", False):
                typer.echo(f"{out_dir}: this session finished (step {state.get('step')}, "
                           f"{len(state.get('views', []))} views); nothing to resume")
                raise typer.Exit(0)
            source = Path(state["config_path"]) if state.get("config_path") else None
            cfg = with_credentials(load_config(out_dir / "config.toml"), source)
        extra = live_overrides(live, live_host, live_port, viewer_port)
        if extra:
            cfg.live = cfg.live.model_validate({**cfg.live.model_dump(), **extra})
        if steps is not None and (warning := fit_schedule(cfg)):
            typer.echo(warning, err=True)
        view = LiveView.start(cfg.live) if cfg.live.enabled else None  # a port in use fails here, before the run
    except NbsEdgeError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except ValueError as exc:  # pydantic: a bad --live-* value
        typer.echo(f"error: live view options: {exc}", err=True)
        raise typer.Exit(2) from None
    if view is not None:
        typer.echo(f"live view: {view.describe()}", err=True)
    try:
        sup = Supervisor(cfg, out_dir, resume=resuming, progress=not quiet, config_source=source, live=view)
        outcome = asyncio.run(sup.run())
    finally:
        if view is not None:
            view.close()
    console = Console()
    if sup.metrics:
        console.print(summary_table(out_dir, sup.metrics))
    console.print(f"report: {out_dir}  ({outcome.reason})")
    if outcome.exit_code != 0:
        typer.echo(f"error: {outcome.reason}", err=True)
    raise typer.Exit(outcome.exit_code)


def register(app: typer.Typer) -> None:
    app.command("run")(run)


def read_metrics(out_dir: Path) -> dict[str, Any]:
    return json.loads((out_dir / "metrics.json").read_text())
