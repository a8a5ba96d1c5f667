"""Render the CLI reference (docs/cli.md) from the Typer app itself, so it cannot drift.

``python -m torcs_lab.cli.docs > docs/cli.md`` writes it; a test checks that the
committed file matches, and that each command's section lists exactly the options and
arguments its ``--help`` shows (the same help records, so also the same metavars, choices
and defaults).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import typer.main


def root_command() -> Any:
    from torcs_lab.cli import app

    return typer.main.get_command(app)


def walk(cmd: Any, path: list[str] | None = None) -> Iterator[tuple[list[str], Any]]:
    """Every visible command and group below ``cmd`` (itself first), subcommands sorted."""
    path = path or ["torcs-lab"]
    yield path, cmd
    for name in sorted(getattr(cmd, "commands", {})):
        sub = cmd.commands[name]
        if not sub.hidden:
            yield from walk(sub, [*path, name])


def help_context(cmd: Any, path: list[str]) -> Any:
    """A click context for ``cmd`` whose help is never wrapped (one line per option)."""
    return cmd.make_context(" ".join(path), [], resilient_parsing=True,
                            max_content_width=10_000, terminal_width=10_000)


def help_records(cmd: Any, ctx: Any) -> list[tuple[str, str]]:
    """(names with metavar, help with default/range/required) of each visible parameter,
    as ``--help`` prints them; ``--help`` itself left out."""
    out = []
    for p in cmd.get_params(ctx):
        if p.name == "help":
            continue
        rec = p.get_help_record(ctx)
        if rec is not None:
            out.append(rec)
    return out


def render_command(cmd: Any, path: list[str]) -> str:
    ctx = help_context(cmd, path)
    out = [f"{'#' * min(len(path) + 1, 4)} `{' '.join(path)}`", ""]
    if cmd.help:
        out += [cmd.help.strip(), ""]
    records = help_records(cmd, ctx)
    for names, text in records:
        out.append(f"- `{names}`" + (f": {' '.join(text.split())}" if text else ""))
    if records:
        out.append("")
    return "\n".join(out)


def render_cli_markdown() -> str:
    out = ["# torcs-lab command reference", "",
           "Generated from the CLI by `python -m torcs_lab.cli.docs` (`make docs`); "
           "a test keeps it in step with `--help`.", ""]
    out += [render_command(cmd, path) for path, cmd in walk(root_command())]
    return "\n".join(out).rstrip() + "\n"


if __name__ == "__main__":
    print(render_cli_markdown(), end="")
