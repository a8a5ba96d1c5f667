"""What is wrong in an experiments file, and on which line: the problems
``load_experiments`` (``torcs_lab.experiments.loader``) reports, the TOML line lookup that
points at them and the wording of pydantic's validation errors for a file's author.
"""

from __future__ import annotations

import re
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from torcs_lab.common.config import RunConfig

_UNION_TAGS = {"float", "int", "LinearSchedule", "StepwiseSchedule"}
_SCHEDULE_HELP = (
    'a number, or a schedule table: {kind = "linear", start = S, end = E, episodes = N} '
    'or {kind = "stepwise", steps = [[0, v0], [episode, v1], ...]} (per = "step": the marks '
    'count environment steps)'
)


@dataclass(frozen=True)
class ConfigProblem:
    """One thing wrong in an experiments file."""

    path: Path
    message: str
    line: int | None = None
    experiment: str | None = None
    variant: str | None = None
    key: str | None = None

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line else f"{self.path}"
        ctx = []
        if self.experiment:
            ctx.append(f"experiment {self.experiment!r}")
        if self.variant:
            ctx.append(f"variant {self.variant!r}")
        if self.key:
            ctx.append(f"key {self.key!r}")
        return f"{where}: {', '.join(ctx) + ': ' if ctx else ''}{self.message}"


class ConfigError(ValueError):
    """An invalid experiments file; ``problems`` lists everything wrong, each with a line."""

    def __init__(self, problems: list[ConfigProblem]):
        self.problems = problems
        super().__init__("\n".join(str(p) for p in problems))


# --------------------------------------------------------------------------- line lookup

# A table header holds only key characters (no commas), which tells it apart from the
# rows of a multi-line array such as `[5, 0.5]`.
_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_\-.\"' ]+?)\s*\]\]?\s*(#.*)?$")
_KEYLINE = re.compile(r"^\s*([A-Za-z0-9_\-.\"' ]+?)\s*=")


def split_key(s: str) -> tuple[str, ...]:
    parts = re.findall(r'"[^"]*"|\'[^\']*\'|[^.]+', s)
    return tuple(p.strip().strip("\"'") for p in parts if p.strip())


class TomlLines:
    """Which table each line of a TOML file belongs to, to point errors at lines."""

    def __init__(self, text: str):
        self.entries: list[tuple[int, tuple[str, ...], tuple[str, ...] | None, str]] = []
        self.headers: dict[tuple[str, ...], int] = {}
        table: tuple[str, ...] = ()
        for no, line in enumerate(text.splitlines(), start=1):
            h = _HEADER.match(line)
            if h and not _KEYLINE.match(line):
                table = split_key(h.group(1))
                self.headers.setdefault(table, no)
                continue
            k = _KEYLINE.match(line)
            self.entries.append((no, table, split_key(k.group(1)) if k else None, line))

    def find(self, table: tuple[str, ...], key: tuple[str, ...]) -> int | None:
        """Line of ``key`` (a path below ``table``), or of the closest thing found."""
        partial = None
        for no, tbl, k, _line in self.entries:
            if tbl[: len(table)] != table or k is None:
                continue
            full = tbl[len(table) :] + k
            if full == key:
                return no
            if key[: len(full)] == full and partial is None:
                partial = no  # an inline table holding the key
        if partial is not None:
            return partial
        for depth in range(len(key), -1, -1):
            if table + key[:depth] in self.headers:
                return self.headers[table + key[:depth]]
        return None


# --------------------------------------------------------------------------- messages


def has_path(d: dict[str, Any], path: tuple[str, ...]) -> bool:
    cur: Any = d
    for p in path:
        if not isinstance(cur, dict) or p not in cur:
            return False
        cur = cur[p]
    return True


def get_path(d: dict[str, Any], path: tuple[str, ...]) -> Any:
    cur: Any = d
    for p in path:
        cur = cur[p]
    return cur


def model_at(path: tuple[str, ...]) -> type[BaseModel] | None:
    """The pydantic model of the table at ``path`` below RunConfig (None if not a table)."""
    model: type[BaseModel] = RunConfig
    for p in path:
        f = model.model_fields.get(p)
        if f is None:
            return None
        ann = f.annotation
        cand = [
            a
            for a in (typing.get_args(ann) or (ann,))
            if isinstance(a, type) and issubclass(a, BaseModel)
        ]
        if len(cand) != 1:
            return None
        model = cand[0]
    return model


def allowed_keys(path: tuple[str, ...], meta: set[str]) -> list[str]:
    model = model_at(path)
    keys = set(model.model_fields) if model else set()
    if not path:
        keys = (keys - {"seed"}) | meta  # one run per seed: the file says seeds = [..]
    return sorted(keys)


def friendly_error(
    err: dict[str, Any], merged: dict[str, Any], meta: set[str]
) -> tuple[tuple[str, ...], str] | None:
    """(key path, message) for one pydantic error, or None to drop it (union noise)."""
    loc = tuple(str(x) for x in err["loc"])
    tag_at = next((i for i, x in enumerate(loc) if x in _UNION_TAGS), None)
    if tag_at is not None:
        field_path = loc[:tag_at]
        value = get_path(merged, field_path) if has_path(merged, field_path) else None
        tag = loc[tag_at]
        kind = value.get("kind") if isinstance(value, dict) else None
        wanted = {"linear": "LinearSchedule", "stepwise": "StepwiseSchedule"}.get(str(kind))
        if wanted is None:
            # No usable kind: one message for the whole union, emitted for its first member.
            if tag_at + 1 == len(loc) and tag in ("float", "int"):
                got = f" (got {value!r})"
                if isinstance(value, dict):
                    got = (
                        f" (got a table with kind = {kind!r}; kind must be 'linear' or 'stepwise')"
                    )
                return field_path, f"must be {_SCHEDULE_HELP}{got}"
            return None
        if tag != wanted:
            return None
        loc = field_path + loc[tag_at + 1 :]
        sub = schedule_message(err, loc)
        return loc, sub
    return loc, error_message(err, loc, meta)


def schedule_message(err: dict[str, Any], loc: tuple[str, ...]) -> str:
    if err["type"] == "extra_forbidden":
        return (
            "unknown key; a linear schedule has kind, start, end, episodes; a stepwise "
            "schedule has kind, steps, per"
        )
    return str(err["msg"]).removeprefix("Value error, ")


def error_message(err: dict[str, Any], loc: tuple[str, ...], meta: set[str]) -> str:
    t = err["type"]
    if t == "extra_forbidden":
        section = ".".join(loc[:-1])
        allowed = allowed_keys(loc[:-1], meta)
        where = f"in [{section}]" if section else "in this table"
        return f"unknown key; allowed {where}: {', '.join(allowed)}"
    msg = str(err["msg"]).removeprefix("Value error, ")
    if t not in ("missing",) and "input" in err and not isinstance(err["input"], dict):
        msg += f" (got {err['input']!r})"
    return msg
