"""`torcs-lab scorecard` on a real (committed) results database, through the CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from torcs_lab.cli import app

PAPER = Path(__file__).parents[2] / "results" / "paper" / "torcs-lab.db"


@pytest.fixture
def paper_db(tmp_path: Path) -> str:
    shutil.copy(PAPER, tmp_path / "paper.db")
    return f"sqlite:///{tmp_path / 'paper.db'}"


def test_scorecard_rows_of_figure_3(paper_db: str) -> None:
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--json",
                                   "--db", paper_db])
    assert res.exit_code == 0, res.output
    rows = {r["variant"]: r for r in json.loads(res.output)}
    five, one = rows["five-tracks"], rows["one-track"]
    assert (five["seeds"], one["seeds"]) == (3, 3)
    assert five["label"] == "5 tracks"  # from experiments.toml
    # run6 (seed 2) lapped 4 of 5 training and all 4 held-out tracks; no other seed lapped
    assert five["drivers"] == 1 and one["drivers"] == 0
    by_seed = {r["seed"]: r for r in five["runs"]}
    assert (by_seed[2]["train_laps"], by_seed[2]["heldout_laps"]) == (4, 4)
    assert len(by_seed[2]["lap_ratios"]) == 8 and all(r > 1 for r in by_seed[2]["lap_ratios"])
    # g-track-2's lap (109.75 s) against berniw's best (53.42 s) is among the ratios
    assert any(abs(r - 109.752 / 53.422) < 1e-3 for r in by_seed[2]["lap_ratios"])
    assert one["lap_ratio"] is None and one["steps_to_heldout_lap"] is None
    assert 1.5 < five["lap_ratio"] < 2.5

    md = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--db", paper_db])
    assert md.exit_code == 0 and md.output.count("\n") == 4
    assert "| 5 tracks | 3 | 1 of 3 | 0/5, 0/5, 4/5 |" in md.output


def test_scorecard_rows_of_chosen_variants_in_the_order_given(paper_db: str) -> None:
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--json",
                                   "-v", "five-tracks", "-v", "one-track", "--db", paper_db])
    assert res.exit_code == 0, res.output
    assert [r["variant"] for r in json.loads(res.output)] == ["five-tracks", "one-track"]
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--json",
                                   "-v", "one-track", "--db", paper_db])
    assert [r["variant"] for r in json.loads(res.output)] == ["one-track"]
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "-v", "six-tracks",
                                   "--db", paper_db])
    assert res.exit_code == 2
    assert "no finished run of variant 'six-tracks' in single-vs-multi-track" in res.output
    assert "variants with one: one-track, five-tracks" in res.output


def test_scorecard_of_chosen_seeds(paper_db: str) -> None:
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--json",
                                   "--seeds", "2,0", "--db", paper_db])
    assert res.exit_code == 0, res.output
    five = {r["variant"]: r for r in json.loads(res.output)}["five-tracks"]
    assert five["seeds"] == 2 and [r["seed"] for r in five["runs"]] == [0, 2]
    assert five["drivers"] == 1  # seed 2 (run6) drives
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--seeds", "7",
                                   "--db", paper_db])
    assert res.exit_code == 2
    assert "has seed 7; seeds with one: 0, 1, 2" in res.output
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--seeds", "x",
                                   "--db", paper_db])
    assert res.exit_code == 2 and "--seeds 'x'" in res.output


def test_scorecard_of_an_experiment_without_runs_says_so(paper_db: str) -> None:
    res = CliRunner().invoke(app, ["scorecard", "no-such-experiment", "--db", paper_db])
    assert res.exit_code == 2
    assert "no finished run of no-such-experiment" in res.output


def test_scorecard_picks_the_agent_that_drove_the_training_tracks_best(paper_db: str) -> None:
    from torcs_lab import db
    from torcs_lab.common.summaries import evaluation_score

    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--json",
                                   "--pick", "train-best", "--db", paper_db])
    assert res.exit_code == 0, res.output
    engine = db.open_engine(paper_db)
    checked = 0
    for row in json.loads(res.output):
        for seed in row["runs"]:
            info = db.get_run(engine, seed["run"])
            ev = db.evaluations_frame(engine, [info.id])
            ev = ev[ev["step"].notna()]
            train = ev[ev.track.isin(info.config.tracks)]
            scores = {int(st): evaluation_score(list(g["laps"]),
                                                list(g["distance_before_offroad_m"]))
                      for st, g in train.groupby("step")}
            best = max(scores.values())
            assert scores[seed["picked_step"]] == best  # the best mark on training tracks
            assert seed["picked_step"] == min(st for st, sc in scores.items() if sc == best)
            at = ev[ev["step"] == seed["picked_step"]]
            held = at[at.track.isin(info.config.eval_tracks)]
            assert seed["heldout_laps"] == int((held["laps"] >= 1).sum())
            checked += 1
    assert checked == 6
    final = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--json",
                                     "--db", paper_db])
    assert all(s["picked_step"] == s["steps"] for r in json.loads(final.output)
               for s in r["runs"])  # final: the end of each run
    bad = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track", "--pick", "best",
                                   "--db", paper_db])
    assert bad.exit_code != 0 and "--pick 'best': allowed: final, train-best" in bad.output


def test_a_variant_at_two_budgets_gets_a_row_per_budget(tmp_path: Path) -> None:
    beyond = Path(__file__).parents[2] / "results" / "beyond" / "torcs-lab.db"
    shutil.copy(beyond, tmp_path / "beyond.db")
    res = CliRunner().invoke(app, ["scorecard", "beyond", "--json",
                                   "--db", f"sqlite:///{tmp_path / 'beyond.db'}"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    for row in rows:
        assert len({s["steps"] for s in row["runs"]}) == 1, row["label"]  # one budget a row
    pedal = [r for r in rows if r["variant"] == "unscaled-one-pedal"]
    assert sorted(r["label"].rsplit(", ", 1)[1] for r in pedal) == \
        ["150,000 steps", "300,000 steps"]
    assert all(", " not in r["label"] or "steps" not in r["label"]
               for r in rows if r["variant"] == "recipe")  # one budget: label as it is


def test_per_seed_columns_list_the_seeds_in_order_not_the_runs(tmp_path: Path) -> None:
    """beyond's no-early-end ran seed 0 (run2), then seed 2 (run23), then seed 1 (run24)."""
    shutil.copy(PAPER.parents[1] / "beyond" / "torcs-lab.db", tmp_path / "beyond.db")
    db = f"sqlite:///{tmp_path / 'beyond.db'}"
    res = CliRunner().invoke(app, ["scorecard", "beyond", "--json", "--pick", "train-best",
                                   "--db", db])
    assert res.exit_code == 0, res.output
    row = next(r for r in json.loads(res.output) if r["variant"] == "no-early-end")
    assert [(r["run"], r["seed"]) for r in row["runs"]] == [("run2", 0), ("run24", 1),
                                                            ("run23", 2)]
    md = CliRunner().invoke(app, ["scorecard", "beyond", "--pick", "train-best", "--db", db])
    line = next(x for x in md.output.splitlines() if x.startswith("| recipe - early end |"))
    # seed 1 lapped all 5 training tracks at 31,641 steps
    assert "| 1/5, 5/5, 1/5 |" in line and "76,362, 31,641, 76,982 |" in line


