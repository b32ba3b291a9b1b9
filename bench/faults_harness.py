"""How a fault case runs: the case registry, a per-case work folder and log capture, and the probes that
watch an in-process Supervisor run (the order of the arm stop against closing the recording and the arm,
what was recorded when the fault was injected)."""

from __future__ import annotations

import asyncio
import json
import logging
import resource
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.faults_logic import FaultRow, Recorded, stopped_first
from bench.faults_tally import tally


@dataclass
class CaseContext:
    work: Path  # an empty folder of this case's own
    records: list[logging.LogRecord] = field(default_factory=list)

    def log_text(self) -> str:
        return "\n".join(f"{r.levelname} {r.name}: {r.getMessage()}" for r in self.records)


@dataclass(frozen=True)
class Case:
    name: str
    injected: str
    fn: Callable[[FaultRow, CaseContext], None]
    quick: bool  # part of the --quick subset
    group: str


CASES: list[Case] = []


def case(name: str, injected: str, *, quick: bool = False, group: str = "") -> Callable:
    """Register ``fn(row, ctx)``: it injects the fault, runs what meets it and fills ``row`` in."""

    def register(fn: Callable[[FaultRow, CaseContext], None]) -> Callable[[FaultRow, CaseContext], None]:
        if any(c.name == name for c in CASES):
            raise ValueError(f"fault case {name!r} registered twice")
        CASES.append(Case(name, injected, fn, quick, group or fn.__module__.rsplit("_", 1)[-1]))
        return fn

    return register


class _Collect(logging.Handler):
    def __init__(self, records: list[logging.LogRecord]) -> None:
        super().__init__(logging.DEBUG)
        self.records = records

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def _cpu_seconds() -> float:
    """CPU time (user + system) of this process and of the children it waited for: unlike wall time it
    hardly grows when other processes share the cores."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def run_case(c: Case, work_root: Path) -> FaultRow:
    """Run one case in a fresh folder; its log records are kept apart from the console. A case that
    raises is a broken row naming the error (whatever it had filled in is kept)."""
    row = FaultRow(c.name, c.injected)
    ctx = CaseContext(work_root / c.name)
    ctx.work.mkdir(parents=True, exist_ok=False)
    root = logging.getLogger()
    handler, level = _Collect(ctx.records), root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    t0, cpu0 = time.perf_counter(), _cpu_seconds()
    try:
        c.fn(row, ctx)
    except Exception as exc:  # noqa: BLE001 - a case that fails is a finding, not a crash of the matrix
        row.error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:300] if str(exc) else ''}"
    finally:
        row.seconds = time.perf_counter() - t0
        row.extra["cpu_seconds"] = round(_cpu_seconds() - cpu0, 2)
        root.removeHandler(handler)
        root.setLevel(level)
    (ctx.work / "log.txt").write_text(ctx.log_text() + "\n")
    return row


def cli(*args: str) -> tuple[int, str]:
    """``nbs-edge ARGS`` in this process: (exit code, output); an exception that escaped the command (a
    traceback for its user) is exit code -1."""
    from typer.testing import CliRunner

    from nbs_edge.cli.app import app

    res = CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})
    crashed = res.exception is not None and not isinstance(res.exception, SystemExit)
    return (-1 if crashed else res.exit_code), res.output


# --------------------------------------------------------------------------- in-process supervisor runs


def state_views(folder: Path) -> list[str]:
    """The views state.json lists as recorded (empty without a state file)."""
    try:
        return list(json.loads((folder / "state.json").read_text())["views"])
    except (OSError, ValueError, KeyError):
        return []


class RunProbe:
    """Watches one Supervisor run: the order of arm.stop / writer.close / arm.close, and what was recorded
    when ``mark_fault`` was called (views in state.json, messages handed to the writer)."""

    def __init__(self) -> None:
        self.order: list[str] = []
        self.sup: Any = None
        self.at_fault: Recorded | None = None
        self.fault_t: float | None = None  # time.monotonic() of the fault

    def hook(self, sup: Any) -> None:
        """The Supervisor's ``on_rig``: wrap the arm and, once it opens, the recording."""
        self.sup = sup
        arm = sup.arm
        for name in ("stop", "close"):
            orig = getattr(arm, name)

            def wrapped(*a: Any, _orig: Callable = orig, _name: str = name, **kw: Any) -> Any:
                self.order.append(f"arm.{_name}")
                return _orig(*a, **kw)

            setattr(arm, name, wrapped)
        open_recording = sup._open_recording

        def open_(run: Any) -> None:
            open_recording(run)
            close = run.writer.close

            def close_writer() -> None:
                self.order.append("writer.close")
                close()

            run.writer.close = close_writer

        sup._open_recording = open_

    def mark_fault(self) -> None:
        """Called by the injector as it injects: what is recorded at this moment."""
        if self.at_fault is not None:
            return
        self.fault_t = time.monotonic()
        self.order.append("fault")
        sup = self.sup
        writer = sup.state.writer if sup is not None and sup.state is not None else None
        name = writer.path.name if writer is not None else "session.mcap"
        self.at_fault = Recorded(messages={name: writer.messages_written if writer is not None else 0},
                                 views=state_views(sup.paths.root) if sup is not None else [], touches=0)
        if writer is not None:  # messages of earlier files (a resumed run) count as they are on disk
            earlier = tally(sup.paths.root)
            assert earlier.messages is not None
            self.at_fault.messages = {**{k: v for k, v in earlier.messages.items() if k != name},
                                      **self.at_fault.messages}

    def arm_stopped_first(self) -> bool | None:
        """The arm stop came after the fault and before the recording or the arm was closed."""
        order = self.order[self.order.index("fault"):] if "fault" in self.order else self.order
        return stopped_first(order, "arm.stop", ("writer.close", "arm.close"))


def supervise(cfg: Any, out: Path, *hooks: Callable[[Any], None], resume: bool = False) -> tuple[Any, Any]:
    """Run a Supervisor in this process (no progress bar) with ``hooks`` called on the rig, in order."""
    from nbs_edge.supervisor.runtime import Supervisor

    def on_rig(sup: Any) -> None:
        for h in hooks:
            h(sup)

    sup = Supervisor(cfg, out, resume=resume, progress=False, on_rig=on_rig)
    return sup, asyncio.run(sup.run())


def inject_before_round(probe: RunProbe, inject: Callable[[Any], Awaitable[None]],
                        rounds: tuple[int, ...] = (0,)) -> Callable[[Any], None]:
    """An on_rig hook: ``await inject(sup)`` as selection round k in ``rounds`` starts (marking the fault)."""

    def hook(sup: Any) -> None:
        orig = sup._acquisition_round

        async def round_(k: int) -> None:
            if k in rounds:
                probe.mark_fault()
                await inject(sup)
            await orig(k)

        sup._acquisition_round = round_

    return hook


def fill_from_probe(row: FaultRow, probe: RunProbe, out: Path, outcome: Any) -> None:
    """The common part of a faulted in-process run: exit code, the stop order, before (at the fault) and
    after (the folder as the independent reader finds it)."""
    row.exit_code = outcome.exit_code
    row.arm_stopped_first = probe.arm_stopped_first()
    row.before = probe.at_fault or Recorded(messages={}, views=[], touches=0)
    row.after = tally(out)
    row.detail = outcome.reason[:300]
    row.extra["order"] = probe.order
