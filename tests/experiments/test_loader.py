"""experiments.toml: the shipped file, merging, seeds, and clear errors for bad input."""

from __future__ import annotations

from pathlib import Path

import pytest

from torcs_lab.common.config import LinearSchedule
from torcs_lab.experiments.loader import ConfigError, deep_merge, load_experiments
from torcs_lab.paths import REPO_ROOT
from torcs_lab.torcs.tracks import track_names

SHIPPED = REPO_ROOT / "experiments.toml"


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "exp.toml"
    p.write_text(text)
    return p


def _problems(path: Path) -> list:
    with pytest.raises(ConfigError) as ei:
        load_experiments(path)
    return ei.value.problems


def test_shipped_file_has_the_papers_experiments_at_the_papers_budget() -> None:
    f = load_experiments(SHIPPED, check_tracks=bool(track_names()))
    figs = {e.figure: e for e in f.experiments.values() if e.figure}
    assert sorted(figs) == [3, 4, 5, 6, 7]
    for e in figs.values():
        for run in e.runs():
            assert run.config.steps == 5_000_000
            assert run.note is None
    f3 = f.get("single-vs-multi-track")
    assert len(f3.variants["one-track"].configs[0].tracks) == 1
    assert len(set(f3.variants["five-tracks"].configs[0].tracks)) == 5
    eval_tracks = set(f3.variants["five-tracks"].configs[0].eval_tracks)
    assert eval_tracks and not eval_tracks & set(f3.variants["five-tracks"].configs[0].tracks)
    f4 = f.get("growing-episode").variants
    assert f4["constant"].configs[0].episode.kind == "constant"
    assert f4["constant"].configs[0].episode.max_steps == 2000
    grow = f4["growing"].configs[0].episode
    assert (grow.kind, grow.start, grow.increment) == ("growing", 1500, 10)
    f5 = f.get("all-vs-half-sensors").variants
    assert (f5["all"].configs[0].sensors.mask, f5["half"].configs[0].sensors.mask) == (
        "all",
        "even",
    )
    f6 = f.get("odd-vs-even").variants
    assert {v.configs[0].sensors.mask for v in f6.values()} == {"odd", "even"}
    f7 = f.get("reward-center-penalty").variants
    assert f7["removed"].configs[0].reward.center == 0.0
    assert f7["halved"].configs[0].reward.center == 0.5
    grad = f7["gradual"].configs[0].reward.center
    assert isinstance(grad, LinearSchedule) and (grad.start, grad.end) == (1.0, 0.0)
    quick = f.get("quickstart").runs()
    assert len(quick) == 1 and quick[0].config.steps <= 10_000
    assert quick[0].config.agent.warmup_steps < quick[0].config.steps


def test_merge_defaults_experiment_variant(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        """
[defaults]
steps = 100
seeds = [0, 1, 2]
[defaults.agent]
gamma = 0.9
batch_size = 64
[defaults.reward]
center = { kind = "linear", start = 1.0, end = 0.0, episodes = 10 }

[experiments.e]
steps = 200
agent.batch_size = 16

[experiments.e.variants.v]
seeds = [5]
agent.tau = 0.01
reward.center = { kind = "stepwise", steps = [[0, 1.0], [3, 0.2]] }
""",
    )
    e = load_experiments(p).get("e")
    (run,) = e.runs()
    c = run.config
    assert (run.seed, c.seed, c.steps) == (5, 5, 200)
    assert (c.agent.gamma, c.agent.batch_size, c.agent.tau) == (0.9, 16, 0.01)
    assert c.reward.center.kind == "stepwise"  # a different kind replaces, not merges


def test_deep_merge_keeps_base_and_replaces_lists() -> None:
    base = {"a": {"x": 1, "y": [1, 2]}, "b": 1}
    out = deep_merge(base, {"a": {"y": [3]}})
    assert out == {"a": {"x": 1, "y": [3]}, "b": 1}
    assert base == {"a": {"x": 1, "y": [1, 2]}, "b": 1}


def test_one_run_per_variant_and_seed_with_stable_distinct_hashes(mini_toml: Path) -> None:
    e = load_experiments(mini_toml).get("mini")
    runs = e.runs()
    assert [(r.variant, r.seed) for r in runs] == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert len({r.config_hash for r in runs}) == 4
    again = load_experiments(mini_toml).get("mini").runs()
    assert [r.config_hash for r in runs] == [r.config_hash for r in again]
    only = e.runs(variants=["b"], seeds=[7], steps=500)
    assert [(r.variant, r.seed, r.config.seed, r.config.steps) for r in only] == [("b", 7, 7, 500)]
    assert "6000 -> 500" in (only[0].note or "")
    with pytest.raises(ValueError, match="no variant 'zz'.*variants: a, b"):
        e.runs(variants=["zz"])


