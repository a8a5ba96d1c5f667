"""Load ``experiments.toml``: experiments -> variants -> runs (one per variant x seed).

File layout::

    [defaults]                      # any RunConfig field, plus `seeds`
    steps = 5_000_000
    seeds = [0]

    [experiments.NAME]              # meta: description, figure, seeds; else RunConfig fields
    description = "..."
    figure = 3
    tracks = ["g-track-1"]

    [experiments.NAME.variants.VARIANT]   # meta: label, description, seeds; else RunConfig fields
    label = "one track"
    reward.center = 0.0

A run's config is ``defaults <- experiment <- variant`` merged table by table (a
table whose ``kind`` changes replaces the old one instead of merging into it), then
``seed`` set, then validated as a ``RunConfig``. Every error names the file, the
line where it can be found, the experiment, the variant, the key and what is allowed.
"""

from __future__ import annotations

import copy
import re
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from torcs_lab.common.config import RunConfig

DEFAULT_EXPERIMENTS_FILE = Path("experiments.toml")

DEFAULTS_META = {"seeds"}
EXPERIMENT_META = {"description", "figure", "seeds", "variants"}
VARIANT_META = {"label", "description", "seeds"}
DEFAULT_VARIANT = "default"
_UNION_TAGS = {"float", "int", "LinearSchedule", "StepwiseSchedule"}
_SCHEDULE_HELP = (
    'a number, or a schedule table: {kind = "linear", start = S, end = E, episodes = N} '
    'or {kind = "stepwise", steps = [[0, v0], [episode, v1], ...]}'
)


# --------------------------------------------------------------------------- errors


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


# --------------------------------------------------------------------------- model


@dataclass(frozen=True)
class PlannedRun:
    """One run to queue: what the ``runs`` table's key and config columns hold."""

    experiment: str
    variant: str
    seed: int
    config: RunConfig
    note: str | None = None

    @property
    def config_hash(self) -> str:
        return self.config.config_hash()


@dataclass(frozen=True)
class Variant:
    name: str
    label: str
    description: str
    seeds: tuple[int, ...]
    configs: dict[int, RunConfig]  # seed -> resolved config


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    figure: int | None
    variants: dict[str, Variant]

    def runs(
        self,
        variants: list[str] | None = None,
        seeds: list[int] | None = None,
        steps: int | None = None,
    ) -> list[PlannedRun]:
        """The runs of this experiment: variants (all, or those named) x seeds (the file's,
        or ``seeds``). ``steps`` scales every run down (or up); the run's note says so."""
        names = variants if variants else list(self.variants)
        unknown = [v for v in names if v not in self.variants]
        if unknown:
            raise ValueError(
                f"experiment {self.name!r} has no variant {', '.join(map(repr, unknown))}; "
                f"variants: {', '.join(self.variants)}"
            )
        out = []
        for vname in names:
            var = self.variants[vname]
            for seed in seeds if seeds is not None else var.seeds:
                cfg = var.configs.get(seed) or _with_seed(var.configs[var.seeds[0]], seed)
                note = None
                if steps is not None and steps != cfg.steps:
                    note = f"steps {cfg.steps} -> {steps} (--steps)"
                    cfg = RunConfig.model_validate({**cfg.model_dump(), "steps": steps})
                out.append(PlannedRun(self.name, vname, seed, cfg, note))
        return out


def _with_seed(cfg: RunConfig, seed: int) -> RunConfig:
    return RunConfig.model_validate({**cfg.model_dump(), "seed": seed})


@dataclass
class ExperimentsFile:
    path: Path
    experiments: dict[str, Experiment] = field(default_factory=dict)

    def get(self, name: str) -> Experiment:
        """The experiment ``name``; KeyError lists the experiments in the file."""
        try:
            return self.experiments[name]
        except KeyError:
            raise KeyError(
                f"{self.path}: no experiment {name!r}; experiments: "
                f"{', '.join(self.experiments) or '(none)'}"
            ) from None

    def by_figure(self, figure: int) -> Experiment:
        for e in self.experiments.values():
            if e.figure == figure:
                return e
        raise KeyError(f"{self.path}: no experiment has figure = {figure}")


# --------------------------------------------------------------------------- merging


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``; tables merge key by key, anything else is
    replaced. A table whose ``kind`` differs from the base's replaces it whole (a
    linear schedule's keys make no sense in a stepwise one)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        old = out.get(k)
        if (
            isinstance(v, dict)
            and isinstance(old, dict)
            and ("kind" not in v or v.get("kind") == old.get("kind"))
        ):
            out[k] = deep_merge(old, v)
        else:
            out[k] = copy.deepcopy(v)
    return out


# --------------------------------------------------------------------------- line lookup

# A table header holds only key characters (no commas), which tells it apart from the
# rows of a multi-line array such as `[5, 0.5]`.
_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_\-.\"' ]+?)\s*\]\]?\s*(#.*)?$")
_KEYLINE = re.compile(r"^\s*([A-Za-z0-9_\-.\"' ]+?)\s*=")


