"""``evaluate`` and ``baseline``: what they refuse, before any simulator starts. (Their real
drives on TORCS are tested in tests/training/test_training_torcs.py.)"""

from __future__ import annotations

from pathlib import Path

from cli_helpers import invoke

from torcs_lab import db


def test_evaluate_refuses_what_it_cannot_drive(workdir: Path) -> None:
    invoke("run", "quickstart")  # the stand-in trainer writes no agent checkpoint
    res = invoke("evaluate", "run1", code=2)
    assert "run1 has no eval_tracks in its config; name the tracks with --tracks" in res.stderr
    res = invoke("evaluate", "run1", "--tracks", "g-track-1,moon", code=2)
    assert "--tracks: " in res.stderr and "moon" in res.stderr
    res = invoke("evaluate", "run1", "--tracks", " , ", code=2)
    assert "--tracks ' , ': give a comma-separated list" in res.stderr
    res = invoke("evaluate", "run1", "--tracks", "g-track-1", code=2)
    assert "--checkpoint: no 'latest' checkpoint at" in res.stderr
    res = invoke("evaluate", "run1", "--tracks", "g-track-1", "--checkpoint", "nope.pt", code=2)
    assert "--checkpoint: checkpoint 'nope.pt': not " in res.stderr
    res = invoke("evaluate", "run7", code=2)
    assert "no run run7" in res.stderr
    res = invoke("evaluate", "run1", "--metric", "speed", code=2)
    assert "'speed' is not one of 'distance', 'laps'" in res.stderr
    res = invoke("evaluate", "run1", "--device", "gpu", code=2)
    assert "'gpu' is not one of 'cpu', 'cuda', 'auto'" in res.stderr
    res = invoke("evaluate", "run1", "--laps", "0", code=2)
    assert "Invalid value for '--laps'" in res.stderr
    assert db.evaluations_frame(db.open_engine(), [1]).empty


def test_baseline_refuses_unknown_robots_and_tracks(workdir: Path) -> None:
    res = invoke("baseline", "--driver", "berniw,nosuchbot", "--tracks", "g-track-1", code=2)
    assert "--driver: unknown built-in driver(s) nosuchbot; installed robots: " in res.stderr
    assert "berniw" in res.stderr.split("installed robots:")[1]
    res = invoke("baseline", "--driver", "berniw", "--tracks", "moon", code=2)
    assert "--tracks: " in res.stderr and "moon" in res.stderr
    res = invoke("baseline", "--tracks", "g-track-1", code=2)
    assert "Missing option '--driver'" in res.stderr
    assert db.baselines(db.open_engine()) == []