def test_steps_keeps_the_runs_of_one_budget(tmp_path: Path) -> None:
    beyond = Path(__file__).parents[2] / "results" / "beyond" / "torcs-lab.db"
    shutil.copy(beyond, tmp_path / "beyond.db")
    db = f"sqlite:///{tmp_path / 'beyond.db'}"
    res = CliRunner().invoke(app, ["scorecard", "beyond", "--json", "--steps", "300000",
                                   "-v", "unscaled-one-pedal", "--db", db])
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.output)
    assert {s["steps"] for s in row["runs"]} == {300_000}
    assert "steps" not in row["label"]  # one budget shown: the label needs no budget
    res = CliRunner().invoke(app, ["scorecard", "beyond", "--steps", "1234", "--db", db])
    assert res.exit_code == 2
    assert "no finished run of beyond has a budget of 1,234 steps" in res.output
    assert "150,000" in res.output and "300,000" in res.output


def test_train_fastest_picks_the_fastest_mark_that_drives(tmp_path: Path) -> None:
    """Runs 157-159 (gamma 0.985): train-best picks seeds 0 and 2 at ~30,000 steps, slow
    drivers of 4-5 training tracks; train-fastest takes, of the marks lapping >= 3 of 5
    training tracks, the one with the fastest median lap over the robots' there."""
    from torcs_lab import db as tdb
    from torcs_lab.db.results import best_baseline_lap

    shutil.copy(PAPER.parents[1] / "beyond" / "torcs-lab.db", tmp_path / "beyond.db")
    db = f"sqlite:///{tmp_path / 'beyond.db'}"
    variant = "unscaled-5step-invert-random-start-gamma-985"
    args = ["scorecard", "beyond", "--json", "-v", variant, "--steps", "300000", "--db", db]
    best = json.loads(CliRunner().invoke(app, [*args, "--pick", "train-best"]).output)[0]
    res = CliRunner().invoke(app, [*args, "--pick", "train-fastest"])
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.output)
    engine = tdb.open_engine(db)
    for seed, other in zip(row["runs"], best["runs"], strict=True):
        info = tdb.get_run(engine, seed["run"])
        ev = tdb.evaluations_frame(engine, [info.id])
        train = ev[ev["step"].notna() & ev.track.isin(info.config.tracks)]
        medians = {}
        for st, g in train.groupby("step"):
            ratios = [min(t) / best_baseline_lap(engine, tr, info.config.car)[1]
                      for tr, t in zip(g["track"], g["lap_times_s"], strict=True) if t]
            if (g["laps"] >= 1).sum() >= 3 and ratios:
                medians[int(st)] = sorted(ratios)[len(ratios) // 2] if len(ratios) % 2 \
                    else sum(sorted(ratios)[len(ratios) // 2 - 1:len(ratios) // 2 + 1]) / 2
        assert medians, seed["run"]
        assert seed["picked_step"] == min(medians, key=lambda s: (medians[s], -s))
        assert seed["drives"]
        assert medians[seed["picked_step"]] <= min(medians.get(other["picked_step"], 99), 99)
    assert row["drivers"] == 3
    assert row["lap_ratio"] < best["lap_ratio"]  # faster than the early, slow picks
    md = CliRunner().invoke(app, ["scorecard", "beyond", "-v", variant, "--steps", "300000",
                                  "--pick", "train-fastest", "--db", db])
    assert md.exit_code == 0 and "agent at step, per seed" in md.output


def test_reading_a_committed_database_leaves_its_bytes_as_they_are(tmp_path: Path) -> None:
    """A writable connection would switch the file to WAL: a committed results database
    would show as modified after a scorecard."""
    import hashlib

    shutil.copy(PAPER, tmp_path / "paper.db")
    before = hashlib.sha256((tmp_path / "paper.db").read_bytes()).hexdigest()
    res = CliRunner().invoke(app, ["scorecard", "single-vs-multi-track",
                                   "--db", f"sqlite:///{tmp_path / 'paper.db'}"])
    assert res.exit_code == 0, res.output
    assert hashlib.sha256((tmp_path / "paper.db").read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["paper.db"]  # no -wal, no -shm