def _split_key(s: str) -> tuple[str, ...]:
    parts = re.findall(r'"[^"]*"|\'[^\']*\'|[^.]+', s)
    return tuple(p.strip().strip("\"'") for p in parts if p.strip())


class _Lines:
    """Which table each line of a TOML file belongs to, to point errors at lines."""

    def __init__(self, text: str):
        self.entries: list[tuple[int, tuple[str, ...], tuple[str, ...] | None, str]] = []
        self.headers: dict[tuple[str, ...], int] = {}
        table: tuple[str, ...] = ()
        for no, line in enumerate(text.splitlines(), start=1):
            h = _HEADER.match(line)
            if h and not _KEYLINE.match(line):
                table = _split_key(h.group(1))
                self.headers.setdefault(table, no)
                continue
            k = _KEYLINE.match(line)
            self.entries.append((no, table, _split_key(k.group(1)) if k else None, line))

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


# --------------------------------------------------------------------------- loading


def _has_path(d: dict[str, Any], path: tuple[str, ...]) -> bool:
    cur: Any = d
    for p in path:
        if not isinstance(cur, dict) or p not in cur:
            return False
        cur = cur[p]
    return True


def _get_path(d: dict[str, Any], path: tuple[str, ...]) -> Any:
    cur: Any = d
    for p in path:
        cur = cur[p]
    return cur


def _model_at(path: tuple[str, ...]) -> type[BaseModel] | None:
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


def _allowed_keys(path: tuple[str, ...], meta: set[str]) -> list[str]:
    model = _model_at(path)
    keys = set(model.model_fields) if model else set()
    if not path:
        keys = (keys - {"seed"}) | meta  # one run per seed: the file says seeds = [..]
    return sorted(keys)


def _friendly(
    err: dict[str, Any], merged: dict[str, Any], meta: set[str]
) -> tuple[tuple[str, ...], str] | None:
    """(key path, message) for one pydantic error, or None to drop it (union noise)."""
    loc = tuple(str(x) for x in err["loc"])
    tag_at = next((i for i, x in enumerate(loc) if x in _UNION_TAGS), None)
    if tag_at is not None:
        field_path = loc[:tag_at]
        value = _get_path(merged, field_path) if _has_path(merged, field_path) else None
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
        sub = _schedule_message(err, loc)
        return loc, sub
    return loc, _message(err, loc, meta)


def _schedule_message(err: dict[str, Any], loc: tuple[str, ...]) -> str:
    if err["type"] == "extra_forbidden":
        return (
            "unknown key; a linear schedule has kind, start, end, episodes; a stepwise "
            "schedule has kind, steps"
        )
    return str(err["msg"]).removeprefix("Value error, ")


def _message(err: dict[str, Any], loc: tuple[str, ...], meta: set[str]) -> str:
    t = err["type"]
    if t == "extra_forbidden":
        section = ".".join(loc[:-1])
        allowed = _allowed_keys(loc[:-1], meta)
        where = f"in [{section}]" if section else "in this table"
        return f"unknown key; allowed {where}: {', '.join(allowed)}"
    msg = str(err["msg"]).removeprefix("Value error, ")
    if t not in ("missing",) and "input" in err and not isinstance(err["input"], dict):
        msg += f" (got {err['input']!r})"
    return msg


def _parse_seeds(value: Any) -> tuple[int, ...] | str:
    if isinstance(value, int) and not isinstance(value, bool):
        return (value,)
    if (
        isinstance(value, list)
        and value
        and all(isinstance(s, int) and not isinstance(s, bool) for s in value)
    ):
        if len(set(value)) != len(value):
            return "seeds must not repeat"
        return tuple(value)
    return f"seeds must be a non-empty list of integers, e.g. [0, 1, 2] (got {value!r})"


