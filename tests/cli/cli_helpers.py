"""Helpers of the CLI tests: invoke a command, read the rich tables it prints back into
rows (tests assert on cell values), the returns the stand-in trainer records."""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from torcs_lab.cli import app

STANDIN_FILE = Path(__file__).parents[1] / "experiments" / "standin_trainer.py"
STANDIN = f"{STANDIN_FILE}:StandInTrainer"
runner = CliRunner()


def invoke(*args: str, code: int | None = 0) -> Any:
    """Run ``torcs-lab ARGS`` in-process; checks the exit code unless ``code`` is None."""
    res = runner.invoke(app, list(args))
    if code is not None:
        assert res.exit_code == code, (res.output, res.exception)
    return res


def _standin() -> Any:
    spec = importlib.util.spec_from_file_location("standin_trainer_for_cli", STANDIN_FILE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def fake_return(seed: int, index: int, center: float = 1.0) -> float:
    """The return the stand-in trainer records for episode ``index`` of a seed."""
    return _standin().fake_return(seed, index, center)


@dataclass
class Table:
    title: str
    columns: list[str]
    rows: list[dict[str, str]] = field(default_factory=list)

    def column(self, name: str) -> list[str]:
        return [r[name] for r in self.rows]

    def row(self, **match: str) -> dict[str, str]:
        found = [r for r in self.rows if all(r[k] == v for k, v in match.items())]
        assert len(found) == 1, f"{len(found)} rows of {self.title!r} match {match}: {self.rows}"
        return found[0]


def _cells(line: str, sep: str) -> list[str]:
    return [c.strip() for c in line.strip()[1:-1].split(sep)]


def tables(output: str) -> list[Table]:
    """Every table in ``output``, in order. A cell spread over several lines (an explicit
    newline in it) comes back joined with newlines."""
    out: list[Table] = []
    lines = output.splitlines()
    title = ""
    header: list[list[str]] = []
    current: Table | None = None
    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith("┏"):
            title = lines[i - 1].strip() if i > 0 and lines[i - 1].strip() else ""
            header = []
        elif s.startswith("┃"):
            header.append(_cells(s, "┃"))
        elif s.startswith("┡"):
            cols = [" ".join(p for p in parts if p) for parts in zip(*header, strict=True)]
            current = Table(title, cols)
            out.append(current)
        elif s.startswith("│") and current is not None:
            cells = _cells(s, "│")
            if current.rows and not cells[0]:  # continuation of the previous row
                prev = current.rows[-1]
                for col, c in zip(current.columns, cells, strict=True):
                    if c:
                        prev[col] = f"{prev[col]}\n{c}" if prev[col] else c
            else:
                current.rows.append(dict(zip(current.columns, cells, strict=True)))
        elif s.startswith("└"):
            current = None
    return out


def table(output: str, title: str | None = None) -> Table:
    """The one table of ``output`` (or the one titled ``title``)."""
    found = [t for t in tables(output) if title is None or t.title == title]
    assert len(found) == 1, f"{len(found)} tables titled {title!r} in:\n{output}"
    return found[0]
