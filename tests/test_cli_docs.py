"""docs/cli.md is generated from the CLI; it must match what `--help` says today. The
README's examples must be commands the CLI accepts, naming runs as `runs` prints them."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from torcs_lab.cli import app
from torcs_lab.cli.docs import help_context, render_cli_markdown, render_command, root_command, walk
from torcs_lab.db import parse_run_ref, run_name

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "cli.md"
PATHS = {" ".join(path): (path, cmd) for path, cmd in walk(root_command())}


def test_cli_reference_is_current() -> None:
    assert DOCS.read_text() == render_cli_markdown(), (
        "docs/cli.md is stale: run `make docs` (python -m torcs_lab.cli.docs > docs/cli.md)"
    )


def _sections(markdown: str) -> dict[str, str]:
    """docs/cli.md cut at its headings: "torcs-lab runs" -> that command's section."""
    parts = re.split(r"^#+ `([^`]+)`\n", markdown, flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts), 2)}


def _help_rows(cmd, path: list[str]) -> list[tuple[str, str]]:  # type: ignore[no-untyped-def]
    """(names, help) of each argument and option row of the command's unwrapped --help."""
    text = cmd.get_help(help_context(cmd, path))
    rows, section = [], None
    for line in text.splitlines():
        if line in ("Arguments:", "Options:", "Commands:"):
            section = line
        elif section in ("Arguments:", "Options:") and re.match(r"  \S", line):
            names, *help_ = re.split(r"\s{2,}", line.strip())
            rows.append((names, " ".join(help_)))
        elif section in ("Arguments:", "Options:") and line.strip():  # help on its own line
            rows[-1] = (rows[-1][0], f"{rows[-1][1]} {line.strip()}")
    return [(n, " ".join(h.split())) for n, h in rows if n != "--help"]


@pytest.mark.parametrize("name", sorted(PATHS))
def test_each_command_section_is_what_help_says(name: str) -> None:
    path, cmd = PATHS[name]
    section = _sections(DOCS.read_text())[name]
    heading = f"{'#' * min(len(path) + 1, 4)} `{name}`\n"
    assert heading + section.rstrip("\n") == render_command(cmd, path).rstrip("\n")
    listed = re.findall(r"^- `([^`]+)`(?:: (.*))?$", section, flags=re.M)
    assert listed == _help_rows(cmd, path)


def test_top_level_help_lists_every_command() -> None:
    result = CliRunner().invoke(app, ["--help"])
    assert result.exit_code == 0
    shown = re.findall(r"^  ([a-z-]+)  ", result.output.split("Commands:")[1], flags=re.M)
    assert sorted(shown) == sorted(root_command().commands)
    assert sorted(shown) == sorted([
        "run", "queue", "worker", "runs", "show", "compare", "report", "export", "cancel",
        "claims", "db", "tracks", "torcs", "doctor", "evaluate", "baseline", "drive",
        "export-agent", "lap", "bench", "tune", "scorecard", "extend"])


def _readme_commands() -> list[list[str]]:
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Using it", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [shlex.split(line, comments=True)[1:] for line in block.splitlines()
            if line.startswith("torcs-lab ")]


def test_readme_examples_are_accepted_by_the_cli() -> None:
    """Each `torcs-lab ...` line of README's "Using it" block parses: the command exists and
    its options, choices and arguments are valid (parsed, not run)."""
    commands = _readme_commands()
    assert len(commands) >= 8
    for args in commands:
        cmd, rest, path = root_command(), list(args), ["torcs-lab"]
        while hasattr(cmd, "commands"):
            assert rest and rest[0] in cmd.commands, f"README: `torcs-lab {shlex.join(args)}`"
            path.append(rest[0])
            cmd, rest = cmd.commands[rest[0]], rest[1:]
        cmd.make_context(" ".join(path), rest)  # raises on a bad option or value


def test_readme_names_runs_as_runs_prints_them() -> None:
    names = [a for args in _readme_commands() for a in args if re.fullmatch(r"run\d+", a)]
    assert names, "the README shows no run names"
    for n in names:
        assert run_name(parse_run_ref(n)) == n
    readme = (ROOT / "README.md").read_text()
    assert not re.search(r"torcs-lab (show|compare|export|evaluate|cancel) \d", readme)
