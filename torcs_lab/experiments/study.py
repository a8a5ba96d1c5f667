"""Sweeps: the ``[experiments.EXP.tune]`` table of ``experiments.toml`` (no Ray here).

::

    [experiments.growing-episode.tune]
    variant = "growing"          # the variant trials start from (default: the first)
    seed = 0                     # every trial's seed (default: the variant's first seed)
    trials = 8                   # samples drawn from the space (times every grid point)
    metric = "smoothed_return"   # smoothed_return | return | eval_distance | eval_laps
    mode = "max"                 # max | min
    concurrent = 4               # trials at once (default: as many as the cluster fits)
    search_seed = 0              # the draws from the space are reproducible
    max_failures = 2             # a trial whose node dies is started again (resumes)
    scheduler = { kind = "asha", grace_steps = 50_000, reduction_factor = 3 }  # or "fifo"
    resources = { cpu = 1, gpu = 0 }   # per trial

    [experiments.growing-episode.tune.space]   # any run-config key, dotted
    "episode.increment" = { randint = [5, 20] }
    "agent.actor_lr" = { loguniform = [1e-5, 1e-3] }
    "reward.center" = { uniform = [0.0, 1.0] }
    "agent.batch_size" = { choice = [32, 64] }
    "agent.tau" = { grid = [0.001, 0.01] }

A study is recorded as the experiment ``EXP.tune-STUDY`` (``study_experiment``): each
trial is one run of it, its variant the trial's id, its config the variant's with the
trial's values. A dot never appears in an experiment name the file can define (it
would be a nested table), so a study never mixes with the file's experiments, and
``runs``, ``show``, ``compare`` and ``report --experiment EXP.tune-STUDY`` read it like
any other.

Metrics (reported to Tune by every trial, ``time_attr`` = training steps):
``smoothed_return`` (mean of the last 20 episode returns, the runs table's; after every
episode), ``return`` (the last episode's), ``eval_distance`` / ``eval_laps`` (mean
distance before the first off-road / laps over the held-out ``eval_tracks`` at the
latest periodic evaluation: needs ``eval_every``; after each evaluation).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from torcs_lab.common.config import RunConfig
from torcs_lab.common.summaries import SMOOTHING_EPISODES

DISTRIBUTIONS = ("uniform", "loguniform", "randint", "choice", "grid")
METRICS = ("smoothed_return", "return", "eval_distance", "eval_laps")
SCHEDULERS = ("asha", "fifo")
TUNE_KEYS = {"variant", "seed", "trials", "metric", "mode", "concurrent", "search_seed",
             "max_failures", "scheduler", "resources", "space"}
DEFAULT_STUDY = "default"


def study_experiment(experiment: str, study: str = DEFAULT_STUDY) -> str:
    """The experiment a study's trials are recorded in: ``EXP.tune-STUDY``."""
    return f"{experiment}.tune-{study}"


@dataclass(frozen=True)
class Dimension:
    key: str  # dotted run-config key, e.g. "agent.actor_lr"
    kind: str  # one of DISTRIBUTIONS
    values: tuple[Any, ...]  # [low, high] or the choices / grid points

    def examples(self) -> list[Any]:
        """Values that stand for the dimension when the space is checked."""
        if self.kind in ("choice", "grid"):
            return list(self.values)
        return [self.values[0], self.values[1] if self.kind != "randint" else
                self.values[1] - 1]

    def describe(self) -> str:
        if self.kind in ("choice", "grid"):
            return f"{self.kind} {list(self.values)}"
        return f"{self.kind}({self.values[0]:g}, {self.values[1]:g})"


@dataclass(frozen=True)
class StudySpec:
    """A validated ``tune`` table."""

    variant: str
    seed: int
    space: tuple[Dimension, ...]
    trials: int = 8
    metric: str = "smoothed_return"
    mode: str = "max"
    concurrent: int | None = None
    search_seed: int | None = None
    max_failures: int = 2
    scheduler: str = "asha"
    grace_steps: int | None = None  # default: 1/8 of the budget
    reduction_factor: float = 3.0
    cpu: float = 1.0
    gpu: float = 0.0
    raw: dict[str, Any] = field(default_factory=dict, compare=False)

    def describe(self) -> str:
        sched = (f"ASHA (grace {self.grace_steps or 'budget/8'} steps, reduction "
                 f"{self.reduction_factor:g})" if self.scheduler == "asha" else "no early stop")
        dims = "; ".join(f"{d.key} {d.describe()}" for d in self.space)
        return (f"{self.trials} trial(s) of variant {self.variant!r} seed {self.seed}, "
                f"{self.mode} {self.metric}, {sched}; space: {dims}")


class StudyError(ValueError):
    """A bad ``tune`` table: ``problems`` are (key path, message) pairs."""

    def __init__(self, problems: list[tuple[tuple[str, ...], str]]):
        self.problems = problems
        super().__init__("; ".join(f"{'.'.join(k)}: {m}" for k, m in problems))


