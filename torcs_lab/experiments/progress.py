"""A rich progress display for runs: steps, steps/s, ETA, last and smoothed return."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    Progress,
    ProgressColumn,
    Task,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.text import Text


class _SpeedColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{task.speed:,.0f} steps/s" if task.speed else "- steps/s", style="cyan")


class _StepsColumn(ProgressColumn):
    def render(self, task: Task) -> Text:
        return Text(f"{int(task.completed):,}/{int(task.total or 0):,}", style="green")


class RunProgress:
    """Feed it runner events (``sink``); one bar per run."""

    def __init__(
        self,
        console: Console | None = None,
        names: Callable[[int], str] | None = None,
    ):
        self.console = console or Console(stderr=True)
        self._names = names or (lambda rid: f"run{rid}")
        self._tasks: dict[int, TaskID] = {}
        self._info: dict[int, str] = {}
        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            _StepsColumn(),
            _SpeedColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
            console=self.console,
            transient=False,
        )

    def __enter__(self) -> RunProgress:
        self.progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()

    def _task(self, rid: int, total: int | None = None) -> TaskID:
        if rid not in self._tasks:
            self._tasks[rid] = self.progress.add_task(
                self._names(rid), total=total or 1, info="starting"
            )
        return self._tasks[rid]

    def sink(self, ev: dict[str, Any]) -> None:
        kind = ev.get("type")
        rid = ev.get("run")
        if kind == "start" and rid is not None:
            t = self._task(rid, ev.get("total"))
            self.progress.update(
                t, total=ev.get("total"), info="resuming" if ev.get("resume") else "starting"
            )
        elif kind == "progress" and rid is not None:
            t = self._task(rid, ev.get("total"))
            f = ev.get("fields", {})
            info = []
            if "episode" in f:
                info.append(f"ep {f['episode']}")
            if "track" in f:
                info.append(str(f["track"]))
            last = f.get("last_return")
            if isinstance(last, int | float):
                # the trainer's smoothed return (mean of the last SMOOTHING_EPISODES), the
                # same number `runs` and `show` print later
                s = f.get("smoothed_return")
                info.append(f"return {last:,.1f}" + (
                    f" (smoothed {s:,.1f})" if isinstance(s, int | float) else ""))
            self._info[rid] = "  ".join(info)
            self.progress.update(t, completed=ev["step"], total=ev["total"], info=self._info[rid])
        elif kind == "end" and rid is not None:
            t = self._task(rid)
            style = {"done": "green", "failed": "red", "cancelled": "yellow"}.get(
                ev.get("status", ""), "white"
            )
            last = self._info.get(rid, "")
            self.progress.update(t, info=f"{last}  [{style}]{ev.get('status')}[/{style}]")
            if ev.get("status") == "failed" and ev.get("error"):
                first = str(ev["error"]).splitlines()[0]
                self.console.print(f"[red]{self._names(rid)} failed: {first}[/red]")
        elif kind == "stale" and rid is not None:
            self.console.print(
                f"[yellow]run{rid}: its worker died; now {ev.get('status')}"
                + (" (it resumes from its last checkpoint)" if ev.get("status") == "queued"
                   else "") + "[/yellow]",
                highlight=False,
            )
        elif kind == "resumed" and rid is not None:
            self.console.print(
                f"{self._names(rid)}: resuming from its checkpoint at episode "
                f"{ev.get('episode')}, step {ev.get('step'):,}",
                highlight=False,
            )
        elif kind == "warning":
            who = f"{self._names(rid)}: " if rid is not None else ""
            self.console.print(f"[yellow]warning:[/yellow] {escape(who + str(ev.get('message')))}",
                               highlight=False, soft_wrap=True)
