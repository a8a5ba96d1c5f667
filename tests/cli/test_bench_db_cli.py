"""``torcs-lab bench db`` through CliRunner: the wrapper around torcs_lab.db.bench. The
command timings are faked here (each is a fresh CLI process; the real ones take a minute);
the synthetic databases are built for real, tiny."""

from __future__ import annotations

import json

import pytest
from cli_helpers import invoke

from torcs_lab.db import bench as db_bench

COMMANDS = ["help", "runs", "show", "compare", "report_figure_6", "export"]


@pytest.fixture
def fake_timing(monkeypatch: pytest.MonkeyPatch) -> list[list[str]]:
    timed: list[list[str]] = []

    def time_command(args, repeats, cwd):  # type: ignore[no-untyped-def]
        timed.append(args)
        return {"median_s": 0.5 if "--help" in args else 1.0, "times_s": [1.0] * repeats,
                "peak_rss_mb": 100.0}

    monkeypatch.setattr(db_bench, "time_command", time_command)
    return timed


def test_bench_db_json(fake_timing: list[list[str]]) -> None:
    res = invoke("bench", "db", "--runs", "8", "--episodes", "400", "--small-episodes", "80",
                 "--repeats", "2", "--json")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["settings"] == {"runs": 8, "episodes": 400, "small_episodes": 80, "repeats": 2}
    assert set(out["machine"]) == {"cpu", "cores", "python", "torch", "load_avg_1m"}
    assert (out["sqlite"]["episodes"], out["sqlite_small"]["episodes"]) == (400, 80)
    assert list(out["sqlite"]["commands"]) == COMMANDS
    assert out["growth_vs_small"] == {c: 1.0 for c in COMMANDS}
    assert len(fake_timing) == 2 * len(COMMANDS)


def test_bench_db_text(fake_timing: list[list[str]]) -> None:
    res = invoke("bench", "db", "--runs", "8", "--episodes", "200", "--small-episodes", "80",
                 "--repeats", "1")
    lines = res.stdout.splitlines()
    assert lines[0].startswith("machine: ")
    assert lines[1] == "sqlite_small: 8 runs, 80 episodes, built in " + lines[1].split()[-2] + " s"
    assert "  help             median   0.50 s  peak    100 MiB" in lines
    assert lines[-1] == "growth large/small: " + ", ".join(f"{c} 1.00x" for c in COMMANDS)
    res = invoke("bench", "db", "--runs", "0", code=2)
    assert "Invalid value for '--runs'" in res.stderr