def _flatten_space(raw: dict[str, Any], prefix: tuple[str, ...] = ()
                   ) -> list[tuple[tuple[str, ...], Any]]:
    """``{"agent.actor_lr": {...}}`` and ``{agent: {actor_lr: {...}}}`` alike ->
    ``[(("agent", "actor_lr"), {...})]``: a table with one distribution key is a leaf."""
    out: list[tuple[tuple[str, ...], Any]] = []
    for k, v in raw.items():
        path = (*prefix, *str(k).split("."))
        if isinstance(v, dict) and not (len(v) == 1 and next(iter(v)) in DISTRIBUTIONS):
            out.extend(_flatten_space(v, path))
        else:
            out.append((path, v))
    return out


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def set_key(data: dict[str, Any], key: str, value: Any) -> None:
    """``data["a"]["b"] = value`` for key ``"a.b"`` (tables made as needed). A number for
    a key whose current value is an integer is rounded (a uniform draw for an int key)."""
    parts = key.split(".")
    d = data
    for p in parts[:-1]:
        if not isinstance(d.get(p), dict):
            d[p] = {}
        d = d[p]
    old = d.get(parts[-1])
    if isinstance(old, int) and not isinstance(old, bool) and isinstance(value, float):
        value = int(round(value))
    d[parts[-1]] = value


def get_key(data: dict[str, Any], key: str) -> Any:
    d: Any = data
    for p in key.split("."):
        if not isinstance(d, dict) or p not in d:
            return None
        d = d[p]
    return d


def trial_config(base: RunConfig, params: dict[str, Any], steps: int | None = None
                 ) -> RunConfig:
    """The variant's config with the trial's values, scaled to ``steps`` like ``--steps``
    (the values are given at the experiment's budget: a growing episode's increment is
    scaled with the rest)."""
    data = copy.deepcopy(base.model_dump(mode="json"))
    for key, value in params.items():
        set_key(data, key, value)
    cfg = RunConfig.model_validate(data)
    return cfg.scaled_to(steps) if steps is not None and steps != cfg.steps else cfg


