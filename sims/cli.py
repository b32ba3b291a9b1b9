"""`nbs-edge sim ...`: synthetic scenes, posed captures and the Kortex twin server.

The twins contribute this command group to the CLI (``registry.COMMAND_GROUPS``)."""

from __future__ import annotations

from pathlib import Path

import typer

from nbs_edge.config import load_config
from nbs_edge.errors import ConfigError, NbsEdgeError

app = typer.Typer(help="Simulated robot cell: scenes and posed captures.", no_args_is_help=True)


def parse_size(text: str) -> tuple[int, int]:
    """'160x120' -> (160, 120); ConfigError otherwise."""
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isdigit() or not h.isdigit() or int(w) <= 0 or int(h) <= 0:
        raise ConfigError(f"--size: expected WIDTHxHEIGHT such as 160x120, got {text!r}")
    return int(w), int(h)


def check_out_file(option: str, path: Path) -> None:
    """ConfigError unless ``path`` can be a new file: not a folder, in a folder that exists (none is created)."""
    if path.is_dir():
        raise ConfigError(f"{option} {path}: is a folder; give a file path such as {path / 'capture.mcap'}")
    if not path.parent.is_dir():
        raise ConfigError(f"{option} {path}: folder {path.parent} does not exist (create it first)")


@app.command("capture")
def capture(
    out: Path = typer.Option(..., "--out", "-o", help="MCAP file to write"),
    scene: str = typer.Option("bunny", "--scene", help="built-in scene: bunny, table, mirror-like, procedural"),
    views: int = typer.Option(6, "--views", "-n", min=1, help="training views"),
    eval_views: int = typer.Option(34, "--eval-views", min=0, help="held-out evaluation views (ground truth only)"),
    seed: int = typer.Option(0, "--seed", help="scene, pose and noise seed"),
    size: str = typer.Option("160x120", "--size", help="image size WIDTHxHEIGHT"),
    config: Path | None = typer.Option(None, "--config", "-c", help="TOML config (defaults when absent)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="no progress bar"),
    preview: Path | None = typer.Option(None, "--preview", help="also write a PNG contact sheet of the first views"),
) -> None:
    """Render a posed capture of a sim scene (training views + /gt ground truth + held-out eval views)."""
    try:
        width, height = parse_size(size)
        check_out_file("--out", out)
        if preview is not None:
            check_out_file("--preview", preview)
        cfg = load_config(config, {"camera": {"width": width, "height": height}})
        # unknown names fail here, listing the known ones
        from nbs_edge.sims.capture import write_capture
        from nbs_edge.sims.scenes import build_scene

        build_scene(scene, seed, cfg.scene.object_center)
        summary = write_capture(cfg, out, views, eval_views, scene=scene, seed=seed,
                                                             progress=not quiet, preview=preview)
    except NbsEdgeError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"{summary.path}: {summary.train_views} training + {summary.eval_views} eval views of "
               f"'{summary.scene}' (seed {summary.seed}) in {summary.seconds:.1f} s")


@app.command("scenes")
def scenes() -> None:
    """List the built-in scenes."""
    from nbs_edge.sims.scenes import known_scenes

    for name in known_scenes():
        typer.echo(name)


from nbs_edge.sims.cli_kortex import register as _register_kortex  # noqa: E402

_register_kortex(app)
