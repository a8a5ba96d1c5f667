"""CLI start-up: the reading commands import neither torch nor plotnine unless they need
them (``compare`` imports plotnine only when it draws), ``--help`` not even pandas or
SQLAlchemy. Checked in a fresh interpreter, since this test process has imported them all.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from cli_helpers import invoke

# Runs the given commands one after the other in one fresh interpreter, and after each
# says which of the heavy modules are imported by then.
SCRIPT = """
import json, sys
from typer.testing import CliRunner
from torcs_lab.cli import app

heavy = ("torch", "plotnine", "pandas", "sqlalchemy")
out = []
for args in json.loads(sys.argv[1]):
    res = CliRunner().invoke(app, args)
    out.append({"args": args, "code": res.exit_code, "output": res.output,
                "loaded": [m for m in heavy if m in sys.modules]})
print(json.dumps(out))
"""


def _loaded_after(commands: list[list[str]], cwd: Path) -> list[dict]:  # type: ignore[type-arg]
    proc = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(commands)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout.splitlines()[-1])
    for r in results:
        assert r["code"] == 0, r
    return results


def test_help_imports_nothing_heavy(workdir: Path) -> None:
    (r,) = _loaded_after([["--help"]], workdir)
    assert r["loaded"] == [] and "Commands:" in r["output"]


def test_reading_commands_import_neither_torch_nor_plotnine(workdir: Path) -> None:
    invoke("run", "single-vs-multi-track", "--seeds", "0")  # run1, run2: episodes
    invoke("queue", "single-vs-multi-track", "--seeds", "1")  # run3, run4: none yet
    light = [["runs"], ["show", "run1"], ["export", "run1"], ["compare", "run3", "run4"],
             ["cancel", "run4"], ["db", "upgrade"], ["db", "--help"], ["report", "--help"]]
    results = _loaded_after([*light, ["compare", "run1", "run2"]], workdir)
    for r in results[:-1]:
        assert "torch" not in r["loaded"] and "plotnine" not in r["loaded"], r["args"]
    assert "no episodes yet: no overlay plot" in results[3]["output"]
    # compare of runs with episodes draws the overlay: plotnine now, still no torch
    assert "overlay: " in results[-1]["output"]
    assert "plotnine" in results[-1]["loaded"] and "torch" not in results[-1]["loaded"]


def test_runs_and_show_import_neither_pandas_nor_alembic(workdir: Path) -> None:
    """`runs` and `show` read the runs row and SQL aggregates (no pandas) and check the
    schema by plain SQL (Alembic only when a migration has to run); on a SQLite file at
    the head, through sqlite3 (torcs_lab.db.direct): no SQLAlchemy either."""
    invoke("run", "single-vs-multi-track", "--seeds", "0")
    first, second = _loaded_after([["runs"], ["show", "run1"]], workdir)
    assert first["loaded"] == [] and second["loaded"] == [], (first, second)
    assert "run1" in first["output"] and "evaluations" not in first["output"]
    assert "resolved config" in second["output"]
    proc = subprocess.run([sys.executable, "-c", SCRIPT.replace(
        '("torch", "plotnine", "pandas", "sqlalchemy")', '("alembic", "pydantic")'),
        json.dumps([["runs"]])], cwd=workdir, capture_output=True, text=True, timeout=300)
    (r,) = json.loads(proc.stdout.splitlines()[-1])
    assert r["code"] == 0 and "alembic" not in r["loaded"], r
