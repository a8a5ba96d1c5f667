"""The run progress display renders the runner's events."""

from __future__ import annotations

import io

from rich.console import Console

from torcs_lab.experiments.progress import RunProgress


def test_progress_shows_steps_returns_and_final_status() -> None:
    buf = io.StringIO()
    console = Console(file=buf, width=200, force_terminal=False)
    with RunProgress(console, names=lambda rid: f"run{rid} mini/a") as prog:
        prog.sink({"type": "start", "run": 7, "total": 1000})
        prog.sink(
            {
                "type": "progress",
                "run": 7,
                "step": 500,
                "total": 1000,
                "fields": {"episode": 3, "track": "g-track-1", "last_return": 12.5},
            }
        )
        prog.sink(
            {
                "type": "progress",
                "run": 7,
                "step": 1000,
                "total": 1000,
                "fields": {
                    "episode": 4,
                    "track": "forza",
                    "last_return": 20.0,
                    "smoothed_return": 15.0,
                },
            }
        )
        prog.sink({"type": "end", "run": 7, "status": "failed", "error": "Boom: x\ntrace"})
        prog.sink({"type": "stale", "run": 8, "status": "queued"})
    out = buf.getvalue()
    assert "run7 mini/a" in out and "1,000/1,000" in out
    assert "ep 4" in out and "forza" in out and "smoothed 15.0" in out
    assert "run7 mini/a failed: Boom: x" in out and "trace" not in out.split("failed")[-1]
    assert "run8: its worker died; now queued (it resumes from its last checkpoint)" in out
