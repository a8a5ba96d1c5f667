"""Load ``experiments.toml``: experiments -> variants -> runs (one per variant x seed).

File layout::

    [defaults]                      # any RunConfig field, plus `seeds`
    steps = 5_000_000
    seeds = [0]

    [experiments.NAME]              # meta: description, figure, seeds, default_variants;
                                    # else RunConfig fields
    description = "..."
    figure = 3
    tracks = ["g-track-1"]

    [experiments.NAME.variants.VARIANT]   # meta: label, description, seeds; else RunConfig fields
    label = "one track"
    reward.center = 0.0

A run's config is ``defaults <- experiment <- variant`` merged table by table (a
table whose ``kind`` changes replaces the old one instead of merging into it), then
``seed`` set, then validated as a ``RunConfig``. Every error names the file, the
line where it can be found, the experiment, the variant, the key and what is allowed
(``torcs_lab.experiments.problems`` words them and finds the lines).
"""

from __future__ import annotations

import copy
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from torcs_lab.common.config import RunConfig
from torcs_lab.common.records import ExperimentOutline
from torcs_lab.experiments.problems import (
    ConfigError,
    ConfigProblem,
    TomlLines,
    error_message,
    friendly_error,
    has_path,
)
from torcs_lab.experiments.study import StudyError, StudySpec, parse_study

DEFAULT_EXPERIMENTS_FILE = Path("experiments.toml")

DEFAULTS_META = {"seeds"}
EXPERIMENT_META = {"description", "figure", "seeds", "variants", "tune", "default_variants"}
VARIANT_META = {"label", "description", "seeds"}
DEFAULT_VARIANT = "default"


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
    study: StudySpec | None = None  # its [experiments.NAME.tune] table (torcs-lab tune)
    # what `run`/`queue` train without --variant (the file's default_variants; all if empty)
    default_variants: tuple[str, ...] = ()

    def runs(
        self,
        variants: list[str] | None = None,
        seeds: list[int] | None = None,
        steps: int | None = None,
    ) -> list[PlannedRun]:
        """The runs of this experiment: variants (those named, else the file's
        ``default_variants``, else all) x seeds (the file's, or ``seeds``). ``steps`` scales
        every run down (or up); the run's note says so."""
        names = variants if variants else list(self.default_variants or self.variants)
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
                    scaled = cfg.scaled_to(steps)
                    note = (f"steps {cfg.steps} -> {steps} (--steps); episode schedules "
                            f"x{scaled.schedule_scale / cfg.schedule_scale:.4g}")
                    cfg = scaled
                out.append(PlannedRun(self.name, vname, seed, cfg, note))
        return out

    def outline(self) -> ExperimentOutline:
        """What the results side needs of this experiment: its figure, the label of each
        variant and the (variant, seed) of every run it should have."""
        return ExperimentOutline(
            name=self.name,
            description=self.description,
            figure=self.figure,
            labels={v.name: v.label for v in self.variants.values()},
            expected_runs=[(r.variant, r.seed) for r in self.runs(list(self.variants))],
        )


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

    def outlines(self) -> dict[str, ExperimentOutline]:
        """Every experiment's ``outline()``, by name."""
        return {name: e.outline() for name, e in self.experiments.items()}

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


# --------------------------------------------------------------------------- loading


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
    lines = TomlLines(text)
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
                    if has_path(d, key):
                        return t
                for d, t in layers:  # a section-level error: where the section is set
                    if key and has_path(d, key[:1]):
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
                    fr = friendly_error(dict(err), merged, set())
                    if fr is None or fr in seen:
                        continue
                    seen.add(fr)
                    key, msg = fr
                    where = table_of(key)
                    if err["type"] == "extra_forbidden" and len(key) == 1:
                        meta = {vtable: VARIANT_META, etable: EXPERIMENT_META}.get(
                            where, DEFAULTS_META
                        )
                        msg = error_message(dict(err), key, meta)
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
        study = None
        if "tune" in edata and variants:
            try:
                study = parse_study(edata["tune"], {v.name: v.configs[v.seeds[0]]
                                                    for v in variants.values()})
            except StudyError as e:
                for key, msg in e.problems:
                    if key[:1] == ("space",) and len(key) > 1:
                        problem(msg, (*etable, "tune", "space"), (key[1],), ename)
                    else:
                        problem(msg, (*etable, "tune"), key, ename)
        defaults_run: tuple[str, ...] = ()
        if "default_variants" in edata:
            dv = edata["default_variants"]
            if not (isinstance(dv, list) and dv and all(isinstance(v, str) for v in dv)):
                problem("default_variants must be a non-empty list of variant names",
                        etable, ("default_variants",), ename)
            else:
                unknown = [v for v in dv if v not in raw_variants]
                if unknown:
                    problem(f"default_variants names {', '.join(map(repr, unknown))}, which "
                            f"is not a variant; variants: {', '.join(raw_variants)}",
                            etable, ("default_variants",), ename)
                defaults_run = tuple(v for v in dv if v in variants)
        result.experiments[ename] = Experiment(ename, description, figure, variants, study,
                                               defaults_run)
    if problems:
        raise ConfigError(problems)
    return result
