"""``runs``, ``show``, ``compare``, ``report``, ``export`` and ``db upgrade`` through Typer's
CliRunner, on a real SQLite file filled by the stand-in trainer."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import fake_return, invoke, table

from torcs_lab import db
from torcs_lab.common.records import EvaluationRecord

EPISODES = 8  # 4000 steps in episodes of 500 (CLI_TOML's figure-3 experiment)


@pytest.fixture
def filled(workdir: Path) -> Path:
    """Figure 3's four runs trained by the stand-in trainer (run1 one-track s0, run2
    one-track s1, run3 five-tracks s0, run4 five-tracks s1), an evaluation of run1 and a
    built-in robot's lap on g-track-1."""
    invoke("run", "single-vs-multi-track", "--workers", "1")
    engine = db.open_engine()
    db.record_evaluation(
        engine, 1, EvaluationRecord("ckpt-final.pt", "g-track-2", 1, 2500.0, [95.0], 0, 0.0)
    )
    db.record_baseline(
        engine, driver="inferno", track="g-track-1", car="car1-trb1", laps=1, lap_times_s=[60.0]
    )
    return workdir


def test_runs_table(filled: Path) -> None:
    t = table(invoke("runs").stdout, "runs")
    assert t.columns == ["run", "experiment", "variant", "seed", "status", "steps", "episodes",
                         "last return", "smoothed (20)", "config"]
    assert t.column("run") == ["run1", "run2", "run3", "run4"]
    assert t.column("variant") == ["one-track", "one-track", "five-tracks", "five-tracks"]
    assert t.column("seed") == ["0", "1", "0", "1"]
    assert set(t.column("status")) == {"done"} and set(t.column("steps")) == {"4,000/4,000"}
    assert set(t.column("episodes")) == {str(EPISODES)}
    assert t.row(run="run2")["last return"] == f"{fake_return(1, EPISODES - 1):,.1f}"
    last20 = [fake_return(1, i) for i in range(EPISODES)][-20:]
    assert t.row(run="run2")["smoothed (20)"] == f"{sum(last20) / len(last20):,.1f}"
    hashes = {r.name: r.config_hash[:8] for r in db.list_runs(db.open_engine())}
    assert dict(zip(t.column("run"), t.column("config"), strict=True)) == hashes
    only = table(invoke("runs", "-e", "single-vs-multi-track", "-s", "done").stdout, "runs")
    assert only.rows == t.rows
    res = invoke("runs", "--status", "bogus", code=2)
    assert "'bogus' is not one of 'queued', 'running', 'done', 'failed', 'cancelled'" in (
        res.stderr)


def test_show(filled: Path) -> None:
    out = invoke("show", "run1", "--last", "4").stdout
    lines = out.splitlines()
    info = db.get_run(db.open_engine(), "run1")
    assert lines[0] == (f"run1  single-vs-multi-track / one-track / seed 0  status done  "
                        f"config {info.config_hash}")
    returns = [fake_return(0, i) for i in range(EPISODES)]
    assert (f"steps 4,000/4,000  episodes {EPISODES}  final return {returns[-1]:,.1f}  "
            f"best {max(returns):,.1f}  smoothed (last 4) {sum(returns[-4:]) / 4:,.1f}") in out
    # odd episodes complete a lap of 90.0 - 0.1 * index s; inferno's lap is 60 s
    assert "best lap g-track-1: 89.30 s (1.49x inferno)" in lines
    spark = next(line for line in lines if line.startswith("returns  "))
    assert len(spark.split()[1]) == EPISODES
    config = json.loads(out[out.index("{"):])
    assert config == info.config.model_dump(mode="json")
    res = invoke("show", "run99", code=2)
    assert "no run run99" in res.stderr


def test_compare(filled: Path) -> None:
    res = invoke("compare", "run1", "run3", "--threshold", "100", "--out", str(filled / "cmp"))
    t = table(res.stdout, "compare")
    assert t.column("run") == ["run1", "run3"]
    assert t.column("experiment/variant") == ["single-vs-multi-track/one-track",
                                              "single-vs-multi-track/five-tracks"]
    assert t.row(run="run1")["final"] == f"{fake_return(0, EPISODES - 1):,.1f}"
    assert t.row(run="run1")["best laps"] == "g-track-1 89.30s (1.49x robot)"
    assert "steps to 100.0" in t.columns
    assert res.stdout.splitlines()[-1] == f"overlay: {filled / 'cmp.png'}, {filled / 'cmp.pdf'}"
    assert (filled / "cmp.png").stat().st_size > 1000 and (filled / "cmp.pdf").exists()
    res = invoke("compare", "run1", "runX", code=2)
    assert "bad run name 'runX'" in res.stderr
    res = invoke("compare", "run1", "run9", code=2)
    assert "no run run9" in res.stderr


