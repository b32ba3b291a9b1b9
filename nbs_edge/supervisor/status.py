"""The run's status while it trains: a rich progress line, and ``STATUS=`` lines for systemd."""

from __future__ import annotations

import time
from typing import Any

STATUS_PERIOD_S = 5.0  # sd_notify STATUS lines at most this often


class StatusDisplay:
    """``with StatusDisplay(supervisor, total) as s: ... s.update(step, result)`` (from the training thread)."""

    def __init__(self, supervisor: Any, total: int) -> None:
        self.sup = supervisor
        self.total = total
        self._progress: Any = None
        self._task: Any = None
        self._last_status = 0.0

    def __enter__(self) -> StatusDisplay:
        if self.sup.progress:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._progress = Progress(TextColumn("[bold]train"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                                      TextColumn("{task.fields[status]}"), TimeElapsedColumn(), transient=False)
            self._progress.__enter__()
            self._task = self._progress.add_task("train", total=self.total, completed=self.sup.state.step(), status="")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)

    def text(self, step: int, result: Any) -> str:
        stats, trainer = self.sup.stats, self.sup.trainer
        sel = f"{stats.selection_s[-1]:.2f}s" if stats.selection_s else "-"
        views = len(trainer.views) if trainer is not None else 0
        return f"step {step}/{self.total} | loss {result.loss:.4f} | G {result.num_gaussians} | views {views} | sel {sel}"

    def update(self, step: int, result: Any) -> None:
        now = time.monotonic()
        if self.sup.notifier.enabled and now - self._last_status >= STATUS_PERIOD_S:
            self._last_status = now
            self.sup.notifier.status(self.text(step, result))
        if self._progress is not None and step % 5 == 0:
            self._progress.update(self._task, completed=step, status=self.text(step, result).split(" | ", 1)[1])
