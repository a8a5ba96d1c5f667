"""What ``--help`` says: every command has it, flags are plain flags, options with a fixed
set of values list them (click choices, not checks in the command body)."""

from __future__ import annotations

import re
import typing

import pytest
from cli_helpers import invoke

from torcs_lab.cli import options, results_cmds, torcs_cmds, training_cmds
from torcs_lab.cli.docs import help_context, root_command, walk

COMMANDS = [" ".join(path[1:]) for path, _cmd in walk(root_command())][1:]


def test_every_command_is_listed() -> None:
    assert sorted(COMMANDS) == sorted([
        "baseline", "bench", "bench cluster", "bench db", "bench env", "bench inputs",
        "bench learn", "bench train", "bench update",
        "cancel", "claims", "compare", "db", "db upgrade", "doctor", "drive", "evaluate", "export",
        "export-agent", "extend", "lap", "queue", "scorecard",
        "report", "run", "runs", "show", "torcs", "torcs serve", "tracks", "tune", "worker",
    ])


@pytest.mark.parametrize("cmd", COMMANDS)
def test_help_shows_flags_as_flags(cmd: str) -> None:
    out = invoke(*cmd.split(), "--help").stdout
    assert out.startswith(f"Usage: root {cmd} ")
    assert "<bool>" not in out and "<str>" not in out.split("Options:")[-1]
    assert re.search(r"^  --help +Show this message and exit\.$", out, flags=re.M)


def _option(cmd: str, name: str):  # type: ignore[no-untyped-def]
    command = root_command()
    for part in cmd.split():
        command = command.commands[part]
    opt = next(p for p in command.params if name in p.opts)
    ctx = help_context(command, ["torcs-lab", *cmd.split()])
    return opt, opt.get_help_record(ctx)[0]


@pytest.mark.parametrize(("cmd", "name", "values"), [
    ("runs", "--status", "queued|running|done|failed|cancelled"),
    ("export", "--format", "csv|parquet"),
    ("compare", "--x", "steps|episodes"),
    ("report", "--x", "steps|episodes"),
    ("report", "--figure", "3|4|5|6|7"),
    ("run", "--device", "cpu|cuda|auto"),
    ("worker", "--device", "cpu|cuda|auto"),
    ("evaluate", "--device", "cpu|cuda|auto"),
    ("evaluate", "--metric", "distance|laps"),
    ("tracks", "--category", "road|oval|dirt"),
])
def test_fixed_values_are_choices_listed_in_help(cmd: str, name: str, values: str) -> None:
    _opt, shown = _option(cmd, name)
    assert shown.endswith(f"<{values}>"), shown
    out = invoke(*cmd.split(), "--help").stdout
    assert f"{name} <{values}>" in out


@pytest.mark.parametrize(("cmd", "name", "shown"), [
    ("runs", "--db", "--db URL"),
    ("run", "--experiments", "--experiments FILE"),
    ("run", "--resume", "--resume"),
    ("bench update", "--json", "--json"),
    ("bench update", "--sb3", "--sb3 / --no-sb3"),
    ("evaluate", "--figure", "--figure / --no-figure"),
    ("show", "--last", "--last <int range>"),
])
def test_options_show_what_they_take(cmd: str, name: str, shown: str) -> None:
    assert _option(cmd, name)[1] == shown


def test_trainer_option_is_hidden() -> None:
    assert "--trainer" not in invoke("run", "--help").stdout


def test_choice_types_match_what_the_code_accepts() -> None:
    from torcs_lab.db.models import RUN_STATUSES
    from torcs_lab.plots.specs import FIGURES

    assert typing.get_args(options.RunStatus) == RUN_STATUSES
    assert typing.get_args(results_cmds.Figure) == tuple(FIGURES)
    assert typing.get_args(training_cmds.Metric) == tuple(training_cmds.METRIC_COLUMNS)
    assert set(typing.get_args(torcs_cmds.TrackCategory)) >= {"road", "oval", "dirt"}


def test_bench_update_impl_choices_are_the_agents() -> None:
    from torcs_lab.agent.ddpg import UPDATE_IMPLS
    from torcs_lab.cli.bench_cmds import UpdateImpl

    assert typing.get_args(UpdateImpl) == UPDATE_IMPLS
    assert _option("bench update", "--impl")[1] == f"--impl <{'|'.join(UPDATE_IMPLS)}>"
    res = invoke("bench", "update", "--impl", "jax", code=2)
    assert "'jax' is not one of " + ", ".join(f"'{i}'" for i in UPDATE_IMPLS) in res.stderr