def test_compare_counts_a_repeated_run_once(filled: Path) -> None:
    res = invoke("compare", "run2", "run1", "run2", "--x", "episodes")
    assert res.stdout.splitlines()[0] == (
        "note: run2 given more than once; each run is compared once")
    assert table(res.stdout, "compare").column("run") == ["run2", "run1"]
    assert (filled / "results" / "figures" / "compare-run2-run1.png").is_file()


@pytest.mark.parametrize("runs", [["run1"], ["run1", "run1"], ["run1", "1"]])
def test_compare_refuses_fewer_than_two_runs(filled: Path, runs: list[str]) -> None:
    res = invoke("compare", *runs, code=2)
    assert "compare needs two different runs; for one run use `torcs-lab show run1`" in (
        res.stderr)
    assert not (filled / "results" / "figures").exists()


def test_compare_without_episodes_draws_nothing(workdir: Path) -> None:
    invoke("queue", "single-vs-multi-track", "--seeds", "0")
    res = invoke("compare", "run1", "run2")
    assert [r["episodes"] for r in table(res.stdout, "compare").rows] == ["0", "0"]
    assert res.stdout.splitlines()[-1] == "no episodes yet: no overlay plot"


def test_report_figure_warns_about_missing_runs(filled: Path) -> None:
    figs = filled / "results" / "figures"
    res = invoke("report", "--figure", "3")
    assert res.stdout.splitlines()[0] == f"figure3: {figs / 'figure3.png'}, {figs / 'figure3.pdf'}"
    assert (figs / "figure3.png").stat().st_size > 1000
    ev = table(res.stdout, "figure3: evaluations")
    assert ev.rows == [{"run": "run1", "variant": "one-track", "seed": "0", "track": "g-track-2",
                        "laps": "1", "m before off-road": "2,500", "best lap s": "95.00",
                        "off-road": "0", "damage": "0", "checkpoint": "ckpt-final.pt"}]
    # Figure 7 has no runs at all: says which are missing and fails
    res = invoke("report", "--figure", "7", code=1)
    assert "figure7: no episodes in the database to draw" in res.stderr
    assert "removed seed 0 (not in the database)" in res.stderr
    # --all draws what it can
    res = invoke("report", "--all")
    assert [line.split(":")[0] for line in res.stdout.splitlines() if ": /" in line] == [
        "figure3"]
    res = invoke("report", "--figure", "9", code=2)
    assert "'9' is not one of '3', '4', '5', '6', '7'" in res.stderr
    res = invoke("report", code=2)
    assert "give exactly one of --figure N, --all, --experiment EXP" in res.stderr
    invoke("report", "--all", "--figure", "3", code=2)


def test_report_names_missing_runs_of_a_partial_figure(workdir: Path) -> None:
    invoke("run", "single-vs-multi-track", "--seeds", "0")
    res = invoke("report", "-f", "3")
    assert "figure3: missing run one-track seed 1 (not in the database)" in res.stderr
    assert "figure3: missing run five-tracks seed 1 (not in the database)" in res.stderr
    assert "figure3: no evaluations recorded (torcs-lab evaluate RUN)" in res.stdout


def test_report_figure_number_comes_from_the_experiments_file(workdir: Path) -> None:
    """`figure = 3` in the file wins over the built-in table: a renamed experiment draws it."""
    toml = (workdir / "experiments.toml").read_text()
    renamed = workdir / "renamed.toml"
    renamed.write_text(toml.replace("single-vs-multi-track", "one-or-five"))
    invoke("run", "one-or-five", "--seeds", "0", "--experiments", str(renamed))
    res = invoke("report", "--figure", "3", "--experiments", str(renamed))
    assert res.stdout.startswith("figure3: ")
    assert "missing run one-track seed 1" in res.stderr