def test_unknown_key_names_file_line_experiment_and_allowed_keys(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        """[defaults]
steps = 100

[experiments.e]
tracks = ["g-track-1"]

[experiments.e.variants.v]
agent.batch_sise = 3
""",
    )
    (pr,) = _problems(p)
    text = str(pr)
    assert pr.line == 8 and pr.experiment == "e" and pr.variant == "v"
    assert pr.key == "agent.batch_sise"
    assert f"{p}:8" in text and "unknown key" in text and "batch_size" in text


def test_bad_types_and_values(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        """
[experiments.e]
steps = "many"
control_hz = 30
[experiments.e.sensors]
mask = "half"
""",
    )
    probs = {pr.key: pr for pr in _problems(p)}
    assert set(probs) == {"steps", "control_hz", "sensors.mask"}
    assert probs["steps"].line == 3 and "integer" in probs["steps"].message
    assert "divide 50" in probs["control_hz"].message and probs["control_hz"].line == 4
    assert probs["sensors.mask"].line == 6
    assert "'all', 'even', 'odd' or 'custom'" in probs["sensors.mask"].message


def test_unknown_track_lists_installed_tracks(tmp_path: Path) -> None:
    if not track_names():
        pytest.skip("TORCS tracks not installed")
    p = _write(
        tmp_path,
        """
[experiments.e]
tracks = ["g-track-1", "no-such-track"]
""",
    )
    (pr,) = _problems(p)
    assert pr.key == "tracks" and pr.line == 3
    assert "no-such-track" in pr.message and "g-track-1" in pr.message


@pytest.mark.parametrize(
    ("schedule", "needle"),
    [
        ('{ kind = "linear", start = 1.0 }', "Field required"),
        ('{ kind = "stepwise", steps = [[3, 0.5]] }', "must start at 0"),
        ('{ kind = "stepwise", steps = [[0, 1.0], [5, 0.5], [2, 0.1]] }', "strictly increasing"),
        ('{ kind = "cosine", start = 1.0 }', "kind must be 'linear' or 'stepwise'"),
        ('"half"', "a number, or a schedule table"),
    ],
)
def test_bad_schedules(tmp_path: Path, schedule: str, needle: str) -> None:
    p = _write(
        tmp_path,
        f"""
[experiments.e.variants.v]
reward.center = {schedule}
""",
    )
    probs = _problems(p)
    assert probs and all(pr.line == 3 for pr in probs)
    assert all(pr.key.startswith("reward.center") for pr in probs)
    assert any(needle in pr.message for pr in probs), [str(x) for x in probs]


def test_seed_and_seeds_errors(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        """
[experiments.e]
seed = 3
[experiments.f]
seeds = ["a"]
""",
    )
    msgs = [str(pr) for pr in _problems(p)]
    assert any("seeds = [..]" in m and ":3:" in m for m in msgs)
    assert any("list of integers" in m and ":5:" in m for m in msgs)


def test_default_variants_are_what_runs_without_a_variant(tmp_path: Path) -> None:
    p = _write(tmp_path, """
[experiments.e]
steps = 100
default_variants = ["recipe"]
[experiments.e.variants.recipe]
[experiments.e.variants.ablated]
reward.center = 0.0
""")
    e = load_experiments(p, check_tracks=False).get("e")
    assert [r.variant for r in e.runs()] == ["recipe"]
    assert [r.variant for r in e.runs(variants=["ablated"])] == ["ablated"]
    assert [v for v, _ in e.outline().expected_runs] == ["recipe", "ablated"]  # the figure's
    bad = _write(tmp_path, """
[experiments.e]
default_variants = ["recipe", "nope"]
[experiments.e.variants.recipe]
[experiments.f]
default_variants = "recipe"
""")
    msgs = [str(pr) for pr in _problems(bad)]
    assert any("default_variants names 'nope', which is not a variant; variants: recipe" in m
               and ":3:" in m for m in msgs), msgs
    assert any("default_variants must be a non-empty list of variant names" in m
               for m in msgs), msgs


def test_toml_syntax_error_has_line(tmp_path: Path) -> None:
    p = _write(tmp_path, "[experiments.e]\nsteps = = 3\n")
    (pr,) = _problems(p)
    assert pr.line == 2 and "not valid TOML" in pr.message


def test_unknown_experiment_lists_names(mini_toml: Path) -> None:
    with pytest.raises(KeyError, match="no experiment 'nope'; experiments: mini"):
        load_experiments(mini_toml).get("nope")


def test_line_numbers_survive_multiline_arrays(tmp_path: Path) -> None:
    p = _write(
        tmp_path,
        """[experiments.e.variants.v]
reward.center = { kind = "stepwise", steps = [
  [0, 1.0],
  [5, 0.5]
] }
agent.gama = 1
""",
    )
    (pr,) = _problems(p)
    assert (pr.line, pr.key, pr.variant) == (6, "agent.gama", "v")