def parse_study(raw: Any, variants: dict[str, RunConfig]) -> StudySpec:
    """Validate a ``tune`` table against the experiment's variants (name -> the config of
    its first seed). Raises ``StudyError`` listing every problem."""
    problems: list[tuple[tuple[str, ...], str]] = []

    def bad(key: tuple[str, ...], msg: str) -> None:
        problems.append((key, msg))

    if not isinstance(raw, dict):
        raise StudyError([((), "tune must be a table [experiments.NAME.tune]")])
    for k in sorted(set(raw) - TUNE_KEYS):
        bad((k,), f"unknown key; allowed in [tune]: {', '.join(sorted(TUNE_KEYS))}")
    variant = raw.get("variant", next(iter(variants), ""))
    if variant not in variants:
        bad(("variant",), f"no variant {variant!r}; variants: {', '.join(variants)}")
        raise StudyError(problems)
    base = variants[variant]
    seed = raw.get("seed", base.seed)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        bad(("seed",), f"seed must be a non-negative integer, got {seed!r}")
        seed = base.seed

    def integer(key: str, default: int | None, low: int) -> int | None:
        v = raw.get(key, default)
        if v is None:
            return None
        if not isinstance(v, int) or isinstance(v, bool) or v < low:
            bad((key,), f"{key} must be an integer >= {low}, got {v!r}")
            return default
        return v

    trials = integer("trials", 8, 1) or 8
    concurrent = integer("concurrent", None, 1)
    search_seed = integer("search_seed", None, 0)
    max_failures = integer("max_failures", 2, 0)
    metric = raw.get("metric", "smoothed_return")
    if metric not in METRICS:
        bad(("metric",), f"unknown metric {metric!r}; allowed: {', '.join(METRICS)}")
        metric = "smoothed_return"
    if metric.startswith("eval_") and (base.eval_every is None or not base.eval_tracks):
        bad(("metric",), f"metric {metric} needs periodic evaluation on held-out tracks: "
            "set eval_every and eval_tracks in the experiment")
    mode = raw.get("mode", "max")
    if mode not in ("max", "min"):
        bad(("mode",), f"mode must be max or min, got {mode!r}")
        mode = "max"
    sched = raw.get("scheduler", {"kind": "asha"})
    if isinstance(sched, str):
        sched = {"kind": sched}
    kind, grace, rf = "asha", None, 3.0
    if not isinstance(sched, dict) or sched.get("kind", "asha") not in SCHEDULERS:
        bad(("scheduler",), 'scheduler must be "asha", "fifo" or {kind = "asha", '
            "grace_steps = N, reduction_factor = R}")
    else:
        kind = sched.get("kind", "asha")
        for k in sorted(set(sched) - {"kind", "grace_steps", "reduction_factor"}):
            bad(("scheduler", k), "unknown key; allowed: kind, grace_steps, reduction_factor")
        grace = sched.get("grace_steps")
        if grace is not None and (not isinstance(grace, int) or isinstance(grace, bool)
                                  or grace < 1):
            bad(("scheduler", "grace_steps"), f"grace_steps must be a positive integer, got "
                f"{grace!r}")
            grace = None
        rf = sched.get("reduction_factor", 3.0)
        if not _number(rf) or rf <= 1:
            bad(("scheduler", "reduction_factor"), f"reduction_factor must be > 1, got {rf!r}")
            rf = 3.0
    res = raw.get("resources", {})
    cpu, gpu = 1.0, 0.0
    if not isinstance(res, dict) or set(res) - {"cpu", "gpu"}:
        bad(("resources",), "resources must be a table {cpu = C, gpu = G}")
    else:
        cpu, gpu = res.get("cpu", 1.0), res.get("gpu", 0.0)
        if not _number(cpu) or cpu < 0 or not _number(gpu) or gpu < 0 or cpu + gpu <= 0:
            bad(("resources",), f"cpu and gpu must be non-negative numbers, not both 0 "
                f"(got cpu = {cpu!r}, gpu = {gpu!r})")
            cpu, gpu = 1.0, 0.0
    space_raw = raw.get("space")
    dims: list[Dimension] = []
    if not isinstance(space_raw, dict) or not space_raw:
        bad(("space",), "give a search space: [experiments.NAME.tune.space] with e.g. "
            '"agent.actor_lr" = { loguniform = [1e-5, 1e-3] }')
        space_raw = {}
    for path, spec in _flatten_space(space_raw):
        where = ("space", ".".join(path))
        key = ".".join(path)
        if not (isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in DISTRIBUTIONS):
            bad(where, "a dimension is one of { uniform = [low, high] }, { loguniform = "
                "[low, high] }, { randint = [low, high] } (high excluded), { choice = [...] }, "
                "{ grid = [...] }")
            continue
        dkind, values = next(iter(spec.items()))
        if not isinstance(values, list) or not values:
            bad(where, f"{dkind} needs a non-empty list")
            continue
        if dkind in ("uniform", "loguniform", "randint"):
            if len(values) != 2 or not all(_number(v) for v in values) or values[0] >= values[1]:
                bad(where, f"{dkind} needs [low, high] with low < high, got {values!r}")
                continue
            if dkind == "loguniform" and values[0] <= 0:
                bad(where, "loguniform needs low > 0")
                continue
            if dkind == "randint" and not all(isinstance(v, int) for v in values):
                bad(where, "randint needs integers")
                continue
        dims.append(Dimension(key, dkind, tuple(values)))
    unused = {"constant": ("episode.start", "episode.increment", "episode.cap"),
              "growing": ("episode.max_steps",)}[base.episode.kind]
    for d in dims:  # every value a dimension can take makes a valid config
        if d.key in unused:
            bad(("space", d.key), f"{d.key} has no effect: the episode of variant "
                f"{variant!r} is {base.episode.kind} (episode.kind)")
            continue
        for v in d.examples():
            try:
                trial_config(base, {d.key: v})
            except ValidationError as e:
                err = e.errors()[0]
                loc = ".".join(str(x) for x in err.get("loc", ()))
                msg = err.get("msg", str(e))
                if err.get("type") == "extra_forbidden":
                    msg = f"{loc or d.key} is not a run-config key of variant {variant!r}"
                bad(("space", d.key), f"value {v!r}: {msg}")
                break
    if problems:
        raise StudyError(problems)
    return StudySpec(variant=variant, seed=seed, space=tuple(dims), trials=trials,
                     metric=metric, mode=mode, concurrent=concurrent, search_seed=search_seed,
                     max_failures=max_failures if max_failures is not None else 2,
                     scheduler=kind, grace_steps=grace, reduction_factor=float(rf),
                     cpu=float(cpu), gpu=float(gpu), raw=dict(raw))


# --------------------------------------------------------------------------- metrics


class TrialMetrics:
    """What a trial reports: kept current from the run's episodes and evaluations."""

    def __init__(self, eval_tracks: list[str]):
        self.eval_tracks = set(eval_tracks)
        self.returns: list[float] = []
        self.values: dict[str, float] = {}

    def episode(self, episode_return: float, steps: int, index: int) -> dict[str, Any]:
        self.returns.append(float(episode_return))
        self.returns = self.returns[-SMOOTHING_EPISODES:]
        self.values["return"] = float(episode_return)
        self.values["smoothed_return"] = sum(self.returns) / len(self.returns)
        return {**self.values, "steps": int(steps), "episodes": index + 1}

    def evaluation(self, records: list[Any], steps: int) -> dict[str, Any] | None:
        held = [r for r in records if r.track in self.eval_tracks]
        if not held:
            return None
        self.values["eval_distance"] = sum(r.distance_before_offroad_m for r in held) / len(held)
        self.values["eval_laps"] = sum(r.laps for r in held) / len(held)
        return {**self.values, "steps": int(steps)}


def finite(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None