def test_report_experiment(workdir: Path) -> None:
    invoke("run", "quickstart")
    res = invoke("report", "--experiment", "quickstart", "--x", "episodes", "--out-dir", "figs")
    assert res.stdout.splitlines()[0] == "quickstart: figs/quickstart.png, figs/quickstart.pdf"
    assert (workdir / "figs" / "quickstart.png").stat().st_size > 1000
    res = invoke("report", "-e", "quickstart", "--experiments", "missing.toml")
    assert res.stderr == ""  # no experiments file: nothing to check against, no warning
    res = invoke("report", "-e", "quickstart", "--x", "time", code=2)
    assert "'time' is not one of 'steps', 'episodes'" in res.stderr


def test_report_draws_chosen_variants_under_their_own_name(filled: Path) -> None:
    figs = filled / "results" / "figures"
    res = invoke("report", "-f", "3", "-v", "five-tracks", "--name", "five-only")
    assert res.stdout.splitlines()[0] == (f"five-only: {figs / 'five-only.png'}, "
                                          f"{figs / 'five-only.pdf'}")
    assert (figs / "five-only.png").stat().st_size > 1000 and not (figs / "figure3.png").exists()
    assert "one-track" not in res.stderr  # its runs are not missing: they are left out
    # --seeds: only these seeds' runs (run1, the evaluated one, is seed 0's one-track run)
    res = invoke("report", "-f", "3", "--seeds", "0", "--name", "seed-0")
    assert table(res.stdout, "seed-0: evaluations").column("run") == ["run1"]
    res = invoke("report", "-f", "3", "--seeds", "1", "--name", "seed-1")
    assert "seed-1: no evaluations recorded (torcs-lab evaluate RUN)" in res.stdout
    assert (figs / "seed-1.png").stat().st_size > 1000 and res.stderr == ""
    res = invoke("report", "-f", "3", "--seeds", "one", code=2)
    assert "--seeds 'one': expected integers separated by commas, e.g. 0,1,2" in res.stderr
    # the evaluation table lists the drawn runs only (run1, evaluated, is one-track's)
    assert "figure3: evaluations" not in res.stdout
    res = invoke("report", "-f", "3", "-v", "five-track", code=1)
    assert ("experiment 'single-vs-multi-track' has no variant 'five-track'; it has: "
            "one-track, five-tracks") in res.stderr
    res = invoke("report", "--all", "-v", "five-tracks", code=2)
    assert "--variant and --name draw one figure" in res.stderr
    res = invoke("report", "-f", "3", "--name", "sub/x", code=2)
    assert "--name 'sub/x': a file name without folders or extension" in res.stderr


def test_report_warns_when_the_file_lacks_the_experiment(workdir: Path) -> None:
    invoke("run", "quickstart")
    other = workdir / "other.toml"
    other.write_text("[experiments.x]\ntracks = [\"g-track-1\"]\n")
    res = invoke("report", "-e", "quickstart", "--experiments", str(other))
    assert f"{other} has no experiment 'quickstart'; cannot tell which runs are missing" in (
        res.stderr)
    assert res.stdout.startswith("quickstart: ")


def test_export(filled: Path) -> None:
    res = invoke("export", "run2")
    path = filled / "results" / "exports" / "run2.csv"
    assert res.stdout == f"wrote {path}\n"
    df = pd.read_csv(path)
    assert len(df) == EPISODES and {"episode_return", "w_center", "variant"} <= set(df.columns)
    assert df["episode_return"].tolist() == pytest.approx(
        [fake_return(1, i) for i in range(EPISODES)])
    assert set(df["variant"]) == {"one-track"} and set(df["seed"]) == {1}
    out = filled / "x.parquet"
    invoke("export", "run2", "--format", "parquet", "--out", str(out))
    assert pd.read_parquet(out)["episode_return"].tolist() == df["episode_return"].tolist()
    res = invoke("export", "run2", "--format", "xlsx", code=2)
    assert "'xlsx' is not one of 'csv', 'parquet'" in res.stderr
    res = invoke("export", "run42", code=2)
    assert "no run run42" in res.stderr


def test_db_upgrade(workdir: Path) -> None:
    from torcs_lab.db.engine import head_revisions

    url = f"sqlite:///{workdir / 'other.db'}"
    res = invoke("db", "upgrade", "--db", url)
    assert res.stdout == f"{url}: empty -> {','.join(head_revisions())}\n"
    res = invoke("db", "upgrade", "--db", url)
    assert res.stdout.endswith(" (already current)\n")
    res = invoke("runs", "--db", "nosuchdialect://x", code=2)
    assert "cannot open the results database 'nosuchdialect://x'" in res.stderr

