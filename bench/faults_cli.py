"""CLI misuse (issue 18 item 8): a non-UTF-8 config, an output that is a folder or in a missing folder, a
recover into a folder, infinite or absurd values. Each must exit 2 with one line naming what and where,
never a traceback, and create nothing."""

from __future__ import annotations

from pathlib import Path

from bench.faults_harness import CaseContext, case, cli
from bench.faults_logic import FaultRow


def one_line(out: str) -> bool:
    return "Traceback" not in out and len([ln for ln in out.splitlines() if ln.strip()]) == 1


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _expect_rc2(row: FaultRow, ctx: CaseContext, commands: dict[str, list[str]], needles: dict[str, list[str]],
                lines: str = "one line") -> None:
    """Run each command; the row's exit code is the first one that is not 2 (else 2). ``lines``: "one line",
    or "no traceback" where a config error lists each of its problems on a line of its own."""
    files = _files(ctx.work)
    codes = []
    for label, args in commands.items():
        rc, out = cli(*args)
        codes.append(rc)
        shape = one_line(out) if lines == "one line" else "Traceback" not in out
        row.checks[f"{label}: rc 2, {lines}"] = rc == 2 and shape
        row.checks[f"{label}: says what and where"] = all(n in out for n in needles[label])
        row.detail += f"{label}: {out.strip().splitlines()[0][:140] if out.strip() else '(nothing)'}; "
    row.checks["nothing created"] = _files(ctx.work) == files
    row.exit_code, row.expected_exit = next((c for c in codes if c != 2), 2), (2,)


@case("cli-non-utf8-config", "a Latin-1 config file to config check, config show, sim capture and run",
      quick=True, group="cli")
def cli_non_utf8(row: FaultRow, ctx: CaseContext) -> None:
    cfg = ctx.work / "c.toml"
    cfg.write_bytes("[camera]\nid = 'kamera-\u00e4'\n".encode("latin-1"))
    out = str(ctx.work / "o.mcap")
    cmds = {"config check": ["config", "check", str(cfg)], "config show": ["config", "show", "--config", str(cfg)],
            "sim capture": ["sim", "capture", "--out", out, "--config", str(cfg), "-q"],
            "run": ["run", "--config", str(cfg), "--out", str(ctx.work / "s"), "--quiet"]}
    _expect_rc2(row, ctx, cmds, {k: ["not UTF-8", str(cfg)] for k in cmds})


@case("cli-output-paths", "sim capture --out a folder, --out in a missing folder; record recover into a folder "
      "and into a missing folder", quick=True, group="cli")
def cli_output_paths(row: FaultRow, ctx: CaseContext) -> None:
    from tests.recording.session_builder import build_session

    src = build_session(ctx.work / "s.mcap", n_views=2).path
    (ctx.work / "existing").mkdir()
    missing = ctx.work / "nonexistent" / "dir"
    cmds = {"capture into a folder": ["sim", "capture", "--out", str(ctx.work / "existing"), "-n", "1", "-q"],
            "capture in a missing folder": ["sim", "capture", "--out", str(missing / "x.mcap"), "-n", "1", "-q"],
            "recover into a folder": ["record", "recover", str(src), str(ctx.work / "existing")],
            "recover in a missing folder": ["record", "recover", str(src), str(missing / "o.mcap")]}
    _expect_rc2(row, ctx, cmds, {"capture into a folder": ["is a folder"],
                                 "capture in a missing folder": ["does not exist", str(missing)],
                                 "recover into a folder": ["is a folder"],
                                 "recover in a missing folder": ["does not exist"]})


@case("cli-absurd-values", "run --config with fps = inf, steps = 1e12, a 100000x100000 image, move_timeout_s = inf",
      quick=True, group="cli")
def cli_absurd_values(row: FaultRow, ctx: CaseContext) -> None:
    cases = {"camera.fps": "[camera]\nfps = inf", "train.steps": "[train]\nsteps = 1e12",
             "camera.width": "[camera]\nwidth = 100000\nheight = 100000",
             "supervisor.budgets.move_timeout_s": "[supervisor.budgets]\nmove_timeout_s = inf"}
    cmds, needles = {}, {}
    for field, toml in cases.items():
        f = ctx.work / f"{field}.toml"
        f.write_text(toml + "\n")
        cmds[field] = ["run", "--config", str(f), "--out", str(ctx.work / f"out-{field}"), "--quiet"]
        needles[field] = [f"{field}:"]
    _expect_rc2(row, ctx, cmds, needles, lines="no traceback")