def load_experiments(
    path: str | Path = DEFAULT_EXPERIMENTS_FILE,
    *,
    check_tracks: bool = True,
) -> ExperimentsFile:
    """Parse and validate ``path``; every run of every experiment is resolved.

    Raises ``ConfigError`` listing every problem (file, line, experiment, variant, key,
    what is allowed). ``check_tracks``: track names must be installed TORCS tracks.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError([ConfigProblem(path, f"cannot read the experiments file: {e}")]) from e
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise ConfigError(
            [ConfigProblem(path, f"not valid TOML: {e}", line=int(m.group(1)) if m else None)]
        ) from e
    lines = _Lines(text)
    problems: list[ConfigProblem] = []

    def problem(
        msg: str,
        table: tuple[str, ...],
        key: tuple[str, ...] = (),
        exp: str | None = None,
        var: str | None = None,
    ) -> None:
        if table == ("defaults",):
            exp = var = None  # said once, not once per variant that inherits it
        p = ConfigProblem(path, msg, lines.find(table, key), exp, var, ".".join(key) or None)
        if p not in problems:
            problems.append(p)

    top_unknown = set(data) - {"defaults", "experiments"}
    for k in sorted(top_unknown):
        problem("unknown top-level key; allowed: [defaults], [experiments.NAME]", (), (k,))
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict):
        problem("[defaults] must be a table", (), ("defaults",))
        defaults = {}
    exps = data.get("experiments", {})
    if not isinstance(exps, dict):
        problem("experiments must be tables: [experiments.NAME]", (), ("experiments",))
        exps = {}

    def_seeds: tuple[int, ...] = (0,)
    if "seeds" in defaults:
        s = _parse_seeds(defaults["seeds"])
        if isinstance(s, str):
            problem(s, ("defaults",), ("seeds",))
        else:
            def_seeds = s
    base = {k: v for k, v in defaults.items() if k not in DEFAULTS_META}

    installed: list[str] | None = None
    if check_tracks:
        from torcs_lab.torcs.tracks import track_names

        installed = track_names()

    result = ExperimentsFile(path)
    for ename, edata in exps.items():
        etable = ("experiments", ename)
        if not isinstance(edata, dict):
            problem(
                "an experiment must be a table [experiments.NAME]",
                ("experiments",),
                (ename,),
                ename,
            )
            continue
        description = edata.get("description", "")
        if not isinstance(description, str):
            problem("description must be a string", etable, ("description",), ename)
            description = ""
        figure = edata.get("figure")
        if figure is not None and (not isinstance(figure, int) or isinstance(figure, bool)):
            problem(
                f"figure must be an integer (the paper's figure number), got {figure!r}",
                etable,
                ("figure",),
                ename,
            )
            figure = None
        e_seeds = def_seeds
        if "seeds" in edata:
            s = _parse_seeds(edata["seeds"])
            if isinstance(s, str):
                problem(s, etable, ("seeds",), ename)
            else:
                e_seeds = s
        e_over = {k: v for k, v in edata.items() if k not in EXPERIMENT_META}
        raw_variants = edata.get("variants", {DEFAULT_VARIANT: {}})
        if not isinstance(raw_variants, dict) or not raw_variants:
            problem(
                "variants must be tables: [experiments.NAME.variants.VARIANT]",
                etable,
                ("variants",),
                ename,
            )
            continue
        variants: dict[str, Variant] = {}
        for vname, vdata in raw_variants.items():
            vtable = (*etable, "variants", vname)
            if not isinstance(vdata, dict):
                problem("a variant must be a table", (*etable, "variants"), (vname,), ename)
                continue
            v_seeds = e_seeds
            if "seeds" in vdata:
                s = _parse_seeds(vdata["seeds"])
                if isinstance(s, str):
                    problem(s, vtable, ("seeds",), ename, vname)
                else:
                    v_seeds = s
            label = vdata.get("label", vname)
            if not isinstance(label, str):
                problem("label must be a string", vtable, ("label",), ename, vname)
                label = vname
            v_over = {k: v for k, v in vdata.items() if k not in VARIANT_META}
            merged = deep_merge(deep_merge(base, e_over), v_over)
            layers = [(v_over, vtable), (e_over, etable), (base, ("defaults",))]

            def table_of(key: tuple[str, ...], layers=layers) -> tuple[str, ...]:
                for d, t in layers:
                    if _has_path(d, key):
                        return t
                for d, t in layers:  # a section-level error: where the section is set
                    if key and _has_path(d, key[:1]):
                        return t
                return layers[0][1]

            if "seed" in merged:
                problem(
                    "set seeds = [..] (one run per seed), not seed",
                    table_of(("seed",)),
                    ("seed",),
                    ename,
                    vname,
                )
                merged.pop("seed")
            try:
                cfg = RunConfig.model_validate({**merged, "seed": v_seeds[0]})
            except ValidationError as e:
                seen = set()
                for err in e.errors():
                    fr = _friendly(dict(err), merged, set())
                    if fr is None or fr in seen:
                        continue
                    seen.add(fr)
                    key, msg = fr
                    where = table_of(key)
                    if err["type"] == "extra_forbidden" and len(key) == 1:
                        meta = {vtable: VARIANT_META, etable: EXPERIMENT_META}.get(
                            where, DEFAULTS_META
                        )
                        msg = _message(dict(err), key, meta)
                    problem(msg, where, key, ename, vname)
                continue
            if installed is not None:
                for kname in ("tracks", "eval_tracks"):
                    for t in getattr(cfg, kname):
                        if t not in installed:
                            from torcs_lab.torcs.tracks import UnknownTrackError

                            problem(
                                str(UnknownTrackError(t, installed))
                                if installed
                                else f"unknown track {t!r}: no TORCS tracks are installed "
                                "(run `make setup`, or set TORCS_LAB_TORCS_DATA)",
                                table_of((kname,)),
                                (kname,),
                                ename,
                                vname,
                            )
            configs = {
                seed: cfg if seed == v_seeds[0] else _with_seed(cfg, seed) for seed in v_seeds
            }
            variants[vname] = Variant(
                vname, label, str(vdata.get("description", "")), v_seeds, configs
            )
        result.experiments[ename] = Experiment(ename, description, figure, variants)
    if problems:
        raise ConfigError(problems)
    return result
